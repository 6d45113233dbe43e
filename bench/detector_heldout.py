"""The detector's target call in light it never trained on: each held-out style
(``sitl/vision/styles/heldout/``: dusk, tropical), then the shipped training styles.

Per set (``sitl.vision.heldout_eval.evaluation_sets``: 300 frames of each held-out style, seed
8191, the same views under each light; 2000 frames of the shipped styles, seed 12345, those
``albatross detector eval`` records; no seed of the training data) it renders the frames, runs
the detector (PyTorch, decoded at score 0.01, operated at 0.3) and prints the target E's recall
and precision against the bounds it must reach, its recall at precision >= 0.98, mAP@0.5,
which types are called E and what share of each type's boxes that is, and the whole confusion
matrix per type (rows predicted, columns true, bg = background). The last line is one JSON
object. About 6 minutes on a busy 2-core CPU (rendering dominates; ``--cache DIR`` keeps the
frames for the next weights).

    .venv/bin/python bench/detector_heldout.py [--weights W] [--n 300] [--shipped-n 2000]
        [--seed 8191] [--shipped-seed 12345] [--threads 1] [--cache DIR] [--png-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

from albatross.config import seed_arg
from albatross.jsonsafe import json_safe
from companion.detector import Detector
from companion.detector_config import CLASS_NAMES, WEIGHTS_FILE
from sitl.vision.dataset import cached_frames
from sitl.vision.heldout_eval import (
    ACCEPT,
    HELDOUT_FRAMES,
    HELDOUT_SEED,
    SHIPPED_FRAMES,
    SHIPPED_SEED,
    evaluation_sets,
    target_figures,
)
from sitl.vision.training import evaluate, plot_confusion

CONF = 0.3
TARGET = "E"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None,
                    help=f"weights (default: shipped, {WEIGHTS_FILE})")
    ap.add_argument("--n", type=int, default=HELDOUT_FRAMES, help="frames per held-out style")
    ap.add_argument("--seed", type=seed_arg, default=HELDOUT_SEED, help="held-out sets' seed")
    ap.add_argument("--shipped-n", type=int, default=SHIPPED_FRAMES,
                    help="frames of the shipped styles (0: none)")
    ap.add_argument("--shipped-seed", type=seed_arg, default=SHIPPED_SEED)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: the faster on a busy machine)")
    ap.add_argument("--cache", type=Path, default=None, help="keep the rendered frames here")
    ap.add_argument("--png-dir", type=Path, default=None,
                    help="write each set's confusion matrix as a PNG here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    det = Detector(args.weights, score_thr=0.01)
    labels = [*CLASS_NAMES, "bg"]
    rows = []
    for s in evaluation_sets(args.n, args.seed, args.shipped_n, args.shipped_seed):
        t0 = time.monotonic()
        res = evaluate(det.detect, cached_frames(s.n, s.seed, s.styles, args.cache), CONF)
        fig = target_figures(res["confusion"], TARGET)
        per = res["per_class"][TARGET]
        need_r, need_p = ACCEPT[s.kind]
        holds = fig["recall"] >= need_r and fig["precision"] >= need_p
        print(f"== {s.name} ({s.kind}): {s.n} frames, seed {s.seed}, "
              f"{time.monotonic() - t0:.0f} s")
        print(f"  {TARGET} recall {fig['recall']:.3f} (>= {need_r}), precision "
              f"{fig['precision']:.3f} (>= {need_p}): {'holds' if holds else 'FALLS SHORT'}; "
              f"{fig['n_true']} {TARGET} boxes, {fig['n_called']} called {TARGET}; recall at "
              f"precision >= 0.98 {per['recall_at_p98']:.3f}; mAP@0.5 {res['map50']:.3f}")
        called = ", ".join(f"{c} {k}" for c, k in fig["called_target"].items()
                           if k and c != TARGET)
        shares = ", ".join(f"{c} {100 * v:.1f} %" for c, v in fig["false_target_share"].items()
                           if math.isfinite(v) and v > 0)
        print(f"  called {TARGET} but not: {called or 'none'}; share of each type called "
              f"{TARGET}: {shares or 'none'}")
        print("  per type (precision / recall): " + ", ".join(
            f"{c} {res['per_class'][c]['precision']:.2f}/{res['per_class'][c]['recall']:.2f}"
            for c in CLASS_NAMES))
        print("  confusion (rows predicted, columns true):")
        print("        " + "".join(f"{x:>6}" for x in labels))
        for i, row in enumerate(res["confusion"]):
            print(f"  {labels[i]:>6}" + "".join(f"{v:>6}" for v in row))
        if args.png_dir:
            args.png_dir.mkdir(parents=True, exist_ok=True)
            plot_confusion(res["confusion"], args.png_dir / f"confusion_{s.name.replace(' ', '_')}"
                           ".png", f"{s.n} frames, seed {s.seed}, {s.name}")
        rows.append({"set": s.name, "kind": s.kind, "frames": s.n, "seed": s.seed,
                     "styles": [x.name for x in s.styles], "e_recall": fig["recall"],
                     "e_precision": fig["precision"], "e_recall_at_p98": per["recall_at_p98"],
                     "map50": res["map50"], "n_e": fig["n_true"],
                     "called_e": fig["called_target"],
                     "false_e_share": fig["false_target_share"],
                     "confusion": res["confusion"], "accept": [need_r, need_p],
                     "holds": holds})
    print(f"{'set':<16}{'frames':>7}{'E recall':>10}{'E prec.':>9}{'R@P98':>7}{'mAP':>7}  holds")
    for r in rows:
        print(f"{r['set']:<16}{r['frames']:>7}{r['e_recall']:>10.3f}{r['e_precision']:>9.3f}"
              f"{r['e_recall_at_p98']:>7.3f}{r['map50']:>7.3f}  {'yes' if r['holds'] else 'no'}")
    print(json.dumps(json_safe({"weights": str(args.weights or WEIGHTS_FILE), "conf": CONF,
                              "sets": rows})))


if __name__ == "__main__":
    main()
