"""Realtime factor of the SITL + companion, in-process and lockstep over UDP.

Peer: the bare JSBSim physics of the same airframe (no MAVLink, no companion), run in
the same process and session; the ratio says what the MAVLink encode/decode, the shim
and the companion cost on top of the flight dynamics.

    .venv/bin/python bench/sitl_speed.py [--sim-seconds 120]

Prints a table and, last, one JSON line with inprocess_rtf_1fw, inprocess_rtf_3fw,
lockstep_udp_rtf_1fw, lockstep_udp_rtf_3fw (targets: in-process 1 FW >= 100x,
lockstep UDP >= 20x).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from albatross.clock import SimClock
from companion.flight import FixedWingCompanion, rectangle_mission
from companion.link import AutopilotLink
from companion.vehicle import load_vehicle_config
from sitl.autopilot.fixedwing import FixedWing, FixedWingConfig
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import AutopilotShim, ShimConfig
from sitl.world.truth_fixes import NoisyTruthFixes

EXE = [sys.executable, "-m", "albatross.cli"]


def bare_jsbsim_rtf(sim_s: float) -> float:
    fw = FixedWing(FixedWingConfig(), np.random.default_rng(0))
    n = int(sim_s / fw.config.dt)
    t0 = time.perf_counter()
    for _ in range(n):
        fw.step()
    return sim_s / (time.perf_counter() - t0)


def inprocess_rtf(n_fw: int, sim_s: float) -> float:
    vehicle = load_vehicle_config()
    fleet = InProcessFleet(SimClock())
    for i in range(n_fw):
        shim = AutopilotShim(ShimConfig(vehicle_id=f"fw{i + 1}", system_id=i + 1, seed=i,
                                        start="airborne"))
        m = fleet.add(shim)
        link = AutopilotLink(m.companion_ep, fleet.clock, target_system=i + 1)
        mission = rectangle_mission(origin=(400.0 * i, 100.0), laps=5)
        fixes = NoisyTruthFixes(shim.truth, 2.0, 1.0, np.random.default_rng(100 + i))
        m.companion = FixedWingCompanion(vehicle, link, mission, (400.0 * i, 0.0, 0.0), fixes)
    t0 = time.perf_counter()
    fleet.run(sim_s)
    return sim_s / (time.perf_counter() - t0)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def lockstep_udp_rtf(n_fw: int, sim_s: float) -> float:
    """Steady-state rate from the shims' progress lines (process start-up excluded)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen] = []
    marks: list[list[tuple[float, float]]] = []
    for i in range(n_fw):
        port, fport = _free_port(), _free_port()
        x0 = 400.0 * i
        shim = subprocess.Popen(
            EXE + ["sitl", "--vehicle", f"fw{i + 1}", "--lockstep", "--airborne", "--mavlink",
                   f"udpin:127.0.0.1:{port}", "--start", f"{x0},0,0", "--duration",
                   str(sim_s + 10), "--progress", "--fix-feed", f"127.0.0.1:{fport}",
                   "--seed", str(i)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        comp = subprocess.Popen(
            EXE + ["companion", "--engage", "--mavlink", f"udpout:127.0.0.1:{port}", "--start",
                   f"{x0},0,0", "--fixes", f"127.0.0.1:{fport}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        procs += [shim, comp]
        mk: list[tuple[float, float]] = []
        marks.append(mk)

        def reader(p: subprocess.Popen = shim, mk: list = mk) -> None:
            assert p.stdout is not None
            for line in p.stdout:
                if line.startswith("progress "):
                    mk.append((float(line.split()[1]), time.monotonic()))

        threading.Thread(target=reader, daemon=True).start()
    try:
        while not all(mk and mk[-1][0] >= sim_s for mk in marks):
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("a SITL or companion process exited early")
            time.sleep(0.2)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)
    rates = []
    for mk in marks:
        # From the first mark past 10 s (all connected, all flying) to the last.
        a = next(m for m in mk if m[0] >= 10.0)
        b = mk[-1]
        rates.append((b[0] - a[0]) / (b[1] - a[1]))
    return min(rates)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=120.0)
    args = ap.parse_args()
    s = args.sim_seconds
    bare = bare_jsbsim_rtf(s)
    ip1 = inprocess_rtf(1, s)
    ip3 = inprocess_rtf(3, s)
    ls1 = lockstep_udp_rtf(1, s)
    ls3 = lockstep_udp_rtf(3, s)
    rows = [
        ("bare JSBSim physics, 1 FW (peer)", bare, math.nan, None),
        ("in-process, 1 FW", ip1, 100.0, bare),
        ("in-process, 3 FW", ip3, None, bare),
        ("lockstep UDP, 1 FW (2 processes)", ls1, 20.0, bare),
        ("lockstep UDP, 3 FW (6 processes)", ls3, None, bare),
    ]
    print(f"{'run':38s} {'realtime factor':>16s} {'target':>8s} {'vs bare JSBSim':>15s}")
    for name, rtf, target, peer in rows:
        tgt = "" if target is None or math.isnan(target) else f">= {target:.0f}x"
        ratio = "" if peer is None else f"{rtf / peer:.3f}"
        print(f"{name:38s} {rtf:15.1f}x {tgt:>8s} {ratio:>15s}")
    print(json.dumps({
        "inprocess_rtf_1fw": round(ip1, 2), "inprocess_rtf_3fw": round(ip3, 2),
        "lockstep_udp_rtf_1fw": round(ls1, 2), "lockstep_udp_rtf_3fw": round(ls3, 2),
        "bare_jsbsim_rtf": round(bare, 2), "inprocess_vs_bare_1fw": round(ip1 / bare, 4),
        "sim_seconds": s}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
