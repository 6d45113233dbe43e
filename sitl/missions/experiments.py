"""Experiment harness: many seeded missions, in parallel, summarised beside the paper.

``coverage`` reproduces Table I of the paper (3 fixed-wings, 25 m/s, 100 m): time to
cover the whole area, in-the-range time and share of time with more than five relays,
per search pattern, as the mean over seeded runs.

``search`` compares the informed search (radar + 2 fixed-wings) with parallel lines
(3 fixed-wings) on seeded random vessel layouts: the same layout (seed) for both methods,
time to detect = start of the search to the ground station's confirmation. Every finished
mission is appended to the CSV at once, and a rerun skips the (method, seed) pairs already
there: nothing is lost when a long experiment is interrupted. With a fault
(``--fault kill:fw1@60``: that fixed-wing's companion stops 60 s into the search,
:class:`sitl.missions.mission.Fault`) the rows carry it, and a method flown with and
without it is summarised as two (``informed`` and ``informed, kill:fw1@60``), paired by
layout (``fault_ratios``: found share with the fault over without).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from companion.detector_config import DEFAULT_RATE_HZ

__all__ = ["PAPER_TABLE_I", "run_coverage_job", "coverage_experiment", "summarise",
           "write_coverage_outputs", "SEARCH_METHODS", "run_search_job", "search_experiment",
           "read_search_rows", "summarise_search", "write_search_outputs", "method_label"]

#: Table I of the paper: mean of 3 runs, 3 fixed-wings at 25 m/s and 100 m.
PAPER_TABLE_I = {
    "parallel": {"coverage_time_min": 10.1, "in_range_pct": 89.1, "gt5_relays_pct": 54.3},
    "creeping": {"coverage_time_min": 10.0, "in_range_pct": 85.9, "gt5_relays_pct": 49.7},
    "spiral": {"coverage_time_min": 11.2, "in_range_pct": 88.4, "gt5_relays_pct": 39.7},
}


def run_coverage_job(args: tuple[str | None, str, int, str, str | None]) -> dict:
    """One seeded coverage mission (a worker process's job)."""
    scenario_path, pattern, seed, footprint, vehicle_path = args
    from albatross.scenario import default_scenario, load_scenario
    from companion.vehicle import load_vehicle_config
    from sitl.missions.mission import run_coverage

    scenario = load_scenario(scenario_path) if scenario_path else default_scenario()
    vehicle = load_vehicle_config(vehicle_path) if vehicle_path else None
    return run_coverage(scenario, pattern, seed, vehicle=vehicle, footprint=footprint).as_dict()


def coverage_experiment(patterns: Sequence[str], runs: int, scenario_path: str | None = None,
                        jobs: int = 2, seed0: int = 0,
                        on_done: Callable[[dict], None] | None = None,
                        footprint: str = "paper", vehicle_path: str | None = None) -> list[dict]:
    """Run ``runs`` seeds of each pattern, ``jobs`` at a time; rows in submission order."""
    tasks = [(scenario_path, p, seed0 + k, footprint, vehicle_path)
             for p in patterns for k in range(runs)]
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
    fp = rows[0].get("footprint", "paper")
    lines = [
        f"Footprint used by the plans: {fp}"
        + (" (the scenario's, 100 m × 250 m by default: the paper's)" if fp == "paper"
           else " (ours, measured: `companion/weights/footprint.toml`; not the paper's "
                "setting, compare with care)"),
        "",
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


# ----------------------------------------------------------------------------- search

#: method name -> strategy of the plan (the fixed-wing count comes from the scenario:
#: ``fleet.informed_fixed_wings`` for informed, every fixed-wing for the patterns).
#: ``informed`` flies its routes as planned at the map time; ``informed-retask`` re-tasks
#: them on what the cameras have identified (:mod:`groundstation.retask`).
SEARCH_METHODS = {"informed": "informed", "parallel": "parallel", "informed-retask": "informed"}

_SEARCH_FIELDS = ["method", "strategy", "seed", "fixed_wings", "found", "time_to_detect_s",
                  "first_detection_s", "position_error_m", "false_confirmation",
                  "plan_seen_s", "plan_seen_camera_s", "camera_rate_hz",
                  "plan_est_time_s", "release_s", "detections",
                  "target_detections", "frames_rendered", "frames_skipped",
                  "distance_flown_m", "in_range_pct", "gt5_relays_pct", "gt5_in_range_pct",
                  "delivered_pct", "loc_rmse_m", "swept_pct", "reposition_s", "sim_time_s",
                  "wall_time_s", "footprint", "visits_skipped", "detections_recovered",
                  "seen_s", "fault", "vehicles_lost", "replans"]


def run_search_job(args: tuple[str | None, str, int, str, float, str]) -> dict:
    """One seeded search mission (a worker process's job); the last item of ``args`` is
    the fault (``""``: none)."""
    scenario_path, method, seed, footprint, rate, fault = args
    import torch

    torch.set_num_threads(1)  # one mission per core
    from albatross.scenario import default_scenario, load_scenario
    from sitl.missions.mission import Fault, run_search

    scenario = load_scenario(scenario_path) if scenario_path else default_scenario()
    faults = [Fault.parse(f) for f in fault.split(",") if f]
    r = run_search(scenario, SEARCH_METHODS[method], seed, footprint=footprint,
                   camera_rate_hz=rate, retask=method == "informed-retask",
                   faults=faults).as_dict()
    return {"method": method, "footprint": footprint, **r}


def search_key(row: dict) -> tuple[str, int, str, float, str]:
    """What makes two search missions the same one: method, seed, footprint, camera rate,
    fault."""
    return (row["method"], int(row["seed"]), row["footprint"], float(row["camera_rate_hz"]),
            str(row.get("fault") or ""))


def method_label(row: dict) -> str:
    """A row's method as the summary names it: with its fault, if any."""
    fault = str(row.get("fault") or "")
    return f"{row['method']}, {fault}" if fault else row["method"]


def read_search_rows(path: Path) -> list[dict]:
    """Rows of a search CSV, numbers as floats, flags as bools."""
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out: dict = {}
            for k, v in r.items():
                if k in ("method", "strategy", "footprint", "fault"):
                    out[k] = v
                elif k in ("found", "false_confirmation"):
                    out[k] = v == "True"
                else:
                    out[k] = float(v) if v not in ("", "None") else math.nan
            out["seed"] = int(out["seed"])
            rows.append(out)
    return rows


def search_experiment(runs: int, out_csv: Path, scenario_path: str | None = None,
                      jobs: int = 2, seed0: int = 0, footprint: str = "paper",
                      methods: Sequence[str] = ("informed", "parallel"),
                      on_done: Callable[[dict], None] | None = None,
                      camera_rate_hz: float = DEFAULT_RATE_HZ,
                      faults: Sequence[str] = ("",)) -> list[dict]:
    """Fly every method on seeds ``seed0 .. seed0 + runs - 1``, appending to ``out_csv``,
    once per item of ``faults`` (``""``: with none; ``"kill:fw1@60"``: that fault).

    Missions already in the CSV (same method, seed, footprint, camera rate and fault) are
    not flown again.
    Returns the rows of those seeds (old and new).
    """
    seeds = range(seed0, seed0 + runs)
    if out_csv.is_file():
        with open(out_csv, newline="") as f:
            header = next(csv.reader(f), [])
        if header != _SEARCH_FIELDS:
            raise ValueError(f"{out_csv} has other columns than this version writes "
                             f"(missing: {sorted(set(_SEARCH_FIELDS) - set(header))}, extra: "
                             f"{sorted(set(header) - set(_SEARCH_FIELDS))}); runs from another "
                             "version cannot be mixed in: choose another --out")
    have = {search_key(r) for r in read_search_rows(out_csv)}
    # Alternate methods so an interrupted run has both for most seeds.
    tasks = [(scenario_path, m, k, footprint, camera_rate_hz, fa) for k in seeds
             for m in methods for fa in faults
             if (m, k, footprint, float(camera_rate_hz), fa) not in have]
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    new_file = not out_csv.is_file()
    with open(out_csv, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_SEARCH_FIELDS)
        if new_file:
            w.writeheader()

        def keep(row: dict) -> None:
            w.writerow({k: row.get(k) for k in _SEARCH_FIELDS})
            f.flush()
            if on_done is not None:
                on_done(row)

        if jobs <= 1:
            for t in tasks:
                keep(run_search_job(t))
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                for fut in as_completed([pool.submit(run_search_job, t) for t in tasks]):
                    keep(fut.result())
    return [r for r in read_search_rows(out_csv)
            if r["seed"] in seeds and r["method"] in methods
            and search_key(r)[2:4] == (footprint, float(camera_rate_hz))
            and search_key(r)[4] in faults]


def median_iqr(v: np.ndarray) -> tuple[float, float, float]:
    """Median and quartiles of times where not-found counts as +inf."""
    q = np.quantile(np.where(np.isfinite(v), v, np.inf), [0.25, 0.5, 0.75],
                    method="inverted_cdf")
    return float(q[1]), float(q[0]), float(q[2])


def _paired_ratio(a: dict, b: dict, boot: int, seed: int) -> dict | None:
    """Ratio of the medians of method ``a`` over method ``b`` (rows by seed) on the layouts
    both flew, with a paired bootstrap 95 % CI; None if they share no layout."""
    common = sorted(set(a) & set(b))
    if not common:
        return None

    def times(rs: dict) -> np.ndarray:
        return np.array([rs[k]["time_to_detect_s"] if rs[k]["found"] else np.inf
                         for k in common])

    ta, tb = times(a), times(b)
    rng = np.random.default_rng(seed)
    bs = []
    for _ in range(boot):
        idx = rng.integers(0, len(common), len(common))
        bs.append(median_iqr(ta[idx])[0] / median_iqr(tb[idx])[0])
    lo, hi = np.quantile(np.array(bs), [0.025, 0.975])
    both = np.isfinite(ta) & np.isfinite(tb)
    return {"layouts": len(common), "median_ratio": float(median_iqr(ta)[0] / median_iqr(tb)[0]),
            "ci95": [float(lo), float(hi)], "faster_pct": 100.0 * float(np.mean(ta < tb)),
            "per_layout_ratio_median": (float(np.median(ta[both] / tb[both]))
                                        if both.any() else math.nan)}


def summarise_search(rows: Sequence[dict], boot: int = 2000, seed: int = 0) -> dict:
    """Per method: found %, median, IQR of the time to detect; and for every informed
    method the ratio of medians to parallel lines (``ratios``) with a paired bootstrap 95 %
    CI over the layouts both flew (the plain ``informed`` one's also at the top level)."""
    res: dict = {"methods": {}}
    by = {m: {r["seed"]: r for r in rows if method_label(r) == m}
          for m in dict.fromkeys(method_label(r) for r in rows)}
    for m, rs in by.items():
        t = np.array([r["time_to_detect_s"] if r["found"] else np.inf for r in rs.values()])
        med, q1, q3 = median_iqr(t)
        res["methods"][m] = {
            "runs": len(rs), "found_pct": 100.0 * float(np.isfinite(t).mean()),
            "median_s": med, "q1_s": q1, "q3_s": q3,
            "false_confirmations": int(sum(r["false_confirmation"] for r in rs.values())),
            "mean_position_error_m": float(np.mean([r["position_error_m"] for r in rs.values()
                                                    if r["found"]] or [math.nan])),
            "realtime_factor": float(np.mean([r["sim_time_s"] / r["wall_time_s"]
                                              for r in rs.values()])),
        }
    # A method flown with a fault against the same without, on the layouts both flew.
    for m in by:
        base = m.split(", ")[0]
        if m == base or base not in by:
            continue
        common = sorted(set(by[m]) & set(by[base]))
        if not common:
            continue
        f_with = 100.0 * float(np.mean([by[m][k]["found"] for k in common]))
        f_without = 100.0 * float(np.mean([by[base][k]["found"] for k in common]))
        res.setdefault("fault_ratios", {})[m] = {
            "layouts": len(common), "found_pct": f_with, "found_pct_without": f_without,
            "found_ratio": f_with / f_without if f_without > 0 else math.nan,
            "lost_declared": int(sum(by[m][k].get("vehicles_lost", 0) or 0 for k in common)),
            "lost_declared_without": int(sum(by[base][k].get("vehicles_lost", 0) or 0
                                             for k in common))}
    # Each informed method against parallel lines, paired by layout; the top-level keys
    # are the plain informed method's.
    for m in by:
        if m == "parallel" or SEARCH_METHODS.get(m) != "informed" or "parallel" not in by:
            continue
        pair = _paired_ratio(by[m], by["parallel"], boot, seed)
        if pair is None:
            continue
        res.setdefault("ratios", {})[m] = pair
        if m == "informed":
            res["paired_layouts"] = pair["layouts"]
            res["median_ratio"] = pair["median_ratio"]
            res["median_ratio_ci95"] = pair["ci95"]
            res["informed_faster_pct"] = pair["faster_pct"]
            res["per_layout_ratio_median"] = pair["per_layout_ratio_median"]
    return res


#: Time-to-detect the paper reports only as a figure (its time-comparison plot: informed faster
#: than parallel lines over 10 runs with random vessel positions).
PAPER_SEARCH_NOTE = ("paper: informed (radar + 2 FW) faster than parallel lines (3 FW) "
                     "over n = 10 runs")


def write_search_outputs(rows: Sequence[dict], summary: dict, out: Path) -> list[Path]:
    """search.md (table beside the paper's finding) and search.png (box plot + per-layout
    scatter); the CSV is written as the runs finish."""
    out.mkdir(parents=True, exist_ok=True)
    md, png = out / "search.md", out / "search.png"
    lines = ["| method | runs | found [%] | median time to detect [s] | IQR [s] "
             "| false confirmations | mean position error [m] |", "|---|---|---|---|---|---|---|"]
    for m, v in summary["methods"].items():
        lines.append(f"| {m} | {v['runs']} | {v['found_pct']:.1f} | {v['median_s']:.1f} "
                     f"| {v['q1_s']:.1f} – {v['q3_s']:.1f} | {v['false_confirmations']} "
                     f"| {v['mean_position_error_m']:.1f} |")
    for m, r in summary.get("fault_ratios", {}).items():
        lines += ["", f"Found with `{m.split(', ', 1)[1]}` over without, on {r['layouts']} "
                  f"layouts: {r['found_pct']:.1f} % / {r['found_pct_without']:.1f} % = "
                  f"**{r['found_ratio']:.3f}** (vehicles declared lost: {r['lost_declared']} "
                  f"with, {r['lost_declared_without']} without)."]
    for m, r in summary.get("ratios", {}).items():
        lo, hi = r["ci95"]
        lines += ["", f"Ratio of medians {m} / parallel over {r['layouts']} "
                  f"layouts: **{r['median_ratio']:.2f}** (95 % CI {lo:.2f} – {hi:.2f}); "
                  f"{m} faster on {r['faster_pct']:.0f} % of layouts."]
    if summary.get("ratios"):
        lines += ["", f"({PAPER_SEARCH_NOTE}.)"]
    md.write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(summary["methods"])
    by = {m: {r["seed"]: r for r in rows if method_label(r) == m} for m in methods}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    data = [[r["time_to_detect_s"] / 60 for r in by[m].values() if r["found"]] for m in methods]
    axes[0].boxplot(data, tick_labels=[f"{m}\n(found {summary['methods'][m]['found_pct']:.0f} %)"
                                       for m in methods])
    axes[0].set_ylabel("time to detect [min]")
    axes[0].set_title("time to confirmed detection")
    axes[0].grid(axis="y", alpha=0.3)
    if "informed" in by and "parallel" in by:
        common = sorted(set(by["informed"]) & set(by["parallel"]))
        cap = max([r["sim_time_s"] for m in methods for r in by[m].values()] + [60.0]) / 60

        def t(m: str, k: int) -> float:
            r = by[m][k]
            return r["time_to_detect_s"] / 60 if r["found"] else cap

        xs = [t("parallel", k) for k in common]
        ys = [t("informed", k) for k in common]
        axes[1].scatter(xs, ys, s=14, alpha=0.7)
        axes[1].plot([0, cap], [0, cap], "k--", lw=0.8, label="equal")
        axes[1].plot([0, cap], [0, cap / 2], "g:", lw=0.8, label="informed 2× faster")
        axes[1].set_xlabel("parallel lines, 3 FW [min] (not found: at the right edge)")
        axes[1].set_ylabel("informed, 2 FW [min] (not found: at the top)")
        axes[1].set_title("per layout")
        axes[1].legend(fontsize=8)
        axes[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [md, png]
