"""The ONNX detector: the shipped .onnx is the export of the shipped .pt, and ONNX Runtime
gives the boxes PyTorch gives on rendered frames; the runtime runs without PyTorch."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from albatross.cli import main
from companion.detector_config import ONNX_FILE, WEIGHTS_FILE
from companion.detector_decode import Box, box_iou
from companion.detector_runtime import DetectorUnavailable, open_detector

#: What the two runtimes may differ by on the same frame. Measured on the 8 frames of `_scenes`
#: (33 boxes at score 0.05, 24 at 0.3): IoU >= 0.9999975, |score difference| <= 3.8e-7
#: (docs/detector.md, "ONNX"); the bounds leave room for other CPUs' kernels, not for other
#: weights (a network that changed moves boxes by far more).
MIN_IOU = 0.999
MAX_SCORE_DIFF = 1e-4


def _scenes(n: int = 8) -> list[tuple[np.ndarray, list[float]]]:
    """``n`` seeded renders from 100 m, each with three vessels of random types in view 140
    to 400 m away (far ones a few pixels tall), in the shipped styles; with their ranges."""
    from sitl.vision.renderer import RENDER_CAMERA, perturb_style, render_frame, shipped_styles
    from sitl.world.vessels import TYPE_LETTERS, Vessel, sample_appearance

    styles = shipped_styles()
    pos = np.array([0.0, 0.0, 100.0])
    out = []
    for k in range(n):
        rng = np.random.default_rng([2607, k])
        yaw = rng.uniform(0, 2 * math.pi)
        vessels, ranges = [], []
        for j, dist in enumerate(rng.permutation([140.0, 230.0, 320.0, 400.0])[:3]):
            bearing = yaw + (j - 1) * math.radians(18.0)
            letter = TYPE_LETTERS[int(rng.integers(len(TYPE_LETTERS)))] if j else "E"
            vessels.append(Vessel(letter, dist * math.sin(bearing), dist * math.cos(bearing),
                                  rng.uniform(0, 2 * math.pi), rng.uniform(0, 4),
                                  sample_appearance(letter, rng)))
            ranges.append(float(dist))
        style = perturb_style(styles[k % len(styles)], rng)
        img = render_frame(pos, rng.normal(0, 0.05), math.radians(2.0), yaw, vessels, style,
                           rng, RENDER_CAMERA).image
        out.append((img, ranges))
    return out


@pytest.fixture(scope="module")
def scenes():
    return _scenes()


def compare(a: list[Box], b: list[Box]) -> tuple[float, float]:
    """(smallest IoU, largest |score difference|) of two runtimes' boxes of one frame, paired
    in order; AssertionError if their counts or classes differ."""
    assert [x.cls for x in a] == [x.cls for x in b], (a, b)
    if not a:
        return 1.0, 0.0
    arr = [np.array([[x.x0, x.y0, x.x1, x.y1] for x in boxes]) for boxes in (a, b)]
    iou = float(np.diag(box_iou(*arr)).min())
    return iou, max(abs(x.score - y.score) for x, y in zip(a, b, strict=True))


def test_the_shipped_onnx_is_the_export_of_the_shipped_weights(tmp_path, capsys):
    # The command reproduces the shipped file byte for byte (the legacy exporter is
    # deterministic): the two files cannot drift apart unnoticed.
    out = tmp_path / "detector.onnx"
    assert main(["detector", "export", "--out", str(out)]) == 0
    assert "sha256" in capsys.readouterr().out
    assert ONNX_FILE.is_file() and out.read_bytes() == ONNX_FILE.read_bytes(), (
        "companion/weights/detector.onnx is not the export of detector.pt: run "
        "`albatross detector export`")


def test_onnx_runtime_and_pytorch_give_the_same_boxes_on_rendered_frames(scenes):
    ort_det = open_detector(backend="onnxruntime", threads=1)
    pt_det = open_detector(backend="torch", threads=1)
    assert (ort_det.backend, ort_det.weights) == ("onnxruntime", ONNX_FILE)
    assert (pt_det.backend, pt_det.weights) == ("torch", WEIGHTS_FILE)
    n, worst_iou, worst_ds = 0, 1.0, 0.0
    for img, _ in scenes:
        for thr in (0.05, 0.3):
            a, b = ort_det.detect(img, thr), pt_det.detect(img, thr)
            iou, ds = compare(a, b)
            n += len(a)
            worst_iou, worst_ds = min(worst_iou, iou), max(worst_ds, ds)
    assert n >= 30  # the frames do show vessels (and some weak peaks at 0.05)
    assert worst_iou > MIN_IOU and worst_ds < MAX_SCORE_DIFF, (worst_iou, worst_ds)
    # A batch decodes as its frames do one by one.
    batch = ort_det.detect_batch([img for img, _ in scenes[:3]])
    assert batch == [ort_det.detect(img) for img, _ in scenes[:3]]


def test_the_torch_backend_gives_the_in_process_detectors_boxes_exactly(scenes):
    # The in-process SITL keeps companion.detector.Detector: the runtime's PyTorch backend
    # (numpy input, the same decoding) must give its boxes to the bit.
    from companion.detector import Detector

    det, rt = Detector(threads=1), open_detector(backend="torch")
    for img, _ in scenes[:4]:
        assert rt.detect(img, 0.05) == det.detect(img, 0.05)


def test_the_onnx_backend_runs_without_pytorch(tmp_path):
    # As on a companion computer with ONNX Runtime only: torch cannot be imported at all.
    code = textwrap.dedent("""
        import sys

        class NoTorch:  # as if it were not installed: no import, no spec
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ModuleNotFoundError(f"No module named {name!r}")

        sys.meta_path.insert(0, NoTorch())
        import numpy as np
        from companion.detector_runtime import DetectorUnavailable, open_detector
        import companion.vision, companion.camera
        det = open_detector()
        assert det.backend == "onnxruntime", det
        assert det.detect(np.zeros((360, 640, 3), np.uint8)) == []
        try:
            open_detector(backend="torch")
        except DetectorUnavailable as e:
            assert "albatross-uav[torch]" in str(e) and "onnx" in str(e), e
        else:
            raise AssertionError("the torch backend opened without torch")
        import companion.process  # the whole companion process imports without it too
        print("ok", sorted(m for m in sys.modules if m.split(".")[0] == "torch"))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok []"


def test_asking_for_what_cannot_load_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="none of auto, onnxruntime, torch"):
        open_detector(backend="tensorrt")
    with pytest.raises(DetectorUnavailable, match="runs a .onnx file"):
        open_detector(WEIGHTS_FILE, backend="onnxruntime")
    with pytest.raises(DetectorUnavailable, match="runs a .pt file"):
        open_detector(ONNX_FILE, backend="torch")
    missing = tmp_path / "x.onnx"
    with pytest.raises(DetectorUnavailable, match="albatross detector export --out"):
        open_detector(missing)
    assert open_detector(WEIGHTS_FILE).backend == "torch"  # the file's kind decides "auto"
    assert open_detector().backend == "onnxruntime"  # both installed, the .onnx shipped
