"""Compact single-stage vessel detector (CenterNet-style, anchor-free) and its inference.

Network (:class:`VesselNet`): a plain conv-BN-ReLU backbone to stride 32, a small feature pyramid
back up to stride 8, and three 1×1 heads at stride 8: a per-class centre heatmap (7 classes A-G,
sigmoid), the box size (log w, log h in input pixels) and the sub-cell centre offset. It is fully
convolutional: trained on crops, run on whole frames. A frame is padded with black rows at the
top (and black columns at the right) to a multiple of 32 (peaks in the padding are dropped);
nothing is resized, so small far vessels keep every pixel.

Decoding (:func:`decode`): 3×3 max-pool peak picking on the heatmap, top-k, score threshold; a
peak's class is the heatmap channel. A light class-agnostic NMS removes the rare double peak on
a large vessel.

:class:`Detector` loads the shipped weights (``companion/weights/detector.pt``, a plain state
dict loaded with ``weights_only=True``) and runs on BGR uint8 frames.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import msgspec
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from companion.detector_config import (
    CLASS_NAMES,
    FOOTPRINT_FILE,
    STRIDE,
    WEIGHTS_FILE,
    Footprint,
    load_footprint,
)

__all__ = [
    "CLASS_NAMES",
    "STRIDE",
    "WEIGHTS_FILE",
    "FOOTPRINT_FILE",
    "Footprint",
    "load_footprint",
    "VesselNet",
    "Box",
    "decode",
    "box_iou",
    "nms",
    "Detector",
    "pad_to_multiple",
    "to_tensor",
]


def _cbr(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Res(nn.Module):
    """Two 3×3 convs with an identity shortcut."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = _cbr(c, c)
        self.b = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.b(self.a(x)))


class VesselNet(nn.Module):
    """The detector network. ``forward(x)`` with x (N, 3, H, W), H and W multiples of 32,
    values in [0, 1] RGB, returns (heatmap logits (N, 7, H/8, W/8), size (N, 2, ...),
    offset (N, 2, ...))."""

    def __init__(self, n_classes: int = 7, width: int = 1) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = 16, 32, 64, 96, 128
        self.stem = _cbr(3, c1, 2)                                 # /2
        self.s2 = nn.Sequential(_cbr(c1, c2, 2), _Res(c2))          # /4
        self.s3 = nn.Sequential(_cbr(c2, c3, 2), _Res(c3))          # /8
        self.s4 = nn.Sequential(_cbr(c3, c4, 2), _Res(c4), _Res(c4))  # /16
        self.s5 = nn.Sequential(_cbr(c4, c5, 2), _Res(c5))          # /32
        f = 64
        self.l5 = nn.Conv2d(c5, f, 1)
        self.l4 = nn.Conv2d(c4, f, 1)
        self.l3 = nn.Conv2d(c3, f, 1)
        self.m4 = _cbr(f, f)
        self.m3 = _cbr(f, f)
        self.head = _cbr(f, f)
        self.hm = nn.Conv2d(f, n_classes, 1)
        self.wh = nn.Conv2d(f, 2, 1)
        self.off = nn.Conv2d(f, 2, 1)
        nn.init.constant_(self.hm.bias, -4.6)  # prior ~1 % so the focal loss starts sane
        nn.init.constant_(self.wh.bias, math.log(12.0))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x3 = self.s3(self.s2(self.stem(x)))
        x4 = self.s4(x3)
        x5 = self.s5(x4)
        p = self.l5(x5)
        p = self.m4(self.l4(x4) + F.interpolate(p, scale_factor=2.0, mode="nearest"))
        p = self.m3(self.l3(x3) + F.interpolate(p, scale_factor=2.0, mode="nearest"))
        h = self.head(p)
        return self.hm(h), self.wh(h), self.off(h)


class Box(msgspec.Struct, frozen=True):
    """A detection in pixels of the input frame: class index, score, (x0, y0, x1, y1)."""

    cls: int
    score: float
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def letter(self) -> str:
        """Vessel type letter."""
        return CLASS_NAMES[self.cls]

    @property
    def centre(self) -> tuple[float, float]:
        """Box centre (u, v) [px]."""
        return (self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes a (n, 4) against b (m, 4), (n, m); boxes as x0, y0, x1, y1.

    Pure numpy: the decoder's NMS uses it, and so does the evaluation of the detector
    (``sitl.vision.training``), which must measure overlap exactly as inference does."""
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ab = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(aa[:, None] + ab[None, :] - inter, 1e-9)


def nms(boxes: list[Box], iou: float = 0.6) -> list[Box]:
    """Class-agnostic greedy non-maximum suppression, highest score first."""
    boxes = sorted(boxes, key=lambda b: -b.score)
    if len(boxes) < 2:
        return boxes
    arr = np.array([[b.x0, b.y0, b.x1, b.y1] for b in boxes])
    m = box_iou(arr, arr)
    keep: list[int] = []
    for i in range(len(boxes)):
        if all(m[i, j] < iou for j in keep):
            keep.append(i)
    return [boxes[i] for i in keep]


def decode(
    hm_logits: torch.Tensor,
    wh: torch.Tensor,
    off: torch.Tensor,
    score_thr: float = 0.05,
    topk: int = 50,
    width: int | None = None,
    height: int | None = None,
    top: int = 0,
) -> list[list[Box]]:
    """Turn network outputs into boxes per image, in the coordinates of the frame before
    padding (``top`` rows were added above it; clipped to ``width`` × ``height`` when given)."""
    hm = torch.sigmoid(hm_logits)
    peaks = (F.max_pool2d(hm, 3, 1, 1) == hm) & (hm >= score_thr)
    hm = hm * peaks
    n, c, h, w = hm.shape
    out: list[list[Box]] = []
    scores, idx = hm.view(n, -1).topk(min(topk, c * h * w))
    for b in range(n):
        boxes: list[Box] = []
        for s, k in zip(scores[b].tolist(), idx[b].tolist(), strict=True):
            if s < score_thr:
                break
            cls, rem = divmod(k, h * w)
            y, x = divmod(rem, w)
            ox, oy = off[b, 0, y, x].item(), off[b, 1, y, x].item()
            bw, bh = math.exp(wh[b, 0, y, x].item()), math.exp(wh[b, 1, y, x].item())
            cx, cy = (x + ox) * STRIDE, (y + oy) * STRIDE - top
            if (cy < 0 or (width is not None and cx >= width)
                    or (height is not None and cy >= height)):
                continue  # a peak in the padding
            x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
            if width is not None:
                x0, x1 = max(0.0, x0), min(float(width), x1)
            if height is not None:
                y0, y1 = max(0.0, y0), min(float(height), y1)
            boxes.append(Box(cls, float(s), x0, y0, x1, y1))
        out.append(nms(boxes))
    return out


def pad_to_multiple(img: np.ndarray, m: int = 32) -> tuple[np.ndarray, int]:
    """Pad an (H, W, 3) image to multiples of ``m`` with black rows at the top and black
    columns at the right; returns the padded image and the number of rows added at the top.

    The rows go at the top because the bottom edge is where the frame cuts near vessels: the
    network learned such cut vessels from training crops, whose edges the convolutions pad
    with zeros, and sees the same thing here. (Repeating the bottom rows instead smeared a cut
    hull into a band the network never saw: E recall at precision >= 0.98 0.953 instead of
    0.990 on 2000 test frames; docs/detector.md.) The top is sky in level flight.
    """
    h, w = img.shape[:2]
    H, W = -(-h // m) * m, -(-w // m) * m
    if (H, W) == (h, w):
        return img, 0
    return cv2.copyMakeBorder(img, H - h, 0, 0, W - w, cv2.BORDER_CONSTANT, value=0), H - h


def to_tensor(bgr: np.ndarray) -> torch.Tensor:
    """BGR uint8 (H, W, 3) -> float RGB tensor (3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(bgr[..., ::-1])).permute(2, 0, 1).float() / 255.0


class Detector:
    """Inference wrapper around :class:`VesselNet`.

    Parameters
    ----------
    weights : path, optional
        State-dict file (default: the shipped ``companion/weights/detector.pt``).
    score_thr : float
        Minimum score of a returned box.
    threads : int, optional
        ``torch.set_num_threads`` value (left alone when None).
    """

    def __init__(self, weights: str | Path | None = None, score_thr: float = 0.3,
                 threads: int | None = None, model: VesselNet | None = None) -> None:
        if threads is not None:
            torch.set_num_threads(threads)
        if model is None:
            model = VesselNet()
            sd = torch.load(Path(weights or WEIGHTS_FILE), map_location="cpu", weights_only=True)
            model.load_state_dict(sd["model"] if "model" in sd else sd)
        self.model = model.eval()
        self.score_thr = score_thr

    @torch.no_grad()
    def detect_batch(self, images: list[np.ndarray], score_thr: float | None = None
                     ) -> list[list[Box]]:
        """Detect in BGR uint8 frames of equal size."""
        h, w = images[0].shape[:2]
        if any(im.shape[:2] != (h, w) for im in images):
            raise ValueError(f"frames of different sizes in one batch: "
                             f"{sorted({im.shape[:2] for im in images})}")
        padded = [pad_to_multiple(im) for im in images]
        x = torch.stack([to_tensor(im) for im, _ in padded])
        hm, wh, off = self.model(x)
        thr = self.score_thr if score_thr is None else score_thr
        return decode(hm, wh, off, thr, width=w, height=h, top=padded[0][1])

    def detect(self, image: np.ndarray, score_thr: float | None = None) -> list[Box]:
        """Detect in one BGR uint8 frame."""
        return self.detect_batch([image], score_thr)[0]
