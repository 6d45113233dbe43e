"""Whole missions in the simulated world: Table I's coverage runs and the target search.

Both fly a ground-station plan (:func:`groundstation.planner.make_plan`) with every vehicle of
the scenario in one lockstep :class:`sitl.world.mesh_world.MeshWorld`: the fixed-wings on their own
SMACOF/IMU estimates, the relays in the first configuration, repositioned over the mesh
when every fixed-wing has signalled that it has almost finished the first half, the anchors
at the runway corners.

* :func:`run_coverage` (non-informed patterns, no camera) measures the time to cover the
  whole zone (the camera footprint swept along the truth track), the in-the-range time and
  the share of time with more than five relays.
* :func:`run_search` adds the vessels and the fixed-wings' nose cameras: each companion runs
  the shipped detector on rendered frames, projects what it sees with its own estimate and
  sends it over the mesh; the ground station's :class:`groundstation.confirm.TargetConfirmer`
  ends the search. Informed: while the radar scans the fixed-wings fly their scan legs out
  from the runway (or circle it, with ``fleet.scan_legs = false``), then get their routes
  from where the legs end; non-informed: they fly the pattern from the start. Time to detect counts
  from the start of the search to the confirmation at the ground station (SPEC §9).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace

import msgspec
import numpy as np

from albatross.nodes import node_ids
from albatross.scenario import Scenario, VesselPlacement, place_vessels
from companion import wire
from companion.detector_config import DEFAULT_RATE_HZ
from companion.flight import Mission
from companion.vehicle import VehicleConfig, load_vehicle_config
from groundstation.confirm import Confirmation, TargetConfirmer
from groundstation.planner import PATTERNS, Plan, make_plan, scan_leg_points
from groundstation.relay_supervisor import RelayOrder, RelaySupervisor
from groundstation.station import asks_for_relays, plan_messages
from sitl.world.mesh_world import BASE_ID, Agent, MeshWorld

__all__ = ["CoverageResult", "CoverageTracker", "SearchResult", "build_coverage_world",
           "plan_missions", "run_coverage", "run_search", "measured_footprint"]


class CoverageTracker:
    """Share of the zone swept by the camera footprint along the truth tracks.

    A grid of ``resolution`` m cells; a fixed-wing images while level (|roll| below
    ``max_roll``), covering a ``width`` × ``length`` rectangle centred on it, aligned
    with its heading (the planner's footprint convention).
    """

    def __init__(self, bounds: tuple[float, float, float, float], width: float, length: float,
                 resolution: float = 10.0, max_roll_deg: float = 10.0,
                 mark_pct: float = 95.0) -> None:
        x0, x1, y0, y1 = bounds
        self.xs = np.arange(x0 + resolution / 2, x1, resolution)
        self.ys = np.arange(y0 + resolution / 2, y1, resolution)
        self.covered = np.zeros((len(self.ys), len(self.xs)), bool)
        self.hw, self.hl = width / 2, length / 2
        self.max_roll = math.radians(max_roll_deg)
        self.mark = mark_pct / 100.0
        self.t_mark: float | None = None

    def add(self, t: float, x: float, y: float, yaw: float, roll: float) -> None:
        if abs(roll) > self.max_roll:
            return
        r = math.hypot(self.hw, self.hl)
        i0, i1 = np.searchsorted(self.xs, [x - r, x + r])
        j0, j1 = np.searchsorted(self.ys, [y - r, y + r])
        if i0 >= i1 or j0 >= j1:
            return
        dx = self.xs[i0:i1][None, :] - x
        dy = self.ys[j0:j1][:, None] - y
        along = dx * math.sin(yaw) + dy * math.cos(yaw)
        across = dx * math.cos(yaw) - dy * math.sin(yaw)
        self.covered[j0:j1, i0:i1] |= (np.abs(along) <= self.hl) & (np.abs(across) <= self.hw)
        if self.t_mark is None and self.fraction >= self.mark:
            self.t_mark = t

    @property
    def fraction(self) -> float:
        return float(self.covered.mean())


@dataclass(frozen=True)
class CoverageResult:
    pattern: str
    seed: int
    footprint: str  #: "paper" (the scenario's) or "measured" (ours)
    #: time to cover the whole area: the last fixed-wing's end of its (100 % covering) plan
    coverage_time_s: float
    final_coverage_pct: float  #: share of the zone swept by the footprint along truth tracks
    t95_s: float  #: first time the truth-swept share reached 95 %
    in_range_pct: float  #: mean over fixed-wings (multi-hop path to the base within d_max)
    gt5_relays_pct: float  #: mean over fixed-wings, more than five relays heard directly
    gt5_in_range_pct: float  #: mean over fixed-wings, more than five relays within d_max
    delivered_pct: float
    loc_rmse_m: float
    reposition_s: float | None
    plan_est_time_s: float
    sim_time_s: float
    wall_time_s: float

    def as_dict(self) -> dict:
        return asdict(self)


def _waypoints(plan_wp: np.ndarray, altitude: float) -> list[tuple[float, float, float]]:
    out: list[tuple[float, float, float]] = []
    for x, y in plan_wp:
        if out and math.hypot(x - out[-1][0], y - out[-1][1]) < 1.0:
            continue  # the start pose repeats as the transit's first point
        out.append((float(x), float(y), altitude))
    return out


def _mission(s: Scenario, wps: list[tuple[float, float, float]]) -> Mission:
    """A fixed-wing mission through ``wps`` at the scenario's cruise speed and turn radius."""
    return Mission.from_points(wps, speed=s.fixed_wing.speed_mps,
                               radius=s.fixed_wing.min_turn_radius)


def plan_missions(s: Scenario, plan: Plan) -> dict[str, tuple[Mission | None, int]]:
    """Per fixed-wing: its mission, and the mission index past which half 0 is almost done.

    A fixed-wing the plan gives nothing to fly (an informed plan may leave one without a
    candidate) has no mission: it goes on circling its start, as the companion process does
    with a plan of fewer than two waypoints. (The mission here starts at the vehicle's pose,
    the companion's at the plan's first waypoint, so a plan of one waypoint is flown here
    and ignored there.) The index is capped at the mission's last, so that it is reached.
    """
    out: dict[str, tuple[Mission | None, int]] = {}
    for vp in plan.vehicles:
        wps = _waypoints(vp.waypoints, s.fixed_wing.altitude_m)
        if len(wps) < 2:
            out[vp.id] = (None, 0)
            continue
        mission = _mission(s, wps)
        trigger = len(_waypoints(np.vstack([vp.start.xy[None, :],
                                            vp.halves[0][: vp.trigger_index + 1]]),
                                 s.fixed_wing.altitude_m))
        out[vp.id] = (mission, min(trigger, len(wps) - 1))
    return out


def scan_leg_missions(s: Scenario, plan: Plan) -> dict[str, Mission]:
    """Per fixed-wing of an informed plan with scan legs: the leg flown while the radar
    scans. A leg as long as the scan (its end reached at about the map time) goes on
    straight for 10 s more, so that the routes find the fixed-wing on its line; a shorter
    one ends at its aim, where the fixed-wing circles until the routes come."""
    t_map = float(plan.informed.get("t_map", 0.0))
    return {vp.id: _mission(s, _waypoints(scan_leg_points(leg, t_map, s.fixed_wing.speed_mps),
                                          s.fixed_wing.altitude_m))
            for vp, leg in zip(plan.vehicles, plan.informed.get("scan_legs", []), strict=False)}


def after_scan(mission: Mission | None, trigger: int) -> tuple[Mission | None, int]:
    """The mission (and trigger index) handed over at the map time when the fixed-wing has
    flown its scan leg: the plan from the leg's end on (its start, the runway, dropped)."""
    if mission is None or len(mission.waypoints) < 3:
        return None, 0
    return replace(mission, waypoints=mission.waypoints[1:]), max(trigger - 1, 0)


def build_coverage_world(scenario: Scenario, plan: Plan, vehicle: VehicleConfig,
                         seed: int, release: bool = True, tlog_dir: str | None = None
                         ) -> tuple[MeshWorld, dict[str, tuple[Mission | None, int]]]:
    """The world for ``plan``: anchors, relays in the first configuration, fixed-wings.

    With ``release`` the fixed-wings fly their plan from the start; without, they circle
    their start until given it (:func:`_release`). Returns the world and each fixed-wing's
    mission and trigger index (:func:`plan_missions`).
    """
    s = scenario
    vehicle.check_planned_bank(s.fixed_wing.bank_limit_deg, "scenario")
    ids = node_ids(s)
    world = MeshWorld(seed=seed, base_xyz=tuple(s.fleet.base_station), tlog_dir=tlog_dir)
    for a in s.fleet.anchors:
        world.add_anchor(ids[a.id], (a.x, a.y, a.z), a.id)
    cfg0 = plan.relays[0]
    for name, xyz in zip(cfg0.ids, cfg0.xyz(), strict=True):
        world.add_relay(ids[name], tuple(map(float, xyz)), name, s.relays.speed_mps)
    missions = plan_missions(s, plan)
    for vp in plan.vehicles:
        mission, _ = missions[vp.id]
        hdg = math.atan2(vp.start.heading[0], vp.start.heading[1])
        world.add_fixed_wing(ids[vp.id], mission if release else None, vehicle,
                             (vp.start.xy[0], vp.start.xy[1], hdg), vp.id,
                             altitude=s.fixed_wing.altitude_m, speed=s.fixed_wing.speed_mps)
    return world, missions


class _PlanFlight:
    """The ground station's side of flying a plan: relay repositioning, progress sampling.

    Call :meth:`on_step` every world step; it samples the truth (coverage, finish times)
    twice a second and sends each fixed-wing's "half 0 almost done" request (again every
    5 s until the relays are ordered: the radio may drop it). A fixed-wing done with its
    plan then holds over its last waypoint (as the companion process does).
    """

    def __init__(self, world: MeshWorld, plan: Plan,
                 missions: dict[str, tuple[Mission | None, int]], cov: CoverageTracker,
                 armed: bool = True) -> None:
        self.world, self.plan, self.cov = world, plan, cov
        # The fleet's ground station's rule on the same plan messages: the relays wait only
        # for the fixed-wings that fly something and have a first half to finish; with none
        # such, they move as soon as the plan is flown.
        s = plan.scenario
        ids = node_ids(s)
        msgs = plan_messages(plan, ids, 0, s.fixed_wing.altitude_m, s.fixed_wing.speed_mps)
        self.sup = RelaySupervisor(
            plan.reposition,
            [a.node_id for a in world.fixed_wings
             if missions[a.name][0] is not None and asks_for_relays(msgs[a.node_id])],
            ids)
        #: False until the fixed-wings fly the plan (informed: the map time); before, what
        #: they fly (a scan leg) neither triggers the relays nor counts as finished
        self.armed = armed
        self.triggers = {a.node_id: missions[a.name][1] for a in world.fixed_wings}
        self.fws = world.fixed_wings
        self.signalled: set[int] = set()
        self.done_at: dict[int, float] = {}
        self._next_sample = 0.0
        self._next_resend = 0.0
        world.base.on(wire.Command, self._on_command)
        for a in self.fws:
            if missions[a.name][0] is None:
                self.done_at[a.node_id] = 0.0  # nothing to fly: done from the start

    def _on_command(self, msg: wire.Command) -> None:
        self._order(self.sup.on_command(msg, self.world.clock.now()))

    def _order(self, orders: list[RelayOrder]) -> None:
        w = self.world
        for o in orders:
            w.base.send(w.base.make(wire.RelayReposition, t=w.clock.now(), target=o.target,
                                    config=o.config, x=o.x, y=o.y, z=o.z))

    def _request(self, a: Agent, t: float) -> None:
        a.mesh.send_command(t, BASE_ID, wire.CommandCode.REQUEST_RELAY_CONFIG,
                            [float(self.plan.reposition.config_half)])

    @property
    def all_done(self) -> bool:
        return len(self.done_at) == len(self.fws)

    def on_step(self, t: float) -> bool:
        """Returns True when it sampled (twice a second)."""
        if self.armed and self.sup.issued_at is None and not self.sup.fixed_wings:
            self._order(self.sup.issue(t))  # nobody will ask
        if self.sup.issued_at is None and t + 1e-9 >= self._next_resend:
            self._next_resend = t + 5.0
            for a in self.fws:
                if a.node_id in self.signalled:
                    self._request(a, t)
        if t + 1e-9 < self._next_sample:
            return False
        self._next_sample += 0.5
        for a in self.fws:
            tr = a.member.shim.truth()
            self.cov.add(t, tr.x, tr.y, tr.yaw, tr.roll)
            c = a.companion
            if c.path is None:
                continue
            if not self.armed:
                if c.finished and c.mission is not None and not c.mission.closed:
                    # a scan leg flown before the routes came: circle there meanwhile
                    c.hold_at_last_waypoint(self.plan.scenario.fixed_wing.min_turn_radius)
                continue
            if (a.node_id not in self.signalled and a.node_id in self.sup.fixed_wings
                    and c.path.i >= self.triggers[a.node_id]):
                self.signalled.add(a.node_id)
                self._request(a, t)
            if c.finished and a.node_id not in self.done_at:
                self.done_at[a.node_id] = t
                # As the companion process does: hold over the plan's last waypoint.
                c.hold_at_last_waypoint(self.plan.scenario.fixed_wing.min_turn_radius)
        return True

    def link_metrics(self) -> dict[str, float]:
        ms = [self.world.metrics(a) for a in self.fws]
        return {
            "in_range_pct": float(np.mean([m.in_range_pct for m in ms])),
            "gt5_relays_pct": float(np.mean([m.gt5_relays_pct for m in ms])),
            "gt5_in_range_pct": float(np.mean([m.gt5_in_range_pct for m in ms])),
            "delivered_pct": float(np.mean([m.delivered_pct for m in ms])),
            "loc_rmse_m": float(np.sqrt(np.mean([m.loc_rmse_m**2 for m in ms]))),
        }


def run_coverage(scenario: Scenario, pattern: str, seed: int = 0,
                 vehicle: VehicleConfig | None = None,
                 on_progress: Callable[[float, float], None] | None = None,
                 on_finish: Callable[[MeshWorld, Plan], None] | None = None,
                 footprint: str = "paper") -> CoverageResult:
    """Fly ``pattern`` over the scenario's zone with the whole fleet, in lockstep.

    ``on_progress(t, swept_pct)`` is called twice a second of simulated time;
    ``on_finish(world, plan)`` gets the world at the end (its logs, its vehicles).
    ``footprint``: plan with the scenario's (``paper``) or our ``measured`` footprint.
    """
    s = _with_footprint(msgspec.structs.replace(scenario, seed=seed), footprint)
    plan = make_plan(s, pattern, np.random.default_rng(seed))
    vehicle = vehicle or load_vehicle_config()
    world, missions = build_coverage_world(s, plan, vehicle, seed)
    cov = CoverageTracker(s.zone.bounds(), s.camera.footprint_width, s.camera.footprint_length)
    flight = _PlanFlight(world, plan, missions, cov)

    def on_step(t: float) -> None:
        if flight.on_step(t) and on_progress is not None:
            on_progress(t, 100 * cov.fraction)

    t_wall = time.perf_counter()
    world.run(s.mission.time_limit_s, until=lambda: flight.all_done, on_step=on_step)
    wall = time.perf_counter() - t_wall
    if on_finish is not None:
        on_finish(world, plan)
    done_at = flight.done_at
    return CoverageResult(
        pattern=pattern, seed=seed, footprint=footprint,
        coverage_time_s=max(done_at.values()) if flight.all_done else math.inf,
        final_coverage_pct=100 * cov.fraction,
        t95_s=cov.t_mark if cov.t_mark is not None else math.inf,
        **flight.link_metrics(),
        reposition_s=flight.sup.issued_at,
        plan_est_time_s=plan.metrics.est_time_s,
        sim_time_s=world.clock.now(), wall_time_s=wall)


# ----------------------------------------------------------------------------- search

def measured_footprint(scenario: Scenario) -> Scenario:
    """The scenario with the camera footprint our camera + detector achieve (measured by
    ``albatross detector footprint``) instead of the paper's."""
    from companion.detector_config import load_footprint

    fp = load_footprint()
    cam = msgspec.structs.replace(scenario.camera, footprint_width=fp.width_m,
                                  footprint_length=fp.length_m)
    return msgspec.structs.replace(scenario, camera=cam)


def _with_footprint(s: Scenario, footprint: str) -> Scenario:
    if footprint not in ("measured", "paper"):
        raise ValueError(f"footprint must be 'measured' or 'paper', not {footprint!r}")
    return measured_footprint(s) if footprint == "measured" else s


class _Retasker:
    """The ground station's re-tasking of an informed search, in-process: detections in
    (:class:`groundstation.retask.OtherVessels`), and a fixed-wing's route without the
    visit of a candidate already identified as another vessel
    (:func:`groundstation.retask.skip_visit`), handed to its companion at the next step
    (as the routes themselves are at the map time). A vehicle flies on its own estimate:
    the new route starts where its filter puts it."""

    def __init__(self, s: Scenario, world: MeshWorld, plan: Plan, flight: _PlanFlight) -> None:
        from companion.detector_config import CLASS_NAMES
        from groundstation.retask import OtherVessels, RouteVisits

        self.s, self.world, self.flight = s, world, flight
        self.planned = plan.informed["visits"]
        self.visits = RouteVisits(self.planned, float(plan.informed["t_map"]))
        #: what was taken out, (t, vehicle, planned visit): the count and the report's map
        self.skipped: list = plan.informed.setdefault("skipped", [])
        self.names = [vp.id for vp in plan.vehicles]
        self.others = OtherVessels(CLASS_NAMES.index(s.vessels.target_type))
        self._new: list = []
        #: the route Mission each fixed-wing flies (set at the map time, then by skips)
        self.routes: dict[str, Mission] = {}
        world.on_detection(self._on_detection)

    def _on_detection(self, msg: wire.Detection) -> None:
        ident = self.others.add(msg)
        if ident is not None:
            self._new.append(ident)

    def step(self, t: float) -> None:
        new, self._new = self._new, []
        for ident in new:
            kj = self.visits.match(ident)
            if kj is not None:
                self._skip(t, *kj)

    def _skip(self, t: float, k: int, j: int) -> None:
        from groundstation.retask import new_index

        name = self.names[k]
        agent = next(a for a in self.world.fixed_wings if a.name == name)
        c = agent.companion
        if c.mission is None or c.mission is not self.routes.get(name) or c.path is None:
            return  # not on its route (before the map time, or holding at its end)
        vx, vy = c.kf.velocity
        speed = math.hypot(vx, vy)
        if speed < 1.0:
            return
        heading_to = c.path.i
        got = self.visits.skip(k, j, np.array(c.mission.waypoints), heading_to,
                               np.array(c.kf.position), np.array([vx, vy]) / speed,
                               self.s.fixed_wing.min_turn_radius, self.s.fixed_wing.speed_mps,
                               np.array(self.s.zone.half_centre(0)))
        if got is None:
            return
        wps, index = got
        mission = _mission(self.s, [(float(x), float(y), self.s.fixed_wing.altitude_m)
                                    for x, y in wps])
        c.set_mission(mission)
        self.routes[name] = mission
        tr = self.flight.triggers.get(agent.node_id)
        if tr is not None:  # the relay trigger's waypoint in the new list
            self.flight.triggers[agent.node_id] = new_index(index, tr, heading_to)
        self.skipped.append((t, name, self.planned[k][j]))


@dataclass(frozen=True)
class SearchResult:
    strategy: str
    seed: int
    fixed_wings: int
    found: bool  #: the ground station confirmed the target within 100 m of it
    #: from the start of the search to the confirmation at the ground station (inf: none)
    time_to_detect_s: float
    first_detection_s: float  #: frame time of the first detection of the confirmed cluster
    #: confirmed position vs the target's truth when it was seen there (its ``seen_t``)
    position_error_m: float
    false_confirmation: bool  #: a confirmation more than 100 m from the target
    plan_seen_s: float  #: the planner's geometric prediction of when the target is imaged
    #: the same with our measured camera footprint (350 m wide, 175-375 m ahead): predicts
    #: the first detection of a flown mission within seconds (inf: the plan never images it)
    plan_seen_camera_s: float
    camera_rate_hz: float  #: detector runs per second per fixed-wing
    plan_est_time_s: float
    release_s: float  #: when the fixed-wings got their routes (informed: the radar map)
    detections: int  #: detections that reached the ground station, any type
    target_detections: int
    frames_rendered: int
    frames_skipped: int
    distance_flown_m: float  #: summed over the fixed-wings, truth
    in_range_pct: float
    gt5_relays_pct: float
    gt5_in_range_pct: float
    delivered_pct: float
    loc_rmse_m: float
    swept_pct: float
    reposition_s: float | None
    sim_time_s: float
    wall_time_s: float
    #: informed with re-tasking: visits skipped, their candidate identified as another vessel
    visits_skipped: int = 0
    #: detections acknowledged on a resent copy: the first copy or its acknowledgement was
    #: lost on the mesh (companion.delivery)
    detections_recovered: int = 0
    #: frame time the confirmed position is the target's at, which ``position_error_m``
    #: is measured at (its column tells a search CSV of 84342b3 on from older ones)
    seen_s: float = math.inf

    def as_dict(self) -> dict:
        return asdict(self)


def truth_at(track: Sequence[tuple[float, float, float]], t: float) -> tuple[float, float]:
    """Position at time ``t`` on a ``(t, x, y)`` track sorted by time, linearly
    interpolated (held at its ends)."""
    ts, xs, ys = np.asarray(track, float).T
    return float(np.interp(t, ts, xs)), float(np.interp(t, ts, ys))


def run_search(scenario: Scenario, strategy: str, seed: int = 0,
               vehicle: VehicleConfig | None = None, style: object | None = None,
               camera_rate_hz: float = DEFAULT_RATE_HZ, footprint: str = "paper",
               vessels: list[VesselPlacement] | None = None, grace_s: float = 60.0,
               spiral_rings: int = 0, tlog_dir: str | None = None,
               stop_at_confirmation: bool = True, retask: bool = False,
               on_progress: Callable[[float, MeshWorld, Confirmation | None], None] | None
               = None,
               on_finish: Callable[[MeshWorld, Plan, TargetConfirmer], None] | None = None
               ) -> SearchResult:
    """Search for the target with ``strategy`` (informed or a pattern) until the ground
    station confirms it, every fixed-wing has finished its plan (plus ``grace_s``), or the
    scenario's time limit.

    ``footprint``: ``paper`` plans with the scenario's footprint (the paper's 100 m ×
    250 m by default: like with like), ``measured`` with our camera + detector's.
    ``spiral_rings``: turns of the square spiral flown around each radar candidate (0: one
    pass straight over it, enough when the candidates are within half a footprint width of
    the vessels, as the radar's are in 98 % of seeds). ``style``: a
    :class:`sitl.vision.renderer.SceneStyle` (default: one of the shipped styles, by seed).
    ``on_progress(t, world, confirmation)`` twice a second. ``tlog_dir``: write every
    vehicle's MAVLink traffic there. Without ``stop_at_confirmation`` the plans are flown
    to their end whatever is detected (a whole coverage mission with the cameras on).
    ``retask`` (informed only): the ground station takes out of the routes the visits of
    candidates the cameras have already identified as other vessels
    (:mod:`groundstation.retask`).
    """
    from sitl.vision.renderer import shipped_styles

    s = _with_footprint(msgspec.structs.replace(scenario, seed=seed), footprint)
    rng = np.random.default_rng(seed)
    vessels = vessels if vessels is not None else place_vessels(s, rng)
    plan = make_plan(s, strategy, rng, vessels=vessels, spiral_rings=spiral_rings)
    informed = strategy not in PATTERNS
    release_s = float(plan.informed["t_map"]) if informed else 0.0
    vehicle = vehicle or load_vehicle_config()
    world, missions = build_coverage_world(s, plan, vehicle, seed, release=not informed,
                                                tlog_dir=tlog_dir)
    legs = scan_leg_missions(s, plan) if informed else {}
    if legs:
        missions = {k: after_scan(*m) for k, m in missions.items()}
        for a in world.fixed_wings:
            if a.name in legs:
                a.companion.set_mission(legs[a.name])
    world.set_vessels(vessels)
    styles = shipped_styles()
    style = style if style is not None else styles[seed % len(styles)]
    for a in world.fixed_wings:
        world.add_camera(a, style, rate_hz=camera_rate_hz)
    cov = CoverageTracker(s.zone.bounds(), s.camera.footprint_width, s.camera.footprint_length)
    flight = _PlanFlight(world, plan, missions, cov, armed=not informed)
    confirmer = TargetConfirmer(s.vessels.target_type)
    world.on_detection(lambda m: confirmer.add(m, world.clock.now()))
    retasker = _Retasker(s, world, plan, flight) if informed and retask else None
    released = [not informed]
    target = world.vessels[0]  # place_vessels puts the target first
    track: list[tuple[float, float, float]] = []  # the target's truth (t, x, y) each step

    def on_step(t: float) -> None:
        if not released[0] and t + 1e-9 >= release_s:
            released[0] = True
            # The radar scanned meanwhile: the vessels are where its simulation left them.
            world.move_vessels(plan.informed["vessels_at_map"])
            for a in world.fixed_wings:
                mission = missions[a.name][0]
                if mission is not None:
                    a.companion.set_mission(mission)
                    if retasker is not None:
                        retasker.routes[a.name] = mission
                elif a.name in legs:
                    a.companion.hold_at_last_waypoint(s.fixed_wing.min_turn_radius)
            flight.armed = True
        if retasker is not None and released[0]:
            retasker.step(t)
        track.append((t, target.x, target.y))
        if flight.on_step(t) and on_progress is not None:
            on_progress(t, world, confirmer.confirmed)

    end = [math.inf]

    def until() -> bool:
        if confirmer.confirmed is not None and stop_at_confirmation:
            return True
        if flight.all_done and not math.isfinite(end[0]):
            end[0] = world.clock.now() + grace_s
        return world.clock.now() >= end[0]

    t_wall = time.perf_counter()
    world.run(s.mission.time_limit_s, until=until, on_step=on_step)
    wall = time.perf_counter() - t_wall
    world.close()
    if on_finish is not None:
        on_finish(world, plan, confirmer)
    c = confirmer.confirmed
    err = math.inf
    if c is not None:
        tx, ty = truth_at(track, c.seen_t) if track else (target.x, target.y)
        err = math.hypot(c.x - tx, c.y - ty)
    found = c is not None and err <= 100.0
    n_target = sum(1 for m in confirmer.detections if m.vessel == confirmer.target)
    cams = [a.camera for a in world.fixed_wings]
    seen = plan.metrics.extra.get("target_seen_s")
    seen_cam = plan.metrics.extra.get("target_seen_camera_s")
    return SearchResult(
        strategy=strategy, seed=seed, fixed_wings=len(world.fixed_wings), found=found,
        time_to_detect_s=c.t if found and c is not None else math.inf,
        first_detection_s=c.first_detection_t if c is not None else math.inf,
        position_error_m=err, false_confirmation=c is not None and not found,
        plan_seen_s=float(seen) if seen is not None else math.inf,
        plan_seen_camera_s=float(seen_cam) if seen_cam is not None else math.inf,
        camera_rate_hz=camera_rate_hz,
        plan_est_time_s=plan.metrics.est_time_s, release_s=release_s,
        detections=len(confirmer.detections), target_detections=n_target,
        frames_rendered=sum(cm.rendered for cm in cams),
        frames_skipped=sum(cm.skipped for cm in cams),
        distance_flown_m=sum(a.distance_flown_m() for a in world.fixed_wings),
        **flight.link_metrics(), swept_pct=100 * cov.fraction, reposition_s=flight.sup.issued_at,
        sim_time_s=world.clock.now(), wall_time_s=wall,
        visits_skipped=len(retasker.skipped) if retasker is not None else 0,
        detections_recovered=sum(a.mesh.outbox.stats.recovered for a in world.fixed_wings),
        seen_s=c.seen_t if c is not None else math.inf)
