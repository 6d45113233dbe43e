import math

import numpy as np
import pytest

from companion.pathfollow import cross_track_error, follow_orbit, follow_straight_line
from companion.pathmanager import FilletPathManager, Line, Orbit, fillet_geometry

CHI_INF = math.radians(60)


def test_line_on_path_commands_line_course():
    # Line due east through the origin; vehicle on it heading east.
    cmd = follow_straight_line((0, 0, 100), (1, 0, 0), 50.0, 0.0, math.pi / 2, CHI_INF, 0.02)
    assert cmd.chi_c == pytest.approx(math.pi / 2)
    assert cmd.error == pytest.approx(0.0)
    assert cmd.h_c == pytest.approx(100.0)


def test_line_right_of_path_turns_left_and_saturates_at_chi_inf():
    # Path due north along x = 0; vehicle 30 m east (right of it) heading north.
    cmd = follow_straight_line((0, 0, 100), (0, 1, 0), 30.0, 10.0, 0.0, CHI_INF, 0.02)
    assert cmd.error == pytest.approx(30.0)
    assert cmd.chi_c < 0  # turn left, towards the line
    far = follow_straight_line((0, 0, 100), (0, 1, 0), 1e5, 10.0, 0.0, CHI_INF, 0.02)
    assert far.chi_c == pytest.approx(-CHI_INF, abs=1e-3)


def test_line_course_unwrapped_near_current_course():
    # Path due south (χ_q = π); heading just west of south (−179°) must not see a 2π jump.
    cmd = follow_straight_line((0, 0, 100), (0, -1, 0), 0.0, 0.0, math.radians(-179),
                               CHI_INF, 0.02)
    assert abs(cmd.chi_c - math.radians(-179)) < math.radians(2)


def test_line_altitude_follows_slope():
    cmd = follow_straight_line((0, 0, 100), (0.0, 0.8, 0.6), 0.0, 80.0, 0.0, CHI_INF, 0.02)
    assert cmd.h_c == pytest.approx(160.0)


def test_cross_track_sign():
    assert cross_track_error((0, 0), (0, 1), 5.0, 3.0) == pytest.approx(5.0)
    assert cross_track_error((0, 0), (0, 1), -5.0, 3.0) == pytest.approx(-5.0)


def test_orbit_on_circle_is_tangent_and_has_feedforward():
    # Clockwise orbit radius 100 about origin; vehicle due north of the centre.
    cmd = follow_orbit((0, 0, 100), 100.0, 1, 0.0, 100.0, math.pi / 2, 2.0, 25.0)
    assert cmd.chi_c == pytest.approx(math.pi / 2)  # heading east is clockwise tangent
    assert cmd.phi_ff == pytest.approx(math.atan(625 / (9.80665 * 100)))
    ccw = follow_orbit((0, 0, 100), 100.0, -1, 0.0, 100.0, -math.pi / 2, 2.0, 25.0)
    assert ccw.chi_c == pytest.approx(-math.pi / 2)
    assert ccw.phi_ff < 0


def test_orbit_outside_points_inward():
    cmd = follow_orbit((0, 0, 100), 100.0, 1, 0.0, 300.0, math.pi / 2, 2.0, 25.0)
    assert cmd.error == pytest.approx(200.0)
    assert math.pi / 2 < cmd.chi_c < math.pi  # between tangent and straight at the centre


def test_fillet_geometry_is_tangent_to_both_lines():
    R = 110.0
    f = fillet_geometry((0, 0, 100), (0, 1000, 100), (300, 1000, 100), R)
    assert not f.straight
    assert f.lam == 1  # right turn: clockwise
    # The centre lies R from both lines, and z1, z2 lie on the circle.
    assert cross_track_error((0, 0), (0, 1), f.c[0], f.c[1]) == pytest.approx(R)
    assert np.linalg.norm(f.z1[:2] - f.c[:2]) == pytest.approx(R)
    assert np.linalg.norm(f.z2[:2] - f.c[:2]) == pytest.approx(R)
    np.testing.assert_allclose(f.z1[:2], [0, 1000 - R])
    np.testing.assert_allclose(f.z2[:2], [R, 1000])
    left = fillet_geometry((0, 0, 100), (0, 1000, 100), (-300, 1000, 100), R)
    assert left.lam == -1


def test_collinear_waypoint_is_passed_straight():
    f = fillet_geometry((0, 0, 100), (0, 500, 100), (0, 1000, 100), 100.0)
    assert f.straight


def test_path_manager_sequence_on_rectangle():
    w = [(0, 0, 100), (0, 1000, 100), (300, 1000, 100), (300, 0, 100)]
    pm = FilletPathManager(w, 100.0, closed=True)
    assert isinstance(pm.update(0, 500), Line)
    seg = pm.update(0, 950)  # past H1 (z1 at y = 900)
    assert isinstance(seg, Orbit) and seg.index == 1
    seg = pm.update(150, 1000)  # past H2 (z2 at x = 100)
    assert isinstance(seg, Line) and seg.index == 2
    for x, y in [(300, 950), (300, 500), (300, 50), (150, 0), (0, 50), (0, 200)]:
        pm.update(x, y)
    assert pm.laps == 1


def test_path_manager_lead_switches_before_the_half_planes():
    w = [(0, 0, 100), (0, 1000, 100), (300, 1000, 100)]
    plain, early = FilletPathManager(w, 100.0), FilletPathManager(w, 100.0, lead=20.0)
    # z1 at y = 900, z2 at x = 100
    assert isinstance(plain.update(0, 885), Line)
    assert isinstance(early.update(0, 885), Orbit)
    assert isinstance(plain.update(85, 1000), Orbit)
    assert isinstance(early.update(85, 1000), Line)
    with pytest.raises(ValueError, match="turn lead"):
        FilletPathManager(w, 100.0, lead=100.0)


def test_path_manager_rejects_bad_input():
    with pytest.raises(ValueError):
        FilletPathManager([(0, 0, 100)], 100.0)
    with pytest.raises(ValueError):
        FilletPathManager([(0, 0, 100), (0, 1, 100)], -1.0)
    pm = FilletPathManager([(0, 0, 100), (0, 0, 100), (5, 5, 100)], 10.0)
    with pytest.raises(ValueError, match="coincide"):
        pm.update(0, 0)


def test_overlapping_fillets_of_a_closed_path_are_an_error_not_a_recursion():
    # A square of side 2.2 R: each corner's fillet takes R of both sides, so with a turn
    # lead the H2 of one corner lies past the H1 of the next, all the way round.
    a = 111.5
    sq = [(-a, -a, 100), (-a, a, 100), (a, a, 100), (a, -a, 100)]
    pm = FilletPathManager(sq, 110.4, closed=True, lead=16.25)
    with pytest.raises(ValueError, match="overlap"):
        pm.update(0.0, 0.0)  # where the hold starts: at the plan's last waypoint
    # The same square with fillets of the radius it is sized for is flown lap after lap.
    ok = FilletPathManager(sq, a / 2.5, closed=True, lead=16.25)
    assert isinstance(ok.update(0.0, 0.0), Line)


def test_hold_square_turns_at_the_radius_it_is_sized_for():
    from companion.flight import hold_mission
    from groundstation.coverage import flyability_violations

    m = hold_mission(0.0, 0.0, 100.0, 25.0, 44.6)  # 55° bank at 25 m/s
    assert m.radius == 44.6
    wp = np.array([p[:2] for p in (*m.waypoints, m.waypoints[0], m.waypoints[1])])
    assert not flyability_violations(wp, m.radius)
