import json
import math
from pathlib import Path

import numpy as np

from albatross.cli import main
from sitl.vision.dataset import frame, sample_view, write_yolo_dataset, yolo_lines
from sitl.vision.renderer import RENDER_CAMERA, shipped_styles


def test_views_are_fixed_wing_search_views():
    styles = shipped_styles()
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = sample_view(rng, styles)
        assert 60.0 <= v.position[2] <= 150.0
        assert abs(v.roll) <= math.radians(30.0) + 0.1
        for s in v.vessels:
            assert math.dist((s.x, s.y, 0.0), v.position) <= 420.0 + 1e-6


def test_frames_are_repeatable_and_labels_normalised():
    styles = shipped_styles()
    _, a = frame(3, 11, styles)
    _, b = frame(3, 11, styles)
    assert np.array_equal(a.image, b.image) and yolo_lines(a) == yolo_lines(b)
    for i in range(8):
        _, r = frame(i, 11, styles)
        for line in yolo_lines(r):
            c, cx, cy, w, h = line.split()
            assert 0 <= int(c) <= 6
            assert all(0.0 <= float(x) <= 1.0 for x in (cx, cy, w, h))


def test_yolo_tree(tmp_path):
    root = write_yolo_dataset(tmp_path / "ds", 20, shipped_styles()[:2], seed=4)
    imgs = {s: sorted((root / "images" / s).glob("*.jpg")) for s in ("train", "val", "test")}
    assert [len(imgs[s]) for s in ("train", "val", "test")] == [16, 2, 2]
    for s, files in imgs.items():
        for f in files:
            assert (root / "labels" / s / (f.stem + ".txt")).exists()
    y = (root / "data.yaml").read_text()
    assert "nc: 7" in y and "train: images/train" in y and "6: G" in y
    meta = [json.loads(x) for x in (root / "meta.jsonl").read_text().splitlines()]
    assert len(meta) == 20 and meta[0]["split"] == "train"
    n_boxes = sum(len(m["boxes"]) for m in meta)
    n_lines = sum(len(p.read_text().splitlines()) for p in root.glob("labels/*/*.txt"))
    assert n_boxes == n_lines > 0


def test_dataset_cli_json(tmp_path, capsys):
    assert main(["dataset", "--n", "4", "--out", str(tmp_path / "d"), "--seed", "2",
                 "--json"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    d = json.loads(last)
    assert d["n"] == 4 and len(list((tmp_path / "d").glob("images/*/*.jpg"))) == 4
    img = (tmp_path / "d" / "images" / "train" / "000000.jpg")
    import cv2

    assert cv2.imread(str(img)).shape == (RENDER_CAMERA.height, RENDER_CAMERA.width, 3)


def test_cached_frames_are_the_rendered_ones_and_read_back(tmp_path, monkeypatch):
    import sitl.vision.dataset as ds

    styles = shipped_styles()[:2]
    fresh = list(ds.cached_frames(3, 21, styles))
    renders = []
    real = ds.frame
    monkeypatch.setattr(ds, "frame", lambda *a, **k: renders.append(a[0]) or real(*a, **k))
    first = list(ds.cached_frames(3, 21, styles, tmp_path))
    again = list(ds.cached_frames(3, 21, styles, tmp_path))
    assert renders == [0, 1, 2, 0]  # read back; frame 0 rendered once more to check the cache
    for a, b, c in zip(fresh, first, again, strict=True):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[0], c[0])
        assert np.array_equal(a[1], c[1]) and a[2] == b[2] == c[2]
    assert sum(len(f[2]) for f in fresh) > 0


def test_a_cache_filled_by_two_processes_holds_the_frames_rendered_here(tmp_path):
    import sitl.vision.dataset as ds

    styles = shipped_styles()[:2]
    fresh = list(ds.cached_frames(4, 21, styles))
    assert ds.fill_frame_cache(4, 21, styles, tmp_path, workers=2) == 4
    assert ds.fill_frame_cache(4, 21, styles, tmp_path, workers=2) == 0  # nothing missing
    d = ds.frame_cache_dir(tmp_path, 21, styles)
    for i, (img, boxes, classes) in enumerate(fresh):
        got = ds._read_cached(d, i)
        assert got is not None and np.array_equal(got[0], img)
        assert [r[4] for r in got[1]] == classes
        assert np.array_equal(np.array([r[:4] for r in got[1]]).reshape(-1, 4), boxes)


def test_eval_workers_need_the_frame_cache(capsys):
    import pytest

    with pytest.raises(SystemExit, match="--cache"):
        main(["detector", "eval", "--n", "2", "--workers", "2"])


def test_a_stale_frame_cache_is_rendered_again(tmp_path, caplog):
    import cv2

    import sitl.vision.dataset as ds

    styles = shipped_styles()[:1]
    want = list(ds.cached_frames(2, 4, styles, tmp_path))
    d = ds.frame_cache_dir(tmp_path, 4, styles)
    img = cv2.imread(str(d / "000000.png"))
    img[0, 0] ^= 1  # what a renderer change the key missed would leave behind
    cv2.imwrite(str(d / "000000.png"), img)
    got = list(ds.cached_frames(2, 4, styles, tmp_path))
    assert "differs from a fresh render" in caplog.text
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(want, got, strict=True))
    assert np.array_equal(cv2.imread(str(d / "000000.png")), want[0][0])  # cache mended


def test_frame_cache_key_follows_what_frames_depend_on(tmp_path, monkeypatch):
    import msgspec

    import sitl.vision.dataset as ds
    import sitl.vision.renderer as renderer

    styles = shipped_styles()[:2]
    key = ds.frame_cache_dir(tmp_path, 4, styles)
    assert ds.frame_cache_dir(tmp_path, 4, styles) == key
    assert ds.frame_cache_dir(tmp_path, 5, styles) != key
    hazier = [msgspec.structs.replace(styles[0], haze=styles[0].haze + 0.1), styles[1]]
    assert ds.frame_cache_dir(tmp_path, 4, hazier) != key  # same name, other values
    edited = tmp_path / "renderer.py"
    edited.write_bytes(Path(renderer.__file__).read_bytes() + b"\n# an edit\n")
    monkeypatch.setattr(renderer, "__file__", str(edited))
    assert ds.frame_cache_dir(tmp_path, 4, styles) != key  # the renderer's code changed
    (tmp_path / "render-old").mkdir()
    assert ds.prune_frame_cache(tmp_path) == [tmp_path / "render-old"]
    assert not (tmp_path / "render-old").exists()
