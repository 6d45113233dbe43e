import math

import msgspec
import numpy as np
import pytest

from albatross.config import ConfigError
from companion.camera_model import world_to_pixel
from sitl.vision.renderer import (
    RENDER_CAMERA,
    SceneStyle,
    heldout_styles,
    load_style,
    perturb_style,
    render_frame,
    shipped_styles,
)
from sitl.world.vessels import TYPE_LETTERS, VESSEL_TYPES, Vessel, sample_appearance, vessel_corners

REQUIRED = """sea_color = [20, 60, 90]
sky_color = [70, 130, 210]
sun_elevation_deg = 40.0
sun_azimuth_deg = 100.0
wave_amplitude = 0.5
cloud_cover = 0.4
haze = 0.5
noise_level = 2.0
exposure = 1.0
"""
POS = np.array([0.0, 0.0, 100.0])


def _flat_style() -> SceneStyle:
    s = shipped_styles()[0]
    return msgspec.structs.replace(s, noise_level=0.0, blur_px=0.0, wave_amplitude=0.0,
                                   cloud_cover=0.0, haze=0.0)


def test_vessel_types_are_distinct_and_complete():
    assert tuple(VESSEL_TYPES) == TYPE_LETTERS
    sizes = {k: (t.length_m, t.beam_m, t.height_m) for k, t in VESSEL_TYPES.items()}
    assert len(set(sizes.values())) == 7
    assert all(t.length_m > t.beam_m > 0 and t.height_m > 0 for t in VESSEL_TYPES.values())


def test_shipped_and_heldout_styles_load_and_differ():
    names = [s.name for s in shipped_styles()]
    held = [s.name for s in heldout_styles()]
    assert len(names) >= 4 and held == ["dusk", "tropical"] and not set(held) & set(names)


def test_any_style_with_the_required_keys_renders(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(REQUIRED)
    s = load_style(p)
    assert s.name == "mine"
    v = Vessel("E", 0.0, 250.0, 1.0, 2.0, sample_appearance("E", np.random.default_rng(0)))
    res = render_frame(POS, 0.0, 0.0, 0.0, [v], s, np.random.default_rng(1))
    assert res.image.shape == (RENDER_CAMERA.height, RENDER_CAMERA.width, 3)
    assert res.image.dtype == np.uint8 and res.image.std() > 5
    assert [a.letter for a in res.annotations] == ["E"]


def test_bad_style_key_is_named(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(REQUIRED.replace("haze = 0.5", "haze = 0.5\nhase = 1.0"))
    with pytest.raises(ConfigError, match="hase"):
        load_style(p)
    p.write_text(REQUIRED.replace("cloud_cover = 0.4", "cloud_cover = 1.4"))
    with pytest.raises(ConfigError, match="cloud_cover"):
        load_style(p)
    p.write_text(REQUIRED.replace("exposure = 1.0\n", ""))
    with pytest.raises(ConfigError, match="exposure"):
        load_style(p)


def test_render_is_deterministic_from_the_generator():
    s = shipped_styles()[1]
    v = [Vessel("B", 30.0, 200.0, 0.3, 1.0, sample_appearance("B", np.random.default_rng(2)))]
    a = render_frame(POS, 0.1, 0.0, 0.0, v, s, np.random.default_rng(5)).image
    b = render_frame(POS, 0.1, 0.0, 0.0, v, s, np.random.default_rng(5)).image
    c = render_frame(POS, 0.1, 0.0, 0.0, v, s, np.random.default_rng(6)).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("letter,dist,yaw_off", [("E", 250.0, 0.1), ("G", 400.0, -0.3),
                                                 ("A", 150.0, 0.25)])
def test_box_matches_rendered_pixels_and_projection(letter, dist, yaw_off):
    """The annotated box is where the vessel's pixels are, and its centre is where the camera
    model projects the vessel (within 2 px)."""
    style = _flat_style()
    yaw = 0.7
    app = sample_appearance(letter, np.random.default_rng(3))
    ang = yaw + yaw_off
    v = Vessel(letter, dist * math.sin(ang), dist * math.cos(ang), 2.0, 0.0, app)
    with_v = render_frame(POS, 0.05, 0.02, yaw, [v], style, np.random.default_rng(9))
    without = render_frame(POS, 0.05, 0.02, yaw, [], style, np.random.default_rng(9))
    diff = np.abs(with_v.image.astype(int) - without.image.astype(int)).max(-1) > 12
    ys, xs = np.nonzero(diff)
    (a,) = with_v.annotations
    pix_centre = ((xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2)
    box_centre = ((a.x0 + a.x1) / 2, (a.y0 + a.y1) / 2)
    assert np.allclose(pix_centre, box_centre, atol=2.0)
    uv, _ = world_to_pixel(vessel_corners(v), POS, 0.05, 0.02, yaw, RENDER_CAMERA)
    proj_centre = (uv.min(0) + uv.max(0)) / 2
    assert np.allclose(proj_centre, box_centre, atol=2.0)


def test_banked_aircraft_sees_tilted_horizon():
    style = msgspec.structs.replace(_flat_style(), sky_color=(250.0, 40.0, 40.0),
                                    horizon_color=(250.0, 40.0, 40.0), sea_color=(0.0, 0.0, 200.0),
                                    glint=0.0)
    rng = np.random.default_rng(0)
    level = render_frame(POS, 0.0, 0.0, 0.0, [], style, rng).image
    bank = render_frame(POS, math.radians(25.0), 0.0, 0.0, [], style, rng).image

    def is_sky(px):  # BGR: the sky is pure red; the sea, even reflecting it, keeps its blue
        return px[0] < 70

    row = 100
    assert not is_sky(level[row, 5]) and not is_sky(level[row, -5])
    assert is_sky(bank[row, 5]) and not is_sky(bank[row, -5])  # right wing down: left side up


def test_hidden_or_out_of_view_vessel_is_not_annotated():
    style = _flat_style()
    rng = np.random.default_rng(0)
    behind = Vessel("E", 0.0, -200.0, 0.0, 0.0, sample_appearance("E", rng))
    res = render_frame(POS, 0.0, 0.0, 0.0, [behind], style, rng)
    assert res.annotations == []


# The look of the renderer, pinned: what four seeded frames (every kind of sky and sea the styles
# have: clouds, whitecaps, glint, overcast, the held-out dusk; banked and level, 2-3 vessels each)
# came out as when the shipped detector was trained. Per frame: mean and standard deviation of
# each BGR channel, mean grey level of a 3 × 3 grid of image blocks, and the annotations. The
# detector depends on the look, so a change that moves these has to be a deliberate one.
PINNED = [
    ("choppy", 120.0, 0.35, 0.03, 0.4, [("C", 0.1, 300.0), ("F", -0.35, 450.0)],
     [134.98, 111.53, 80.31], [37.98, 37.54, 43.88],
     [174.8, 155.1, 111.3, 134.6, 92.8, 80.0, 89.0, 74.6, 68.7],
     [("C", 0, 416.394736, 178.628496, 432.259401, 188.125646),
      ("F", 1, 213.601861, 195.30506, 226.310273, 207.758274)]),
    ("morning_glint", 70.0, -0.2, 0.0, 1.4, [("A", 0.0, 180.0), ("E", 0.4, 380.0),
                                             ("G", -0.2, 520.0)],
     [137.46, 128.11, 118.58], [54.55, 65.72, 75.66],
     [177.7, 178.9, 213.8, 145.6, 87.6, 114.3, 94.9, 64.5, 74.7],
     [("A", 0, 280.565562, 182.262813, 294.583176, 189.404152),
      ("E", 1, 478.868373, 138.275608, 491.382278, 146.151897),
      ("G", 2, 193.170554, 49.301549, 235.347436, 64.427258)]),
    ("overcast", 150.0, 0.0, -0.05, 3.5, [("B", -0.15, 260.0), ("D", 0.3, 600.0)],
     [98.84, 99.39, 85.7], [27.09, 26.42, 31.4],
     [130.9, 127.8, 131.0, 86.1, 82.3, 86.0, 70.2, 67.7, 69.9],
     [("B", 0, 257.782384, 235.278319, 261.999633, 242.090687),
      ("D", 1, 454.336762, 110.183192, 461.411322, 115.455697)]),
    ("dusk", 95.0, -0.5, 0.05, 5.0, [("E", 0.2, 220.0), ("C", -0.3, 330.0)],
     [61.39, 79.23, 93.84], [23.02, 34.91, 48.88],
     [76.1, 118.1, 118.4, 47.0, 68.7, 119.0, 38.5, 43.4, 73.7],
     [("E", 0, 292.35239, 236.994937, 303.448916, 253.332841),
      ("C", 1, 106.473225, 86.342453, 124.344506, 96.420368)]),
]


def _pinned_render(k: int):
    name, h, roll, pitch, yaw, placed = PINNED[k][:6]
    style = {s.name: s for s in shipped_styles() + heldout_styles()}[name]
    rng = np.random.default_rng([31, k])
    style = perturb_style(style, rng)
    x, y = 100.0 * k, -50.0 * k
    vessels = [Vessel(letter, x + d * math.sin(yaw + off), y + d * math.cos(yaw + off),
                      float(rng.uniform(0, 2 * math.pi)), 2.0, sample_appearance(letter, rng))
               for letter, off, d in placed]
    return render_frame(np.array([x, y, h]), roll, pitch, yaw, vessels, style, rng,
                        time_s=10.0 * k)


@pytest.mark.parametrize("k", range(len(PINNED)), ids=[p[0] for p in PINNED])
def test_seeded_frames_keep_their_look(k):
    mean, std, grid, boxes = PINNED[k][6:]
    res = _pinned_render(k)
    img = res.image.astype(float)
    assert np.allclose(img.mean((0, 1)), mean, atol=0.5)
    assert np.allclose(img.std((0, 1)), std, atol=0.5)
    grey = img.mean(-1)
    H, W = grey.shape
    blocks = grey[: H // 3 * 3, : W // 3 * 3].reshape(3, H // 3, 3, W // 3).mean((1, 3))
    assert np.allclose(blocks.ravel(), grid, atol=1.0)
    got = [(a.letter, a.index, a.x0, a.y0, a.x1, a.y1) for a in res.annotations]
    assert [g[:2] for g in got] == [b[:2] for b in boxes]
    assert np.allclose([g[2:] for g in got], [b[2:] for b in boxes], rtol=0, atol=1e-6)


def _numeric_platform() -> str:
    """What float32 results can depend on besides the code: the libraries' versions and the
    SIMD paths NumPy dispatches to (:mod:`numeric_platform`), in the form the pins below
    were named in."""
    import cv2
    from numeric_platform import numpy_platform

    version, machine = numpy_platform().split(", ")
    return f"{version}, opencv {cv2.__version__}, {machine}"


def _sha(res) -> str:
    import hashlib

    h = hashlib.sha256(res.image.tobytes())
    h.update(repr([(a.letter, a.index, float(a.x0), float(a.y0), float(a.x1), float(a.y1))
                   for a in res.annotations]).encode())
    return h.hexdigest()[:16]


# Bit for bit, on the platform the pins were taken on: the shipped detector and the measured
# figures depend on the frames, so a refactor of the renderer must leave every bit alone (the
# looser pins above also hold elsewhere). Pinned frames above, then dataset frames (seed 5 of
# the shipped styles, seed 9 of the held-out dusk: the sampled views and style perturbations).
BIT_PLATFORM = "numpy 2.4.6, opencv 5.1.0, x86_64 AVX512_SKX"
BIT_PINNED = {"choppy": "5040b8e76e216f9d", "morning_glint": "ebe9bb8078068aa4",
              "overcast": "d413225a7078b05c", "dusk": "a8a0ca52f440b41d",
              "ship0": "af78bb3ddde210d4", "ship7": "96ea9e0663c8994a",
              "held3": "6cc5fbb5299ebe94"}


def test_seeded_frames_are_bit_identical():
    if _numeric_platform() != BIT_PLATFORM:
        pytest.skip(f"bit pins taken on {BIT_PLATFORM}; this is {_numeric_platform()}")
    from sitl.vision.dataset import frame

    got = {PINNED[k][0]: _sha(_pinned_render(k)) for k in range(len(PINNED))}
    got |= {f"ship{i}": _sha(frame(i, 5, shipped_styles())[1]) for i in (0, 7)}
    got["held3"] = _sha(frame(3, 9, [s for s in heldout_styles() if s.name == "dusk"])[1])
    assert got == BIT_PINNED
