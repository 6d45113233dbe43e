"""Where the detector's calls can be trusted in flight: target calls of other vessels, and the
target's recall, by the bank of the aircraft and the slant range of the vessel.

Peer: the detector inside the views it was trained on (banked at most 30°, vessels within
420 m slant: ``sitl.vision.dataset.sample_view``), measured in the same run on the same kind of
frames. Each frame is rendered with one vessel in view, from 100 m height with a random
heading, a bank drawn from ±{0, 15, 30, 40, 45, 50, 55}°, a pitch of -3..5° and a random
shipped style; the vessel sits at a random pixel whose sea point is 110-450 m away. Half the
frames show the tug F (the type most often called the target), a quarter the target E, a
quarter A, B, C, D or G. The detector (shipped weights, one thread, score 0.3) calls the
vessel by its best box overlapping the rendered annotation (IoU > 0.2).

The flight envelope (``companion.detector_config.MAX_RANGE_M`` and ``MAX_ROLL_DEG``) is
chosen from these figures: a false call of the target is only a risk when it repeats over
successive frames, and it does where the rate is high. Prints the rates per bank band and
range band, the tug's rate over the trained band's, and a JSON line with
``tug_called_target``, ``other_called_target`` and ``target_recall`` per band (null where a
band got no frame).

    .venv/bin/python bench/detector_envelope.py [--frames N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.camera_model import pixel_to_ground  # noqa: E402
from companion.detector_config import MAX_RANGE_M, MAX_ROLL_DEG  # noqa: E402

ROLLS_DEG = (0, 15, 30, 40, 45, 50, 55)
OTHERS = ("A", "B", "C", "D", "G")
TRAINED_ROLL_DEG = 30.0


def _letter(i: int, rng: np.random.Generator) -> str:
    k = i % 4
    return "F" if k < 2 else "E" if k == 2 else OTHERS[int(rng.integers(len(OTHERS)))]


def measure(frames: int, seed: int) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from companion.detector import Detector, box_iou
    from sitl.vision.renderer import RENDER_CAMERA, render_frame, shipped_styles
    from sitl.world.vessels import Vessel, sample_appearance

    cam = RENDER_CAMERA
    det = Detector(threads=1)
    styles = shipped_styles()
    rng = np.random.default_rng(seed)
    pos = np.array([0.0, 0.0, 100.0])
    rows: list[dict] = []
    t0 = time.perf_counter()
    for i in range(frames):
        letter = _letter(i, rng)
        roll_deg = float(rng.choice(ROLLS_DEG))  # kept as drawn: the bands compare it exactly
        roll = math.radians(roll_deg * float(rng.choice([-1, 1])))
        pitch = math.radians(rng.uniform(-3.0, 5.0))
        yaw = rng.uniform(0.0, 2 * math.pi)
        for _ in range(100):
            u, v = rng.uniform(40, cam.width - 40), rng.uniform(30, cam.height - 30)
            g = pixel_to_ground(u, v, pos, roll, pitch, yaw, camera=cam)
            if np.isfinite(g).all() and 110.0 <= float(np.linalg.norm(g - pos)) <= 450.0:
                break
        else:
            continue
        vessel = Vessel(letter, float(g[0]), float(g[1]), rng.uniform(0, 2 * math.pi), 0.0,
                        sample_appearance(letter, rng))
        r = render_frame(pos, roll, pitch, yaw, [vessel],
                         styles[int(rng.integers(len(styles)))], rng, cam,
                         time_s=rng.uniform(0, 100))
        if not r.annotations:
            continue
        a = r.annotations[0]
        boxes = det.detect(r.image, 0.3)
        call = None
        if boxes:
            iou = box_iou(np.array([[b.x0, b.y0, b.x1, b.y1] for b in boxes]),
                       np.array([[a.x0, a.y0, a.x1, a.y1]]))[:, 0]
            on_it = [b for b, o in zip(boxes, iou, strict=True) if o > 0.2]
            if on_it:
                call = max(on_it, key=lambda b: b.score).letter
        rows.append({"letter": letter, "roll_deg": roll_deg,
                     "range_m": float(np.linalg.norm(g - pos)), "call": call})
        if (i + 1) % 250 == 0:
            el = time.perf_counter() - t0
            print(f"  {i + 1}/{frames} frames, {el:.0f} s, ~{el / (i + 1) * (frames - i - 1):.0f}"
                  " s left", flush=True)
    return rows


# (name, lower bound exclusive, upper bound inclusive) of |roll| [deg]
BANDS = (("trained (|roll| <= 30°)", -1.0, TRAINED_ROLL_DEG),
         (f"30° < |roll| <= {MAX_ROLL_DEG:.0f}°", TRAINED_ROLL_DEG, MAX_ROLL_DEG),
         (f"|roll| > {MAX_ROLL_DEG:.0f}°", MAX_ROLL_DEG, 90.0))


def summarize(rows: list[dict]) -> dict:
    out: dict = {}
    for name, lo, hi in BANDS:
        for near in (True, False):
            sel = [r for r in rows if lo < r["roll_deg"] <= hi
                   and (r["range_m"] <= MAX_RANGE_M) == near]
            tug = [r for r in sel if r["letter"] == "F"]
            other = [r for r in sel if r["letter"] in OTHERS]
            tgt = [r for r in sel if r["letter"] == "E"]

            def rate(rs: list[dict], call: str) -> float:
                return sum(r["call"] == call for r in rs) / len(rs) if rs else math.nan

            key = f"{name}, {'<=' if near else '>'} {MAX_RANGE_M:.0f} m"
            out[key] = {"n_tug": len(tug), "tug_called_target": rate(tug, "E"),
                        "n_other": len(other), "other_called_target": rate(other, "E"),
                        "n_target": len(tgt), "target_recall": rate(tgt, "E")}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames to render (default 3000)")
    ap.add_argument("--seed", type=int, default=2026)
    a = ap.parse_args()
    if a.frames < 100:
        ap.error("--frames must be at least 100")
    print(f"rendering and detecting {a.frames} frames (one vessel each)", flush=True)
    s = summarize(measure(a.frames, a.seed))
    ref = s[f"{BANDS[0][0]}, <= {MAX_RANGE_M:.0f} m"]
    # floored at one frame of the band (and 1 when it has no tug at all)
    ref_false = (max(ref["tug_called_target"], 1.0 / ref["n_tug"]) if ref["n_tug"] else 1.0)
    print(f"\n{'band':<36} {'tug -> E':>15} {'x trained':>9} {'A-D,G -> E':>15} "
          f"{'E recall':>15}")
    for k, v in s.items():
        print(f"{k:<36} {v['tug_called_target']:>6.1%} of {v['n_tug']:<5} "
              f"{v['tug_called_target'] / ref_false:>8.1f}x "
              f"{v['other_called_target']:>6.1%} of {v['n_other']:<5} "
              f"{v['target_recall']:>6.1%} of {v['n_target']:<5}")
    print(f"(x trained: the tug's rate over the trained band's within {MAX_RANGE_M:.0f} m, "
          "floored at one frame)")
    def val(x: float) -> float | None:
        return None if math.isnan(x) else x

    print(json.dumps({"max_roll_deg": MAX_ROLL_DEG, "max_range_m": MAX_RANGE_M,
                      **{key: {k: val(v[key]) for k, v in s.items()}
                         for key in ("tug_called_target", "other_called_target",
                                     "target_recall")},
                      "counts": {k: {c: v[c] for c in ("n_tug", "n_other", "n_target")}
                                 for k, v in s.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
