"""MinMax multiple travelling salesmen: visit every point, minimise the longest route.

Given points p_1..p_n, vehicle start positions s_1..s_m and optional per-point service lengths
c_i (e.g. the spiral flown around a candidate), find open routes (each starts at its vehicle and
ends at its last point) that visit every point once and minimise the *makespan*

    max_k  L_k,   L_k = ‖s_k − p_{r_k,1}‖ + Σ_j ‖p_{r_k,j} − p_{r_k,j+1}‖ + Σ_j c_{r_k,j}.

The paper solves it per half so fixed-wings and relays move to the second half together.

Method (a fast constructive + local search heuristic over numpy distance matrices):

1. **Construction** — min-max cheapest insertion: points, in a seeded random order (the first
   restart: farthest from the starts first), are inserted at the position of the route that
   minimises the resulting longest route (ties: the smallest increase).
2. **Local search** on F = max_k L_k + λ Σ_k L_k (λ = 10⁻³, so total length breaks ties):
   intra-route 2-opt and or-opt (segments of 1-3 points, either way round), inter-route
   *relocate* (a point of the longest route to the best position of another), *swap*
   (exchange a point of the longest route with one of another) and *2-opt-star* (exchange the
   tails of the longest route and another), all evaluated vectorised.
3. **Iterated local search** — ruin and recreate: remove a point and its nearest neighbours
   (or a random few),
   reinsert them by min-max insertion, local search again, keep the result if F improved;
   a few seeded restarts.

Randomness comes only from the passed ``numpy.random.Generator``; effort is set by iteration
counts, never by a clock, so a seed gives the same routes on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

__all__ = ["MTSPSolution", "route_lengths", "solve_minmax_mtsp"]


def _cat(*parts: object) -> np.ndarray:
    """Concatenate scalars and 1-D arrays (a cheaper ``np.r_``)."""
    return np.concatenate([np.atleast_1d(p) for p in parts])

_LAMBDA = 1e-3
_TOL = 1e-9


@dataclass(frozen=True)
class MTSPSolution:
    """Routes as lists of point indices (vehicle k's route is ``routes[k]``); ``lengths``
    include any start offsets."""

    routes: list[list[int]]
    lengths: np.ndarray

    @property
    def makespan(self) -> float:
        return float(self.lengths.max()) if len(self.lengths) else 0.0

    @property
    def total(self) -> float:
        return float(self.lengths.sum())


class _Problem:
    def __init__(self, points: np.ndarray, starts: np.ndarray, service: np.ndarray,
                 offsets: np.ndarray | None = None):
        self.n = len(points)
        self.m = len(starts)
        allp = np.vstack([points, starts])
        self.d = cdist(allp, allp)
        self.svc = service
        self.offsets = np.zeros(self.m) if offsets is None else np.asarray(offsets, float)

    def length(self, route: np.ndarray, k: int) -> float:
        if len(route) == 0:
            return float(self.offsets[k])
        x = np.concatenate([[self.n + k], route])
        return float(self.offsets[k] + self.d[x[:-1], x[1:]].sum() + self.svc[route].sum())


def route_lengths(points: np.ndarray, starts: np.ndarray, routes: list[list[int]],
                  service: np.ndarray | None = None) -> np.ndarray:
    """Lengths L_k of open ``routes`` from ``starts`` (see the module docstring)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    st = np.asarray(starts, float).reshape(-1, 2)
    svc = np.zeros(len(pts)) if service is None else np.asarray(service, float)
    pb = _Problem(pts, st, svc)
    return np.array([pb.length(np.asarray(r, int), k) for k, r in enumerate(routes)])


# ----------------------------------------------------------------------------- moves

def _insertion_deltas(pb: _Problem, route: np.ndarray, k: int, v: int) -> np.ndarray:
    """Length increase of inserting point v before position j (j = 0..len: len = append)."""
    x = np.concatenate([[pb.n + k], route])
    d = pb.d
    a = x                          # predecessor of the new point at gap j: x[j]
    delta = d[a, v] + pb.svc[v]
    # gaps with a successor (all but the last) pay d(v, succ) − d(pred, succ)
    delta[:-1] += d[v, x[1:]] - d[x[:-1], x[1:]]
    return delta


def _insert_minmax(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray,
                   order: np.ndarray) -> None:
    for v in order:
        best = (np.inf, np.inf, -1, -1)
        for k in range(pb.m):
            deltas = _insertion_deltas(pb, routes[k], k, v)
            j = int(np.argmin(deltas))
            new_len = lengths[k] + deltas[j]
            others = np.max(np.delete(lengths, k)) if pb.m > 1 else 0.0
            key = (max(new_len, others), deltas[j])
            if key < best[:2]:
                best = (key[0], key[1], k, j)
        _, inc, k, j = best
        routes[k] = np.insert(routes[k], j, v)
        lengths[k] += inc


def _two_opt(pb: _Problem, route: np.ndarray, k: int) -> tuple[np.ndarray, bool]:
    """Best-improvement 2-opt on an open path with a fixed start."""
    improved = False
    d = pb.d
    while len(route) >= 2:
        x = np.concatenate([[pb.n + k], route])
        ln = len(x)
        i = np.arange(1, ln)[:, None]
        j = np.arange(1, ln)[None, :]
        mask = j > i
        xi, xj, xp = x[i], x[j], x[i - 1]
        jn = np.minimum(j + 1, ln - 1)
        has_next = (j + 1) <= ln - 1
        delta = d[xp, xj] - d[xp, xi] + np.where(has_next, d[xi, x[jn]] - d[xj, x[jn]], 0.0)
        delta = np.where(mask, delta, np.inf)
        a = np.unravel_index(np.argmin(delta), delta.shape)
        if delta[a] >= -_TOL:
            break
        ii, jj = int(a[0]) + 1, int(a[1]) + 1
        x[ii:jj + 1] = x[ii:jj + 1][::-1]
        route = x[1:].copy()
        improved = True
    return route, improved


def _or_opt(pb: _Problem, route: np.ndarray, k: int) -> tuple[np.ndarray, bool]:
    """Best-improvement or-opt: move a segment of 1-3 consecutive points (either way round)
    to another gap of the route or to its end, all moves of a pass evaluated at once."""
    d = pb.d
    improved = False
    while True:
        x = np.concatenate([[pb.n + k], route])
        ln = len(route)
        best = (-1e-7, None)
        for seg in (1, 2, 3):
            if ln <= seg:
                continue
            i = np.arange(0, ln - seg + 1)                  # segment is x[i+1 .. i+seg]
            s0, s1 = x[i + 1], x[i + seg]
            has_b = i + seg + 1 <= ln
            b = x[np.minimum(i + seg + 1, ln)]
            gain = d[x[i], s0] + np.where(has_b, d[s1, b] - d[x[i], b], 0.0)
            g = np.arange(0, ln)                             # gap between x[g] and x[g+1]
            xg, xg1 = x[g][None, :], x[g + 1][None, :]
            base = d[xg, xg1]
            fwd = d[xg, s0[:, None]] + d[s1[:, None], xg1] - base
            rev = d[xg, s1[:, None]] + d[s0[:, None], xg1] - base
            valid = (g[None, :] <= i[:, None] - 1) | (g[None, :] >= i[:, None] + seg + 1)
            fwd = np.where(valid, fwd, np.inf) - gain[:, None]
            rev = np.where(valid, rev, np.inf) - gain[:, None]
            end_ok = has_b
            end_f = np.where(end_ok, d[x[ln], s0], np.inf) - gain
            end_r = np.where(end_ok, d[x[ln], s1], np.inf) - gain
            for kind, arr in (("f", fwd), ("r", rev)):
                a_ = np.unravel_index(np.argmin(arr), arr.shape)
                if arr[a_] < best[0]:
                    best = (float(arr[a_]), (seg, int(a_[0]), kind, int(a_[1])))
            for kind, arr in (("f", end_f), ("r", end_r)):
                j = int(np.argmin(arr))
                if arr[j] < best[0]:
                    best = (float(arr[j]), (seg, j, kind, ln))
        if best[1] is None:
            return route, improved
        seg, i, kind, g = best[1]
        segment = x[i + 1:i + seg + 1]
        if kind == "r":
            segment = segment[::-1]
        # insert after x[g] (g = ln: at the end), then drop the old copy
        new = np.concatenate([x[: g + 1], segment, x[g + 1:]]) if g < ln else \
            np.concatenate([x, segment])
        # positions of the old segment shift by `seg` when inserted before it
        old0 = i + 1 + (seg if g < i + 1 else 0)
        new = np.delete(new, np.arange(old0, old0 + seg))
        route = new[1:].copy()
        improved = True


def _intra(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray, k: int) -> None:
    r = routes[k]
    while True:
        r, a = _two_opt(pb, r, k)
        r, b = _or_opt(pb, r, k)
        if not (a or b):
            break
    routes[k] = r
    lengths[k] = pb.length(r, k)


def _objective(lengths: np.ndarray) -> float:
    return float(lengths.max() + _LAMBDA * lengths.sum())


def _removal_gains(pb: _Problem, route: np.ndarray, k: int) -> np.ndarray:
    """Length decrease of removing each point of the route."""
    x = np.concatenate([[pb.n + k], route])
    d = pb.d
    prev, cur = x[:-1], x[1:]
    gain = d[prev, cur] + pb.svc[cur]
    nxt = _cat(x[2:], -1)
    has = nxt >= 0
    gain[has] += d[cur[has], nxt[has]] - d[prev[has], nxt[has]]
    return gain


def _prefix_suffix(pb: _Problem, route: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """prefix[i]: length of the first i points (from the start); suffix[j]: length of the
    points j.. (arcs inside and their service), both for i, j = 0..len."""
    x = np.concatenate([[pb.n + k], route])
    arcs = pb.d[x[:-1], x[1:]]
    svc = pb.svc[route]
    prefix = _cat(0.0, np.cumsum(arcs + svc))
    inner = _cat(arcs[1:], 0.0)                  # arc from point j to point j+1
    suffix = _cat(np.cumsum((inner + svc)[::-1])[::-1], 0.0)
    return prefix, suffix


def _swap_delta(pb: _Problem, x: np.ndarray, newv: np.ndarray) -> np.ndarray:
    """Length change of replacing route position i (x[i+1]) by each candidate in ``newv``."""
    d = pb.d
    prev = x[:-1][:, None]
    cur = x[1:][:, None]
    nxt = _cat(x[2:], -1)[:, None]
    has = nxt >= 0
    nv = newv[None, :]
    delta = d[prev, nv] - d[prev, cur] + pb.svc[nv] - pb.svc[cur]
    nx = np.where(has, nxt, 0)
    return delta + np.where(has, d[nv, nx] - d[cur, nx], 0.0)


#: A move between two routes: (kind, dst, i, j) (see :func:`_inter`).
_Move = tuple[str, int, int, int]


def _inter(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray) -> bool:
    """One improving relocate, swap or tail exchange (2-opt*) involving the longest route;
    True if applied. Each kind is evaluated for all positions at once (arrays), against
    every other route."""
    f0 = _objective(lengths)
    src = int(np.argmax(lengths))
    r_src = routes[src]
    if len(r_src) == 0:
        return False
    gains = _removal_gains(pb, r_src, src)
    best: tuple[float, _Move | None] = (f0 - 1e-7, None)
    for dst in range(pb.m):
        if dst == src:
            continue
        others = np.delete(lengths, [src, dst])
        omax = others.max() if len(others) else 0.0
        osum = others.sum() if len(others) else 0.0
        moves = [_best_relocate(pb, routes, lengths, src, dst, gains, omax, osum)]
        if len(routes[dst]):
            moves.append(_best_swap(pb, routes, lengths, src, dst, omax, osum))
            moves.append(_best_cross(pb, routes, src, dst, omax, osum))
        for f, move in moves:
            if f < best[0]:
                best = (f, move)
    if best[1] is None:
        return False
    kind, dst, i, j = best[1]
    _apply(routes, kind, src, dst, i, j)
    for k in (src, dst):
        _intra(pb, routes, lengths, k)
    return True


def _spread(new_src: np.ndarray, new_dst: np.ndarray, omax: float, osum: float) -> np.ndarray:
    """The objective with src and dst at these lengths, the other routes' max and sum."""
    return np.maximum(np.maximum(new_src, new_dst), omax) + _LAMBDA * (new_src + new_dst + osum)


def _best_relocate(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray, src: int,
                   dst: int, gains: np.ndarray, omax: float, osum: float
                   ) -> tuple[float, _Move]:
    """Relocate each point of src into every gap of dst, all at once: rows: the point
    r_src[i]; columns: the gap after x_dst[j] (last column: append)."""
    r_src = routes[src]
    xd = np.concatenate([[pb.n + dst], routes[dst]])
    v = r_src[:, None]
    ins = pb.d[xd[None, :], v] + pb.svc[v]
    ins[:, :-1] += pb.d[v, xd[None, 1:]] - pb.d[xd[:-1], xd[1:]][None, :]
    j_best = np.argmin(ins, axis=1)
    inc = ins[np.arange(len(r_src)), j_best]
    f = _spread(lengths[src] - gains, lengths[dst] + inc, omax, osum)
    i = int(np.argmin(f))
    return float(f[i]), ("relocate", dst, i, int(j_best[i]))


def _best_swap(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray, src: int,
               dst: int, omax: float, osum: float) -> tuple[float, _Move]:
    """Swap point i of src with point j of dst (in place)."""
    r_src, r_dst = routes[src], routes[dst]
    xs = np.concatenate([[pb.n + src], r_src])
    xd = np.concatenate([[pb.n + dst], r_dst])
    ds = _swap_delta(pb, xs, r_dst)           # (len src, len dst): src pos i gets r_dst[j]
    dd = _swap_delta(pb, xd, r_src).T         # (len src, len dst): dst pos j gets r_src[i]
    f = _spread(lengths[src] + ds, lengths[dst] + dd, omax, osum)
    a = np.unravel_index(np.argmin(f), f.shape)
    return float(f[a]), ("swap", dst, int(a[0]), int(a[1]))


def _best_cross(pb: _Problem, routes: list[np.ndarray], src: int, dst: int, omax: float,
                osum: float) -> tuple[float, _Move]:
    """2-opt-star: exchange tails, src keeps r_src[:i] + r_dst[j:], dst r_dst[:j] +
    r_src[i:]."""
    r_src, r_dst = routes[src], routes[dst]
    d = pb.d
    ps, ss = _prefix_suffix(pb, r_src, src)
    pd_, sd = _prefix_suffix(pb, r_dst, dst)
    xs_last = np.concatenate([[pb.n + src], r_src])      # last kept node of src, by i
    xd_last = np.concatenate([[pb.n + dst], r_dst])
    tail_d = _cat(r_dst, -1)                            # first moved node of dst, by j
    tail_s = _cat(r_src, -1)
    link_s = np.where(tail_d[None, :] >= 0,
                      d[xs_last[:, None], np.maximum(tail_d, 0)[None, :]], 0.0)
    link_d = np.where(tail_s[:, None] >= 0,
                      d[xd_last[None, :], np.maximum(tail_s, 0)[:, None]], 0.0)
    # (prefix and suffix leave out the start offsets, which lengths include)
    new_src = pb.offsets[src] + ps[:, None] + link_s + sd[None, :]
    new_dst = pb.offsets[dst] + pd_[None, :] + link_d + ss[:, None]
    f = _spread(new_src, new_dst, omax, osum)
    a = np.unravel_index(np.argmin(f), f.shape)
    return float(f[a]), ("cross", dst, int(a[0]), int(a[1]))


def _apply(routes: list[np.ndarray], kind: str, src: int, dst: int, i: int, j: int) -> None:
    """Make the move ``kind`` between routes src and dst at positions i and j."""
    r_src = routes[src]
    if kind == "cross":
        a_, b_ = routes[src], routes[dst]
        routes[src] = np.concatenate([a_[:i], b_[j:]])
        routes[dst] = np.concatenate([b_[:j], a_[i:]])
    elif kind == "relocate":
        v = r_src[i]
        routes[src] = np.delete(r_src, i)
        routes[dst] = np.insert(routes[dst], j, v)
    else:
        vi, vj = r_src[i], routes[dst][j]
        routes[src] = r_src.copy()
        routes[src][i] = vj
        routes[dst] = routes[dst].copy()
        routes[dst][j] = vi


def _local_search(pb: _Problem, routes: list[np.ndarray], lengths: np.ndarray) -> None:
    for k in range(pb.m):
        _intra(pb, routes, lengths, k)
    for _ in range(10 * (pb.n + 1)):
        if not _inter(pb, routes, lengths):
            break


def solve_minmax_mtsp(points: np.ndarray, starts: np.ndarray, rng: np.random.Generator,
                      service: np.ndarray | None = None, offsets: np.ndarray | None = None,
                      restarts: int = 3,
                      iterations: int = 60, ruin_fraction: float = 0.15) -> MTSPSolution:
    """Solve the open MinMax mTSP (see the module docstring).

    Parameters
    ----------
    points : (n, 2) array
        Points to visit.
    starts : (m, 2) array
        Vehicle start positions (vehicle k starts at ``starts[k]``).
    rng : numpy.random.Generator
        Source of all randomness (restart orders, ruin choices).
    service : (n,) array, optional
        Length added to a route for each point it visits (default 0).
    offsets : (m,) array, optional
        Length vehicle k has already flown (e.g. in the first half); the makespan is taken
        over offset + route, so the second half balances whole missions (default 0).
    restarts : int
        Independent constructions, each improved by ``iterations`` ruin-and-recreate rounds
        (at most 4 n of them, and at least 10).
    ruin_fraction : float
        A ruin removes between 2 and ``ruin_fraction · n + 1`` points: mostly a point and its
        nearest neighbours, sometimes points drawn at random.

    Returns
    -------
    MTSPSolution
        ``routes[k]`` lists vehicle k's point indices in visiting order.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    st = np.asarray(starts, float).reshape(-1, 2)
    if len(st) == 0:
        raise ValueError("solve_minmax_mtsp needs at least one vehicle start")
    svc = np.zeros(len(pts)) if service is None else np.asarray(service, float)
    pb = _Problem(pts, st, svc, offsets)
    n, m = pb.n, pb.m
    if n == 0:
        return MTSPSolution([[] for _ in range(m)], pb.offsets.copy())
    near = np.argsort(pb.d[:n, :n], axis=1)
    q = max(2, int(round(ruin_fraction * n)))
    best_routes, best_len, best_f = None, None, np.inf
    for rs in range(max(restarts, 1)):
        if rs == 0:
            order = np.argsort(-pb.d[:n, n:].min(axis=1))
        else:
            order = rng.permutation(n)
        routes = [np.zeros(0, dtype=np.int64) for _ in range(m)]
        lengths = pb.offsets.copy()
        _insert_minmax(pb, routes, lengths, order)
        _local_search(pb, routes, lengths)
        cur_f = _objective(lengths)
        for _ in range(min(iterations, max(10, 4 * n))):   # small instances settle fast
            seed = int(rng.integers(n))
            qq = min(int(rng.integers(2, q + 2)), n)
            if rng.random() < 0.8:
                removed = near[seed, :qq]           # a neighbourhood: re-sequenced together
            else:
                removed = rng.choice(n, qq, replace=False)
            trial = [r[~np.isin(r, removed)] for r in routes]
            tl = np.array([pb.length(r, k) for k, r in enumerate(trial)])  # with offsets
            _insert_minmax(pb, trial, tl, rng.permutation(removed))
            _local_search(pb, trial, tl)
            f = _objective(tl)
            if f < cur_f - 1e-9:
                routes, lengths, cur_f = trial, tl, f
        if cur_f < best_f:
            best_routes, best_len, best_f = routes, lengths.copy(), cur_f
    assert best_routes is not None and best_len is not None
    return MTSPSolution([[int(v) for v in r] for r in best_routes], best_len)
