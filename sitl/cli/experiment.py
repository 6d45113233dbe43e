"""`albatross experiment coverage|search`: Table I and informed-vs-parallel over seeded
missions."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from albatross.config import seed_arg
from albatross.jsonsafe import json_safe
from companion.detector_config import DEFAULT_RATE_HZ
from sitl.missions.engine import DEFAULT_TRIES, ENGINES
from sitl.missions.experiments import SEARCH_METHODS

__all__ = ["register"]


def _engine_args(p: argparse.ArgumentParser) -> None:
    """Where the missions run and how they are stored (both experiments alike)."""
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="local: --jobs processes on this machine (default); dask: a Dask "
                   "distributed cluster, a LocalCluster of --jobs workers or the scheduler at "
                   "--address (docs/scale.md)")
    p.add_argument("--address", metavar="ADDR",
                   help="a running Dask scheduler (tcp://HOST:8786) whose workers fly the "
                   "missions (as many at once as it has workers: --jobs is not used); needs "
                   "--engine dask")
    p.add_argument("--tries", type=int, default=DEFAULT_TRIES,
                   help="tries of a mission that raises or whose worker dies before it is "
                   f"recorded as failed (default {DEFAULT_TRIES}; a running scheduler's own "
                   "allowed-failures bounds its worker deaths)")
    p.add_argument("--this-commit", action="store_true",
                   help="take from the results store only the missions flown at this "
                   "checkout's commit (git describe): those flown at others are flown again")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run seeded missions and compare with the paper",
                       description="Experiments over many seeded missions, in parallel.")
    esub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    esub.required = True
    c = esub.add_parser(
        "coverage",
        help="Table I: time to cover the zone, in-the-range time, > 5 relays",
        description="Fly the non-informed search with the whole fleet in lockstep SITL "
        "(in-process: JSBSim fixed-wings on their own SMACOF/IMU estimates, relays "
        "repositioned between the halves over the simulated mesh) and report, per "
        "pattern, the mean over the runs of the time to cover the whole area, the "
        "in-the-range time and the share of time with more than five relays, beside the "
        "paper's Table I. Each mission's row goes to the results store (results.sqlite) as it "
        "ends; a rerun with the same --out skips what is there. Writes coverage.csv, "
        "coverage.md and coverage.png from the store.",
    )
    c.add_argument("--pattern", action="append", choices=["parallel", "creeping", "spiral"],
                   help="pattern to fly (repeatable; default: all three)")
    c.add_argument("--runs", type=int, default=3, help="seeded runs per pattern (default 3)")
    c.add_argument("--seed", type=seed_arg, default=0, help="first seed")
    c.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    c.add_argument("--vehicle", type=Path,
                   help="companion vehicle config TOML of the fixed-wings (default: the "
                   "shipped companion/vehicles/aerosonde.toml)")
    c.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="missions run at once (default: number of cores)")
    c.add_argument("--footprint", choices=["paper", "measured"], default="paper",
                   help="plan with the paper's footprint (default: Table I like with like) "
                   "or ours, measured (a separate, labelled result)")
    c.add_argument("--out", type=Path, default=Path("runs/experiment-coverage"))
    c.add_argument("--json", action="store_true", help="end with one JSON line")
    _engine_args(c)
    c.set_defaults(func=_run_coverage)

    q = esub.add_parser(
        "search",
        help="informed (radar + 2 FW) vs parallel lines (3 FW): time to detect the target",
        description="On seeded random vessel layouts, fly the informed search (radar map, "
        "MinMax mTSP, 2 fixed-wings) and parallel lines (3 fixed-wings) with the whole fleet "
        "in lockstep SITL, in-process: nose cameras rendered from the truth, the shipped "
        "detector on every frame with a vessel in view, detections projected with each "
        "fixed-wing's own estimate and confirmed at the ground station. Time to detect "
        "runs from the start of the search to the confirmation; a miss counts as the "
        "scenario's mission.limit_s. Reports per method the found share, the misses and the "
        "median, mean, p90 and IQR of the time to detect; per pair (each informed method "
        "against parallel lines, a method with a fault against it without) on the layouts "
        "both flew, the share where each was faster and the ties, a Wilcoxon signed-rank p "
        "and the ratios of the medians, means and p90s with paired bootstrap 95 % CIs. "
        "Each mission's row goes to the results store (results.sqlite) and search.csv as it "
        "ends; a rerun with the same --out skips what is there, and a mission that kept "
        "failing is reported (exit status 1). Writes search.md (the tables and what each "
        "column means) and search.png (box plot and per-layout scatter, misses drawn at the "
        "limit).",
    )
    q.add_argument("--runs", type=int, default=100, help="vessel layouts (default 100)")
    q.add_argument("--seed", type=seed_arg, default=0, help="first layout seed")
    q.add_argument("--footprint", choices=["paper", "measured"], default="paper",
                   help="plan with the paper's footprint (default) or ours, measured")
    q.add_argument("--method", action="append", choices=list(SEARCH_METHODS),
                   help="method to fly (repeatable; default informed and parallel): "
                   "informed-retask is informed with its routes re-tasked on the vessels the "
                   "cameras have identified as others; parallel-offset is parallel lines whose "
                   "next rounds' lanes move across by half their spacing every other round "
                   "(parallel: the same lanes from where the fixed-wings are)")
    q.add_argument("--camera-rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"detector frames per second per fixed-wing (default {DEFAULT_RATE_HZ:g})")
    q.add_argument("--fault", action="append", default=[], metavar="KIND:VEHICLE@T",
                   help="fly every layout again with this fault (repeatable): kill:fw1@60 "
                   "stops fw1's companion 60 s into the search (its autopilot then does what "
                   "it does on a companion's loss); the summary sets the found share with it "
                   "beside the share without, layout by layout")
    q.add_argument("--faults-only", action="store_true",
                   help="with --fault: fly only the missions with a fault")
    q.add_argument("--scenario", type=Path,
                   help="scenario TOML (default: built-in); its mission.limit_s ends a search "
                   "and is the time a miss counts as in the summary")
    q.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="missions run at once (default: number of cores)")
    q.add_argument("--out", type=Path, default=Path("runs/experiment-search"))
    q.add_argument("--record", type=Path, metavar="DIR",
                   help="each mission flown writes its Rerun recording to "
                   "DIR/METHOD-SEED[-FAULT].rrd (on the worker's machine; a fault's : and , "
                   "as _); moves no figure; missions the store already has are not flown, "
                   "so they get none (default: no recordings)")
    q.add_argument("--json", action="store_true",
                   help="end with one JSON line: limit_s; per method M found_pct[M], "
                   "M_median_s, M_iqr_s, M_mean_s, M_p90_s; informed against parallel lines "
                   "median_ratio, mean_ratio, p90_ratio (each with _ci95) and wilcoxon_p, "
                   "another informed method M's as M_median_ratio, M_mean_ratio, ...; "
                   "fault_found_ratio with --fault; failed, the missions that kept "
                   "failing; a figure that does not exist is null")
    _engine_args(q)
    q.set_defaults(func=_run_search)


def _check_engine(args: argparse.Namespace) -> None:
    if args.address is not None and args.engine != "dask":
        raise ValueError("--address is a Dask scheduler's: it needs --engine dask")
    if args.tries < 1:
        raise ValueError(f"--tries must be at least 1, got {args.tries}")


def _report_failed(console: object, failed: list[dict]) -> None:
    """Name every mission that kept failing, with the last line of its error: a summary
    without them must say so."""
    for f in failed:
        last = (f["error"] or "").strip().splitlines()[-1:] or [""]
        console.print(f"FAILED after {f['tries']} tries: {f['method']} seed {f['seed']}"
                      + (f" {f['fault']}" if f["fault"] else "") + f": {last[0]}",
                      markup=False, highlight=False)


def _run_coverage(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from sitl.missions.experiments import coverage_experiment, summarise, write_coverage_outputs

    if args.runs < 1:
        raise ValueError("--runs must be at least 1")
    _check_engine(args)
    if args.scenario is not None and not args.scenario.is_file():
        raise FileNotFoundError(f"scenario file not found: {args.scenario}")
    from albatross.scenario import default_scenario, load_scenario
    from companion.vehicle import load_vehicle_config

    # Bad files, and a vehicle that cannot fly the scenario's turns, are errors here (one
    # line, exit 2), not missions failed in a worker and retried.
    scenario = load_scenario(args.scenario) if args.scenario is not None else default_scenario()
    vehicle = load_vehicle_config(args.vehicle)
    vehicle.check_planned_bank(scenario.fixed_wing.bank_limit_deg, "scenario")
    patterns = args.pattern or ["parallel", "creeping", "spiral"]
    console = Console(stderr=args.json)
    from sitl.missions.store import STORE_NAME

    failed: list[dict] = []
    with Progress(TextColumn("missions"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as prog:
        task = prog.add_task("runs", total=len(patterns) * args.runs)
        rows = coverage_experiment(
            patterns, args.runs, str(args.scenario) if args.scenario else None,
            max(args.jobs, 1), args.seed, on_done=lambda r: prog.advance(task),
            footprint=args.footprint,
            vehicle_path=str(args.vehicle) if args.vehicle else None,
            store_path=args.out / STORE_NAME, engine=args.engine, address=args.address,
            tries=args.tries, this_commit=args.this_commit,
            on_resumed=lambda n: prog.advance(task, n), failed=failed)
    summary = summarise(rows) if rows else {}
    if rows:
        paths = write_coverage_outputs(rows, summary, args.out, failed)
        console.print(paths[1].read_text(), markup=False, highlight=False)
        console.print(f"wrote {', '.join(str(p) for p in paths)}")
    _report_failed(console, failed)
    if args.json:
        out: dict = {"footprint": args.footprint, "patterns": summary}
        if len(summary) == 1:
            (m,) = summary.values()
            out.update({k: m[k] for k in ("coverage_time_s", "in_range_pct", "gt5_relays_pct")})
        out["failed"] = failed
        print(json.dumps(out))
    return 1 if failed else 0


def _run_search(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from sitl.missions.experiments import search_experiment, summarise_search, write_search_outputs

    if args.runs < 1:
        raise ValueError("--runs must be at least 1")
    if not args.camera_rate > 0:
        raise ValueError(f"--camera-rate must be positive, got {args.camera_rate:g}")
    _check_engine(args)
    if args.scenario is not None and not args.scenario.is_file():
        raise FileNotFoundError(f"scenario file not found: {args.scenario}")
    if args.scenario is not None:
        from albatross.scenario import load_scenario

        load_scenario(args.scenario)  # a bad file is an error here, not in a worker
    from sitl.missions.mission import Fault

    for f in args.fault:
        Fault.parse(f)  # a bad one is an error here, not in a worker
    if args.faults_only and not args.fault:
        raise ValueError("--faults-only needs a --fault")
    faults = ([] if args.faults_only else [""]) + [str(Fault.parse(f)) for f in args.fault]
    methods = args.method or ["informed", "parallel"]
    console = Console(stderr=args.json)
    csv_path = args.out / "search.csv"
    with Progress(TextColumn("missions"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console) as prog:
        task = prog.add_task("", total=len(methods) * args.runs * len(faults))
        from sitl.missions.experiments import method_label

        def on_done(r: dict) -> None:
            if r.get("status") == "failed":
                t = f"failed after {r['tries']} tries"
            else:
                t = f"{r['time_to_detect_s']:.0f} s" if r["found"] else "not found"
            prog.update(task, advance=1,
                        description=f"last: {method_label(r)} seed {r['seed']} {t}")

        failed: list[dict] = []
        rows = search_experiment(args.runs, csv_path,
                                 str(args.scenario) if args.scenario else None,
                                 max(args.jobs, 1), args.seed, args.footprint, methods,
                                 on_done=on_done, camera_rate_hz=args.camera_rate,
                                 faults=faults, engine=args.engine, address=args.address,
                                 tries=args.tries, this_commit=args.this_commit,
                                 on_resumed=lambda n: prog.advance(task, n), failed=failed,
                                 record_dir=args.record)
    from albatross.scenario import default_scenario, load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    if not rows:
        _report_failed(console, failed)
        if args.json:
            print(json.dumps({"footprint": args.footprint, "layouts": args.runs,
                              "failed": failed}))
        return 1
    summary = summarise_search(rows, limit_s=scenario.mission.limit_s)
    summary["failed"] = failed  # search.md names them
    paths = write_search_outputs(rows, summary, args.out)
    console.print(paths[0].read_text(), markup=False, highlight=False)
    console.print(f"wrote {csv_path}, {', '.join(str(p) for p in paths)}")
    _report_failed(console, failed)
    if args.json:
        out: dict = {"footprint": args.footprint, "layouts": args.runs,
                     "camera_rate_hz": args.camera_rate, "limit_s": summary["limit_s"]}
        ms = summary["methods"]
        for m in ms:
            out[f"{m}_median_s"] = ms[m]["median_s"]
            out[f"{m}_iqr_s"] = [ms[m]["q1_s"], ms[m]["q3_s"]]
            out[f"{m}_mean_s"] = ms[m]["mean_s"]
            out[f"{m}_p90_s"] = ms[m]["p90_s"]
        # The plain informed method's ratios keep the bare names (the paper's comparison);
        # every other informed method's are prefixed with its name. A key is there (null)
        # even when the method was not flown, so a reader need not test for it.
        ratios = summary.get("ratios", {})
        for m in dict.fromkeys(["informed", *ratios]):
            r, pre = ratios.get(m), "" if m == "informed" else f"{m}_"
            for k in ("median_ratio", "mean_ratio", "p90_ratio"):
                out[pre + k] = r[k] if r else None
                out[f"{pre}{k}_ci95"] = r[f"{k}_ci95"] if r else None
            out[pre + "wilcoxon_p"] = r["wilcoxon_p"] if r else None
        out["found_pct"] = {m: ms[m]["found_pct"] for m in ms}
        if summary.get("fault_ratios"):
            out["fault_found_ratio"] = {m: r["found_ratio"]
                                        for m, r in summary["fault_ratios"].items()}
        out["failed"] = failed
        print(json.dumps(json_safe(out), allow_nan=False))
    return 1 if failed else 0
