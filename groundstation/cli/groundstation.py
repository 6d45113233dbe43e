"""`albatross groundstation`: the ground station, node 0 of the mesh."""

from __future__ import annotations

import argparse
import logging
import signal
import time
from pathlib import Path

__all__ = ["register"]

log = logging.getLogger(__name__)



def register(sub: argparse._SubParsersAction) -> None:
    _register_station(sub)


def _register_station(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "groundstation",
        help="the ground-station process: node 0 of the mesh (started by `fleet up`)",
        description="Join the mesh as node 0: track every vehicle's State (heartbeat), "
        "keep the base radar's scans, run the relay repositioning, take detections and "
        "confirm the target. Serves operators (`albatross search`) on the local Zenoh keys "
        "albatross/operator/search and albatross/operator/status (never over the radio), "
        "and writes RUN/groundstation.json for `albatross fleet status`.")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the built-in one)")
    p.add_argument("--bus", default="zenoh", help="Zenoh bus: `zenoh`, `zenoh:CFG.json5` or "
                   "inline `zenoh:{...}`")
    p.add_argument("--sim", action="store_true",
                   help="SITL fleet: the mesh goes through the world's simulated radio and "
                   "time is the world's simulated time (albatross/sim/clock)")
    p.add_argument("--run", type=Path, help="run folder for groundstation.json")
    p.add_argument("--seed", type=int, default=0, help="seed of the planner's restarts")
    p.add_argument("--retask", action=argparse.BooleanOptionalAction, default=True,
                   help="informed: take out of the routes the visits of candidates the "
                   "cameras have identified as other vessels (default; --no-retask flies "
                   "the routes as planned at the map time, as the paper does; docs/missions.md)")
    p.set_defaults(func=_run_station)


def _run_station(args: argparse.Namespace) -> int:
    from albatross.clock import WallClock
    from albatross.scenario import default_scenario, load_scenario
    from companion.bus import open_bus
    from companion.mesh import MeshNode, MeshRouter, random_first_seq
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    inner = open_bus(args.bus, 0)
    bus = inner
    if args.sim:
        from sitl.fleet.radio_client import SimRadioBus

        bus = SimRadioBus(inner, 0)
    node = MeshNode(bus, MeshRouter(0, relay=False), random_first_seq())
    gs = GroundStation(scenario, node, seed=args.seed, retask=args.retask, shared_clock=args.sim)
    wall = WallClock()
    t_sim = [0.0]
    requests: list[op.SearchRequest] = []

    def now() -> float:
        return t_sim[0] if args.sim else wall.now()

    def on_clock(_key: str, data: bytes) -> None:
        m = op.decode(data, op.SimClockMsg)
        if m is not None and m.t >= t_sim[0]:
            t_sim[0] = m.t

    def on_radar(_key: str, data: bytes) -> None:
        m = op.decode(data, op.RadarScanMsg)
        if m is not None:
            gs.on_radar(m)

    def on_search(_key: str, data: bytes) -> None:
        m = op.decode(data, op.SearchRequest)
        if m is not None:
            requests.append(m)

    inner.subscribe(op.CLOCK_KEY, on_clock)
    inner.subscribe(op.RADAR_KEY, on_radar)
    inner.subscribe(op.SEARCH_KEY, on_search)
    stop = [False]

    def _stop(*_: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, _stop)
    status_path = args.run / "groundstation.json" if args.run else None
    print(f"groundstation: node 0, {len(gs.ids) - 1} vehicles in the scenario"
          + (", SITL radio and clock" if args.sim else ""), flush=True)
    next_status = 0.0
    said = ""
    try:
        while not stop[0]:
            gs.set_time(now())
            node.poll()
            t = now()
            while requests:
                req = requests.pop(0)
                if req.request_id != gs.request_id:
                    print(f"groundstation: search request {req.request_id} "
                          f"({req.strategy}) at t={t:.1f} s", flush=True)
                gs.start_search(req, t)
            gs.tick(t)
            if gs.message != said:
                said = gs.message
                print(f"groundstation: t={t:.1f} s {gs.phase}: {gs.message}", flush=True)
            if wall.now() >= next_status:
                next_status = wall.now() + 0.5
                st = gs.status(t)
                inner.publish(op.STATUS_KEY, op.encode(st))
                if status_path is not None:
                    import msgspec

                    tmp = status_path.with_suffix(".tmp")
                    tmp.write_bytes(msgspec.json.encode(st))
                    tmp.replace(status_path)
            time.sleep(0.01)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    print(f"groundstation: stopped at t={now():.1f} s, phase {gs.phase}", flush=True)
    return 0
