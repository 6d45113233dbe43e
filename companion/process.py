"""The companion process of one vehicle (``albatross companion``), as an object.

:class:`CompanionProcess` is the program a vehicle runs, on hardware or in the SITL fleet:
one autopilot over MAVLink, optionally the mesh, and the role's companion (a fixed-wing
flying a mission or the ground station's plans, a relay or anchor holding a position).
Its state is named: the MAVLink ``endpoint`` and ``link``, the ``mesh`` agent, the
``companion``, the fixed-wing's ``follower`` (:class:`~companion.plan_follower.PlanFollower`,
the same object the in-process missions fly with) and ``vision``, the per-step log.
Its life is four steps: :meth:`~CompanionProcess.build`, :meth:`~CompanionProcess.step`
until it is told to stop or its mission ends, :meth:`~CompanionProcess.shutdown`, and the
:meth:`~CompanionProcess.summary` lines the fleet's tests and operators read.

Control is the pilot's until the companion is told to take it: a fixed-wing engages its
autopilot (:meth:`~companion.link.AutopilotLink.engage`) on ``--engage`` or on the ground
station's ``Command ENGAGE`` (each order id once; an order without an id is ignored), and
the link lets go on its own when the pilot or the autopilot changes the mode; each release
goes to the ground station as one ``Command RELEASED`` (the link's typed cause as a
``wire.ReleaseReason``, the autopilot's mode) and a printed line. An ENGAGE refused -- by
the flight phase (on the ground, taking off, landing) or by the link (the autopilot says it
is on the ground) -- is answered the same way, ``RELEASED`` with NOT_AIRBORNE, so the
station stops sending its copies and the operator sees why. One told while the companion,
started in flight (a restart), has no estimate yet (:mod:`companion.flight`: until the
autopilot's own position or a mesh fix starts it) waits, and is carried out once it has one
(a later order drops it). The operator's
ARM (only on the ground), TAKEOFF, RETURN and LAND commands go to the link; a DISARM is
refused (the companion never disarms). The fixed-wing's flight phase
(:class:`~companion.phases.FlightPhases`) is stepped on the link's telemetry, printed when
it changes and told in its ``State``. A relay or anchor takes control at start, as ever.

Failsafes (``docs/safety.md``): the autopilot silent for the vehicle config's
``link.loss_timeout_s`` -- the link lets go (``Command RELEASED`` LINK_LOST) and a ``State`` of
mode FAILSAFE goes out at once; back, the companion flies nothing until told again. The ground
station silent for ``failsafe.gcs_loss_s`` once its heartbeat has been heard -- the configured
``failsafe.gcs_loss_action`` (:mod:`companion.gcs_watch`: finish the plan then loiter over the
base, return there now, or continue).

What the process was asked comes as :class:`CompanionOptions` (typed; the command line
builds them in :mod:`companion.cli.companion`). The seams the SITL fills, the camera and the
simulated radio, are resolved by name from entry points (:mod:`companion.registry`): this
module imports nothing of ``sitl/`` or ``groundstation/``.
"""

from __future__ import annotations

import csv
import math
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import astuple, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

from albatross.clock import Clock, EpochClock, WallClock
from albatross.nodes import node_ids, role_of
from albatross.roles import Role
from albatross.scenario import Scenario, default_scenario, load_scenario
from companion import registry, wire
from companion.agent import MeshAgent, OwnState
from companion.bus import Bus, open_bus
from companion.camera import CameraContext, CameraFactory, FrameSource, camera_factory
from companion.detector_config import DEFAULT_RATE_HZ, TRAINED_FRAME_WIDTH
from companion.fixes import UdpFixSource
from companion.flight import (
    FixedWingCompanion,
    HoverCompanion,
    StepRecord,
    load_mission,
    rectangle_mission,
)
from companion.gcs_watch import GcsLossAction, GcsWatch
from companion.link import AutopilotLink, ControlState, Release
from companion.mavio import COMPANION_COMPONENT_ID, MavEndpoint, TlogWriter, open_transport
from companion.mesh import MeshNode, MeshRouter, random_first_seq
from companion.phases import ORDER_OF_CODE, FlightPhases, Order, Telemetry, reason_code
from companion.plan_follower import PlanFollower
from companion.ranging import open_ranging
from companion.signing import Signing
from companion.vehicle import DEFAULT_VEHICLE_CONFIG, VehicleConfig, load_vehicle_config

if TYPE_CHECKING:
    from companion.vision import VisionPipeline

__all__ = ["CompanionOptions", "CompanionProcess", "SIM_RADIO"]

#: The bus wrapper ``--sim-radio`` asks for (:data:`companion.registry.BUS_WRAPPERS`).
SIM_RADIO = "sim-radio"
#: Mesh id of a vehicle run without ``--vehicle`` (the first fixed-wing's).
DEFAULT_NODE_ID = 101
#: Order ids remembered per order code: copies of an order may arrive late and out of order
#: over the relays, but not after this many newer orders of the same code.
ORDERS_REMEMBERED = 32
#: Where a takeoff is done [m above home]: ArduPlane's TKOFF_ALT default (its TAKEOFF mode
#: then loiters on in TAKEOFF; PX4 leaves AUTO.TAKEOFF for AUTO.LOITER by itself).
TAKEOFF_ALTITUDE_M = 50.0


@dataclass(frozen=True)
class CompanionOptions:
    """What one companion process is asked to do (``albatross companion --help`` says each).

    ``role`` None: the role of ``vehicle`` in the scenario's fleet, else a fixed-wing.
    ``position`` is a relay's or anchor's hold position (an anchor's defaults to the
    scenario's), ``start`` a fixed-wing's initial estimate (x, y, heading in radians),
    ``fixes`` the (host, port) position fixes arrive on.
    """

    vehicle: str | None = None
    role: Role | None = None
    scenario: Path | None = None
    position: tuple[float, float, float] | None = None
    bus: str | None = None
    ranging: str | None = None
    epoch: float | None = None
    mavlink: str = "udpout:127.0.0.1:14550"
    #: the serial baud when ``mavlink`` names a serial port without one (None: 921600)
    baud: int | None = None
    #: MAVLink 2 signing key file (companion/signing.py); None: unsigned
    signing_key: Path | None = None
    vehicle_config: Path = DEFAULT_VEHICLE_CONFIG
    mission: Path | None = None
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fixes: tuple[str, int] | None = None
    #: the autopilot's system id, which the companion takes as its own (with component 191)
    system_id: int = 1
    duration: float = math.inf
    log: Path | None = None
    tlog: Path | None = None
    sim_radio: bool = False
    sim_time: bool = False
    await_plan: bool = False
    camera: str | None = None
    camera_rate: float = DEFAULT_RATE_HZ
    detector_threads: int = 1
    #: "auto" (ONNX Runtime when installed, else PyTorch), "onnxruntime" or "torch"
    detector_backend: str = "auto"
    #: take control of the autopilot at start (a relay or anchor always does)
    engage: bool = False
    #: the autopilot's kind: "auto" (from its HEARTBEAT), "ardupilot" or "px4"; None: the
    #: vehicle config's ``link.autopilot``
    autopilot: str | None = None


class _CompanionTime(Clock):
    """The mesh's clock in a lockstep SITL fleet (``--sim-time``): the autopilot time the
    companion has seen, which every vehicle of the fleet shares."""

    def __init__(self, now: Callable[[], float]) -> None:
        self._now = now

    def now(self) -> float:
        return self._now()

    def sleep_until(self, t: float) -> None:
        return None


class _NoRanging:
    """A vehicle without its own ranging radio: it only hears others' ranges."""

    def read(self, t: float) -> list:
        return []


class _StepLog:
    """The fixed-wing's per-step CSV (``--log``): :class:`StepRecord`'s fields as the header,
    then each step once flown (appended as the loop goes, so a killed process keeps its log)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(path, "w", newline="")  # noqa: SIM115 - closed by close()
        self._writer = csv.writer(self._f)
        self._writer.writerow([f.name for f in fields(StepRecord)])
        self._written = 0

    def write(self, history: Sequence[StepRecord]) -> None:
        if len(history) > self._written:
            self._writer.writerows(astuple(r) for r in history[self._written:])
            self._written = len(history)

    def close(self) -> None:
        self._f.close()


class CompanionProcess:
    """The companion process of one vehicle (see the module docstring).

    Constructing one checks what it was asked and resolves its identity (mesh id, role,
    hold position) and its seams (camera, bus wrapper) by name, opening nothing, so a
    wrong option is an error before any socket or device opens. :meth:`run` does the rest.
    """

    def __init__(self, opts: CompanionOptions, scenario: Scenario | None = None,
                 clock: Clock | None = None) -> None:
        self.opts = opts
        #: a test's simulated clock, for the link and (unless --sim-time) the mesh
        self._given_clock = clock
        if scenario is None:
            scenario = load_scenario(opts.scenario) if opts.scenario else default_scenario()
        self.scenario = scenario
        self.node_id, self.role, self.hold = self._identity()
        if not 1 <= opts.system_id <= 254:
            # 0 is MAVLink's broadcast; 255 is SYSID_MYGCS's default: ArduPilot would take
            # the companion's heartbeat for the ground station's and miss a lost GCS link.
            raise ValueError(f"--system-id {opts.system_id}: the autopilot's system id is "
                             "1..254 (255 is the ground station's)")
        fixed_wing = self.role is Role.FIXED_WING
        if fixed_wing and opts.camera is not None:
            if opts.bus is None:
                raise ValueError("--camera needs --bus: detections are sent over the mesh")
            if opts.detector_threads < 1:
                raise ValueError(f"--detector-threads {opts.detector_threads} must be at "
                                 "least 1")
        #: how the camera opens (a relay's --camera is ignored, as it always was)
        self.camera: CameraFactory | None = (camera_factory(opts.camera)
                                             if fixed_wing and opts.camera is not None else None)
        self.bus_wrappers: tuple[str, ...] = (SIM_RADIO,) if opts.sim_radio else ()
        self._wrap = [registry.load(registry.BUS_WRAPPERS, name, f"--{name}")
                      for name in self.bus_wrappers] if opts.bus else []
        # Opened by build():
        self.clock: Clock = clock if clock is not None else WallClock()
        self.endpoint: MavEndpoint | None = None
        self.link: AutopilotLink | None = None
        self.vehicle: VehicleConfig | None = None
        self.session: Bus | None = None  #: the process's own bus, before any wrapper
        self.mesh_clock: Clock | None = None
        self.mesh: MeshAgent | None = None
        self.companion: FixedWingCompanion | HoverCompanion | None = None
        self.follower: PlanFollower | None = None
        self.camera_source: FrameSource | None = None
        self.vision: VisionPipeline | None = None
        self.step_log: _StepLog | None = None
        #: a fixed-wing's flight phase, stepped on the link's telemetry
        self.phases: FlightPhases | None = None
        #: ``Command RELEASED`` sent (one per release of the link), for the summary
        self.releases: list[tuple[float, wire.ReleaseReason, str]] = []
        #: per order code, the ids of the latest orders acted on (their copies share them)
        self._orders_acted: dict[int, deque[int]] = {}
        self._link_lost = False  #: the autopilot link's loss as last reported
        #: an ENGAGE told before an estimate started in flight had begun: carried out then
        self._engage_deferred = False
        #: a fixed-wing on the mesh: whether the ground station is still heard
        self.gcs: GcsWatch | None = None
        self._stop = False

    # -- identity ------------------------------------------------------------------------

    def _identity(self) -> tuple[int, Role, tuple[float, float, float] | None]:
        """(mesh id, role, hold position): from --vehicle's place in the fleet, --role
        and --position. ValueError for a name not in the fleet or a hover role with no
        position."""
        s, o = self.scenario, self.opts
        in_fleet = role_of(s, o.vehicle) if o.vehicle is not None else None  # raises
        if in_fleet is Role.BASE:
            raise ValueError("`base` is the ground station (node 0), not a vehicle: "
                             "run `albatross groundstation`")
        role = o.role if o.role is not None else (in_fleet if in_fleet is not None
                                                  else Role.FIXED_WING)
        node_id = node_ids(s)[o.vehicle] if o.vehicle is not None else DEFAULT_NODE_ID
        if role is Role.FIXED_WING:
            return node_id, role, None
        if o.position is not None:
            return node_id, role, o.position
        anchor = next((a for a in s.fleet.anchors if a.id == o.vehicle), None)
        if role is Role.ANCHOR and anchor is not None:
            return node_id, role, (anchor.x, anchor.y, anchor.z)
        raise ValueError(f"a {role.label} needs --position X,Y,Z")

    # -- build ---------------------------------------------------------------------------

    def build(self) -> None:
        """Open the autopilot link, join the mesh (with --bus) and build the role's
        companion; the order matters: the companion's position fixes come from the mesh."""
        o = self.opts
        # Stamped from the wall clock now (the process's start) plus its clock's time, which
        # starts at 0 (simulated in SITL): a log viewer dates the flight, not 1970.
        tlog = TlogWriter(o.tlog, epoch_us=int(time.time() * 1e6)) if o.tlog else None
        # A part of the vehicle: the autopilot's system id, the onboard computer's component
        # (docs/autopilots.md, "Links").
        signing = (Signing.from_key_file(o.signing_key, "companion")
                   if o.signing_key is not None else None)  # SigningError names the file
        self.endpoint = MavEndpoint(open_transport(o.mavlink, o.baud), o.system_id,
                                    COMPANION_COMPONENT_ID, tlog=tlog,
                                    time_source=self.clock.now, name="companion",
                                    signing=signing)
        self.vehicle = load_vehicle_config(o.vehicle_config)
        if self.role is Role.FIXED_WING:
            self.vehicle.check_planned_bank(self.scenario.fixed_wing.bank_limit_deg, "scenario")
        self.link = AutopilotLink(self.endpoint, self.clock, target_system=o.system_id,
                                  loss_timeout_s=self.vehicle.link.loss_timeout_s,
                                  autopilot=o.autopilot or self.vehicle.link.autopilot,
                                  lockstep=o.sim_time,
                                  release_on_loss=self.role is Role.FIXED_WING)
        if o.bus:
            self.mesh = self._join_mesh(o.bus)
        if self.role is Role.FIXED_WING:
            self.companion = self._build_fixed_wing()
            if o.log is not None:
                self.step_log = _StepLog(o.log)
            self.phases = FlightPhases(takeoff_altitude_m=TAKEOFF_ALTITUDE_M)
            self.link.on_release = self._on_release
            if self.mesh is not None:
                self.mesh.node.on(wire.Command, self._on_command)
                self.gcs = GcsWatch(self.vehicle.failsafe.gcs_loss_s)
                self.mesh.node.on(None, self._on_mesh_message)
            if o.engage:
                self.carry_out(Order.ENGAGE)
        else:
            self.companion = self._build_hover()
            self.link.engage()  # a relay or anchor holds its position from the start

    def _join_mesh(self, bus_spec: str) -> MeshAgent:
        o = self.opts
        self.session = open_bus(bus_spec, self.node_id)
        bus = self.session
        for wrap in self._wrap:
            bus = wrap(bus, self.node_id)
        ids = node_ids(self.scenario)
        # The fleet's ids: a message from, or naming, any other is a forgery (dropped).
        node = MeshNode(bus, MeshRouter(self.node_id, relay=self.role is Role.RELAY),
                        random_first_seq(), roster=frozenset(ids.values()))
        ranging = open_ranging(o.ranging, self.node_id) if o.ranging else _NoRanging()
        tier1 = {ids[a.id]: (a.x, a.y) for a in self.scenario.fleet.anchors}
        relay_ids = {ids[r] for r in self.scenario.fleet.relays}
        if o.sim_time:
            self.mesh_clock = _CompanionTime(self._t)
        elif self._given_clock is not None:
            self.mesh_clock = self._given_clock
        else:
            self.mesh_clock = EpochClock(o.epoch if o.epoch is not None else time.time())
        return MeshAgent(node, self.role, ranging, self._own_state, tier1, relay_ids,
                         clock=self.mesh_clock,
                         on_reposition=self._reposition if self.role is Role.RELAY else None)

    def _build_fixed_wing(self) -> FixedWingCompanion:
        o, fw = self.opts, self.scenario.fixed_wing
        assert self.vehicle is not None and self.link is not None
        fixes = UdpFixSource(*o.fixes) if o.fixes else self.mesh
        mission = None
        if not o.await_plan:
            mission = load_mission(o.mission) if o.mission else rectangle_mission()
        if self.camera is not None:
            self.vision = self._build_vision(self.camera)
        # Started in flight (a restart), ``--start`` is the runway: the estimate starts
        # from the autopilot's own instead, and no external navigation goes out until then.
        comp = FixedWingCompanion(self.vehicle, self.link, mission, o.start, fixes,
                                  vision=self.vision, loiter_speed=fw.speed_mps,
                                  loiter_altitude=fw.altitude_m, in_flight_start="autopilot",
                                  on_event=self._say)
        self.follower = PlanFollower(self.node_id, comp, self._send_command,
                                     radius=fw.min_turn_radius, on_event=self._say)
        if o.await_plan and self.mesh is not None:
            self.mesh.node.on(wire.Plan, self.follower.on_plan)
        return comp

    def _build_vision(self, camera: CameraFactory) -> VisionPipeline:
        """The detector, camera and vision pipeline; detections go on the mesh.

        The detector opens first (a runtime or weights file missing is an error before a
        device opens). A hardware camera delivers frames in the vehicle config's
        ``[camera]`` pinhole, rectified with its calibration, and the pipeline projects
        with that pinhole; the SITL's ``sim`` camera renders its own (the same pinhole: the
        shipped ``aerosonde.toml`` holds ``companion/data/camera.toml``'s camera at the
        detector's 640 × 360)."""
        # A runtime (ONNX Runtime, or PyTorch: seconds to import, ~200 MB) loads only for a
        # vehicle with a camera.
        from companion.detector_runtime import open_detector
        from companion.vision import VisionPipeline

        o = self.opts
        assert self.vehicle is not None
        detector = open_detector(backend=o.detector_backend, threads=o.detector_threads)
        self._say(f"detector {detector.backend} ({detector.weights.name})")
        self.camera_source = camera(CameraContext(clock=self._t, vehicle=o.vehicle,
                                                  bus=self.session,
                                                  bus_wrappers=self.bus_wrappers,
                                                  camera=self.vehicle.camera))
        if abs(self.vehicle.camera.width / TRAINED_FRAME_WIDTH - 1.0) > 0.25:
            self._say(f"warning: [camera] width {self.vehicle.camera.width} px: the detector "
                      f"was trained on {TRAINED_FRAME_WIDTH} px frames (vessels of another "
                      "apparent size, and more work a frame)")
        # The detector's envelope (range, bank) is the pipeline's default, as in-process.
        return VisionPipeline(self.camera_source, detector.detect, self._publish_detection,
                              rate_hz=o.camera_rate, camera=self.vehicle.camera.pinhole,
                              min_score=0.3)

    def _build_hover(self) -> HoverCompanion:
        assert self.link is not None and self.hold is not None
        return HoverCompanion(self.link, self.hold,
                              self.mesh.tick if self.mesh is not None else None,
                              speed_mps=self.scenario.relays.speed_mps)

    # -- what the parts ask of the process -------------------------------------------------

    def _t(self) -> float:
        """The companion's time [s]: its autopilot's, 0 before the companion exists."""
        return float(self.companion.t) if self.companion is not None else 0.0

    def _own_state(self) -> OwnState:
        """What the mesh agent tells others of this vehicle: a fixed-wing's mode is its
        flight phase's (the plan's while engaged)."""
        c = self.companion
        if not isinstance(c, FixedWingCompanion):
            assert self.hold is not None
            xyz = c.position if c is not None else self.hold
            lost = self.link is not None and self.link.lost
            return OwnState(*xyz, pos_std=0.0,
                            mode=wire.Mode.FAILSAFE if lost else wire.Mode.LOITER)
        assert self.follower is not None
        me = self.follower.own_state()
        if self.phases is None or self.link is None:
            return me
        tel = Telemetry.from_link(self.link)
        return replace(me, mode=int(self.phases.wire_mode(self.follower.mode, tel)),
                       armed=tel.armed)

    # -- control: orders in, releases out -------------------------------------------------

    def _on_command(self, msg: wire.Command) -> None:
        """A ground station's order to this fixed-wing (ENGAGE, ARM, TAKEOFF, RETURN, LAND;
        a DISARM is refused). The copies of an order share its id: acted on once."""
        if msg.sender != 0 or msg.target not in (self.node_id, wire.BROADCAST):
            return
        if msg.code == wire.CommandCode.DISARM:
            self._say("DISARM from the ground station refused: the companion never disarms")
            return
        order = ORDER_OF_CODE.get(msg.code)
        if order is None:
            return
        if len(msg.params) != 1:
            # Without an id its copies cannot be told apart: each would be carried out.
            self._say(f"{order} from the ground station without an order id ignored")
            return
        oid = int(msg.params[0])
        acted = self._orders_acted.setdefault(msg.code, deque(maxlen=ORDERS_REMEMBERED))
        if oid in acted:
            return  # another copy of an order acted on (or refused)
        acted.append(oid)
        self._say(f"{order} from the ground station")
        self.carry_out(order)

    def carry_out(self, order: Order) -> bool:
        """Hand ``order`` to the link if the flight phase allows it now (ARM only on the
        ground); False, with a printed line, if it is refused here or by the link."""
        assert self.link is not None and self.phases is not None
        ok, why = self.phases.allows(order, Telemetry.from_link(self.link))
        if not ok:
            self._say(f"{order} refused: {why}")
            if order is Order.ENGAGE:
                self._report_release(wire.ReleaseReason.NOT_AIRBORNE, f"engage refused: {why}")
            return False
        c = self.companion
        self._engage_deferred = False  # a later order overrides an engage still waiting
        if order is Order.ENGAGE and isinstance(c, FixedWingCompanion) and c.nav_source is None:
            # Started in flight: nothing to fly on until the autopilot's estimate (or a mesh
            # fix) has started its own; refused, the station would not engage it again.
            self._engage_deferred = True
            self._say("ENGAGE deferred: no position estimate yet (started in flight); "
                      "engaging once it has one")
            return False
        link = self.link
        act = {Order.ARM: link.arm, Order.TAKEOFF: link.takeoff, Order.ENGAGE: link.engage,
               Order.RETURN: link.return_to_launch, Order.LAND: link.land}[order]
        if not act():  # (an engage the link refused has reported its release)
            self._say(f"{order} refused by the link")
            return False
        self.phases.ordered(order)
        return True

    def _on_release(self, release: Release) -> None:
        """The link has let go (or refused to take control): one ``Command RELEASED`` to
        the ground station and a printed line."""
        if self.phases is not None:
            self.phases.released()
        self._report_release(reason_code(release), str(release))

    def _report_release(self, code: wire.ReleaseReason, text: str) -> None:
        """``Command RELEASED`` [reason, the autopilot's mode] to the ground station, and a
        printed line."""
        assert self.link is not None
        custom_mode = self.link.mode or 0
        self.releases.append((self._t(), code, text))
        self._say(f"released control at t={self._t():.1f} s: {text} ({code.name.lower()}, "
                  f"autopilot mode {custom_mode})")
        if self.mesh is not None and self.mesh_clock is not None:
            self._send_command(wire.CommandCode.RELEASED, [float(code), float(custom_mode)])

    # -- failsafes ------------------------------------------------------------------------

    def _on_mesh_message(self, msg: wire.Message) -> None:
        """Any message of the ground station's (node 0) shows it alive: its plans, orders,
        acknowledgements and heartbeat."""
        if msg.sender == 0 and self.gcs is not None and self.mesh_clock is not None:
            self.gcs.heard(self.mesh_clock.now(), heartbeat=isinstance(msg, wire.State))

    def _check_autopilot_link(self) -> None:
        """The autopilot link lost or back: a line, and a ``State`` on the mesh at once (its
        mode FAILSAFE while lost), not at the next period: the station hears of a loss
        within the link's ``loss_timeout_s`` plus one pass of the loop. The link has let go
        already (``Command RELEASED`` LINK_LOST); back, it flies nothing until told."""
        assert self.link is not None
        if self.link.lost == self._link_lost:
            return
        self._link_lost = self.link.lost
        if self._link_lost:
            print(f"companion: autopilot link lost at t={self._t():.1f} s", file=sys.stderr,
                  flush=True)
        else:
            control = self.link.control
            self._say(f"autopilot link back at t={self._t():.1f} s; control "
                      f"{control.name.lower()}"
                      + (" until the ground station engages"
                         if control is ControlState.RELEASED else ""))
        if self.mesh is not None:
            self.mesh.send_state_now()

    def _check_ground_station(self) -> None:
        """The ground station silent for ``failsafe.gcs_loss_s``: the configured action
        (:mod:`companion.gcs_watch`), once per loss."""
        if self.gcs is None or self.mesh_clock is None or self.follower is None:
            return
        event = self.gcs.update(self.mesh_clock.now())
        if event is None:
            return
        assert self.vehicle is not None
        action = self.vehicle.failsafe.action
        if event == "back":
            self._say("ground station heard again; flying on as it is until it sends a plan")
            return
        self._say(f"ground station lost: nothing heard for {self.gcs.loss_s:g} s; "
                  f"{action.value}")
        bx, by, _ = self.scenario.fleet.base_station
        base = (float(bx), float(by), float(self.scenario.fixed_wing.altitude_m))
        if (action is GcsLossAction.FINISH and not self.opts.await_plan
                and self.follower.plans.current is None):
            return  # the command line's mission: flown to its end, where the process ends
        self.follower.ground_station_lost(action, base)

    def _reposition(self, x: float, y: float, z: float) -> float:
        assert isinstance(self.companion, HoverCompanion)
        return self.companion.move_to((x, y, z))

    def _send_command(self, code: wire.CommandCode, params: list[float]) -> None:
        """A ``wire.Command`` to the ground station (node 0)."""
        assert self.mesh is not None and self.mesh_clock is not None
        self.mesh.send_command(self.mesh_clock.now(), 0, code, params)

    def _publish_detection(self, d) -> None:
        assert self.mesh is not None and isinstance(self.companion, FixedWingCompanion)
        self.mesh.send_detection(d, self.companion.pos_std)

    @staticmethod
    def _say(text: str) -> None:
        print(f"companion: {text}", flush=True)

    # -- run -----------------------------------------------------------------------------

    def step(self) -> bool:
        """One pass of the loop: MAVLink in and out, the mesh, the log, the plan's duties.
        False once the process should end (--duration reached, or a mission given on the
        command line flown)."""
        assert self.endpoint is not None and self.link is not None
        c = self.companion
        assert c is not None
        self.endpoint.transport.wait(0.05)
        c.process(self.endpoint.poll())
        self.link.service()
        if self.mesh is not None:
            self.mesh.tick(0.0)  # keeps relaying even while the autopilot is silent
        self._check_autopilot_link()
        self._check_ground_station()
        if (self._engage_deferred and isinstance(c, FixedWingCompanion)
                and c.nav_source is not None):
            self._engage_deferred = False
            self._say(f"estimate started at t={c.t:.1f} s: carrying out the deferred ENGAGE")
            self.carry_out(Order.ENGAGE)
        if self.phases is not None:
            new = self.phases.update(Telemetry.from_link(self.link))
            if new is not None:
                self._say(f"phase {new} at t={c.t:.1f} s")
        if self.step_log is not None and isinstance(c, FixedWingCompanion):
            self.step_log.write(c.history)
        if self.follower is not None:
            self.follower.step()  # the relay request when due, the loiter at the plan's end
        if c.t >= self.opts.duration:
            return False
        return not (self._finished() and not self.opts.await_plan)

    def _finished(self) -> bool:
        return isinstance(self.companion, FixedWingCompanion) and self.companion.finished

    def stop(self, *_: object) -> None:
        """Ask the loop to end after its current step (the SIGTERM handler)."""
        self._stop = True

    def run(self) -> int:
        """Build, loop until stopped (SIGTERM, Ctrl-C) or done, shut down, print the
        summary; the exit status."""
        try:
            self.build()
            self._say(f"{self.role.label} {self.opts.vehicle or ''} (mesh id {self.node_id}) "
                      f"on {self.opts.mavlink}"
                      + (f", mesh {self.opts.bus}" if self.opts.bus else ""))
            signal.signal(signal.SIGTERM, self.stop)
            while not self._stop and self.step():
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.shutdown()
        for line in self.summary():
            print(line, flush=True)
        return 0

    def shutdown(self) -> None:
        """Close what :meth:`build` opened (whatever of it was opened)."""
        if self.step_log is not None:
            self.step_log.close()
        if self.endpoint is not None:
            self.endpoint.close()
        if self.mesh is not None:
            self.mesh.node.close()  # and the bus session under it
        elif self.session is not None:
            self.session.close()
        close_camera = getattr(self.camera_source, "close", None)
        if close_camera is not None:
            close_camera()
        c = self.companion
        if self.opts.fixes and isinstance(c, FixedWingCompanion) and c.fix_source is not None:
            c.fix_source.close()  # type: ignore[union-attr]

    def summary(self) -> list[str]:
        """The closing lines: where the companion ended, and what became of its detections."""
        c = self.companion
        lines = [f"companion: done at t={self._t():.1f} s, finished={self._finished()}"]
        if self.endpoint is not None and self.endpoint.signing is not None:
            lines.append(f"companion: MAVLink {self.endpoint.signing.summary()}")
        if c is None:
            return lines
        if self.mesh is not None and self.mesh.node.drops.counts:
            lines.append(f"companion: mesh messages dropped: {self.mesh.node.drops.summary()}")
        if self.releases:
            lines.append(f"companion: released control {len(self.releases)} time(s): "
                         + "; ".join(f"t={t:.1f} s {why}" for t, _, why in self.releases))
        if self.mesh is not None and self.mesh.outbox.stats.sent:
            st = self.mesh.outbox.stats
            lines.append(
                f"companion: detections sent {st.sent}, acknowledged {st.acked} ({st.recovered} "
                f"on a resent copy; {st.resent} copies resent), unacknowledged "
                f"{len(self.mesh.outbox)}"
                + (f", given up {st.dropped} (outbox full)" if st.dropped else ""))
        return lines
