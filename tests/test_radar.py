import msgspec
import numpy as np
import pytest

from albatross.scenario import default_scenario, distance_to_polygon, place_vessels
from groundstation.candidates import (
    cluster_candidates,
    expanding_square,
    extract_candidates,
    match_candidates,
)
from groundstation.coverage import flyability_violations, swept_coverage
from groundstation.plan import radar_map_from_scans
from groundstation.radarmap import RadarMap
from sitl.radar import SOURCE_CLUTTER, SOURCE_FALSE_ALARM, ShipRadar, simulate_radar

S = default_scenario()


def _run(seed):
    rng = np.random.default_rng(seed)
    vessels = place_vessels(S, rng)
    scans, final = simulate_radar(S, vessels, rng)
    rmap = radar_map_from_scans(S, scans)
    cands = extract_candidates(rmap, S.zone.bounds(), S.coast_polygon,
                               t_now=len(scans) * S.radar.scan_period_s)
    return scans, final, rmap, cands


def test_radar_returns_have_the_configured_statistics():
    radar = ShipRadar(S.radar, S.coast_polygon)
    rng = np.random.default_rng(0)
    xy = np.array([[0.0, 1500.0]] * 2000)          # 2000 copies of one 40 m hull at 1.5 km
    scan = radar.scan(0.0, xy, np.zeros_like(xy), np.full(2000, 40.0), np.zeros(2000), rng)
    ves = scan.source >= 0
    assert ves.mean() > 0 and abs(ves.sum() / 2000 - 0.98) < 0.02   # P_d capped at 0.98
    r_err = scan.range_m[ves] - 1520.0                                # radar at y = -20
    assert abs(np.std(r_err) - np.hypot(S.radar.range_sigma_m, 40 / np.sqrt(12))) < 2.0
    b_err = np.degrees(np.angle(np.exp(1j * scan.bearing[ves])))
    assert abs(np.std(b_err) - S.radar.bearing_sigma_deg) < 0.05
    # clutter only from land, false alarms anywhere in range
    cl = scan.xy[scan.source == SOURCE_CLUTTER]
    assert len(cl) > 100
    assert np.percentile(distance_to_polygon(cl, S.coast_polygon), 99) < 60.0
    fa = scan.source == SOURCE_FALSE_ALARM
    assert (scan.range_m[fa] <= S.radar.range_m + 50).all()
    # out of range: never detected
    far = radar.scan(0.0, np.array([[0.0, 5000.0]]), np.zeros((1, 2)), np.array([40.0]),
                     np.zeros(1), rng)
    assert not (far.source >= 0).any()


def test_map_accumulates_persistent_returns_only():
    m = RadarMap((0.0, 500.0, 0.0, 500.0), 10.0, (0.0, -100.0), 3500.0)
    for k in range(12):
        pts = np.array([[250.0, 250.0], [50.0 + 37 * k, 400.0]])   # vessel + wandering alarm
        m.update(np.full(2, 2.5 * k), pts, np.full(2, 8.0))
    p = m.probability
    i, j, _ = m.cell_index(np.array([[250.0, 250.0], [200.0, 400.0], [100.0, 100.0]]))
    assert p[j[0], i[0]] > 0.99
    assert p[j[1], i[1]] < 0.8          # a different place each revolution never builds up
    assert p[j[2], i[2]] < 0.2          # nothing seen: below the prior


def test_every_vessel_found_in_most_seeded_scenarios():
    seeds = range(20)
    found, false = 0, 0
    for seed in seeds:
        _, final, _, cands = _run(seed)
        match = match_candidates(cands, np.array([[v.x, v.y] for v in final]))
        found += match.all_found
        false += match.false_candidates
    assert found / len(seeds) >= 0.95
    assert false <= 2            # counted and reported by `albatross plan --radar-trials`


def test_no_candidates_on_land_even_with_heavy_clutter():
    s = msgspec.structs.replace(S, radar=msgspec.structs.replace(S.radar, clutter_per_km2=3000.0))
    rng = np.random.default_rng(1)
    scans, _ = simulate_radar(s, [], rng)
    rmap = radar_map_from_scans(s, scans)
    land = np.array([[-850.0, 700.0]])
    i, j, _ = rmap.cell_index(land)
    assert rmap.probability[j[0], i[0]] > 0.99         # the coast is a big black spot
    cands = extract_candidates(rmap, s.zone.bounds(), s.coast_polygon, t_now=30.0)
    assert cands == [] or min(distance_to_polygon(np.array([[c.x, c.y]]), s.coast_polygon)[0]
                              for c in cands) >= 50.0


def test_close_vessels_are_separate_candidates_and_share_a_spiral():
    pts = np.array([[0.0, 0.0], [90.0, 0.0], [600.0, 0.0]])
    groups = cluster_candidates(pts, 150.0)
    assert sorted(map(sorted, groups)) == [[0, 1], [2]]


@pytest.mark.parametrize("extent", [0.0, 120.0])
def test_expanding_square_is_flyable_and_covers_around_the_candidate(extent):
    R = S.fixed_wing.min_turn_radius
    c = np.array([300.0, 500.0])
    h = np.array([1.0, 0.0])                # axis-aligned so the box below is the spiral's
    n = np.array([0.0, 1.0])
    sp = expanding_square(c, h, 100.0, R, rings=1, half_extent=extent)
    wp = np.vstack([sp[0] - 500 * h, sp])              # straight approach along h
    assert flyability_violations(wp, R) == []
    # legs grow by the footprint: parallel legs on one side are 100 m apart
    legs = np.linalg.norm(np.diff(sp, axis=0), axis=1)
    assert np.allclose(np.diff(legs[1::2]), 100.0)
    assert len(sp) == 6 + (8 if extent else 0)         # the cluster gets one more ring
    # the first leg images the candidate and the cluster members on its axis
    members = c + np.outer([-extent, 0.0, extent], h) + 40 * n
    for p in members:
        _, f = swept_coverage([wp], R, 100.0, 250.0, (p[0], p[0], p[1], p[1]), 1.0)
        assert f == 1.0
    # and the spiral images most of the box its corners span (all but the first ring's strip)
    x0, y0 = sp.min(axis=0)
    x1, y1 = sp.max(axis=0)
    _, frac = swept_coverage([wp], R, 100.0, 250.0, (x0, x1, y0, y1), 5.0)
    assert frac > 0.7
