"""Compact single-stage vessel detector (CenterNet-style, anchor-free): the network and its
PyTorch inference.

Network (:class:`VesselNet`): a plain conv-BN-ReLU backbone to stride 32, a small feature pyramid
back up to stride 8, and three 1×1 heads at stride 8: a per-class centre heatmap (7 classes A-G,
sigmoid), the box size (log w, log h in input pixels) and the sub-cell centre offset. It is fully
convolutional: trained on crops, run on whole frames. :class:`ScoredNet` is the network as it is
deployed: the heatmap through its sigmoid (what ``albatross detector export`` writes as ONNX,
:mod:`companion.detector_export`).

Frame preparation and decoding (padding above the frame, peak picking, NMS, :class:`Box`) are
:mod:`companion.detector_decode`, without PyTorch, shared with the ONNX Runtime backend
(:mod:`companion.detector_runtime`); they are re-exported here so ``from companion.detector
import Box, decode, nms`` keeps working.

:class:`Detector` loads the shipped weights (``companion/weights/detector.pt``, a plain state
dict loaded with ``weights_only=True``) and runs on BGR uint8 frames.
"""

from __future__ import annotations

import math
from pathlib import Path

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
from companion.detector_decode import (
    Box,
    box_iou,
    decode,
    decode_scores,
    nms,
    pad_batch,
    pad_to_multiple,
)

__all__ = [
    "CLASS_NAMES",
    "STRIDE",
    "WEIGHTS_FILE",
    "FOOTPRINT_FILE",
    "Footprint",
    "load_footprint",
    "VesselNet",
    "ScoredNet",
    "load_vessel_net",
    "Box",
    "decode",
    "decode_scores",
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


class ScoredNet(nn.Module):
    """:class:`VesselNet` as it is deployed: ``forward(x)`` returns (heatmap scores, i.e. the
    logits through their sigmoid, size, offset). The sigmoid is the last layer of the network
    here, so each runtime applies its own (PyTorch's here, ONNX Runtime's in the exported
    graph) and everything after it is the shared numpy decoding."""

    def __init__(self, net: VesselNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        hm, wh, off = self.net(x)
        return torch.sigmoid(hm), wh, off


def load_vessel_net(weights: str | Path | None = None) -> VesselNet:
    """The network with the weights of a state-dict file (default: the shipped
    ``detector.pt``), in eval mode; loaded with ``weights_only=True`` (no code runs)."""
    model = VesselNet()
    sd = torch.load(Path(weights or WEIGHTS_FILE), map_location="cpu", weights_only=True)
    model.load_state_dict(sd["model"] if "model" in sd else sd)
    return model.eval()


def to_tensor(bgr: np.ndarray) -> torch.Tensor:
    """BGR uint8 (H, W, 3) -> float RGB tensor (3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(bgr[..., ::-1])).permute(2, 0, 1).float() / 255.0


class Detector:
    """PyTorch inference of :class:`VesselNet` (the in-process SITL's detector; a companion
    process opens its detector with :func:`companion.detector_runtime.open_detector`).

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
        self.model = (model if model is not None else load_vessel_net(weights)).eval()
        self.score_thr = score_thr

    @torch.no_grad()
    def detect_batch(self, images: list[np.ndarray], score_thr: float | None = None
                     ) -> list[list[Box]]:
        """Detect in BGR uint8 frames of equal size."""
        padded, h, w, top = pad_batch(images)
        hm, wh, off = self.model(torch.stack([to_tensor(im) for im in padded]))
        thr = self.score_thr if score_thr is None else score_thr
        return decode_scores(torch.sigmoid(hm).numpy(), wh.numpy(), off.numpy(), thr,
                             width=w, height=h, top=top)

    def detect(self, image: np.ndarray, score_thr: float | None = None) -> list[Box]:
        """Detect in one BGR uint8 frame."""
        return self.detect_batch([image], score_thr)[0]
