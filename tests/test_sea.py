"""The vessels on the move: they keep to the search zone, turning back at its edge."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from albatross.scenario import default_scenario, load_scenario, place_vessels, point_in_polygon
from sitl.world.radar import simulate_radar
from sitl.world.sea import Sea
from sitl.world.vessels import turn_back

R = msgspec.structs.replace
BOX = (-100.0, 100.0, 0.0, 200.0)


@pytest.mark.parametrize(("x", "y", "heading", "want"), [
    (98.0, 50.0, math.pi / 2, 3 * math.pi / 2),  # east at the east edge: west
    (-98.0, 50.0, 3 * math.pi / 2, math.pi / 2),  # west at the west edge: east
    (0.0, 198.0, 0.0, math.pi),  # north at the north edge: south
    (0.0, 2.0, math.pi, 0.0),  # south at the south edge: north
    (98.0, 198.0, math.pi / 4, 5 * math.pi / 4),  # north-east into the corner: south-west
    (98.0, 50.0, math.pi / 4, 7 * math.pi / 4),  # north-east at the east edge: north-west
    (0.0, 50.0, 1.0, 1.0),  # inside: as it was
    (150.0, 50.0, 3 * math.pi / 2, 3 * math.pi / 2),  # outside, heading in: as it was
    (98.0, 50.0, 0.0, 0.0),  # along the edge: as it was
])
def test_a_vessel_about_to_cross_an_edge_outwards_turns_back(x, y, heading, want):
    got = turn_back(x, y, heading, 5.0, BOX)
    assert isinstance(got, float) and math.isclose(got, want, abs_tol=1e-12)
    arr = turn_back(np.array([x, 0.0]), np.array([y, 50.0]), np.array([heading, 1.0]),
                    np.array([5.0, 5.0]), BOX)
    assert np.allclose(arr, [want, 1.0], atol=1e-12)


def test_a_vessel_about_to_run_ashore_turns_about():
    land = np.array([[-200.0, -10.0], [-50.0, -10.0], [-50.0, 300.0], [-200.0, 300.0]])
    got = turn_back(-47.0, 50.0, 3 * math.pi / 2, 5.0, BOX, land)  # west onto land: east
    assert math.isclose(got, math.pi / 2, abs_tol=1e-12)
    assert math.isclose(turn_back(-40.0, 50.0, 3 * math.pi / 2, 5.0, BOX, land),
                        3 * math.pi / 2)  # a step short of the shore: as it was


def _target_track(s, seed: int, seconds: int) -> np.ndarray:
    sea = Sea(place_vessels(s, np.random.default_rng(seed)), seed, s.vessel_bounds(),
              s.coast_polygon)
    out = []
    for t in range(1, seconds + 1):
        sea.advance(float(t))
        out.append([[v.x, v.y] for v in sea.vessels])
    return np.array(out)


def test_the_vessels_keep_to_the_zone_for_the_mission_s_hour():
    """Without it most targets leave the zone within the hour (at up to 3 m/s the 2 km zone
    is crossed in 11 minutes), and no search of the zone can find them."""
    s = default_scenario()
    assert s.vessels.keep_in_zone and s.vessel_bounds() == s.zone.bounds()
    x0, x1, y0, y1 = s.zone.bounds()
    free = R(s, vessels=R(s.vessels, keep_in_zone=False))
    assert free.vessel_bounds() is None
    left = 0
    for seed in range(4):
        kept = _target_track(s, seed, 3600)
        assert ((kept[..., 0] >= x0) & (kept[..., 0] <= x1)).all()
        assert ((kept[..., 1] >= y0) & (kept[..., 1] <= y1)).all()
        assert not point_in_polygon(kept.reshape(-1, 2), s.coast_polygon).any()
        loose = _target_track(free, seed, 3600)
        left += int(((loose[..., 0] < x0) | (loose[..., 0] > x1) | (loose[..., 1] < y0)
                     | (loose[..., 1] > y1)).any())
        # the same draws: identical until a vessel first reaches an edge
        assert np.allclose(kept[:5], loose[:5])
    assert left >= 3


def test_the_radar_simulation_s_vessels_keep_to_the_zone_too():
    s = default_scenario()
    x0, x1, y0, y1 = s.zone.bounds()
    rng = np.random.default_rng(5)
    _, final = simulate_radar(s, place_vessels(s, rng), rng, duration_s=1800.0)
    xy = np.array([[v.x, v.y] for v in final])
    assert ((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)).all()


def test_keep_in_zone_is_a_scenario_switch(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[vessels]\nkeep_in_zone = false\n")
    assert load_scenario(p).vessel_bounds() is None
    p.write_text("[vessels]\nkeep_in_zone = 2\n")
    with pytest.raises(Exception, match="keep_in_zone"):
        load_scenario(p)


def test_a_straight_track_folded_into_the_zone_turns_back_as_the_vessels_do():
    from groundstation.coverage import fold_into

    pts = np.array([[50.0, 50.0], [130.0, 50.0], [-150.0, 250.0], [450.0, -30.0]])
    got = fold_into(pts, BOX)
    assert np.allclose(got, [[50.0, 50.0], [70.0, 50.0], [-50.0, 150.0], [50.0, 30.0]])
    # a vessel stepped by turn_back without turns ends where the fold puts it, to within a
    # step per bounce (it turns before the edge, not on it)
    x, y, h = 0.0, 150.0, math.radians(60.0)
    bounces = 0
    for _ in range(400):
        h1 = turn_back(x, y, h, 2.0, BOX)
        bounces += h1 != h
        h = h1
        x, y = x + 2.0 * math.sin(h), y + 2.0 * math.cos(h)
    assert bounces >= 4
    straight = np.array([[0.0 + 800.0 * math.sin(math.radians(60.0)),
                          150.0 + 800.0 * math.cos(math.radians(60.0))]])
    assert np.hypot(*(fold_into(straight, BOX)[0] - [x, y])) <= 2.0 * 2.0 * bounces
