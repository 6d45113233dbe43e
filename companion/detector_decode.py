"""The detector's input and output, without PyTorch: frame preparation, decoding, NMS, IoU.

Both runtimes of the detector (:mod:`companion.detector_runtime`: PyTorch and ONNX Runtime)
prepare frames and decode the network's outputs with this code, so their boxes can differ only
by the network's own float arithmetic. A companion computer without PyTorch (a Raspberry Pi 5
running the ``.onnx``) imports this module, never :mod:`companion.detector`.

Input (:func:`pad_to_multiple`, :func:`to_input`): a BGR uint8 frame is padded with black rows
at the top (and black columns at the right) to a multiple of 32, then turned into float RGB
(N, 3, H, W) in [0, 1]; nothing is resized, so small far vessels keep every pixel.

Decoding (:func:`decode_scores`): 3×3 max-pool peak picking on the class heatmap, top-k, score
threshold; a peak's class is the heatmap channel. A light class-agnostic NMS (:func:`nms`)
removes the rare double peak on a large vessel.
"""

from __future__ import annotations

import math

import cv2
import msgspec
import numpy as np

from companion.detector_config import CLASS_NAMES, STRIDE

__all__ = ["Box", "box_iou", "nms", "pad_to_multiple", "pad_batch", "to_input", "sigmoid",
           "decode", "decode_scores", "TOPK"]

#: Peaks kept per frame before the score threshold and NMS.
TOPK = 50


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


def to_input(images: list[np.ndarray]) -> np.ndarray:
    """BGR uint8 (H, W, 3) frames of one size -> float32 RGB (N, 3, H, W) in [0, 1].

    The same float32 values as ``companion.detector.to_tensor`` (a division by 255 is
    correctly rounded in either library), so both runtimes feed the network the same input."""
    x = np.stack([im[..., ::-1] for im in images]).transpose(0, 3, 1, 2)
    return np.ascontiguousarray(x, dtype=np.float32) / np.float32(255.0)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Logistic function, float32 (for heatmap logits; the runtimes apply their own)."""
    x = np.asarray(x, np.float32)
    return (1.0 / (1.0 + np.exp(-x))).astype(np.float32)


def pad_batch(images: list[np.ndarray]) -> tuple[list[np.ndarray], int, int, int]:
    """Frames of one batch padded (:func:`pad_to_multiple`): the padded frames, the frames'
    height and width, and the rows added at the top. ValueError if their sizes differ."""
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise ValueError(f"frames of different sizes in one batch: "
                         f"{sorted({im.shape[:2] for im in images})}")
    padded = [pad_to_multiple(im) for im in images]
    return [im for im, _ in padded], h, w, padded[0][1]


def _max_pool3(hm: np.ndarray) -> np.ndarray:
    """3×3 max filter, stride 1, of (N, C, H, W), the border padded with -inf (as
    ``torch.nn.functional.max_pool2d(hm, 3, 1, 1)``)."""
    p = np.pad(hm, ((0, 0), (0, 0), (1, 1), (1, 1)), constant_values=-np.inf)
    h, w = hm.shape[2:]
    rows = np.maximum(np.maximum(p[:, :, :, :-2], p[:, :, :, 1:-1]), p[:, :, :, 2:])
    return np.maximum(np.maximum(rows[:, :, :h], rows[:, :, 1:h + 1]), rows[:, :, 2:h + 2])[
        :, :, :, :w]


def decode_scores(
    hm: np.ndarray,
    wh: np.ndarray,
    off: np.ndarray,
    score_thr: float = 0.05,
    topk: int = TOPK,
    width: int | None = None,
    height: int | None = None,
    top: int = 0,
) -> list[list[Box]]:
    """Turn the network's outputs -- heatmap *scores* (after the sigmoid) (N, 7, h, w), log
    sizes and offsets (N, 2, h, w) -- into boxes per image, in the coordinates of the frame
    before padding (``top`` rows were added above it; clipped to ``width`` × ``height`` when
    given).

    The sigmoid is the runtime's (part of the exported graph, ``torch.sigmoid`` in PyTorch):
    everything after it is this code, so both runtimes pick peaks and build boxes alike.
    """
    hm = np.asarray(hm, np.float32)
    wh = np.asarray(wh, np.float32)
    off = np.asarray(off, np.float32)
    peaks = (_max_pool3(hm) == hm) & (hm >= score_thr)
    hm = hm * peaks
    n, c, h, w = hm.shape
    flat = hm.reshape(n, -1)
    out: list[list[Box]] = []
    for b in range(n):
        cand = np.flatnonzero(flat[b] >= score_thr)
        # Highest first, ties by index: what a top-k of the whole heatmap gives.
        order = cand[np.argsort(-flat[b, cand], kind="stable")][:min(topk, c * h * w)]
        boxes: list[Box] = []
        for k in order.tolist():
            s = float(flat[b, k])
            cls, rem = divmod(k, h * w)
            y, x = divmod(rem, w)
            ox, oy = float(off[b, 0, y, x]), float(off[b, 1, y, x])
            bw, bh = math.exp(float(wh[b, 0, y, x])), math.exp(float(wh[b, 1, y, x]))
            cx, cy = (x + ox) * STRIDE, (y + oy) * STRIDE - top
            if (cy < 0 or (width is not None and cx >= width)
                    or (height is not None and cy >= height)):
                continue  # a peak in the padding
            x0, y0, x1, y1 = cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2
            if width is not None:
                x0, x1 = max(0.0, x0), min(float(width), x1)
            if height is not None:
                y0, y1 = max(0.0, y0), min(float(height), y1)
            boxes.append(Box(cls, s, x0, y0, x1, y1))
        out.append(nms(boxes))
    return out


def decode(
    hm_logits: np.ndarray,
    wh: np.ndarray,
    off: np.ndarray,
    score_thr: float = 0.05,
    topk: int = TOPK,
    width: int | None = None,
    height: int | None = None,
    top: int = 0,
) -> list[list[Box]]:
    """:func:`decode_scores` of heatmap *logits* (the network's raw heatmap): for callers
    holding logits, such as the tests of the training targets. Arrays, or CPU tensors
    (read through ``numpy.asarray``)."""
    return decode_scores(sigmoid(np.asarray(hm_logits)), wh, off, score_thr, topk, width,
                         height, top)
