"""The sea of a mission: its vessels on the move, and the base radar that scans them.

One :class:`Sea` and one :class:`BaseRadar` per mission, drawn from the mission's seed: the
in-process world (:class:`sitl.world.mesh_world.MeshWorld`) steps them as it runs, and the
offline plan of a layout (:func:`sitl.missions.plan_truth.simulated_informed_plan`) steps the
very same objects on the same schedule, so that ``albatross plan`` shows the informed plan a
mission of that seed flies.

* :class:`Sea`: the vessels (appearances drawn from ``[seed, 29]``), each moved once a second
  from t = 1 s on (:func:`sitl.world.vessels.step_vessel`, headings from ``[seed, 23]``),
  turning back at the edge of the scenario's ``vessel_bounds()`` (the zone, by default);
* :class:`BaseRadar`: a revolution every ``radar.scan_period_s`` from t = 0 on
  (:class:`sitl.world.radar.ShipRadar`, noise from ``[seed, 13]``), of the vessels where the
  sea has them when the revolution starts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from albatross.scenario import Scenario, VesselPlacement
from sitl.world.radar import RadarScan, ShipRadar, hull_lengths
from sitl.world.vessels import Vessel, sample_appearance, step_vessel

__all__ = ["Sea", "BaseRadar"]

#: Slack on the schedule's comparisons: a lockstep clock sums its steps in floating point.
_EPS = 1e-9


class Sea:
    """The vessels of ``placements`` (same order), moved once a second from t = 1 s on,
    kept within ``bounds`` (x_min, x_max, y_min, y_max; None: free to sail anywhere) and,
    so kept, off ``land`` (a polygon)."""

    def __init__(self, placements: Sequence[VesselPlacement], seed: int,
                 bounds: tuple[float, float, float, float] | None = None,
                 land: np.ndarray | None = None) -> None:
        rng = np.random.default_rng([seed, 29])
        self.vessels = [Vessel(p.letter, p.x, p.y, p.heading, p.speed,
                               sample_appearance(p.letter, rng)) for p in placements]
        self._rng = np.random.default_rng([seed, 23])
        self._next_s = 1.0  #: when the next one-second move is due
        self.bounds, self.land = bounds, land

    def advance(self, t: float) -> None:
        """Make every one-second move due by time ``t``."""
        while t + _EPS >= self._next_s:
            for v in self.vessels:
                step_vessel(v, 1.0, self._rng, bounds=self.bounds, land=self.land)
            self._next_s += 1.0

    def placements(self) -> list[VesselPlacement]:
        """The vessels now, as placements (the target first, as laid out)."""
        return [VesselPlacement(v.letter, v.x, v.y, v.heading, v.speed, k == 0)
                for k, v in enumerate(self.vessels)]


class BaseRadar:
    """The base radar of ``scenario``: a revolution every ``scan_period_s`` from t = 0 on."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        p = scenario.radar
        self.radar = ShipRadar(p, scenario.coast_polygon)
        self.period_s = p.scan_period_s
        self._rng = np.random.default_rng([seed, 13])
        self._hulls = hull_lengths()
        self._reference_m = p.reference_length_m
        self.next_t0 = 0.0  #: when the next revolution starts
        self.revolutions = 0  #: revolutions made

    def due(self, t: float) -> bool:
        """Whether a revolution starts by time ``t``."""
        return t + _EPS >= self.next_t0

    def revolve(self, vessels: Sequence[Vessel]) -> RadarScan:
        """The revolution starting at :attr:`next_t0`, of ``vessels`` where they are then."""
        hd = np.array([v.heading for v in vessels], float)
        sp = np.array([v.speed for v in vessels], float)
        xy = np.array([[v.x, v.y] for v in vessels], float).reshape(-1, 2)
        vel = (sp[:, None] * np.stack([np.sin(hd), np.cos(hd)], axis=1)).reshape(-1, 2)
        lengths = np.array([self._hulls.get(v.letter, self._reference_m) for v in vessels],
                           float)
        scan = self.radar.scan(self.next_t0, xy, vel, lengths, hd, self._rng)
        self.next_t0 += self.period_s
        self.revolutions += 1
        return scan
