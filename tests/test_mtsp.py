import itertools

import numpy as np
import pytest

from groundstation.mtsp import route_lengths, solve_minmax_mtsp


def brute_force(points, starts, service=None, offsets=(0.0, 0.0)):
    """Optimal open MinMax makespan for 2 vehicles by enumeration."""
    n = len(points)
    svc = np.zeros(n) if service is None else np.asarray(service, float)
    allp = np.vstack([points, starts])
    d = np.linalg.norm(allp[:, None] - allp[None], axis=-1)

    def length(route, k):
        if not route:
            return offsets[k]
        x = [n + k, *route]
        return offsets[k] + sum(d[a, b] for a, b in itertools.pairwise(x)) + svc[list(route)].sum()

    best = np.inf
    for perm in itertools.permutations(range(n)):
        for cut in range(n + 1):
            best = min(best, max(length(perm[:cut], 0), length(perm[cut:], 1)))
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force_on_small_instances(seed):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1000, (6, 2))
    starts = np.array([[0.0, 0.0], [1000.0, 0.0]])
    sol = solve_minmax_mtsp(pts, starts, np.random.default_rng(seed))
    assert sol.makespan == pytest.approx(brute_force(pts, starts), rel=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_matches_brute_force_with_start_offsets(seed):
    # The informed plan's second half starts each vehicle with what it has flown in the
    # first. The tail exchange (2-opt-star) left the offsets out of its new lengths: every
    # exchange, the identity too, looked like a gain, so the local search ran to its cap
    # and its routes were 5-47 % longer than the optimum on 11 of 12 such instances.
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1000, (6, 2))
    starts = np.array([[0.0, 0.0], [1000.0, 0.0]])
    svc = rng.uniform(0, 200, 6)
    off = (float(rng.uniform(0, 2500)), 0.0)
    sol = solve_minmax_mtsp(pts, starts, np.random.default_rng(seed), service=svc,
                            offsets=np.array(off))
    assert sol.makespan == pytest.approx(brute_force(pts, starts, svc, off), rel=1e-9)
    assert np.allclose(route_lengths(pts, starts, sol.routes, svc) + off, sol.lengths)


def test_service_lengths_count():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1000, (6, 2))
    starts = np.zeros((2, 2))
    svc = np.array([2000.0, 0, 0, 0, 0, 0])
    sol = solve_minmax_mtsp(pts, starts, np.random.default_rng(0), service=svc)
    assert sol.makespan == pytest.approx(brute_force(pts, starts, svc), rel=1e-9)
    # the heavy point rides alone or nearly so: the makespan is at least its service
    assert sol.makespan >= 2000.0


def test_routes_are_a_partition_and_seeded():
    rng = np.random.default_rng(9)
    pts = rng.uniform(-1000, 1000, (40, 2))
    starts = np.array([[0.0, 0.0], [10.0, 0.0], [-10.0, 0.0]])
    a = solve_minmax_mtsp(pts, starts, np.random.default_rng(3))
    b = solve_minmax_mtsp(pts, starts, np.random.default_rng(3))
    assert a.routes == b.routes
    assert sorted(v for r in a.routes for v in r) == list(range(40))
    assert np.allclose(route_lengths(pts, starts, a.routes), a.lengths)
    # balanced: MinMax routes are far shorter than one vehicle's tour
    one = solve_minmax_mtsp(pts, starts[:1], np.random.default_rng(3))
    assert a.makespan < 0.6 * one.makespan


def test_beats_the_naive_split():
    # points on two clusters far apart: each vehicle must take one
    rng = np.random.default_rng(1)
    pts = np.vstack([rng.normal([-800, 500], 30, (8, 2)), rng.normal([800, 500], 30, (8, 2))])
    starts = np.zeros((2, 2))
    sol = solve_minmax_mtsp(pts, starts, np.random.default_rng(0))
    sides = [set(np.sign(pts[r, 0]).astype(int)) for r in sol.routes]
    assert sorted(map(tuple, map(sorted, sides))) == [(-1,), (1,)]


def test_edge_cases():
    starts = np.zeros((2, 2))
    empty = solve_minmax_mtsp(np.zeros((0, 2)), starts, np.random.default_rng(0))
    assert empty.routes == [[], []] and empty.makespan == 0
    one = solve_minmax_mtsp(np.array([[3.0, 4.0]]), starts, np.random.default_rng(0))
    assert one.makespan == pytest.approx(5.0)
    with pytest.raises(ValueError):
        solve_minmax_mtsp(np.zeros((3, 2)), np.zeros((0, 2)), np.random.default_rng(0))
