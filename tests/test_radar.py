import msgspec
import numpy as np
import pytest

from albatross.scenario import default_scenario, distance_to_polygon, place_vessels
from groundstation import local_wire as op
from groundstation.candidates import (
    cluster_candidates,
    expanding_square,
    extract_candidates,
    match_candidates,
)
from groundstation.coverage import flyability_violations, path_length, swept_coverage
from groundstation.patterns import Pose, relay_wait_loop
from groundstation.planner import (
    informed_routes,
    radar_map_from_scans,
    scan_leg_paths,
    start_poses,
)
from groundstation.radarmap import RadarBuffer, RadarMap, RadarReturns
from sitl.world.radar import SOURCE_CLUTTER, SOURCE_FALSE_ALARM, ShipRadar, simulate_radar

S = default_scenario()


def _run(seed):
    rng = np.random.default_rng(seed)
    vessels = place_vessels(S, rng)
    scans, final = simulate_radar(S, vessels, rng)
    rmap = radar_map_from_scans(S, [sc.returns() for sc in scans])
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
    rmap = radar_map_from_scans(s, [sc.returns() for sc in scans])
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


def test_a_chain_of_links_is_split_into_groups_one_pass_can_image():
    """Six vessels 500 m apart in a ring: with a 525 m link (1.5 widths of our measured
    350 m footprint) single linkage makes one group of them all, 1.6 km across, whose spiral
    grows to cover it; bounded by the link, no group is wider than it."""
    ang = np.arange(6) * np.pi / 3
    pts = 500.0 * np.column_stack([np.cos(ang), np.sin(ang)]) + [0.0, 1200.0]
    assert cluster_candidates(pts, 525.0) == [[0, 1, 2, 3, 4, 5]]
    groups = cluster_candidates(pts, 525.0, max_diameter=525.0)
    assert sorted(i for g in groups for i in g) == list(range(6)) and len(groups) == 3
    for g in groups:
        d = np.hypot(*(pts[g][:, None] - pts[g][None]).transpose(2, 0, 1))
        assert d.max() <= 525.0
    # a group as narrow as the bound stays whole
    assert cluster_candidates(pts[:2], 525.0, max_diameter=525.0) == [[0, 1]]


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


def _informed(s, seed, scan_legs):
    rng = np.random.default_rng(seed)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    t_map = len(scans) * s.radar.scan_period_s
    starts = start_poses(s, s.fleet.informed_fixed_wings)
    flown = scan_leg_paths(s, starts, t_map) if scan_legs else None
    vehicles, info = informed_routes(s, [sc.returns() for sc in scans], t_map,
                                     np.random.default_rng(1), flown=flown)
    return vehicles, info, t_map


def test_informed_fixed_wings_fly_out_while_the_radar_scans():
    R, v = S.fixed_wing.min_turn_radius, S.fixed_wing.speed_mps
    vehicles, info, t_map = _informed(S, 3, scan_legs=True)
    legs = info.scan_legs
    assert len(legs) == len(vehicles) == 2
    runway = np.array([S.runway.x, S.runway.y])
    x0, x1, y0, y1 = S.zone.half(0)
    for k, (vp, leg) in enumerate(zip(vehicles, legs, strict=True)):
        assert np.allclose(leg[0], runway)
        # as far as the scan lasts (the strip centre, 781 m off, is further) ...
        assert np.linalg.norm(leg[1] - leg[0]) == pytest.approx(v * t_map)
        # ... towards the centre of its strip of the first half: fw1 west, fw2 east
        aim = np.array([x0 + (k + 0.5) * (x1 - x0) / 2, (y0 + y1) / 2])
        u = (leg[1] - leg[0]) / np.linalg.norm(leg[1] - leg[0])
        assert u @ (aim - runway) / np.linalg.norm(aim - runway) == pytest.approx(1.0)
        # the plan flies the leg, then its route from the leg's end
        assert np.allclose(vp.halves[0][0], leg[1])
        assert flyability_violations(vp.waypoints, R) == []
    # without: the routes start at the runway (the fixed-wings circle it while it scans)
    circling, info0, _ = _informed(S, 3, scan_legs=False)
    assert info0.scan_legs == ()
    for vp, leg in zip(circling, legs, strict=True):
        assert np.linalg.norm(vp.halves[0][0] - leg[1]) > 100.0
    # in a small zone the legs stop at the strip centres, nearer than 30 s of flight
    small = msgspec.structs.replace(S, zone=msgspec.structs.replace(
        S.zone, x_min=-300, x_max=300, y_min=100, y_max=700, split_y=400))
    _, info_s, _ = _informed(small, 3, scan_legs=True)
    ends = np.array([leg[1] for leg in info_s.scan_legs])
    assert np.allclose(ends, [[-150.0, 250.0], [150.0, 250.0]])


def test_a_fixed_wing_done_with_the_first_half_early_waits_for_the_relays():
    R = S.fixed_wing.min_turn_radius
    pose = Pose.make(500.0, 1050.0, 0.0, 1.0)            # heading north, near the split
    lap = 4 * 2.5 * R - 4 * (2 - np.pi / 2) * R
    loop, flown = relay_wait_loop(pose, 2.4 * lap, R, np.array([0.0, 600.0]))
    assert len(loop) == 10 and flown == pytest.approx(2 * lap)  # two whole laps fit best
    # arriving on its heading, leaving on it: flyable with a short last segment before
    # (a pass over a candidate ends 38 m on) and a turn right after
    before, after = pose.xy - [0.0, 38.0], pose.xy + [2 * R, 2 * R]
    wp = np.vstack([pose.xy - [0.0, 300.0], before, pose.xy, loop, after])
    assert flyability_violations(wp, R) == []
    without = np.vstack([pose.xy - [0.0, 300.0], before, pose.xy, after])
    assert path_length(wp, R) - path_length(without, R) == pytest.approx(flown, rel=1e-3)
    # back at the pose after each lap, the square on the first half's side, mostly behind
    assert np.allclose(loop[4], pose.xy) and np.allclose(loop[9], pose.xy)
    assert (loop[:, 1] <= pose.xy[1] + R + 1e-9).all()
    assert (loop[:, 0] <= pose.xy[0] + 1e-9).all()
    assert relay_wait_loop(pose, 0.4 * lap, R, np.zeros(2))[0].shape == (0, 2)
    # Layout 50: the MinMax routes gave fw2 one first-half candidate and fw1 five; fw2 went
    # on into the far half some 120 s before the relays and, beyond them, lost its position.
    # Now it waits: both finish the first half within half a lap of each other.
    vehicles, _, _ = _informed(S, 50, scan_legs=True)
    v = S.fixed_wing.speed_mps
    ends = [vp.half_length(0, R) / v for vp in vehicles]
    assert abs(ends[0] - ends[1]) <= lap / v / 2 + 1.0
    assert all(flyability_violations(vp.waypoints, R) == [] for vp in vehicles)


def test_a_revolution_reaches_the_station_as_its_returns_without_truth():
    # The radar's output crosses to the ground station as RadarReturns, over the base's
    # local link as a RadarScanMsg: the same arrays both ways, bit for bit, and no truth.
    rng = np.random.default_rng(4)
    scans, _ = simulate_radar(S, place_vessels(S, rng), rng, duration_s=5.0)
    for sc in scans:
        r = sc.returns()
        assert not hasattr(r, "source") and not hasattr(r, "range_m")
        back = RadarReturns.from_message(op.decode(op.encode(sc.message()), op.RadarScanMsg))
        assert back.t0 == sc.t0
        for a, b in ((back.t, sc.t), (back.xy, sc.xy), (back.sigma_m, sc.sigma_m)):
            assert a.dtype == b.dtype and np.array_equal(a, b)
    empty = RadarReturns.from_message(op.RadarScanMsg(1, 2.5, [], [], [], []))
    assert empty.xy.shape == (0, 2) and empty.t.shape == (0,)


def test_the_radar_buffer_keeps_a_map_and_all_while_a_search_waits():
    buf = RadarBuffer(duration_s=10.0, scan_period_s=2.5)
    assert buf.window == 4
    rev = [RadarReturns(2.5 * k, np.zeros(0), np.zeros((0, 2)), np.zeros(0)) for k in range(9)]
    for r in rev[:3]:
        buf.add(r)
    with pytest.raises(ValueError, match="incomplete: 3 of 4 revolutions"):
        buf.latest_map()
    buf.keep_all = True  # a search waits for the first map: none dropped
    for r in rev[3:]:
        buf.add(r)
    assert buf.received == 9 and len(buf.scans) == 9
    first, t_first = buf.first_map()
    assert [r.t0 for r in first] == [0.0, 2.5, 5.0, 7.5] and t_first == 10.0
    latest, t_latest = buf.latest_map()
    assert [r.t0 for r in latest] == [12.5, 15.0, 17.5, 20.0] and t_latest == 22.5
    buf.keep_all = False
    buf.add(rev[0])
    assert len(buf.scans) == buf.window + 2  # two spare, for a search asked for meanwhile


def test_a_malformed_radar_message_is_dropped_with_a_log_line(caplog, monkeypatch):
    """The station takes radar revolutions from its local link: a payload whose lists
    differ in length, or that holds a NaN or a negative spread, is dropped (one line), not
    handed to the radar map."""
    import logging
    import math

    import msgspec

    from groundstation import local_wire as op

    good = [op.OPERATOR_VERSION, 0.0, [0.1], [1.0], [2.0], [3.0]]
    assert op.decode(msgspec.msgpack.encode(good), op.RadarScanMsg) is not None
    bad = [[op.OPERATOR_VERSION, 0.0, [0.1], [1.0, 5.0], [2.0], [3.0]],
           [op.OPERATOR_VERSION, 0.0, [0.1], [math.nan], [2.0], [3.0]],
           [op.OPERATOR_VERSION, 0.0, [0.1], [1.0], [2.0], [-1.0]]]
    # No rate limit here (the limit's own test is in test_wire): each has its line, even
    # when an earlier test of this process dropped operator payloads seconds ago.
    monkeypatch.setattr(op.drops, "every_s", 0.0)
    with caplog.at_level(logging.WARNING, logger="groundstation.local_wire"):
        for b in bad:
            assert op.decode(msgspec.msgpack.encode(b), op.RadarScanMsg) is None
    assert len([r for r in caplog.records if "RadarScanMsg" in r.message]) == len(bad)
