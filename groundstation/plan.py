"""Mission plans: a strategy turned into per-vehicle waypoints per half, relays and metrics.

``make_plan(scenario, strategy)`` builds, for ``strategy`` in ``parallel | creeping | spiral``
(non-informed, all fixed-wings) or ``informed`` (radar map + MinMax mTSP, ``informed_fixed_wings``
of them):

* each fixed-wing's waypoints for half 0 (near) and half 1 (far), flyable with fillets of the
  minimum turn radius R; half h's list starts with the transit into it;
* the two relay configurations, the repositioning command between them, and its trigger;
* metrics: geometric coverage of the zone by the swept footprint, path lengths, the estimated
  time of the longest vehicle at cruise speed, and the coverage lower bound
  A / (W · V · n) (SPEC §9: 4 km² / (100 m · 25 m/s · 3) = 533 s).

Time estimates are flown length / V: no wind, constant airspeed, turns at R (SPEC §4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from albatross.scenario import Scenario, VesselPlacement
from groundstation.coverage import flyability_violations, path_length, swept_coverage
from groundstation.patterns import PATTERNS, Pose, TrackPlan, connect, half_patterns
from groundstation.relays import (
    MeshCheck,
    RelayConfiguration,
    RepositionCommand,
    RepositionTrigger,
    mesh_check,
    relay_configurations,
    reposition_command,
)

__all__ = ["STRATEGIES", "VehiclePlan", "PlanMetrics", "Plan", "make_plan", "start_poses",
           "relay_setup", "coverage_bound_s"]

STRATEGIES = PATTERNS + ("informed",)


@dataclass
class VehiclePlan:
    """One fixed-wing's plan: ``halves[h]`` is its (n, 2) waypoint list for half h."""

    id: str
    start: Pose
    halves: list[np.ndarray]
    #: index into ``halves[0]`` from which the vehicle reports "almost done" with half 0
    trigger_index: int = 0

    @property
    def waypoints(self) -> np.ndarray:
        """The whole path: start, half 0, half 1."""
        return np.vstack([self.start.xy[None, :]] + [h for h in self.halves if len(h)])

    def length(self, radius: float) -> float:
        return path_length(self.waypoints, radius)

    def half_length(self, h: int, radius: float) -> float:
        """Flown length up to the end of half ``h`` (from the start)."""
        parts = [self.start.xy[None, :]] + [x for x in self.halves[: h + 1] if len(x)]
        return path_length(np.vstack(parts), radius)


@dataclass
class PlanMetrics:
    coverage_pct: float
    longest_path_m: float
    est_time_s: float
    path_m: dict[str, float]
    half0_time_s: dict[str, float]
    bound_s: float
    trigger_time_s: float
    relay_transit_s: float
    mesh: list[MeshCheck]
    flyable: bool
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "coverage_pct": round(self.coverage_pct, 3),
            "longest_path_m": round(self.longest_path_m, 1),
            "est_time_s": round(self.est_time_s, 1),
            "bound_s": round(self.bound_s, 1),
            "path_m": {k: round(v, 1) for k, v in self.path_m.items()},
            "half0_time_s": {k: round(v, 1) for k, v in self.half0_time_s.items()},
            "reposition_trigger_s": round(self.trigger_time_s, 1),
            "relay_transit_s": round(self.relay_transit_s, 1),
            "mesh": [{"half": h, "linked_pct": round(100 * m.linked_fraction, 3),
                      "max_first_hop_m": round(m.max_first_hop, 1),
                      "max_mesh_hop_m": round(m.max_mesh_hop, 1), "max_hops": m.max_hops}
                     for h, m in enumerate(self.mesh)],
            "flyable": self.flyable,
            **self.extra,
        }


@dataclass
class Plan:
    strategy: str
    scenario: Scenario
    vehicles: list[VehiclePlan]
    relays: list[RelayConfiguration]
    reposition: RepositionCommand
    trigger: RepositionTrigger
    metrics: PlanMetrics
    #: informed strategy only: the radar map, candidates, clusters, true vessels
    informed: dict = field(default_factory=dict)


def coverage_bound_s(scenario: Scenario, n_vehicles: int) -> float:
    """Lower bound on the coverage time: A / (W · V · n) [s]."""
    return scenario.zone.area / (scenario.camera.footprint_width * scenario.fixed_wing.speed_mps
                                 * n_vehicles)


def start_poses(scenario: Scenario, n: int) -> list[Pose]:
    """Take-off poses: the runway centre, heading north (towards the zone)."""
    return [Pose.make(scenario.runway.x, scenario.runway.y, 0.0, 1.0) for _ in range(n)]


def relay_setup(scenario: Scenario) -> tuple[list[RelayConfiguration], RepositionCommand,
                                             list[MeshCheck]]:
    """The two relay configurations, the move between them and their mesh checks."""
    s = scenario
    halves = [s.zone.half(0), s.zone.half(1)]
    cfgs = relay_configurations(halves, s.fleet.base_station, s.fleet.relays,
                                s.relays.spacing_m, s.radio.range_m, s.relays.altitude_m,
                                s.fixed_wing.altitude_m)
    cmd = reposition_command(cfgs[0], cfgs[1], s.relays.speed_mps)
    checks = [mesh_check(c.xyz(), s.fleet.base_station, halves[c.half], s.radio.range_m,
                         s.fixed_wing.altitude_m) for c in cfgs]
    return cfgs, cmd, checks


def _with_transit(entry: Pose, track: TrackPlan, radius: float) -> np.ndarray:
    c = connect(entry, track.entry, radius)
    return np.vstack([c, track.waypoints]) if len(c) else track.waypoints


def _pattern_vehicles(s: Scenario, pattern: str) -> list[VehiclePlan]:
    ids = s.fleet.fixed_wings
    rad = s.fixed_wing.min_turn_radius
    w, ln = s.camera.footprint_width, s.camera.footprint_length
    starts = start_poses(s, len(ids))
    entries = starts
    halves_wp: list[list[np.ndarray]] = [[] for _ in ids]
    for h in (0, 1):
        tracks = half_patterns(pattern, s.zone.half(h), entries, w, ln, rad)
        nxt = []
        for i, (e, t) in enumerate(zip(entries, tracks, strict=True)):
            halves_wp[i].append(_with_transit(e, t, rad))
            nxt.append(t.exit)
        entries = nxt
    return [VehiclePlan(i, st, hw) for i, st, hw in zip(ids, starts, halves_wp, strict=True)]


def _finish(s: Scenario, strategy: str, vehicles: list[VehiclePlan],
            informed: dict | None = None, extra: dict | None = None) -> Plan:
    rad = s.fixed_wing.min_turn_radius
    v = s.fixed_wing.speed_mps
    cfgs, cmd, checks = relay_setup(s)
    trigger = RepositionTrigger(cmd.transit_s)
    paths = {p.id: p.length(rad) for p in vehicles}
    half0 = {p.id: p.half_length(0, rad) / v for p in vehicles}
    for p in vehicles:
        # first waypoint of half 0 from which the remaining half-0 time is ≤ the lead time
        wp = np.vstack([p.start.xy[None, :], p.halves[0]])
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
        remaining = (cum[-1] - cum) / v
        idx = int(np.argmax(remaining <= trigger.lead_time_s))
        p.trigger_index = max(idx - 1, 0)
    _, frac = swept_coverage([p.waypoints for p in vehicles], rad, s.camera.footprint_width,
                             s.camera.footprint_length, s.zone.bounds())
    longest = max(paths.values())
    flyable = all(not flyability_violations(p.waypoints, rad) for p in vehicles)
    metrics = PlanMetrics(
        coverage_pct=100.0 * frac,
        longest_path_m=longest,
        est_time_s=longest / v,
        path_m=paths,
        half0_time_s=half0,
        bound_s=coverage_bound_s(s, len(vehicles)),
        trigger_time_s=max(max(half0.values()) - trigger.lead_time_s, 0.0),
        relay_transit_s=cmd.transit_s,
        mesh=checks,
        flyable=flyable,
        extra=extra or {},
    )
    return Plan(strategy, s, vehicles, cfgs, cmd, trigger, metrics, informed or {})


def make_plan(scenario: Scenario, strategy: str, rng: np.random.Generator | None = None,
              vessels: list[VesselPlacement] | None = None) -> Plan:
    """Build the plan of ``strategy`` for ``scenario``.

    ``rng`` and ``vessels`` matter only to ``informed``: the radar scans the vessels (placed
    from ``rng`` when not given) and the mTSP restarts draw from ``rng``.
    """
    if strategy in PATTERNS:
        return _finish(scenario, strategy, _pattern_vehicles(scenario, strategy))
    if strategy == "informed":
        from groundstation.informed import informed_vehicles

        rng = rng if rng is not None else np.random.default_rng(scenario.seed)
        vehicles, info, extra = informed_vehicles(scenario, rng, vessels)
        return _finish(scenario, strategy, vehicles, info, extra)
    raise ValueError(f"unknown strategy {strategy!r}; choose one of {STRATEGIES}")
