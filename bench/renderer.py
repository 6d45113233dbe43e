"""CPU cost of rendering a nose-camera frame, next to the detector's on the same frames.

Renders N seeded search views (:func:`sitl.vision.dataset.sample_view`: 60-150 m, banked up to 30°,
0-4 vessels, every shipped style) at the mission resolution (640x360), and runs the shipped
detector on each rendered frame. Both are timed per frame, best of ``--repeat`` runs so that other
load on the machine counts as little as possible, and summed over the frames; the detector runs
with ``--threads`` torch threads and OpenCV with as many. The render/detect ratio is what a
simulated mission pays for its synthetic camera per frame the detector looks at (a ratio machine
load affects less than the milliseconds do). The last line is one JSON object.

    .venv/bin/python bench/renderer.py [--frames 30] [--repeat 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np
import torch

from companion.detector import Detector
from sitl.vision.dataset import render_view, sample_view
from sitl.vision.renderer import RENDER_CAMERA, shipped_styles

SEED = 2024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    det = Detector()
    styles = shipped_styles()
    views = [sample_view(np.random.default_rng([SEED, i]), styles) for i in range(args.frames)]
    render_s = np.full(args.frames, np.inf)
    detect_s = np.full(args.frames, np.inf)
    images = [render_view(views[0], np.random.default_rng(0)).image]  # warm-up (caches)
    det.detect(images[0])
    for _ in range(args.repeat):
        for i, view in enumerate(views):
            t = time.perf_counter()
            res = render_view(view, np.random.default_rng([SEED, i, 1]))
            render_s[i] = min(render_s[i], time.perf_counter() - t)
            t = time.perf_counter()
            det.detect(res.image)
            detect_s[i] = min(detect_s[i], time.perf_counter() - t)
    render_ms = 1000.0 * float(render_s.mean())
    detect_ms = 1000.0 * float(detect_s.mean())
    ratio = render_ms / detect_ms
    print(f"{args.frames} frames {RENDER_CAMERA.width}x{RENDER_CAMERA.height}, best of "
          f"{args.repeat}, {args.threads} thread(s): render {render_ms:.1f} ms/frame "
          f"({1000.0 / render_ms:.1f} frames/s), detect {detect_ms:.1f} ms/frame "
          f"({1000.0 / detect_ms:.1f} frames/s); render/detect = {ratio:.2f}")
    print(json.dumps({"render_ms": round(render_ms, 2), "detect_ms": round(detect_ms, 2),
                      "render_to_detect_ratio": round(ratio, 3),
                      "render_fps": round(1000.0 / render_ms, 2),
                      "detect_fps": round(1000.0 / detect_ms, 2),
                      "frames": args.frames, "repeat": args.repeat, "threads": args.threads}))


if __name__ == "__main__":
    main()
