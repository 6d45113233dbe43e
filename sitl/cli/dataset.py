"""`albatross dataset`: render a YOLO-format synthetic vessel dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

from albatross.config import seed_arg
from sitl.vision.dataset import write_yolo_dataset
from sitl.vision.renderer import load_style, shipped_styles
from sitl.vision.scene_random import SCENE_RANGES_FILE, SceneRanges, load_scene_ranges

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``dataset`` subcommand."""
    p = subparsers.add_parser(
        "dataset",
        help="render a synthetic, exactly annotated YOLO dataset of camera views",
        description="Render N camera views of fixed-wings at 60-150 m over the sea with vessels "
        "A-G, and write them as a YOLO dataset (images/, labels/, data.yaml) split "
        "80/10/10 %% into train/val/test.",
    )
    p.add_argument("--n", type=int, default=10000, help="number of frames (default 10000)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--styles", nargs="+", type=Path, default=None,
                   help="scene style TOML files (default: the shipped training styles)")
    p.add_argument("--scenes", choices=("styles", "random"), default="styles",
                   help="'styles': each frame perturbs one of --styles; 'random': each "
                   "frame's scene is drawn from the continuous ranges of --scene-ranges "
                   "(default styles)")
    p.add_argument("--scene-ranges", type=Path, default=SCENE_RANGES_FILE,
                   help="ranges of --scenes random (default sitl/vision/scene_ranges.toml)")
    p.add_argument("--seed", type=seed_arg, default=0, help="dataset seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="rendering processes (default 1)")
    p.add_argument("--json", action="store_true", help="end with one JSON summary line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Render the dataset."""
    if args.n < 1:
        raise ValueError("--n must be at least 1")
    if args.scenes == "random":
        if args.styles:
            raise ValueError("--styles is for --scenes styles; random scenes come from "
                             "--scene-ranges")
        styles = load_scene_ranges(args.scene_ranges)
    else:
        styles = [load_style(s) for s in args.styles] if args.styles else shipped_styles()
    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeRemainingColumn(), transient=args.json) as prog:
        task = prog.add_task("rendering", total=args.n)
        root = write_yolo_dataset(args.out, args.n, styles, args.seed, args.workers,
                                  progress=lambda k: prog.update(task, completed=k))
    n_boxes = sum(len(p.read_text().splitlines()) for p in root.glob("labels/*/*.txt"))
    summary = {"out": str(root), "n": args.n, "boxes": n_boxes, "seed": args.seed,
               "scenes": args.scenes,
               "styles": [] if isinstance(styles, SceneRanges) else [s.name for s in styles]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {args.n} frames with {n_boxes} boxes to {root}")
    return 0
