import numpy as np
import pytest

from albatross.config import ConfigError
from albatross.scenario import (
    default_scenario,
    distance_to_polygon,
    load_scenario,
    parse_scenario,
    place_vessels,
    point_in_polygon,
)


def test_default_scenario_numbers():
    s = default_scenario()
    assert s.zone.area == pytest.approx(4e6)
    assert s.zone.y_min - s.runway.y == pytest.approx(100.0)
    assert len(s.fleet.fixed_wings) == 3 and len(s.fleet.anchors) == 4
    # anchors at the runway corners
    half = s.runway.size_m / 2
    corners = {(a.x, a.y) for a in s.fleet.anchors}
    assert corners == {(-half, -half), (half, -half), (half, half), (-half, half)}
    # R = V^2 / (g tan phi) at 25 m/s and 40 deg
    assert s.fixed_wing.min_turn_radius == pytest.approx(625 / (9.80665 * np.tan(
        np.radians(40))))
    # the coast lies within radar range and partly inside the zone
    poly = s.coast_polygon
    assert np.hypot(poly[:, 0] - s.radar.x, poly[:, 1] - s.radar.y).min() < s.radar.range_m
    assert (poly[:, 0] < s.zone.x_min).any() and (poly[:, 0] > s.zone.x_min).any()


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match="footprint_widht"):
        parse_scenario("[camera]\nfootprint_widht = 90.0\n", "s.toml")


def test_bad_value_is_named():
    with pytest.raises(ConfigError, match="fixed_wing.bank_limit_deg"):
        parse_scenario("[fixed_wing]\nbank_limit_deg = 80.0\n", "s.toml")
    with pytest.raises(ConfigError, match="vessels.target_type"):
        parse_scenario('[vessels]\ntarget_type = "Z"\n', "s.toml")
    with pytest.raises(ConfigError, match="radar.range_m"):
        parse_scenario('[radar]\nrange_m = "far"\n', "s.toml")


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "nope.toml")


def test_polygon_helpers():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    pts = np.array([[5, 5], [15, 5], [-1, -1]], float)
    assert point_in_polygon(pts, sq).tolist() == [True, False, False]
    d = distance_to_polygon(pts, sq)
    assert d[0] == pytest.approx(-5) and d[1] == pytest.approx(5)


def test_point_in_polygon_of_a_concave_coast_inside_and_outside_its_box():
    """Points outside the polygon's bounding box are left out before the crossing test; the
    mask is the even-odd rule's over the box and beyond (an L-shaped coast: its notch lies
    inside the box and outside the polygon)."""
    ell = np.array([[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]], float)
    pts = np.array([[2, 8], [8, 2], [8, 8], [11, 2], [2, -0.5], [5, 5], [-3, 20]], float)
    assert point_in_polygon(pts, ell).tolist() == [True, True, False, False, False, False,
                                                   False]
    assert point_in_polygon(pts[[2, 3]], ell).tolist() == [False, False]
    assert point_in_polygon(pts[[0]], ell).tolist() == [True]


def test_place_vessels_seeded_and_valid():
    s = default_scenario()
    a = place_vessels(s, np.random.default_rng(3))
    b = place_vessels(s, np.random.default_rng(3))
    assert a == b
    assert len(a) == 1 + s.vessels.n_others
    assert a[0].target and a[0].letter == "E"
    assert all(v.letter != "E" and not v.target for v in a[1:])
    for seed in range(30):
        vs = place_vessels(s, np.random.default_rng(seed))
        xy = np.array([[v.x, v.y] for v in vs])
        assert (distance_to_polygon(xy, s.coast_polygon) >= s.vessels.coast_clearance_m).all()
        z = s.zone
        assert ((xy[:, 0] > z.x_min) & (xy[:, 0] < z.x_max)).all()
        assert ((xy[:, 1] > z.y_min) & (xy[:, 1] < z.y_max)).all()
        assert all(0 <= v.speed <= 3 for v in vs)
