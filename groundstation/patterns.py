"""Non-informed coverage patterns for fixed-wings: parallel lines, creeping lines, square spiral.

Each half of the zone is split into as many tracks as fixed-wings (equal strips across x); each
vehicle covers its track with one pattern (the paper's section III-A). Waypoints are spaced by
the camera footprint (width W across track, length L along track) and the paths are flyable by a
fillet follower of minimum turn radius

    R = V² / (g tan φ_max)

(25 m/s and 40° give 76 m): every waypoint's fillet fits between its neighbours
(:func:`groundstation.coverage.flyability_violations`).

* **Parallel lines**: lanes along the track's long side (y), n = ⌈w_track / W⌉ of them, spaced
  s = w_track / n ≤ W. Since s < 2R, adjacent lanes cannot be joined by a U-turn; the lane order
  is chosen by dynamic programming over subsets (Held-Karp) minimising the turn lengths, where
  a jump of j lanes costs a rectangle turn πR + (j s − 2R) when j s ≥ 2R and a bulb turn
  otherwise. Lanes end L/2 before the zone edge: the along-track footprint covers the rest.
* **Creeping lines**: the same, with lanes across the track (along x), stepping along y.
* **Square spiral**: an inward rectangular spiral. The outer ring is inset a₀ ≤ L/2 − R so the
  footprint of a leg still reaches the zone corner after the fillet cuts it. Across the short
  side the rings are spaced s ≤ W with an odd number of lanes, and the spiral ends with a bulb
  U-turn into the centre lane (the last ring's short leg would need s ≥ 2R); needs R ≤ s.
  Along the long side the rings are spaced s_y ≤ W − g, where g = R − (L − W)/2 is the corner
  the fillet leaves outside both legs' swaths at an inner corner (1 m with the defaults).

Transits between poses (take-off to the first lane, half to half) use :func:`connect`: the
shortest flyable of a direct corner, two corners, or a bulb U-turn; a fixed-wing that must
wait somewhere (for the relays) flies whole laps of a square, :func:`relay_wait_loop`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.coverage import is_flyable, path_length

__all__ = [
    "PATTERNS",
    "Pose",
    "TrackPlan",
    "split_tracks",
    "u_turn",
    "connect",
    "lane_order",
    "parallel_lines",
    "creeping_lines",
    "square_spiral",
    "track_pattern",
    "end_pose",
    "half_patterns",
    "relay_wait_loop",
]

PATTERNS = ("parallel", "creeping", "spiral")
_MARGIN = 1e-3  # m: keeps tangent checks clear of round-off


@dataclass(frozen=True)
class Pose:
    """A planar position [m] and a unit heading vector (ENU)."""

    xy: np.ndarray
    heading: np.ndarray

    @staticmethod
    def make(x: float, y: float, hx: float, hy: float) -> Pose:
        h = np.array([hx, hy], float)
        return Pose(np.array([x, y], float), h / np.linalg.norm(h))


@dataclass
class TrackPlan:
    """Waypoints that cover one track; the first segment sets the entry heading."""

    waypoints: np.ndarray
    pattern: str
    lane_spacing: float
    n_lanes: int
    meta: dict = field(default_factory=dict)

    @property
    def entry(self) -> Pose:
        w = self.waypoints
        d = w[1] - w[0]
        return Pose(w[0].copy(), d / np.linalg.norm(d))

    @property
    def exit(self) -> Pose:
        w = self.waypoints
        d = w[-1] - w[-2]
        return Pose(w[-1].copy(), d / np.linalg.norm(d))


def split_tracks(bounds: tuple[float, float, float, float],
                 n_tracks: int) -> list[tuple[float, float, float, float]]:
    """Split ``bounds`` into ``n_tracks`` equal strips across x (left to right)."""
    x0, x1, y0, y1 = bounds
    edges = np.linspace(x0, x1, n_tracks + 1)
    return [(float(edges[i]), float(edges[i + 1]), y0, y1) for i in range(n_tracks)]


# ----------------------------------------------------------------------------- turns

def _rot(heading: np.ndarray) -> np.ndarray:
    """Columns: local +y = heading, local +x = heading rotated −90° (to the right)."""
    hy = heading / np.linalg.norm(heading)
    hx = np.array([hy[1], -hy[0]])
    return np.stack([hx, hy], axis=1)


def _bulb(d: float, top: float, radius: float) -> list[tuple[float, float]] | None:
    """Corners of the shortest bulb turn (local frame: P at 0 heading +y, Q at (d, ·) heading
    −y, turn apex above ``top``). Four corners W0..W3 with a lean β:
    W0 = (0, top + ℓ), W1 = (−σe, top + ℓ + h), W2 = (d + σe, top + ℓ + h), W3 = (d, top + ℓ),
    σ = sign(d); constraints ℓ ≥ R tan(β/2), √(e²+h²) ≥ R(tan(β/2) + tan((π/2+β)/2)),
    |d| + 2e ≥ 2R tan((π/2+β)/2)."""
    best, best_len = None, math.inf
    sg = 1.0 if d >= 0 else -1.0
    for beta in np.radians([15, 20, 25, 30, 35, 40, 45, 50, 55, 60]):
        t1, t2 = radius * math.tan(beta / 2), radius * math.tan((math.pi / 2 + beta) / 2)
        ell = t1 + _MARGIN
        e_min = max((2 * t2 - abs(d)) / 2, 0.0)
        s_min = t1 + t2
        # lean: e = h tan β
        h = max(s_min * math.cos(beta), e_min / math.tan(beta)) + _MARGIN
        e = h * math.tan(beta)
        if abs(d) + 2 * e < 2 * t2:
            e = (2 * t2 - abs(d)) / 2 + _MARGIN
            h = e / math.tan(beta)
        pts = [(0.0, top + ell), (-sg * e, top + ell + h), (d + sg * e, top + ell + h),
               (d, top + ell)]
        ln = path_length(np.array([(0.0, top - 1.0)] + pts + [(d, top - 1.0)]), radius)
        if ln < best_len:
            best, best_len = pts, ln
    return best


def u_turn(end: Pose, start: Pose, radius: float) -> np.ndarray:
    """Corner waypoints of a flyable U-turn from ``end`` to the antiparallel ``start``.

    In the frame of ``end`` (heading +y), ``start`` lies at lateral offset d and along offset δ.
    A rectangle turn (two 90° corners at y = max(0, δ) + R) needs |d| ≥ 2R; otherwise a bulb.
    """
    m = _rot(end.heading)
    q = m.T @ (start.xy - end.xy)
    d, delta = float(q[0]), float(q[1])
    top = max(0.0, delta)
    if abs(d) >= 2 * radius - _MARGIN:
        local = [(0.0, top + radius + _MARGIN), (d, top + radius + _MARGIN)]
    else:
        local = _bulb(d, top, radius) or []
    return np.array([end.xy + m @ np.array(p) for p in local]).reshape(-1, 2)


def end_pose(path: np.ndarray) -> Pose:
    """The pose at a path's end, heading along its last segment of non-zero length."""
    d = np.diff(path, axis=0)
    n = np.linalg.norm(d, axis=1)
    i = int(np.flatnonzero(n > 1e-6)[-1])
    return Pose(path[-1].copy(), d[i] / n[i])


def relay_wait_loop(pose: Pose, wait_m: float, radius: float, toward: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """Where a fixed-wing done with the first half early waits for the relays: whole laps
    (as many as fit ``wait_m`` metres of flight best) of a 2.5 R × 2.5 R square on the side
    of ``toward``, reaching R ahead of ``pose`` and 1.5 R behind it. Each lap ends on
    ``pose`` along its heading, so the first leg and the route after the laps are flown as
    planned without the loop. Returns the waypoints (empty when no lap fits) and their
    flown length."""
    side, ahead = 2.5 * radius, radius
    lap = 4 * side - 4 * (2 - math.pi / 2) * radius   # four fillets of 90°
    laps = int(round(wait_m / lap))
    if laps <= 0:
        return np.zeros((0, 2)), 0.0
    h = pose.heading
    n = np.array([-h[1], h[0]])
    if float((toward - pose.xy) @ n) < 0:
        n = -n
    p = pose.xy
    a, b = p + ahead * h, p - (side - ahead) * h
    square = np.stack([a, a + side * n, b + side * n, b, p])
    return np.vstack([square] * laps), laps * lap


def connect(a: Pose, b: Pose, radius: float, depth: int = 0) -> np.ndarray:
    """Corner waypoints of a short flyable path from pose ``a`` to pose ``b``.

    Candidates: straight on (b ahead on a's line, same heading); one corner at the intersection
    of a's forward ray and b's backward ray; two corners a + p h_a, b − q h_b over a grid of lead
    lengths; a U-turn when the headings are opposite; three corners swinging out sideways;
    and, when b lies behind, a U-turn first. The shortest flyable candidate wins.
    """
    ha, hb = a.heading, b.heading
    d = b.xy - a.xy
    cands: list[np.ndarray] = []
    cross = ha[0] * hb[1] - ha[1] * hb[0]
    along = float(d @ ha)
    lateral = float(ha[0] * d[1] - ha[1] * d[0])
    if float(ha @ hb) > 1 - 1e-9 and abs(lateral) < 1e-6 and along > 0:
        return np.zeros((0, 2))
    if abs(cross) > 1e-9:
        # a.xy + s ha = b.xy − t hb
        mat = np.stack([ha, hb], axis=1)
        s, t = np.linalg.solve(mat, d)
        if s > 0 and t > 0:
            cands.append((a.xy + s * ha)[None, :])
    if float(ha @ hb) < -0.99:
        cands.append(u_turn(a, b, radius))
    leads = radius * np.array([0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0])
    for p in leads:
        for q in leads:
            cands.append(np.stack([a.xy + p * ha, b.xy - q * hb]))
    best, best_len = _shortest(a, b, cands, radius)
    if best is None:
        # three corners: swing out sideways before lining up on b (e.g. b behind a)
        na, nb = np.array([-ha[1], ha[0]]), np.array([-hb[1], hb[0]])
        coarse = radius * np.array([1.0, 2.0, 4.0])
        cands = [np.stack([a.xy + p * ha, b.xy - q * hb + sg * r * nb, b.xy - q * hb])
                 for p in coarse for q in coarse for r in coarse for sg in (1, -1)]
        cands += [np.stack([a.xy + p * ha, a.xy + p * ha + sg * r * na, b.xy - q * hb])
                  for p in coarse for q in coarse for r in coarse for sg in (1, -1)]
        best, best_len = _shortest(a, b, cands, radius)
    if best is None and depth == 0:
        # b lies behind a, heading away: turn round first (a U-turn 2R to either side)
        na = np.array([-ha[1], ha[0]])
        for sg in (1.0, -1.0):
            mid = Pose(a.xy + sg * 2 * radius * na, -ha)
            try:
                first = u_turn(a, mid, radius)
                rest = connect(mid, b, radius, depth=1)
            except ValueError:
                continue
            c = np.vstack([first, mid.xy[None, :], rest])
            wp = np.vstack([a.xy - ha, a.xy, c, b.xy, b.xy + hb])
            if is_flyable(wp, radius):
                ln = path_length(wp, radius)
                if ln < best_len:
                    best, best_len = c, ln
    if best is None:
        raise ValueError(f"no flyable connection from {a.xy} to {b.xy} at R = {radius:.0f} m")
    return best


def _shortest(a: Pose, b: Pose, cands: list[np.ndarray],
              radius: float) -> tuple[np.ndarray | None, float]:
    best, best_len = None, math.inf
    for c in cands:
        wp = np.vstack([a.xy - a.heading, a.xy, c, b.xy, b.xy + b.heading]) if len(c) else \
            np.vstack([a.xy, b.xy])
        if not is_flyable(wp, radius):
            continue
        ln = path_length(wp, radius)
        if ln < best_len:
            best, best_len = c, ln
    return best, best_len


# ------------------------------------------------------------------------ lane order

def lane_order(positions: np.ndarray, jump_cost: np.ndarray,
               entry_cost: np.ndarray) -> tuple[list[int], int]:
    """Order of parallel lanes minimising entry plus turn costs (Held-Karp over subsets).

    Parameters
    ----------
    positions : (n,) array
        Lateral lane positions (only their count matters here).
    jump_cost : (n, n) array
        Cost of the turn from lane i to lane j (inf if impossible).
    entry_cost : (2, n) array
        Cost of entering lane j flying its first direction (row 0: +axis, row 1: −axis).

    Returns
    -------
    order, first_direction
        Lane indices in flight order and the direction index (0 = +axis) of the first lane;
        directions then alternate.
    """
    n = len(positions)
    if n > 12:
        # Held-Karp grows as 2^n: fall back to the racetrack order (lane i, then i + ⌈n/2⌉)
        m = (n + 1) // 2
        order = [v for i in range(m) for v in (i, i + m) if v < n]
        return order, int(np.argmin(entry_cost[:, order[0]]))
    full = (1 << n) - 1
    best_total, best = math.inf, ([], 0)
    for first_dir in (0, 1):
        dp = np.full((1 << n, n), np.inf)
        parent = np.full((1 << n, n), -1, dtype=np.int64)
        for j in range(n):
            dp[1 << j, j] = entry_cost[first_dir, j]
        for mask in range(1, full + 1):
            row = dp[mask]
            if not np.isfinite(row).any():
                continue
            for j in np.flatnonzero(np.isfinite(row)):
                cand = row[j] + jump_cost[j]
                for k in range(n):
                    if mask & (1 << k):
                        continue
                    nm = mask | (1 << k)
                    if cand[k] < dp[nm, k]:
                        dp[nm, k] = cand[k]
                        parent[nm, k] = j
        last = int(np.argmin(dp[full]))
        total = float(dp[full, last])
        if total < best_total:
            order = [last]
            mask = full
            while parent[mask, order[-1]] >= 0:
                prev = int(parent[mask, order[-1]])
                mask &= ~(1 << order[-1])
                order.append(prev)
            best_total, best = total, (order[::-1], first_dir)
    return best


def _turn_length(d: float, radius: float) -> float:
    """Flown length of the U-turn between antiparallel lanes |d| apart (ends level)."""
    end = Pose.make(0.0, 0.0, 0.0, 1.0)
    start = Pose.make(d, 0.0, 0.0, -1.0)
    wp = np.vstack([[0.0, -1.0], u_turn(end, start, radius), [d, -1.0]])
    return path_length(wp, radius) - 2.0


def _lanes(bounds: tuple[float, float, float, float], axis: int, footprint_width: float,
           footprint_length: float, radius: float, entry: Pose | None,
           pattern: str, overrun: float = 0.0, shift: float = 0.0) -> TrackPlan:
    """Boustrophedon lanes along ``axis`` (1: lanes along y, 0: along x) over ``bounds``,
    each ending where the footprint reaches the edge, plus ``overrun`` metres; ``shift``
    moves every lane across by that fraction of the lane spacing (a later sweep's lanes
    then run along the seams of the first, where its swaths are at their edges)."""
    x0, x1, y0, y1 = bounds
    lo_l, hi_l = (x0, x1) if axis == 1 else (y0, y1)      # lateral extent
    lo_a, hi_a = (y0, y1) if axis == 1 else (x0, x1)      # along-lane extent
    width = hi_l - lo_l
    n = max(1, int(math.ceil(width / footprint_width - 1e-9)))
    s = width / n
    pos = np.clip(lo_l + s * (np.arange(n) + 0.5 + shift), lo_l, hi_l)
    a0, a1 = lo_a + footprint_length / 2, hi_a - footprint_length / 2
    if a0 >= a1:
        # Lanes of zero length cannot be flown (and their end poses have no heading).
        raise ValueError(
            f"{pattern} lines: the track is {hi_a - lo_a:.0f} m along its lanes, not more than "
            f"the {footprint_length:.0f} m footprint length; use fewer fixed-wings or "
            f"another pattern for a zone this small")
    a0, a1 = a0 - overrun, a1 + overrun

    def pt(lat: float, al: float) -> np.ndarray:
        return np.array([lat, al]) if axis == 1 else np.array([al, lat])

    def lane_pose(j: int, direction: int) -> Pose:
        start = a0 if direction == 0 else a1
        hd = (0.0, 1.0) if direction == 0 else (0.0, -1.0)
        h = np.array(hd) if axis == 1 else np.array(hd[::-1])
        return Pose(pt(pos[j], start), h)

    # bulb turns bulge ~2R past the lane ends and into the neighbouring tracks: the order
    # avoids them (cost ×3) unless no order of rectangle turns exists
    turn = np.array([[_turn_length(pos[k] - pos[j], radius)
                      * (1.0 if abs(pos[k] - pos[j]) >= 2 * radius - _MARGIN else 3.0)
                      if j != k else np.inf for k in range(n)] for j in range(n)])
    entry_cost = np.zeros((2, n))
    if entry is not None:
        for dirn in (0, 1):
            for j in range(n):
                p = lane_pose(j, dirn)
                try:
                    c = connect(entry, p, radius)
                except ValueError:
                    entry_cost[dirn, j] = np.inf
                    continue
                entry_cost[dirn, j] = path_length(
                    np.vstack([entry.xy, c, p.xy, p.xy + p.heading]), radius)
    order, first = lane_order(pos, turn, entry_cost)
    wps: list[np.ndarray] = []
    prev: Pose | None = None
    for k, j in enumerate(order):
        dirn = (first + k) % 2
        p = lane_pose(j, dirn)
        q_end = Pose(p.xy + p.heading * (a1 - a0), p.heading)
        if prev is not None:
            wps.extend(u_turn(prev, p, radius))
        wps.append(p.xy)
        wps.append(q_end.xy)
        prev = q_end
    return TrackPlan(np.array(wps), pattern, float(s), n, {"order": order})


def parallel_lines(bounds: tuple[float, float, float, float], footprint_width: float,
                   footprint_length: float, min_turn_radius: float,
                   entry: Pose | None = None, overrun: float = 0.0,
                   shift: float = 0.0) -> TrackPlan:
    """Parallel lines over one track: lanes along y (the track's long side), spaced ≤ W,
    run ``overrun`` metres past where the footprint reaches the edge (``shift``: see
    :func:`_lanes`)."""
    return _lanes(bounds, 1, footprint_width, footprint_length, min_turn_radius, entry,
                  "parallel", overrun, shift)


def creeping_lines(bounds: tuple[float, float, float, float], footprint_width: float,
                   footprint_length: float, min_turn_radius: float,
                   entry: Pose | None = None, overrun: float = 0.0,
                   shift: float = 0.0) -> TrackPlan:
    """Creeping lines over one track: lanes across the track (along x), stepping along y,
    run ``overrun`` metres past where the footprint reaches the edge (``shift``: see
    :func:`_lanes`)."""
    return _lanes(bounds, 0, footprint_width, footprint_length, min_turn_radius, entry,
                  "creeping", overrun, shift)


def square_spiral(bounds: tuple[float, float, float, float], footprint_width: float,
                  footprint_length: float, min_turn_radius: float,
                  entry: Pose | None = None, overrun: float = 0.0,
                  shift: float = 0.0) -> TrackPlan:
    """Inward square spiral over one track (see the module docstring for the geometry).
    ``overrun`` and ``shift`` are not used: the spiral has no lane ends, it turns at the
    corners of rings, and its rings are fixed by the corners' coverage."""
    x0, x1, y0, y1 = bounds
    transpose = (x1 - x0) > (y1 - y0)
    if transpose:
        x0, x1, y0, y1 = y0, y1, x0, x1
    wid = x1 - x0
    rad = min_turn_radius
    w, ln = footprint_width, footprint_length
    a0 = min(w / 2, ln / 2 - rad) - 0.01
    if a0 <= 0:
        raise ValueError(f"square spiral: R = {rad:.0f} m leaves no corner coverage with an "
                         f"along-track footprint of {ln:.0f} m (needs R < L/2)")
    n = 1
    while n == 1 or (wid - 2 * a0) / (n - 1) > w + 1e-9:
        n += 2
        if n > 999:
            raise ValueError("square spiral: track too wide")
    s = (wid - 2 * a0) / (n - 1)
    if s < rad:
        raise ValueError(f"square spiral: ring spacing {s:.0f} m < R = {rad:.0f} m; "
                         f"the spiral's last legs cannot be flown")
    # At an inner corner the fillet leaves a gap g = R − (L − W)/2 beyond both legs' swaths;
    # the previous ring's lane along the long side covers it when s_y ≤ W − g.
    gap = rad - (ln - w) / 2
    s_y = min(s, w - max(gap, 0.0) - 0.01)
    k_rings = (n - 1) // 2
    left, right, bottom, top = x0 + a0, x1 - a0, y0 + a0, y1 - a0
    pts: list[tuple[float, float]] = [(left, bottom)]
    for k in range(k_rings):
        pts.append((right, bottom))
        bottom += s_y
        pts.append((right, top))
        right -= s
        pts.append((left, top))
        top -= s_y
        if k < k_rings - 1:
            pts.append((left, bottom))
            left += s
    # last ring: south along `left` to y_e, bulb U-turn, centre lane north to y_t
    centre = left + s
    reach = w / 2 + ln / 2 - 1.0
    ring_bottom, ring_top = bottom - s_y, top + s_y   # the last ring's horizontal lanes
    y_e = min(ring_bottom + reach, ring_top - rad - _MARGIN)
    y_t = max(ring_top - reach, y_e)
    down_end = Pose.make(left, y_e, 0.0, -1.0)
    up_start = Pose.make(centre, y_e, 0.0, 1.0)
    pts.append((left, y_e))
    pts.extend(tuple(p) for p in u_turn(down_end, up_start, rad))
    pts.append((centre, y_e))
    pts.append((centre, max(y_t, y_e + 1.0)))
    wp = np.array(pts)
    if transpose:
        wp = wp[:, ::-1]
        x0, x1, y0, y1 = y0, y1, x0, x1
    # start at the corner nearest the entry: mirror the pattern in x and/or y
    if entry is not None:
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        best, best_len = wp, math.inf
        for fx in (1, -1):
            for fy in (1, -1):
                cand = np.column_stack([cx + fx * (wp[:, 0] - cx), cy + fy * (wp[:, 1] - cy)])
                tp = TrackPlan(cand, "spiral", s, n)
                c = connect(entry, tp.entry, rad)
                length = path_length(np.vstack([entry.xy, c, cand[:2]]), rad)
                if length < best_len:
                    best, best_len = cand, length
        wp = best
    return TrackPlan(wp, "spiral", float(s), n, {"inset": a0, "rings": k_rings})


_BUILDERS = {"parallel": parallel_lines, "creeping": creeping_lines, "spiral": square_spiral}


def track_pattern(pattern: str, bounds: tuple[float, float, float, float],
                  footprint_width: float, footprint_length: float, min_turn_radius: float,
                  entry: Pose | None = None, overrun: float = 0.0,
                  shift: float = 0.0) -> TrackPlan:
    """Dispatch to :func:`parallel_lines`, :func:`creeping_lines` or :func:`square_spiral`."""
    try:
        build = _BUILDERS[pattern]
    except KeyError:
        raise ValueError(f"unknown pattern {pattern!r}; choose one of {PATTERNS}") from None
    return build(bounds, footprint_width, footprint_length, min_turn_radius, entry, overrun,
                 shift)


def half_patterns(pattern: str, half_bounds: tuple[float, float, float, float],
                  entries: list[Pose], footprint_width: float, footprint_length: float,
                  min_turn_radius: float, overrun: float = 0.0,
                  shift: float = 0.0) -> list[TrackPlan]:
    """One track per vehicle over a half; vehicle i takes strip i (left to right)."""
    tracks = split_tracks(half_bounds, len(entries))
    return [track_pattern(pattern, t, footprint_width, footprint_length, min_turn_radius, e,
                          overrun, shift)
            for t, e in zip(tracks, entries, strict=True)]
