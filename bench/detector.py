"""CPU latency of the vessel detector: batch 1, 2 threads, on rendered 640x360 frames.

Prints per-frame latency (median, p90), frames per second, and the share of the in-flight
budget it uses: 3 fixed-wings each running the detector at 2 Hz on one companion CPU (6 frames
per second in all). The last line is one JSON object.

    .venv/bin/python bench/detector.py [--frames 60]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from companion.detector import Detector
from sitl.vision.dataset import frame
from sitl.vision.renderer import shipped_styles

RATE_HZ = 2.0
AIRCRAFT = 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    det = Detector()
    styles = shipped_styles()
    imgs = [frame(i, 2024, styles)[1].image for i in range(min(args.frames, 20))]
    for im in imgs[:3]:  # warm-up
        det.detect(im)
    times = []
    for k in range(args.frames):
        t = time.perf_counter()
        det.detect(imgs[k % len(imgs)])
        times.append(time.perf_counter() - t)
    ms = np.array(times) * 1000
    med = float(np.median(ms))
    fps = 1000.0 / float(ms.mean())
    share = AIRCRAFT * RATE_HZ / fps
    print(f"detector latency (batch 1, {args.threads} threads, {imgs[0].shape[1]}x"
          f"{imgs[0].shape[0]}): median {med:.1f} ms, p90 {np.percentile(ms, 90):.1f} ms, "
          f"{fps:.1f} frames/s; {AIRCRAFT} aircraft x {RATE_HZ:g} Hz uses {100 * share:.1f} % "
          f"of one such CPU")
    print(json.dumps({"latency_ms_median": round(med, 2),
                      "latency_ms_p90": round(float(np.percentile(ms, 90)), 2),
                      "fps": round(fps, 2), "threads": args.threads,
                      "budget_share_3x2hz": round(share, 4), "frames": args.frames}))


if __name__ == "__main__":
    main()
