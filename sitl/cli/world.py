"""`albatross world`: the world process of a multi-process SITL fleet."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import time
from pathlib import Path

from albatross.config import seed_arg
from albatross.scenario import load_scenario
from sitl.fleet.manifest import FLEET_FILE, read_json

__all__ = ["register"]

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    _register_world(sub)


# -- albatross world --------------------------------------------------------------------------
def _register_world(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "world", help="the world process of a SITL fleet (started by `fleet up`)",
        description="Master clock of a SITL fleet: grants lockstep ticks to every shim "
        "(--lockstep-port), moves the vessels, scans with the base radar, sends RF ranges at "
        "1 Hz to each companion's ranging port and routes every radio frame through the "
        "channel model. Normally started by `albatross fleet up`; reads RUN/fleet.json for "
        "the vehicles' ranging ports and start positions.")
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--tick", type=float, default=0.2, help="world tick [s]")
    p.add_argument("--lockstep-port", type=int, required=True)
    p.add_argument("--bus", default="zenoh")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--duration", type=float, default=math.inf)
    p.add_argument("--camera", action="store_true", help="publish vessel states for "
                   "the companions' SITL cameras")
    p.set_defaults(func=_run_world)


def _run_world(args: argparse.Namespace) -> int:
    # Here, not at the top: the world's radio, radar and camera modules cost `albatross
    # --help` (which imports every command module) some 50 ms.
    from sitl.fleet.world_process import WorldOptions, run_world

    scenario = load_scenario(args.scenario)
    ports: dict[str, int] = {}
    initial: dict[str, tuple[float, float, float]] = {}
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:  # the launcher writes fleet.json first
        d = read_json(args.run / FLEET_FILE)
        if d.get("vehicles"):
            ports = {v["name"]: int(v["ranging_port"]) for v in d["vehicles"]}
            initial = {v["name"]: (v["x"], v["y"], v["z"]) for v in d["vehicles"]}
            break
        time.sleep(0.1)
    if not ports:
        log.warning("no ranging ports in %s: no ranges will be sent", args.run / FLEET_FILE)
    stop = [False]

    def _stop(*_: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, _stop)
    opts = WorldOptions(scenario, args.run, args.mode, args.speedup, args.tick,
                        args.lockstep_port, args.bus, args.seed, ports, args.duration,
                        publish_vessels=args.camera, initial=initial)
    stats = run_world(opts, lambda: stop[0])
    print(f"world: stopped at t={stats.get('t', 0):.1f} s", flush=True)
    return 0
