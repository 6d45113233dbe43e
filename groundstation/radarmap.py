"""Probabilistic vessel map from radar revolutions: a log-odds occupancy grid.

Each cell c holds the log-odds l(c) = log(P(vessel in c) / (1 − P(vessel in c))). A revolution
with returns z_k (measurement spread σ_k) gives the cell the evidence

    e(c) = 1 − Π_k (1 − exp(−‖c − z_k‖² / (2 σ_k²)))

(σ_k: the return's measurement spread and a hull/motion spread in quadrature; the chance that
some return explains the cell), and the update, with forgetting γ so that moving vessels fade
from where they were,

    l(c) ← clip(γ l(c) + e(c) l_hit + (1 − e(c)) l_miss, l_min, l_max)

for the cells within radar range (cells out of range only decay). A vessel painted on most
revolutions climbs towards l_hit / (1 − γ); a false alarm, seen once, stays below the candidate
threshold; land gives clutter on every revolution and saturates (the coast mask handles it).
After ~30 s (12 revolutions) the probability map P = 1 / (1 + e^{−l}) is the paper's Fig. 4.

The map also keeps the returns (time, position, σ) so the candidate extraction can refine each
blob's position to the latest time (``groundstation.candidates``).

A revolution reaches the station as :class:`RadarReturns` (from the base radar's local-link
message, :class:`groundstation.local_wire.RadarScanMsg`): times, positions and spreads, no
truth. :class:`RadarBuffer` keeps the latest map's worth of them while the radar keeps turning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation import local_wire as op

__all__ = ["RadarReturns", "RadarBuffer", "RadarMap"]


@dataclass(frozen=True)
class RadarReturns:
    """One radar revolution's returns as the station knows them (k returns; no truth).

    The simulator's :class:`sitl.world.radar.RadarScan` converts itself into this
    (``RadarScan.returns()``), keeping its truth for the evaluation.
    """

    t0: float  #: the revolution's start [s]
    t: np.ndarray  #: (k,) time each return was painted [s]
    xy: np.ndarray  #: (k, 2) measured positions, local ENU [m]
    sigma_m: np.ndarray  #: (k,) each return's measurement spread [m]

    @classmethod
    def from_message(cls, msg: op.RadarScanMsg) -> RadarReturns:
        """The returns of one local-link radar message."""
        n = len(msg.t)
        xy = np.column_stack([msg.x, msg.y]) if n else np.zeros((0, 2))
        return cls(msg.t0, np.asarray(msg.t, float), xy, np.asarray(msg.sigma, float))

    def message(self) -> op.RadarScanMsg:
        """The local-link message carrying these returns (the radar's output)."""
        return op.RadarScanMsg(op.OPERATOR_VERSION, float(self.t0), self.t.tolist(),
                               self.xy[:, 0].tolist(), self.xy[:, 1].tolist(),
                               self.sigma_m.tolist())


class RadarBuffer:
    """The base radar's latest revolutions, enough for one map (``window`` of them).

    The radar keeps turning: a search asked for after the first map plans from the latest
    ``window`` revolutions. While a search waits for its first map (:attr:`keep_all`), none
    is dropped, so that revolutions received after the map cannot shift it.
    """

    def __init__(self, duration_s: float, scan_period_s: float) -> None:
        self.duration_s = duration_s
        self.period = scan_period_s
        #: revolutions in one radar map (radar.duration_s)
        self.window = max(1, math.ceil(duration_s / scan_period_s - 1e-9))
        self.scans: list[RadarReturns] = []
        self.received = 0  #: revolutions received
        self.keep_all = False

    def add(self, scan: RadarReturns) -> None:
        self.scans.append(scan)
        if not self.keep_all:
            del self.scans[:-(self.window + 2)]
        self.received += 1

    def first_map(self) -> tuple[list[RadarReturns], float]:
        """The first map's revolutions (those begun before ``radar.duration_s``) and its
        time (the end of the last of them; 0 with none)."""
        return self._map([sc for sc in self.scans if sc.t0 < self.duration_s - 1e-9])

    def latest_map(self) -> tuple[list[RadarReturns], float]:
        """The latest map's revolutions and its time; ValueError if fewer than a map's
        worth have been received (a station restarted)."""
        scans, t_map = self._map(self.scans)
        if len(scans) < self.window:
            wait = self.period * (self.window - len(scans))
            raise ValueError(
                f"the radar map is incomplete: {len(scans)} of {self.window} "
                f"revolutions received; ask again in {wait:.0f} s")
        return scans, t_map

    def _map(self, scans: list[RadarReturns]) -> tuple[list[RadarReturns], float]:
        scans = scans[-self.window:]
        return scans, (scans[-1].t0 + self.period if scans else 0.0)


class RadarMap:
    """Log-odds grid over ``bounds`` = (x_min, x_max, y_min, y_max) with square ``cell`` [m].

    Parameters
    ----------
    radar_xy, radar_range : the sensor's position and range (cells beyond it get no update).
    l_hit, l_miss : log-odds increments for full evidence and for none.
    decay : forgetting factor γ per revolution.
    l_min, l_max : clipping bounds of the log-odds.
    spread_m : extra spread added in quadrature to each return's σ_k: a hull tens of metres
        long, moving up to 3 m/s, paints a blob, not a point.
    """

    def __init__(self, bounds: tuple[float, float, float, float], cell: float = 10.0,
                 radar_xy: tuple[float, float] = (0.0, 0.0), radar_range: float = 3500.0,
                 l_hit: float = 1.4, l_miss: float = -0.2, decay: float = 0.95,
                 l_min: float = -4.0, l_max: float = 8.0, spread_m: float = 20.0):
        x0, x1, y0, y1 = bounds
        self.bounds = bounds
        self.cell = float(cell)
        self.nx = int(np.ceil((x1 - x0) / cell))
        self.ny = int(np.ceil((y1 - y0) / cell))
        self.xs = x0 + cell * (np.arange(self.nx) + 0.5)
        self.ys = y0 + cell * (np.arange(self.ny) + 0.5)
        self.logodds = np.zeros((self.ny, self.nx))
        self.l_hit, self.l_miss, self.decay = l_hit, l_miss, decay
        self.l_min, self.l_max = l_min, l_max
        self.spread_m = spread_m
        gx, gy = np.meshgrid(self.xs, self.ys)
        self.in_range = np.hypot(gx - radar_xy[0], gy - radar_xy[1]) <= radar_range
        self.n_updates = 0
        self.t_last = 0.0
        self._t: list[np.ndarray] = []
        self._xy: list[np.ndarray] = []
        self._sigma: list[np.ndarray] = []

    @property
    def probability(self) -> np.ndarray:
        """P(vessel in cell) = 1 / (1 + exp(−l)), shape (ny, nx), row j = ``ys[j]``."""
        return 1.0 / (1.0 + np.exp(-self.logodds))

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Column, row and in-grid mask of points ``xy`` (n, 2)."""
        x0, _, y0, _ = self.bounds
        pts = np.asarray(xy, float).reshape(-1, 2)
        i = np.floor((pts[:, 0] - x0) / self.cell).astype(np.int64)
        j = np.floor((pts[:, 1] - y0) / self.cell).astype(np.int64)
        ok = (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        return i, j, ok

    def evidence(self, xy: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """e(c) of one revolution's returns (see the module docstring)."""
        pts = np.asarray(xy, float).reshape(-1, 2)
        sig = np.hypot(np.asarray(sigma, float).reshape(-1), self.spread_m)
        sig = np.maximum(sig, self.cell / 2)
        log_miss = np.zeros((self.ny, self.nx))
        x0, x1, y0, y1 = self.bounds
        near = ((pts[:, 0] > x0 - 3 * sig) & (pts[:, 0] < x1 + 3 * sig)
                & (pts[:, 1] > y0 - 3 * sig) & (pts[:, 1] < y1 + 3 * sig))
        pts, sig = pts[near], sig[near]
        if len(pts) == 0:
            return log_miss
        w = int(np.ceil(3 * sig.max() / self.cell))
        off = np.arange(-w, w + 1)
        ci, cj, _ = self.cell_index(pts)
        ii = ci[:, None, None] + off[None, None, :]
        jj = cj[:, None, None] + off[None, :, None]
        ii, jj = np.broadcast_arrays(ii, jj)
        cx = self.bounds[0] + self.cell * (ii + 0.5)
        cy = self.bounds[2] + self.cell * (jj + 0.5)
        d2 = (cx - pts[:, 0, None, None]) ** 2 + (cy - pts[:, 1, None, None]) ** 2
        g = np.exp(-d2 / (2 * sig[:, None, None] ** 2))
        ok = (ii >= 0) & (ii < self.nx) & (jj >= 0) & (jj < self.ny) & (g > 1e-4)
        np.add.at(log_miss, (jj[ok], ii[ok]), np.log1p(-np.minimum(g[ok], 1 - 1e-9)))
        return 1.0 - np.exp(log_miss)

    def add(self, scan: RadarReturns) -> None:
        """Fold in one revolution's returns (:meth:`update`)."""
        self.update(scan.t, scan.xy, scan.sigma_m)

    def update(self, t: np.ndarray, xy: np.ndarray, sigma: np.ndarray) -> None:
        """Fold in one revolution: return times ``t``, positions ``xy``, spreads ``sigma``."""
        e = self.evidence(xy, sigma)
        upd = e * self.l_hit + (1.0 - e) * self.l_miss
        lo = self.decay * self.logodds
        self.logodds = np.where(self.in_range, np.clip(lo + upd, self.l_min, self.l_max), lo)
        self.n_updates += 1
        t = np.asarray(t, float).reshape(-1)
        if len(t):
            self.t_last = max(self.t_last, float(t.max()))
        self._t.append(t)
        self._xy.append(np.asarray(xy, float).reshape(-1, 2))
        self._sigma.append(np.asarray(sigma, float).reshape(-1))

    def returns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All returns folded in so far: times (k,), positions (k, 2), spreads (k,)."""
        if not self._t:
            return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
        return np.concatenate(self._t), np.vstack(self._xy), np.concatenate(self._sigma)

    def return_scans(self) -> np.ndarray:
        """Revolution index (0, 1, …) of each return of :meth:`returns`."""
        if not self._t:
            return np.zeros(0, np.int64)
        return np.concatenate([np.full(len(t), k) for k, t in enumerate(self._t)])
