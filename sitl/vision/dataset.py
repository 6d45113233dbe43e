"""Synthetic, exactly annotated camera views for training and testing the vessel detector.

:func:`sample_view` draws what a fixed-wing at 60-150 m sees while searching: random heading,
level flight or a bank up to 30°, small pitch, 0-4 vessels of random type, heading and speed
placed on the sea inside the camera's view and within ``max_range_m`` (slant) of it, and its
scene: a per-frame perturbation of one of the scene styles given, or, given
:class:`~sitl.vision.scene_random.SceneRanges` instead, a scene drawn whole from their
continuous ranges (:func:`~sitl.vision.scene_random.random_style`). :func:`write_yolo_dataset`
renders many such views into a YOLO-format tree::

    DIR/images/{train,val,test}/000123.jpg
    DIR/labels/{train,val,test}/000123.txt   # class cx cy w h, normalised to [0, 1]
    DIR/data.yaml                            # paths, nc = 7, names A..G
    DIR/meta.jsonl                           # per image: split, style, pose, vessels

Frame ``i`` depends only on ``(seed, i)`` (its generator is ``default_rng([seed, i])``), so a
dataset is bit-for-bit repeatable, and any slice of it can be rendered alone. That also makes
frames worth keeping: :func:`cached_frames` keeps them losslessly under a key of everything they
depend on, so evaluating another weights file (or re-running the test suite) reads them back
instead of rendering them again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import platform
import shutil
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import cv2
import msgspec
import numpy as np

from companion.camera_model import CameraConfig, pixel_to_ground
from sitl.vision.renderer import (
    RENDER_CAMERA,
    RenderResult,
    SceneStyle,
    perturb_style,
    render_frame,
)
from sitl.vision.scene_random import SceneRanges, random_style
from sitl.world.vessels import TYPE_LETTERS, VESSEL_TYPES, Vessel, sample_appearance

log = logging.getLogger(__name__)

__all__ = [
    "Scenes",
    "scenes_name",
    "View",
    "sample_view",
    "render_view",
    "frame",
    "yolo_lines",
    "write_yolo_dataset",
    "fill_frame_cache",
    "SPLITS",
    "renderer_fingerprint",
    "frame_cache_dir",
    "prune_frame_cache",
    "cached_frames",
]

SPLITS: tuple[tuple[str, float], ...] = (("train", 0.8), ("val", 0.1), ("test", 0.1))

#: Where a frame's scene comes from: fixed styles (each frame perturbs one of them) or the
#: continuous ranges of random scenes.
Scenes = Sequence[SceneStyle] | SceneRanges


def scenes_name(scenes: Scenes) -> str:
    """How a dataset or a test set names its scenes (``random`` or the styles' names)."""
    if isinstance(scenes, SceneRanges):
        return "random scenes"
    return ", ".join(s.name for s in scenes)


class View(msgspec.Struct):
    """One camera view: vehicle pose (ENU position, roll, pitch, yaw [rad]), vessels, style."""

    position: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    vessels: list[Vessel]
    style: SceneStyle
    time_s: float = 0.0


def sample_view(
    rng: np.random.Generator,
    styles: Scenes,
    camera: CameraConfig = RENDER_CAMERA,
    height_range: tuple[float, float] = (60.0, 150.0),
    max_range_m: float = 420.0,
    p_empty: float = 0.08,
) -> View:
    """Draw a random search view (see module docstring).

    With fixed styles the generator's draws are what they have always been (the shipped
    detector's frames and the pinned ones stay bit for bit); random scenes draw the scene in
    their place."""
    h = rng.uniform(*height_range)
    if rng.random() < 0.5:
        roll = rng.normal(0.0, math.radians(4.0))
    else:
        roll = rng.uniform(-math.radians(30.0), math.radians(30.0))
    pitch = rng.normal(math.radians(2.0), math.radians(3.0))
    yaw = rng.uniform(0.0, 2 * math.pi)
    pos = np.array([rng.uniform(-1000, 1000), rng.uniform(-1000, 1000), h])
    if isinstance(styles, SceneRanges):
        style = random_style(rng, styles)
    else:
        style = perturb_style(styles[int(rng.integers(len(styles)))], rng)
    vessels: list[Vessel] = []
    n = 0 if rng.random() < p_empty else int(rng.choice([1, 2, 3, 4], p=[0.35, 0.3, 0.2, 0.15]))
    for _ in range(n):
        letter = TYPE_LETTERS[int(rng.integers(7))]
        t = VESSEL_TYPES[letter]
        for _try in range(40):
            u = rng.uniform(0.02, 0.98) * camera.width
            v = rng.uniform(0.0, 1.0) * camera.height
            g = pixel_to_ground(u, v, pos, roll, pitch, yaw, camera=camera)
            if not np.isfinite(g).all() or np.linalg.norm(g - pos) > max_range_m:
                continue
            if any(math.hypot(g[0] - o.x, g[1] - o.y)
                   < 0.5 * (t.length_m + VESSEL_TYPES[o.letter].length_m) + 4.0 for o in vessels):
                continue
            vessels.append(Vessel(letter=letter, x=float(g[0]), y=float(g[1]),
                                  heading=float(rng.uniform(0, 2 * math.pi)),
                                  speed=float(rng.uniform(0.0, t.speed_max_mps)),
                                  appearance=sample_appearance(letter, rng)))
            break
    return View((float(pos[0]), float(pos[1]), float(pos[2])), float(roll), float(pitch),
                float(yaw), vessels, style, float(rng.uniform(0, 100)))


def render_view(view: View, rng: np.random.Generator,
                camera: CameraConfig = RENDER_CAMERA) -> RenderResult:
    """Render a :class:`View` with the renderer."""
    return render_frame(np.asarray(view.position), view.roll, view.pitch, view.yaw, view.vessels,
                        view.style, rng, camera, view.time_s)


def frame(i: int, seed: int, styles: Scenes,
          camera: CameraConfig = RENDER_CAMERA) -> tuple[View, RenderResult]:
    """Frame ``i`` of the dataset with seed ``seed``: its view and render."""
    rng = np.random.default_rng([seed, i])
    view = sample_view(rng, styles, camera)
    return view, render_view(view, rng, camera)


def yolo_lines(res: RenderResult) -> list[str]:
    """YOLO label lines ``class cx cy w h`` (normalised) of a render."""
    H, W = res.image.shape[:2]
    out = []
    for a in res.annotations:
        cx, cy = (a.x0 + a.x1) / 2 / W, (a.y0 + a.y1) / 2 / H
        out.append(f"{a.class_id} {cx:.6f} {cy:.6f} {(a.x1 - a.x0) / W:.6f} "
                   f"{(a.y1 - a.y0) / H:.6f}")
    return out


def _split_of(i: int, n: int) -> str:
    acc = 0.0
    for name, frac in SPLITS:
        acc += frac
        if i < round(acc * n):
            return name
    return SPLITS[-1][0]


def _render_one(args: tuple[int, int, int, Scenes, str]) -> str:
    i, n, seed, styles, out = args
    view, res = frame(i, seed, styles)
    split = _split_of(i, n)
    root = Path(out)
    cv2.imwrite(str(root / "images" / split / f"{i:06d}.jpg"), res.image,
                [cv2.IMWRITE_JPEG_QUALITY, 93])
    (root / "labels" / split / f"{i:06d}.txt").write_text(
        "".join(line + "\n" for line in yolo_lines(res)))
    meta = {"i": i, "split": split, "style": view.style.name,
            "position": view.position, "roll": view.roll, "pitch": view.pitch, "yaw": view.yaw,
            "vessels": [{"type": v.letter, "x": v.x, "y": v.y, "heading": v.heading,
                         "speed": v.speed} for v in view.vessels],
            "boxes": [[a.letter, a.x0, a.y0, a.x1, a.y1] for a in res.annotations]}
    if isinstance(styles, SceneRanges):  # a drawn scene has no file to look it up in
        meta["scene"] = msgspec.to_builtins(view.style)
    return json.dumps(meta)


def write_yolo_dataset(
    out: str | Path,
    n: int,
    styles: Scenes,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Render ``n`` frames into a YOLO dataset at ``out`` (80/10/10 % train/val/test by index).

    ``progress`` is called with the number of frames finished after each frame.
    """
    root = Path(out)
    for split, _ in SPLITS:
        (root / "images" / split).mkdir(parents=True, exist_ok=True)
        (root / "labels" / split).mkdir(parents=True, exist_ok=True)
    scenes = styles if isinstance(styles, SceneRanges) else list(styles)
    jobs = [(i, n, seed, scenes, str(root)) for i in range(n)]
    metas: list[str] = []
    for k, m in enumerate(_map_jobs(_render_one, jobs, workers), 1):
        metas.append(m)
        if progress:
            progress(k)
    (root / "meta.jsonl").write_text("".join(m + "\n" for m in metas))
    names = "\n".join(f"  {k}: {c}" for k, c in enumerate(TYPE_LETTERS))
    (root / "data.yaml").write_text(
        f"# Albatross synthetic vessel dataset: {n} frames, seed {seed}, "
        f"{_scenes_label(styles)}\n"
        f"path: {root.resolve()}\ntrain: images/train\nval: images/val\ntest: images/test\n"
        f"nc: {len(TYPE_LETTERS)}\nnames:\n{names}\n")
    return root


def _scenes_label(scenes: Scenes) -> str:
    label = scenes_name(scenes)
    return label if isinstance(scenes, SceneRanges) else f"styles {label}"


#: Prefix of the directories :func:`cached_frames` keeps frames in, one per renderer version.
CACHE_PREFIX = "render-"


def renderer_fingerprint() -> str:
    """A digest of what seeded frames depend on besides their seed and styles: the source of
    the modules that sample and draw them, the vessel types' data, the render camera, and the
    NumPy and OpenCV builds (their float32 kernels differ in the last bit between versions).

    Any edit of those modules changes it (a docstring edit too: a spurious miss re-renders, a
    spurious hit would evaluate old frames)."""
    h = hashlib.sha256()
    for fn in (render_frame, sample_view, random_style, sample_appearance, pixel_to_ground):
        h.update(Path(sys.modules[fn.__module__].__file__).read_bytes())
    h.update(msgspec.json.encode([VESSEL_TYPES, RENDER_CAMERA]))
    h.update(f"numpy {np.__version__}; opencv {cv2.__version__}; {platform.machine()}".encode())
    return h.hexdigest()[:16]


def frame_cache_dir(cache: str | Path, seed: int, styles: Scenes) -> Path:
    """Where :func:`cached_frames` keeps the frames of ``(seed, styles)`` under ``cache``:
    ``render-<renderer fingerprint>/s<seed>-<digest of the styles' values>`` (of the ranges'
    values, tagged, for random scenes)."""
    if isinstance(styles, SceneRanges):
        blob = b"random:" + msgspec.json.encode(styles)
    else:
        blob = msgspec.json.encode(list(styles))
    styles_key = hashlib.sha256(blob).hexdigest()[:12]
    return Path(cache) / f"{CACHE_PREFIX}{renderer_fingerprint()}" / f"s{seed}-{styles_key}"


def prune_frame_cache(cache: str | Path) -> list[Path]:
    """Delete the frames under ``cache`` that another renderer version wrote (they can never be
    read again); returns the directories removed."""
    keep = f"{CACHE_PREFIX}{renderer_fingerprint()}"
    gone = [d for d in Path(cache).glob(f"{CACHE_PREFIX}*") if d.is_dir() and d.name != keep]
    for d in gone:
        shutil.rmtree(d, ignore_errors=True)
    return gone


def _rendered_rows(i: int, seed: int, styles: Scenes
                   ) -> tuple[np.ndarray, list[list[float]]]:
    _, res = frame(i, seed, styles)
    rows = [[float(a.x0), float(a.y0), float(a.x1), float(a.y1), a.class_id]
            for a in res.annotations]
    return res.image, rows


def _read_cached(d: Path, i: int) -> tuple[np.ndarray, list[list[float]]] | None:
    img_p, rows_p = d / f"{i:06d}.png", d / f"{i:06d}.json"
    if not rows_p.exists():  # written last: present means the image is complete
        return None
    img = cv2.imread(str(img_p), cv2.IMREAD_COLOR)
    return None if img is None else (img, json.loads(rows_p.read_text()))


def _write_cached(d: Path, i: int, img: np.ndarray, rows: list[list[float]]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    for name, data in ((f"{i:06d}.png", cv2.imencode(".png", img)[1].tobytes()),
                       (f"{i:06d}.json", json.dumps(rows).encode())):
        tmp = d / f".{name}.{os.getpid()}"
        tmp.write_bytes(data)
        os.replace(tmp, d / name)  # whole or absent, even if the run is interrupted


def _cache_one(args: tuple[str, int, int, Scenes]) -> None:
    d, i, seed, styles = args
    _write_cached(Path(d), i, *_rendered_rows(i, seed, styles))


def fill_frame_cache(n: int, seed: int, styles: Scenes, cache: str | Path,
                     workers: int = 2) -> int:
    """Render the frames ``0 .. n-1`` of ``(seed, styles)`` missing from ``cache`` with
    ``workers`` processes (what :func:`cached_frames` then reads back, bit for bit the frames
    it would render itself: each frame depends on its index, seed and styles alone); returns
    how many were rendered."""
    d = frame_cache_dir(cache, seed, styles)
    todo = [i for i in range(n) if not (d / f"{i:06d}.json").exists()]
    if not todo:
        return 0
    jobs = [(str(d), i, seed, styles if isinstance(styles, SceneRanges) else list(styles))
            for i in todo]
    for _ in _map_jobs(_cache_one, jobs, workers):
        pass
    return len(todo)


def _map_jobs(fn: Callable, jobs: list, workers: int) -> Iterator:
    """``fn`` over ``jobs``, in order: in ``workers`` spawned processes when more than one
    (and more than one job), else here."""
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            yield from pool.imap(fn, jobs, chunksize=8)
    else:
        yield from map(fn, jobs)


def cached_frames(n: int, seed: int, styles: Scenes,
                  cache: str | Path | None = None
                  ) -> Iterator[tuple[np.ndarray, np.ndarray, list[int]]]:
    """Frames ``0 .. n-1`` of ``(seed, styles)`` as (BGR image, true boxes (k, 4) x0 y0 x1 y1,
    true classes), what :func:`sitl.vision.training.evaluate` reads.

    With ``cache``, each frame is kept losslessly (PNG and JSON) in :func:`frame_cache_dir` and
    read back instead of rendered. The key covers what the frames depend on; as a guard against
    anything it misses, the first frame read back is also rendered afresh and compared bit for
    bit, and on a difference the directory is rebuilt (a stale cache never feeds old frames).
    """
    d = frame_cache_dir(cache, seed, styles) if cache is not None else None
    checked = False
    for i in range(n):
        got = _read_cached(d, i) if d is not None else None
        if got is not None and not checked:
            checked = True
            fresh = _rendered_rows(i, seed, styles)
            if not (np.array_equal(fresh[0], got[0]) and fresh[1] == got[1]):
                log.warning("%s: cached frame %d differs from a fresh render; rendering the "
                            "set again", d, i)
                shutil.rmtree(d, ignore_errors=True)
                _write_cached(d, i, *fresh)
                got = fresh
        if got is None:
            got = _rendered_rows(i, seed, styles)
            if d is not None:
                _write_cached(d, i, *got)
        img, rows = got
        yield (img, np.array([r[:4] for r in rows], float).reshape(-1, 4),
               [int(r[4]) for r in rows])
