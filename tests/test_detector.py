import json

import cv2
import numpy as np
import pytest
import torch

from albatross.cli import main
from companion.detector import (
    CLASS_NAMES,
    FOOTPRINT_FILE,
    STRIDE,
    WEIGHTS_FILE,
    Box,
    Detector,
    VesselNet,
    decode,
    load_footprint,
    pad_to_multiple,
)
from sitl.vision.training import (
    TrainConfig,
    average_precision,
    effective_footprint,
    make_targets,
    match_frame,
    recall_at_precision,
    summarise,
    train,
)


def test_targets_decode_round_trip():
    boxes = np.array([[40.0, 60.0, 72.0, 80.0], [200.0, 10.0, 206.0, 15.0]])
    heat, size, off, mask = make_targets(boxes, np.array([4, 0]), 128, 256)
    assert heat.shape == (7, 16, 32) and mask.sum() == 2 and heat[4].max() == 1.0
    logit = torch.from_numpy(np.log(np.clip(heat, 1e-6, 1 - 1e-6) / (1 - np.clip(heat, 1e-6,
                                                                                1 - 1e-6))))
    (dets,) = decode(logit[None], torch.from_numpy(size)[None], torch.from_numpy(off)[None],
                     score_thr=0.5)
    got = sorted((d.cls, round(d.x0), round(d.y0), round(d.x1), round(d.y1)) for d in dets)
    assert got == [(0, 200, 10, 206, 15), (4, 40, 60, 72, 80)]
    assert STRIDE == 8


def test_frames_are_padded_above_and_boxes_mapped_back():
    # The padding goes above the frame (black), so the bottom edge, where the frame cuts near
    # vessels, stays an edge of the input as it was in the training crops; boxes come back in
    # the frame's own coordinates and peaks in the padding are dropped.
    img = np.full((360, 640, 3), 200, np.uint8)
    padded, top = pad_to_multiple(img)
    assert padded.shape == (384, 640, 3) and top == 24
    assert (padded[:24] == 0).all() and (padded[24:] == img).all()
    assert pad_to_multiple(padded)[1] == 0
    hm = torch.full((1, 7, 48, 80), -10.0)
    hm[0, 4, 45, 10] = 5.0   # padded row 360 -> frame row 336
    hm[0, 2, 1, 20] = 5.0    # padded row 8: inside the padding
    wh = torch.full((1, 2, 48, 80), float(np.log(64.0)))
    (boxes,) = decode(hm, wh, torch.zeros(1, 2, 48, 80), 0.3, width=640, height=360, top=top)
    assert [(b.cls, *np.round([b.x0, b.y0, b.x1, b.y1], 3)) for b in boxes] == [
        (4, 48.0, 304.0, 112.0, 360.0)]
    # (centred on frame row 336, 64 px high: clipped at the frame's bottom, row 360)


def test_matching_confusion_and_ap():
    gt = np.array([[0, 0, 10, 10], [20, 20, 40, 40], [50, 50, 60, 60]], float)
    dets = [Box(4, 0.9, 0, 0, 10, 10), Box(1, 0.8, 20, 20, 40, 41), Box(2, 0.7, 80, 80, 90, 90)]
    m = match_frame(gt, [4, 2, 3], dets, conf=0.3)
    cm = np.array(m.confusion)
    assert cm[4, 4] == 1 and cm[1, 2] == 1  # E right; C called B
    assert cm[7, 3] == 1 and cm[2, 7] == 1  # D missed; a false alarm called C
    assert m.det_tp == [True, False, False]
    s = summarise([m])
    assert s["per_class"]["E"]["recall"] == 1.0 and s["per_class"]["C"]["recall"] == 0.0
    assert average_precision(np.array([0.9, 0.8]), np.array([True, True]), 2) == 1.0
    assert average_precision(np.array([0.9, 0.8]), np.array([False, True]), 2) == pytest.approx(
        0.25)


def test_recall_at_precision_picks_the_best_threshold():
    sc = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    tp = np.array([True, True, False, True, True])
    # thresholds 0.8 (2/2 right, recall 2/4) ... 0.5 (4/5 = 0.8 precision, recall 1)
    assert recall_at_precision(sc, tp, 4, 0.98) == (0.5, 0.8)
    assert recall_at_precision(sc, tp, 4, 0.8) == (1.0, 0.5)
    assert recall_at_precision(sc, ~tp, 4, 0.98) == (0.0, float("inf"))
    # tied scores are kept or dropped together
    assert recall_at_precision(np.array([0.9, 0.9]), np.array([True, False]), 2, 0.98)[0] == 0.0


def test_short_training_lowers_the_loss(tmp_path):
    from sitl.vision.dataset import write_yolo_dataset
    from sitl.vision.renderer import shipped_styles

    data = write_yolo_dataset(tmp_path / "d", 12, shipped_styles(), seed=3)
    # One thread: two on a busy 2-core machine run several times slower, not faster.
    cfg = TrainConfig(iters=40, batch=4, crop_w=256, crop_h=160, warmup=5, lr=3e-3, threads=1)
    res = train(data, tmp_path / "w.pt", cfg, log=lambda s: None)
    assert res["loss_last"] < 0.85 * res["loss_first"]
    Detector(tmp_path / "w.pt")  # the saved file loads


def test_target_crops_are_centred_on_the_target_type():
    from sitl.vision.training import _sample_crop

    img = np.full((360, 640, 3), 90, np.uint8)
    # an A at the left, an E at the right (class cx cy w h, normalised)
    lab = np.array([[0, 0.1, 0.5, 0.03, 0.03], [4, 0.9, 0.5, 0.03, 0.03]], np.float32)
    rng = np.random.default_rng(1)
    kept = {0: 0, 4: 0}
    for _ in range(60):
        _, _, cls = _sample_crop(img, lab, TrainConfig(p_object_crop=1.0, p_target_crop=1.0),
                                 rng)
        for c in cls:
            kept[int(c)] += 1
    assert kept[4] == 60 and kept[0] == 0  # 256 px wide crops: never both, always the E
    rng = np.random.default_rng(1)
    seen = [int(c) for _ in range(60) for c in _sample_crop(
        img, lab, TrainConfig(p_object_crop=1.0), rng)[2]]
    assert 15 < seen.count(0) < 45  # without the option: either vessel


def test_photometric_augmentation_is_seeded_and_in_range():
    from sitl.vision.training import _photometric

    crop = np.random.default_rng(0).uniform(0, 255, (192, 256, 3)).astype(np.float32)
    a = _photometric(crop, np.random.default_rng(5))
    b = _photometric(crop, np.random.default_rng(5))
    assert a.dtype == np.float32 and a.shape == crop.shape
    assert np.array_equal(a, b) and 0 <= a.min() and a.max() <= 255
    assert np.abs(a - crop).mean() > 3.0  # it changes the light
    noise = np.diff(_photometric(np.full_like(crop, 128), np.random.default_rng(2)), axis=1)
    assert (noise.std(axis=(0, 1)) > 0.1).all()  # sensor noise on every channel


def test_hue_shift_rotates_the_crops_colours_and_off_draws_nothing():
    from sitl.vision.training import _hue_shift, _sample_crop

    # a turquoise-ish sea pixel: rotated by -30 degrees its hue drops by 30, value kept
    sea = np.full((4, 4, 3), (40.0, 150.0, 160.0), np.float32)
    out = _hue_shift(sea, -30.0, 1.0)
    h0 = cv2.cvtColor(sea / 255.0, cv2.COLOR_RGB2HSV)[0, 0]
    h1 = cv2.cvtColor(out / 255.0, cv2.COLOR_RGB2HSV)[0, 0]
    assert h1[0] == pytest.approx(h0[0] - 30.0, abs=0.5)
    assert h1[2] == pytest.approx(h0[2], abs=1e-3) and 0 <= out.min() and out.max() <= 255
    img = np.random.default_rng(3).integers(0, 255, (360, 640, 3), np.uint8)
    lab = np.array([[4, 0.5, 0.5, 0.05, 0.05]], np.float32)
    r0, r1 = np.random.default_rng(9), np.random.default_rng(9)
    a = _sample_crop(img, lab, TrainConfig(), r0)[0]
    b = _sample_crop(img, lab, TrainConfig(hue_shift_deg=0.0), r1)[0]
    assert np.array_equal(a, b) and r0.random() == r1.random()  # the shipped recipe's draws


def test_target_weight_scales_only_the_target_channel():
    from sitl.vision.training import centernet_loss

    TARGET_CLASS = TrainConfig().target_class  # E
    assert TARGET_CLASS == 4
    with pytest.raises(ValueError, match="target_type"):
        TrainConfig(target_type="X")

    boxes = np.array([[40.0, 60.0, 72.0, 80.0]])
    heat, size, off, mask = (torch.from_numpy(a)[None] for a in
                             make_targets(boxes, np.array([TARGET_CLASS]), 128, 256))
    hm = torch.full((1, 7, 16, 32), -4.0)
    out = (hm, size.clone(), off.clone())
    w = torch.ones(7)
    w[TARGET_CLASS] = 2.0
    w_other = torch.ones(7)
    w_other[0] = 2.0
    base, _ = centernet_loss(out, heat, size, off, mask)
    heavy, _ = centernet_loss(out, heat, size, off, mask, class_weight=w)
    other, _ = centernet_loss(out, heat, size, off, mask, class_weight=w_other)
    assert heavy > 1.5 * base  # the missed E peak dominates the loss
    assert other < 1.2 * base


def test_shipped_weights_small_and_load_safely():
    assert WEIGHTS_FILE.exists() and WEIGHTS_FILE.stat().st_size <= 10 * 2 ** 20
    sd = torch.load(WEIGHTS_FILE, map_location="cpu", weights_only=True)
    VesselNet().load_state_dict(sd["model"])


# Bounds on the suite's seeded sets (300 frames of the shipped styles, 150 of the held-out
# style). ACCEPT is the acceptance, slightly lowered for the small sets: the full
# figures are E recall at precision >= 0.98 of 0.99 on >= 2000 frames and held-out E recall
# of 0.95 (docs/detector.md: 0.990 on 2000 frames, 0.992 on 5000, dusk 0.981 on 500).
# REGRESSION is what the shipped weights do here at the operating score, less a margin: a
# worse weights file or decoder fails it (the bottom-padding fault gave E recall 0.957).
ACCEPT = {"e_recall_at_p98": 0.95, "map50": 0.90, "heldout_e_recall": 0.92}
REGRESS = {"e_recall": 0.97, "e_precision": 0.93, "map50": 0.93,  # measured 0.989, 0.948, 0.951
           "heldout_e_recall": 0.92}  # measured 0.975


def _eval_json(*extra):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        # One torch thread: two on a busy 2-core machine run several times slower.
        assert main(["detector", "eval", *extra, "--threads", "1", "--json"]) == 0
    return json.loads(buf.getvalue().strip().splitlines()[-1])


# The accuracy checks evaluate 450 frames (about a minute, most of it the detector): they are
# acceptance checks (`pytest -m acceptance`), run by `make test` but not by the unit tests
# (`pytest -m "not sitl and not acceptance"`). Their frames are rendered once and kept in the
# pytest cache (conftest.py `frame_cache`), keyed by what the frames depend on; the missing
# ones are rendered first by two processes (`--workers 2`).
@pytest.fixture(scope="module")
def shipped_eval(tmp_path_factory, frame_cache):
    png = tmp_path_factory.mktemp("eval") / "cm.png"
    return _eval_json("--n", "300", "--seed", "424242", "--png", str(png),
                      "--cache", str(frame_cache), "--workers", "2")


@pytest.fixture(scope="module")
def heldout_eval(tmp_path_factory, frame_cache):
    from sitl.vision.renderer import HELDOUT_STYLE_DIR

    png = tmp_path_factory.mktemp("held") / "cm.png"
    return _eval_json("--n", "150", "--seed", "99", "--style",
                      str(HELDOUT_STYLE_DIR / "dusk.toml"), "--png", str(png),
                      "--cache", str(frame_cache), "--workers", "2")


def test_eval_output_shape(tmp_path):
    png = tmp_path / "cm.png"
    r = _eval_json("--n", "6", "--seed", "424242", "--png", str(png))
    assert png.stat().st_size > 1000 and r["frames"] == 6
    assert len(r["confusion"]) == 8 and all(len(row) == 8 for row in r["confusion"])
    assert set(r["recall"]) == set(CLASS_NAMES) and r["latency_ms"] > 0
    assert sum(map(sum, r["confusion"])) >= sum(r["n_gt"].values()) > 0


@pytest.mark.acceptance
def test_shipped_weights_regression(shipped_eval, heldout_eval):
    r = shipped_eval
    assert r["frames"] == 300
    assert r["recall"]["E"] >= REGRESS["e_recall"]
    assert r["precision"]["E"] >= REGRESS["e_precision"]
    assert r["map50"] >= REGRESS["map50"]
    assert heldout_eval["styles"] == ["dusk"]
    assert heldout_eval["recall"]["E"] >= REGRESS["heldout_e_recall"]


@pytest.mark.acceptance
def test_shipped_weights_acceptance(shipped_eval):
    r = shipped_eval
    assert r["recall_at_p98"]["E"] >= ACCEPT["e_recall_at_p98"]  # measured 0.967
    assert r["map50"] >= ACCEPT["map50"]


@pytest.mark.acceptance
def test_heldout_style_acceptance(heldout_eval):
    assert heldout_eval["recall"]["E"] >= ACCEPT["heldout_e_recall"]


def test_footprint_file_and_rule():
    fp = load_footprint(FOOTPRINT_FILE)
    assert fp.height_m == 100.0 and 50.0 <= fp.width_m <= 600.0 and 50.0 <= fp.length_m <= 800.0
    xs = np.arange(-100.0, 101.0, 25.0)
    ys = np.arange(50.0, 301.0, 25.0)
    pd = np.zeros((len(ys), len(xs)))
    pd[2:8, 2:7] = 1.0  # 5 columns (125 m) x 6 rows (150 m), centred on the track
    f = effective_footprint(xs, ys, pd, 0.9, 100.0)
    assert (f.width_m, f.length_m, f.near_m) == (125.0, 150.0, 87.5)


def test_batch_of_frames_of_different_sizes_is_refused():
    det = Detector(score_thr=0.3)
    frames = [np.zeros((360, 640, 3), np.uint8), np.zeros((355, 640, 3), np.uint8)]
    with pytest.raises(ValueError, match="different sizes"):
        det.detect_batch(frames)
