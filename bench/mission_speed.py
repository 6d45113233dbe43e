"""Realtime factor of a whole 3-fixed-wing parallel-lines mission with cameras and detector on.

Peer: the wall clock (real time). Two runs of the default scenario (3 JSBSim fixed-wings, 16
relays, 4 anchors, every message through the radio channel, RF ranging, nose cameras rendered
from the truth and the shipped detector at its default rate, 2 Hz, on each fixed-wing):

* in-process: ``sitl.missions.mission.run_search`` flying the parallel plan to its end
  (``stop_at_confirmation=False``), one process;
* multi-process lockstep: ``albatross fleet up --camera`` (a shim and a companion process per
  vehicle, the world and the ground station: 48 processes) and ``albatross search --strategy
  parallel``; simulated time and wall time from the world's ``RUN/world.json`` once the
  fixed-wings fly their plans. Over the same window it reads every fleet process's CPU
  time (/proc) and prints CPU seconds per simulated second per group of processes: the
  wall-clock factor swings run to run on a shared machine, the CPU cost much less, and
  cores / total CPU cost is the fastest this fleet could run here.

    .venv/bin/python bench/mission_speed.py [--sim-seconds S] [--skip-multiprocess]

Defaults: the in-process run flies the whole mission (~615 s simulated); the multi-process run
flies ``--mp-sim-seconds`` (default 120 s) of it, enough for a steady factor. Targets on the
2-core machine: in-process >= 20x, multi-process lockstep >= 5x. Last line: JSON with
``inprocess_realtime_factor``, ``multiprocess_realtime_factor`` and
``multiprocess_cpu_per_sim_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.scenario import default_scenario  # noqa: E402
from sitl.fleet.processes import cpu_seconds  # noqa: E402

EXE = [sys.executable, "-m", "albatross.cli"]


def _timed(cls: type, name: str, acc: list[float]) -> None:
    """Wrap ``cls.name`` so that the wall time spent in it adds up in ``acc[0]``."""
    inner = getattr(cls, name)

    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            acc[0] += time.perf_counter() - t0

    setattr(cls, name, wrapper)


def inprocess(sim_s: float | None) -> dict:
    import torch

    torch.set_num_threads(1)
    from companion.detector import Detector
    from sitl.missions.mission import run_search
    from sitl.vision.sim_camera import SimCamera

    render, detect = [0.0], [0.0]
    _timed(SimCamera, "read", render)  # the projection test and the render
    _timed(Detector, "detect", detect)
    s = default_scenario()
    if sim_s is not None:
        s = msgspec.structs.replace(s, mission=msgspec.structs.replace(s.mission,
                                                                    limit_s=sim_s))
    r = run_search(s, "parallel", 0, stop_at_confirmation=False, grace_s=0.0)
    return {"sim_s": r.sim_time_s, "wall_s": r.wall_time_s,
            "rtf": r.sim_time_s / r.wall_time_s, "frames_rendered": r.frames_rendered,
            "frames_skipped": r.frames_skipped, "render_s": render[0], "detect_s": detect[0]}


def _world(run: Path) -> dict:
    try:
        return json.loads((run / "world.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _group(name: str, kind: str, fixed_wings: set[str]) -> str:
    if kind in ("sitl", "companion"):
        return f"{kind} ({'fixed-wing' if name.split('.')[0] in fixed_wings else 'hover'})"
    return kind


def _cpu_by_group(procs: list[dict], fixed_wings: set[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for p in procs:
        if p.get("pid"):
            g = _group(p["name"], p["kind"], fixed_wings)
            out[g] = out.get(g, 0.0) + cpu_seconds(p["pid"])
    return out


def multiprocess(sim_s: float, timeout_s: float = 1800.0) -> dict:
    run = Path(tempfile.mkdtemp(prefix="albatross-bench-fleet-"))
    up = subprocess.Popen([*EXE, "fleet", "up", "--camera", "--quiet", "--run", str(run)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                          start_new_session=True)
    search = None
    try:
        t_end = time.monotonic() + timeout_s
        while not (run / "fleet.json").is_file() and time.monotonic() < t_end:
            time.sleep(0.5)
        search = subprocess.Popen([*EXE, "search", "--strategy", "parallel", "--run", str(run),
                                   "--timeout", str(sim_s + 60)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        # Measure from the first plan-flying moment: wait for simulated time to pass 5 s.
        w0 = {}
        while time.monotonic() < t_end:
            w0 = _world(run)
            if w0.get("t", 0.0) >= 5.0:
                break
            time.sleep(0.5)
        fleet = json.loads((run / "fleet.json").read_text())
        fws = {v["name"] for v in fleet.get("vehicles", []) if v.get("role") == "fixedwing"}
        cpu0 = _cpu_by_group(fleet["procs"], fws)
        t0_wall, t0_sim = time.monotonic(), w0.get("t", 0.0)
        w = w0
        while time.monotonic() < t_end:
            w = _world(run)
            if w.get("t", 0.0) >= t0_sim + sim_s:
                break
            time.sleep(1.0)
        cpu1 = _cpu_by_group(fleet["procs"], fws)
        wall = time.monotonic() - t0_wall
        sim = w.get("t", 0.0) - t0_sim
        cpu = {g: (cpu1[g] - cpu0.get(g, 0.0)) / sim if sim > 0 else 0.0 for g in cpu1}
        return {"sim_s": sim, "wall_s": wall, "rtf": sim / wall if wall > 0 else 0.0,
                "processes": len(fleet["procs"]), "run": str(run), "cpu_per_sim_s": cpu}
    finally:
        if search is not None and search.poll() is None:
            search.terminate()
        subprocess.run([*EXE, "fleet", "down", "--run", str(run)], capture_output=True,
                       timeout=120)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=None,
                    help="in-process: simulated seconds (default: the whole mission)")
    ap.add_argument("--mp-sim-seconds", type=float, default=120.0,
                    help="multi-process: simulated seconds measured (default 120)")
    ap.add_argument("--skip-multiprocess", action="store_true")
    args = ap.parse_args()
    ip = inprocess(args.sim_seconds)
    print(f"in-process:    {ip['sim_s']:7.1f} s simulated in {ip['wall_s']:7.1f} s wall: "
          f"{ip['rtf']:5.1f}x real time (target 20x); frames rendered {ip['frames_rendered']}, "
          f"skipped {ip['frames_skipped']}")
    rest = ip["wall_s"] - ip["render_s"] - ip["detect_s"]
    print(f"  of its wall time: rendering {ip['render_s']:.1f} s, detector {ip['detect_s']:.1f} s, "
          f"the rest {rest:.1f} s; the cameras alone would cap it at "
          f"{ip['sim_s'] / (ip['render_s'] + ip['detect_s']):.1f}x, the rest alone at "
          f"{ip['sim_s'] / rest:.1f}x")
    mp = None
    if not args.skip_multiprocess:
        mp = multiprocess(args.mp_sim_seconds)
        print(f"multi-process: {mp['sim_s']:7.1f} s simulated in {mp['wall_s']:7.1f} s wall: "
              f"{mp['rtf']:5.1f}x real time (target 5x), {mp['processes']} processes")
        cpu = mp["cpu_per_sim_s"]
        total = sum(cpu.values())
        print("  CPU seconds per simulated second (user + system, per group of processes):")
        for g, v in sorted(cpu.items(), key=lambda kv: -kv[1]):
            print(f"    {g:26s} {v:6.3f}  ({100 * v / total:4.1f} %)")
        print(f"    {'all':26s} {total:6.3f}: on {os.cpu_count()} cores no faster than "
              f"{os.cpu_count() / total:.1f}x real time")
    print(json.dumps({"inprocess_realtime_factor": round(ip["rtf"], 2),
                      "inprocess_sim_s": round(ip["sim_s"], 1),
                      "inprocess_camera_s": round(ip["render_s"] + ip["detect_s"], 1),
                      "multiprocess_realtime_factor": round(mp["rtf"], 2) if mp else None,
                      "multiprocess_sim_s": round(mp["sim_s"], 1) if mp else None,
                      "multiprocess_cpu_per_sim_s": round(sum(mp["cpu_per_sim_s"].values()), 3)
                      if mp else None,
                      "cores": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
