"""Horizontal state estimation: the paper's linear Kalman filter (§II-A, eq. 1–7).

State χ = [x ẋ ẍ y ẏ ÿ]ᵀ (ENU metres), constant-acceleration model
χ_{k+1} = F_k χ_k + ω_k with F_k = blockdiag(C_k, C_k),

    C_k = [[1, ΔT, ΔT²/2],
           [0, 1,  ΔT    ],
           [0, 0,  1     ]],

and H = I₆: a position fix (from relative localization) brings the position, the
velocity derived from consecutive fixes and the IMU acceleration; between fixes the
filter dead-reckons on the IMU acceleration alone (the ẍ, ÿ rows of H). R comes from
the fix's own covariance. An autopilot that sends no IMU message leaves the filter the
airspeed along the heading as a velocity pseudo-measurement (the ẋ, ẏ rows), and fixes
without their acceleration rows. The IMU specific force is rotated to the world frame with the
autopilot's attitude and gravity removed, after a low-pass filter in the body frame
(:class:`ImuAcceleration`).

Altitude is separate: a complementary filter on barometric altitude and vertical
acceleration (:class:`AltitudeFilter`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

__all__ = [
    "PositionFix",
    "fix_usable",
    "body_to_enu",
    "world_acceleration",
    "LowPass",
    "ImuAcceleration",
    "HorizontalKF",
    "AltitudeFilter",
    "pressure_altitude",
]

G = 9.80665

# International Standard Atmosphere, troposphere: the autopilots' barometric altitude.
_P0, _T0, _L, _R = 101325.0, 288.15, 0.0065, 287.05287


def pressure_altitude(press_hpa: float) -> float:
    """ISA altitude [m] of a static pressure [hPa] (SCALED_PRESSURE's ``press_abs``): the
    formula the autopilots (and the SITL shim) give HIGHRES_IMU's ``pressure_alt`` by."""
    return _T0 / _L * (1.0 - (press_hpa * 100.0 / _P0) ** (_R * _L / G))


@dataclass(frozen=True)
class PositionFix:
    """A horizontal position measurement with its covariance (from localization)."""

    t: float
    x: float
    y: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    #: the filter's own state is the suspect: restart it here, at velocity (vx, vy)
    reset: bool = False
    vx: float = 0.0
    vy: float = 0.0


#: A fix further than this from the origin [m], or with a larger sigma, is no fix of a
#: vehicle of this system (a km-scale zone): a corrupted or overflowing one.
MAX_FIX_M = 1e7


def fix_usable(fix: PositionFix) -> bool:
    """Whether a fix is finite and in range: position and velocity within
    :data:`MAX_FIX_M`, a symmetric covariance with positive, finite variances (under
    ``MAX_FIX_M²``) and a correlation within ±1."""
    vals = (fix.t, fix.x, fix.y, fix.vx, fix.vy)
    if not all(math.isfinite(v) for v in vals) or max(abs(v) for v in vals[1:]) > MAX_FIX_M:
        return False
    try:
        (sxx, sxy), (syx, syy) = fix.cov
        sxx, sxy, syx, syy = float(sxx), float(sxy), float(syx), float(syy)
    except (TypeError, ValueError):
        return False
    if not all(math.isfinite(v) for v in (sxx, sxy, syx, syy)):
        return False
    if not (0.0 < sxx < MAX_FIX_M**2 and 0.0 < syy < MAX_FIX_M**2):
        return False
    if abs(sxy - syx) > 1e-6 * (sxx + syy):
        return False
    return sxy * syx <= sxx * syy


def body_to_enu(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix taking body FRD vectors to ENU (yaw clockwise from north)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # Body FRD → NED (z-y-x Euler angles), then NED → ENU.
    r_nb = np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )
    ned_to_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    return ned_to_enu @ r_nb


def world_acceleration(f_body: np.ndarray, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Kinematic acceleration in ENU from the accelerometer's specific force (FRD)."""
    return _kinematic(body_to_enu(roll, pitch, yaw), f_body)


def _kinematic(r_body_to_enu: np.ndarray, f_body: np.ndarray) -> np.ndarray:
    a = r_body_to_enu @ np.asarray(f_body, float)
    a[2] -= G
    return a


@dataclass
class LowPass:
    """First-order low-pass y ← y + α (u − y), α = ΔT / (τ + ΔT)."""

    tau: float
    y: np.ndarray | None = None

    def update(self, u: np.ndarray, dt: float) -> np.ndarray:
        u = np.asarray(u, float)
        if self.y is None:
            self.y = u.copy()
        else:
            self.y = self.y + (dt / (self.tau + dt)) * (u - self.y)
        return self.y


class ImuAcceleration:
    """World-frame kinematic acceleration (ENU) from the accelerometer's specific force.

    The specific force is low-pass filtered in the body frame and then rotated with the
    attitude of the moment. In a steady turn it is constant in the body frame, while the
    world-frame (centripetal) acceleration turns at ω = V/R: a filter in the world frame
    would lag it by ωτ and leave an error of about a·ωτ (0.8 m/s² at 55° bank and 25 m/s
    for τ = 0.1 s), which the Kalman filter dead-reckons through every turn.
    """

    def __init__(self, tau: float) -> None:
        self.lp = LowPass(tau)

    def update(self, f_body: np.ndarray, roll: float, pitch: float, yaw: float,
               dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(raw, filtered)`` world-frame accelerations [m/s²] (gravity removed)."""
        r = body_to_enu(roll, pitch, yaw)
        return _kinematic(r, f_body), _kinematic(r, self.lp.update(f_body, dt))


class HorizontalKF:
    """The paper's constant-acceleration LKF, on filterpy's ``KalmanFilter``."""

    def __init__(
        self,
        x0: float,
        y0: float,
        vx0: float = 0.0,
        vy0: float = 0.0,
        pos_sigma0: float = 10.0,
        vel_sigma0: float = 3.0,
        jerk_psd: float = 0.5,
        accel_sigma: float = 0.3,
    ) -> None:
        kf = KalmanFilter(dim_x=6, dim_z=6)
        kf.x = np.array([x0, vx0, 0.0, y0, vy0, 0.0], float)
        kf.P = np.diag([pos_sigma0**2, vel_sigma0**2, 1.0, pos_sigma0**2, vel_sigma0**2, 1.0])
        self.vel_sigma0 = vel_sigma0
        kf.H = np.eye(6)
        self.kf = kf
        self.jerk_psd = jerk_psd
        self.accel_sigma = accel_sigma
        self._dt: float | None = None
        # F_k and Q per ΔT: jittered autopilot stamps give a handful of distinct ΔT (whole
        # ms), each built once.
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._H_acc = np.zeros((2, 6))
        self._H_acc[0, 2] = self._H_acc[1, 5] = 1.0
        self._H_vel = np.zeros((2, 6))
        self._H_vel[0, 1] = self._H_vel[1, 4] = 1.0
        self._R_acc = np.eye(2) * accel_sigma**2
        self._last_fix: PositionFix | None = None
        self.rejected_fixes = 0  #: fixes not finite or out of range (:func:`fix_usable`)

    def predict(self, dt: float) -> None:
        """Propagate by ΔT with F_k of eq. (2)–(3) and white-jerk process noise."""
        if dt <= 0:
            return
        if dt != self._dt:
            fq = self._fq.get(dt)
            if fq is None:
                c = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
                fq = (np.kron(np.eye(2), c),
                      Q_discrete_white_noise(dim=3, dt=dt, var=self.jerk_psd, block_size=2))
                if len(self._fq) < 256:
                    self._fq[dt] = fq
            self.kf.F, self.kf.Q = fq
            self._dt = dt
        self.kf.predict()

    def restart(self, x: float, y: float, vx: float, vy: float, pos_sigma: float,
                vel_sigma: float) -> None:
        """Start again at (x, y) moving at (vx, vy), with these 1-σ [m, m/s] and no
        correlation: the estimate of another source taken over (the autopilot's own, when
        the companion starts in flight), or none at all (a large ``pos_sigma``, so the
        first fix is taken whole). The previous fix is forgotten: a velocity derived across
        the restart would be the jump, not the motion."""
        kf = self.kf
        kf.x = np.array([x, vx, 0.0, y, vy, 0.0], float)
        p2, v2 = pos_sigma**2, vel_sigma**2
        kf.P = np.diag([p2, v2, 1.0, p2, v2, 1.0])
        self._last_fix = None

    def at_rest(self) -> None:
        """It is known to stand still (on the runway): velocity and acceleration zero."""
        self.kf.x[[1, 2, 4, 5]] = 0.0

    def update_acceleration(self, a_xy: np.ndarray) -> None:
        """Dead-reckoning update with the world-frame IMU acceleration (rows ẍ, ÿ of H)."""
        self.kf.update(np.asarray(a_xy, float), R=self._R_acc, H=self._H_acc)

    def update_velocity(self, v_xy: np.ndarray, sigma: float) -> None:
        """Velocity pseudo-measurement (rows ẋ, ẏ of H), e.g. airspeed along the heading
        when the autopilot sends no IMU; ``sigma`` [m/s] covers the unknown wind."""
        self.kf.update(np.asarray(v_xy, float), R=np.eye(2) * sigma**2, H=self._H_vel)

    def update_fix(self, fix: PositionFix, a_xy: np.ndarray | None) -> None:
        """Full update z = [x ẋ ẍ y ẏ ÿ] with velocity derived from the previous fix; a
        ``reset`` fix restarts the position there, velocity uncertain again. Without an
        IMU (``a_xy`` None) the acceleration rows are left out. A fix that is not finite or
        out of range (:func:`fix_usable`) is not taken (counted in :attr:`rejected_fixes`):
        one would make the whole state NaN, for good."""
        if not fix_usable(fix):
            self.rejected_fixes += 1
            return
        kf, prev = self.kf, self._last_fix
        cov = np.asarray(fix.cov, float)
        if fix.reset:
            kf.x[0], kf.x[1], kf.x[3], kf.x[4] = fix.x, fix.vx, fix.y, fix.vy
            v2 = self.vel_sigma0**2
            kf.P = np.diag([cov[0, 0], v2, 1.0, cov[1, 1], v2, 1.0])
            kf.P[0, 3] = kf.P[3, 0] = cov[0, 1]
            self._last_fix = fix
            return
        if prev is not None and 0.2 < fix.t - prev.t < 5.0:
            dt = fix.t - prev.t
            vx, vy = (fix.x - prev.x) / dt, (fix.y - prev.y) / dt
            var_v = (np.diag(cov) + np.diag(np.asarray(prev.cov, float))) / dt**2
            if a_xy is not None:
                z = np.array([fix.x, vx, a_xy[0], fix.y, vy, a_xy[1]])
                r = np.diag([cov[0, 0], var_v[0], self.accel_sigma**2,
                             cov[1, 1], var_v[1], self.accel_sigma**2])
                r[0, 3] = r[3, 0] = cov[0, 1]
                kf.update(z, R=r, H=np.eye(6))
            else:
                rows = [0, 1, 3, 4]
                z = np.array([fix.x, vx, fix.y, vy])
                r = np.diag([cov[0, 0], var_v[0], cov[1, 1], var_v[1]])
                r[0, 2] = r[2, 0] = cov[0, 1]
                kf.update(z, R=r, H=np.eye(6)[rows])
        else:
            h = np.zeros((2, 6))
            h[0, 0] = h[1, 3] = 1.0
            kf.update(np.array([fix.x, fix.y]), R=cov, H=h)
        self._last_fix = fix

    @property
    def position(self) -> tuple[float, float]:
        return float(self.kf.x[0]), float(self.kf.x[3])

    @property
    def velocity(self) -> tuple[float, float]:
        return float(self.kf.x[1]), float(self.kf.x[4])

    @property
    def position_cov(self) -> np.ndarray:
        return self.kf.P[np.ix_([0, 3], [0, 3])].copy()


@dataclass
class AltitudeFilter:
    """Second-order complementary filter of barometric altitude and vertical acceleration.

    ĥ̇ ← ĥ̇ + ΔT (a_z + k₂ (h_baro − ĥ)),  ĥ ← ĥ + ΔT (ĥ̇ + k₁ (h_baro − ĥ)),
    with k₁ = 2ω, k₂ = ω² (critically damped crossover at ω rad/s).
    """

    omega: float = 0.8
    h: float | None = None
    h_dot: float = 0.0

    def update(self, h_baro: float, a_up: float, dt: float) -> float:
        if self.h is None:
            self.h = h_baro
            return self.h
        e = h_baro - self.h
        self.h_dot += dt * (a_up + self.omega**2 * e)
        self.h += dt * (self.h_dot + 2.0 * self.omega * e)
        return self.h
