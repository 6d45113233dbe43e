"""Scanning marine radar on a USV docked at the base (SPEC §7, the paper's section III-B).

The antenna turns once every ``scan_period_s``; a target at bearing β (clockwise from north) is
painted at ``t0 + T β / 2π`` of the revolution starting at t0. Each revolution yields:

* **vessel returns** — a vessel of hull length L within ``range_m`` is detected with
  P_d(L) = min(0.98, 1 − (1 − p_d)^(L / L_ref)); the return comes from a point drawn uniformly
  along its hull, and is measured in polar form with noise: r̃ = r + N(0, σ_r²),
  β̃ = β + N(0, σ_β²);
* **false alarms** — a Poisson number (mean ``false_alarms_per_scan``) of returns uniform in area
  over the radar disc;
* **land clutter** — a Poisson number (mean ``clutter_per_km2`` × land area in range) of returns
  uniform over the coast polygon within range.

Vessels move between and during revolutions with the kinematics of
``sitl.world.vessels.step_vessel``
(straight at their speed, heading on a slow random walk). Hull lengths come from
``sitl.world.vessels.VESSEL_TYPES`` when it loads, otherwise ``reference_length_m`` for every type.
All randomness comes from the passed ``numpy.random.Generator``.

A revolution keeps its truth (which vessel, false alarm or clutter each return is) for the
evaluation; what the radar outputs, and the ground station receives, is
:meth:`RadarScan.returns` (:class:`groundstation.radarmap.RadarReturns`), carried over the
base's local link as :meth:`RadarScan.message`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from albatross.scenario import Radar, Scenario, VesselPlacement, point_in_polygon
from groundstation import local_wire as op
from groundstation.radarmap import RadarReturns
from sitl.world.vessels import turn_back

__all__ = ["RadarScan", "ShipRadar", "simulate_radar", "detection_probability",
           "SOURCE_FALSE_ALARM", "SOURCE_CLUTTER"]

SOURCE_FALSE_ALARM = -1
SOURCE_CLUTTER = -2


def hull_lengths() -> dict[str, float]:
    """Per vessel type, the hull length the radar sees (the vessel types' data; empty
    without it, when every type reflects as ``radar.reference_length_m``)."""
    try:
        from sitl.world.vessels import VESSEL_TYPES
    except Exception:  # the appearance data is optional for the radar
        return {}
    return {k: float(v.length_m) for k, v in VESSEL_TYPES.items()}


def detection_probability(length_m: np.ndarray, p_detect: float,
                          reference_length_m: float) -> np.ndarray:
    """P_d(L) = min(0.98, 1 − (1 − p_d)^(L / L_ref)): a longer hull is a bigger reflector."""
    ratio = np.asarray(length_m, float) / reference_length_m
    return np.minimum(0.98, 1.0 - (1.0 - p_detect) ** ratio)


@dataclass(frozen=True)
class RadarScan:
    """One revolution's returns (all arrays of equal length k).

    ``source`` is ground truth for evaluation only (vessel index, or SOURCE_FALSE_ALARM /
    SOURCE_CLUTTER); the ground station never reads it.
    """

    t0: float
    t: np.ndarray
    range_m: np.ndarray
    bearing: np.ndarray
    xy: np.ndarray
    sigma_m: np.ndarray
    source: np.ndarray

    def returns(self) -> RadarReturns:
        """What the radar outputs of this revolution: times, positions, spreads (no truth)."""
        return RadarReturns(self.t0, self.t, self.xy, self.sigma_m)

    def message(self) -> op.RadarScanMsg:
        """This revolution's output as the base's local link carries it to the station."""
        return self.returns().message()


class ShipRadar:
    """The radar of ``params`` at its position, seeing the land polygon ``coast``."""

    def __init__(self, params: Radar, coast: np.ndarray, land_resolution: float = 10.0):
        self.p = params
        self.origin = np.array([params.x, params.y], float)
        poly = np.asarray(coast, float).reshape(-1, 2)
        self._land = np.zeros((0, 2))
        self.land_area_km2 = 0.0
        self._res = land_resolution
        if len(poly) >= 3:
            x0, y0 = poly.min(axis=0)
            x1, y1 = poly.max(axis=0)
            gx, gy = np.meshgrid(np.arange(x0, x1, land_resolution) + land_resolution / 2,
                                 np.arange(y0, y1, land_resolution) + land_resolution / 2)
            cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
            inside = point_in_polygon(cells, poly)
            inside &= np.hypot(*(cells - self.origin).T) <= params.range_m
            self._land = cells[inside]
            self.land_area_km2 = len(self._land) * land_resolution**2 / 1e6

    def _polar(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = xy - self.origin
        return np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 0], d[:, 1]) % (2 * math.pi)

    def scan(self, t0: float, vessel_xy: np.ndarray, vessel_vel: np.ndarray,
             lengths: np.ndarray, headings: np.ndarray, rng: np.random.Generator) -> RadarScan:
        """One revolution starting at ``t0``; vessels at ``vessel_xy`` moving at ``vessel_vel``
        (m/s, ENU) at t0, hull ``lengths`` along ``headings`` (rad, cw from north)."""
        p = self.p
        period = p.scan_period_s
        sig_b = math.radians(p.bearing_sigma_deg)
        xy = np.asarray(vessel_xy, float).reshape(-1, 2)
        _, b0 = self._polar(xy)
        dt = period * b0 / (2 * math.pi)
        pos = xy + np.asarray(vessel_vel, float).reshape(-1, 2) * dt[:, None]
        rng_v, brg_v = self._polar(pos)
        pd = detection_probability(lengths, p.p_detect, p.reference_length_m)
        hit = (rng_v <= p.range_m) & (rng.random(len(pos)) < pd)
        along = rng.uniform(-0.5, 0.5, len(pos)) * np.asarray(lengths, float)
        hd = np.asarray(headings, float)
        pt = pos + along[:, None] * np.stack([np.sin(hd), np.cos(hd)], axis=1)
        r_true, b_true = self._polar(pt[hit])
        src = [np.flatnonzero(hit)]
        ts = [t0 + dt[hit]]
        r_list, b_list = [r_true], [b_true]
        # false alarms: uniform in area over the disc
        n_fa = rng.poisson(p.false_alarms_per_scan)
        r_fa = p.range_m * np.sqrt(rng.random(n_fa))
        b_fa = rng.uniform(0, 2 * math.pi, n_fa)
        r_list.append(r_fa)
        b_list.append(b_fa)
        src.append(np.full(n_fa, SOURCE_FALSE_ALARM))
        ts.append(t0 + period * b_fa / (2 * math.pi))
        # land clutter: uniform over the land cells in range
        if len(self._land):
            n_cl = rng.poisson(p.clutter_per_km2 * self.land_area_km2)
            cells = self._land[rng.integers(len(self._land), size=n_cl)]
            cells = cells + rng.uniform(-self._res / 2, self._res / 2, cells.shape)
            r_cl, b_cl = self._polar(cells)
            r_list.append(r_cl)
            b_list.append(b_cl)
            src.append(np.full(n_cl, SOURCE_CLUTTER))
            ts.append(t0 + period * b_cl / (2 * math.pi))
        r = np.concatenate(r_list)
        b = np.concatenate(b_list)
        # measurement noise (polar)
        r_m = np.maximum(r + rng.normal(0.0, p.range_sigma_m, len(r)), 0.0)
        b_m = (b + rng.normal(0.0, sig_b, len(b))) % (2 * math.pi)
        xy_m = self.origin + np.stack([r_m * np.sin(b_m), r_m * np.cos(b_m)], axis=1)
        sigma = np.sqrt(p.range_sigma_m**2 + (r_m * sig_b) ** 2)
        return RadarScan(t0, np.concatenate(ts), r_m, b_m, xy_m, sigma,
                         np.concatenate(src).astype(np.int64))


def simulate_radar(scenario: Scenario, vessels: list[VesselPlacement],
                   rng: np.random.Generator, duration_s: float | None = None,
                   turn_sigma_rad_s: float = 0.02
                   ) -> tuple[list[RadarScan], list[VesselPlacement]]:
    """Scan for ``duration_s`` (default ``radar.duration_s``) while the vessels move.

    Returns the revolutions and the vessels' states at the end of the scanning.
    """
    p = scenario.radar
    radar = ShipRadar(p, scenario.coast_polygon)
    bounds = scenario.vessel_bounds()
    lengths_by_type = hull_lengths()
    lengths = np.array([lengths_by_type.get(v.letter, p.reference_length_m) for v in vessels])
    xy = np.array([[v.x, v.y] for v in vessels], float).reshape(-1, 2)
    hd = np.array([v.heading for v in vessels], float)
    sp = np.array([v.speed for v in vessels], float)
    duration = p.duration_s if duration_s is None else duration_s
    n_scans = max(int(round(duration / p.scan_period_s)), 1)
    scans = []
    for k in range(n_scans):
        vel = sp[:, None] * np.stack([np.sin(hd), np.cos(hd)], axis=1)
        scans.append(radar.scan(k * p.scan_period_s, xy, vel, lengths, hd, rng))
        # advance one revolution (same kinematics as sitl.world.vessels.step_vessel)
        dt = p.scan_period_s
        hd = (hd + rng.normal(0.0, turn_sigma_rad_s * math.sqrt(dt), len(hd))) % (2 * math.pi)
        if bounds is not None:
            hd = turn_back(xy[:, 0], xy[:, 1], hd, sp * dt, bounds, scenario.coast_polygon)
        xy = xy + sp[:, None] * np.stack([np.sin(hd), np.cos(hd)], axis=1) * dt
    final = [VesselPlacement(v.letter, float(x), float(y), float(h), v.speed, v.target)
             for v, (x, y), h in zip(vessels, xy, hd, strict=True)]
    return scans, final
