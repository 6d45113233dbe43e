"""The expected-time routing (groundstation.latency) and the informed plan's objective."""

import numpy as np
import pytest

from groundstation.latency import enumerate_latency, latency_cost, solve_latency
from groundstation.mtsp import solve_minmax_mtsp


def _instance(seed, n=6, m=2):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-1000, 1000, n), rng.uniform(100, 1100, n)])
    starts = np.column_stack([rng.uniform(-100, 100, m), rng.uniform(0, 100, m)])
    return pts, starts, rng.dirichlet(np.ones(n)), rng


@pytest.mark.parametrize("seed", range(4))
def test_matches_the_enumerated_optimum_on_tiny_instances(seed):
    pts, starts, w, rng = _instance(seed)
    svc = rng.uniform(0, 300, len(pts))
    off = np.array([float(rng.uniform(0, 1500)), 0.0])
    tail = [0.0, 0.4][seed % 2]  # the first half's: the second half's probability
    got = solve_latency(pts, starts, w, np.random.default_rng(seed), service=svc, offsets=off,
                        tail_weight=tail)
    best = enumerate_latency(pts, starts, w, service=svc, offsets=off, tail_weight=tail)
    assert got.objective == pytest.approx(best.objective, rel=1e-9)
    assert sorted(v for r in got.routes for v in r) == list(range(len(pts)))
    exp, arr, lengths = latency_cost(pts, starts, w, got.routes, svc, off)
    assert exp == pytest.approx(got.expected) and np.allclose(lengths, got.lengths)


def test_a_likely_point_first_beats_the_shortest_route_on_the_expected_time():
    # One vehicle: the shortest route sweeps the three near points east first and reaches
    # the likely one in the west last (1600 m); the expected-time route goes west first.
    pts = np.array([[100.0, 0.0], [200.0, 0.0], [300.0, 0.0], [-1000.0, 0.0]])
    w = np.array([0.05, 0.05, 0.05, 0.85])
    start = np.zeros((1, 2))
    mk = solve_minmax_mtsp(pts, start, np.random.default_rng(0))
    ex = solve_latency(pts, start, w, np.random.default_rng(0))
    assert mk.routes == [[0, 1, 2, 3]]
    assert ex.routes[0][0] == 3
    # 0.85 · 1600 + 0.05 · (100 + 200 + 300) against 0.85 · 1000 + 0.05 · (2100 + 2200 + 2300)
    assert latency_cost(pts, start, w, mk.routes)[0] == pytest.approx(1390.0)
    assert ex.expected == pytest.approx(1180.0)
    assert ex.expected == pytest.approx(enumerate_latency(pts, start, w).expected)


@pytest.mark.parametrize("seed", range(3))
def test_never_worse_than_the_makespan_routes_on_the_expected_time(seed):
    pts, starts, w, _ = _instance(10 + seed, n=7)
    mk = solve_minmax_mtsp(pts, starts, np.random.default_rng(seed))
    ex = solve_latency(pts, starts, w, np.random.default_rng(seed))
    assert ex.expected <= latency_cost(pts, starts, w, mk.routes)[0] + 1e-9


def test_zero_weights_route_by_length_and_bad_weights_are_refused():
    pts, starts, _, _ = _instance(3, n=5)
    sol = solve_latency(pts, starts, np.zeros(5), np.random.default_rng(0))
    assert sorted(v for r in sol.routes for v in r) == list(range(5))
    assert sol.expected == 0.0
    with pytest.raises(ValueError, match="weights"):
        solve_latency(pts, starts, np.full(5, np.nan), np.random.default_rng(0))
    with pytest.raises(ValueError, match="weights"):
        solve_latency(pts, starts, np.ones(4), np.random.default_rng(0))
    empty = solve_latency(np.zeros((0, 2)), starts, np.zeros(0), np.random.default_rng(0))
    assert empty.routes == [[], []]


def test_the_informed_plan_takes_an_objective():
    from albatross.scenario import default_scenario, place_vessels
    from groundstation.planner import informed_plan, replan_informed, start_poses
    from sitl.world.radar import simulate_radar

    s = default_scenario()
    rng = np.random.default_rng(0)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    ret = [sc.returns() for sc in scans]
    with pytest.raises(ValueError, match="objective"):
        informed_plan(s, ret, s.radar.duration_s, np.random.default_rng(0), objective="fast")
    plans = {o: informed_plan(s, ret, s.radar.duration_s, np.random.default_rng(0),
                              objective=o) for o in ("makespan", "expected")}
    for o, plan in plans.items():
        info = plan.informed
        assert info.objective == o and plan.metrics.flyable
        assert sum(info.p_target) == pytest.approx(1.0)
        visits = [v for vs in info.visits for v in vs]
        assert len(visits) == len(info.clusters)
        assert sum(v.p_target for v in visits) == pytest.approx(1.0)
    assert plans["expected"].metrics.extra["objective"] == "expected"
    assert "objective" not in plans["makespan"].metrics.extra
    # a re-plan of the visits left (the first flown) weighs them renormalised
    info = plans["expected"].informed
    left = [v for vs in info.visits for v in vs][1:]
    poses = start_poses(s, 2)
    re = replan_informed(s, info, left, 60.0, ["fw1", "fw2"], poses, np.random.default_rng(1),
                         objective="expected")
    got = [v for vs in re.informed.visits for v in vs]
    assert len(got) == len(left) and re.informed.objective == "expected"
    assert sum(v.p_target for v in got) == pytest.approx(1.0)
