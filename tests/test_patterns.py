import numpy as np
import pytest

from albatross.scenario import default_scenario
from groundstation.coverage import (
    first_seen_s,
    flyability_violations,
    path_length,
    swept_coverage,
)
from groundstation.patterns import PATTERNS, Pose, connect, track_pattern, u_turn
from groundstation.planner import coverage_bound_s, make_plan

R = default_scenario().fixed_wing.min_turn_radius
TRACK = (-1000.0, -1000.0 + 2000.0 / 3, 100.0, 1100.0)


def test_path_length_of_a_right_angle():
    # two 100 m legs joined by a 90° fillet: 200 − 2R + πR/2
    r = 20.0
    wp = np.array([[0, 0], [100, 0], [100, 100]], float)
    assert path_length(wp, r) == pytest.approx(200 - 2 * r + np.pi * r / 2)
    assert flyability_violations(wp, r) == []
    # too tight for R = 60: the second leg needs 60 m per fillet end
    assert flyability_violations(np.array([[0, 0], [100, 0], [100, 50], [0, 50]]), 60.0)


def test_coverage_detects_a_gap():
    b = (0.0, 400.0, 0.0, 100.0)
    lane = np.array([[125.0, 50.0], [275.0, 50.0]])
    _, f = swept_coverage([lane], R, 100, 250, b, 2.0)
    assert f == pytest.approx(1.0)
    _, f = swept_coverage([lane], R, 80, 250, b, 2.0)  # narrower swath misses both edges
    assert f < 0.9


def test_first_seen_with_a_footprint_ahead_of_the_vehicle():
    lane = np.array([[0.0, 0.0], [0.0, 2000.0]])
    tgt, still = np.array([0.0, 1000.0]), np.zeros(2)
    # centred 250 m footprint: the target enters it with the vehicle 125 m short of it
    t = first_seen_s([lane], R, 100, 250, 25.0, tgt, still, step_m=1.0)
    assert t == pytest.approx(875 / 25.0, abs=0.05)
    # a camera looking 175-375 m ahead sees it 375 m before
    t = first_seen_s([lane], R, 350, 200, 25.0, tgt, still, step_m=1.0, ahead=275.0)
    assert t == pytest.approx(625 / 25.0, abs=0.05)
    # a target beside the lane, outside the 100 m swath but inside the camera's 350 m
    side = np.array([150.0, 1000.0])
    assert first_seen_s([lane], R, 100, 250, 25.0, side, still) == np.inf
    assert np.isfinite(first_seen_s([lane], R, 350, 200, 25.0, side, still, ahead=275.0))


@pytest.mark.parametrize("pattern", PATTERNS)
def test_each_track_pattern_is_flyable_and_covers_its_track(pattern):
    entry = Pose.make(0.0, 0.0, 0.0, 1.0)
    tp = track_pattern(pattern, TRACK, 100.0, 250.0, R, entry)
    assert flyability_violations(tp.waypoints, R) == []
    assert tp.lane_spacing <= 100.0 + 1e-9
    _, frac = swept_coverage([tp.waypoints], R, 100.0, 250.0, TRACK, 2.0)
    assert frac == 1.0


@pytest.mark.parametrize("pattern", ["parallel", "creeping"])
def test_lane_overrun_lengthens_every_lane_at_both_ends(pattern):
    entry = Pose.make(0.0, 0.0, 0.0, 1.0)
    base = track_pattern(pattern, TRACK, 100.0, 250.0, R, entry)
    longer = track_pattern(pattern, TRACK, 100.0, 250.0, R, entry, overrun=30.0)
    assert flyability_violations(longer.waypoints, R) == []
    assert longer.meta["order"] == base.meta["order"]
    # each lane is a (start, end) pair of the lanes' waypoints: 60 m longer
    def lanes(tp):
        w = tp.waypoints
        axis = 1 if pattern == "parallel" else 0
        return [(a, b) for a, b in zip(w[:-1], w[1:], strict=True)
                if abs(a[1 - axis] - b[1 - axis]) < 1e-9 and abs(a[axis] - b[axis]) > 300]
    got, want = lanes(longer), lanes(base)
    assert len(got) == len(want) == base.n_lanes
    for (a, b), (c, d) in zip(got, want, strict=True):
        assert np.linalg.norm(b - a) == pytest.approx(np.linalg.norm(d - c) + 60.0)
        assert np.linalg.norm((a + b) / 2 - (c + d) / 2) == pytest.approx(0.0, abs=1e-9)


def test_u_turns_are_flyable_narrow_and_wide():
    end = Pose.make(0.0, 0.0, 0.0, 1.0)
    for d in (60.0, 100.0, 2 * R + 5, -150.0, 400.0):
        start = Pose.make(d, 0.0, 0.0, -1.0)
        wp = np.vstack([[0, -50.0], [0, 0], u_turn(end, start, R), [d, 0], [d, -50.0]])
        assert flyability_violations(wp, R) == [], d


def test_connect_reaches_a_pose_behind():
    a = Pose.make(0.0, 0.0, 0.0, 1.0)
    b = Pose.make(-875.0, 150.0, 1.0, 0.0)
    c = connect(a, b, R)
    wp = np.vstack([[0, -10.0], a.xy, c, b.xy, b.xy + 10 * b.heading])
    assert flyability_violations(wp, R) == []


@pytest.mark.parametrize("pattern", PATTERNS)
def test_plans_cover_the_whole_zone(pattern):
    s = default_scenario()
    plan = make_plan(s, pattern)
    m = plan.metrics
    assert m.coverage_pct == 100.0
    assert m.flyable
    assert len(plan.vehicles) == 3 and all(len(v.halves) == 2 for v in plan.vehicles)
    # each half's waypoints lie in (or at the turn margin of) that half
    for v in plan.vehicles:
        for h, wp in enumerate(v.halves):
            x0, x1, y0, y1 = s.zone.half(h)
            tail = wp[len(wp) // 3:]          # past the transit into the half
            assert (tail[:, 1] >= y0 - 1).all() and (tail[:, 1] <= y1 + 1).all()
    # no faster than the lower bound, and within 30 % of it
    assert m.bound_s == pytest.approx(533.33, abs=0.01)
    assert m.bound_s < m.est_time_s < 1.3 * m.bound_s
    assert m.est_time_s == pytest.approx(m.longest_path_m / 25.0)


def test_bound_formula():
    s = default_scenario()
    assert coverage_bound_s(s, 3) == pytest.approx(4e6 / (100 * 25 * 3))
