"""`albatross companion`: the per-vehicle companion process (SITL or real autopilot)."""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING

from albatross.roles import Role
from companion.detector_config import DEFAULT_RATE_HZ, MAX_RANGE_M, MAX_ROLL_DEG
from companion.vehicle import DEFAULT_VEHICLE_CONFIG

# The process (companion/process.py) is imported inside run(): `albatross --help` must not
# load the flight stack.
if TYPE_CHECKING:
    from companion.process import CompanionOptions

__all__ = ["register", "options_from_args", "parse_host_port", "parse_start", "parse_triple"]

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
        description="Connect to one autopilot over MAVLink (the SITL shim, ArduPlane or PX4). "
        "A fixed-wing takes control only when told (--engage, or the ground station's "
        "ENGAGE over the mesh) and only once the autopilot is armed, airborne and healthy; "
        "it then flies the mission with the companion's estimator, path following and "
        "control loops, streaming SET_ATTITUDE_TARGET every autopilot step, and lets go "
        "(reporting RELEASED on the mesh) as soon as the pilot or the autopilot changes the "
        "mode. It never arms in flight and never disarms; the operator's ARM (on the "
        "ground), TAKEOFF, RETURN and LAND arrive over the mesh. A relay or anchor takes "
        "control at start and holds its position with SET_POSITION_TARGET. "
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
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550", metavar="CONNECTION",
                   help="the autopilot's MAVLink link: serial:/dev/ttyAMA0:921600 (a UART; "
                   "serial:/dev/ttyACM0 or a bare /dev/ttyACM0[:BAUD] for USB), "
                   "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or tcpin:HOST:PORT "
                   "(default: udpout:127.0.0.1:14550, the SITL shim)")
    p.add_argument("--baud", type=int, metavar="N",
                   help="serial baud when --mavlink names none (default 921600, the "
                   "autopilot's companion port: ArduPilot SERIALn_BAUD 921, PX4 "
                   "SER_TEL2_BAUD 921600)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing with the autopilot: the key (64 hex digits, "
                   "`openssl rand -hex 32`, mode 600; the autopilot set to the same one, "
                   "docs/deploy.md); its timestamp is kept in FILE.timestamp, which must be "
                   "writable. Every frame sent is signed; unsigned, badly signed and replayed "
                   "frames are refused (default: no signing)")
    p.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG,
                   help="vehicle config TOML (gains, limits, speed curve)")
    p.add_argument("--mission", type=Path,
                   help="mission TOML (waypoints, speed, closed, laps); default: the "
                   "2000 m x 300 m test rectangle")
    p.add_argument("--start", default="0,0,0", help="initial estimate X,Y,HEADING_DEG")
    p.add_argument("--fixes", metavar="HOST:PORT",
                   help="receive position fixes as datagrams on this UDP address")
    p.add_argument("--system-id", type=int, default=1,
                   help="the autopilot's system id (SYSID_THISMAV / MAV_SYS_ID, default 1): "
                   "the companion listens to that system's autopilot only and speaks as its "
                   "component 191 (onboard computer)")
    p.add_argument("--autopilot", choices=["auto", "ardupilot", "px4"],
                   help="the autopilot's kind (default: the vehicle config's link.autopilot; "
                   "`auto`: from its HEARTBEAT)")
    p.add_argument("--engage", action="store_true",
                   help="fixed-wing: take control at start (once the autopilot is armed, "
                   "airborne and healthy) instead of waiting for the ground station's ENGAGE")
    p.add_argument("--duration", type=float, default=math.inf,
                   help="stop after this much autopilot time [s]")
    p.add_argument("--log", type=Path, help="write the companion's per-step log (CSV)")
    p.add_argument("--tlog", type=Path, help="write a MAVLink telemetry log (.tlog)")
    p.add_argument("--sim-radio", action="store_true",
                   help="SITL fleet: send every mesh message to the world process, which "
                   "draws the radio channel (the bus wrapper registered as `sim-radio` in the "
                   "entry-point group albatross.bus_wrappers); never on hardware")
    p.add_argument("--sim-time", action="store_true",
                   help="stamp mesh messages with the autopilot's time instead of --epoch "
                   "wall time, and acknowledge each autopilot step (a lockstep SITL fleet, "
                   "where every autopilot starts at 0)")
    p.add_argument("--await-plan", action="store_true",
                   help="fixed-wing: loiter around the start point until the ground station "
                   "sends a plan over the mesh (wire.Plan), fly it, keep running after it")
    p.add_argument("--camera", metavar="SOURCE",
                   help="fixed-wing: run the vessel detector on this camera and send "
                   "detections over the mesh: a device index or a URL/file (OpenCV), or the "
                   "name of a camera registered in the entry-point group albatross.cameras: "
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
    p.add_argument("--detector-backend", choices=["auto", "onnxruntime", "torch"],
                   default="auto",
                   help="what runs the detector: `onnxruntime` (the shipped detector.onnx; "
                   "pip install 'albatross-uav[onnx]'), `torch` (detector.pt) or `auto` "
                   "(default: ONNX Runtime when installed, else PyTorch)")
    p.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> CompanionOptions:
    """The command line's options, typed: roles as :class:`~albatross.roles.Role`, the
    coordinate options as numbers (ValueError naming the option if malformed)."""
    from companion.process import CompanionOptions

    return CompanionOptions(
        vehicle=args.vehicle,
        role=Role.from_label(args.role) if args.role else None,
        scenario=args.scenario,
        position=parse_triple(args.position, "--position") if args.position else None,
        bus=args.bus, ranging=args.ranging, epoch=args.epoch, mavlink=args.mavlink,
        baud=args.baud, signing_key=args.signing_key,
        vehicle_config=args.vehicle_config, mission=args.mission,
        start=parse_start(args.start),
        fixes=parse_host_port(args.fixes) if args.fixes else None,
        system_id=args.system_id, duration=args.duration, log=args.log, tlog=args.tlog,
        sim_radio=args.sim_radio, sim_time=args.sim_time, await_plan=args.await_plan,
        camera=args.camera, camera_rate=args.camera_rate,
        detector_threads=args.detector_threads, detector_backend=args.detector_backend,
        engage=args.engage,
        autopilot=args.autopilot)


def run(args: argparse.Namespace) -> int:
    from companion.process import CompanionProcess

    return CompanionProcess(options_from_args(args)).run()
