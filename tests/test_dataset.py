import json
import math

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
