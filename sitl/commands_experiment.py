"""`albatross experiment coverage`: Table I over many seeded missions."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

__all__ = ["register"]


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
        "paper's Table I. Writes coverage.csv, coverage.md and coverage.png.",
    )
    c.add_argument("--pattern", action="append", choices=["parallel", "creeping", "spiral"],
                   help="pattern to fly (repeatable; default: all three)")
    c.add_argument("--runs", type=int, default=3, help="seeded runs per pattern (default 3)")
    c.add_argument("--seed", type=int, default=0, help="first seed")
    c.add_argument("--scenario", type=Path, help="scenario TOML (default: built-in)")
    c.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="missions run at once (default: number of cores)")
    c.add_argument("--out", type=Path, default=Path("runs/experiment-coverage"))
    c.add_argument("--json", action="store_true", help="end with one JSON line")
    c.set_defaults(func=_run_coverage)


def _run_coverage(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from sitl.experiments import coverage_experiment, summarise, write_coverage_outputs

    if args.runs < 1:
        raise ValueError("--runs must be at least 1")
    if args.scenario is not None and not args.scenario.is_file():
        raise FileNotFoundError(f"scenario file not found: {args.scenario}")
    patterns = args.pattern or ["parallel", "creeping", "spiral"]
    console = Console(stderr=args.json)
    with Progress(TextColumn("missions"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as prog:
        task = prog.add_task("runs", total=len(patterns) * args.runs)
        rows = coverage_experiment(
            patterns, args.runs, str(args.scenario) if args.scenario else None,
            max(args.jobs, 1), args.seed, on_done=lambda r: prog.advance(task))
    summary = summarise(rows)
    paths = write_coverage_outputs(rows, summary, args.out)
    console.print(paths[1].read_text())
    console.print(f"wrote {', '.join(str(p) for p in paths)}")
    if args.json:
        out: dict = {"patterns": summary}
        if len(summary) == 1:
            (m,) = summary.values()
            out.update({k: m[k] for k in ("coverage_time_s", "in_range_pct", "gt5_relays_pct")})
        print(json.dumps(out))
    return 0
