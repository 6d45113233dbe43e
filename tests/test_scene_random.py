"""Continuous scene randomisation (sitl/vision/scene_random.py) and the held-out evaluation's
figures (sitl/vision/heldout_eval.py): seeded draws inside their ranges, never near a
held-out style, frames that render, and the target's recall and precision counted right."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest

from albatross.config import ConfigError
from sitl.vision.dataset import frame, frame_cache_dir, sample_view, write_yolo_dataset
from sitl.vision.heldout_eval import (
    TRAINING_DATA_SEED,
    evaluation_sets,
    target_figures,
)
from sitl.vision.renderer import RENDER_CAMERA, heldout_styles, shipped_styles
from sitl.vision.scene_random import (
    MARGIN,
    MIN_KEYS_OUTSIDE,
    RANDOM_SCENE_NAME,
    SCENE_RANGES_FILE,
    SceneRanges,
    default_scene_ranges,
    load_scene_ranges,
    outside_keys,
    random_style,
    scene_features,
)

RANGES = default_scene_ranges()


def _draws(n: int, seed: int = 0) -> list:
    return [random_style(np.random.default_rng([seed, i]), RANGES) for i in range(n)]


def test_draws_are_seeded_and_reproducible():
    a = random_style(np.random.default_rng(5), RANGES)
    assert a == random_style(np.random.default_rng(5), RANGES)
    assert a != random_style(np.random.default_rng(6), RANGES)
    assert a.name == RANDOM_SCENE_NAME
    views = [sample_view(np.random.default_rng([3, 1]), RANGES) for _ in range(2)]
    assert msgspec.to_builtins(views[0]) == msgspec.to_builtins(views[1])


def test_the_ranges_hold_every_training_style():
    for s in shipped_styles():
        assert outside_keys(s, RANGES) == {}, s.name


def test_each_heldout_style_lies_outside_the_ranges():
    held = {s.name: s for s in heldout_styles()}
    assert set(held) == {"dusk", "tropical"}
    for name, s in held.items():
        out = outside_keys(s, RANGES, MARGIN)
        assert len(out) >= MIN_KEYS_OUTSIDE, (name, out)
    assert {"sun_elevation_deg", "horizon_saturation"} <= set(outside_keys(held["dusk"], RANGES,
                                                                           MARGIN))
    assert {"sun_elevation_deg", "sea_hue_deg", "sea_value"} <= set(
        outside_keys(held["tropical"], RANGES, MARGIN))


def test_draws_lie_in_the_ranges_and_never_near_a_heldout_style():
    draws = _draws(1500)
    widths = {k: max(hi - lo for lo, hi in ivs) for k, ivs in RANGES.intervals().items()}
    held = [(s.name, scene_features(s)) for s in heldout_styles()]
    for d in draws:
        assert outside_keys(d, RANGES, 1e-9) == {}
        f = scene_features(d)
        assert all(math.isfinite(v) or k.endswith("_hue_deg") for k, v in f.items())
        for name, h in held:
            far = [k for k in widths if math.isfinite(f[k]) and math.isfinite(h[k])
                   and abs(f[k] - h[k]) > MARGIN * widths[k]]
            assert len(far) >= MIN_KEYS_OUTSIDE, (name, d)
    # and the draws do spread over the ranges, not sit in a corner of them
    elev = np.array([d.sun_elevation_deg for d in draws])
    lo, hi = RANGES.sun_elevation_deg
    assert elev.min() < lo + 0.05 * (hi - lo) and elev.max() > hi - 0.05 * (hi - lo)
    hues = np.array([scene_features(d)["horizon_hue_deg"] for d in draws])
    warm = np.mean(hues[np.isfinite(hues)] < 90)  # a grey horizon has no hue
    assert abs(warm - RANGES.p_warm_horizon) < 0.05


def test_ranges_that_come_near_a_heldout_style_are_refused(tmp_path):
    raw = msgspec.to_builtins(RANGES)
    wide = {**raw, "sun_elevation_deg": [0.0, 90.0], "horizon_saturation": [0.0, 1.0],
            "sun_saturation": [0.0, 1.0], "cloud_saturation": [0.0, 1.0],
            "cloud_hue_deg": [0.0, 360.0]}
    p = tmp_path / "wide.toml"
    p.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in wide.items()))
    with pytest.raises(ConfigError, match=r"wide\.toml: .*held-out style 'dusk'"):
        load_scene_ranges(p)
    p.write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in
                         {**raw, "haze": [2.0, 0.2]}.items()))
    with pytest.raises(ConfigError, match=r"haze: a range is .* got \[2, 0.2\]"):
        load_scene_ranges(p)
    assert load_scene_ranges(SCENE_RANGES_FILE) == RANGES


@pytest.mark.parametrize("end", [0, 1], ids=["low", "high"])
def test_a_random_scene_at_the_ranges_ends_renders_a_valid_frame(end):
    # every range pinned to one end: the darkest, calmest corner and the brightest, roughest
    corner = {k: (v[end], v[end]) for k, v in msgspec.to_builtins(RANGES).items()
              if isinstance(v, list)}
    ranges = msgspec.structs.replace(RANGES, **corner)
    assert isinstance(ranges, SceneRanges)
    for i in range(3):
        view, res = frame(i, 11, ranges)
        assert res.image.shape == (RENDER_CAMERA.height, RENDER_CAMERA.width, 3)
        assert res.image.dtype == np.uint8 and res.image.std() > 3
        assert all(math.isfinite(float(x)) for x in msgspec.to_builtins(view.style).values()
                   if isinstance(x, float))
        for a in res.annotations:
            assert 0 <= a.x0 < a.x1 <= RENDER_CAMERA.width
            assert 0 <= a.y0 < a.y1 <= RENDER_CAMERA.height


def test_a_dataset_of_random_scenes(tmp_path):
    root = write_yolo_dataset(tmp_path / "ds", 4, RANGES, seed=3)
    metas = [json.loads(x) for x in (root / "meta.jsonl").read_text().splitlines()]
    assert [m["style"] for m in metas] == [RANDOM_SCENE_NAME] * 4
    assert metas[0]["scene"]["sun_elevation_deg"] == frame(0, 3, RANGES)[0].style.sun_elevation_deg
    assert "random scenes" in (root / "data.yaml").read_text()
    assert frame_cache_dir(tmp_path, 3, RANGES) != frame_cache_dir(tmp_path, 3, shipped_styles())


def test_target_figures_on_a_hand_made_confusion():
    cm = np.zeros((8, 8), int)  # rows predicted, columns true, 7 = background
    cm[4, 4] = 18   # E called E
    cm[7, 4] = 1    # an E missed
    cm[0, 4] = 1    # an E called A
    cm[4, 3] = 3    # D called E
    cm[3, 3] = 7
    cm[4, 7] = 1    # a sea patch called E
    f = target_figures(cm.tolist())
    assert f["recall"] == pytest.approx(18 / 20)
    assert f["precision"] == pytest.approx(18 / 22)
    assert (f["n_true"], f["n_called"]) == (20, 22)
    assert f["called_target"] == {"A": 0, "B": 0, "C": 0, "D": 3, "E": 18, "F": 0, "G": 0,
                                  "bg": 1}
    assert f["false_target_share"]["D"] == pytest.approx(0.3)
    assert math.isnan(f["false_target_share"]["B"])
    assert math.isnan(target_figures(np.zeros((8, 8), int).tolist())["precision"])
    with pytest.raises(ValueError):
        target_figures([[0] * 7] * 7)


def test_target_figures_agree_with_the_evaluation():
    pytest.importorskip("torch")
    from companion.detector_decode import Box
    from sitl.vision.training import match_frame, summarise

    e, d = 4, 3
    gt = np.array([[10, 10, 50, 40], [100, 100, 140, 130], [200, 50, 260, 90]], float)
    frames = [
        # the two E found, the D called E, one sea patch called E, one weak E call ignored
        match_frame(gt, [e, e, d], [Box(e, 0.9, 10, 10, 50, 40), Box(e, 0.8, 101, 100, 140, 131),
                                    Box(e, 0.7, 200, 50, 260, 90), Box(e, 0.6, 400, 300, 420, 320),
                                    Box(e, 0.1, 500, 10, 520, 30)], conf=0.3),
        # the E missed, the D found
        match_frame(gt[1:], [e, d], [Box(d, 0.9, 200, 50, 260, 90)], conf=0.3),
    ]
    res = summarise(frames)
    f = target_figures(res["confusion"])
    assert f["recall"] == pytest.approx(2 / 3) == pytest.approx(res["per_class"]["E"]["recall"])
    assert f["precision"] == pytest.approx(2 / 4)
    assert f["precision"] == pytest.approx(res["per_class"]["E"]["precision"])
    assert f["called_target"]["D"] == 1 and f["called_target"]["bg"] == 1
    assert f["false_target_share"]["D"] == pytest.approx(0.5)


def test_evaluation_sets_are_the_heldout_styles_and_the_shipped_ones():
    sets = evaluation_sets(n_heldout=300, n_shipped=2000)
    assert [s.name for s in sets] == ["dusk", "tropical", "shipped styles"]
    assert [s.kind for s in sets] == ["heldout", "heldout", "shipped"]
    assert all(s.seed != TRAINING_DATA_SEED for s in sets)
    assert sets[0].n == sets[1].n == 300 and sets[0].seed == sets[1].seed
    assert [s.name for s in sets[2].styles] == [s.name for s in shipped_styles()]
    assert len(evaluation_sets(n_shipped=0)) == 2
    with pytest.raises(ValueError, match="training data"):
        evaluation_sets(heldout_seed=TRAINING_DATA_SEED)


def test_scene_options_default_to_the_styles():
    from albatross.cli import build_parser

    argv = ["detector", "train"]
    args = build_parser(argv).parse_args(argv)
    assert args.scenes == "styles" and args.scene_ranges == SCENE_RANGES_FILE
    argv = ["dataset", "--out", "x", "--scenes", "random"]
    assert build_parser(argv).parse_args(argv).scenes == "random"
