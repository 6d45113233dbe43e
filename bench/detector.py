"""CPU latency of the vessel detector, PyTorch and ONNX Runtime side by side: batch 1, one
thread (the companion's default), on the companion's 640x360 frames rendered by the SITL.

Both backends come from ``companion.detector_runtime.open_detector`` (the shipped
``detector.pt`` and ``detector.onnx``) and run the same frames in turn, frame by frame, so
a load change on a shared machine falls on both alike; each time is the whole ``detect``
(padding, the network, decoding). Prints per backend the median and p90 latency, frames per
second and the share of one such CPU that 3 fixed-wings at 2 Hz (6 frames a second) use, and
the ratio of the medians (PyTorch / ONNX Runtime: above 1, ONNX Runtime is faster). The last
line is one JSON object.

    .venv/bin/python bench/detector.py [--frames 60] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from companion.detector_runtime import open_detector
from sitl.vision.dataset import frame
from sitl.vision.renderer import shipped_styles

RATE_HZ = 2.0
AIRCRAFT = 3
BACKENDS = ("torch", "onnxruntime")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    dets = {b: open_detector(backend=b, threads=args.threads) for b in BACKENDS}
    styles = shipped_styles()
    imgs = [frame(i, 2024, styles)[1].image for i in range(min(args.frames, 20))]
    for det in dets.values():
        for im in imgs[:3]:  # warm-up
            det.detect(im)
    times: dict[str, list[float]] = {b: [] for b in BACKENDS}
    for k in range(args.frames):
        for b, det in dets.items():
            t = time.perf_counter()
            det.detect(imgs[k % len(imgs)])
            times[b].append(time.perf_counter() - t)
    h, w = imgs[0].shape[:2]
    out: dict = {"frames": args.frames, "threads": args.threads, "size": [w, h]}
    print(f"detector latency (batch 1, {args.threads} thread(s), {w}x{h}, "
          f"{args.frames} frames each, interleaved):")
    for b in BACKENDS:
        ms = np.array(times[b]) * 1000
        med, p90 = float(np.median(ms)), float(np.percentile(ms, 90))
        fps = 1000.0 / float(ms.mean())
        share = AIRCRAFT * RATE_HZ / fps
        print(f"  {b:<12} median {med:6.1f} ms, p90 {p90:6.1f} ms, {fps:5.1f} frames/s; "
              f"{AIRCRAFT} aircraft x {RATE_HZ:g} Hz use {100 * share:4.1f} % of one such CPU")
        out[b] = {"latency_ms_median": round(med, 2), "latency_ms_p90": round(p90, 2),
                  "fps": round(fps, 2), "budget_share_3x2hz": round(share, 4)}
    ratio = out["torch"]["latency_ms_median"] / out["onnxruntime"]["latency_ms_median"]
    out["median_ratio_torch_over_onnxruntime"] = round(ratio, 3)
    print(f"  PyTorch / ONNX Runtime median latency: {ratio:.2f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
