"""Expected time to the target: a weighted minimum-latency routing of several vehicles.

Given points p_1..p_n, each the target with probability w_i, vehicle starts s_1..s_m, per-point
service lengths c_i (the pass flown at a candidate) and start offsets o_k (what vehicle k has
flown already), find open routes visiting every point once that minimise

    F = Σ_i w_i a_i + λ_end · max_k L_k + ε Σ_k L_k,

a_i the length flown until point i is reached (o_k, the legs before it and the service of
the points before it on its route), L_k the length of route k with its service. The first
term is the expected length (so time, at cruise speed) until the target is seen, when it is
seen on arrival at its candidate; the makespan term prices what the routes' end delays:
the informed plan's second half starts when the last vehicle is done with the first, so
the first half is routed with λ_end = the second half's probability (each of its points is
reached that much later) and the second with λ_end = 0. ε = 10⁻⁶ only breaks ties (a point
with w = 0 goes where it lengthens the routes least).

Method, for the planner's sizes (a few to a few tens of points):

1. **Construction** — weighted-latency insertion: points in order of probability over
   distance from the nearest start (later restarts: a seeded random order), each inserted
   where F grows least.
2. **Local search** to a local optimum of F over: relocate and or-opt (a segment of 1-3
   points, either way round, to any gap of any route), swap (two points, in one route or
   two), 2-opt (a segment reversed) and 2-opt* (two routes' tails exchanged); best
   improvement, routes evaluated exactly (a move changes one or two routes' arrival times).
3. **Iterated local search** — ruin and recreate: remove a point and its nearest
   neighbours (or a few at random), reinsert them by the insertion of step 1, search again,
   keep the result if F fell; a few seeded restarts.

:func:`enumerate_latency` is the exact optimum by enumeration, for checking on tiny
instances. Randomness comes only from the passed ``numpy.random.Generator``; effort is set by
iteration counts, never by a clock, so a seed gives the same routes on every machine.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

__all__ = ["LatencySolution", "latency_cost", "solve_latency", "enumerate_latency"]

_EPS = 1e-6
_TOL = 1e-9


@dataclass(frozen=True)
class LatencySolution:
    """Routes as lists of point indices (vehicle k's is ``routes[k]``); ``arrivals[i]`` the
    length flown until point i is reached, ``lengths[k]`` route k's length (offsets
    included)."""

    routes: list[list[int]]
    arrivals: np.ndarray
    lengths: np.ndarray
    #: Σ w_i a_i: the expected length until the target is seen
    expected: float
    #: F, the objective minimised (module docstring)
    objective: float

    @property
    def makespan(self) -> float:
        return float(self.lengths.max()) if len(self.lengths) else 0.0


class _Problem:
    def __init__(self, points: np.ndarray, starts: np.ndarray, weights: np.ndarray,
                 service: np.ndarray, offsets: np.ndarray, tail_weight: float) -> None:
        self.n, self.m = len(points), len(starts)
        allp = np.vstack([points, starts])
        self.d = cdist(allp, allp).tolist()
        self.w = [float(x) for x in weights]
        self.svc = [float(x) for x in service]
        self.off = [float(x) for x in offsets]
        self.tail = float(tail_weight)

    def route(self, r: list[int], k: int) -> tuple[float, float]:
        """(Σ w a over the route, its length with the offset)."""
        d, w, svc = self.d, self.w, self.svc
        t = self.off[k]
        prev = self.n + k
        lat = 0.0
        for v in r:
            t += d[prev][v]
            lat += w[v] * t
            t += svc[v]
            prev = v
        return lat, t

    def total(self, costs: list[tuple[float, float]]) -> float:
        ends = [c[1] for c in costs]
        return sum(c[0] for c in costs) + self.tail * max(ends) + _EPS * sum(ends)


def latency_cost(points: np.ndarray, starts: np.ndarray, weights: np.ndarray,
                 routes: list[list[int]], service: np.ndarray | None = None,
                 offsets: np.ndarray | None = None, tail_weight: float = 0.0
                 ) -> tuple[float, np.ndarray, np.ndarray]:
    """(Σ w_i a_i, arrivals a_i, route lengths L_k) of ``routes`` (module docstring)."""
    pb = _problem(points, starts, weights, service, offsets, tail_weight)
    arr, lengths = _arrivals(pb, routes)
    ok = ~np.isnan(arr)
    return float(np.dot(np.asarray(pb.w)[ok], arr[ok])), arr, lengths


def _problem(points: np.ndarray, starts: np.ndarray, weights: np.ndarray,
             service: np.ndarray | None, offsets: np.ndarray | None,
             tail_weight: float) -> _Problem:
    pts = np.asarray(points, float).reshape(-1, 2)
    st = np.asarray(starts, float).reshape(-1, 2)
    if len(st) == 0:
        raise ValueError("the latency routing needs at least one vehicle start")
    w = np.asarray(weights, float).reshape(-1)
    if len(w) != len(pts) or not np.all(np.isfinite(w)) or (w < 0).any():
        raise ValueError(f"weights: {len(w)} finite non-negative values for {len(pts)} points")
    svc = np.zeros(len(pts)) if service is None else np.asarray(service, float)
    off = np.zeros(len(st)) if offsets is None else np.asarray(offsets, float)
    return _Problem(pts, st, w, svc, off, tail_weight)


# ----------------------------------------------------------------------------- search

def _insert(pb: _Problem, routes: list[list[int]], costs: list[tuple[float, float]],
            order: list[int]) -> None:
    """Each point of ``order`` inserted where F grows least."""
    for v in order:
        best = (np.inf, -1, -1, (0.0, 0.0))
        for k in range(pb.m):
            r = routes[k]
            for j in range(len(r) + 1):
                c = pb.route(r[:j] + [v] + r[j:], k)
                f = pb.total(costs[:k] + [c] + costs[k + 1:])
                if f < best[0] - _TOL:
                    best = (f, k, j, c)
        _, k, j, c = best
        routes[k].insert(j, v)
        costs[k] = c


def _neighbours(pb: _Problem, routes: list[list[int]]):  # noqa: ANN202 (a generator)
    """Every move of the local search, as {route index: new route}."""
    m = pb.m
    for k in range(m):
        r = routes[k]
        n = len(r)
        # 2-opt: reverse r[i..j]
        for i in range(n - 1):
            for j in range(i + 1, n):
                yield {k: r[:i] + r[i:j + 1][::-1] + r[j + 1:]}
        # relocate / or-opt: segment r[i:i+s] to a gap of route k2, either way round
        for s in (1, 2, 3):
            for i in range(n - s + 1):
                seg, rest = r[i:i + s], r[:i] + r[i + s:]
                for k2 in range(m):
                    base = rest if k2 == k else routes[k2]
                    for g in range(len(base) + 1):
                        for sg in ((seg, seg[::-1]) if s > 1 else (seg,)):
                            new = base[:g] + sg + base[g:]
                            if k2 == k:
                                if new != r:
                                    yield {k: new}
                            else:
                                yield {k: rest, k2: new}
        # swap within the route
        for i in range(n - 1):
            for j in range(i + 1, n):
                new = list(r)
                new[i], new[j] = new[j], new[i]
                yield {k: new}
    for k, k2 in itertools.combinations(range(m), 2):
        a, b = routes[k], routes[k2]
        for i in range(len(a)):
            for j in range(len(b)):
                na, nb = list(a), list(b)
                na[i], nb[j] = nb[j], na[i]
                yield {k: na, k2: nb}
        # 2-opt*: exchange tails
        for i in range(len(a) + 1):
            for j in range(len(b) + 1):
                if (i, j) != (len(a), len(b)):
                    yield {k: a[:i] + b[j:], k2: b[:j] + a[i:]}


def _local_search(pb: _Problem, routes: list[list[int]],
                  costs: list[tuple[float, float]]) -> float:
    f = pb.total(costs)
    while True:
        best_f, best = f - _TOL, None
        for move in _neighbours(pb, routes):
            trial = list(costs)
            for k, r in move.items():
                trial[k] = pb.route(r, k)
            tf = pb.total(trial)
            if tf < best_f:
                best_f, best = tf, (move, trial)
        if best is None:
            return f
        move, trial = best
        for k, r in move.items():
            routes[k] = list(r)
        costs[:] = trial
        f = best_f


def solve_latency(points: np.ndarray, starts: np.ndarray, weights: np.ndarray,
                  rng: np.random.Generator, service: np.ndarray | None = None,
                  offsets: np.ndarray | None = None, tail_weight: float = 0.0,
                  restarts: int = 3, iterations: int = 30,
                  ruin_fraction: float = 0.3) -> LatencySolution:
    """Routes minimising the expected length until the target is seen (module docstring).

    Parameters
    ----------
    points : (n, 2) array
        Points to visit (candidates).
    starts : (m, 2) array
        Vehicle start positions.
    weights : (n,) array
        w_i ≥ 0, the probability that point i is the target (any scale).
    rng : numpy.random.Generator
        Source of all randomness (restart orders, ruins).
    service : (n,) array, optional
        Length flown at each point after reaching it (default 0).
    offsets : (m,) array, optional
        Length each vehicle has flown already (default 0).
    tail_weight : float
        λ_end, the weight of the longest route's length (what is reached after the routes
        end, e.g. the second half's probability).
    restarts, iterations, ruin_fraction
        Constructions, ruin-and-recreate rounds of each (at most 4 n, at least 5), and the
        most points a ruin removes (a share of n, at least 2).
    """
    pb = _problem(points, starts, weights, service, offsets, tail_weight)
    n, m = pb.n, pb.m
    empty = [pb.route([], k) for k in range(m)]
    if n == 0:
        return _solution(pb, [[] for _ in range(m)])
    d = np.asarray(pb.d)
    near = np.argsort(d[:n, :n], axis=1)
    to_start = d[:n, n:].min(axis=1)
    q = max(2, int(round(ruin_fraction * n)))
    best_routes, best_f = None, np.inf
    for rs in range(max(restarts, 1)):
        if rs == 0:
            order = [int(v) for v in np.lexsort((to_start, -np.asarray(pb.w)
                                                 / (to_start + np.asarray(pb.svc) + 1.0)))]
        else:
            order = [int(v) for v in rng.permutation(n)]
        routes: list[list[int]] = [[] for _ in range(m)]
        costs = list(empty)
        _insert(pb, routes, costs, order)
        f = _local_search(pb, routes, costs)
        for _ in range(min(iterations, max(5, 4 * n))):
            qq = min(int(rng.integers(2, q + 1)) if q > 2 else 2, n)
            seed = int(rng.integers(n))
            removed = (set(int(v) for v in near[seed, :qq]) if rng.random() < 0.7
                       else set(int(v) for v in rng.choice(n, qq, replace=False)))
            trial = [[v for v in r if v not in removed] for r in routes]
            tc = [pb.route(r, k) for k, r in enumerate(trial)]
            _insert(pb, trial, tc, [int(v) for v in rng.permutation(sorted(removed))])
            tf = _local_search(pb, trial, tc)
            if tf < f - 1e-9:
                routes, costs, f = trial, tc, tf
        if f < best_f:
            best_routes, best_f = [list(r) for r in routes], f
    assert best_routes is not None
    return _solution(pb, best_routes)


def _arrivals(pb: _Problem, routes: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """Each point's arrival time along ``routes`` (NaN: on none) and each route's length."""
    arr = np.full(pb.n, np.nan)
    lengths = np.zeros(pb.m)
    for k, r in enumerate(routes):
        t, prev = pb.off[k], pb.n + k
        for v in r:
            t += pb.d[prev][v]
            arr[v] = t
            t += pb.svc[v]
            prev = v
        lengths[k] = t
    return arr, lengths


def _solution(pb: _Problem, routes: list[list[int]]) -> LatencySolution:
    arr, lengths = _arrivals(pb, routes)
    costs = [pb.route(r, k) for k, r in enumerate(routes)]
    expected = float(sum(c[0] for c in costs))
    return LatencySolution([list(map(int, r)) for r in routes], arr, lengths, expected,
                           pb.total(costs))


def enumerate_latency(points: np.ndarray, starts: np.ndarray, weights: np.ndarray,
                      service: np.ndarray | None = None, offsets: np.ndarray | None = None,
                      tail_weight: float = 0.0, max_points: int = 8) -> LatencySolution:
    """The exact optimum of F by enumerating every ordered split of every permutation into
    the m routes ((n + m − 1)! / (m − 1)! solutions: tiny instances only, n ≤
    ``max_points``)."""
    pb = _problem(points, starts, weights, service, offsets, tail_weight)
    n, m = pb.n, pb.m
    if n > max_points:
        raise ValueError(f"enumerate_latency: {n} points, more than {max_points}")
    best, best_f = [[] for _ in range(m)], np.inf
    for perm in itertools.permutations(range(n)):
        for cuts in itertools.combinations_with_replacement(range(n + 1), m - 1):
            bounds = (0, *cuts, n)
            routes = [list(perm[bounds[k]:bounds[k + 1]]) for k in range(m)]
            f = pb.total([pb.route(r, k) for k, r in enumerate(routes)])
            if f < best_f - _TOL:
                best, best_f = routes, f
    return _solution(pb, best)
