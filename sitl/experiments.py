"""Experiment harness: many seeded missions, in parallel, summarised beside the paper.

``coverage`` reproduces Table I of the paper (3 fixed-wings, 25 m/s, 100 m): time to
cover the whole area, in-the-range time and share of time with more than five relays,
per search pattern, as the mean over seeded runs.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

__all__ = ["PAPER_TABLE_I", "run_coverage_job", "coverage_experiment", "summarise",
           "write_coverage_outputs"]

#: Table I of the paper: mean of 3 runs, 3 fixed-wings at 25 m/s and 100 m.
PAPER_TABLE_I = {
    "parallel": {"coverage_time_min": 10.1, "in_range_pct": 89.1, "gt5_relays_pct": 54.3},
    "creeping": {"coverage_time_min": 10.0, "in_range_pct": 85.9, "gt5_relays_pct": 49.7},
    "spiral": {"coverage_time_min": 11.2, "in_range_pct": 88.4, "gt5_relays_pct": 39.7},
}


def run_coverage_job(args: tuple[str | None, str, int]) -> dict:
    """One seeded coverage mission (a worker process's job)."""
    scenario_path, pattern, seed = args
    from albatross.scenario import default_scenario, load_scenario
    from sitl.mission import run_coverage

    scenario = load_scenario(scenario_path) if scenario_path else default_scenario()
    return run_coverage(scenario, pattern, seed).as_dict()


def coverage_experiment(patterns: Sequence[str], runs: int, scenario_path: str | None = None,
                        jobs: int = 2, seed0: int = 0,
                        on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``runs`` seeds of each pattern, ``jobs`` at a time; rows in submission order."""
    tasks = [(scenario_path, p, seed0 + k) for p in patterns for k in range(runs)]
    if jobs <= 1:
        rows = []
        for t in tasks:
            rows.append(run_coverage_job(t))
            if on_done is not None:
                on_done(rows[-1])
        return rows
    out: dict[int, dict] = {}
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = {pool.submit(run_coverage_job, t): i for i, t in enumerate(tasks)}
        for f in as_completed(futs):
            out[futs[f]] = f.result()
            if on_done is not None:
                on_done(out[futs[f]])
    return [out[i] for i in range(len(tasks))]


def summarise(rows: Sequence[dict]) -> dict[str, dict[str, float]]:
    """Per pattern: means (and standard deviations) over the runs."""
    res: dict[str, dict[str, float]] = {}
    for p in dict.fromkeys(r["pattern"] for r in rows):
        rs = [r for r in rows if r["pattern"] == p]
        m: dict[str, float] = {"runs": len(rs)}
        for k in ("coverage_time_s", "in_range_pct", "gt5_relays_pct", "gt5_in_range_pct",
                  "delivered_pct", "final_coverage_pct", "loc_rmse_m", "t95_s",
                  "plan_est_time_s"):
            v = np.array([r[k] for r in rs], float)
            m[k] = float(v.mean())
            m[k + "_std"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
        m["realtime_factor"] = float(np.mean([r["sim_time_s"] / r["wall_time_s"] for r in rs]))
        res[p] = m
    return res


def write_coverage_outputs(rows: Sequence[dict], summary: dict[str, dict[str, float]],
                           out: Path) -> list[Path]:
    """coverage.csv (every run), coverage.md (ours beside the paper), coverage.png."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path, png_path = out / "coverage.csv", out / "coverage.md", out / "coverage.png"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        "| pattern | runs | time to cover [min] (paper) | in-the-range [%] (paper) "
        "| > 5 relays heard [%] (paper) | > 5 relays in range [%] | swept by truth [%] "
        "| localization RMSE [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p, m in summary.items():
        pp = PAPER_TABLE_I.get(p, {})
        lines.append(
            f"| {p} | {m['runs']:.0f} | {m['coverage_time_s'] / 60:.2f} ± "
            f"{m['coverage_time_s_std'] / 60:.2f} ({pp.get('coverage_time_min', math.nan)}) "
            f"| {m['in_range_pct']:.1f} ({pp.get('in_range_pct', math.nan)}) "
            f"| {m['gt5_relays_pct']:.1f} ({pp.get('gt5_relays_pct', math.nan)}) "
            f"| {m['gt5_in_range_pct']:.1f} | {m['final_coverage_pct']:.1f} "
            f"| {m['loc_rmse_m']:.1f} |")
    md_path.write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pats = list(summary)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    metrics = [("coverage_time_s", "coverage_time_min", "time to cover [min]", 1 / 60),
               ("in_range_pct", "in_range_pct", "in-the-range time [%]", 1.0),
               ("gt5_relays_pct", "gt5_relays_pct", "> 5 relays heard [%]", 1.0)]
    x = np.arange(len(pats))
    for ax, (k, kp, title, scale) in zip(axes, metrics, strict=True):
        ours = [summary[p][k] * scale for p in pats]
        err = [summary[p][k + "_std"] * scale for p in pats]
        paper = [PAPER_TABLE_I.get(p, {}).get(kp, np.nan) for p in pats]
        ax.bar(x - 0.2, ours, 0.4, yerr=err, label="Albatross", color="tab:blue")
        ax.bar(x + 0.2, paper, 0.4, label="paper (Table I)", color="tab:gray")
        ax.set_xticks(x, pats)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9)
    fig.suptitle("Non-informed coverage, 3 fixed-wings at 25 m/s, 100 m")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return [csv_path, md_path, png_path]
