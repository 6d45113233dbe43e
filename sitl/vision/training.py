"""Training and evaluation of the vessel detector (:mod:`companion.detector`).

Training (:func:`train`) reads a YOLO-format dataset (what ``albatross dataset`` writes), samples
random crops (mostly around a vessel, the rest anywhere, including vessel-free frames), flips and
re-exposes them, and minimises the CenterNet loss: penalty-reduced focal loss on the class
heatmaps (α = 2, β = 4) plus L1 on log box size and centre offset at the object centres. AdamW,
linear warm-up then cosine decay, an exponential moving average of the weights is what is saved.
All randomness comes from the seeds given; with one thread the run is repeatable.

Evaluation (:func:`match_frame`, :func:`summarise`) is pure: VOC all-point AP at IoU 0.5 per
class, precision/recall at an operating score, and the 8×8 confusion matrix (7 types plus
background) built as YOLOv5 does: each ground-truth box is matched to the best-overlapping
detection above the operating score (IoU ≥ 0.5, any class); unmatched ground truths count in
the background column (missed), unmatched detections in the background row (false alarms).
:func:`measure_pd` and :func:`effective_footprint` characterise the detector by ground position
(``albatross detector footprint``).

Ground tools, not flight code: this module renders frames and imports the simulator; inference
(the network, decoding, IoU) is :mod:`companion.detector`, which imports nothing of this.
"""

from __future__ import annotations

import json
import math
import textwrap
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import cv2
import msgspec
import numpy as np
import torch
import torch.nn.functional as F

from albatross.config import dump_toml
from companion.detector import CLASS_NAMES, STRIDE, Box, Footprint, VesselNet, box_iou
from sitl.vision.dataset import View, render_view
from sitl.vision.renderer import SceneStyle, perturb_style, shipped_styles
from sitl.vision.train_config import TrainConfig
from sitl.world.vessels import TYPE_LETTERS, VESSEL_TYPES, Vessel, sample_appearance

__all__ = [
    "TrainConfig",
    "load_yolo_split",
    "make_targets",
    "centernet_loss",
    "train",
    "FrameMatch",
    "match_frame",
    "average_precision",
    "summarise",
    "plot_confusion",
    "evaluate",
    "measure_pd",
    "effective_footprint",
    "write_footprint",
    "plot_footprint",
]

NC = len(CLASS_NAMES)


def load_yolo_split(root: str | Path, split: str) -> list[tuple[Path, np.ndarray]]:
    """Image paths and labels (n, 5: class, cx, cy, w, h normalised) of one split."""
    root = Path(root)
    out = []
    for img in sorted((root / "images" / split).glob("*.jpg")):
        lab = root / "labels" / split / (img.stem + ".txt")
        rows = [list(map(float, ln.split())) for ln in lab.read_text().splitlines() if ln.strip()]
        out.append((img, np.asarray(rows, np.float32).reshape(-1, 5)))
    return out


def make_targets(boxes: np.ndarray, classes: np.ndarray, h: int, w: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CenterNet targets for an input of h × w pixels.

    Parameters
    ----------
    boxes : (n, 4) array
        x0, y0, x1, y1 in input pixels.
    classes : (n,) int array

    Returns
    -------
    heat (7, h/8, w/8), size (2, ...) log w/h, offset (2, ...), mask (h/8, w/8) of centre cells.
    """
    gh, gw = h // STRIDE, w // STRIDE
    heat = np.zeros((NC, gh, gw), np.float32)
    size = np.zeros((2, gh, gw), np.float32)
    off = np.zeros((2, gh, gw), np.float32)
    mask = np.zeros((gh, gw), np.float32)
    ys, xs = np.mgrid[0:gh, 0:gw].astype(np.float32)
    # Larger boxes first so a small vessel's centre cell wins where two coincide.
    order = np.argsort(-(boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    for k in order:
        x0, y0, x1, y1 = boxes[k]
        bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        cx, cy = (x0 + x1) / 2 / STRIDE, (y0 + y1) / 2 / STRIDE
        ix, iy = int(cx), int(cy)
        if not (0 <= ix < gw and 0 <= iy < gh):
            continue
        sx, sy = max(0.5, bw / STRIDE / 6), max(0.5, bh / STRIDE / 6)
        g = np.exp(-((xs - ix) ** 2) / (2 * sx * sx) - ((ys - iy) ** 2) / (2 * sy * sy))
        c = int(classes[k])
        np.maximum(heat[c], g, out=heat[c])
        heat[c, iy, ix] = 1.0
        size[:, iy, ix] = (math.log(bw), math.log(bh))
        off[:, iy, ix] = (cx - ix, cy - iy)
        mask[iy, ix] = 1.0
    return heat, size, off, mask


def centernet_loss(out: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
                   heat: torch.Tensor, size: torch.Tensor, off: torch.Tensor,
                   mask: torch.Tensor, class_weight: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    """Focal heatmap loss + L1 size (log) + L1 offset, normalised by the number of objects.

    ``class_weight`` (7,) scales each class channel's focal terms (default: all 1)."""
    hm_logit, wh, of = out
    p = torch.sigmoid(hm_logit).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1.0).float()
    neg = 1.0 - pos
    pos_l = torch.log(p) * (1 - p) ** 2 * pos
    neg_l = torch.log(1 - p) * p ** 2 * (1 - heat) ** 4 * neg
    if class_weight is not None:
        w = class_weight.view(1, -1, 1, 1)
        pos_l, neg_l = pos_l * w, neg_l * w
    n = pos.sum().clamp(min=1.0)
    l_hm = -(pos_l.sum() + neg_l.sum()) / n
    m = mask.unsqueeze(1)
    nm = mask.sum().clamp(min=1.0)
    l_wh = (F.l1_loss(wh, size, reduction="none") * m).sum() / nm
    l_off = (F.l1_loss(of, off, reduction="none") * m).sum() / nm
    loss = l_hm + l_wh + l_off
    return loss, {"hm": l_hm.item(), "wh": l_wh.item(), "off": l_off.item()}


def _sample_crop(img: np.ndarray, lab: np.ndarray, cfg: TrainConfig, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    H, W = img.shape[:2]
    cw, ch = cfg.crop_w, cfg.crop_h
    boxes = np.column_stack([(lab[:, 1] - lab[:, 3] / 2) * W, (lab[:, 2] - lab[:, 4] / 2) * H,
                             (lab[:, 1] + lab[:, 3] / 2) * W, (lab[:, 2] + lab[:, 4] / 2) * H])
    if len(lab) and rng.random() < cfg.p_object_crop:
        k = int(rng.integers(len(lab)))
        if cfg.p_target_crop > 0 and rng.random() < cfg.p_target_crop:
            targets = np.flatnonzero(lab[:, 0] == cfg.target_class)
            if len(targets):
                k = int(targets[rng.integers(len(targets))])
        cx, cy = (boxes[k, 0] + boxes[k, 2]) / 2, (boxes[k, 1] + boxes[k, 3]) / 2
        x0 = int(np.clip(cx - rng.uniform(0.1, 0.9) * cw, 0, max(W - cw, 0)))
        y0 = int(np.clip(cy - rng.uniform(0.1, 0.9) * ch, 0, max(H - ch, 0)))
    else:
        x0 = int(rng.integers(0, max(W - cw, 0) + 1))
        y0 = int(rng.integers(0, max(H - ch, 0) + 1))
    crop = np.zeros((ch, cw, 3), np.uint8)
    sub = img[y0:y0 + ch, x0:x0 + cw]
    crop[:sub.shape[0], :sub.shape[1]] = sub
    b = boxes - [x0, y0, x0, y0]
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    bc = np.column_stack([np.clip(b[:, 0], 0, sub.shape[1]), np.clip(b[:, 1], 0, sub.shape[0]),
                          np.clip(b[:, 2], 0, sub.shape[1]), np.clip(b[:, 3], 0, sub.shape[0])])
    area_c = np.clip(bc[:, 2] - bc[:, 0], 0, None) * np.clip(bc[:, 3] - bc[:, 1], 0, None)
    keep = area_c >= 0.4 * np.maximum(area, 1e-6)
    cls = lab[keep, 0].astype(int)
    bc = bc[keep]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
        bc = np.column_stack([cw - bc[:, 2], bc[:, 1], cw - bc[:, 0], bc[:, 3]])
    gain = rng.uniform(0.85, 1.15)
    bias = rng.uniform(-12, 12)
    # a colour cast (per-channel gain): light of another colour than the styles' (dusk)
    cast = rng.uniform(0.92, 1.08, 3).astype(np.float32)
    crop = np.clip(crop.astype(np.float32) * (gain * cast) + bias, 0, 255)
    if cfg.p_photometric > 0 and rng.random() < cfg.p_photometric:
        crop = _photometric(crop, rng)
    if cfg.hue_shift_deg > 0 and rng.random() < 0.5:
        crop = _hue_shift(crop, rng.uniform(-cfg.hue_shift_deg, cfg.hue_shift_deg),
                          rng.uniform(0.75, 1.3))
    return crop, bc, cls


def _hue_shift(crop: np.ndarray, deg: float, sat: float) -> np.ndarray:
    """A float32 crop in [0, 255] with its hue rotated by ``deg`` degrees and its
    saturation scaled by ``sat`` (OpenCV's float HSV: hue in [0, 360), s and v in [0, 1])."""
    hsv = cv2.cvtColor(crop / np.float32(255.0), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + np.float32(deg)) % np.float32(360.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * np.float32(sat), 0.0, 1.0)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(out * np.float32(255.0), 0, 255, out=out)


def _photometric(crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Strong photometric change of a float32 crop in [0, 255]: gamma 0.75-1.35, gain
    0.6-1.2, per-channel cast ±15 %, contrast pulled towards the mean by up to 30 %, extra
    Gaussian noise up to σ 5. (A lookup table and OpenCV's noise, seeded from ``rng``: it
    runs on half the crops and must not slow training.)"""
    gamma = rng.uniform(0.75, 1.35)
    gain = 255.0 * rng.uniform(0.6, 1.2) * rng.uniform(0.85, 1.15, 3)
    a = rng.uniform(0.7, 1.0)
    sigma = rng.uniform(0.0, 5.0)
    lut = ((np.arange(256) / 255.0) ** gamma)[:, None] * gain[None, :]   # (256, 3)
    x = cv2.LUT(crop.astype(np.uint8), lut.astype(np.float32).reshape(256, 1, 3))
    mean = np.asarray(cv2.mean(x)[:3], np.float32)
    x *= np.float32(a)
    x += (1 - a) * mean
    noise = np.empty_like(x)
    cv2.setRNGSeed(int(rng.integers(2**31)))
    cv2.randn(noise, (0.0,) * 3, (sigma,) * 3)  # a Scalar per channel, not one
    x += noise
    return np.clip(x, 0, 255, out=x)


def train(
    data: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    log: Callable[[str], None] = print,
    progress: Callable[[int], None] | None = None,
    checkpoint: str | Path | None = None,
    init: str | Path | None = None,
) -> dict[str, float]:
    """Train a :class:`VesselNet` on the ``train`` split of a YOLO dataset.

    ``init`` starts from saved weights (a fine-tuning stage) instead of from scratch.

    Saves ``{"model": ema state dict, "config": ...}`` to ``out`` (and every 250 iterations to
    ``checkpoint`` when given). Returns the mean loss of the first and last 10 % of iterations.
    """
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    items = load_yolo_split(data, "train")
    if not items:
        raise ValueError(f"{data}: no training images under images/train")
    model = VesselNet()
    if init is not None:
        sd = torch.load(init, map_location="cpu", weights_only=True)
        model.load_state_dict(sd["model"] if "model" in sd else sd)
    ema = VesselNet()
    ema.load_state_dict(model.state_dict())
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    losses: list[float] = []
    t0 = time.monotonic()
    images: dict[int, np.ndarray] = {}
    class_weight = None
    if cfg.target_weight != 1.0:
        class_weight = torch.ones(NC)
        class_weight[cfg.target_class] = cfg.target_weight
    n_run = cfg.iters if cfg.stop_after is None else min(cfg.iters, cfg.stop_after)
    for it in range(n_run):
        lr = _learning_rate(it, cfg)
        for g in opt.param_groups:
            g["lr"] = lr
        x, targets = _sample_batch(items, images, cfg, rng)
        model.train()
        loss, parts = centernet_loss(model(x), *targets, class_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        _update_average(ema, model, min(cfg.ema, (1 + it) / (10 + it)))
        losses.append(loss.item())
        if progress:
            progress(it + 1)
        if (it + 1) % 50 == 0 or it == 0:
            log(json.dumps({"iter": it + 1, "loss": round(float(np.mean(losses[-50:])), 4),
                            **{k: round(v, 4) for k, v in parts.items()},
                            "lr": round(lr, 6), "elapsed_s": round(time.monotonic() - t0, 1)}))
        if checkpoint and (it + 1) % 250 == 0:
            torch.save({"model": ema.state_dict(), "iter": it + 1}, checkpoint)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": ema.state_dict(), "config": msgspec.to_builtins(cfg), "iter": n_run},
               out)
    k = max(1, len(losses) // 10)
    return {"loss_first": float(np.mean(losses[:k])), "loss_last": float(np.mean(losses[-k:])),
            "train_s": time.monotonic() - t0, "images": len(items)}


def _learning_rate(it: int, cfg: TrainConfig) -> float:
    """Linear warm-up over ``cfg.warmup`` iterations times a cosine decay over ``cfg.iters``."""
    return cfg.lr * min(1.0, (it + 1) / cfg.warmup) * 0.5 * (1 + math.cos(math.pi * it
                                                                         / cfg.iters))


def _sample_batch(items: list[tuple[Path, np.ndarray]], images: dict[int, np.ndarray],
                  cfg: TrainConfig, rng: np.random.Generator
                  ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """``cfg.batch`` crops of random training images (kept decoded in ``images``, up to 12 000
    of them) as an RGB batch in [0, 1] and its CenterNet targets (heat, size, offset, mask)."""
    xs, hs, ss, os_, ms = [], [], [], [], []
    for _ in range(cfg.batch):
        k = int(rng.integers(len(items)))
        img = images.get(k)
        if img is None:
            img = cv2.imread(str(items[k][0]))
            if len(images) < 12000:
                images[k] = img
        crop, bx, cl = _sample_crop(img, items[k][1], cfg, rng)
        h_, s_, o_, m_ = make_targets(bx, cl, cfg.crop_h, cfg.crop_w)
        xs.append(torch.from_numpy(np.ascontiguousarray(crop[..., ::-1])).permute(2, 0, 1))
        hs.append(h_)
        ss.append(s_)
        os_.append(o_)
        ms.append(m_)
    x = torch.stack(xs).float() / 255.0
    return x, tuple(torch.from_numpy(np.stack(t)) for t in (hs, ss, os_, ms))


def _update_average(ema: VesselNet, model: VesselNet, decay: float) -> None:
    """Move the averaged weights towards the model's (``ema = decay·ema + (1 - decay)·model``);
    integer buffers (BatchNorm's batch count) are copied."""
    with torch.no_grad():
        for pe, pm in zip(ema.state_dict().values(), model.state_dict().values(), strict=True):
            if pe.dtype.is_floating_point:
                pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)
            else:
                pe.copy_(pm)


class FrameMatch(msgspec.Struct):
    """Per-frame evaluation record: for every detection (score-sorted) its class, score, and
    whether it is a true positive of its class at IoU 0.5; plus per-class ground-truth counts
    and the confusion-matrix contributions at the operating score."""

    det_cls: list[int]
    det_score: list[float]
    det_tp: list[bool]
    n_gt: list[int]
    confusion: list[list[int]]


def match_frame(gt_boxes: np.ndarray, gt_cls: Sequence[int], dets: Sequence[Box],
                conf: float = 0.3, iou_thr: float = 0.5) -> FrameMatch:
    """Match one frame's detections to its ground truth (see module docstring)."""
    gt_boxes = np.asarray(gt_boxes, float).reshape(-1, 4)
    gt_cls = np.asarray(gt_cls, int)
    dets = sorted(dets, key=lambda b: -b.score)
    db = np.array([[d.x0, d.y0, d.x1, d.y1] for d in dets]).reshape(-1, 4)
    iou = box_iou(db, gt_boxes) if len(dets) and len(gt_boxes) else np.zeros((len(dets),
                                                                            len(gt_boxes)))
    # AP matching: per class, greedy by score.
    tp = [False] * len(dets)
    used = np.zeros(len(gt_boxes), bool)
    for i, d in enumerate(dets):
        cand = np.where((gt_cls == d.cls) & ~used)[0]
        if len(cand):
            j = cand[np.argmax(iou[i, cand])]
            if iou[i, j] >= iou_thr:
                tp[i] = True
                used[j] = True
    # Confusion at the operating score: class-agnostic best-IoU pairs, greedy.
    cm = np.zeros((NC + 1, NC + 1), int)  # rows: predicted (7 = background), cols: true
    keep = [i for i, d in enumerate(dets) if d.score >= conf]
    pairs = sorted(((iou[i, j], i, j) for i in keep for j in range(len(gt_boxes))
                    if iou[i, j] >= iou_thr), reverse=True)
    di, gj = set(), set()
    for _, i, j in pairs:
        if i in di or j in gj:
            continue
        di.add(i)
        gj.add(j)
        cm[dets[i].cls, gt_cls[j]] += 1
    for j in range(len(gt_boxes)):
        if j not in gj:
            cm[NC, gt_cls[j]] += 1
    for i in keep:
        if i not in di:
            cm[dets[i].cls, NC] += 1
    return FrameMatch([d.cls for d in dets], [d.score for d in dets], tp,
                      np.bincount(gt_cls, minlength=NC).tolist(), cm.tolist())


def average_precision(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> float:
    """VOC all-point interpolated AP of one class."""
    if n_gt == 0:
        return float("nan")
    o = np.argsort(-scores, kind="stable")
    tpc = np.cumsum(tp[o])
    fpc = np.cumsum(~tp[o])
    rec = tpc / n_gt
    prec = tpc / np.maximum(tpc + fpc, 1)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[1.0], prec, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    idx = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def recall_at_precision(scores: np.ndarray, tp: np.ndarray, n_gt: int, p_min: float
                        ) -> tuple[float, float]:
    """Highest recall of one class at a score threshold where its precision is ≥ ``p_min``,
    and that threshold (``(0, inf)`` when no threshold reaches the precision)."""
    if n_gt == 0 or len(scores) == 0:
        return 0.0, math.inf
    o = np.argsort(-scores, kind="stable")
    s, t = scores[o], tp[o]
    tpc, fpc = np.cumsum(t), np.cumsum(~t)
    # a threshold keeps every detection down to a score: cut only where the score changes
    last = np.r_[s[1:] != s[:-1], True]
    prec = tpc / np.maximum(tpc + fpc, 1)
    ok = last & (prec >= p_min)
    if not ok.any():
        return 0.0, math.inf
    rec = np.where(ok, tpc / n_gt, -1.0)
    k = int(np.argmax(rec))
    return float(rec[k]), float(s[k])


def summarise(matches: Sequence[FrameMatch]) -> dict:
    """Per-class AP@0.5, precision and recall at the operating score, mAP and confusion."""
    cls = np.concatenate([m.det_cls for m in matches] or [[]]).astype(int)
    sc = np.concatenate([m.det_score for m in matches] or [[]]).astype(float)
    tp = np.concatenate([m.det_tp for m in matches] or [[]]).astype(bool)
    n_gt = np.sum([m.n_gt for m in matches], axis=0) if matches else np.zeros(NC, int)
    cm = np.sum([m.confusion for m in matches], axis=0) if matches else np.zeros((NC + 1,) * 2)
    per = {}
    aps = []
    for c, name in enumerate(CLASS_NAMES):
        sel = cls == c
        ap = average_precision(sc[sel], tp[sel], int(n_gt[c]))
        aps.append(ap)
        hit = int(cm[c, c])
        predicted = int(cm[c, :].sum())
        r98, thr98 = recall_at_precision(sc[sel], tp[sel], int(n_gt[c]), 0.98)
        per[name] = {"ap50": ap, "precision": hit / predicted if predicted else float("nan"),
                     "recall": hit / n_gt[c] if n_gt[c] else float("nan"), "n_gt": int(n_gt[c]),
                     "recall_at_p98": r98, "score_at_p98": thr98}
    valid = [a for a in aps if not math.isnan(a)]
    return {"map50": float(np.mean(valid)) if valid else float("nan"), "per_class": per,
            "confusion": np.asarray(cm).astype(int).tolist()}


def plot_confusion(cm: Sequence[Sequence[int]], path: str | Path, title: str = "") -> None:
    """Write the 8×8 confusion matrix (column-normalised, counts annotated) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.asarray(cm, float)
    norm = m / np.maximum(m.sum(0, keepdims=True), 1)
    labels = list(CLASS_NAMES) + ["bg"]
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if m[i, j]:
                ax.text(j, i, f"{norm[i, j]:.2f}\n{int(m[i, j])}", ha="center", va="center",
                        fontsize=6.5, color="white" if norm[i, j] > 0.5 else "black")
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("true")
    ax.set_ylabel("predicted")
    ax.set_title("\n".join(textwrap.wrap(title or "confusion matrix", 60)), fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def evaluate(
    detect: Callable[[np.ndarray], list[Box]],
    frames: Iterable[tuple[np.ndarray, np.ndarray, Sequence[int]]],
    conf: float = 0.3,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Run ``detect`` on (image, gt boxes (n, 4), gt classes) frames and :func:`summarise`.

    Detections down to score 0.01 enter the AP; ``conf`` is the operating score of the
    precision, recall and confusion matrix. Adds ``latency_ms`` (mean wall time of ``detect``).
    """
    matches = []
    t_total = 0.0
    n = 0
    for k, (img, gtb, gtc) in enumerate(frames, 1):
        t = time.perf_counter()
        dets = detect(img)
        t_total += time.perf_counter() - t
        n += 1
        matches.append(match_frame(gtb, gtc, dets, conf))
        if progress:
            progress(k)
    out = summarise(matches)
    out["latency_ms"] = 1000 * t_total / max(n, 1)
    out["frames"] = n
    out["conf"] = conf
    return out


def measure_pd(
    detect: Callable[[np.ndarray], list],
    xs: np.ndarray,
    ys: np.ndarray,
    height_m: float,
    k: int,
    seed: int,
    styles: Sequence[SceneStyle] | None = None,
    target: str = "E",
    progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Single-frame probability of detecting ``target`` per ground cell relative to the aircraft.

    The aircraft flies level (roll = pitch = 0) at ``height_m`` with a random heading and
    position; the target (random heading, speed, appearance) sits ``x`` metres right of the
    track and ``y`` metres ahead. A render counts as detected when a box of the target's type
    overlaps its true box with IoU ≥ 0.5 (a target outside the view is not detected).
    Cell (iy, ix), render j uses ``default_rng([seed, iy, ix, j])``.

    Returns
    -------
    (len(ys), len(xs)) array of detection frequencies.
    """
    styles = list(styles) if styles else shipped_styles()
    pd = np.zeros((len(ys), len(xs)))
    done = 0
    tid = TYPE_LETTERS.index(target)
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            hits = 0
            for j in range(k):
                rng = np.random.default_rng([seed, iy, ix, j])
                yaw = rng.uniform(0, 2 * math.pi)
                pos = np.array([rng.uniform(-1000, 1000), rng.uniform(-1000, 1000), height_m])
                fwd = np.array([math.sin(yaw), math.cos(yaw)])
                right = np.array([math.cos(yaw), -math.sin(yaw)])
                g = pos[:2] + fwd * y + right * x
                t = VESSEL_TYPES[target]
                v = Vessel(target, float(g[0]), float(g[1]), float(rng.uniform(0, 2 * math.pi)),
                           float(rng.uniform(0, t.speed_max_mps)), sample_appearance(target, rng))
                style = perturb_style(styles[int(rng.integers(len(styles)))], rng)
                view = View((float(pos[0]), float(pos[1]), height_m), 0.0, 0.0, float(yaw), [v],
                            style, float(rng.uniform(0, 100)))
                res = render_view(view, rng)
                if res.annotations:
                    a = res.annotations[0]
                    gt = np.array([[a.x0, a.y0, a.x1, a.y1]])
                    boxes = [b for b in detect(res.image) if b.cls == tid]
                    if boxes:
                        db = np.array([[b.x0, b.y0, b.x1, b.y1] for b in boxes])
                        hits += int((box_iou(db, gt) >= 0.5).any())
                done += 1
                if progress:
                    progress(done)
            pd[iy, ix] = hits / k
    return pd


def effective_footprint(xs: np.ndarray, ys: np.ndarray, pd: np.ndarray, p_min: float,
                        height_m: float) -> Footprint:
    """Largest track-centred rectangle of grid cells all with P(detect) ≥ ``p_min``.

    Parameters
    ----------
    xs : (nx,) array
        Cross-track offsets of the grid cells [m], symmetric about 0 (right positive).
    ys : (ny,) array
        Along-track distances ahead of the aircraft [m], increasing.
    pd : (ny, nx) array
        Single-frame detection probability per cell.
    """
    step_x = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
    step_y = float(ys[1] - ys[0]) if len(ys) > 1 else 1.0
    ok = pd >= p_min
    centre = int(np.argmin(np.abs(xs)))
    best = (0.0, float("nan"), float("nan"), float("nan"), float("nan"))
    for hw in range(0, min(centre, len(xs) - 1 - centre) + 1):
        cols = ok[:, centre - hw:centre + hw + 1].all(1)
        # Longest run of consecutive good rows.
        run_start, j = None, 0
        for j in range(len(ys) + 1):
            good = j < len(ys) and cols[j]
            if good and run_start is None:
                run_start = j
            if not good and run_start is not None:
                w = (2 * hw + 1) * step_x
                ln = (j - run_start) * step_y
                if w * ln > best[0]:
                    inside = pd[run_start:j, centre - hw:centre + hw + 1]
                    best = (w * ln, w, ln, float(ys[run_start] - step_y / 2),
                            float(inside.mean()))
                run_start = None
    _, w, ln, near, mean_in = best
    return Footprint(width_m=w, length_m=ln, near_m=near, p_min=p_min, height_m=height_m,
                     mean_pd_inside=mean_in,
                     note="largest track-centred rectangle of grid cells with single-frame "
                          "P(detect target) >= p_min; level flight")


def write_footprint(fp: Footprint, path: str | Path) -> None:
    """Write the footprint as TOML (read back by :func:`companion.detector.load_footprint`)."""
    Path(path).write_text("# Written by `albatross detector footprint`; read by the planner.\n"
                          + dump_toml(fp))


def plot_footprint(xs: np.ndarray, ys: np.ndarray, pd: np.ndarray, fp: Footprint,
                   path: str | Path) -> None:
    """P(detect) map over ground position with the effective footprint drawn on it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    sx = xs[1] - xs[0] if len(xs) > 1 else 1.0
    sy = ys[1] - ys[0] if len(ys) > 1 else 1.0
    fig, ax = plt.subplots(figsize=(6.0, 6.4))
    im = ax.imshow(pd, origin="lower", cmap="viridis", vmin=0, vmax=1, aspect="equal",
                   extent=(xs[0] - sx / 2, xs[-1] + sx / 2, ys[0] - sy / 2, ys[-1] + sy / 2))
    if math.isfinite(fp.width_m):
        ax.add_patch(Rectangle((-fp.width_m / 2, fp.near_m), fp.width_m, fp.length_m,
                               fill=False, ec="red", lw=2,
                               label=f"footprint {fp.width_m:.0f} × {fp.length_m:.0f} m"))
        ax.legend(loc="upper right")
    ax.plot([0], [0], "r^", ms=10)
    ax.set_xlabel("cross-track offset [m] (right +)")
    ax.set_ylabel("along-track distance ahead [m]")
    ax.set_title(f"P(detect target E), level flight at {fp.height_m:.0f} m")
    fig.colorbar(im, ax=ax, fraction=0.046, label="single-frame P(detect)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
