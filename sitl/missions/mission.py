"""Whole missions in the simulated world: Table I's coverage runs and the target search.

Both put every vehicle of the scenario in one lockstep :class:`sitl.world.mesh_world.MeshWorld`
(the fixed-wings on their own SMACOF/IMU estimates, the relays in the first configuration,
the anchors at the runway corners) and host the real ground station on the world's base
node, :class:`groundstation.station.GroundStation`, the very code the fleet's
``albatross groundstation`` runs: asked for a search at t = 0, it plans, sends each
fixed-wing its plan as ``wire.Plan`` messages over the simulated radio (again until
acknowledged), moves the relays when the fixed-wings ask, re-tasks informed routes,
acknowledges and confirms detections. The fixed-wings take the plans as the companion
process does (:class:`companion.plan_follower.PlanFollower`). This module only builds the
world, asks, and measures from the truth.

* :func:`run_coverage` (non-informed patterns, no camera) measures the time to cover the
  whole zone (the camera footprint swept along the truth track), the in-the-range time and
  the share of time with more than five relays.
* :func:`run_search` adds the vessels, the base radar (informed) and the fixed-wings' nose
  cameras: each companion runs the shipped detector on rendered frames, projects what it
  sees with its own estimate and sends it over the mesh; the station's confirmation ends
  the search. Informed: while the radar scans, the fixed-wings fly the scan legs the
  station sends (or circle the runway, with ``fleet.scan_legs = false``), then get their
  routes from where the legs end; non-informed: they fly the pattern from the start. Time
  to detect counts from the start of the search to the confirmation at the ground station
  (SPEC §9).

A :class:`Fault` (``kill:fw1@60``: fw1's companion stops at t = 60 s) makes a search fly
with a vehicle lost: its companion steps no more, its radio and its ranging go quiet, and
its autopilot, no longer commanded, does what it does on a companion's loss (the shim's
GUIDED timeout and failsafe); the station finds it silent and re-plans
(:mod:`groundstation.vehicle_loss`, :mod:`groundstation.replan`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import msgspec
import numpy as np

from albatross.nodes import node_ids
from albatross.scenario import Scenario, VesselPlacement, place_vessels
from companion.detector_config import DEFAULT_RATE_HZ, load_footprint
from companion.plan_follower import FlightProgress
from companion.vehicle import VehicleConfig, load_vehicle_config
from groundstation import local_wire as op
from groundstation.confirm import Confirmation
from groundstation.planner import (
    PATTERNS,
    STRATEGIES,
    Plan,
    relay_setup,
    start_poses,
)
from groundstation.station import GroundStation
from sitl.missions.plan_truth import plan_truth
from sitl.vision.renderer import shipped_styles
from sitl.vision.sim_camera import SKIP_BEYOND_M, SimCamera
from sitl.world.mesh_world import Agent, MeshWorld
from sitl.world.radar import RadarScan
from sitl.world.sea import BaseRadar

__all__ = ["CoverageResult", "CoverageTracker", "Fault", "PlanProgress", "SearchResult",
           "build_world", "fixed_wings_of", "kill_companion", "link_metrics",
           "measured_footprint", "run_coverage", "run_search", "truth_at"]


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


def fixed_wings_of(s: Scenario, strategy: str) -> list[str]:
    """The fixed-wings that fly ``strategy``: the informed search's first
    ``fleet.informed_fixed_wings``, a pattern's every one (the only ones in the world)."""
    names = list(s.fleet.fixed_wings)
    return names if strategy in PATTERNS else names[: s.fleet.informed_fixed_wings]


def build_world(s: Scenario, vehicle: VehicleConfig, seed: int, fixed_wings: Sequence[str],
                tlog_dir: str | None = None, retask: bool = False, grace_s: float = 60.0,
                rounds: bool = True, sweep: str = "reverse", objective: str = "makespan",
                anytime: bool = False) -> tuple[MeshWorld, GroundStation]:
    """The world of a mission and the ground station on its base node.

    Anchors at the runway corners, the relays in the first configuration
    (:func:`groundstation.planner.relay_setup`), ``fixed_wings`` circling the runway
    (their take-off poses, :func:`groundstation.planner.start_poses`) until a plan comes,
    and the real :class:`~groundstation.station.GroundStation` (``retask``: it re-tasks
    informed routes; ``rounds``: it plans the next round when the plans are flown with no
    target confirmed, until ``mission.limit_s``, a pattern's by ``sweep``; without,
    ``grace_s`` is its wait for late detections once the plans are flown, and with rounds
    it sends its heartbeat, which arms each fixed-wing's ground-station watch as in the
    fleet (:mod:`companion.gcs_watch`: a fixed-wing out of its reach finishes its plan and
    comes back to loiter over the base); ``objective``
    and ``anytime``: how it plans an informed search, :class:`~groundstation.station.
    GroundStation`).
    """
    vehicle.check_planned_bank(s.fixed_wing.bank_limit_deg, "scenario")
    ids = node_ids(s)
    fw = s.fixed_wing
    world = MeshWorld(seed=seed, base_xyz=tuple(s.fleet.base_station), tlog_dir=tlog_dir)
    for a in s.fleet.anchors:
        world.add_anchor(ids[a.id], (a.x, a.y, a.z), a.id)
    cfg0 = relay_setup(s)[0][0]
    for name, xyz in zip(cfg0.ids, cfg0.xyz(), strict=True):
        world.add_relay(ids[name], tuple(map(float, xyz)), name, s.relays.speed_mps)
    for name, pose in zip(fixed_wings, start_poses(s, len(fixed_wings)), strict=True):
        hdg = math.atan2(pose.heading[0], pose.heading[1])
        world.add_fixed_wing(ids[name], None, vehicle, (pose.xy[0], pose.xy[1], hdg), name,
                             altitude=fw.altitude_m, speed=fw.speed_mps,
                             plan_radius=fw.min_turn_radius)
    station = GroundStation(s, world.base, seed=seed, retask=retask, flown_grace_s=grace_s,
                            rounds=rounds, sweep=sweep, objective=objective,
                            anytime=anytime, heartbeat=rounds)
    world.attach_station(station)
    return world, station


def ask_for_search(station: GroundStation, strategy: str, t: float = 0.0) -> None:
    """The operator's request, as ``albatross search`` sends it; a station that cannot
    plan it says why (phase ``failed``)."""
    station.start_search(op.SearchRequest(op.OPERATOR_VERSION, f"{strategy}-{t:.0f}",
                                          strategy), t)


@dataclass(frozen=True)
class Fault:
    """A fault injected into an in-process mission: ``kill`` stops vehicle ``vehicle``'s
    companion at ``t`` (simulated seconds from the search's start)."""

    kind: str
    vehicle: str
    t: float

    KINDS = ("kill",)

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND:VEHICLE@T``, e.g. ``kill:fw1@60``; ValueError naming what is wrong."""
        kind, sep, rest = text.partition(":")
        vehicle, at, t = rest.partition("@")
        if not sep or not at or kind not in cls.KINDS or not vehicle:
            raise ValueError(f"fault {text!r}: expected KIND:VEHICLE@SECONDS with KIND one "
                             f"of {cls.KINDS} (e.g. kill:fw1@60)")
        try:
            when = float(t)
        except ValueError:
            raise ValueError(f"fault {text!r}: {t!r} is not a number of seconds") from None
        if not (math.isfinite(when) and when >= 0):
            raise ValueError(f"fault {text!r}: the time must be finite and >= 0")
        return cls(kind, vehicle, when)

    def __str__(self) -> str:
        return f"{self.kind}:{self.vehicle}@{self.t:g}"


def kill_companion(world: MeshWorld, agent: Agent) -> None:
    """Stop ``agent``'s companion, as a ``kill -9`` of its process does: it steps no more
    (the autopilot hears no setpoint and acts on its own timeouts), its camera, radio and
    ranging radio fall silent, and it takes no plan."""
    agent.member.companion = None
    agent.plans = None
    world.hub.nodes.pop(agent.node_id, None)
    world.ranging_off.add(agent.node_id)


class _Faults:
    """Injects the mission's faults at their times (each once)."""

    def __init__(self, world: MeshWorld, faults: Sequence[Fault]) -> None:
        names = {a.name: a for a in world.fixed_wings}
        for f in faults:
            if f.vehicle not in names:
                raise ValueError(f"fault {f}: no fixed-wing {f.vehicle!r} in this mission "
                                 f"(one of {sorted(names)})")
        self.world, self.names = world, names
        self.todo = sorted(faults, key=lambda f: f.t)
        self.killed: set[str] = set()

    def step(self, t: float) -> None:
        while self.todo and t + 1e-9 >= self.todo[0].t:
            f = self.todo.pop(0)
            kill_companion(self.world, self.names[f.vehicle])
            self.killed.add(f.vehicle)


class PlanProgress:
    """The harness's view of who has flown the station's current plan: truth-side
    bookkeeping of what the companions did and when (the station has its own view, from
    the States that reach it over the radio, for its ``flown`` phase). A fixed-wing the
    station sent nothing to fly (an informed map may leave one without a candidate) counts
    as done from the start; one flying a transit (a scan leg), or an older plan than the
    one the station is sending it (a re-tasked route on its way), is not done."""

    def __init__(self, world: MeshWorld, station: GroundStation) -> None:
        self.world, self.station = world, station

    def done_at(self) -> dict[str, float]:
        """Per fixed-wing done with the current plan, when (companion time)."""
        st = self.station
        if st.plan is None:
            return {}
        out: dict[str, float] = {}
        for a in self.world.fixed_wings:
            f = a.plans
            sent = st.pending.get(a.node_id)
            if f is None:
                out[a.name] = 0.0  # its companion is gone (a fault): it flies nothing more
            elif sent is None:
                out[a.name] = 0.0
            elif (f.progress is FlightProgress.DONE and not f.plans.transit
                  and f.plans.current == sent.plan_id and f.done_t is not None):
                out[a.name] = f.done_t
        return out

    @property
    def all_done(self) -> bool:
        return len(self.done_at()) == len(self.world.fixed_wings)


def nose_camera(world: MeshWorld, agent: Agent, style: object) -> SimCamera:
    """A fixed-wing's nose camera, rendered from its truth and the world's vessels; frames
    with no vessel within ``SKIP_BEYOND_M`` are not rendered (nothing to detect)."""
    shim = agent.member.shim

    def pose() -> tuple[float, np.ndarray, float, float, float]:
        tr = shim.truth()
        return tr.t, np.array([tr.x, tr.y, tr.z]), tr.roll, tr.pitch, tr.yaw

    return SimCamera(pose, lambda: world.vessels, style,
                     np.random.default_rng([world.seed, 31, agent.node_id]),
                     skip_empty=True, max_range_m=SKIP_BEYOND_M)


def link_metrics(world: MeshWorld) -> dict[str, float]:
    """The fixed-wings' link and localization figures, averaged over them."""
    ms = [world.metrics(a) for a in world.fixed_wings]
    return {
        "in_range_pct": float(np.mean([m.in_range_pct for m in ms])),
        "gt5_relays_pct": float(np.mean([m.gt5_relays_pct for m in ms])),
        "gt5_in_range_pct": float(np.mean([m.gt5_in_range_pct for m in ms])),
        "delivered_pct": float(np.mean([m.delivered_pct for m in ms])),
        "loc_rmse_m": float(np.sqrt(np.mean([m.loc_rmse_m**2 for m in ms]))),
    }


class _TruthSampler:
    """Twice a second: the swept share along the truth tracks."""

    def __init__(self, world: MeshWorld, cov: CoverageTracker) -> None:
        self.world, self.cov = world, cov
        self._next = 0.0

    def step(self, t: float) -> bool:
        """Returns True when it sampled."""
        if t + 1e-9 < self._next:
            return False
        self._next += 0.5
        for a in self.world.fixed_wings:
            tr = a.member.shim.truth()
            self.cov.add(t, tr.x, tr.y, tr.yaw, tr.roll)
        return True


def run_coverage(scenario: Scenario, pattern: str, seed: int = 0,
                 vehicle: VehicleConfig | None = None,
                 on_progress: Callable[[float, float], None] | None = None,
                 on_finish: Callable[[MeshWorld, Plan], None] | None = None,
                 footprint: str = "paper") -> CoverageResult:
    """Fly ``pattern`` over the scenario's zone with the whole fleet, in lockstep.

    The ground station is asked for the pattern at t = 0 and sends each fixed-wing its
    plan over the mesh, as in the fleet. ``on_progress(t, swept_pct)`` is called twice a
    second of simulated time; ``on_finish(world, plan)`` gets the world at the end (its
    logs, its vehicles) and the station's plan. ``footprint``: plan with the scenario's
    (``paper``) or our ``measured`` footprint.
    """
    s = _with_footprint(msgspec.structs.replace(scenario, seed=seed), footprint)
    if pattern not in PATTERNS:
        raise ValueError(f"unknown pattern {pattern!r}; one of {PATTERNS}")
    vehicle = vehicle or load_vehicle_config()
    # (one sweep: the coverage of a pattern's plan, not a search that goes on)
    world, station = build_world(s, vehicle, seed, fixed_wings_of(s, pattern), rounds=False)
    ask_for_search(station, pattern)
    if station.plan is None:
        raise ValueError(station.message)
    cov = CoverageTracker(s.zone.bounds(), s.camera.footprint_width, s.camera.footprint_length)
    sampler = _TruthSampler(world, cov)
    progress = PlanProgress(world, station)

    def on_step(t: float) -> None:
        if sampler.step(t) and on_progress is not None:
            on_progress(t, 100 * cov.fraction)

    t_wall = time.perf_counter()
    world.run(s.mission.limit_s, until=lambda: progress.all_done, on_step=on_step)
    wall = time.perf_counter() - t_wall
    plan = station.plan
    if on_finish is not None:
        on_finish(world, plan)
    done_at = progress.done_at()
    all_done = len(done_at) == len(world.fixed_wings)
    sup = station.supervisor
    return CoverageResult(
        pattern=pattern, seed=seed, footprint=footprint,
        coverage_time_s=max(done_at.values()) if all_done else math.inf,
        final_coverage_pct=100 * cov.fraction,
        t95_s=cov.t_mark if cov.t_mark is not None else math.inf,
        **link_metrics(world),
        reposition_s=sup.issued_at if sup is not None else None,
        plan_est_time_s=plan.metrics.est_time_s,
        sim_time_s=world.clock.now(), wall_time_s=wall)


# ----------------------------------------------------------------------------- search

def measured_footprint(scenario: Scenario) -> Scenario:
    """The scenario with the camera footprint our camera + detector achieve (measured by
    ``albatross detector footprint``) instead of the paper's."""
    fp = load_footprint()
    cam = msgspec.structs.replace(scenario.camera, footprint_width=fp.width_m,
                                  footprint_length=fp.length_m)
    return msgspec.structs.replace(scenario, camera=cam)


def _with_footprint(s: Scenario, footprint: str) -> Scenario:
    if footprint not in ("measured", "paper"):
        raise ValueError(f"footprint must be 'measured' or 'paper', not {footprint!r}")
    return measured_footprint(s) if footprint == "measured" else s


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
    #: when the first fixed-wing began flying its route (a pattern: its plan), as it took
    #: the station's plan off the radio (informed: just after the radar map; inf: never,
    #: an informed search confirmed from its scan legs before the map)
    release_s: float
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
    #: the faults injected (``kill:fw1@60``; empty: none)
    fault: str = ""
    #: vehicles the station declared lost, and plans it re-made for a vehicle lost or back
    vehicles_lost: int = 0
    replans: int = 0
    #: the search's rounds planned (1: its first plan only; 0: none, confirmed before one)
    rounds: int = 0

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
               tlog_dir: str | None = None, stop_at_confirmation: bool = True,
               retask: bool = False, sweep: str = "reverse", objective: str = "makespan",
               anytime: bool = False,
               on_progress: Callable[[float, MeshWorld, Confirmation | None], None] | None
               = None,
               on_finish: Callable[[MeshWorld, GroundStation], None] | None = None,
               on_start: Callable[[MeshWorld, GroundStation], None] | None = None,
               faults: Sequence[Fault] = ()
               ) -> SearchResult:
    """Search for the target with ``strategy`` (informed or a pattern) until the ground
    station confirms it or the scenario's ``mission.limit_s`` (the station plans a next
    round whenever the plans are flown with no confirmation: :mod:`groundstation.rounds`,
    a pattern's by ``sweep``), or it fails to plan (plus ``grace_s`` for late detections).

    The ground station is asked for the search at t = 0 and does the rest, as in the
    fleet: informed, it sends the scan legs, plans from the base radar's revolutions of
    the world's vessels once it has scanned for ``radar.duration_s``, and sends the routes.
    ``footprint``: ``paper`` plans with the scenario's footprint (the paper's 100 m ×
    250 m by default: like with like), ``measured`` with our camera + detector's.
    ``style``: a :class:`sitl.vision.renderer.SceneStyle` (default: one of the shipped
    styles, by seed). ``on_progress(t, world, confirmation)`` twice a second;
    ``on_start(world, station)`` once both are built, before the search is asked for (to
    watch them), ``on_finish(world, station)`` at the end. ``tlog_dir``: write every
    vehicle's MAVLink traffic there. Without ``stop_at_confirmation`` the plans are flown
    to their end whatever is detected, in one round, and the mission ends ``grace_s`` after
    (a whole coverage mission with the cameras on). ``retask``
    (informed only): the ground station takes out of the routes the visits of candidates
    the cameras have already identified as other vessels (:mod:`groundstation.retask`).
    ``faults``: injected at their times (:class:`Fault`: a companion killed).
    ``objective`` (informed: ``makespan``, the paper's, or ``expected``) and ``anytime``
    (informed: plan from the first revolutions with a candidate, again as the map firms
    up) are the station's (:class:`~groundstation.station.GroundStation`).
    """
    s = _with_footprint(msgspec.structs.replace(scenario, seed=seed), footprint)
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; one of {STRATEGIES}")
    rng = np.random.default_rng(seed)
    vessels = vessels if vessels is not None else place_vessels(s, rng)
    informed = strategy not in PATTERNS
    vehicle = vehicle or load_vehicle_config()
    world, station = build_world(s, vehicle, seed, fixed_wings_of(s, strategy), tlog_dir,
                                 retask=retask and informed, grace_s=grace_s,
                                 rounds=stop_at_confirmation, sweep=sweep,
                                 objective=objective, anytime=anytime and informed)
    world.set_vessels(vessels, s.vessel_bounds(), s.coast_polygon)
    if informed:
        world.add_radar(BaseRadar(s, seed), RadarScan.message)
    styles = shipped_styles()
    style = style if style is not None else styles[seed % len(styles)]
    for a in world.fixed_wings:
        world.add_camera(a, nose_camera(world, a, style), rate_hz=camera_rate_hz)
    watch = _SearchWatch(world, station, grace_s, stop_at_confirmation, on_progress,
                         _Faults(world, faults))
    if on_start is not None:
        on_start(world, station)
    ask_for_search(station, strategy)
    t_wall = time.perf_counter()
    world.run(s.mission.limit_s, until=watch.until, on_step=watch.on_step)
    wall = time.perf_counter() - t_wall
    world.close()
    if on_finish is not None:
        on_finish(world, station)
    return watch.result(strategy, seed, camera_rate_hz, wall,
                        ",".join(str(f) for f in faults))


class _SearchWatch:
    """What a search harness watches while the world runs: the target's truth track, the
    station's search plan once made (with the target's truth then), the swept share, and
    when to stop (confirmed; the station's search ended at its limit; failed plus
    ``grace_s``; in one round, the plans flown plus ``grace_s``)."""

    def __init__(self, world: MeshWorld, station: GroundStation, grace_s: float,
                 stop_at_confirmation: bool,
                 on_progress: Callable[[float, MeshWorld, Confirmation | None], None] | None,
                 faults: _Faults | None = None) -> None:
        self.world, self.station = world, station
        self.faults = faults
        self.grace_s, self.stop_at_confirmation = grace_s, stop_at_confirmation
        self.on_progress = on_progress
        s = station.scenario
        self.cov = CoverageTracker(s.zone.bounds(), s.camera.footprint_width,
                                   s.camera.footprint_length)
        self.sampler = _TruthSampler(world, self.cov)
        self.progress = PlanProgress(world, station)
        self.target = world.vessels[0]  # place_vessels puts the target first
        self.track: list[tuple[float, float, float]] = []  # the target's truth (t, x, y)
        self.plan: Plan | None = None
        self.target_then: VesselPlacement | None = None
        self.release_s = math.inf  #: the first fixed-wing flying a route (not a scan leg)
        self._end = math.inf

    def on_step(self, t: float) -> None:
        if self.faults is not None:
            self.faults.step(t)
        tg = self.target
        self.track.append((t, tg.x, tg.y))
        if self.plan is None and self.station.plan is not None:
            self.plan = self.station.plan
            self.target_then = VesselPlacement(tg.letter, tg.x, tg.y, tg.heading, tg.speed,
                                               True)
        if not math.isfinite(self.release_s) and any(
                a.plans is not None and a.plans.progress is FlightProgress.SEARCH
                for a in self.world.fixed_wings):
            self.release_s = t
        if self.sampler.step(t) and self.on_progress is not None:
            self.on_progress(t, self.world, self.station.confirmation)

    def until(self) -> bool:
        st = self.station
        if st.confirmation is not None and self.stop_at_confirmation:
            return True
        now = self.world.clock.now()
        if st.rounds and st.phase == op.Phase.FLOWN:
            return True  # (the station's limit: it plans a next round until then)
        # No plan (an informed map without a candidate: the fixed-wings loiter where their
        # scan legs ended), or, in one round, every plan flown: late detections still count
        # for grace_s.
        if not math.isfinite(self._end) and (
                st.phase == op.Phase.FAILED or (not st.rounds and self.progress.all_done)):
            self._end = now + self.grace_s
        return now >= self._end

    def result(self, strategy: str, seed: int, camera_rate_hz: float, wall: float,
               fault: str = "") -> SearchResult:
        world, station, plan = self.world, self.station, self.plan
        c = station.confirmation
        err = math.inf
        if c is not None:
            tx, ty = (truth_at(self.track, c.seen_t) if self.track
                      else (self.target.x, self.target.y))
            err = math.hypot(c.x - tx, c.y - ty)
        found = c is not None and err <= 100.0
        confirmer = station.confirmer
        cams = [a.camera for a in world.fixed_wings]
        seen = seen_cam = math.inf
        if plan is not None and self.target_then is not None:
            truth = plan_truth(plan, [self.target_then])
            seen = _inf_if_none(truth.target_seen_s)
            seen_cam = _inf_if_none(truth.target_seen_camera_s)
        sup = station.supervisor
        return SearchResult(
            strategy=strategy, seed=seed, fixed_wings=len(world.fixed_wings), found=found,
            time_to_detect_s=c.t if found and c is not None else math.inf,
            first_detection_s=c.first_detection_t if c is not None else math.inf,
            position_error_m=err, false_confirmation=c is not None and not found,
            plan_seen_s=seen, plan_seen_camera_s=seen_cam, camera_rate_hz=camera_rate_hz,
            plan_est_time_s=plan.metrics.est_time_s if plan is not None else math.inf,
            release_s=self.release_s, detections=len(confirmer.detections),
            target_detections=sum(1 for m in confirmer.detections
                                  if m.vessel == confirmer.target),
            frames_rendered=sum(cm.rendered for cm in cams),
            frames_skipped=sum(cm.skipped for cm in cams),
            distance_flown_m=sum(a.distance_flown_m() for a in world.fixed_wings),
            **link_metrics(world), swept_pct=100 * self.cov.fraction,
            reposition_s=sup.issued_at if sup is not None else None,
            sim_time_s=world.clock.now(), wall_time_s=wall,
            visits_skipped=station.visits_skipped,
            detections_recovered=sum(a.mesh.outbox.stats.recovered
                                     for a in world.fixed_wings),
            seen_s=c.seen_t if c is not None else math.inf, fault=fault,
            vehicles_lost=station.loss.losses, replans=station.replans,
            rounds=station.round)


def _inf_if_none(t: float | None) -> float:
    return float(t) if t is not None else math.inf
