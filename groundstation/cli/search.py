"""`albatross search`: ask a running fleet's ground station for a search and follow it."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
import uuid
from pathlib import Path

__all__ = ["register"]

log = logging.getLogger(__name__)



def register(sub: argparse._SubParsersAction) -> None:
    _register_search(sub)


# -- albatross search -------------------------------------------------------------------------
def _register_search(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "search",
        help="start a search on the running fleet's ground station and follow it",
        description="Ask the ground station of a running fleet (`albatross fleet up`) for a "
        "search: it builds the plan (informed: from the base radar's scans) and sends each "
        "fixed-wing its waypoints over the mesh. Shows time, each vehicle's position and "
        "mode and the detections; exits 0 with a summary once the ground station has the "
        "target confirmed; 1 on timeout, when no plan can be made, when every fixed-wing "
        "has flown its plan with no target confirmed (after a minute's wait for late "
        "detections), or when the ground station goes silent or the fleet's clock stops "
        "(--stale-after).")
    p.add_argument("--strategy", required=True,
                   choices=["informed", "parallel", "creeping", "spiral"])
    p.add_argument("--run", type=Path, default=Path("runs/fleet"),
                   help="run folder of the fleet (default: runs/fleet)")
    p.add_argument("--timeout", type=float,
                   help="simulated seconds after the start of the search (default: the "
                   "scenario's mission time limit)")
    p.add_argument("--wall-timeout", type=float, default=math.inf,
                   help="give up after this many wall seconds")
    p.add_argument("--stale-after", type=float, default=30.0, metavar="S",
                   help="give up when the ground station has sent no status, or the fleet's "
                   "clock has not moved, for S wall seconds (fleet down, world stopped; "
                   "default 30)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.set_defaults(func=_run_search)


def _run_search(args: argparse.Namespace) -> int:
    from rich.console import Console

    from albatross.clock import WallClock
    from albatross.scenario import load_scenario
    from companion.bus import ZenohBus
    from companion.wire import Mode
    from groundstation import local_wire as op
    from sitl.fleet.manifest import FLEET_FILE, FleetFile, zenoh_config

    path = args.run / FLEET_FILE
    if not path.exists():
        print(f"albatross search: no fleet in {args.run} (no {FLEET_FILE}); start one with "
              "`albatross fleet up`", file=sys.stderr)
        return 1
    ff = FleetFile.read(path)
    scenario = load_scenario(ff.scenario)
    timeout = args.timeout if args.timeout is not None else scenario.mission.time_limit_s
    if not args.stale_after > 0:
        print(f"albatross search: --stale-after {args.stale_after} must be positive",
              file=sys.stderr)
        return 2
    bus = ZenohBus(zenoh_config([ff.ports["station_zenoh"]]), node_id=0xFFFE)
    wall = WallClock()
    latest: list[op.StationStatus] = []
    # Wall times of the last status and of the last move of the fleet's clock, and whether
    # it has moved since we first heard it (a fleet just brought up waits for every shim
    # before its first tick).
    seen = {"status": -math.inf, "moved": -math.inf, "ticking": False}

    def on_status(_key: str, data: bytes) -> None:
        m = op.decode(data, op.StationStatus)
        if m is not None:
            if latest and m.t != latest[-1].t:
                seen.update(moved=wall.now(), ticking=True)
            latest[:] = [m]
            seen["status"] = wall.now()

    bus.subscribe(op.STATUS_KEY, on_status)
    req = op.SearchRequest(op.OPERATOR_VERSION, uuid.uuid4().hex[:12], args.strategy)
    console = Console(stderr=args.json)
    t_req = -math.inf
    t_start: float | None = None
    last_line = -math.inf
    rc = 1
    result: dict = {"strategy": args.strategy, "confirmed": False}
    try:
        while wall.now() < args.wall_timeout:
            bus.poll()
            st = latest[-1] if latest else None
            if st is None and wall.now() > args.stale_after:
                console.print(f"[red]no answer from the ground station in "
                              f"{args.stale_after:.0f} s: is the fleet up? (`albatross fleet "
                              f"status --run {args.run}`)")
                result["message"] = "no ground station"
                break
            if st is not None and wall.now() - seen["status"] > args.stale_after:
                console.print(f"[red]lost the ground station: no status for "
                              f"{args.stale_after:.0f} s (is the fleet down? `albatross fleet "
                              f"status --run {args.run}`)")
                result["message"] = "ground station lost"
                break
            if seen["ticking"] and wall.now() - seen["moved"] > args.stale_after:
                console.print(f"[red]the fleet's clock has stopped at t={st.t:.1f} s for "
                              f"{args.stale_after:.0f} s (world process down or stalled? "
                              f"`albatross fleet status --run {args.run}`)")
                result["message"] = "fleet clock stopped"
                break
            mine = st is not None and st.request_id == req.request_id
            if not mine and wall.now() - t_req >= 1.0:
                bus.publish(op.SEARCH_KEY, op.encode(req))
                t_req = wall.now()
            if mine and st is not None:
                if t_start is None:
                    t_start = st.t
                    console.print(f"search {req.request_id} ({args.strategy}) started at "
                                  f"t={st.t:.1f} s: {st.message}")
                if st.phase in ("failed", "flown"):
                    console.print(f"[red]search {st.phase}: {st.message}")
                    result["message"] = st.message
                    break
                if st.confirmed:
                    dt = st.confirmed_t - t_start
                    seen = (f" at t={st.target_seen_t:.1f} s" if st.target_seen_t > 0
                            else "")  # a station before target_seen_t sends 0
                    console.print(f"[green]target confirmed at t={st.confirmed_t:.1f} s, "
                                  f"{dt:.1f} s after the start: at ({st.target_x:.1f}, "
                                  f"{st.target_y:.1f}){seen}; "
                                  f"{st.target_hits} target detections of {st.detections}")
                    result.update(confirmed=True, x=st.target_x, y=st.target_y,
                                  seen_t=st.target_seen_t, t=st.confirmed_t, search_s=dt,
                                  hits=st.target_hits, detections=st.detections)
                    rc = 0
                    break
                if st.t - t_start > timeout:
                    console.print(f"[red]timeout: no confirmed target {timeout:.0f} s "
                                  "(simulated) after the start of the search")
                    result["message"] = "timeout"
                    break
                if wall.now() - last_line >= 2.0:
                    last_line = wall.now()
                    fw = [v for v in st.vehicles if v.role == 3]
                    parts = [f"{v.name} {Mode(v.mode).name.lower()} ({v.x:.0f},{v.y:.0f}) "
                             f"{st.t - v.t:.0f}s" for v in fw]
                    console.print(f"t={st.t:7.1f} s  {st.phase:9s} plans {len(st.plan_acked)}/"
                                  f"{len(st.plan_vehicles)}  detections {st.detections} "
                                  f"(target {st.target_hits})  " + "  ".join(parts))
            time.sleep(0.05)
        else:
            console.print(f"[red]timeout: {args.wall_timeout:.0f} s wall without a confirmed "
                          "target")
            result["message"] = "wall timeout"
    except KeyboardInterrupt:
        rc = 130
    finally:
        bus.close()
    if args.json:
        print(json.dumps(result))
    return rc
