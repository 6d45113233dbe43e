"""`albatross sitl`, `albatross calibrate throttle` and `albatross fly`."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from companion.commands import DEFAULT_VEHICLE_CONFIG, parse_host_port, parse_triple

if TYPE_CHECKING:
    from companion.flight import Mission

# Heavy imports (JSBSim, the flight stack, numpy) live inside the run functions so that
# `albatross --help` and the other commands start quickly.

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    _register_sitl(sub)
    _register_calibrate(sub)
    _register_fly(sub)


# -- albatross sitl ---------------------------------------------------------------------------
def _register_sitl(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run one SITL autopilot shim (JSBSim fixed-wing or kinematic quadrotor)",
        description="Run one simulated autopilot speaking MAVLink 2 on the given endpoints. "
        "Real time by default; with --lockstep physics advances only when the companion has "
        "answered the current step (the first endpoint is the companion's). Any MAVLink "
        "ground station can be pointed at an endpoint. It sends no position: truth goes to "
        "--truth-log only.",
    )
    p.add_argument("--vehicle", default="fw1", help="vehicle id (default: fw1)")
    p.add_argument("--kind", choices=["fixedwing", "multirotor"], default="fixedwing")
    p.add_argument("--config", type=Path, help="shim config TOML (see sitl/shim.py ShimConfig)")
    p.add_argument("--mavlink", action="append", metavar="CONNECTION",
                   help="pymavlink connection string, repeatable "
                   "(default: udpin:127.0.0.1:14550)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="pace physics to the wall clock (default)")
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="advance only when the companion has answered each step")
    p.set_defaults(mode="realtime")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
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
                   "this UDP address and run only the steps it grants (sitl/worldlink.py)")
    p.add_argument("--position-error", type=float, default=0.0, metavar="SIGMA_M",
                   help="multirotor: error of its own position estimate, drawn once from "
                   "N(0, SIGMA_M) per axis from --seed (it hovers that far off its set-point)")
    p.add_argument("--max-speed", type=float, help="multirotor: top speed [m/s]")
    p.add_argument("--lockstep-grace", type=float, default=1.0,
                   help="wall seconds of companion silence after which a lockstep shim runs "
                   "on without it (default 1)")
    p.set_defaults(func=_run_sitl)


def _shim_config(args: argparse.Namespace):
    import msgspec

    from albatross.config import load_toml
    from companion.vehicle import load_vehicle_config
    from sitl.fixedwing import FixedWingInit
    from sitl.shim import ShimConfig

    base = load_toml(args.config, ShimConfig) if args.config else ShimConfig()
    x, y, hdg = parse_triple(args.start, "--start", "X,Y,HEADING_DEG")
    vehicle = load_vehicle_config()
    throttle = vehicle.speed_curve().command_for(args.speed)
    fw = msgspec.structs.replace(base.fixedwing, init=FixedWingInit(
        x=x, y=y, altitude_m=args.altitude, heading_deg=hdg, speed_mps=args.speed,
        throttle=throttle))
    import numpy as np

    off = (0.0, 0.0)
    if args.position_error > 0:  # a relay hovers off its set-point by its estimate's error
        off = tuple(np.random.default_rng([args.seed, 11]).normal(0.0, args.position_error, 2))
    mr = msgspec.structs.replace(base.multirotor, x=x, y=y, altitude_m=args.altitude,
                                 heading_deg=hdg, frame_offset_x=off[0], frame_offset_y=off[1],
                                 max_speed_mps=args.max_speed or base.multirotor.max_speed_mps)
    rate = base.rate_hz if args.rate is None else args.rate
    return msgspec.structs.replace(base, vehicle_id=args.vehicle, kind=args.kind, rate_hz=rate,
                                   system_id=args.system_id, seed=args.seed, fixedwing=fw,
                                   multirotor=mr, loiter_throttle=throttle)


def _run_sitl(args: argparse.Namespace) -> int:
    import numpy as np

    from companion.mavio import MavEndpoint, TlogWriter, open_transport
    from sitl.runner import run_shim
    from sitl.shim import AutopilotShim, TruthLog
    from sitl.truthfix import NoisyTruthFixes, TruthFixSender

    cfg = _shim_config(args)
    truth_log = TruthLog(args.truth_log) if args.truth_log else None
    shim = AutopilotShim(cfg, truth_log)
    conns = args.mavlink or ["udpin:127.0.0.1:14550"]
    endpoints = []
    for i, c in enumerate(conns):
        tlog = TlogWriter(args.tlog) if (args.tlog and i == 0) else None
        endpoints.append(MavEndpoint(open_transport(c), cfg.system_id, 1, tlog=tlog,
                                     time_source=lambda: shim.t, name=f"{cfg.vehicle_id}:{c}"))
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
        from sitl.worldlink import Report, WorldLink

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

    print(f"sitl {cfg.vehicle_id}: {cfg.kind}, {args.mode}, MAVLink on {', '.join(conns)}",
          flush=True)
    try:
        if world is not None:
            world.step_done(shim.t, report, stop.is_set)  # the first grant
        run_shim(shim, endpoints, args.mode, args.duration, on_step=on_step,
                 should_stop=stop.is_set, lockstep_grace_s=args.lockstep_grace)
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
    print(f"sitl {cfg.vehicle_id}: stopped at t={shim.t:.2f} s", flush=True)
    return 0


# -- albatross calibrate throttle -------------------------------------------------------------
def _register_calibrate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit vehicle curves from SITL trials",
                       description="Calibration from SITL trials.")
    csub = p.add_subparsers(dest="what", metavar="WHAT")
    csub.required = True
    t = csub.add_parser(
        "throttle",
        help="fit airspeed V(P) against the propeller command P and store it",
        description="Fly straight and level in SITL at a series of fixed propeller commands, "
        "take each trial's ground speed from the truth track, fit V(P) and store the curve in "
        "the vehicle config (speed.curve) that the companion loads.",
    )
    t.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG,
                   help="vehicle config TOML to read and update")
    t.add_argument("--out", type=Path, help="write the updated config here instead")
    t.add_argument("--min", type=float, default=0.5, help="lowest propeller command")
    t.add_argument("--max", type=float, default=1.0, help="highest propeller command")
    t.add_argument("--trials", type=int, default=11, help="number of commands in the sweep")
    t.add_argument("--degree", type=int, default=2, help="polynomial degree of V(P)")
    t.add_argument("--trial-seconds", type=float, default=60.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--json", action="store_true", help="end with one JSON line")
    t.set_defaults(func=_run_calibrate)


def _run_calibrate(args: argparse.Namespace) -> int:
    import msgspec
    import numpy as np
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from companion.vehicle import load_vehicle_config, save_vehicle_config
    from sitl.flights import calibrate_speed_curve

    if not (0.0 < args.min < args.max <= 1.0):
        raise ValueError(f"need 0 < --min < --max <= 1, got {args.min}, {args.max}")
    if args.trials < args.degree + 1:
        raise ValueError(f"--trials must be at least --degree + 1 = {args.degree + 1}")
    vehicle = load_vehicle_config(args.vehicle_config)
    commands = np.linspace(args.min, args.max, args.trials)
    console = Console(stderr=args.json)
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("calibration trials", total=len(commands))
        curve, points = calibrate_speed_curve(
            vehicle, commands, trial_s=args.trial_seconds, seed=args.seed, degree=args.degree,
            on_trial=lambda p, v: prog.advance(task))
    table = Table(title="level-flight speed vs propeller command")
    table.add_column("P")
    table.add_column("V measured [m/s]")
    table.add_column("V fitted [m/s]")
    for p, v in points:
        table.add_row(f"{p:.3f}", f"{v:.2f}", f"{curve.speed(p):.2f}")
    console.print(table)
    resid = float(np.sqrt(np.mean([(v - curve.speed(p)) ** 2 for p, v in points])))
    coef = ", ".join(f"{c:.5g}" for c in curve.coefficients)
    console.print(f"V(P) = poly[{coef}], residual RMS {resid:.3f} m/s")
    new = msgspec.structs.replace(vehicle, speed=msgspec.structs.replace(
        vehicle.speed, curve=list(curve.coefficients), p_min=curve.p_min, p_max=curve.p_max))
    out = args.out or args.vehicle_config
    save_vehicle_config(new, out)
    console.print(f"stored in {out}")
    if args.json:
        print(json.dumps({"coefficients": list(curve.coefficients), "p_min": curve.p_min,
                          "p_max": curve.p_max, "residual_rms_mps": resid,
                          "points": points, "config": str(out)}))
    return 0


# -- albatross fly ----------------------------------------------------------------------------
def _register_fly(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly",
        help="fly one fixed-wing: SITL shim + companion as two processes in lockstep",
        description="Launch the SITL shim and the companion as two processes joined by "
        "MAVLink over UDP in lockstep, fly a waypoint pattern (default: the 2000 m x 300 m "
        "rectangle at 25 m/s and 100 m), and write a run folder with a .tlog per side, the "
        "world-truth log, the companion log and a PNG of planned vs flown ground track.",
    )
    p.add_argument("--out", type=Path, default=Path("runs/fly"), help="run folder")
    p.add_argument("--mission", type=Path, help="mission TOML (default: the test rectangle)")
    p.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fix-sigma", type=float, default=2.0,
                   help="SITL-only truth-fix noise until relative localization runs [m]")
    p.add_argument("--inprocess", action="store_true",
                   help="run shim and companion in this process over in-memory pipes")
    p.add_argument("--json", action="store_true", help="end with one JSON line of metrics")
    p.set_defaults(func=_run_fly)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _write_mission(mission: Mission, path: Path) -> None:
    from albatross.config import dump_toml
    from companion.flight import MissionFile

    mf = MissionFile([tuple(w) for w in mission.waypoints], mission.speed, mission.closed,
                     mission.laps)
    path.write_text(dump_toml(mf))


def _run_fly(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from companion.flight import load_mission, rectangle_mission
    from companion.vehicle import load_vehicle_config
    from sitl.evaluate import evaluate_track
    from sitl.flights import _mission_duration
    from sitl.plot import plot_ground_track

    vehicle = load_vehicle_config(args.vehicle_config)
    mission = load_mission(args.mission) if args.mission else rectangle_mission()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=args.json)
    expected = _mission_duration(mission)
    w0, w1 = np.asarray(mission.waypoints[0]), np.asarray(mission.waypoints[1])
    # Start 100 m before the first waypoint, on the first leg.
    d = (w1 - w0)[:2] / np.linalg.norm((w1 - w0)[:2])
    sx, sy = w0[:2] - 100.0 * d
    hdg = math.degrees(math.atan2(d[0], d[1]))
    t_wall0 = time.monotonic()
    if args.inprocess:
        from sitl.flights import fly_inprocess

        with Progress(TextColumn("flying"), BarColumn(), TextColumn("{task.fields[t]:.0f} s"),
                      TimeElapsedColumn(), console=console, transient=True) as prog:
            task = prog.add_task("fly", total=expected, t=0.0)
            result = fly_inprocess(mission, vehicle, args.seed, args.fix_sigma, run_dir=out,
                                   evaluate=False,
                                   on_step=lambda t: prog.update(task, completed=t, t=t))
        truth = result.truth
        sim_time = float(truth[-1, 0])
        radius = result.companion.radius
    else:
        port, fix_port = _free_udp_port(), _free_udp_port()
        _write_mission(mission, out / "mission.toml")
        exe = [sys.executable, "-m", "albatross.cli"]
        shim_cmd = exe + [
            "sitl", "--vehicle", "fw1", "--lockstep", "--mavlink", f"udpin:127.0.0.1:{port}",
            "--seed", str(args.seed), "--start", f"{sx},{sy},{hdg}",
            "--altitude", str(w0[2]), "--speed", str(mission.speed),
            "--duration", str(expected), "--truth-log", str(out / "fw1.truth.csv"),
            "--tlog", str(out / "fw1.shim.tlog"), "--fix-feed", f"127.0.0.1:{fix_port}",
            "--fix-sigma", str(args.fix_sigma), "--progress"]
        comp_cmd = exe + [
            "companion", "--mavlink", f"udpout:127.0.0.1:{port}", "--mission",
            str(out / "mission.toml"), "--vehicle-config", str(args.vehicle_config),
            "--start", f"{sx},{sy},{hdg}", "--fixes", f"127.0.0.1:{fix_port}",
            "--log", str(out / "fw1.companion.csv"), "--tlog", str(out / "fw1.tlog")]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(out / "sitl.log", "w") as shim_err, open(out / "companion.log", "w") as c_log:
            shim = subprocess.Popen(shim_cmd, stdout=subprocess.PIPE, stderr=shim_err, text=True,
                                    env=env)
            comp = subprocess.Popen(comp_cmd, stdout=c_log, stderr=subprocess.STDOUT, env=env)
            sim_t = [0.0]

            def reader() -> None:
                assert shim.stdout is not None
                for line in shim.stdout:
                    if line.startswith("progress "):
                        sim_t[0] = float(line.split()[1])

            th = threading.Thread(target=reader, daemon=True)
            th.start()
            try:
                with Progress(TextColumn("flying (lockstep UDP)"), BarColumn(),
                              TextColumn("{task.fields[t]:.0f} s"), TimeElapsedColumn(),
                              console=console, transient=True) as prog:
                    task = prog.add_task("fly", total=expected, t=0.0)
                    while comp.poll() is None:
                        if shim.poll() is not None:
                            break
                        prog.update(task, completed=sim_t[0], t=sim_t[0])
                        time.sleep(0.2)
            finally:
                for proc in (comp, shim):
                    if proc.poll() is None:
                        proc.send_signal(signal.SIGTERM)
                for proc in (comp, shim):
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                th.join(timeout=2)
        if shim.returncode not in (0, -signal.SIGTERM):
            raise RuntimeError(f"SITL shim exited with {shim.returncode}; see {out}/sitl.log")
        if comp.returncode != 0:
            raise RuntimeError(f"companion exited with {comp.returncode}; see {out}/companion.log")
        truth = np.loadtxt(out / "fw1.truth.csv", delimiter=",", skiprows=1, ndmin=2)
        comp_log = np.loadtxt(out / "fw1.companion.csv", delimiter=",", skiprows=1,
                              usecols=0, ndmin=1)
        if truth.shape[0] < 10 or comp_log.size == 0:
            raise RuntimeError(f"the flight produced no track; see {out}/sitl.log")
        # The mission ends when the companion does; the shim may run a step or two on.
        truth = truth[truth[:, 0] <= comp_log[-1] + 1e-6]
        sim_time = float(truth[-1, 0])
        radius = vehicle.turn_radius(mission.speed)
    wall = time.monotonic() - t_wall0
    metrics = evaluate_track(truth[:, 1], truth[:, 2], truth[:, 3], truth[:, 10], mission,
                             radius, vehicle.turn_lead(mission.speed, radius))
    png = out / "ground_track.png"
    plot_ground_track(png, mission, radius, truth[:, 1], truth[:, 2],
                      title=f"planned vs flown, seed {args.seed}")
    summary = {**metrics.as_dict(), "sim_time_s": sim_time, "wall_time_s": wall,
               "realtime_factor": sim_time / wall, "run_dir": str(out),
               "mode": "inprocess" if args.inprocess else "lockstep-udp"}
    console.print(f"flew {sim_time:.0f} s in {wall:.1f} s wall ({sim_time / wall:.0f}x real "
                  f"time); cross-track RMS {metrics.cross_track_rms_m:.2f} m "
                  f"(max {metrics.cross_track_max_m:.2f}), altitude RMS "
                  f"{metrics.altitude_rms_m:.2f} m, speed RMS {metrics.speed_rms_mps:.2f} m/s, "
                  f"turn overshoot max {metrics.turn_overshoot_max_m:.1f} m")
    console.print(f"run folder: {out} (tlogs, truth log, companion log, {png.name})")
    if args.json:
        print(json.dumps(summary))
    return 0
