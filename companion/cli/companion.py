"""`albatross companion`: the per-vehicle companion process (SITL or real autopilot)."""

from __future__ import annotations

import argparse
import csv
import logging
import math
import signal
import sys
from dataclasses import astuple, fields
from pathlib import Path
from typing import Any

from albatross.clock import Clock
from companion.detector_config import DEFAULT_RATE_HZ, MAX_RANGE_M, MAX_ROLL_DEG
from companion.vehicle import DEFAULT_VEHICLE_CONFIG

# Heavy imports live inside run(): `albatross --help` must not load the flight stack.

__all__ = ["register", "parse_host_port", "parse_start", "parse_triple"]

log = logging.getLogger(__name__)


def parse_host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got `{text}`") from None


def parse_triple(text: str, what: str, names: str = "X,Y,Z") -> tuple[float, float, float]:
    """Three comma-separated numbers; ValueError naming the option otherwise."""
    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{what} expects {names}, got `{text}`") from None
    return a, b, c


def parse_start(text: str) -> tuple[float, float, float]:
    """``X,Y,HEADING_DEG`` → (x, y, heading in radians)."""
    x, y, hdg = parse_triple(text, "--start", "X,Y,HEADING_DEG")
    return x, y, math.radians(hdg)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "companion",
        help="run the companion process of one vehicle (fixed-wing, relay or anchor)",
        description="Connect to one autopilot over MAVLink (the SITL shim, ArduPilot or PX4) "
        "and request GUIDED and arming. A fixed-wing flies the mission with the companion's "
        "estimator, path following and control loops, streaming SET_ATTITUDE_TARGET every "
        "autopilot step; a relay or anchor holds its position with SET_POSITION_TARGET. "
        "With --bus every role also joins the mesh: it shares its RF ranges and state, "
        "relays forward what they hear, anchors announce their known position, and a "
        "fixed-wing localizes itself on the ranges (SMACOF) and flies on that estimate.",
    )
    p.add_argument("--vehicle", help="name in the scenario's fleet (fw1, r3, a2): sets the "
                   "role and the mesh id")
    p.add_argument("--role", choices=["fixedwing", "relay", "anchor"],
                   help="role (default: from --vehicle, else fixedwing)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the built-in one)")
    p.add_argument("--position", help="relay/anchor hold position X,Y,Z "
                   "(an anchor defaults to its scenario position)")
    p.add_argument("--bus", help="mesh bus: `zenoh`, `zenoh:CONFIG.json5` or inline "
                   "`zenoh:{...}`; without it the vehicle is not on the mesh")
    p.add_argument("--ranging", help="ranging radio: udp://HOST:PORT or serial:///dev/X?baud=N")
    p.add_argument("--epoch", type=float,
                   help="mission epoch (Unix time) shared by the fleet; default: now")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550",
                   help="pymavlink connection string of the autopilot "
                   "(default: udpout:127.0.0.1:14550)")
    p.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG,
                   help="vehicle config TOML (gains, limits, speed curve)")
    p.add_argument("--mission", type=Path,
                   help="mission TOML (waypoints, speed, closed, laps); default: the "
                   "2000 m x 300 m test rectangle")
    p.add_argument("--start", default="0,0,0", help="initial estimate X,Y,HEADING_DEG")
    p.add_argument("--fixes", metavar="HOST:PORT",
                   help="receive position fixes as datagrams on this UDP address")
    p.add_argument("--system-id", type=int, default=1, help="autopilot system id")
    p.add_argument("--duration", type=float, default=math.inf,
                   help="stop after this much autopilot time [s]")
    p.add_argument("--log", type=Path, help="write the companion's per-step log (CSV)")
    p.add_argument("--tlog", type=Path, help="write a MAVLink telemetry log (.tlog)")
    p.add_argument("--sim-radio", action="store_true",
                   help="SITL fleet: send every mesh message to the world process, which "
                   "draws the radio channel (sitl/fleet/radio_client.py); never on hardware")
    p.add_argument("--sim-time", action="store_true",
                   help="stamp mesh messages with the autopilot's time instead of --epoch "
                   "wall time (a lockstep SITL fleet, where every autopilot starts at 0)")
    p.add_argument("--await-plan", action="store_true",
                   help="fixed-wing: loiter around the start point until the ground station "
                   "sends a plan over the mesh (wire.Plan), fly it, keep running after it")
    p.add_argument("--camera", metavar="SOURCE",
                   help="fixed-wing: run the vessel detector on this camera and send "
                   "detections over the mesh: a device index or a URL/file (OpenCV), or "
                   "`sim` for the SITL fleet's rendered camera (frames from the world's scene). "
                   f"Detections are reported within {MAX_RANGE_M:g} m, and marked when the "
                   f"frame was taken banked beyond {MAX_ROLL_DEG:g}°: the detector's envelope; "
                   "each is resent until the ground station acknowledges it")
    p.add_argument("--camera-rate", type=float, default=DEFAULT_RATE_HZ,
                   help="camera frames per second through the detector "
                   f"(default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--detector-threads", type=int, default=1, metavar="N",
                   help="CPU threads of the detector (default 1: one 640x360 frame takes "
                   "~30 ms on one core, far inside the frame period, and idle threads of a "
                   "multi-threaded detector spin on a shared CPU)")
    p.set_defaults(func=run)


class _FollowClock(Clock):
    """The mesh's clock in a lockstep SITL fleet: the autopilot time the companion has seen."""

    def __init__(self) -> None:
        self.source: Any = None  # the companion, once built

    def now(self) -> float:
        return float(self.source.t) if self.source is not None else 0.0

    def sleep_until(self, t: float) -> None:
        return None


def _vision(args: argparse.Namespace, mesh, holder: dict):
    """The fixed-wing's camera, detector and vision pipeline; detections go on the mesh."""
    from companion.camera import VideoCaptureSource
    from companion.detector import Detector
    from companion.vision import VisionPipeline

    if mesh is None:
        raise ValueError("--camera needs --bus: detections are sent over the mesh")
    if args.camera == "sim":
        if not args.sim_radio:
            raise ValueError("--camera sim is the SITL fleet's camera: it needs --sim-radio")
        from sitl.vision.scene_camera import SceneCamera  # SITL only, never on the hardware path

        source = SceneCamera(mesh.node.bus.inner, args.vehicle or "fw1")
    else:
        src: int | str = int(args.camera) if args.camera.isdigit() else args.camera
        source = VideoCaptureSource(src, clock=lambda: holder["c"].t)
    if args.detector_threads < 1:
        raise ValueError(f"--detector-threads {args.detector_threads} must be at least 1")
    detector = Detector(threads=args.detector_threads)

    def publish(d) -> None:
        c = holder["c"]
        std = float(max(c.kf.position_cov[0, 0], c.kf.position_cov[1, 1])) ** 0.5
        mesh.send_detection(d, std)

    # The detector's envelope (range, bank) is the pipeline's default, as in-process.
    return VisionPipeline(source, detector.detect, publish, rate_hz=args.camera_rate,
                          min_score=0.3)


class _NoRanging:
    """A vehicle without its own ranging radio: it only hears others' ranges."""

    def read(self, t: float) -> list:
        return []


def run(args: argparse.Namespace) -> int:
    import time

    from albatross.clock import EpochClock, WallClock
    from albatross.nodes import node_ids, role_of
    from albatross.scenario import default_scenario, load_scenario
    from companion import wire
    from companion.agent import MeshAgent, OwnState
    from companion.bus import open_bus
    from companion.fixes import UdpFixSource
    from companion.flight import (
        FixedWingCompanion,
        HoverCompanion,
        StepRecord,
        load_mission,
        rectangle_mission,
    )
    from companion.link import AutopilotLink
    from companion.mavio import MavEndpoint, TlogWriter, open_transport
    from companion.mesh import MeshNode, MeshRouter, random_first_seq
    from companion.plan_follower import PlanAssembler
    from companion.ranging import open_ranging
    from companion.vehicle import load_vehicle_config

    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    ids = node_ids(scenario)
    if args.vehicle is not None and args.vehicle not in ids:
        role_of(scenario, args.vehicle)  # raises with a message naming the fleet
    role = args.role or (role_of(scenario, args.vehicle).label if args.vehicle else "fixedwing")
    node_id = ids[args.vehicle] if args.vehicle else 101
    tier1 = {ids[a.id]: (a.x, a.y) for a in scenario.fleet.anchors}
    relay_ids = {ids[r] for r in scenario.fleet.relays}
    position = None
    if role != "fixedwing":
        if args.position:
            position = parse_triple(args.position, "--position")
        elif role == "anchor" and args.vehicle:
            a = next(a for a in scenario.fleet.anchors if a.id == args.vehicle)
            position = (a.x, a.y, a.z)
        else:
            raise ValueError(f"a {role} needs --position X,Y,Z")

    clock = WallClock()
    tlog = TlogWriter(args.tlog) if args.tlog else None
    endpoint = MavEndpoint(open_transport(args.mavlink), 190, 191, tlog=tlog,
                           time_source=clock.now, name="companion")
    vehicle = load_vehicle_config(args.vehicle_config)
    if role == "fixedwing":
        vehicle.check_planned_bank(scenario.fixed_wing.bank_limit_deg, "scenario")
    link = AutopilotLink(endpoint, clock, target_system=args.system_id,
                         loss_timeout_s=vehicle.link.loss_timeout_s)

    mesh: MeshAgent | None = None
    holder: dict[str, FixedWingCompanion] = {}
    follow = _FollowClock()
    plan_done = [False]  # the plan's last waypoint passed: loitering there
    hover: dict[str, HoverCompanion] = {}
    plans = PlanAssembler(node_id, scenario.fixed_wing.min_turn_radius)
    if args.bus:
        bus = open_bus(args.bus, node_id)
        if args.sim_radio:
            from sitl.fleet.radio_client import SimRadioBus

            bus = SimRadioBus(bus, node_id)
        node = MeshNode(bus, MeshRouter(node_id, relay=(role == "relay")), random_first_seq())
        ranging = open_ranging(args.ranging, node_id) if args.ranging else _NoRanging()
        mesh_clock = (follow if args.sim_time
                      else EpochClock(args.epoch if args.epoch is not None else time.time()))

        def own() -> OwnState:
            if role != "fixedwing":
                assert position is not None
                xyz = hover["c"].position if "c" in hover else position
                return OwnState(*xyz, pos_std=0.0, mode=wire.Mode.LOITER)
            c = holder["c"]
            (x, y), (vx, vy) = c.kf.position, c.kf.velocity
            std = float(max(c.kf.position_cov[0, 0], c.kf.position_cov[1, 1])) ** 0.5
            mode = (wire.Mode.LOITER if args.await_plan and (plans.current is None
                                                             or plan_done[0])
                    else wire.Mode.TRANSIT if plans.transit else wire.Mode.SEARCH)
            return OwnState(x, y, c.alt.h or 0.0, vx, vy, pos_std=std, mode=mode)

        def reposition(x: float, y: float, z: float) -> float:
            return hover["c"].move_to((x, y, z))

        roles = {"fixedwing": wire.Role.FIXED_WING, "relay": wire.Role.RELAY,
                 "anchor": wire.Role.ANCHOR}
        mesh = MeshAgent(node, roles[role], ranging, own, tier1, relay_ids, clock=mesh_clock,
                         on_reposition=reposition if role == "relay" else None)

    if role == "fixedwing":
        start = parse_start(args.start)
        fixes = UdpFixSource(*parse_host_port(args.fixes)) if args.fixes else mesh
        fw = scenario.fixed_wing
        mission = None
        if not args.await_plan:
            mission = load_mission(args.mission) if args.mission else rectangle_mission()
        vision = _vision(args, mesh, holder) if args.camera else None
        comp = FixedWingCompanion(vehicle, link, mission, start, fixes, vision=vision,
                                  loiter_speed=fw.speed_mps, loiter_altitude=fw.altitude_m)
        holder["c"] = comp
        if args.await_plan and mesh is not None:
            def on_plan(msg: wire.Plan) -> None:
                new = plans.add(msg)
                if new is not None:
                    comp.set_mission(new)
                    plan_done[0] = False
                    print(f"companion: flying plan {plans.current} "
                          f"({len(new.waypoints)} waypoints"
                          f"{', a transit' if plans.transit else ''})", flush=True)
                ack = plans.ack_for(msg)
                if ack is not None:
                    mesh.send_command(mesh_clock.now(), 0, wire.CommandCode.PLAN_RECEIVED,
                                      [float(ack)])

            mesh.node.on(wire.Plan, on_plan)
    else:
        assert position is not None
        comp = HoverCompanion(link, position, mesh.tick if mesh is not None else None,
                              speed_mps=scenario.relays.speed_mps)
        hover["c"] = comp
    follow.source = comp
    print(f"companion: {role} {args.vehicle or ''} (mesh id {node_id}) on {args.mavlink}"
          + (f", mesh {args.bus}" if args.bus else ""), flush=True)
    stop = False

    def _stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    written = 0
    writer = None
    log_f = None
    history = getattr(comp, "history", None)
    if args.log and history is not None:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        log_f = open(args.log, "w", newline="")  # noqa: SIM115 - closed below
        writer = csv.writer(log_f)
        writer.writerow([f.name for f in fields(StepRecord)])
    reported_loss = 0
    try:
        while not stop:
            endpoint.transport.wait(0.05)
            comp.process(endpoint.poll())
            link.service()
            if mesh is not None:
                mesh.tick(0.0)  # keeps relaying even while the autopilot is silent
            if link.loss_events > reported_loss:
                reported_loss = link.loss_events
                print("companion: autopilot link lost", file=sys.stderr, flush=True)
            if writer is not None and history is not None and len(history) > written:
                writer.writerows(astuple(r) for r in history[written:])
                written = len(history)
            if (mesh is not None and plans.current is not None and not plan_done[0]
                    and plans.trigger.due(comp.t, comp.path.i)):
                mesh.send_command(mesh_clock.now(), 0, wire.CommandCode.REQUEST_RELAY_CONFIG,
                                  [1.0])
            if (args.await_plan and plans.current is not None and not plan_done[0]
                    and getattr(comp, "finished", False)):
                comp.hold_at_last_waypoint(scenario.fixed_wing.min_turn_radius)
                plan_done[0] = True
                print(f"companion: plan {plans.current} done at t={comp.t:.1f} s, loitering",
                      flush=True)
            if comp.t >= args.duration:
                break
            if getattr(comp, "finished", False) and not args.await_plan:
                break
    except KeyboardInterrupt:
        pass
    finally:
        if log_f is not None:
            log_f.close()
        endpoint.close()
        if mesh is not None:
            mesh.node.close()
        if args.fixes and isinstance(comp, FixedWingCompanion) and comp.fix_source is not None:
            comp.fix_source.close()  # type: ignore[union-attr]
    print(f"companion: done at t={comp.t:.1f} s, finished={getattr(comp, 'finished', False)}",
          flush=True)
    if mesh is not None and mesh.outbox.stats.sent:
        st = mesh.outbox.stats
        print(f"companion: detections sent {st.sent}, acknowledged {st.acked} ({st.recovered} "
              f"on a resent copy; {st.resent} copies resent), unacknowledged {len(mesh.outbox)}"
              + (f", given up {st.dropped} (outbox full)" if st.dropped else ""),
              flush=True)
    return 0
