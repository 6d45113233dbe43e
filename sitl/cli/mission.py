"""`albatross mission`: one whole simulated search, in-process, with a live view and a report."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from albatross.config import seed_arg
from companion.detector_config import DEFAULT_RATE_HZ
from groundstation.cli.planning_args import add_planning_args

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mission",
        help="fly one whole search in-process (the demo): live view, summary, report folder",
        description="Fly a search on a scenario with the whole simulated fleet in lockstep, "
        "in one process: JSBSim fixed-wings on their own SMACOF/IMU estimates, the relay "
        "mesh with every message through the radio channel, relays repositioned between "
        "the halves, moving vessels, the radar (informed), nose cameras rendered from the "
        "truth and the shipped detector on each fixed-wing, confirmation at the ground "
        "station. Stops when the target is confirmed (or the plans end, or the scenario's "
        "time limit). Writes OUT/map.png, summary.json, world.json, detections.csv and "
        "tlogs/NAME.tlog for every vehicle, and the recording OUT/mission.rrd (Rerun).",
    )
    p.add_argument("--strategy", choices=["informed", "parallel", "creeping", "spiral"],
                   default="informed", help="search method (default: informed)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    p.add_argument("--seed", type=seed_arg, default=0, help="vessel layout, radar and radio seed")
    p.add_argument("--footprint", choices=["paper", "measured"], default="paper",
                   help="plan with the scenario's (paper's) footprint or our measured one")
    p.add_argument("--camera-rate", type=float, default=DEFAULT_RATE_HZ,
                   help=f"detector runs per second per fixed-wing (default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--retask", action=argparse.BooleanOptionalAction, default=True,
                   help="informed: take out of the routes the visits of candidates the "
                   "cameras have identified as other vessels (default; --no-retask flies "
                   "the routes as planned at the map time, as the paper does; docs/missions.md)")
    add_planning_args(p)
    p.add_argument("--fault", action="append", default=[], metavar="KIND:VEHICLE@T",
                   help="inject a fault (repeatable): kill:fw1@60 stops fw1's companion 60 s "
                   "into the search; the ground station finds it silent and re-plans")
    p.add_argument("--out", type=Path, default=Path("runs/mission"), help="report folder")
    p.add_argument("--no-live", action="store_true", help="no live table (logs, CI)")
    p.add_argument("--record", action=argparse.BooleanOptionalAction, default=True,
                   help="write the mission's recording OUT/mission.rrd (default; open it with "
                   "`rerun OUT/mission.rrd`, docs/missions.md)")
    p.add_argument("--view", action="store_true",
                   help="serve the live map on localhost (prints its URL; nothing online)")
    p.add_argument("--view-port", type=int, default=0, help="the live map's port (0: a free one)")
    p.add_argument("--view-hold", type=float, default=0.0, metavar="S",
                   help="keep serving the live map S seconds after the mission ends")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    from albatross.scenario import default_scenario, load_scenario
    from companion.plan_follower import FlightProgress
    from sitl.missions.mission import Fault, run_search

    faults = [Fault.parse(f) for f in args.fault]
    from sitl.missions.report import summary_lines, write_search_report

    if args.scenario is not None and not args.scenario.is_file():
        raise FileNotFoundError(f"scenario file not found: {args.scenario}")
    if args.camera_rate <= 0:
        raise ValueError("--camera-rate must be positive")
    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    console = Console(stderr=args.json)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    kept: dict = {}

    target = "ABCDEFG".index(scenario.vessels.target_type)

    def view(t: float, world, conf) -> Table:  # type: ignore[no-untyped-def]
        tab = Table(title=f"{args.strategy} search, seed {args.seed}: t = {t:6.1f} s "
                    f"({t / 60:.1f} min)", title_justify="left")
        for col in ("vehicle", "mode", "estimate x, y [m]", "error [m]", "waypoint",
                    "relays heard"):
            tab.add_column(col)
        for a in world.fixed_wings:
            c = a.companion
            tr = a.member.shim.truth()
            x, y = c.kf.position
            progress = a.plans.progress if a.plans is not None else None
            flying = progress in (FlightProgress.TRANSIT, FlightProgress.SEARCH)
            wp = f"{c.path.i}/{len(c.mission.waypoints)}" if flying and c.path else "-"
            heard = a.mesh.stats.relays_heard[-1] if a.mesh.stats.relays_heard else 0
            mode = progress.value if progress is not None else "killed"
            if world.station is not None and world.station.loss.is_lost(a.node_id):
                mode += ", LOST at the station"
            tab.add_row(a.name, mode,
                        f"{x:7.0f}, {y:7.0f}", f"{math.hypot(x - tr.x, y - tr.y):5.1f}", wp,
                        str(heard))
        n_t = sum(1 for _, m in world.detections if m.vessel == target)
        status = (f"CONFIRMED at ({conf.x:.0f}, {conf.y:.0f})" if conf is not None
                  else "searching")
        tab.caption = (f"detections at the ground station: {len(world.detections)} "
                       f"({n_t} of type {scenario.vessels.target_type}) — {status}")
        return tab

    live = None if args.no_live else Live(console=console, refresh_per_second=4)
    last = [-1.0]

    def on_progress(t: float, world, conf) -> None:  # type: ignore[no-untyped-def]
        if live is not None and t - last[0] >= 1.0:
            last[0] = t
            live.update(view(t, world, conf))

    def on_finish(world, station) -> None:  # type: ignore[no-untyped-def]
        kept.update(world=world, station=station)

    recorder, server = _recorder(args, out)
    hooks = recorder.hooks() if recorder is not None else {}

    def on_progress_all(t: float, world, conf) -> None:  # type: ignore[no-untyped-def]
        if recorder is not None:
            hooks["on_progress"](t, world, conf)
        on_progress(t, world, conf)

    def on_finish_all(world, station) -> None:  # type: ignore[no-untyped-def]
        if recorder is not None:
            hooks["on_finish"](world, station)
        on_finish(world, station)

    if live is not None:
        live.start()
    try:
        result = run_search(scenario, args.strategy, args.seed, footprint=args.footprint,
                            camera_rate_hz=args.camera_rate, tlog_dir=str(out / "tlogs"),
                            retask=args.retask, faults=faults, objective=args.objective,
                            anytime=args.anytime, on_start=hooks.get("on_start"),
                            on_progress=on_progress_all, on_finish=on_finish_all)
    finally:
        if live is not None:
            live.stop()
            console.print()
    paths = write_search_report(out, kept["world"], kept["station"], result)
    for line in summary_lines(result, kept["world"]):
        console.print(line, markup=False, highlight=False)
    console.print(f"report: {', '.join(str(p) for p in paths)}, {out / 'tlogs'}/",
                  markup=False, highlight=False)
    if recorder is not None and recorder.rrd is not None:
        console.print(f"recording: {recorder.rrd} (open it with `rerun {recorder.rrd}`; "
                      f"{recorder.busy_s:.2f} s of the mission's wall time)",
                      markup=False, highlight=False)
    if args.json:
        print(json.dumps(json.loads((out / "summary.json").read_text())["result"]))
    if server is not None:
        if args.view_hold > 0:
            console.print(f"live view: {server.url} (held {args.view_hold:g} s)",
                          markup=False, highlight=False)
            time.sleep(args.view_hold)
        server.close()
    return 0 if result.found else 1


def _recorder(args: argparse.Namespace, out: Path):  # type: ignore[no-untyped-def]
    """The mission's recorder (its recording, its live scene) and the live view's server,
    as ``--record`` and ``--view`` ask; ``(None, None)`` for neither."""
    from groundstation.live_view import LiveScene, LiveView
    from sitl.missions.recording import MissionRecorder

    scene = LiveScene() if args.view else None
    server = None
    if scene is not None:
        server = LiveView(scene, port=args.view_port)
        # stderr, so the URL shows above the live table and beside --json's stdout
        print(f"live view: {server.url}", file=sys.stderr, flush=True)
    if not args.record and scene is None:
        return None, None
    rrd = out / "mission.rrd" if args.record else None
    return MissionRecorder(rrd, scene, name=f"{args.strategy}-seed{args.seed}"), server
