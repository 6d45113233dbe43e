import math

import numpy as np
import pytest

from albatross.config import ConfigError
from companion.camera_model import (
    DEFAULT_CAMERA,
    load_camera_config,
    pixel_to_ground,
    rotation_body_to_ned,
    world_to_pixel,
)

CAM = DEFAULT_CAMERA.scaled(0.5)
POS = np.array([10.0, -20.0, 100.0])


def test_default_camera_is_hd_tilted_20_deg():
    assert (DEFAULT_CAMERA.width, DEFAULT_CAMERA.height) == (1280, 720)
    assert DEFAULT_CAMERA.tilt_deg == 20.0
    assert CAM.width == 640 and CAM.fx == pytest.approx(DEFAULT_CAMERA.fx / 2)


def test_optical_axis_hits_sea_at_tilt_distance():
    # Level flight heading north: the optical axis meets the sea 100 / tan 20° ahead (north).
    d = POS[2] / math.tan(math.radians(20.0))
    uv, depth = world_to_pixel(POS + [0.0, d, -POS[2]], POS, 0.0, 0.0, 0.0, CAM)
    assert uv[0] == pytest.approx([CAM.cx, CAM.cy], abs=1e-6)
    assert depth[0] == pytest.approx(math.hypot(d, POS[2]))


def test_heading_is_clockwise_from_north():
    # Heading 90° looks east: a point east of the vehicle is straight ahead.
    d = POS[2] / math.tan(math.radians(20.0))
    uv, _ = world_to_pixel(POS + [d, 0.0, -POS[2]], POS, 0.0, 0.0, math.pi / 2, CAM)
    assert uv[0] == pytest.approx([CAM.cx, CAM.cy], abs=1e-6)
    # A point to the right of the track (east when heading north) appears right of centre.
    uv, _ = world_to_pixel(POS + [30.0, d, -POS[2]], POS, 0.0, 0.0, 0.0, CAM)
    assert uv[0, 0] > CAM.cx + 10


def test_pitch_up_moves_ground_down_in_image():
    p = POS + [0.0, 300.0, -POS[2]]
    v0 = world_to_pixel(p, POS, 0.0, 0.0, 0.0, CAM)[0][0, 1]
    v1 = world_to_pixel(p, POS, 0.0, math.radians(5.0), 0.0, CAM)[0][0, 1]
    assert v1 > v0 + 20


def test_right_roll_raises_horizon_on_the_right():
    far = 1e5
    left = POS + [-far * 0.3, far, 0.0]
    right = POS + [far * 0.3, far, 0.0]
    uv, _ = world_to_pixel(np.array([left, right]), POS, math.radians(20.0), 0.0, 0.0, CAM)
    assert uv[1, 1] < uv[0, 1] - 50  # right horizon higher (smaller v) than left


def test_rotation_is_orthonormal():
    r = rotation_body_to_ned(0.3, -0.2, 2.0)
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)


@pytest.mark.parametrize("att", [(0.0, 0.0, 0.0), (0.4, 0.1, 1.0), (-0.5, -0.05, 4.0)])
def test_pixel_to_ground_round_trip(att):
    u = np.array([5.0, 320.0, 600.0, 100.0])
    v = np.array([350.0, 300.0, 250.0, 355.0])
    g = pixel_to_ground(u, v, POS, *att, camera=CAM)
    assert np.allclose(g[:, 2], 0.0)
    uv, depth = world_to_pixel(g, POS, *att, camera=CAM)
    assert (depth > 0).all()
    assert np.allclose(uv, np.column_stack([u, v]), atol=1e-6)


def test_pixel_above_horizon_gives_nan():
    g = pixel_to_ground(320.0, 0.0, POS, 0.0, math.radians(15.0), 0.0, camera=CAM)
    assert np.isnan(g).all()


def test_bad_camera_file_names_key(tmp_path):
    p = tmp_path / "cam.toml"
    p.write_text("width = 1280\nheight = 720\nhfov_deg = 400.0\n")
    with pytest.raises(ConfigError, match="hfov_deg"):
        load_camera_config(p)
    p.write_text("widht = 1280\n")
    with pytest.raises(ConfigError, match="widht"):
        load_camera_config(p)
