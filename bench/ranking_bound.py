"""How much of the informed search's typical time is the radar's ranking? A bound.

The expected-time routes (``--objective expected``) order the visits by each candidate's
probability of being the target (:func:`groundstation.candidate_prior.target_probabilities`).
Two measurements:

* **Calibration**, on layouts the acceptance run never flies (seeds 100..100+N-1 by default):
  the radar's 30 s map of each, its candidates' probabilities binned, against the share of
  them that are the target (the candidate nearest the target at the map time, within
  60 m). A ranking whose probabilities match those shares cannot be sharpened without new
  information: it is as sure as the radar's returns allow.
* **Peer: the ranking that knows the target.** Per layout of the acceptance run (seeds
  0..R-1), the plan the ground station makes at the 30 s map under the expected objective,
  first rounds' rules included (:func:`sitl.missions.plan_truth.plan_for_layout`), scored by
  when its route first brings the target into the measured camera footprint
  (``target_seen_camera_s``); then the same plan made with the candidate nearest the target
  given all the probability (the others 10⁻⁴ each, so each is still visited, last). Same
  radar, same candidates, same solver seed: only the ranking differs.

* **The first round's threshold** (``--defer TAU ...``, off by default): on the calibration
  layouts, the same 30 s plans made with each ``FIRST_ROUND_DEFER_P`` (near-half clusters
  less likely than it left to the next round, :mod:`groundstation.planner`), scored the
  same way, a target the first round does not see counted at that plan's end + 60 s (the
  next round's start and a transit). How the shipped threshold was chosen, on layouts the
  acceptance does not fly.

Prints the calibration table, both medians and how many layouts each sees the target within
0.9 × the flown parallel lines' median (over every layout of ``--csv``, default the latest
acceptance run), the
ratios of both medians to that median, and a JSON line with ``calibration`` (rows of p_lo,
p_hi, n, mean_p, target_share), ``target_first_pct``, ``plan_median_s``,
``known_target_median_s`` and their ratios to parallel lines.

    .venv/bin/python bench/ranking_bound.py [--runs R] [--calibration N] [--csv FILE]
                                            [--defer TAU ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.scenario import Scenario, default_scenario, place_vessels  # noqa: E402
from groundstation import planner  # noqa: E402
from groundstation.candidate_prior import target_probabilities  # noqa: E402
from groundstation.candidates import Candidate, extract_candidates  # noqa: E402
from sitl.missions.experiments import median_iqr, read_search_rows  # noqa: E402
from sitl.missions.plan_truth import plan_for_layout  # noqa: E402
from sitl.world.radar import simulate_radar  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CSV = ROOT / "docs" / "figures" / "search_acceptance_843edf7.csv"
BINS = (0.0, 0.02, 0.05, 0.10, 0.15, 0.20, 0.30, 1.0)
MATCH_M = 60.0  #: a candidate within this of the target at the map time is the target's


def calibration(s: Scenario, seeds: range) -> tuple[list[dict], float]:
    """The calibration rows (see the module docstring) and the share of layouts whose
    likeliest candidate is the target's."""
    ps: list[float] = []
    hits: list[bool] = []
    first = 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        scans, at_map = simulate_radar(s, place_vessels(s, rng), rng,
                                       duration_s=s.radar.duration_s)
        rmap = planner.radar_map_from_scans(s, scans)
        cands = extract_candidates(rmap, s.zone.bounds(), s.coast_polygon,
                                   t_now=s.radar.duration_s, radar_xy=(s.radar.x, s.radar.y),
                                   range_sigma_m=s.radar.range_sigma_m)
        if not cands:
            continue
        p = target_probabilities(cands, s)
        tgt = next(v for v in at_map if v.target)
        d = np.array([np.hypot(c.x - tgt.x, c.y - tgt.y) for c in cands])
        hit = (np.arange(len(d)) == int(np.argmin(d))) & (d < MATCH_M)
        first += bool(hit[int(np.argmax(p))])
        ps.extend(float(x) for x in p)
        hits.extend(bool(h) for h in hit)
    pa, ha = np.array(ps), np.array(hits, float)
    rows = []
    for lo, hi in zip(BINS, BINS[1:], strict=False):
        m = (pa >= lo) & (pa < hi)
        if m.any():
            rows.append({"p_lo": lo, "p_hi": hi, "n": int(m.sum()),
                         "mean_p": round(float(pa[m].mean()), 4),
                         "target_share": round(float(ha[m].mean()), 4)})
    return rows, 100.0 * first / max(len(seeds), 1)


@contextlib.contextmanager
def known_target(xy: tuple[float, float]) -> Iterator[None]:
    """The planner's ranking replaced by one that knows the target is at ``xy`` (the
    harness's truth; the ground station never has it)."""
    def ranking(cands: list[Candidate], _s: Scenario) -> np.ndarray:
        p = np.full(len(cands), 1e-4)
        if cands:
            d = np.array([np.hypot(c.x - xy[0], c.y - xy[1]) for c in cands])
            if d.min() < MATCH_M:
                p[int(np.argmin(d))] = 1.0
        return p / p.sum()

    saved = planner.target_probabilities
    planner.target_probabilities = ranking
    try:
        yield
    finally:
        planner.target_probabilities = saved


def seen(v: float | None) -> float:
    return np.inf if v is None else float(v)


def defer_sweep(s: Scenario, seeds: range, taus: list[float]) -> list[dict]:
    """Per threshold: the first round's plans' median, mean and p90 time to see the target
    over ``seeds`` (see the module docstring)."""
    times: dict[float, list[float]] = {tau: [] for tau in taus}
    saved = planner.FIRST_ROUND_DEFER_P
    try:
        for seed in seeds:
            vs = place_vessels(s, np.random.default_rng(seed))
            for tau in taus:
                planner.FIRST_ROUND_DEFER_P = tau
                plan, truth = plan_for_layout(s, "informed", vs, seed, objective="expected")
                t = seen(truth.as_dict()["target_seen_camera_s"])
                times[tau].append(t if np.isfinite(t) else plan.metrics.est_time_s + 60.0)
            print(f"  layout {seed:3d}: " + ", ".join(
                f"{tau:.2f} {times[tau][-1]:6.1f} s" for tau in taus), flush=True)
    finally:
        planner.FIRST_ROUND_DEFER_P = saved
    rows = []
    for tau in taus:
        t = np.array(times[tau])
        p90 = float(np.quantile(t, 0.9, method="inverted_cdf"))  # (observed, as the summary)
        rows.append({"defer_p": tau, "median_s": round(median_iqr(t)[0], 1),
                     "mean_s": round(float(t.mean()), 1), "p90_s": round(p90, 1)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="acceptance layouts (seeds 0..R-1)")
    ap.add_argument("--calibration", type=int, default=200,
                    help="calibration layouts (seeds 100..100+N-1)")
    ap.add_argument("--csv", type=Path, default=DEFAULT_CSV,
                    help="a flown experiment's per-mission CSV, for parallel lines' median")
    ap.add_argument("--defer", type=float, nargs="+", metavar="TAU",
                    help="also sweep the first round's threshold over these values on the "
                    "calibration layouts (e.g. 0 0.02 0.05 0.1)")
    args = ap.parse_args()
    if args.runs < 1 or args.calibration < 1:
        ap.error("--runs and --calibration must be 1 or more")
    if args.defer and any(not 0.0 <= t < 1.0 for t in args.defer):
        ap.error("--defer: thresholds in [0, 1)")
    s = default_scenario()
    sweep: list[dict] = []
    if args.defer:
        print(f"first round's threshold, plans of seeds 100..{99 + args.calibration}:")
        sweep = defer_sweep(s, range(100, 100 + args.calibration), args.defer)
        for r in sweep:
            print(f"  FIRST_ROUND_DEFER_P {r['defer_p']:.2f}: median {r['median_s']:6.1f} s, "
                  f"mean {r['mean_s']:6.1f} s, p90 {r['p90_s']:6.1f} s")

    rows, first_pct = calibration(s, range(100, 100 + args.calibration))
    print(f"calibration, seeds 100..{99 + args.calibration} (30 s maps):")
    print("  P(target)      candidates  mean P  target share")
    for r in rows:
        print(f"  [{r['p_lo']:.2f}, {r['p_hi']:.2f})  {r['n']:10d}  {r['mean_p']:.3f}   "
              f"{r['target_share']:.3f}")
    print(f"  the likeliest candidate is the target's on {first_pct:.0f} % of the layouts")

    plan_t, known_t = [], []
    for seed in range(args.runs):
        vs = place_vessels(s, np.random.default_rng(seed))
        plan, truth = plan_for_layout(s, "informed", vs, seed, objective="expected")
        tgt = next(v for v in truth.vessels if v.target)
        with known_target((tgt.x, tgt.y)):
            _, known = plan_for_layout(s, "informed", vs, seed, objective="expected")
        plan_t.append(seen(truth.as_dict()["target_seen_camera_s"]))
        known_t.append(seen(known.as_dict()["target_seen_camera_s"]))
        print(f"  layout {seed:3d}: the plan sees the target at {plan_t[-1]:7.1f} s, "
              f"knowing it {known_t[-1]:7.1f} s", flush=True)
    # (the experiment's median: an observed time, a target never seen last)
    med = {k: median_iqr(np.array(v))[0] for k, v in (("plan", plan_t), ("known", known_t))}
    # (the flown median over every layout of the CSV, a miss last, whatever --runs is)
    par = [r["time_to_detect_s"] if r["found"] else np.inf
           for r in read_search_rows(args.csv) if r["method"] == "parallel"]
    par_med = median_iqr(np.array(par))[0] if par else float("nan")
    bar = 0.9 * par_med
    within = {k: int(np.sum(np.array(v) <= bar))
              for k, v in (("plan", plan_t), ("known", known_t))}
    print(f"plans at the 30 s map, {args.runs} layouts, the measured camera footprint:")
    print(f"  radar ranking:      median {med['plan']:6.1f} s, "
          f"{within['plan']} within {bar:.1f} s (0.9 x parallel lines' {par_med:.1f} s), "
          f"ratio {med['plan'] / par_med:.2f}")
    print(f"  knowing the target: median {med['known']:6.1f} s, "
          f"{within['known']} within, ratio {med['known'] / par_med:.2f}")
    print(json.dumps({"calibration": rows, "target_first_pct": round(first_pct, 1),
                      "plan_median_s": med["plan"], "known_target_median_s": med["known"],
                      "plan_within": within["plan"], "known_target_within": within["known"],
                      "parallel_median_s": par_med,
                      "plan_ratio_to_parallel": round(med["plan"] / par_med, 3),
                      "known_target_ratio_to_parallel": round(med["known"] / par_med, 3),
                      "defer_sweep": sweep}))


if __name__ == "__main__":
    main()
