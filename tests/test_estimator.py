import math

import numpy as np
import pytest

from companion.estimator import (
    AltitudeFilter,
    G,
    HorizontalKF,
    ImuAcceleration,
    LowPass,
    PositionFix,
    body_to_enu,
    world_acceleration,
)


def test_body_to_enu_axes():
    # Heading east (yaw 90°), level: body forward = east, body right = south, down = -up.
    r = body_to_enu(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    # Nose up 90° heading north: body forward points up.
    np.testing.assert_allclose(body_to_enu(0, math.pi / 2, 0) @ [1, 0, 0], [0, 0, 1], atol=1e-12)


def test_world_acceleration_removes_gravity_in_a_coordinated_turn():
    phi = math.radians(30)
    # Coordinated level turn: the accelerometer reads n·g along body −z.
    f_body = np.array([0.0, 0.0, -G / math.cos(phi)])
    a = world_acceleration(f_body, phi, 0.0, 0.0)  # heading north, banked right
    assert a[2] == pytest.approx(0.0, abs=1e-9)
    assert a[0] == pytest.approx(G * math.tan(phi))  # centripetal, towards the east


def test_filtered_acceleration_does_not_lag_a_steady_turn():
    # 55° bank at 25 m/s: R = 44.6 m, the centripetal acceleration (14 m/s²) turns at
    # V/R = 0.56 rad/s. Filtered in the body frame, where the specific force is constant,
    # it comes out exact; filtered in the world frame it lags by ωτ.
    phi, v, tau, dt = math.radians(55), 25.0, 0.1, 0.04
    omega = G * math.tan(phi) / v
    f_body = np.array([0.0, 0.0, -G / math.cos(phi)])
    body, world = ImuAcceleration(tau), LowPass(tau)
    for k in range(200):
        yaw = omega * k * dt
        raw, filt = body.update(f_body, phi, 0.0, yaw, dt)
        lagged = world.update(raw, dt)
    truth = G * math.tan(phi) * np.array([math.cos(yaw), -math.sin(yaw)])  # towards the centre
    np.testing.assert_allclose(raw[:2], truth, atol=1e-9)
    np.testing.assert_allclose(filt[:2], truth, atol=1e-9)
    assert np.linalg.norm(lagged[:2] - truth) > 0.6  # what the world-frame filter left


def _truth(t):
    # Constant acceleration in x, constant velocity in y.
    return 0.5 * 0.4 * t * t, 3.0 * t, 0.4 * t, 3.0, 0.4, 0.0


def test_kf_tracks_constant_acceleration_with_noisy_fixes():
    rng = np.random.default_rng(3)
    kf = HorizontalKF(5.0, -5.0, 0.0, 0.0, pos_sigma0=10.0)
    dt = 0.04
    errs = []
    for k in range(1, 1500):
        t = k * dt
        x, y, vx, vy, ax, ay = _truth(t)
        kf.predict(dt)
        a_meas = np.array([ax, ay]) + rng.normal(0, 0.1, 2)
        if k % 25 == 0:
            e = rng.normal(0, 2.0, 2)
            kf.update_fix(PositionFix(t, x + e[0], y + e[1], ((4.0, 0.0), (0.0, 4.0))), a_meas)
        else:
            kf.update_acceleration(a_meas)
        if t > 20:
            ex, ey = kf.position
            errs.append(math.hypot(ex - x, ey - y))
    assert np.sqrt(np.mean(np.square(errs))) < 1.5  # well below the 2 m fix noise
    vx_e, vy_e = kf.velocity
    assert vx_e == pytest.approx(0.4 * 1499 * dt, abs=0.5)
    assert vy_e == pytest.approx(3.0, abs=0.5)


def test_kf_dead_reckons_between_fixes():
    kf = HorizontalKF(0.0, 0.0, 10.0, 0.0, pos_sigma0=1.0, vel_sigma0=0.1)
    for _ in range(250):  # 10 s at 25 Hz, no fixes, no acceleration
        kf.predict(0.04)
        kf.update_acceleration(np.zeros(2))
    x, y = kf.position
    assert x == pytest.approx(100.0, abs=1.0)
    cov0 = kf.position_cov[0, 0]
    assert cov0 > 1.0  # uncertainty grows without fixes


def test_altitude_filter_converges_to_baro_with_noise():
    rng = np.random.default_rng(0)
    f = AltitudeFilter(omega=0.8)
    for _ in range(2000):
        f.update(100.0 + rng.normal(0, 0.3), 0.0, 0.04)
    assert f.h == pytest.approx(100.0, abs=0.3)
    assert abs(f.h_dot) < 0.3


def test_a_reset_fix_restarts_position_and_velocity():
    from companion.estimator import HorizontalKF, PositionFix

    kf = HorizontalKF(0.0, 0.0, vx0=8.0, vy0=25.0, pos_sigma0=1.0, vel_sigma0=3.0)
    kf.predict(0.04)
    fix = PositionFix(1.0, 120.0, -40.0, ((4.0, 0.0), (0.0, 4.0)), reset=True, vx=0.5, vy=24.0)
    kf.update_fix(fix, np.zeros(2))
    assert kf.position == (120.0, -40.0)
    assert kf.velocity == (0.5, 24.0)
    assert np.allclose(kf.position_cov, np.diag([4.0, 4.0]))
    assert kf.kf.P[1, 1] == 9.0  # velocity uncertain again
