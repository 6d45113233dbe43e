"""`albatross detector train|eval|footprint|export`: reproduce, evaluate, characterise and
export the detector.

Ground tools, not the flight path: training, evaluation and the footprint live in
``sitl/vision`` (:mod:`sitl.vision.training`), beside the renderer whose frames they use; the
flight package ``companion/`` holds only inference (:mod:`companion.detector`,
:mod:`companion.detector_runtime`) and the ONNX export (:mod:`companion.detector_export`, so a
deploy machine without the simulator can run it) and imports nothing of them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

from albatross.config import seed_arg
from albatross.jsonsafe import json_safe
from companion.detector_config import CLASS_NAMES, FOOTPRINT_FILE, ONNX_FILE, WEIGHTS_FILE
from sitl.vision.dataset import cached_frames, fill_frame_cache, write_yolo_dataset
from sitl.vision.renderer import load_style, shipped_styles
from sitl.vision.scene_random import SCENE_RANGES_FILE, load_scene_ranges
from sitl.vision.train_config import TrainConfig

# PyTorch (the detector, and the training and evaluation module, which import it) loads
# inside the commands: `albatross --help` imports this module and must stay quick.

__all__ = ["register", "run"]

DEFAULT_CONF = 0.3
#: Where training frames' scenes come from (``--scenes``; sitl.vision.dataset.Scenes).
SCENES = ("styles", "random")
_DEF = TrainConfig()
#: Second training stage: a warm restart of the cosine schedule from the first stage's weights
#: (the shipped weights: 15 000 + 2700 iterations, 48.8 + 9.4 min on an idle 2-core CPU).
FINETUNE_ITERS = 2700
FINETUNE_LR = 1e-3
#: What the second stage adds to the first's recipe (see TrainConfig).
FINETUNE_EXTRA = {"p_photometric": 0.5, "target_weight": 2.0, "p_target_crop": 0.5}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``detector`` subcommand with ``train``, ``eval``, ``footprint`` and ``export``."""
    p = subparsers.add_parser("detector", help="train, evaluate and characterise the vessel "
                              "detector")
    sub = p.add_subparsers(dest="detector_command", metavar="ACTION")
    sub.required = True

    t = sub.add_parser("train", help="reproduce the shipped weights (renders the data first)",
                       description="Render (or reuse) a YOLO dataset from the shipped training "
                       "styles, or from random scenes (--scenes random), and train the "
                       "detector from scratch on the CPU.")
    t.add_argument("--data", type=Path, default=None,
                   help="existing YOLO dataset (default: render one into runs/)")
    t.add_argument("--scenes", choices=SCENES, default="styles",
                   help="the rendered data's scenes: 'styles', each frame a perturbation of "
                   "one of the five shipped training styles (what the shipped weights learnt), "
                   "or 'random', each frame's scene drawn from the continuous ranges of "
                   "--scene-ranges, which leave out the held-out styles (default styles)")
    t.add_argument("--scene-ranges", type=Path, default=SCENE_RANGES_FILE,
                   help=f"ranges of --scenes random (default {SCENE_RANGES_FILE.name} in "
                   "sitl/vision)")
    t.add_argument("--n", type=int, default=8000, help="frames to render (default 8000)")
    t.add_argument("--data-seed", type=seed_arg, default=1, help="dataset seed (default 1)")
    t.add_argument("--iters", type=int, default=_DEF.iters,
                   help=f"training iterations (default {_DEF.iters})")
    t.add_argument("--stop-after", type=int, default=_DEF.stop_after or 0,
                   help="stop after this many iterations of the schedule (default 0: run it "
                   "all, as the shipped weights)")
    t.add_argument("--batch", type=int, default=_DEF.batch, help="crops per iteration")
    t.add_argument("--finetune-iters", type=int, default=FINETUNE_ITERS,
                   help="iterations of the second stage (warm restart from the first stage's "
                   f"averaged weights at lr {FINETUNE_LR:g}, with the strong photometric "
                   f"augmentation and the target emphasis; 0 = none; default {FINETUNE_ITERS})")
    t.add_argument("--hue-shift", type=float, default=0.0, metavar="DEG",
                   help="the second stage also rotates half its crops' hue by up to ±DEG "
                   "degrees (saturation scaled by 0.75-1.3 with it): colours past the scene "
                   "ranges (default 0: none, as the shipped weights)")
    t.add_argument("--init", type=Path, default=None,
                   help="run only the second stage, starting from these weights")
    t.add_argument("--seed", type=seed_arg, default=0, help="training seed (default 0)")
    t.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    t.add_argument("--out", type=Path, default=WEIGHTS_FILE,
                   help=f"weights file (default {WEIGHTS_FILE})")
    t.add_argument("--log", type=Path, default=None, help="also append the loss log here")
    t.add_argument("--json", action="store_true", help="end with one JSON summary line")

    e = sub.add_parser("eval", help="evaluate on a freshly rendered, seeded test set",
                       description="Render N seeded test frames, run the detector and print "
                       "per-class precision/recall, the 8x8 confusion matrix (7 types + "
                       "background) and mAP@0.5; write the confusion matrix as a PNG.")
    e.add_argument("--n", type=int, default=2000, help="test frames (default 2000)")
    e.add_argument("--seed", type=seed_arg, default=12345, help="test-set seed (default 12345)")
    e.add_argument("--style", type=Path, nargs="+", default=None,
                   help="style TOML file(s) (default: the shipped training styles)")
    e.add_argument("--weights", type=Path, default=None, help="weights (default: shipped)")
    e.add_argument("--conf", type=float, default=DEFAULT_CONF,
                   help=f"operating score for P/R and confusion (default {DEFAULT_CONF})")
    e.add_argument("--png", type=Path, default=Path("runs/detector_confusion.png"),
                   help="confusion-matrix PNG (default runs/detector_confusion.png)")
    e.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    e.add_argument("--cache", type=Path, default=None,
                   help="keep the rendered test frames here (lossless, keyed by the renderer's "
                   "code, the styles and the seed) and reuse them")
    e.add_argument("--workers", type=int, default=1,
                   help="with --cache: render the frames missing from it first, in this many "
                   "processes (default 1: each frame rendered as it is evaluated)")
    e.add_argument("--json", action="store_true", help="end with one JSON line of the metrics")

    f = sub.add_parser("footprint", help="measure P(detect target) vs ground position",
                       description="Render the target at a grid of ground positions relative "
                       "to an aircraft in level flight, estimate the single-frame probability "
                       "of detection per cell, save the map as a PNG and the effective "
                       "footprint (largest track-centred rectangle with P >= --p-min) as TOML.")
    f.add_argument("--height", type=float, default=100.0, help="flight height [m] (100)")
    f.add_argument("--k", type=int, default=4, help="renders per grid cell (default 4)")
    f.add_argument("--step", type=float, default=50.0, help="grid step [m] (default 50)")
    f.add_argument("--p-min", type=float, default=0.9, help="P(detect) inside the footprint")
    f.add_argument("--seed", type=seed_arg, default=777, help="seed (default 777)")
    f.add_argument("--weights", type=Path, default=None, help="weights (default: shipped)")
    f.add_argument("--conf", type=float, default=DEFAULT_CONF, help="operating score")
    f.add_argument("--png", type=Path, default=Path("runs/detector_footprint.png"),
                   help="map PNG (default runs/detector_footprint.png)")
    f.add_argument("--out", type=Path, default=FOOTPRINT_FILE,
                   help=f"footprint TOML (default {FOOTPRINT_FILE})")
    f.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    f.add_argument("--json", action="store_true", help="end with one JSON line")

    x = sub.add_parser("export", help="write the detector as ONNX (for ONNX Runtime)",
                       description="Export the network with its weights to ONNX (opset 17, "
                       "dynamic batch, height and width; the heatmap through its sigmoid), "
                       "what `albatross companion` runs with ONNX Runtime. The same weights "
                       "and PyTorch give the same file: the shipped detector.onnx is this "
                       "command's output for the shipped detector.pt. Needs PyTorch and onnx.")
    x.add_argument("--out", type=Path, default=ONNX_FILE,
                   help=f"ONNX file (default {ONNX_FILE})")
    x.add_argument("--weights", type=Path, default=None,
                   help=f"PyTorch state dict (default: shipped, {WEIGHTS_FILE})")
    p.set_defaults(func=run)


def _progress(quiet: bool) -> Progress:
    return Progress("[progress.description]{task.description}", BarColumn(),
                    MofNCompleteColumn(), TimeRemainingColumn(), transient=quiet)


def run(args: argparse.Namespace) -> int:
    """Dispatch to train / eval / footprint / export."""
    return {"train": _train, "eval": _eval, "footprint": _footprint,
            "export": _export}[args.detector_command](args)


def _export(args: argparse.Namespace) -> int:
    import hashlib

    from companion.detector_export import export_onnx

    out = export_onnx(args.out, args.weights)
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    print(f"wrote {out} ({out.stat().st_size / 2 ** 20:.1f} MiB, sha256 {digest[:16]}) from "
          f"{args.weights or WEIGHTS_FILE}")
    return 0


def _train(args: argparse.Namespace) -> int:
    from sitl.vision.training import train

    if not 0.0 <= args.hue_shift <= 180.0:
        raise SystemExit(f"--hue-shift: {args.hue_shift:g} degrees; give 0 to 180")
    data = args.data
    if data is None:
        scenes = (load_scene_ranges(args.scene_ranges) if args.scenes == "random"
                  else shipped_styles())
        # random scenes from other ranges are other data: the folder says which
        tag = "" if args.scenes == "styles" else f"random_{_ranges_digest(args.scene_ranges)}_"
        data = Path("runs") / f"detector_data_{tag}n{args.n}_s{args.data_seed}"
        if not (data / "data.yaml").exists():
            with _progress(args.json) as prog:
                task = prog.add_task("rendering", total=args.n)
                write_yolo_dataset(data, args.n, scenes, args.data_seed, workers=2,
                                   progress=lambda k: prog.update(task, completed=k))
    cfg = TrainConfig(iters=args.iters, batch=args.batch, seed=args.seed, threads=args.threads,
                      stop_after=args.stop_after or None)
    cfg2 = TrainConfig(iters=args.finetune_iters, batch=args.batch, seed=args.seed + 1,
                       stop_after=None,
                       threads=args.threads, lr=FINETUNE_LR, warmup=50,
                       hue_shift_deg=args.hue_shift, **FINETUNE_EXTRA)
    logf = open(args.log, "a") if args.log else None  # noqa: SIM115 - closed below

    def log(line: str) -> None:
        if logf:
            logf.write(line + "\n")
            logf.flush()

    stages = [] if args.init else [(cfg, None)]
    if args.finetune_iters > 0:
        stages.append((cfg2, args.init or args.out))
    res: dict = {}
    Path("runs").mkdir(exist_ok=True)
    with _progress(args.json) as prog:
        for k, (c, init) in enumerate(stages, 1):
            task = prog.add_task(f"training stage {k}", total=c.stop_after or c.iters)
            r = train(data, args.out, c, log=log,
                      progress=lambda i, task=task: prog.update(task, completed=i),
                      checkpoint=Path("runs") / "detector_train.ckpt", init=init)
            res = {**r, "loss_first": res.get("loss_first", r["loss_first"]),
                   "train_s": res.get("train_s", 0.0) + r["train_s"]}
    if logf:
        logf.close()
    cfg = TrainConfig(iters=sum(c.stop_after or c.iters for c, _ in stages))
    res = {"weights": str(args.out), "data": str(data),
           "scenes": args.scenes if args.data is None else None, **res}
    print(json.dumps(res) if args.json else
          f"trained {cfg.iters} iterations in {res['train_s'] / 60:.1f} min on "
          f"{res['images']} images: loss {res['loss_first']:.3f} -> {res['loss_last']:.3f}; "
          f"weights in {args.out}")
    return 0


def _ranges_digest(path: Path) -> str:
    import hashlib

    import msgspec

    return hashlib.sha256(msgspec.json.encode(load_scene_ranges(path))).hexdigest()[:8]


def _eval(args: argparse.Namespace) -> int:
    import torch

    from companion.detector import Detector
    from sitl.vision.training import evaluate, plot_confusion

    torch.set_num_threads(args.threads)
    styles = [load_style(s) for s in args.style] if args.style else shipped_styles()
    if args.workers < 1:
        raise SystemExit(f"--workers: {args.workers}; at least 1")
    if args.workers > 1 and args.cache is None:
        raise SystemExit("--workers renders into the frame cache: give --cache DIR too")
    if args.workers > 1:
        fill_frame_cache(args.n, args.seed, styles, args.cache, args.workers)
    det = Detector(args.weights, score_thr=0.01)
    with _progress(args.json) as prog:
        task = prog.add_task("evaluating", total=args.n)
        res = evaluate(det.detect, cached_frames(args.n, args.seed, styles, args.cache),
                       args.conf, progress=lambda k: prog.update(task, completed=k))
    args.png.parent.mkdir(parents=True, exist_ok=True)
    plot_confusion(res["confusion"], args.png,
                   f"{args.n} frames, seed {args.seed}, {', '.join(s.name for s in styles)}")
    out = sys.stdout
    print(f"styles: {', '.join(s.name for s in styles)}; frames {args.n}; seed {args.seed}; "
          f"operating score {args.conf}", file=out)
    print(f"{'type':<5}{'n_gt':>7}{'precision':>11}{'recall':>9}{'AP@0.5':>9}"
          f"{'recall at precision >= 0.98 (score)':>38}", file=out)
    for c in CLASS_NAMES:
        r = res["per_class"][c]
        print(f"{c:<5}{r['n_gt']:>7}{r['precision']:>11.3f}{r['recall']:>9.3f}"
              f"{r['ap50']:>9.3f}{r['recall_at_p98']:>30.3f} ({r['score_at_p98']:.2f})",
              file=out)
    print("confusion (rows predicted, columns true; bg = background):", file=out)
    labels = list(CLASS_NAMES) + ["bg"]
    print("      " + "".join(f"{x:>6}" for x in labels), file=out)
    for i, row in enumerate(res["confusion"]):
        print(f"{labels[i]:>6}" + "".join(f"{v:>6}" for v in row), file=out)
    print(f"mAP@0.5 {res['map50']:.4f}; latency {res['latency_ms']:.1f} ms/frame; "
          f"confusion PNG {args.png}", file=out)
    if args.json:
        summary = {
            "map50": res["map50"],
            "precision": {c: res["per_class"][c]["precision"] for c in CLASS_NAMES},
            "recall": {c: res["per_class"][c]["recall"] for c in CLASS_NAMES},
            "ap50": {c: res["per_class"][c]["ap50"] for c in CLASS_NAMES},
            "n_gt": {c: res["per_class"][c]["n_gt"] for c in CLASS_NAMES},
            "recall_at_p98": {c: res["per_class"][c]["recall_at_p98"] for c in CLASS_NAMES},
            "score_at_p98": {c: res["per_class"][c]["score_at_p98"] for c in CLASS_NAMES},
            "confusion": res["confusion"], "latency_ms": res["latency_ms"],
            "frames": args.n, "seed": args.seed, "conf": args.conf,
            "styles": [s.name for s in styles], "png": str(args.png),
        }
        print(json.dumps(json_safe(summary)))
    return 0


def _footprint(args: argparse.Namespace) -> int:
    import torch

    from companion.detector import Detector
    from sitl.vision.training import (
        effective_footprint,
        measure_pd,
        plot_footprint,
        write_footprint,
    )

    torch.set_num_threads(args.threads)
    det = Detector(args.weights, score_thr=args.conf)
    xs = np.arange(-250.0, 250.0 + 1e-6, args.step)
    ys = np.arange(50.0, 650.0 + 1e-6, args.step)
    with _progress(args.json) as prog:
        task = prog.add_task("rendering grid", total=len(xs) * len(ys) * args.k)
        pd = measure_pd(det.detect, xs, ys, args.height, args.k, args.seed,
                        progress=lambda k: prog.update(task, completed=k))
    fp = effective_footprint(xs, ys, pd, args.p_min, args.height)
    args.png.parent.mkdir(parents=True, exist_ok=True)
    plot_footprint(xs, ys, pd, fp, args.png)
    write_footprint(fp, args.out)
    msg = (f"effective footprint at {args.height:.0f} m: {fp.width_m:.0f} m wide x "
           f"{fp.length_m:.0f} m long, from {fp.near_m:.0f} m ahead (P >= {args.p_min}); "
           f"map {args.png}; written to {args.out}")
    print(msg)
    if args.json:
        print(json.dumps(json_safe({"width_m": fp.width_m, "length_m": fp.length_m,
                                  "near_m": fp.near_m,
                          "p_min": fp.p_min, "height_m": fp.height_m, "png": str(args.png),
                          "mean_pd_inside": fp.mean_pd_inside,
                          "out": str(args.out)})))
    return 0 if math.isfinite(fp.width_m) else 1
