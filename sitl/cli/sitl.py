"""`albatross sitl`: run one SITL autopilot shim."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
from pathlib import Path

import msgspec
import numpy as np

from albatross.config import load_toml, seed_arg
from companion.cli.companion import parse_host_port, parse_triple
from companion.vehicle import load_vehicle_config
from sitl.fleet.lockstep import Report, WorldLink

# The shim (JSBSim), the MAVLink layer (pymavlink) and the truth fixes (filterpy) are
# imported by the run functions, so that `albatross --help` and the other commands start
# quickly.

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    _register_sitl(sub)


# -- albatross sitl ---------------------------------------------------------------------------
def _register_sitl(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run one SITL autopilot shim (JSBSim fixed-wing or kinematic quadrotor)",
        description="Run one simulated autopilot speaking MAVLink 2 on the given endpoints: "
        "a fixed-wing imitates ArduPlane (4.5+) or PX4 (1.15+) (--personality), disarmed on "
        "the runway unless --airborne. Real time by default (--speedup N: N times faster); "
        "with --lockstep physics advances only when the companion has acknowledged each step "
        "whose ATTITUDE it was sent (the first endpoint is the companion's). Each endpoint is "
        "one MAVLink channel with its own stream rates; any MAVLink ground station can be "
        "pointed at one. Its GLOBAL_POSITION_INT is the autopilot's own estimate (external "
        "navigation or dead reckoning); truth goes to --truth-log only.",
    )
    p.add_argument("--vehicle", default="fw1", help="vehicle id (default: fw1)")
    p.add_argument("--kind", choices=["fixedwing", "multirotor"], default="fixedwing")
    p.add_argument("--personality", choices=["ardupilot", "px4"],
                   help="fixed-wing autopilot to imitate (default: the config's, ardupilot)")
    p.add_argument("--airborne", action="store_true",
                   help="start armed and loitering at --start/--altitude/--speed, position "
                   "known (default: disarmed on the runway at --start, no position)")
    p.add_argument("--config", type=Path,
                   help="shim config TOML (see sitl/autopilot/shim.py ShimConfig)")
    p.add_argument("--mavlink", action="append", metavar="CONNECTION",
                   help="a MAVLink channel, repeatable (the first is the companion's): "
                   "udpin:HOST:PORT, udpout:HOST:PORT, tcp/tcpin:HOST:PORT, or a serial "
                   "port as a real autopilot's TELEM port, serial:/dev/pts/3:921600 "
                   "(default: udpin:127.0.0.1:14550)")
    p.add_argument("--baud", type=int, metavar="N",
                   help="serial baud of a --mavlink that names none (default 921600)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing on, as ArduPilot's: FILE is the autopilot's key "
                   "storage (64 hex digits; its timestamp in FILE.timestamp), which "
                   "SETUP_SIGNING rewrites; unsigned, badly signed and replayed packets are "
                   "refused except RADIO_STATUS/RADIO (default: no key; a SETUP_SIGNING sets "
                   "one in memory)")
    p.add_argument("--usb-channel", type=int, metavar="N",
                   help="the Nth --mavlink (0 = the first) is the autopilot's USB port, "
                   "ArduPilot's channel 0, which accepts unsigned packets (default: none)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="pace physics to the wall clock (default)")
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="advance only when the companion has answered each step")
    p.set_defaults(mode="realtime")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="realtime: simulated seconds per wall second (default 1)")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--start", default="0,0,0", help="initial position and heading X,Y,HDG_DEG")
    p.add_argument("--altitude", type=float, default=100.0, help="initial altitude [m]")
    p.add_argument("--speed", type=float, default=25.0, help="initial airspeed [m/s]")
    p.add_argument("--duration", type=float, default=math.inf, help="simulated seconds to run")
    p.add_argument("--truth-log", type=Path, help="world-truth CSV of this vehicle")
    p.add_argument("--tlog", type=Path, help="MAVLink telemetry log of the first endpoint")
    p.add_argument("--fix-feed", metavar="HOST:PORT",
                   help="SITL-only: send noisy truth position fixes (1 Hz) to this UDP address")
    p.add_argument("--fix-sigma", type=float, default=2.0, help="fix noise std [m]")
    p.add_argument("--progress", action="store_true",
                   help="print `progress T` lines on stdout every 5 simulated seconds")
    p.add_argument("--rate", type=float,
                   help="sensor/control step rate [Hz] (default: the config's, 25 Hz)")
    p.add_argument("--world", metavar="HOST:PORT",
                   help="fleet lockstep: report each step's truth to the world process at "
                   "this UDP address and run only the steps it grants (sitl/fleet/lockstep.py)")
    p.add_argument("--position-error", type=float, default=0.0, metavar="SIGMA_M",
                   help="multirotor: error of its own position estimate, drawn once from "
                   "N(0, SIGMA_M) per axis from --seed (it hovers that far off its set-point)")
    p.add_argument("--max-speed", type=float, help="multirotor: top speed [m/s]")
    p.add_argument("--lockstep-grace", type=float, default=1.0,
                   help="wall seconds of companion silence after which a lockstep shim runs "
                   "on without it (default 1)")
    tel = p.add_argument_group("telemetry impairments (fixed-wing)")
    tel.add_argument("--att-offset-ms", type=float,
                     help="ATTITUDE stamped this many ms after the IMU sample of its step")
    tel.add_argument("--att-jitter-ms", type=float,
                     help="std of a normal jitter on the ATTITUDE stamp [ms]")
    tel.add_argument("--drop", type=float, metavar="FRACTION",
                     help="share of outgoing telemetry lost (never COMMAND_ACK)")
    tel.add_argument("--no-highres-imu", action="store_true",
                     help="a build without HIGHRES_IMU: RAW_IMU/SCALED_IMU instead")
    tel.add_argument("--stream", action="append", default=[], metavar="MSG=HZ",
                     help="boot rate of a message on every channel, repeatable "
                     "(e.g. ATTITUDE=25)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter of the personality's table, repeatable "
                   "(e.g. EKF2_EV_CTRL=15)")
    p.add_argument("--stock-params", action="store_true",
                   help="boot a fixed-wing with the autopilot's stock parameters, without "
                   "the Albatross airframe's (external navigation as the position source, "
                   "the companion's roll limit: sitl/autopilot/personality.py AIRFRAME_PARAMS)")
    p.set_defaults(func=_run_sitl)


def _shim_config(args: argparse.Namespace):
    from sitl.autopilot.fixedwing import FixedWingInit
    from sitl.autopilot.personality import airframe_params
    from sitl.autopilot.shim import ShimConfig

    base = load_toml(args.config, ShimConfig) if args.config else ShimConfig()
    x, y, hdg = parse_triple(args.start, "--start", "X,Y,HEADING_DEG")
    vehicle = load_vehicle_config()
    throttle = vehicle.speed_curve().command_for(args.speed)
    fw = msgspec.structs.replace(base.fixedwing, init=FixedWingInit(
        x=x, y=y, altitude_m=args.altitude, heading_deg=hdg, speed_mps=args.speed,
        throttle=throttle))
    off = (0.0, 0.0)
    if args.position_error > 0:  # a relay hovers off its set-point by its estimate's error
        off = tuple(np.random.default_rng([args.seed, 11]).normal(0.0, args.position_error, 2))
    mr = msgspec.structs.replace(base.multirotor, x=x, y=y, altitude_m=args.altitude,
                                 heading_deg=hdg, frame_offset_x=off[0], frame_offset_y=off[1],
                                 max_speed_mps=args.max_speed or base.multirotor.max_speed_mps)
    rate = base.rate_hz if args.rate is None else args.rate
    t = base.telemetry
    tel = msgspec.structs.replace(
        t, att_imu_offset_ms=_given(args.att_offset_ms, t.att_imu_offset_ms),
        jitter_ms=_given(args.att_jitter_ms, t.jitter_ms),
        drop_fraction=_given(args.drop, t.drop_fraction),
        highres_imu=t.highres_imu and not args.no_highres_imu,
        stream_hz={**t.stream_hz, **_pairs(args.stream, "--stream")})
    return msgspec.structs.replace(
        base, vehicle_id=args.vehicle, kind=args.kind, rate_hz=rate, system_id=args.system_id,
        seed=args.seed, fixedwing=fw, multirotor=mr, loiter_throttle=throttle,
        personality=args.personality or base.personality,
        start="airborne" if args.airborne else base.start, telemetry=tel,
        params={**({} if args.stock_params or args.kind != "fixedwing"
                   else airframe_params(args.personality or base.personality)),
                **base.params, **_pairs(args.param, "--param")})


def _given(value: float | None, default: float) -> float:
    return default if value is None else value


def _pairs(items: list[str], flag: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise SystemExit(f"{flag} {item!r}: expected NAME=NUMBER") from None
    return out


def _run_sitl(args: argparse.Namespace) -> int:
    from companion.mavio import MavEndpoint, TlogWriter, open_transport
    from companion.signing import Signing
    from sitl.autopilot.runner import run_shim
    from sitl.autopilot.shim import AutopilotShim, TruthLog
    from sitl.world.truth_fixes import NoisyTruthFixes, TruthFixSender

    cfg = _shim_config(args)
    if args.speedup <= 0:
        raise SystemExit(f"--speedup {args.speedup}: must be positive")
    truth_log = TruthLog(args.truth_log) if args.truth_log else None
    try:
        shim = AutopilotShim(cfg, truth_log)
    except ValueError as e:  # a bad parameter or stream name, named in the message
        raise SystemExit(f"{args.config or 'albatross sitl'}: {e}") from None
    conns = args.mavlink or ["udpin:127.0.0.1:14550"]
    if args.usb_channel is not None and not 0 <= args.usb_channel < len(conns):
        raise SystemExit(f"--usb-channel {args.usb_channel}: there are {len(conns)} --mavlink "
                         f"channels (0..{len(conns) - 1})")
    # A SigningError names the key file: one line, exit 2 (albatross/cli.py).
    signing = (Signing.from_key_file(args.signing_key, cfg.vehicle_id, storage=True)
               if args.signing_key else Signing(name=cfg.vehicle_id))
    shim.signing = signing
    endpoints = []
    for i, c in enumerate(conns):
        try:
            transport = open_transport(c, args.baud)
        except ValueError:  # names the string and what is wrong: one line, exit 2
            for ep in endpoints:
                ep.close()
            if truth_log is not None:
                truth_log.close()
            raise
        tlog = TlogWriter(args.tlog) if (args.tlog and i == 0) else None
        endpoints.append(MavEndpoint(transport, cfg.system_id, 1, tlog=tlog,
                                     time_source=lambda: shim.t, name=f"{cfg.vehicle_id}:{c}",
                                     signing=signing, link_id=i,
                                     secure=i == args.usb_channel))
    sender = None
    if args.fix_feed:
        fixes = NoisyTruthFixes(shim.truth, args.fix_sigma, 1.0,
                                np.random.default_rng(cfg.seed + 1000))
        sender = TruthFixSender(fixes, *parse_host_port(args.fix_feed))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    next_report = [0.0]
    world = None
    if args.world:
        world = WorldLink(*parse_host_port(args.world), cfg.vehicle_id)

        def report() -> Report:
            tr = shim.truth()
            return Report(1, cfg.vehicle_id, shim.t, tr.x, tr.y, tr.z, tr.vx, tr.vy, tr.vz,
                          tr.roll, tr.pitch, tr.yaw)

    def on_step(s: AutopilotShim) -> None:
        if sender is not None:
            sender(s.t)
        if world is not None and not world.step_done(s.t, report, stop.is_set):
            stop.set()
        if args.progress and s.t >= next_report[0]:
            print(f"progress {s.t:.2f}", flush=True)
            next_report[0] += 5.0

    who = f"{cfg.kind} ({cfg.personality}, {cfg.start})" if cfg.kind == "fixedwing" else cfg.kind
    print(f"sitl {cfg.vehicle_id}: {who}, {args.mode}, MAVLink on {', '.join(conns)}"
          f"{', signed' if signing.enabled else ''}", flush=True)
    try:
        if world is not None:
            world.step_done(shim.t, report, stop.is_set)  # the first grant
        run_shim(shim, endpoints, args.mode, args.duration, on_step=on_step,
                 should_stop=stop.is_set, lockstep_grace_s=args.lockstep_grace,
                 speedup=args.speedup)
    except KeyboardInterrupt:
        pass
    finally:
        for ep in endpoints:
            ep.close()
        if truth_log is not None:
            truth_log.close()
        if sender is not None:
            sender.close()
        if world is not None:
            world.close()
    print(f"sitl {cfg.vehicle_id}: stopped at t={shim.t:.2f} s; heartbeats heard: "
          f"{shim.heard_summary()}; {signing.summary()}", flush=True)
    return 0
