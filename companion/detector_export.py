"""Export of the detector to ONNX (``albatross detector export``), for ONNX Runtime on a
companion computer.

What is written is :class:`companion.detector.ScoredNet`: the network with the heatmap's
sigmoid as its last layer, input ``image`` float32 RGB (N, 3, H, W) in [0, 1] with N, H and W
dynamic (H and W multiples of 32: the runtime pads the frame, as PyTorch's), outputs
``heatmap`` (scores, N × 7 × H/8 × W/8), ``size`` and ``offset`` (N × 2 × H/8 × W/8). Frame
preparation and decoding stay outside the graph, in :mod:`companion.detector_decode`, so both
runtimes share them.

The exporter is PyTorch's TorchScript-based one (``dynamo=False``). It needs only the
``onnx`` package; the dynamo exporter needs ``onnxscript`` as well (docs/detector.md,
"ONNX", says what each gave). Opset 17 is read by every ONNX Runtime from 1.13 on, older
than what a Jetson's JetPack or a Raspberry Pi's pip ships. The file is deterministic:
exporting the same weights with the same PyTorch gives the same bytes (a test holds the
shipped ``detector.onnx`` to the shipped ``detector.pt``).

Needs PyTorch and ``onnx`` (the ``dev`` extra); a deploy machine with both can export
there, one without copies the shipped file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from companion.detector_config import ONNX_FILE

__all__ = ["OPSET", "INPUT", "OUTPUTS", "export_onnx"]

OPSET = 17
INPUT = "image"
OUTPUTS = ("heatmap", "size", "offset")


def export_onnx(out: str | Path = ONNX_FILE, weights: str | Path | None = None,
                opset: int = OPSET) -> Path:
    """Write the detector with the weights ``weights`` (default: the shipped ``detector.pt``)
    as ONNX to ``out``; returns ``out``. ValueError naming the package when ``onnx`` is
    missing."""
    import importlib.util

    if importlib.util.find_spec("onnx") is None:
        raise ValueError("exporting to ONNX needs the `onnx` package: "
                         "pip install onnx (or the project's dev extra)")
    import torch

    from companion.detector import ScoredNet, load_vessel_net

    model = ScoredNet(load_vessel_net(weights)).eval()
    # 640 × 384: the companion's frame (640 × 360) padded; any multiple of 32 would do.
    example = torch.zeros(1, 3, 384, 640)
    axes = {0: "batch", 2: "height", 3: "width"}
    out_axes = {0: "batch", 2: "height_8", 3: "width_8"}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # PyTorch marks this exporter deprecated (the dynamo one is its default since 2.9);
        # it is chosen on purpose (module docstring), so its notice is not the user's concern.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(model, (example,), str(out), dynamo=False, opset_version=opset,
                          input_names=[INPUT], output_names=list(OUTPUTS),
                          dynamic_axes={INPUT: axes, **{o: out_axes for o in OUTPUTS}},
                          do_constant_folding=True)
    return out
