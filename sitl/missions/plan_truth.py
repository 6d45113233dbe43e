"""Plans against the vessels' truth: the harness's side of planning.

The ground station plans from what it receives (:mod:`groundstation.planner`: the radar's
revolutions, never the vessels). What a plan achieves depends on where the vessels really
are, which only the simulation knows:

* :func:`simulated_informed_plan` is the informed plan a mission of that seed flies: the
  mission's own sea and base radar (:mod:`sitl.world.sea`, stepped on the world's schedule)
  feed a :class:`groundstation.station.GroundStation` asked for the search at t = 0, which
  plans at the map time as the mission's station does (the fixed-wings flying their scan
  legs meanwhile, ``fleet.scan_legs``): ``albatross plan`` shows what will be flown;
* :func:`plan_truth` scores a plan against the truth (:class:`PlanTruth`): when its
  footprint first covers the target (the planning footprint, and our measured camera +
  detector footprint, which predicts a flown mission's first detection, docs/missions.md),
  and, informed, how its radar candidates match the vessels;
* :func:`plan_for_layout` is both for a strategy and a layout (``albatross plan``, the
  benchmarks).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from albatross.scenario import Scenario, VesselPlacement
from companion.bus import MemoryHub
from companion.detector_config import Footprint, load_footprint
from companion.mesh import MeshNode, MeshRouter
from groundstation import local_wire as op
from groundstation.candidates import CandidateMatch, match_candidates
from groundstation.coverage import first_seen_s
from groundstation.planner import (
    PATTERNS,
    STRATEGIES,
    Plan,
    VehiclePlan,
    make_plan,
)
from groundstation.station import GroundStation
from sitl.world.sea import BaseRadar, Sea

__all__ = ["PlanTruth", "plan_truth", "target_seen_s", "simulated_informed_plan",
           "plan_for_layout"]


@cache
def _camera() -> Footprint:
    """The shipped measured footprint, read once per process (every plan reports with it)."""
    return load_footprint()


def target_seen_s(s: Scenario, vehicles: list[VehiclePlan], target: VesselPlacement | None,
                  t_start: float, t_target: float, camera: Footprint | None = None
                  ) -> float | None:
    """When a footprint first covers the (moving) ``target``, from the start of the search.

    The vehicles fly their paths from ``t_start``; the target is at its placement at
    ``t_target`` and goes on straight at its speed (turning back at the zone's edge
    where the scenario's vessels keep to it, ``vessels.keep_in_zone``). The planning
    footprint of the scenario (centred on the vehicle), or with ``camera`` a measured
    camera + detector footprint (``width_m`` × ``length_m``, from ``near_m`` ahead).
    None: never (or no target).
    """
    if target is None:
        return None
    vel = target.speed * np.array([np.sin(target.heading), np.cos(target.heading)])
    if camera is None:
        w, ln, ahead = s.camera.footprint_width, s.camera.footprint_length, 0.0
    else:
        w, ln, ahead = camera.width_m, camera.length_m, camera.near_m + camera.length_m / 2
    t = first_seen_s([p.waypoints for p in vehicles], s.fixed_wing.min_turn_radius, w, ln,
                     s.fixed_wing.speed_mps, np.array([target.x, target.y]), vel,
                     t_start=t_start, t_target=t_target, ahead=ahead,
                     bounds=s.vessel_bounds())
    return None if not np.isfinite(t) else t


@dataclass(frozen=True)
class PlanTruth:
    """A plan scored against the vessels' truth (:func:`plan_truth`)."""

    vessels: tuple[VesselPlacement, ...]  #: the truth it was scored against
    target_seen_s: float | None  #: the planning footprint first covers the target
    target_seen_camera_s: float | None  #: our measured camera footprint first does
    #: informed: the radar candidates against the vessels at the map time
    match: CandidateMatch | None = None

    def as_dict(self) -> dict:
        """The figures, as ``albatross plan --json`` reports them beside the plan's."""
        out: dict = {}
        m = self.match
        if m is not None:
            out.update({"false_candidates": m.false_candidates,
                        "vessels_found": int(m.found.sum()), "vessels": len(self.vessels),
                        "candidate_error_m_max": round(float(m.error_m.max()), 1)
                        if len(self.vessels) else None})
        out.update({"target_seen_s": self.target_seen_s,
                    "target_seen_camera_s": self.target_seen_camera_s})
        return out


def plan_truth(plan: Plan, vessels: Sequence[VesselPlacement],
               camera: Footprint | None = None, t_start: float | None = None) -> PlanTruth:
    """Score ``plan`` against ``vessels``, their truth when its routes begin: a pattern's
    at the start of the search (t = 0), an informed plan's at its map time
    (``plan.informed.t_map``).

    ``camera``: the measured footprint to predict the first detection with (default: the
    shipped one). ``t_start``: when the vehicles start flying the plan's paths (default: 0
    for a pattern and for an informed plan with scan legs, which begin at take-off; else
    the map time).
    """
    info = plan.informed
    target = next((v for v in vessels if v.target), None)
    t_map = info.t_map if info is not None else 0.0
    if t_start is None:
        t_start = 0.0 if info is None or info.scan_legs else t_map
    s = plan.scenario
    match = None
    if info is not None:
        xy = np.array([[v.x, v.y] for v in vessels]).reshape(-1, 2)
        match = match_candidates(list(info.candidates), xy)
    return PlanTruth(
        tuple(vessels),
        target_seen_s(s, plan.vehicles, target, t_start, t_map),
        target_seen_s(s, plan.vehicles, target, t_start, t_map,
                      camera if camera is not None else _camera()),
        match)


def simulated_informed_plan(scenario: Scenario, vessels: Sequence[VesselPlacement],
                            seed: int, spiral_rings: int = 0, objective: str = "makespan"
                            ) -> tuple[Plan, list[VesselPlacement]]:
    """The informed plan a mission of ``seed`` on the layout ``vessels`` flies
    (:func:`sitl.missions.mission.run_search`), and the vessels' truth when it is made.

    The mission's sea and base radar (:class:`~sitl.world.sea.Sea`,
    :class:`~sitl.world.sea.BaseRadar`) run on the world's schedule, each revolution handed
    to a ground station asked for the search at t = 0, as in the mission; the station
    plans at the map time, its scan legs flown since take-off (``fleet.scan_legs``; without,
    the fixed-wings circle the runway). ValueError, with the station's reason, when it can
    make no plan (a map without a candidate). ``objective``: the station's
    (:class:`~groundstation.station.GroundStation`)."""
    s = scenario
    sea, radar = Sea(vessels, seed, s.vessel_bounds(), s.coast_polygon), BaseRadar(s, seed)
    station = GroundStation(s, MeshNode(MemoryHub().connect(0), MeshRouter(0, relay=False)),
                            seed=seed, spiral_rings=spiral_rings, objective=objective)
    station.start_search(op.SearchRequest(op.OPERATOR_VERSION, "plan", "informed"), 0.0)
    t = 0.0
    while station.plan is None and station.phase != op.Phase.FAILED:
        if t > s.radar.duration_s + radar.period_s:
            raise RuntimeError("the station made no informed plan at the map time")
        sea.advance(t)
        station.on_radar(radar.revolve(sea.vessels).message())
        station.tick(t)
        t = radar.next_t0
    if station.plan is None:
        raise ValueError(station.message)
    return station.plan, sea.placements()


def plan_for_layout(scenario: Scenario, strategy: str, vessels: Sequence[VesselPlacement],
                    seed: int, spiral_rings: int = 0,
                    camera: Footprint | None = None, objective: str = "makespan"
                    ) -> tuple[Plan, PlanTruth]:
    """The plan of ``strategy`` for the layout ``vessels`` (informed:
    :func:`simulated_informed_plan`, the plan a mission of ``seed`` flies; a pattern does
    not depend on the layout) and its score against them."""
    if strategy in PATTERNS:
        plan = make_plan(scenario, strategy)
        return plan, plan_truth(plan, vessels, camera)
    if strategy != "informed":
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {STRATEGIES}")
    plan, at_map = simulated_informed_plan(scenario, vessels, seed, spiral_rings, objective)
    return plan, plan_truth(plan, at_map, camera)
