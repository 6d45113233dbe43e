"""`albatross fly`: fly a waypoint pattern with the SITL and the companion, write a run folder."""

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

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from albatross.config import dump_toml, seed_arg
from companion.cli.companion import DEFAULT_VEHICLE_CONFIG
from companion.vehicle import VehicleConfig, load_vehicle_config

if TYPE_CHECKING:
    from companion.flight import Mission

# The flight stack (companion.flight: pymavlink, filterpy), JSBSim (sitl.missions) and
# matplotlib (the plot) are imported by the run functions, so that `albatross --help` and
# the other commands start quickly.

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    _register_fly(sub)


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
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--fix-sigma", type=float, default=2.0,
                   help="SITL-only truth-fix noise until relative localization runs [m]")
    p.add_argument("--inprocess", action="store_true",
                   help="run shim and companion in this process over in-memory pipes")
    p.add_argument("--json", action="store_true", help="end with one JSON line of metrics")
    p.add_argument("--signing", action="store_true",
                   help="two processes: sign their MAVLink link (a fresh key in OUT/keys/, as "
                   "`fleet up` does; off by default so that the timings stay comparable)")
    p.set_defaults(func=_run_fly)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _write_mission(mission: Mission, path: Path) -> None:
    from companion.flight import MissionFile

    mf = MissionFile([tuple(w) for w in mission.waypoints], mission.speed, mission.closed,
                     mission.laps)
    path.write_text(dump_toml(mf))


def _run_fly(args: argparse.Namespace) -> int:
    from companion.flight import load_mission, rectangle_mission
    from sitl.missions.single_aircraft import _mission_duration

    vehicle = load_vehicle_config(args.vehicle_config)
    mission = load_mission(args.mission) if args.mission else rectangle_mission()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=args.json)
    expected = _mission_duration(mission)
    t_wall0 = time.monotonic()
    if args.inprocess:
        truth, radius = _fly_inprocess(args, mission, vehicle, console, expected)
    else:
        truth = _fly_lockstep_udp(args, mission, console, expected)
        radius = vehicle.turn_radius(mission.speed)
    wall = time.monotonic() - t_wall0
    _report(args, mission, vehicle, truth, radius, wall, console)
    return 0


def _start_pose(mission: Mission) -> tuple[float, float, float]:
    """``(x, y, heading_deg)`` 100 m before the first waypoint, on the first leg."""
    w0, w1 = np.asarray(mission.waypoints[0]), np.asarray(mission.waypoints[1])
    d = (w1 - w0)[:2] / np.linalg.norm((w1 - w0)[:2])
    sx, sy = w0[:2] - 100.0 * d
    return float(sx), float(sy), math.degrees(math.atan2(d[0], d[1]))


def _progress(label: str, console: Console) -> Progress:
    return Progress(TextColumn(label), BarColumn(), TextColumn("{task.fields[t]:.0f} s"),
                    TimeElapsedColumn(), console=console, transient=True)


def _fly_inprocess(args: argparse.Namespace, mission: Mission, vehicle: VehicleConfig,
                   console: Console, expected: float) -> tuple[np.ndarray, float]:
    """Shim and companion in this process over in-memory pipes: the truth log and the
    companion's turn radius."""
    from sitl.missions.single_aircraft import fly_inprocess

    with _progress("flying", console) as prog:
        task = prog.add_task("fly", total=expected, t=0.0)
        result = fly_inprocess(mission, vehicle, args.seed, args.fix_sigma, run_dir=args.out,
                               evaluate=False,
                               on_step=lambda t: prog.update(task, completed=t, t=t))
    return result.truth, result.companion.radius


def _fly_commands(args: argparse.Namespace, mission: Mission, expected: float
                  ) -> tuple[list[str], list[str]]:
    """The command lines of the shim and of the companion, joined by MAVLink over UDP and
    a truth-fix feed (until relative localization runs)."""
    out: Path = args.out
    port, fix_port = _free_udp_port(), _free_udp_port()
    sx, sy, hdg = _start_pose(mission)
    alt = np.asarray(mission.waypoints[0])[2]
    exe = [sys.executable, "-m", "albatross.cli"]
    shim_cmd = exe + [
        "sitl", "--vehicle", "fw1", "--lockstep", "--airborne", "--mavlink",
        f"udpin:127.0.0.1:{port}",
        "--seed", str(args.seed), "--start", f"{sx},{sy},{hdg}",
        "--altitude", str(alt), "--speed", str(mission.speed),
        "--duration", str(expected), "--truth-log", str(out / "fw1.truth.csv"),
        "--tlog", str(out / "fw1.shim.tlog"), "--fix-feed", f"127.0.0.1:{fix_port}",
        "--fix-sigma", str(args.fix_sigma), "--progress"]
    comp_cmd = exe + [
        "companion", "--engage", "--mavlink", f"udpout:127.0.0.1:{port}", "--mission",
        str(out / "mission.toml"), "--vehicle-config", str(args.vehicle_config),
        "--start", f"{sx},{sy},{hdg}", "--fixes", f"127.0.0.1:{fix_port}",
        "--log", str(out / "fw1.companion.csv"), "--tlog", str(out / "fw1.tlog")]
    if getattr(args, "signing", False):
        from companion.signing import vehicle_keys

        shim_key, comp_key = vehicle_keys(out / "keys", "fw1")
        shim_cmd += ["--signing-key", str(shim_key)]
        comp_cmd += ["--signing-key", str(comp_key)]
    return shim_cmd, comp_cmd


def _fly_lockstep_udp(args: argparse.Namespace, mission: Mission, console: Console,
                      expected: float) -> np.ndarray:
    """Shim and companion as two processes in lockstep over UDP: the truth log, up to the
    companion's last step."""
    out: Path = args.out
    _write_mission(mission, out / "mission.toml")
    shim_cmd, comp_cmd = _fly_commands(args, mission, expected)
    shim, comp = _run_pair(shim_cmd, comp_cmd, out, console, expected)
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
    return truth[truth[:, 0] <= comp_log[-1] + 1e-6]


def _run_pair(shim_cmd: list[str], comp_cmd: list[str], out: Path, console: Console,
              expected: float) -> tuple[subprocess.Popen, subprocess.Popen]:
    """Start both, show the shim's progress until the companion ends (or the shim dies),
    then stop whichever is left: the two processes, ended."""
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
            with _progress("flying (lockstep UDP)", console) as prog:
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
    return shim, comp


def _report(args: argparse.Namespace, mission: Mission, vehicle: VehicleConfig,
            truth: np.ndarray, radius: float, wall: float, console: Console) -> None:
    """Track metrics, the ground-track plot, the summary lines (and the JSON line)."""
    from sitl.missions.flight_plot import plot_ground_track
    from sitl.missions.track_metrics import evaluate_track

    out: Path = args.out
    sim_time = float(truth[-1, 0])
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
