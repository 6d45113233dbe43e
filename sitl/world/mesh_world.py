"""The simulated world of a mission, in-process: vehicles, radio mesh, RF ranging, base.

Every vehicle is an autopilot shim plus the very companion objects a real vehicle runs
(:class:`companion.flight.FixedWingCompanion` or a hovering companion, each with its
:class:`companion.agent.MeshAgent`), joined by in-memory MAVLink pipes. Every message
between agents goes through :class:`sitl.radio.radio_bus.RadioBus`: the simulated channel, drawn
from the truth distances at send time. Ranges come from :class:`sitl.radio.sim_ranging.SimRanging`
(truth, 1 Hz, 1 %). One :class:`SimClock` and the scenario seed make a run repeatable.

Every fixed-wing starts airborne (``ShimConfig.start="airborne"``: armed, in its autopilot's
loiter; a relay or anchor hovers in GUIDED) and every companion takes control at t = 0
(:meth:`~companion.link.AutopilotLink.engage`), which a real fixed-wing does on the ground
station's ENGAGE: the missions' figures are those of vehicles flown by their companions from
the start. Should a link let go all the same, the
vehicle's ``State`` says RELEASED and one ``Command RELEASED`` goes to the base, as the
companion process does.

Every fixed-wing takes the ground station's plans as a real one does: a
:class:`companion.plan_follower.PlanFollower` on its mesh node (``wire.Plan`` in, acknowledged,
flown, the relay move asked for). The base node (0) hosts whatever station is attached
(:meth:`MeshWorld.attach_station`: the real :class:`groundstation.station.GroundStation` in
the missions, :mod:`sitl.missions.mission`), given the world's time before and after each
poll of the mesh, and the base radar's revolutions over its local link (:meth:`add_radar`).

The world may hold vessels (a :class:`sitl.world.sea.Sea`: moving once a second) and
give fixed-wings a nose camera (:class:`sitl.vision.sim_camera.SimCamera`, rendered from the
truth) whose frames the companion's :class:`companion.vision.VisionPipeline` runs the shipped
detector on and projects with its own estimate; detections go over the mesh to the base.

The world also keeps the mission's truth-side bookkeeping (never visible to the flight
code): localization error, connectivity to the base station, relays heard.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import msgspec
import numpy as np

from albatross.clock import SimClock
from albatross.scenario import VesselPlacement
from companion import wire
from companion.agent import MeshAgent, OwnState
from companion.bus import MemoryHub
from companion.detector_config import DEFAULT_RATE_HZ
from companion.flight import FixedWingCompanion, HoverCompanion, Mission
from companion.gcs_watch import FailsafeConfig, GcsWatch
from companion.link import AutopilotLink, ControlState, Release
from companion.mavio import TlogWriter
from companion.mesh import MeshNode, MeshRouter
from companion.phases import reason_code
from companion.plan_follower import PlanFollower
from companion.vehicle import VehicleConfig
from sitl.autopilot.fixedwing import FixedWingInit
from sitl.autopilot.multirotor import MultirotorConfig
from sitl.autopilot.personality import airframe_params
from sitl.autopilot.runner import FleetMember, InProcessFleet, run_stepped
from sitl.autopilot.shim import AutopilotShim, ShimConfig
from sitl.radio.channel import ChannelParams
from sitl.radio.radio_bus import RadioBus
from sitl.radio.sim_ranging import SimRanging
from sitl.world.radar import RadarScan
from sitl.world.sea import BaseRadar, Sea
from sitl.world.vessels import Vessel

__all__ = ["BASE_ID", "Agent", "BaseStation", "FixedWingMetrics", "MeshWorld"]

#: Node id of the ground station.
BASE_ID = 0

log = logging.getLogger(__name__)


class BaseStation(Protocol):
    """What the world drives at its base node (:class:`groundstation.station.GroundStation`)."""

    received: Any  #: the detections received, ``(station time, wire.Detection)``

    def set_time(self, t: float) -> None: ...

    def tick(self, t: float) -> None: ...

    def on_radar(self, scan: Any) -> None: ...


@dataclass
class Agent:
    node_id: int
    name: str
    role: wire.Role
    member: FleetMember
    mesh: MeshAgent
    companion: Any
    err: list[tuple[float, float]] = field(default_factory=list)  # (t, |est − truth|)
    connected: list[bool] = field(default_factory=list)  # per second: path to the base
    relays_in_range: list[int] = field(default_factory=list)  # per second
    camera: Any = None  # sitl.vision.sim_camera.SimCamera of a fixed-wing with a camera
    #: a fixed-wing's side of the ground station's plans
    plans: PlanFollower | None = None
    track: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    #: per second: (t, truth x, truth y, estimate x, estimate y)
    #: a fixed-wing's ground-station watch (:mod:`companion.gcs_watch`), as the companion
    #: process has, and what it does on a loss: its vehicle config's ``[failsafe]``, the
    #: base loiter at its altitude
    gcs: GcsWatch | None = None
    failsafe: FailsafeConfig | None = None
    base_loiter: tuple[float, float, float] | None = None

    def distance_flown_m(self) -> float:
        """Length of the truth track sampled once a second."""
        tr = np.asarray([(x, y) for _, x, y, _, _ in self.track])
        return float(np.linalg.norm(np.diff(tr, axis=0), axis=1).sum()) if len(tr) > 1 else 0.0


@dataclass(frozen=True)
class FixedWingMetrics:
    """Per fixed-wing figures of SPEC §5 and §6 over a run.

    ``in_range_pct`` is geometric: the share of seconds in which a chain of radio hops,
    each within d_max, joined the fixed-wing to the base through relays. The two
    empirical figures say what the lossy channel made of it.
    """

    in_range_pct: float  #: share of seconds with a multi-hop path to the base (hops ≤ d_max)
    delivered_pct: float  #: share of its 1 Hz states that reached the base over the mesh
    gt5_relays_pct: float  #: share of seconds it heard more than five relays directly
    gt5_in_range_pct: float  #: share of seconds more than five relays were within d_max
    loc_rmse_m: float  #: horizontal RMSE of its own estimate against truth
    loc_max_m: float
    fixes: int
    rejected_fixes: int


class MeshWorld:
    """Vehicles, radio mesh, ranging and base station of one simulated mission."""

    def __init__(self, seed: int = 0, channel: ChannelParams | None = None,
                 relay_rate_hz: float = 5.0, base_xyz: tuple[float, float, float] = (0, 0, 3),
                 ranging_outliers: float = 0.0, relay_position_error_m: float = 2.0,
                 tlog_dir: str | Path | None = None) -> None:
        self.seed = seed
        #: With a folder, every vehicle's companion-side MAVLink traffic goes to NAME.tlog.
        self.tlog_dir = Path(tlog_dir) if tlog_dir is not None else None
        self._tlogs: list[TlogWriter] = []
        #: The tlogs' wall-clock epoch, fixed once when the mission starts: a record's stamp
        #: is this plus its simulated time, so a log viewer dates it now, not in 1970, and
        #: every vehicle's log of one mission shares it. Read nowhere else: no figure moves.
        self.tlog_epoch_us = int(time.time() * 1e6)
        self._rng = np.random.default_rng([seed, 11])
        self.relay_position_error_m = relay_position_error_m
        self.clock = SimClock()
        self.fleet = InProcessFleet(self.clock)
        self.hub = MemoryHub()
        self.channel = channel or ChannelParams()
        self.relay_rate_hz = relay_rate_hz
        self._pos: dict[int, np.ndarray] = {BASE_ID: np.asarray(base_xyz, float)}
        self.ranging = SimRanging(self._positions_of_radios, np.random.default_rng([seed, 7]),
                                  outlier_prob=ranging_outliers)
        self.agents: dict[int, Agent] = {}
        self._fixed_wings: list[Agent] = []  # (in the order added; read every step)
        self.tier1: dict[int, tuple[float, float]] = {}
        self.relay_ids: set[int] = set()
        #: every agent's id, the base's first: each node drops messages from, or naming,
        #: an id not in it (a forgery; the set grows as agents are added)
        self.roster: set[int] = {BASE_ID}
        self.base = MeshNode(self._radio(BASE_ID), MeshRouter(BASE_ID, relay=False),
                             roster=self.roster)
        self.base_states: dict[int, list[float]] = {}
        self.base.on(wire.State, self._on_base_state)
        #: Ranging radios switched off (agent ids): no range involving them is measured.
        self.ranging_off: set[int] = set()
        self._next_second = 0.0
        #: the vessels (set_vessels), moving once a second
        self.sea: Sea | None = None
        self._detector: Any = None
        #: the ground station on the base node (attach_station), and the base radar
        self.station: BaseStation | None = None
        self._radar: tuple[BaseRadar, Callable[[RadarScan], Any]] | None = None

    # -- plumbing ---------------------------------------------------------------------------
    def _positions(self) -> dict[int, np.ndarray]:
        return self._pos

    def _positions_of_radios(self) -> dict[int, np.ndarray]:
        return {a: p for a, p in self._pos.items() if a != BASE_ID and a not in self.ranging_off}

    def _radio(self, node_id: int) -> RadioBus:
        return RadioBus(self.hub.connect(node_id), self._positions, self.clock, self.seed,
                        self.channel)

    def _on_base_state(self, msg: wire.State) -> None:
        self.base_states.setdefault(msg.sender, []).append(msg.t)

    @property
    def detections(self) -> list[tuple[float, wire.Detection]]:
        """Every detection that reached the station (a resent copy once): (its time, msg)."""
        return list(self.station.received) if self.station is not None else []

    def attach_station(self, station: BaseStation) -> None:
        """Run ``station`` on the base node: its time set before each poll of the mesh,
        ticked after it, every world step."""
        self.station = station

    def add_radar(self, radar: BaseRadar, to_station: Callable[[RadarScan], Any]) -> None:
        """The base radar: a revolution of the world's vessels every ``scan_period_s``
        from t = 0 on (it keeps turning), each handed to the attached station as
        ``to_station(scan)`` over the base's local link, as the fleet's world process
        publishes them."""
        self._radar = (radar, to_station)

    @property
    def vessels(self) -> list[Vessel]:
        return self.sea.vessels if self.sea is not None else []

    def _update_positions(self) -> None:
        for a in self.agents.values():
            tr = a.member.shim.truth()
            self._pos[a.node_id] = np.array([tr.x, tr.y, tr.z])

    def _add_member(self, shim: AutopilotShim) -> FleetMember:
        tlog = None
        if self.tlog_dir is not None:
            tlog = TlogWriter(self.tlog_dir / f"{shim.config.vehicle_id}.tlog",
                              epoch_us=self.tlog_epoch_us)
            self._tlogs.append(tlog)
        return self.fleet.add(shim, tlog=tlog)

    def close(self) -> None:
        """Flush and close the tlogs."""
        for t in self._tlogs:
            t.close()
        self._tlogs.clear()

    def _mesh_node(self, node_id: int, relay: bool) -> MeshNode:
        self.roster.add(node_id)
        return MeshNode(self._radio(node_id), MeshRouter(node_id, relay=relay),
                        roster=self.roster)

    # -- vehicles ---------------------------------------------------------------------------
    def _add_hover(self, node_id: int, name: str, role: wire.Role,
                   xyz: tuple[float, float, float], speed_mps: float = 12.0) -> Agent:
        rate = self.relay_rate_hz
        # A relay hovers where its own estimate says the target is: its truth position is
        # off by the error of that estimate (none for the surveyed Tier 1 anchors).
        err = (0.0, 0.0)
        if role == wire.Role.RELAY and self.relay_position_error_m > 0:
            err = tuple(self._rng.normal(0.0, self.relay_position_error_m, 2))
        cfg = ShimConfig(vehicle_id=name, system_id=node_id, kind="multirotor", rate_hz=rate,
                         seed=self.seed * 1000 + node_id,
                         multirotor=MultirotorConfig(dt=1.0 / rate, x=xyz[0], y=xyz[1],
                                                     altitude_m=xyz[2], frame_offset_x=err[0],
                                                     frame_offset_y=err[1],
                                                     max_speed_mps=speed_mps))
        shim = AutopilotShim(cfg)  # a multirotor starts airborne, in GUIDED
        member = self._add_member(shim)
        link = AutopilotLink(member.companion_ep, self.clock, target_system=node_id, name=name)
        mesh_node = self._mesh_node(node_id, relay=(role == wire.Role.RELAY))
        holder: dict[str, HoverCompanion] = {}

        def own() -> OwnState:
            # A hovering agent believes it is where it was sent (its estimate frame).
            x, y, z = holder["c"].position
            return OwnState(x, y, z, pos_std=0.0, mode=wire.Mode.LOITER)

        def reposition(x: float, y: float, z: float) -> float:
            return holder["c"].move_to((x, y, z))

        agent_mesh = MeshAgent(mesh_node, role, self.ranging.source(node_id), own, self.tier1,
                               self.relay_ids, on_reposition=reposition)
        comp = HoverCompanion(link, xyz, agent_mesh.tick, speed_mps=speed_mps)
        link.engage()
        holder["c"] = comp
        member.companion = comp
        agent = Agent(node_id, name, role, member, agent_mesh, comp)
        self.agents[node_id] = agent
        self._pos[node_id] = np.asarray(xyz, float)
        return agent

    def add_anchor(self, node_id: int, xyz: tuple[float, float, float],
                   name: str | None = None) -> Agent:
        """A Tier 1 anchor UAV holding a known position."""
        self.tier1[node_id] = (float(xyz[0]), float(xyz[1]))
        return self._add_hover(node_id, name or f"a{node_id}", wire.Role.ANCHOR, xyz)

    def add_relay(self, node_id: int, xyz: tuple[float, float, float],
                  name: str | None = None, speed_mps: float = 10.0) -> Agent:
        """A relay quadrotor hovering at ``xyz`` and forwarding what it hears."""
        self.relay_ids.add(node_id)
        return self._add_hover(node_id, name or f"r{node_id}", wire.Role.RELAY, xyz, speed_mps)

    def add_fixed_wing(self, node_id: int, mission: Mission | None, vehicle: VehicleConfig,
                       start: tuple[float, float, float], name: str | None = None,
                       altitude: float = 100.0, speed: float = 25.0,
                       plan_radius: float | None = None) -> Agent:
        """A fixed-wing flying ``mission`` on its own estimate (SMACOF fixes + IMU); without
        one it circles its start at ``altitude`` and ``speed`` until it gets one, from the
        ground station as a ``wire.Plan`` (:class:`companion.plan_follower.PlanFollower`,
        fillets of ``plan_radius``, the scenario's turn radius)."""
        name = name or f"fw{node_id}"
        x0, y0, hdg = start
        curve = vehicle.speed_curve()
        if mission is not None:
            altitude, speed = mission.waypoints[0][2], mission.speed
        init = FixedWingInit(x=x0, y=y0, altitude_m=altitude,
                             heading_deg=math.degrees(hdg), speed_mps=speed,
                             throttle=curve.command_for(speed))
        base = ShimConfig()
        cfg = msgspec.structs.replace(
            base, vehicle_id=name, system_id=node_id, seed=self.seed * 1000 + node_id,
            fixedwing=msgspec.structs.replace(base.fixedwing, init=init),
            loiter_throttle=curve.command_for(speed), start="airborne",
            params={**airframe_params(base.personality), **base.params})
        shim = AutopilotShim(cfg)
        member = self._add_member(shim)
        link = AutopilotLink(member.companion_ep, self.clock, target_system=node_id, name=name,
                             autopilot=vehicle.link.autopilot)
        holder: dict[str, PlanFollower] = {}  # (the follower needs the mesh agent's own)

        def own() -> OwnState:
            me = holder["plans"].own_state()
            if link.control is ControlState.RELEASED:
                return replace(me, mode=wire.Mode.RELEASED)
            return me

        mesh = MeshAgent(self._mesh_node(node_id, relay=False), wire.Role.FIXED_WING,
                         self.ranging.source(node_id), own, self.tier1, self.relay_ids)
        comp = FixedWingCompanion(vehicle, link, mission, start, mesh, loiter_speed=speed,
                                  loiter_altitude=altitude)

        def command(code: wire.CommandCode, params: list[float]) -> None:
            mesh.send_command(comp.t, BASE_ID, code, params)

        follower = PlanFollower(node_id, comp, command, radius=plan_radius)
        mesh.node.on(wire.Plan, follower.on_plan)
        gcs = GcsWatch(vehicle.failsafe.gcs_loss_s)

        def from_station(msg: wire.Message) -> None:
            if msg.sender == BASE_ID:  # (its heartbeat arms the watch, as in the process)
                gcs.heard(self.clock.now(), heartbeat=isinstance(msg, wire.State))

        mesh.node.on(None, from_station)

        def released(release: Release) -> None:
            command(wire.CommandCode.RELEASED,
                    [float(reason_code(release)), float(link.mode or 0)])

        link.on_release = released
        link.engage()
        holder["plans"] = follower
        member.companion = comp
        bx, by, _ = self._pos[BASE_ID]
        agent = Agent(node_id, name, wire.Role.FIXED_WING, member, mesh, comp, plans=follower,
                      gcs=gcs, failsafe=vehicle.failsafe,
                      base_loiter=(float(bx), float(by), float(altitude)))
        self.agents[node_id] = agent
        self._fixed_wings.append(agent)
        self._pos[node_id] = np.array([x0, y0, altitude])
        return agent

    # -- vessels and cameras ----------------------------------------------------------------
    def set_vessels(self, placements: Sequence[VesselPlacement],
                    bounds: tuple[float, float, float, float] | None = None,
                    land: np.ndarray | None = None) -> None:
        """Put vessels in the world (:class:`sitl.world.sea.Sea`, from the seed), kept within
        ``bounds`` (the scenario's ``vessel_bounds()``) and off ``land``."""
        self.sea = Sea(placements, self.seed, bounds, land)

    def add_camera(self, agent: Agent, camera: Any, rate_hz: float = DEFAULT_RATE_HZ,
                   min_score: float = 0.3) -> Any:
        """Give a fixed-wing its nose camera (a frame source, e.g.
        :class:`sitl.vision.sim_camera.SimCamera` on this world's truth) and the vision
        pipeline; returns the pipeline.

        The pipeline keeps to the detector's envelope (``companion.detector_config``):
        detections beyond ``MAX_RANGE_M`` are not reported, and those from frames taken
        banked beyond ``MAX_ROLL_DEG`` are marked so.
        """
        from companion.detector import Detector  # PyTorch: only for a world with cameras
        from companion.vision import VisionPipeline

        if self._detector is None:
            # One thread, as the experiments and the fleet's companions run it: a frame is
            # ~30 ms of one core, and on a loaded CPU torch's idle second thread spins.
            self._detector = Detector(threads=1)
        c = agent.companion

        def publish(d: Any) -> None:
            agent.mesh.send_detection(d, c.pos_std)

        vision = VisionPipeline(camera, self._detector.detect, publish, rate_hz=rate_hz,
                                min_score=min_score)
        c.vision = vision
        agent.camera = camera
        return vision

    # -- running ----------------------------------------------------------------------------
    @property
    def fixed_wings(self) -> list[Agent]:
        return self._fixed_wings

    def _sample_connectivity(self) -> None:
        """Per fixed-wing, once a second: a path to the base, and relays within d_max."""
        d_max = self.channel.d_max_m
        relays = [r for r in self.relay_ids if r in self._pos]
        pts = {a: self._pos[a] for a in [BASE_ID, *relays]}
        # Relays reachable from the base through relay hops (breadth-first).
        reach = {BASE_ID}
        frontier = [BASE_ID]
        while frontier:
            a = frontier.pop()
            for r in relays:
                if r not in reach and np.linalg.norm(pts[r] - pts[a]) <= d_max:
                    reach.add(r)
                    frontier.append(r)
        for fw in self.fixed_wings:
            p = self._pos[fw.node_id]
            near = [r for r in relays if np.linalg.norm(pts[r] - p) <= d_max]
            fw.relays_in_range.append(len(near))
            fw.connected.append(np.linalg.norm(pts[BASE_ID] - p) <= d_max
                                or any(r in reach for r in near))

    def step(self) -> None:
        self._update_positions()
        if self.clock.now() + 1e-9 >= self._next_second:
            self._sample_connectivity()
            for a in self.fixed_wings:
                tr = a.member.shim.truth()
                x, y = a.companion.kf.position
                a.track.append((self.clock.now(), tr.x, tr.y, float(x), float(y)))
            self._next_second += 1.0
        if self.sea is not None:
            self.sea.advance(self.clock.now())
        if self._radar is not None and self._radar[0].due(self.clock.now()):
            radar, to_station = self._radar
            scan = radar.revolve(self.vessels)
            if self.station is not None:
                self.station.on_radar(to_station(scan))
        self.fleet.step()
        t = self.clock.now()
        if self.station is not None:
            self.station.set_time(t)
        self.base.poll()
        if self.station is not None:
            self.station.tick(t)
        for a in self.fixed_wings:
            if a.plans is not None:
                a.plans.step()
                self._check_ground_station(a, t)
            c = a.companion
            # (a companion stopped, kill_companion, estimates nothing more: its frozen
            # estimate is no localization error)
            if c.steps and a.member.companion is not None and a.member.shim.t <= t + 1e-9:
                tr = a.member.shim.truth()
                x, y = c.kf.position
                a.err.append((t, math.hypot(x - tr.x, y - tr.y)))

    @staticmethod
    def _check_ground_station(a: Agent, t: float) -> None:
        """A fixed-wing's ground-station watch: after ``failsafe.gcs_loss_s`` of silence
        from the station, the configured action, once per loss (as the companion process
        does, :mod:`companion.gcs_watch`)."""
        if a.gcs is None or a.plans is None or a.failsafe is None or a.base_loiter is None:
            return
        event = a.gcs.update(t)
        if event == "lost":
            log.info("%s: ground station lost: nothing heard for %g s; %s", a.name,
                     a.gcs.loss_s, a.failsafe.action.value)
            a.plans.ground_station_lost(a.failsafe.action, a.base_loiter)
        elif event == "back":
            log.info("%s: ground station heard again", a.name)

    def run(self, duration: float, until: Callable[[], bool] | None = None,
            on_step: Callable[[float], None] | None = None) -> None:
        run_stepped(self.step, self.clock, duration, until, on_step)

    def metrics(self, agent: Agent, since: float = 0.0) -> FixedWingMetrics:
        sent = agent.mesh.stats.ticks
        got = len({round(t, 3) for t in self.base_states.get(agent.node_id, [])})
        heard = np.asarray(agent.mesh.stats.relays_heard)
        e = np.asarray([v for t, v in agent.err if t >= since])
        conn = np.asarray(agent.connected, float)
        near = np.asarray(agent.relays_in_range)
        return FixedWingMetrics(
            in_range_pct=100.0 * float(conn.mean()) if conn.size else 0.0,
            delivered_pct=100.0 * got / max(sent, 1),
            gt5_relays_pct=100.0 * float(np.mean(heard > 5)) if heard.size else 0.0,
            gt5_in_range_pct=100.0 * float(np.mean(near > 5)) if near.size else 0.0,
            loc_rmse_m=float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            loc_max_m=float(e.max()) if e.size else math.nan,
            fixes=agent.mesh.stats.fixes,
            rejected_fixes=agent.mesh.stats.rejected_fixes,
        )

    def report(self, since: float = 0.0) -> dict[str, Any]:
        """The world log's summary: per fixed-wing metrics and radio totals."""
        radio = {a.name: msgspec.structs.asdict(a.mesh.node.bus.stats)
                 for a in self.agents.values()}
        return {
            "sim_time_s": self.clock.now(),
            "seed": self.seed,
            "fixed_wings": {a.name: asdict(self.metrics(a, since)) for a in self.fixed_wings},
            "radio": radio,
        }

    def write_report(self, path: str | Path, since: float = 0.0) -> dict[str, Any]:
        rep = self.report(since)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(rep, indent=2))
        return rep
