import math

import msgspec
import numpy as np
import pytest

from albatross.config import ConfigError
from companion.camera_model import world_to_pixel
from sitl.renderer import (
    RENDER_CAMERA,
    SceneStyle,
    heldout_styles,
    load_style,
    render_frame,
    shipped_styles,
)
from sitl.vessels import TYPE_LETTERS, VESSEL_TYPES, Vessel, sample_appearance, vessel_corners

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
    assert len(names) >= 4 and held == ["dusk"] and "dusk" not in names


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
