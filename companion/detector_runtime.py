"""The detector as a companion process runs it: ONNX Runtime when installed, PyTorch otherwise.

:func:`open_detector` returns a :class:`RuntimeDetector`: ``.backend`` (``"onnxruntime"`` or
``"torch"``), ``.weights`` (the file it loaded) and ``.detect(bgr) -> list[Box]``. Both
backends prepare the frame and decode the network's outputs with the same numpy code
(:mod:`companion.detector_decode`): only the network runs in the backend, so their boxes
differ by the network's float arithmetic alone (``tests/test_detector_onnx.py`` measures it on
rendered frames).

Importing this module, and running the ONNX Runtime backend, never imports PyTorch: a
Raspberry Pi 5 may have only ``onnxruntime`` (``pip install 'albatross-uav[onnx]'``). The
``.onnx`` is ``companion/weights/detector.onnx``, written from ``detector.pt`` by
``albatross detector export`` (:mod:`companion.detector_export`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np

from companion.detector_config import ONNX_FILE, WEIGHTS_FILE
from companion.detector_decode import Box, decode_scores, pad_batch, to_input

__all__ = ["BACKENDS", "DetectorUnavailable", "RuntimeDetector", "open_detector",
           "available_backends"]

#: What ``backend`` may be (``albatross companion --detector-backend``).
BACKENDS = ("auto", "onnxruntime", "torch")

#: (heatmap scores, log sizes, offsets) of a float32 RGB (N, 3, H, W) batch.
Network = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class DetectorUnavailable(ValueError):
    """The detector asked for cannot load here: its runtime is not installed, or its weights
    file is missing or of the other runtime's kind. The message says what to install or
    run."""


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # an import hook refusing it; a stub without a spec
        return False


def available_backends() -> list[str]:
    """The backends whose runtime is importable here (not whether their weights exist)."""
    return [b for b, m in (("onnxruntime", "onnxruntime"), ("torch", "torch")) if _installed(m)]


class RuntimeDetector:
    """A loaded detector: one network call per batch, then the shared decoding.

    Built by :func:`open_detector`; ``network`` maps a float32 RGB (N, 3, H, W) batch in
    [0, 1] (H, W multiples of 32) to (heatmap scores, log sizes, offsets) as numpy arrays.
    """

    def __init__(self, backend: str, weights: Path, network: Network,
                 score_thr: float = 0.3) -> None:
        self.backend = backend
        self.weights = weights
        self.score_thr = score_thr
        self._network = network

    def detect_batch(self, images: list[np.ndarray], score_thr: float | None = None
                     ) -> list[list[Box]]:
        """Detect in BGR uint8 frames of equal size."""
        padded, h, w, top = pad_batch(images)
        hm, wh, off = self._network(to_input(padded))
        thr = self.score_thr if score_thr is None else score_thr
        return decode_scores(hm, wh, off, thr, width=w, height=h, top=top)

    def detect(self, image: np.ndarray, score_thr: float | None = None) -> list[Box]:
        """Detect in one BGR uint8 frame."""
        return self.detect_batch([image], score_thr)[0]

    def __repr__(self) -> str:
        return f"RuntimeDetector(backend={self.backend!r}, weights={str(self.weights)!r})"


def open_detector(weights: str | Path | None = None, backend: str = "auto", threads: int = 1,
                  score_thr: float = 0.3) -> RuntimeDetector:
    """Load the vessel detector.

    Parameters
    ----------
    weights : path, optional
        A ``.onnx`` model (ONNX Runtime) or a ``.pt`` state dict (PyTorch). Default: the
        shipped ``companion/weights/detector.onnx`` or ``detector.pt``, whichever the backend
        runs.
    backend : {"auto", "onnxruntime", "torch"}
        ``"auto"``: ONNX Runtime when it is importable and the ``.onnx`` exists, else PyTorch
        (given ``weights``, the runtime of that file's kind).
    threads : int
        CPU threads of the network (1: a 640 × 360 frame takes tens of ms on one core, far
        inside the frame period, and idle threads spin on a shared CPU).
    score_thr : float
        Minimum score of a returned box.

    Raises
    ------
    DetectorUnavailable
        The backend's runtime is not installed, or the weights file is missing or not of the
        backend's kind; the message names what to install or run.
    ValueError
        An unknown ``backend`` or ``threads`` below 1.
    """
    if backend not in BACKENDS:
        raise ValueError(f"detector backend {backend!r} is none of {', '.join(BACKENDS)}")
    if threads < 1:
        raise ValueError(f"detector threads {threads} must be at least 1")
    path = Path(weights) if weights is not None else None
    if backend == "auto":
        backend = _auto_backend(path)
    if backend == "onnxruntime":
        path = path or ONNX_FILE
        _check_file(path, ".onnx", "onnxruntime",
                    f"write it with `albatross detector export --out {path}`")
        return RuntimeDetector("onnxruntime", path, _onnx_network(path, threads), score_thr)
    path = path or WEIGHTS_FILE
    _check_file(path, ".pt", "torch", None)
    return RuntimeDetector("torch", path, _torch_network(path, threads), score_thr)


def _auto_backend(path: Path | None) -> str:
    if path is not None:
        return "onnxruntime" if path.suffix == ".onnx" else "torch"
    if _installed("onnxruntime") and ONNX_FILE.exists():
        return "onnxruntime"
    if _installed("torch"):
        return "torch"
    if _installed("onnxruntime"):
        raise DetectorUnavailable(
            f"the detector's ONNX model {ONNX_FILE} is missing and PyTorch is not installed: "
            "write it with `albatross detector export` on a machine with PyTorch, or "
            "reinstall the package (it ships the file)")
    raise DetectorUnavailable(
        "neither ONNX Runtime nor PyTorch is installed: install ONNX Runtime "
        "(pip install 'albatross-uav[onnx]', or onnxruntime) to run the shipped "
        f"{ONNX_FILE.name}, or PyTorch to run {WEIGHTS_FILE.name}")


def _check_file(path: Path, suffix: str, backend: str, fix: str | None) -> None:
    if path.suffix != suffix:
        other = {".onnx": "onnxruntime", ".pt": "torch"}.get(path.suffix, "no backend")
        raise DetectorUnavailable(
            f"detector backend {backend!r} runs a {suffix} file, not {path} (which "
            f"{other} runs)")
    if not path.is_file():
        raise DetectorUnavailable(f"detector weights {path} not found"
                                  + (f": {fix}" if fix else ""))


def _onnx_network(path: Path, threads: int) -> Network:
    if not _installed("onnxruntime"):
        raise DetectorUnavailable(
            "detector backend 'onnxruntime' needs ONNX Runtime: pip install "
            "'albatross-uav[onnx]' (or onnxruntime; onnxruntime-gpu on a Jetson)")
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    # ONNX Runtime prints its own warnings to stderr unless told otherwise; errors only.
    so.log_severity_level = 3
    try:
        session = ort.InferenceSession(str(path), so, providers=_providers(ort))
    except Exception as exc:  # ONNX Runtime raises its own types (InvalidGraph, ...)
        raise DetectorUnavailable(f"{path}: ONNX Runtime cannot load it: {exc}") from exc
    name = session.get_inputs()[0].name
    outputs = [o.name for o in session.get_outputs()]

    def run(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        hm, wh, off = session.run(outputs, {name: x})
        return hm, wh, off

    return run


def _providers(ort: ModuleType) -> list[str]:
    """The CPU provider, after CUDA where a GPU build offers it (a Jetson's onnxruntime-gpu);
    never a provider that needs a network or a compile step (Azure, TensorRT engines)."""
    have = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in have]


def _torch_network(path: Path, threads: int) -> Network:
    if not _installed("torch"):
        raise DetectorUnavailable(
            "detector backend 'torch' needs PyTorch (pip install 'albatross-uav[torch]'); "
            "on a companion computer without it, install ONNX Runtime "
            "(pip install 'albatross-uav[onnx]') and use the backend 'onnxruntime'")
    import torch

    from companion.detector import ScoredNet, load_vessel_net

    torch.set_num_threads(threads)
    model = ScoredNet(load_vessel_net(path)).eval()

    def run(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with torch.no_grad():
            hm, wh, off = model(torch.from_numpy(x))
        return hm.numpy(), wh.numpy(), off.numpy()

    return run
