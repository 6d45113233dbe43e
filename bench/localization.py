"""Benchmark: SMACOF relative localization vs scikit-learn's MDS.

Same seeded 17-agent range sets for both: 4 Tier 1 anchors at the runway corners,
10 relays 300 m apart over the first half of the search zone (Tier 2, known to
3 m), 3 fixed-wings at random in that half (last known state 15 m off). Ranges
are slant ranges with 1 % noise, pairs beyond 1200 m missing and 10 % random
dropouts; the outlier case replaces 10 % of the measured ranges by gross errors
(+10 % to +100 %, as multipath makes them).

* ours: :class:`companion.localization.RelativeLocalizer` (weighted SMACOF, missing
  pairs weighted 0, robust reweighting, warm start from the references, the
  tiered references as prior terms, rigid alignment). Also shown: its
  ``mode="relative"`` (SMACOF of the ranges alone then the rigid fit, the paper's
  pipeline as printed) and the references alone (what is known without ranges).
* sklearn: ``MDS(metric_mds=True, metric="precomputed")`` (the 1.9 spelling of
  ``MDS(metric=True, dissimilarity="precomputed")``) with its default single
  random start. It has no weights, so the missing entries are filled as its users
  would: by the shortest path through measured pairs. A second row gives it our
  warm start instead (``init=``). Both are aligned by the same weighted rigid
  fit to the same references (sklearn's is allowed a reflection, its random start
  has no handedness).

Both get the same horizontal projection of the slant ranges. Times are the
median over range sets of the best of 3 wall times of one solve (perf_counter),
alignment (and for sklearn the completion) included.

Run: ``.venv/bin/python bench/localization.py [--trials N] [--seed S]``; the last
line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.localization import (  # noqa: E402
    Reference,
    RelativeLocalizer,
    complete_by_shortest_path,
    horizontal_ranges,
    rigid_align,
)

ANCHORS = [(-25.0, -25.0), (25.0, -25.0), (25.0, 25.0), (-25.0, 25.0)]
RELAYS = [(-100.0, 250.0), (-400.0, 250.0), (-700.0, 250.0), (-100.0, 550.0),
          (-400.0, 550.0), (-700.0, 550.0), (-100.0, 850.0), (-400.0, 850.0),
          (-700.0, 850.0), (-400.0, 1150.0)]
RELAY_STD, FW_STD = 3.0, 15.0


def scenario(rng: np.random.Generator, *, outliers: float, dropout: float = 0.1):
    """One range set: truth, slant D (NaN missing), altitudes, references."""
    n_a, n_r, n_f = len(ANCHORS), len(RELAYS), 3
    fw = np.column_stack([rng.uniform(-1000, 0, n_f), rng.uniform(100, 2100, n_f)])
    relays = np.asarray(RELAYS) + rng.normal(0, RELAY_STD, (n_r, 2))  # hover where they are
    truth = np.vstack([np.asarray(ANCHORS), relays, fw])
    z = np.concatenate([np.full(n_a, 10.0), np.full(n_r, 30.0), np.full(n_f, 100.0)])
    P = np.column_stack([truth, z])
    n = len(P)
    d = np.linalg.norm(P[:, None] - P[None], axis=-1)
    keep = (d <= 1200.0) & (rng.random((n, n)) >= dropout)
    noisy = d * (1.0 + 0.01 * rng.standard_normal((n, n)))
    bad = rng.random((n, n)) < outliers
    noisy = np.where(bad, d * (1.0 + rng.uniform(0.1, 1.0, (n, n))), noisy)
    iu = np.triu_indices(n, 1)
    D = np.full((n, n), np.nan)
    D[iu] = np.where(keep[iu], noisy[iu], np.nan)
    D.T[iu] = D[iu]
    np.fill_diagonal(D, 0.0)
    refs = {k: Reference(tuple(ANCHORS[k]), 0.01, 1) for k in range(n_a)}
    for k in range(n_r):
        refs[n_a + k] = Reference(tuple(RELAYS[k]), RELAY_STD, 2)
    for k in range(n_f):
        est = fw[k] + rng.normal(0, FW_STD, 2)
        refs[n_a + n_r + k] = Reference(tuple(est), FW_STD, 0)
    return truth, D, z, refs


def ours(D, z, refs, mode="anchored"):
    loc = RelativeLocalizer(mode=mode)
    res = loc.solve(list(range(len(D))), D, refs, z=z)
    return res.positions


def references_only(D, z, refs):
    return np.array([refs[k].xy for k in range(len(D))])


def _sk_mds(warm):
    from sklearn.manifold import MDS

    kw = dict(n_components=2, n_init=1, max_iter=300, random_state=0)
    try:
        return MDS(metric_mds=True, metric="precomputed", init="random", **kw)
    except TypeError:  # scikit-learn < 1.8 spelling
        return MDS(metric=True, dissimilarity="precomputed", **kw)


def sklearn_solve(D, z, refs, warm: bool):
    n = len(D)
    mask = np.isfinite(D) & (D > 0)
    Dh = np.where(mask, horizontal_ranges(np.nan_to_num(D), z), 0.0)
    Dh = np.where(mask, 0.5 * (Dh + Dh.T), 0.0)
    full = complete_by_shortest_path(Dh, mask)
    full = 0.5 * (full + full.T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mds = _sk_mds(warm)
        if warm:
            X0 = np.array([refs[k].xy for k in range(n)])
            X = mds.fit_transform(full, init=X0)
        else:
            X = mds.fit_transform(full)
    idx = sorted(refs)
    Y = np.array([refs[k].xy for k in idx])
    w = np.array([1.0 / refs[k].std ** 2 for k in idx])
    R, t = rigid_align(X[idx], Y, w, allow_reflection=not warm)
    return X @ R.T + t


def timed(fn, *a, repeat: int = 3):
    """Result and the best of ``repeat`` wall times (the machine may be shared)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*a)
        best = min(best, time.perf_counter() - t0)
    return out, best


def run(trials: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    cases = {"clean": [scenario(rng, outliers=0.0) for _ in range(trials)]}
    rng = np.random.default_rng(seed)  # same geometry, now with outliers
    cases["outliers"] = [scenario(rng, outliers=0.10) for _ in range(trials)]
    solvers = {
        "ours (weighted SMACOF)": lambda D, z, r: ours(D, z, r),
        "ours, relative+align only": lambda D, z, r: ours(D, z, r, "relative"),
        "references alone (no ranges)": references_only,
        "sklearn MDS, random init": lambda D, z, r: sklearn_solve(D, z, r, False),
        "sklearn MDS, our warm start": lambda D, z, r: sklearn_solve(D, z, r, True),
    }
    rows = {}
    for case, sets in cases.items():
        for name, fn in solvers.items():
            errs, times = [], []
            for truth, D, z, refs in sets:
                X, dt = timed(fn, D, z, refs)
                errs.append(np.linalg.norm(X[4:] - truth[4:], axis=1))  # relays + fixed-wings
                times.append(dt)
            e = np.concatenate(errs)
            fw = np.concatenate([x[-3:] for x in errs])
            rows[(case, name)] = dict(
                median_m=float(np.median(e)),
                p90_m=float(np.quantile(e, 0.9)),
                fw_median_m=float(np.median(fw)),
                time_ms=1e3 * float(np.median(times)),
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2023)
    args = ap.parse_args(argv)
    rows = run(args.trials, args.seed)
    print(f"{args.trials} seeded range sets per case, 17 agents; errors over relays+fixed-wings")
    hdr = (f"{'case':9} {'solver':30} {'median err m':>12} {'p90 m':>8} "
           f"{'FW med m':>9} {'ms/solve':>9}")
    print(hdr)
    print("-" * len(hdr))
    for (case, name), r in rows.items():
        print(f"{case:9} {name:30} {r['median_m']:12.2f} {r['p90_m']:8.2f} "
              f"{r['fw_median_m']:9.2f} {r['time_ms']:9.2f}")
    o = rows[("clean", "ours (weighted SMACOF)")]
    s = rows[("clean", "sklearn MDS, random init")]
    sw = rows[("clean", "sklearn MDS, our warm start")]
    oo = rows[("outliers", "ours (weighted SMACOF)")]
    so = rows[("outliers", "sklearn MDS, random init")]
    out = {
        "trials": args.trials,
        "seed": args.seed,
        "speedup_vs_sklearn": s["time_ms"] / o["time_ms"],
        "error_ratio_vs_sklearn": o["median_m"] / s["median_m"],
        "outlier_error_ratio": oo["median_m"] / o["median_m"],
        "speedup_vs_sklearn_warm": sw["time_ms"] / o["time_ms"],
        "error_ratio_vs_sklearn_warm": o["median_m"] / sw["median_m"],
        "outlier_error_ratio_vs_sklearn": oo["median_m"] / so["median_m"],
        "ours_median_m": o["median_m"],
        "ours_outliers_median_m": oo["median_m"],
        "sklearn_median_m": s["median_m"],
        "ours_ms": o["time_ms"],
        "sklearn_ms": s["time_ms"],
    }
    print()
    print(f"speedup vs sklearn {out['speedup_vs_sklearn']:.1f}x, error ratio "
          f"{out['error_ratio_vs_sklearn']:.3f}, outliers/clean {out['outlier_error_ratio']:.2f}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
