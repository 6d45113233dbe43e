"""Flyability and swept-footprint coverage of waypoint paths flown with fillets.

A fixed-wing follows a waypoint list as straight lines joined by *fillets*: at waypoint w_i it
turns on the circle of radius R tangent to both segments (Beard & McLain ch. 11, the same model
as ``companion.pathmanager``). With unit directions q_{i-1}, q_i and the heading change
Δχ_i = acos(q_{i-1}ᵀ q_i), the turn starts and ends at the tangent distance

    t_i = R tan(Δχ_i / 2)

from w_i and lasts R Δχ_i of arc. A path is *flyable* when every segment is long enough for the
turns at both of its ends, ‖w_{i+1} − w_i‖ ≥ t_i + t_{i+1}, and no turn reverses the heading.
Its flown length is

    ℓ = Σ_i ‖w_{i+1} − w_i‖ − Σ_i 2 t_i + Σ_i R Δχ_i.

Coverage is checked geometrically, and conservatively: only the straight parts of the flown
path image the sea (a banked camera is not trusted). Along a straight part from a to b with unit
direction u and left normal n, the footprint (width W across track, length L along track,
centred on the vehicle) sweeps the rectangle

    { p : −L/2 ≤ (p − a)ᵀu ≤ ‖b − a‖ + L/2,  |(p − a)ᵀn| ≤ W/2 }.

A zone point is covered when some swept rectangle contains it; the check samples the zone on a
regular grid including its boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "FlownPath",
    "flown_path",
    "path_length",
    "flyability_violations",
    "is_flyable",
    "coverage_grid",
    "swept_coverage",
    "uncovered_points",
    "first_seen_s",
    "fold_into",
]


def _cat(*parts: object) -> np.ndarray:
    """Concatenate scalars and 1-D arrays (a cheaper ``np.r_``)."""
    return np.concatenate([np.atleast_1d(p) for p in parts])

_EPS = 1e-6
#: largest heading change a fillet may make [rad]; a reversal needs a U-turn of two corners
MAX_TURN = np.deg2rad(175.0)


@dataclass(frozen=True)
class FlownPath:
    """The path a fillet follower flies through ``waypoints``.

    Attributes
    ----------
    straights : (k, 2, 2) array
        Straight parts ``[a, b]`` actually flown (segments trimmed by the tangent distances).
    turns : (m,) array
        Heading change Δχ at each interior waypoint [rad].
    tangents : (m,) array
        Tangent distance t = R tan(Δχ/2) at each interior waypoint [m].
    directions : (k, 2) array
        Unit direction of each segment.
    length : float
        Flown length ℓ [m].
    """

    straights: np.ndarray
    directions: np.ndarray
    turns: np.ndarray
    tangents: np.ndarray
    length: float


def _as_xy(waypoints: np.ndarray) -> np.ndarray:
    w = np.asarray(waypoints, float)
    if w.ndim != 2 or w.shape[1] < 2:
        raise ValueError("waypoints must be an (n, 2) array")
    w = w[:, :2]
    if len(w) > 1:
        keep = _cat(True, np.linalg.norm(np.diff(w, axis=0), axis=1) > _EPS)
        w = w[keep]
    return w


def flown_path(waypoints: np.ndarray, radius: float) -> FlownPath:
    """Geometry of the filleted path through ``waypoints`` with turn radius ``radius``.

    Consecutive duplicate waypoints are dropped. Segments too short for their fillets give
    negative-length straights, clipped to zero here; :func:`flyability_violations` reports them.
    """
    w = _as_xy(waypoints)
    if len(w) < 2:
        return FlownPath(np.zeros((0, 2, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0), 0.0)
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    q = seg / seg_len[:, None]
    cosang = np.clip((q[:-1] * q[1:]).sum(axis=1), -1.0, 1.0)
    turns = np.arccos(cosang)
    tangents = radius * np.tan(np.minimum(turns, MAX_TURN) / 2.0)
    t_start = _cat(0.0, tangents)
    t_end = _cat(tangents, 0.0)
    a = w[:-1] + q * t_start[:, None]
    straight_len = np.maximum(seg_len - t_start - t_end, 0.0)
    b = a + q * straight_len[:, None]
    length = float(seg_len.sum() - 2 * tangents.sum() + radius * turns.sum())
    return FlownPath(np.stack([a, b], axis=1), q, turns, tangents, length)


def path_length(waypoints: np.ndarray, radius: float) -> float:
    """Flown length ℓ [m] of the filleted path (see module docstring)."""
    return flown_path(waypoints, radius).length


def flyability_violations(waypoints: np.ndarray, radius: float) -> list[str]:
    """Reasons the path cannot be flown with fillets of radius ``radius`` (empty if flyable)."""
    w = _as_xy(waypoints)
    if len(w) < 3:
        return []
    fp = flown_path(w, radius)
    out: list[str] = []
    for i, turn in enumerate(fp.turns):
        if turn > MAX_TURN:
            out.append(f"waypoint {i + 1}: heading reversal ({np.degrees(turn):.0f}°)")
    seg_len = np.linalg.norm(np.diff(w, axis=0), axis=1)
    t = _cat(0.0, fp.tangents, 0.0)
    need = t[:-1] + t[1:]
    for i in np.flatnonzero(seg_len + 1e-6 < need):
        out.append(f"segment {i}->{i + 1}: {seg_len[i]:.1f} m < {need[i]:.1f} m needed by "
                   f"its fillets at R = {radius:.1f} m")
    return out


def is_flyable(waypoints: np.ndarray, radius: float) -> bool:
    """True when every fillet of radius ``radius`` fits (see :func:`flyability_violations`)."""
    return not flyability_violations(waypoints, radius)


def coverage_grid(bounds: tuple[float, float, float, float],
                  resolution: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of the box ``(x_min, x_max, y_min, y_max)``, boundary included."""
    x0, x1, y0, y1 = bounds
    nx = int(np.ceil((x1 - x0) / resolution)) + 1
    ny = int(np.ceil((y1 - y0) / resolution)) + 1
    return np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)


def swept_coverage(paths: list[np.ndarray], radius: float, footprint_width: float,
                   footprint_length: float, bounds: tuple[float, float, float, float],
                   resolution: float = 5.0) -> tuple[np.ndarray, float]:
    """Coverage of the box ``bounds`` by the footprints swept along the straight parts.

    Parameters
    ----------
    paths : list of (n, 2) arrays
        Waypoint lists, one per vehicle (or per leg), each flown with fillets of ``radius``.
    footprint_width, footprint_length : float
        Camera footprint across and along track [m], centred on the vehicle.
    bounds : (x_min, x_max, y_min, y_max)
        The region to check.
    resolution : float
        Grid step [m]; the grid includes the boundary.

    Returns
    -------
    covered : (ny, nx) bool array
        Row j, column i is the point (xs[i], ys[j]) of :func:`coverage_grid`.
    fraction : float
        Covered fraction of the grid points, in [0, 1].
    """
    xs, ys = coverage_grid(bounds, resolution)
    covered = np.zeros((len(ys), len(xs)), bool)
    hw, hl = footprint_width / 2.0 + _EPS, footprint_length / 2.0 + _EPS
    for wp in paths:
        fp = flown_path(wp, radius)
        for (a, b), u in zip(fp.straights, fp.directions, strict=True):
            ln = float(np.hypot(*(b - a)))
            n = np.array([-u[1], u[0]])
            # corners of the swept rectangle → index window of the grid
            corners = np.array([a - hl * u - hw * n, a - hl * u + hw * n,
                                b + hl * u - hw * n, b + hl * u + hw * n])
            i0, i1 = np.searchsorted(xs, [corners[:, 0].min(), corners[:, 0].max()])
            j0, j1 = np.searchsorted(ys, [corners[:, 1].min(), corners[:, 1].max()])
            i1, j1 = min(i1 + 1, len(xs)), min(j1 + 1, len(ys))
            if i0 >= i1 or j0 >= j1:
                continue
            px = xs[i0:i1][None, :] - a[0]
            py = ys[j0:j1][:, None] - a[1]
            along = px * u[0] + py * u[1]
            across = px * n[0] + py * n[1]
            inside = (along >= -hl) & (along <= ln + hl) & (np.abs(across) <= hw)
            covered[j0:j1, i0:i1] |= inside
    return covered, float(covered.mean())


def uncovered_points(covered: np.ndarray, bounds: tuple[float, float, float, float],
                     resolution: float = 5.0) -> np.ndarray:
    """The grid points left uncovered, as an (k, 2) array (for reports and plots)."""
    xs, ys = coverage_grid(bounds, resolution)
    j, i = np.nonzero(~covered)
    return np.stack([xs[i], ys[j]], axis=1)


def fold_into(xy: np.ndarray, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """Points ``xy`` (n, 2) of a straight track folded into ``bounds`` (x_min, x_max, y_min,
    y_max): the track mirrored at each edge it crosses, as a body that turns back there."""
    x0, x1, y0, y1 = bounds
    out = np.array(xy, float, copy=True)
    for c, lo, hi in ((0, x0, x1), (1, y0, y1)):
        w = hi - lo
        if w > 0:
            out[:, c] = lo + w - np.abs(np.mod(out[:, c] - lo, 2 * w) - w)
    return out


def first_seen_s(paths: list[np.ndarray], radius: float, footprint_width: float,
                 footprint_length: float, speed: float, target_xy: np.ndarray,
                 target_vel: np.ndarray, t_start: float = 0.0, t_target: float = 0.0,
                 step_m: float = 10.0, ahead: float = 0.0,
                 bounds: tuple[float, float, float, float] | None = None) -> float:
    """Earliest time [s] a footprint covers a target moving at constant velocity.

    The vehicles fly ``paths`` (fillets of ``radius``) at ``speed`` from time ``t_start``; the
    target is at ``target_xy`` at time ``t_target`` and moves at ``target_vel``. Only straight
    parts image (as in :func:`swept_coverage`); they are sampled every ``step_m`` metres.
    The footprint is centred ``ahead`` metres in front of the vehicle (0: the planners'
    convention, centred on it; a forward-looking camera sees a rectangle further on). With
    ``bounds`` (x_min, x_max, y_min, y_max) the target's straight track is folded back at
    their edges, as a vessel that keeps to the zone turns back at them.
    Returns ``inf`` if no footprint ever covers it.
    """
    p0 = np.asarray(target_xy, float)[:2]
    v = np.asarray(target_vel, float)[:2]
    best = np.inf
    hw, hl = footprint_width / 2.0, footprint_length / 2.0
    for wp in paths:
        fp = flown_path(wp, radius)
        if len(fp.straights) == 0:
            continue
        lens = np.linalg.norm(fp.straights[:, 1] - fp.straights[:, 0], axis=1)
        arcs = _cat(radius * fp.turns, 0.0)[: len(lens)]
        s0 = _cat(0.0, np.cumsum(lens + arcs)[:-1])
        for (a, _), u, ln, s in zip(fp.straights, fp.directions, lens, s0, strict=True):
            k = np.arange(0.0, ln + step_m, step_m)
            k = np.minimum(k, ln)
            tau = t_start + (s + k) / speed
            pos = a + k[:, None] * u
            tgt = p0 + (tau - t_target)[:, None] * v
            if bounds is not None:
                tgt = fold_into(tgt, bounds)
            d = tgt - pos
            along = d @ u - ahead
            across = d @ np.array([-u[1], u[0]])
            hit = (np.abs(along) <= hl) & (np.abs(across) <= hw)
            if hit.any():
                best = min(best, float(tau[np.argmax(hit)]))
                break
    return best
