"""Experiment harness: many seeded missions, in parallel, summarised beside the paper.

``coverage`` reproduces Table I of the paper (3 fixed-wings, 25 m/s, 100 m): time to
cover the whole area, in-the-range time and share of time with more than five relays,
per search pattern, as the mean over seeded runs.

``search`` compares the informed search (radar + 2 fixed-wings) with parallel lines
(3 fixed-wings) on seeded random vessel layouts: the same layout (seed) for both methods,
time to detect = start of the search to the ground station's confirmation, a miss counted
at the scenario's ``mission.limit_s`` (:func:`summarise_search`: found share, median, mean,
p90, IQR per method; per pair of methods the faster shares, a Wilcoxon p and bootstrap CIs
of the ratios). Every finished
mission is written to the results store at once (:mod:`sitl.missions.store`, with its
commit; ``search.csv`` is kept from it), and a rerun skips the missions already there:
nothing is lost when a long experiment is interrupted, and a mission that kept failing is a
failed row, reported, never missing. The missions run on local processes or a Dask cluster
(:mod:`sitl.missions.engine`). With a fault
(``--fault kill:fw1@60``: that fixed-wing's companion stops 60 s into the search,
:class:`sitl.missions.mission.Fault`) the rows carry it, and a method flown with and
without it is summarised as two (``informed`` and ``informed, kill:fw1@60``), paired by
layout (``fault_ratios``: found share with the fault over without). ``record_dir`` (``albatross
experiment search --record DIR``) has each search mission write its Rerun recording;
coverage missions record none (``run_coverage`` has no hook that sees the station).
"""

from __future__ import annotations

import csv
import logging
import math
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from albatross.scenario import Mission
from companion.detector_config import DEFAULT_RATE_HZ
from sitl.missions.engine import DEFAULT_TRIES, run_tasks
from sitl.missions.store import STORE_NAME, Key, ResultStore, code_commit, inputs_digest

__all__ = ["PAPER_TABLE_I", "run_coverage_job", "coverage_experiment", "summarise",
           "write_coverage_outputs", "SEARCH_METHODS", "run_search_job", "search_experiment",
           "read_search_rows", "summarise_search", "write_search_outputs", "method_label",
           "DEFAULT_LIMIT_S", "times_at_limit", "wilcoxon_p", "paired_comparison",
           "search_markdown", "search_key", "IMPORTED_COMMIT", "recording_path"]

_log = logging.getLogger(__name__)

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


def _fly(store: ResultStore, specs: Sequence[tuple[Key, Any]], job: Callable[[Any], dict],
         *, engine: str, jobs: int, address: str | None, tries: int, this_commit: bool,
         on_done: Callable[[dict], None] | None, on_resumed: Callable[[int], None] | None,
         on_row: Callable[[Key, dict], None] | None = None,
         failed: list[dict] | None = None, in_store_order: bool = False) -> list[dict]:
    """Fly the specs (key, job's task) the store has no done row of, write each outcome as
    it comes, and return the done rows of every spec, in the specs' order (or the order
    they were stored in: the order ``search.csv`` has always had them in).

    Done at any commit counts unless ``this_commit`` (then only at this checkout's
    ``git describe``, and only those rows are returned). A mission still failing after
    ``tries`` is a failed row; ``failed`` (when given) gets one dict per spec whose latest
    record is a failure, with its key, tries and error.
    """
    commit = code_commit()
    at = commit if this_commit else None
    experiment = specs[0][0].experiment if specs else ""
    have = store.done_keys(experiment, at)
    todo = [(k, t) for k, t in specs if k not in have]
    if on_resumed is not None:
        on_resumed(len(specs) - len(todo))
    warned = False
    for o in run_tasks(job, [t for _, t in todo], engine=engine, jobs=jobs, address=address,
                       tries=tries):
        key = todo[o.index][0]
        if o.row is None:
            store.put(key, o.commit, None, status="failed", tries=o.tries, error=o.error)
        else:
            if o.commit != commit and not warned:
                warned = True
                _log.warning(
                    "a worker flew commit %s, this checkout is %s: rows are stored with the "
                    "worker's (docs/scale.md: every worker needs the same commit)",
                    o.commit, commit)
            store.put(key, o.commit, o.row, tries=o.tries)
            if on_row is not None:
                on_row(key, o.row)
        if on_done is not None:
            on_done(o.row if o.row is not None else {
                **key._asdict(), "status": "failed", "tries": o.tries, "error": o.error})
    latest = store.latest(experiment, at)
    asked = {k for k, _ in specs}
    rows = []
    for k in [k for k in latest if k in asked] if in_store_order else [k for k, _ in specs]:
        r = latest.get(k)
        if r is None:
            continue
        if r.status == "done":
            rows.append(r.row)
        elif failed is not None:
            failed.append({**k._asdict(), "commit": r.commit, "tries": r.tries,
                           "error": r.error})
    return rows


def _store_at(path: Path | None) -> ResultStore:
    return ResultStore(path if path is not None else Path(":memory:"))


def coverage_experiment(patterns: Sequence[str], runs: int, scenario_path: str | None = None,
                        jobs: int = 2, seed0: int = 0,
                        on_done: Callable[[dict], None] | None = None,
                        footprint: str = "paper", vehicle_path: str | None = None, *,
                        store_path: Path | None = None, engine: str = "local",
                        address: str | None = None, tries: int = DEFAULT_TRIES,
                        this_commit: bool = False,
                        on_resumed: Callable[[int], None] | None = None,
                        failed: list[dict] | None = None) -> list[dict]:
    """Run ``runs`` seeds of each pattern, ``jobs`` at a time on ``engine``; the done rows
    in submission order.

    Each mission's row goes to the store at ``store_path`` as it ends (None: a store in
    memory, gone with the call), and a mission the store has done is not flown again
    (:func:`_fly`): keyed by pattern, seed, footprint and the scenario and vehicle files'
    contents. Paths are made absolute, so that a worker started elsewhere finds the files.
    """
    scenario_path = _absolute(scenario_path)
    vehicle_path = _absolute(vehicle_path)
    inputs = inputs_digest(scenario_path, vehicle_path)
    specs = [(Key("coverage", p, seed0 + k, footprint, 0.0, "", inputs),
              (scenario_path, p, seed0 + k, footprint, vehicle_path))
             for p in patterns for k in range(runs)]
    with _store_at(store_path) as store:
        return _fly(store, specs, run_coverage_job, engine=engine, jobs=jobs, address=address,
                    tries=tries, this_commit=this_commit, on_done=on_done,
                    on_resumed=on_resumed, failed=failed)


def _absolute(path: str | None) -> str | None:
    return None if path is None else os.path.abspath(path)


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


def _failed_lines(failed: Sequence[dict]) -> list[str]:
    """The missions that kept failing, for a summary that must not pass over them."""
    if not failed:
        return []
    out = ["", f"**{len(failed)} missions failed** after their tries and are left out above "
           "(the results store holds each with its error; a rerun tries them again):"]
    for f in failed:
        last = (f.get("error") or "").strip().splitlines()[-1:] or [""]
        out.append(f"- {f['method']} seed {f['seed']}" + (f" {f['fault']}" if f.get("fault")
                                                          else "")
                   + f", {f['tries']} tries: {last[0]}")
    return out


def write_coverage_outputs(rows: Sequence[dict], summary: dict[str, dict[str, float]],
                           out: Path, failed: Sequence[dict] = ()) -> list[Path]:
    """coverage.csv (every run), coverage.md (ours beside the paper, and the missions that
    failed), coverage.png."""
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
    md_path.write_text("\n".join(lines + _failed_lines(failed)) + "\n")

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
#: them on what the cameras have identified (:mod:`groundstation.retask`). A search goes on
#: in rounds until found or ``mission.limit_s`` (:mod:`groundstation.rounds`): ``parallel``
#: sweeps again over the same lanes from where the fixed-wings are, ``parallel-offset``
#: with its lanes moved across by half their spacing every other round.
#: ``informed-fast`` is ours: the anytime start (routes from the first revolutions with a
#: candidate, made again as the map firms up), the expected-time objective (the visits
#: ordered by the least expected time to the target, candidates ranked by the radar) and
#: re-tasking; ``informed`` stays the paper's (30 s map, MinMax routes, no re-tasking).
SEARCH_METHODS = {"informed": "informed", "parallel": "parallel", "informed-retask": "informed",
                  "parallel-offset": "parallel", "informed-fast": "informed"}

_SEARCH_FIELDS = ["method", "strategy", "seed", "fixed_wings", "found", "time_to_detect_s",
                  "first_detection_s", "position_error_m", "false_confirmation",
                  "plan_seen_s", "plan_seen_camera_s", "camera_rate_hz",
                  "plan_est_time_s", "release_s", "detections",
                  "target_detections", "frames_rendered", "frames_skipped",
                  "distance_flown_m", "in_range_pct", "gt5_relays_pct", "gt5_in_range_pct",
                  "delivered_pct", "loc_rmse_m", "swept_pct", "reposition_s", "sim_time_s",
                  "wall_time_s", "footprint", "visits_skipped", "detections_recovered",
                  "seen_s", "fault", "vehicles_lost", "replans", "rounds"]


def recording_path(record_dir: str | Path, method: str, seed: int, fault: str = "") -> Path:
    """Where ``--record`` puts a search mission's recording: ``DIR/METHOD-SEED[-FAULT].rrd``,
    the fault's ``:`` and ``,`` written ``_`` (``kill:fw1@60`` -> ``kill_fw1@60``) so the
    name is one a shell and any file system take as it is."""
    tail = f"-{re.sub(r'[^A-Za-z0-9@._-]', '_', fault)}" if fault else ""
    return Path(record_dir) / f"{method}-{seed}{tail}.rrd"


def run_search_job(args: tuple[str | None, str, int, str, float, str]
                   | tuple[str | None, str, int, str, float, str, str | None]) -> dict:
    """One seeded search mission (a worker process's job); the sixth item of ``args`` is
    the fault (``""``: none), a seventh, when there and not None, the folder its recording
    goes to (:func:`recording_path`; :class:`sitl.missions.recording.MissionRecorder`,
    which moves no figure of the row)."""
    scenario_path, method, seed, footprint, rate, fault = args[:6]
    record_dir = args[6] if len(args) > 6 else None
    import torch

    torch.set_num_threads(1)  # one mission per core
    from albatross.scenario import default_scenario, load_scenario
    from sitl.missions.mission import Fault, run_search

    scenario = load_scenario(scenario_path) if scenario_path else default_scenario()
    faults = [Fault.parse(f) for f in fault.split(",") if f]
    hooks: dict[str, Any] = {}
    if record_dir is not None:
        from sitl.missions.recording import MissionRecorder

        rrd = recording_path(record_dir, method, seed, fault)
        hooks = MissionRecorder(rrd, name=rrd.stem).hooks()
    r = run_search(scenario, SEARCH_METHODS[method], seed, footprint=footprint,
                   camera_rate_hz=rate,
                   retask=method in ("informed-retask", "informed-fast"),
                   sweep="offset" if method == "parallel-offset" else "reverse",
                   objective="expected" if method == "informed-fast" else "makespan",
                   anytime=method == "informed-fast",
                   faults=faults, **hooks).as_dict()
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


#: The commit recorded for rows imported from a ``search.csv`` written before the store:
#: the code that flew them is not known.
IMPORTED_COMMIT = "imported"


def _parse_search_row(r: dict[str, str]) -> dict:
    out: dict = {}
    for k, v in r.items():
        if k in ("method", "strategy", "footprint", "fault"):
            out[k] = v
        elif k in ("found", "false_confirmation"):
            out[k] = v == "True"
        else:
            out[k] = float(v) if v not in ("", "None") else math.nan
    out["seed"] = int(out["seed"])
    return out


def read_search_rows(path: Path) -> list[dict]:
    """Rows of a search CSV, numbers as floats, flags as bools."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [_parse_search_row(r) for r in csv.DictReader(f)]


def _as_read(row: dict) -> dict:
    """A stored row as :func:`read_search_rows` gives it back from its CSV line: the summary
    reads the same values whether a row came from the store or from a CSV."""
    return _parse_search_row({k: "" if row.get(k) is None else str(row.get(k))
                              for k in _SEARCH_FIELDS})


def _check_search_csv(path: Path) -> None:
    if not path.is_file():
        return
    with open(path, newline="") as f:
        header = next(csv.reader(f), [])
    if header != _SEARCH_FIELDS:
        raise ValueError(f"{path} has other columns than this version writes "
                         f"(missing: {sorted(set(_SEARCH_FIELDS) - set(header))}, extra: "
                         f"{sorted(set(header) - set(_SEARCH_FIELDS))}); runs from another "
                         "version cannot be mixed in: choose another --out")


def _search_store_key(row: dict, inputs: str) -> Key:
    m, seed, fp, rate, fault = search_key(row)
    return Key("search", m, seed, fp, rate, fault, inputs)


class _SearchCsv:
    """``search.csv`` kept from the store: one line per mission done (the latest row of its
    key, with this run's inputs), appended as missions end, written anew only when the file
    and the store disagree, so an unchanged experiment leaves it byte for byte."""

    def __init__(self, path: Path, store: ResultStore, inputs: str, at: str | None) -> None:
        self.path, self.store, self.inputs, self.at = path, store, inputs, at
        self.keys = [_search_store_key(r, inputs) for r in read_search_rows(path)]
        self.dirty = False
        self.sync()

    def _export(self) -> list[tuple[Key, dict]]:
        return [(k, r.row) for k, r in self.store.latest("search", self.at).items()
                if r.status == "done" and k.inputs == self.inputs]

    def sync(self) -> None:
        rows = self._export()
        if self.path.is_file() and [k for k, _ in rows] == self.keys and not self.dirty:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=_SEARCH_FIELDS)
            w.writeheader()
            w.writerows({k: r.get(k) for k in _SEARCH_FIELDS} for _, r in rows)
        os.replace(tmp, self.path)
        self.keys, self.dirty = [k for k, _ in rows], False

    def append(self, key: Key, row: dict) -> None:
        if key in self.keys:  # a mission flown again at this commit: its line changes
            self.dirty = True
            return
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=_SEARCH_FIELDS).writerow(
                {k: row.get(k) for k in _SEARCH_FIELDS})
        self.keys.append(key)


def search_experiment(runs: int, out_csv: Path, scenario_path: str | None = None,
                      jobs: int = 2, seed0: int = 0, footprint: str = "paper",
                      methods: Sequence[str] = ("informed", "parallel"),
                      on_done: Callable[[dict], None] | None = None,
                      camera_rate_hz: float = DEFAULT_RATE_HZ,
                      faults: Sequence[str] = ("",), *, engine: str = "local",
                      address: str | None = None, tries: int = DEFAULT_TRIES,
                      this_commit: bool = False,
                      on_resumed: Callable[[int], None] | None = None,
                      failed: list[dict] | None = None,
                      record_dir: Path | None = None) -> list[dict]:
    """Fly every method on seeds ``seed0 .. seed0 + runs - 1`` on ``engine``, once per item
    of ``faults`` (``""``: with none; ``"kill:fw1@60"``: that fault).

    ``record_dir``: each mission flown writes its Rerun recording there
    (:func:`recording_path`, on the machine of the worker that flies it; the path is made
    absolute here). It is not part of a mission's key, since a recording moves no figure:
    a mission the store already has is not flown again and gets no recording.

    Each mission's row goes to the results store beside ``out_csv`` (``results.sqlite``)
    as it ends, and to ``out_csv``, kept from the store. Missions the store has done (same
    method, seed, footprint, camera rate, fault and scenario file; at this commit if
    ``this_commit``) are not flown again. A ``search.csv`` from before the store, in a
    folder with no store yet, is imported into it (commit ``imported``, taken as flown on
    this run's scenario, as its resume always took it); one with other columns, or with
    missions a store beside it lacks, is refused rather than overwritten.
    Returns the rows of those seeds (old and new) as :func:`read_search_rows` reads them.
    """
    _check_search_csv(out_csv)
    scenario_path = _absolute(scenario_path)
    inputs = inputs_digest(scenario_path)
    store_path = out_csv.parent / STORE_NAME
    new_store = not store_path.is_file()
    with ResultStore(store_path) as store:
        old = read_search_rows(out_csv)
        if new_store and old:
            store.import_rows("search", [(_search_store_key(r, inputs), r) for r in old],
                              IMPORTED_COMMIT)
        lacking = {search_key(r) for r in old} - {tuple(k[1:6]) for k in store.latest("search")}
        if lacking:
            raise ValueError(
                f"{out_csv} has {len(lacking)} missions that the results store {store_path} "
                f"lacks (e.g. {sorted(lacking)[0]}); the CSV is written from the store, so it "
                "is not overwritten: move it or the store away, or choose another --out")
        at = code_commit() if this_commit else None
        table = _SearchCsv(out_csv, store, inputs, at)
        # Alternate methods so an interrupted run has both for most seeds.
        rec = _absolute(str(record_dir)) if record_dir is not None else None
        specs = [(Key("search", m, k, footprint, float(camera_rate_hz), fa, inputs),
                  (scenario_path, m, k, footprint, camera_rate_hz, fa)
                  + ((rec,) if rec is not None else ()))
                 for k in range(seed0, seed0 + runs) for m in methods for fa in faults]
        rows = _fly(store, specs, run_search_job, engine=engine, jobs=jobs, address=address,
                    tries=tries, this_commit=this_commit, on_done=on_done,
                    on_resumed=on_resumed, on_row=table.append, failed=failed,
                    in_store_order=True)
        table.sync()
    return [_as_read(r) for r in rows]


def median_iqr(v: np.ndarray) -> tuple[float, float, float]:
    """Median and quartiles of times where not-found counts as +inf."""
    q = np.quantile(np.where(np.isfinite(v), v, np.inf), [0.25, 0.5, 0.75],
                    method="inverted_cdf")
    return float(q[1]), float(q[0]), float(q[2])


#: The search's limit a summary counts a miss at when it is given none: the scenario's
#: default ``mission.limit_s`` (MBZIRC's hour).
DEFAULT_LIMIT_S = Mission().limit_s

#: Fewest layouts with unequal times (ties dropped) for a Wilcoxon p: below 6 the exact
#: two-sided p cannot fall under 0.05 whatever the times, so a p there tells no method apart.
MIN_WILCOXON_PAIRS = 6


def times_at_limit(rows: Sequence[dict], limit_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Time to detect of each row, a miss counted at the limit, and which rows are hits.

    A miss is a row not found (a false confirmation included) or found after ``limit_s``:
    the search would have ended at the limit, so that is the time a user waits before
    knowing it failed. Counting it at the limit (not at +inf) gives every row a finite time,
    so means and ratios of means exist, and they weigh a miss as the time it costs.
    """
    t = np.array([float(r["time_to_detect_s"]) if r["found"] else np.inf for r in rows])
    hit = np.isfinite(t) & (t <= limit_s)
    return np.where(hit, t, limit_s), hit


def _stats(t: np.ndarray) -> tuple[float, float, float]:
    """Median, mean and p90 of times: the quantiles are observed times (``inverted_cdf``: the
    lower median of an even count), as the table has always printed them."""
    med, p90 = np.quantile(t, [0.5, 0.9], method="inverted_cdf", axis=-1)
    return med, t.mean(axis=-1), p90


def _ratio(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """a / b, NaN where b is 0 (two take-off detections at t = 0), without a warning."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.nan)


def wilcoxon_p(ta: np.ndarray, tb: np.ndarray) -> tuple[float, int, str]:
    """Two-sided Wilcoxon signed-rank p of paired times, with the number of untied pairs it
    rests on and, where it is NaN, why.

    Tied layouts (equal times: both missed, both at the limit) are dropped, as the test's
    own zero method does; they are reported beside it as ties. scipy would answer all
    ties with p = 1 and a warning, which reads as evidence of equality: NaN says there is
    none either way.
    """
    from scipy.stats import wilcoxon

    d = np.asarray(ta, float) - np.asarray(tb, float)
    n = int(np.count_nonzero(d))
    if len(d) == 0:
        return math.nan, 0, "no layout flown by both"
    if n == 0:
        return math.nan, 0, "every layout ties"
    if n < MIN_WILCOXON_PAIRS:
        return (math.nan, n, f"{n} untied layout{'s' if n > 1 else ''}, fewer than "
                f"{MIN_WILCOXON_PAIRS}: no p could fall under 0.05")
    return float(wilcoxon(d[d != 0]).pvalue), n, ""


def paired_comparison(ta: np.ndarray, tb: np.ndarray, boot: int, seed: int) -> dict:
    """Method a against method b on the same layouts (``ta[i]``, ``tb[i]``: layout i, misses
    at the limit): who is faster how often, the Wilcoxon p, and the ratios a / b of the
    medians, means and p90s with paired bootstrap 95 % CIs.

    The bootstrap draws layouts with replacement and keeps each layout's two times together,
    so the CI holds what the layouts share (a hard layout is hard for both). The draws are
    those the summary has always made (one ``integers`` call per resample from
    ``default_rng(seed)``): with no miss among the rows, the median CI is the one it gave.
    A resample whose b statistic is 0 has no ratio and is left out of the CI.
    """
    n = len(ta)
    rng = np.random.default_rng(seed)
    idx = np.array([rng.integers(0, n, n) for _ in range(boot)]).reshape(boot, n)
    sa, sb = _stats(ta[idx]), _stats(tb[idx])
    pa, pb = _stats(ta), _stats(tb)
    p, n_untied, why = wilcoxon_p(ta, tb)
    out: dict = {"layouts": n}
    for name, x, y, bx, by_ in zip(("median", "mean", "p90"), pa, pb, sa, sb, strict=True):
        r = _ratio(bx, by_)
        r = r[np.isfinite(r)]
        lo, hi = np.quantile(r, [0.025, 0.975]) if len(r) else (math.nan, math.nan)
        out[f"{name}_ratio"] = float(_ratio(x, y))
        out[f"{name}_ratio_ci95"] = [float(lo), float(hi)]
    out.update({
        "a_faster_pct": 100.0 * float(np.mean(ta < tb)),
        "b_faster_pct": 100.0 * float(np.mean(ta > tb)),
        "ties_pct": 100.0 * float(np.mean(ta == tb)),
        "wilcoxon_p": p, "wilcoxon_untied": n_untied, "wilcoxon_reason": why})
    return out


def _paired_ratio(a: dict, b: dict, boot: int, seed: int,
                  limit_s: float = DEFAULT_LIMIT_S) -> dict | None:
    """Method ``a`` against method ``b`` (rows by seed) on the layouts both flew
    (:func:`paired_comparison`), a miss at ``limit_s``; None if they share no layout.

    ``ci95`` and ``faster_pct`` are the median ratio's CI and ``a_faster_pct`` under the
    names the summary gave them first; ``per_layout_ratio_median`` is the median of the
    per-layout ratios over the layouts both found.
    """
    common = sorted(set(a) & set(b))
    if not common:
        return None
    ta, hit_a = times_at_limit([a[k] for k in common], limit_s)
    tb, hit_b = times_at_limit([b[k] for k in common], limit_s)
    out = paired_comparison(ta, tb, boot, seed)
    both = hit_a & hit_b
    return {**out, "ci95": out["median_ratio_ci95"], "faster_pct": out["a_faster_pct"],
            "per_layout_ratio_median": (float(np.median(_ratio(ta[both], tb[both])))
                                        if both.any() else math.nan)}


def summarise_search(rows: Sequence[dict], boot: int = 2000, seed: int = 0,
                     limit_s: float = DEFAULT_LIMIT_S) -> dict:
    """What a user needs to pick a method, from the rows of ``search.csv``.

    A miss (not found, a false confirmation, found after the limit) counts at ``limit_s``,
    the scenario's ``mission.limit_s``: the time the search would have gone on.

    - ``methods``: per method, found %, misses, the median, mean and p90 of the time to
      detect, its quartiles (IQR), false confirmations, mean position error of the found.
    - ``pairs``: every pair compared, paired by layout (:func:`_paired_ratio`): each informed
      method against parallel lines (also in ``ratios``, by method), and each method flown
      with a fault against the same without.
    - ``fault_ratios``: found share with a fault over without, on the layouts both flew.
    - the plain ``informed`` method's ratio to parallel lines at the top level, as before.

    ``limit_s`` is in the result, so a reader knows what a miss was counted at.
    """
    if not limit_s > 0:
        raise ValueError(f"limit_s must be positive, got {limit_s!r}")
    res: dict = {"limit_s": float(limit_s), "methods": {}, "pairs": []}
    by = {m: {r["seed"]: r for r in rows if method_label(r) == m}
          for m in dict.fromkeys(method_label(r) for r in rows)}
    for m, rs in by.items():
        t, found = times_at_limit(list(rs.values()), limit_s)
        med, q1, q3 = median_iqr(t)
        _, mean, p90 = _stats(t)
        res["methods"][m] = {
            "runs": len(rs), "found_pct": 100.0 * float(found.mean()),
            "missed": int((~found).sum()),
            "median_s": med, "q1_s": q1, "q3_s": q3, "iqr_s": q3 - q1,
            "mean_s": float(mean), "p90_s": float(p90),
            "false_confirmations": int(sum(r["false_confirmation"] for r in rs.values())),
            "mean_position_error_m": float(np.mean([r["position_error_m"] for r in rs.values()
                                                    if r["found"]] or [math.nan])),
            "realtime_factor": float(np.mean([r["sim_time_s"] / r["wall_time_s"]
                                              for r in rs.values()])),
        }
    # A method flown with a fault against the same without, on the layouts both flew (the
    # timing pairs listed after the methods against parallel lines).
    fault_pairs: list[dict] = []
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
        pair = _paired_ratio(by[m], by[base], boot, seed, limit_s)
        if pair is not None:
            fault_pairs.append({"a": m, "b": base, **pair})
    # Each informed method against parallel lines, paired by layout; the top-level keys
    # are the plain informed method's.
    for m in by:
        if m == "parallel" or SEARCH_METHODS.get(m) != "informed" or "parallel" not in by:
            continue
        pair = _paired_ratio(by[m], by["parallel"], boot, seed, limit_s)
        if pair is None:
            continue
        res.setdefault("ratios", {})[m] = pair
        res["pairs"].append({"a": m, "b": "parallel", **pair})
        if m == "informed":
            res["paired_layouts"] = pair["layouts"]
            res["median_ratio"] = pair["median_ratio"]
            res["median_ratio_ci95"] = pair["ci95"]
            res["informed_faster_pct"] = pair["faster_pct"]
            res["per_layout_ratio_median"] = pair["per_layout_ratio_median"]
    res["pairs"] += fault_pairs
    return res


#: Time-to-detect the paper reports only as a figure (its time-comparison plot: informed faster
#: than parallel lines over 10 runs with random vessel positions).
PAPER_SEARCH_NOTE = ("paper: informed (radar + 2 FW) faster than parallel lines (3 FW) "
                     "over n = 10 runs")


def _ci(r: dict, name: str) -> str:
    lo, hi = r[f"{name}_ratio_ci95"]
    return f"**{r[f'{name}_ratio']:.2f}** ({lo:.2f} – {hi:.2f})"


def _p(r: dict) -> str:
    if math.isnan(r["wilcoxon_p"]):
        return f"– ({r['wilcoxon_reason']})"
    return f"{r['wilcoxon_p']:.3g} (n = {r['wilcoxon_untied']})"


def search_markdown(summary: dict) -> str:
    """search.md: the per-method table, the pairwise table, the fault lines and what each
    column means (a reader choosing a method should not need the code to read them)."""
    lim = summary.get("limit_s", DEFAULT_LIMIT_S)
    lines = ["| method | runs | found [%] | missed | median [s] | mean [s] | p90 [s] | IQR [s] "
             "| false confirmations | mean position error [m] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for m, v in summary["methods"].items():
        lines.append(f"| {m} | {v['runs']} | {v['found_pct']:.1f} | {v['missed']} "
                     f"| {v['median_s']:.1f} | {v['mean_s']:.1f} | {v['p90_s']:.1f} "
                     f"| {v['q1_s']:.1f} – {v['q3_s']:.1f} | {v['false_confirmations']} "
                     f"| {v['mean_position_error_m']:.1f} |")
    lines += ["", f"Time to detect: from the start of the search to the ground station's "
              f"confirmation; a miss (not found, a false confirmation, or found after the "
              f"limit) counts as the limit, {lim:g} s (`mission.limit_s`). *found*: the share "
              "of layouts confirmed within the limit; *missed*: how many were not. *median*, "
              "*mean*, *p90* (9 in 10 layouts found by then) and *IQR* (the middle half, lower "
              "to upper quartile) are over every layout, misses included; the quantiles are "
              "observed times (the lower one of an even count). *mean position error*: over "
              "the found, against where the target was when seen."]
    if summary.get("pairs"):
        lines += ["", "| A | B | layouts | A faster [%] | B faster [%] | ties [%] "
                  "| Wilcoxon p | median A / B (95 % CI) | mean A / B (95 % CI) "
                  "| p90 A / B (95 % CI) |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in summary["pairs"]:
            lines.append(f"| {r['a']} | {r['b']} | {r['layouts']} | {r['a_faster_pct']:.0f} "
                         f"| {r['b_faster_pct']:.0f} | {r['ties_pct']:.0f} | {_p(r)} "
                         f"| {_ci(r, 'median')} | {_ci(r, 'mean')} | {_ci(r, 'p90')} |")
        lines += ["", "Pairs on the layouts both methods flew, a miss at the limit. *A faster*, "
                  "*B faster*, *ties*: shares of those layouts where A's time was shorter, B's, "
                  "or both the same (both missed, mostly). *Wilcoxon p*: two-sided signed-rank "
                  "test of the per-layout differences, ties left out (n: the layouts left); "
                  "small says the two differ on the same layouts more than chance would make "
                  f"them; none under {MIN_WILCOXON_PAIRS} untied layouts. *median / mean / "
                  "p90 A / B*: A's statistic over B's (under 1: A sooner), with a paired "
                  "bootstrap 95 % CI (layouts resampled with their two times together); the "
                  "median says the typical layout, the mean and the p90 the long waits and the "
                  "misses."]
    for m, r in summary.get("fault_ratios", {}).items():
        lines += ["", f"Found with `{m.split(', ', 1)[1]}` over without, on {r['layouts']} "
                  f"layouts: {r['found_pct']:.1f} % / {r['found_pct_without']:.1f} % = "
                  f"**{r['found_ratio']:.3f}** (vehicles declared lost: {r['lost_declared']} "
                  f"with, {r['lost_declared_without']} without)."]
    if summary.get("ratios"):
        lines += ["", f"({PAPER_SEARCH_NOTE}.)"]
    lines += _failed_lines(summary.get("failed", ()))
    return "\n".join(lines) + "\n"


def write_search_outputs(rows: Sequence[dict], summary: dict, out: Path) -> list[Path]:
    """search.md (:func:`search_markdown`) and search.png (box plot + per-layout scatter);
    the CSV is written as the runs finish.

    Both plots draw a miss at the limit, marked apart and counted, so a method that misses
    more does not look faster for the layouts it left out.
    """
    out.mkdir(parents=True, exist_ok=True)
    md, png = out / "search.md", out / "search.png"
    md.write_text(search_markdown(summary))
    lim = summary.get("limit_s", DEFAULT_LIMIT_S)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(summary["methods"])
    by = {m: {r["seed"]: r for r in rows if method_label(r) == m} for m in methods}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    ax = axes[0]
    ts = {m: times_at_limit(list(by[m].values()), lim) for m in methods}
    # A log axis: detections at take-off (seconds) and misses at the limit (an hour) on one
    # plot; times of 0 are drawn at a tenth of a second.
    floor = 0.1 / 60
    data = [np.maximum(ts[m][0] / 60, floor) for m in methods]
    ax.boxplot(data, whis=(10, 90), showmeans=True, showfliers=False,
               meanprops={"marker": "^", "markerfacecolor": "white", "markeredgecolor": "k"},
               tick_labels=[f"{m.replace(', ', chr(10))}\nfound "
                            f"{summary['methods'][m]['found_pct']:.0f} %\n"
                            f"{summary['methods'][m]['missed']} missed" for m in methods])
    ax.tick_params(axis="x", labelsize=8)
    rng = np.random.default_rng(0)  # the jitter only spreads the points
    for i, m in enumerate(methods, start=1):
        t, hit = ts[m]
        x = i + rng.uniform(-0.15, 0.15, len(t))
        ax.scatter(x[hit], np.maximum(t[hit] / 60, floor), s=8, color="tab:blue", alpha=0.4,
                   zorder=3)
        ax.scatter(x[~hit], np.full((~hit).sum(), lim / 60), s=30, marker="x",
                   color="tab:red", zorder=4, label="missed (at the limit)" if i == 1 else None)
    ax.axhline(lim / 60, color="tab:red", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_ylabel(f"time to detect [min] (a miss at the limit, {lim / 60:g} min)")
    ax.set_title("time to confirmed detection (box: quartiles, whiskers: p10–p90, ▲ mean)",
                 fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    if any(not ts[m][1].all() for m in methods):
        ax.legend(fontsize=8, loc="lower right")
    informed = [m for m in methods if m != "parallel" and SEARCH_METHODS.get(m) == "informed"]
    # Per layout: each informed method against parallel lines; without parallel lines, each
    # method flown with a fault against the same without it.
    faulted = [m for m in methods if ", " in m and m.split(", ")[0] in by]
    if informed and "parallel" in by:
        ref, versus, factor = "parallel", informed, 0.5
        xlabel, ylabel = "parallel lines, 3 FW", "informed, 2 FW"
        diag = "informed 2× faster"
    elif faulted:
        ref = faulted[0].split(", ")[0]
        versus = [m for m in faulted if m.split(", ")[0] == ref]
        factor, xlabel, ylabel, diag = 2.0, ref, f"{ref}, with the fault", "2× slower"
    else:
        ref, versus = "", []
    if versus:
        ax = axes[1]
        cap, low = lim / 60, lim / 60
        for m, color in zip(versus, ("tab:blue", "tab:orange", "tab:green", "tab:purple"),
                            strict=False):
            common = sorted(set(by[m]) & set(by[ref]))
            if not common:
                continue
            tp, hp = times_at_limit([by[ref][k] for k in common], lim)
            ti, hi = times_at_limit([by[m][k] for k in common], lim)
            xs, ys = np.maximum(tp / 60, floor), np.maximum(ti / 60, floor)
            both = hp & hi
            low = min(low, float(xs.min()), float(ys.min()))
            ax.scatter(xs[both], ys[both], s=14, alpha=0.7, color=color,
                       label=f"{m} ({(~hi).sum()} missed, {ref} {(~hp).sum()})")
            ax.scatter(xs[~both], ys[~both], s=30, marker="x", color=color)
        ax.plot([low, cap], [low, cap], "k--", lw=0.8, label="equal")
        ax.plot([low, cap], [low * factor, cap * factor], "g:", lw=0.8, label=diag)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"{xlabel} [min] (a miss: at the limit, ×)")
        ax.set_ylabel(f"{ylabel} [min] (a miss: at the limit, ×)")
        ax.set_title("per layout")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    else:
        axes[1].set_axis_off()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [md, png]
