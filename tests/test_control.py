import math

import numpy as np
import pytest

from companion.control import (
    PID,
    LateralController,
    LongitudinalController,
    SpeedCurve,
    wrap_pi,
)


def test_wrap_pi():
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


def test_pid_saturates_and_does_not_wind_up():
    pid = PID(kp=1.0, ki=1.0, limit=0.5)
    for _ in range(1000):
        u = pid.update(10.0, 0.01)
    assert u == 0.5
    assert pid.integral == pytest.approx(0.0)  # saturated from the start: no integration
    # With a small error the integrator runs and removes a steady offset.
    pid2 = PID(kp=0.0, ki=2.0, limit=10)
    for _ in range(100):
        pid2.update(0.1, 0.01)
    assert pid2.integral == pytest.approx(0.1)


def test_pid_derivative_on_measurement():
    pid = PID(kp=0.0, kd=2.0)
    assert pid.update(0.0, 0.01, y_dot=1.5) == pytest.approx(-3.0)


def test_lateral_course_error_wraps_and_saturates():
    lat = LateralController(kp=1.0, ki=0.0, bank_limit=math.radians(30))
    # Commanded 179°, at −179°: the short way is 2° to the left (negative roll).
    u = lat.update(math.radians(179), math.radians(-179), 0.04)
    assert u == pytest.approx(-math.radians(2))
    assert lat.update(math.pi / 2, -math.pi / 2 + 0.1, 0.04) == pytest.approx(math.radians(30))


def test_longitudinal_trim_and_load_factor():
    lon = LongitudinalController(kp=0.03, ki=0.0, kd=0.0, theta_trim=0.05)
    assert lon.update(100, 100, 0, 0.04) == pytest.approx(0.05)
    assert lon.update(100, 100, 0, 0.04, roll=math.radians(60)) == pytest.approx(0.1)
    assert lon.update(105, 100, 0, 0.04) == pytest.approx(0.05 + 0.15)
    assert lon.update(200, 100, 0, 0.04) == pytest.approx(math.radians(15))  # limit


def test_speed_curve_fit_and_inverse():
    p = np.linspace(0.5, 1.0, 6)
    v = 2.0 + 30 * p + 5 * p**2
    curve = SpeedCurve.fit(p, v)
    np.testing.assert_allclose(curve.coefficients, [2.0, 30.0, 5.0], atol=1e-9)
    assert curve.command_for(curve.speed(0.73)) == pytest.approx(0.73, abs=1e-3)
    assert curve.command_for(1e3) == pytest.approx(1.0)  # clamped to the fitted range


def test_speed_curve_rejects_non_monotonic_or_too_few():
    with pytest.raises(ValueError, match="monotonic"):
        SpeedCurve.fit([0.1, 0.5, 0.9], [10, 20, 5])
    with pytest.raises(ValueError, match="at least"):
        SpeedCurve.fit([0.1, 0.5], [10, 20])
