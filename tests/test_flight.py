"""Flight tests: the real JSBSim SITL and the companion, lockstep, faster than real time."""

import math

import numpy as np
import pytest

from companion.flight import Mission, rectangle_mission
from companion.vehicle import load_vehicle_config
from sitl.missions.single_aircraft import calibrate_speed_curve, fly_inprocess


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle_config()


@pytest.fixture(scope="module")
def rectangle_flight(vehicle):
    return fly_inprocess(rectangle_mission(), vehicle, seed=7)


@pytest.mark.sitl
def test_rectangle_meets_tracking_bounds(rectangle_flight, vehicle):
    r = rectangle_flight
    m = r.metrics
    assert r.companion.radius == pytest.approx(vehicle.turn_radius(25.0))
    assert r.companion.radius == pytest.approx(25**2 / (9.80665 * math.tan(math.radians(30))))
    assert m.laps == 1 and m.line_samples > 1000 and m.turn_samples > 400
    assert m.cross_track_rms_m <= 3.0
    assert m.cross_track_max_m <= 10.0
    assert m.altitude_rms_m <= 2.0
    assert m.speed_rms_mps <= 1.0
    assert m.turn_overshoot_max_m <= 15.0


@pytest.mark.sitl
def test_rectangle_flown_in_guided_without_failsafe(rectangle_flight):
    mode = rectangle_flight.column("mode")
    failsafe = rectangle_flight.column("failsafe")
    assert (mode[25:] == 15).all()  # GUIDED from the first second on
    assert not failsafe.any()


@pytest.mark.sitl
def test_same_seed_identical_flight_bit_for_bit(vehicle):
    mission = Mission.from_points([(0, 100, 100), (0, 900, 100), (300, 900, 100)])
    a = fly_inprocess(mission, vehicle, seed=3, duration=40.0, evaluate=False)
    b = fly_inprocess(mission, vehicle, seed=3, duration=40.0, evaluate=False)
    c = fly_inprocess(mission, vehicle, seed=4, duration=40.0, evaluate=False)
    assert a.truth.shape == b.truth.shape
    assert np.array_equal(a.truth, b.truth)
    assert not np.array_equal(a.truth, c.truth)


@pytest.mark.sitl
@pytest.mark.parametrize("speed", [18.0, 35.0])
def test_controllable_across_speed_envelope(vehicle, speed):
    mission = Mission.from_points([(0, 0, 100), (0, 5000, 100)], speed=speed)
    r = fly_inprocess(mission, vehicle, seed=1, duration=70.0, evaluate=False)
    late = r.truth[:, 0] > 30.0
    v = r.column("speed")[late]
    z = r.column("z")[late]
    x = r.column("x")[late]
    assert abs(v.mean() - speed) < 1.0
    assert np.sqrt(np.mean((z - 100.0) ** 2)) < 2.0
    assert np.abs(x).max() < 5.0


@pytest.mark.sitl
def test_throttle_calibration_recovers_shipped_curve(vehicle):
    curve, points = calibrate_speed_curve(vehicle, np.array([0.55, 0.75, 0.95]), trial_s=30.0,
                                          settle_s=15.0)
    speeds = [v for _, v in points]
    assert speeds == sorted(speeds)
    shipped = vehicle.speed_curve()
    for p in (0.6, 0.8):
        assert curve.speed(p) == pytest.approx(shipped.speed(p), abs=0.5)


def test_hover_companion_believes_a_rest_to_cruise_straight_transit():
    from companion.flight import HoverCompanion

    c = HoverCompanion(None, (0.0, 0.0, 40.0), speed_mps=10.0, accel_mps2=2.0)
    assert c.believed(5.0) == (0.0, 0.0, 40.0)
    c.t = 10.0
    assert c.move_to((0.0, 1000.0, 40.0)) == pytest.approx(105.0)
    assert c.believed(10.0) == (0.0, 0.0, 40.0)
    assert c.believed(12.0)[1] == pytest.approx(4.0)  # ½ a t² while accelerating
    assert c.believed(20.0)[1] == pytest.approx(100.0 - 25.0)  # then cruise, 25 m behind
    assert c.believed(200.0) == (0.0, 1000.0, 40.0)
    c.t = 15.0  # the same order repeated (the station sends each one three times) ...
    assert c.move_to((0.0, 1000.0, 40.0)) == pytest.approx(100.0)  # ... is the time left
    assert c.believed(20.0)[1] == pytest.approx(100.0 - 25.0)  # and the profile goes on
    c.t = 20.0  # a new order mid-way starts from where it believes it is
    c.move_to((0.0, 0.0, 40.0))
    assert c.believed(20.0)[1] == pytest.approx(75.0)
