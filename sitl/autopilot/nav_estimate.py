"""The simulated autopilot's own position estimate (what it navigates on and reports).

A real ArduPlane or PX4 in a GNSS-denied area knows where it is only from what it is told
(external navigation) and from dead reckoning; its loiter, RTL and landing fly on that
estimate, and GLOBAL_POSITION_INT reports it. This module is that estimate for the shim.
It never reads the truth except through the sensor models below, so a companion that
stops sending external navigation sees the autopilot drift as a real one would.

Model: a linear Kalman filter on ``[x, y, z_r, z_i, w_e, w_n]``: ENU position, the
air-data correction ``z = z_r + i z_i`` and the horizontal wind ``w``. With the measured
air-relative velocity as a complex number ``u = V_m (sin ψ_m + i cos ψ_m)`` (east real,
north imaginary; the pitot's airspeed along the AHRS heading) the ground velocity is
``v = z u + w``, where ``z = e^{i b} / k`` undoes a pitot scale error ``k`` and a heading
error ``b``. The model is linear in the state for a known ``u``, so one linear filter
holds it all. External navigation updates position (and, with ODOMETRY, ground velocity);
while it lasts the filter learns ``z`` and ``w`` **jointly**, and uses both when it
dead-reckons afterwards. On one heading only ``z u + w`` is observed and the prior
(``z`` near 1, the wind unknown) splits it, mostly into wind; once the heading has
changed, ``z`` and ``w`` separate, which is why an autopilot that has flown turns with
position aiding dead-reckons far better than one that has flown one straight leg.

This is what the autopilots do, reduced to the horizontal plane:

* ArduPilot: EKF3 carries the wind as states (``libraries/AP_NavEKF3``, the NE wind
  states fused with the airspeed in ``AP_NavEKF3_AirDataFusion.cpp``) and dead-reckons on
  airspeed and wind when position aiding stops; the pitot ratio is learnt in flight by
  ``ARSPD_AUTOCAL`` (``libraries/AP_Airspeed/Airspeed_Calibration.cpp``: a 3-state filter,
  wind x/y and ``1/sqrt(ratio)``, wind process noise 0.01, ratio 5e-7). The compass
  error stands for EKF3's yaw and magnetometer-bias states, which position aiding
  observes once the vehicle turns.
* PX4: EKF2 estimates the wind states from airspeed and sideslip fusion
  (``src/modules/ekf2/EKF/airspeed_fusion.cpp``), and the airspeed selector's wind
  estimator (``src/lib/wind_estimator/WindEstimator.cpp``, used by
  ``src/modules/airspeed_selector``) estimates wind N/E and the true-airspeed scale
  jointly (``ASPD_WIND_NSD`` 0.1 m/s²/√Hz, ``ASPD_SCALE_NSD`` 1e-4 /s/√Hz).

The sensors have seeded errors, drawn once as before: an airspeed scale factor
(uncalibrated pitot), white airspeed noise, a heading bias and a heading random walk
(magnetometer). Height is the barometric altitude the shim measures (ArduPilot
``EK3_SRC1_POSZ`` = baro, PX4 ``EKF2_HGT_REF`` = baro, the defaults).

Acceptance rules, from the autopilots' source (docs/autopilots.md):

* ArduPilot (``libraries/GCS_MAVLink/GCS_Common.cpp`` handle_odometry / handle_vision_position_
  estimate; ``libraries/AP_VisualOdom``): ODOMETRY is dropped unless ``frame_id`` is
  MAV_FRAME_LOCAL_FRD (20) and ``child_frame_id`` MAV_FRAME_BODY_FRD (12); both it and
  VISION_POSITION_ESTIMATE are used only once the EKF origin exists (SET_GPS_GLOBAL_ORIGIN;
  later origins are ignored), only if ``VISO_TYPE`` is non-zero, and position / velocity
  only where ``EK3_SRC1_POSXY`` / ``EK3_SRC1_VELXY`` is 6 (ExternalNav) (each when the
  parameter table has it; stock VISO_TYPE 0 and sources 3 = GPS ignore it). Positions are
  taken as north/east/down metres from the origin (AP_VisualOdom with ``VISO_ORIENT`` 0 and
  the yaw already aligned, which is what the companion sends).
* PX4 (``src/modules/mavlink/mavlink_receiver.cpp``, ``src/modules/ekf2/params_external_
  vision.yaml``): EKF2 fuses external vision only for the bits set in ``EKF2_EV_CTRL``
  (bit 0 horizontal position, bit 2 velocity); **the default 0 ignores it**. ODOMETRY pose
  frames LOCAL_NED (1) or LOCAL_FRD (20); without a SET_GPS_GLOBAL_ORIGIN the positions are
  taken relative to the simulation's frame origin (EKF2 has a local position then).

No position exists before the first accepted fix, unless :meth:`NavEstimate.init_at` is
called (the shim's airborne start, initialised at the init point). All methods take the
shim's time explicitly; nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import msgspec
import numpy as np

from sitl.autopilot.geodesy import LocalFrame

__all__ = ["NavEstimateConfig", "NavEstimate", "MAV_FRAME_LOCAL_NED", "MAV_FRAME_LOCAL_FRD",
           "MAV_FRAME_BODY_FRD"]

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20

Source = Literal["none", "extnav", "dead_reckoning"]

# State layout: position, the air-data correction z (real, imaginary), wind.
_X, _Y, _ZR, _ZI, _WE, _WN = range(6)
_N = 6


class NavEstimateConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    #: A fix older than this no longer counts as external navigation [s].
    ext_timeout_s: float = 1.0
    #: Position noise of a fix when the message gives no covariance [m].
    ext_pos_sigma_m: float = 2.0
    #: Velocity noise of an ODOMETRY velocity without covariance [m/s].
    ext_vel_sigma_mps: float = 0.5
    #: Correlation time assumed for the errors of an external velocity [s]. A companion's
    #: velocity comes from its own filter, whose errors last about its fix interval (1 s
    #: here) while ODOMETRY arrives several times a second; fused as independent, each
    #: error would count several times and pull the air-data correction (an inflation of
    #: the measurement noise for time-correlated errors).
    ext_vel_corr_s: float = 1.0
    #: 1-σ airspeed scale error left after the pitot calibration (ARSPD_RATIO) [-].
    airspeed_scale_sigma: float = 0.02
    #: White airspeed noise per step [m/s].
    airspeed_noise_mps: float = 0.3
    #: 1-σ heading bias of the AHRS (compass) [deg].
    heading_bias_sigma_deg: float = 1.5
    #: Heading random walk [deg/√s].
    heading_walk_deg: float = 0.03
    #: Process noise of the air-velocity input in the filter (a position random walk,
    #: what the white airspeed noise and unmodelled errors look like to it) [m/s /√Hz].
    q_velocity_mps: float = 1.0
    #: Wind random walk in the filter [m/s /√s].
    q_wind: float = 0.008
    #: 1-σ of the wind before any fix [m/s].
    wind_sigma0_mps: float = 3.0
    #: 1-σ of the air-data correction ``z`` before any fix, per component: the airspeed
    #: scale (real part) and the heading error in radians (imaginary part); wider than
    #: the seeded errors, as an autopilot knows its calibration only roughly [-].
    air_sigma0: float = 0.05
    #: Random walk of ``z``: the compass walk and a slowly drifting pitot [1 /√s].
    q_air: float = 6e-4
    #: Time constant of the airspeed low-pass whose output, along the current heading,
    #: is the input a velocity fix is compared with. The raw sample's white noise would
    #: otherwise read as airspeed changes the ground speed does not follow, and pull the
    #: scale towards 0 (a regression on a noisy regressor); the heading is not filtered,
    #: so turns do not lag [s].
    airspeed_tau_s: float = 1.0
    #: Time constant of the climb-rate filter on the barometric height [s].
    vz_tau_s: float = 0.5


def _bits(params: Mapping[str, float], name: str, default: int) -> int:
    try:
        return int(params.get(name, default))
    except (TypeError, ValueError):
        return default


def _finite(v: float) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


class NavEstimate:
    """The autopilot's horizontal/vertical position and velocity estimate (ENU, metres)."""

    def __init__(
        self,
        personality: Literal["ardupilot", "px4"],
        params: Mapping[str, float],
        frame: LocalFrame,
        rng: np.random.Generator,
        config: NavEstimateConfig | None = None,
    ) -> None:
        if personality not in ("ardupilot", "px4"):
            raise ValueError(f"personality must be 'ardupilot' or 'px4', not {personality!r}")
        self.personality = personality
        self.params = params  # read live: a PARAM_SET on the shim's table takes effect
        self.frame = frame
        self.config = cfg = config or NavEstimateConfig()
        # Sensor errors, drawn once (seeded): what makes dead reckoning drift honestly.
        self._rng = rng
        self.airspeed_scale = 1.0 + float(rng.normal(0.0, cfg.airspeed_scale_sigma))
        self.heading_bias = math.radians(float(rng.normal(0.0, cfg.heading_bias_sigma_deg)))
        self.origin: tuple[float, float, float] | None = None
        self._origin_enu = (0.0, 0.0)
        self._x = np.zeros(_N)
        self._P = np.zeros((_N, _N))
        self.has_position = False
        self._t: float | None = None
        self._last_fix_t = -math.inf
        self._last_vel_t = -math.inf
        self._t_step: float | None = None  # the last step() [s]
        self.z = 0.0
        self.vz = 0.0
        self._have_z = False
        self._u = (0.0, 0.0)  # last air-relative velocity input (E, N)
        self._have_u = False  # no air data yet: a velocity would all look like wind
        self._u_fix = (0.0, 0.0)  # the input a velocity fix is compared with (E, N)
        self._v_f = 0.0  # low-passed measured airspeed
        self._on_ground = False
        self.rejected = 0
        self.accepted = 0

    # -- state ------------------------------------------------------------------------------
    @property
    def x(self) -> float:
        return float(self._x[0])

    @property
    def y(self) -> float:
        return float(self._x[1])

    @property
    def wind(self) -> tuple[float, float]:
        """Estimated wind (east, north) [m/s]."""
        return float(self._x[_WE]), float(self._x[_WN])

    @property
    def air_correction(self) -> tuple[float, float]:
        """Estimated ``z`` (real, imaginary): ≈ (1/k, b) for a pitot scale k and a heading
        error b [rad] (see the module doc)."""
        return float(self._x[_ZR]), float(self._x[_ZI])

    def _ground_velocity(self) -> tuple[float, float]:
        """``z u + w`` (east, north): the air-relative input corrected, plus the wind
        (none on the ground, where the input is the slide's own ground speed)."""
        ue, un = self._u
        zr, zi = float(self._x[_ZR]), float(self._x[_ZI])
        ve, vn = zr * ue - zi * un, zi * ue + zr * un
        if self._on_ground:
            return ve, vn
        return ve + float(self._x[_WE]), vn + float(self._x[_WN])

    @property
    def vx(self) -> float:
        return self._ground_velocity()[0] if self.has_position else 0.0

    @property
    def vy(self) -> float:
        return self._ground_velocity()[1] if self.has_position else 0.0

    @property
    def position_sigma_m(self) -> float:
        """1-σ horizontal position uncertainty the filter believes [m]."""
        return math.sqrt(max(0.0, float(self._P[0, 0] + self._P[1, 1])))

    def source(self, t: float) -> Source:
        if not self.has_position:
            return "none"
        return "extnav" if self.ext_fresh(t) else "dead_reckoning"

    def ext_fresh(self, t: float) -> bool:
        return t - self._last_fix_t <= self.config.ext_timeout_s

    def lat_lon_deg(self) -> tuple[float, float]:
        """Geodetic position of the estimate (for GLOBAL_POSITION_INT)."""
        return self.frame.to_geodetic_deg(self.x, self.y)

    # -- sources ----------------------------------------------------------------------------
    def init_at(self, t: float, x: float, y: float, sigma_m: float = 1.0) -> None:
        """Airborne start: the estimate begins at the init point (wind unknown)."""
        self._start(t, x, y, sigma_m)

    def _start(self, t: float, x: float, y: float, sigma_m: float) -> None:
        """Position here, ``z`` at its prior 1, the wind unknown (a real EKF resets so)."""
        cfg = self.config
        self._x[:] = (x, y, 1.0, 0.0, 0.0, 0.0)
        a0, w0 = cfg.air_sigma0 ** 2, cfg.wind_sigma0_mps ** 2
        self._P = np.diag([sigma_m ** 2, sigma_m ** 2, a0, a0, w0, w0])
        self.has_position = True
        self._t = t

    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN: the first one sets the EKF origin; later ones are ignored."""
        if self.origin is not None:
            return False
        self.origin = (float(lat_deg), float(lon_deg), float(alt_m))
        self._origin_enu = self.frame.to_enu(math.radians(lat_deg), math.radians(lon_deg))
        return True

    def _gate(self) -> tuple[bool, bool]:
        """(use position, use velocity) by the personality's rules and parameters."""
        if self.personality == "ardupilot":
            if self.origin is None:
                return False, False
            if "VISO_TYPE" in self.params and _bits(self.params, "VISO_TYPE", 0) == 0:
                return False, False
            # EKF3 fuses it only where the source is ExternalNav (6); a table without the
            # parameters is taken as set up for it.
            pos = _bits(self.params, "EK3_SRC1_POSXY", 6) == 6
            vel = _bits(self.params, "EK3_SRC1_VELXY", 6) == 6
            return pos, vel
        ev = _bits(self.params, "EKF2_EV_CTRL", 0)
        return bool(ev & 1), bool(ev & 4)

    def odometry(self, t: float, msg: Any) -> bool:
        """ODOMETRY (331); True if the estimate used it."""
        frame, child = int(msg.frame_id), int(msg.child_frame_id)
        if self.personality == "ardupilot":
            ok_frames = frame == MAV_FRAME_LOCAL_FRD and child == MAV_FRAME_BODY_FRD
        else:
            ok_frames = frame in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD)
        use_pos, use_vel = self._gate()
        if not ok_frames or not (use_pos or use_vel):
            self.rejected += 1
            return False
        vel = None
        if use_vel and all(_finite(v) for v in (msg.vx, msg.vy, msg.vz)):
            v_frd = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            if child == MAV_FRAME_BODY_FRD:
                v_ned = _quat_to_dcm(list(msg.q)) @ v_frd
            else:
                v_ned = v_frd
            vs = _cov_sigma(getattr(msg, "velocity_covariance", None),
                            self.config.ext_vel_sigma_mps)
            vel = (float(v_ned[1]), float(v_ned[0]), vs)  # east, north
        pos = None
        if use_pos and _finite(msg.x) and _finite(msg.y):
            ps = _cov_sigma(getattr(msg, "pose_covariance", None), self.config.ext_pos_sigma_m)
            pos = (float(msg.x), float(msg.y), ps)
        return self._fix(t, pos, vel)

    def vision_position(self, t: float, msg: Any) -> bool:
        """VISION_POSITION_ESTIMATE (102); True if the estimate used it."""
        use_pos, _ = self._gate()
        if not use_pos or not (_finite(msg.x) and _finite(msg.y)):
            self.rejected += 1
            return False
        ps = _cov_sigma(getattr(msg, "covariance", None), self.config.ext_pos_sigma_m)
        return self._fix(t, (float(msg.x), float(msg.y), ps), None)

    def _fix(self, t: float, pos: tuple[float, float, float] | None,
             vel: tuple[float, float, float] | None) -> bool:
        if pos is None and vel is None:
            self.rejected += 1
            return False
        self._predict_to(t)
        if pos is not None:
            north, east, sigma = pos
            e = self._origin_enu[0] + east
            n = self._origin_enu[1] + north
            if not self.has_position:
                # First fix: the estimate starts here (a real EKF resets to the first fix).
                self._start(t, e, n, sigma)
            else:
                H = np.zeros((2, _N))
                H[0, _X] = H[1, _Y] = 1.0
                self._update(H, np.array([e, n]), sigma ** 2)
        if vel is not None and self.has_position and self._have_u and not self._on_ground:
            ve, vn, sigma = vel
            # A second velocity at the same instant says nothing new: all but ignored.
            gap = max(t - self._last_vel_t, 1e-9)
            self._last_vel_t = t
            r = sigma ** 2 * max(1.0, self.config.ext_vel_corr_s / gap)
            # ground velocity = z u + w: linear in (z, w) for the known input u, so each
            # velocity observes the air-data correction and the wind together; only
            # headings that differ tell them apart.
            self._update(self._velocity_jacobian(self._u_fix), np.array([ve, vn]), r)
        if pos is None and not self.has_position:
            self.rejected += 1
            return False
        self._last_fix_t = t
        self.accepted += 1
        return True

    def _velocity_jacobian(self, u: tuple[float, float] | None = None) -> np.ndarray:
        """d(ground velocity)/d(state): ``[[u_e, -u_n, 1, 0], [u_n, u_e, 0, 1]]`` on z, w
        (``u``: the input, by default the step's raw one)."""
        ue, un = self._u if u is None else u
        H = np.zeros((2, _N))
        H[0, _ZR], H[0, _ZI], H[0, _WE] = ue, -un, 1.0
        H[1, _ZR], H[1, _ZI], H[1, _WN] = un, ue, 1.0
        return H

    def _update(self, H: np.ndarray, z: np.ndarray, r: float) -> None:
        S = H @ self._P @ H.T + r * np.eye(len(z))
        K = self._P @ H.T @ np.linalg.inv(S)
        self._x = self._x + K @ (z - H @ self._x)
        # Joseph form: the filter runs for hours of shim time at 25 Hz.
        A = np.eye(_N) - K @ H
        self._P = A @ self._P @ A.T + r * (K @ K.T)

    # -- propagation ------------------------------------------------------------------------
    def step(self, t: float, airspeed: float, yaw: float, baro_alt: float,
             on_ground: bool = False, ground_speed: float = 0.0, roll: float = 0.0,
             pitch: float = 0.0) -> None:
        """Propagate to ``t`` with the step's sensor inputs.

        Parameters
        ----------
        airspeed, yaw
            True airspeed [m/s] and heading [rad, clockwise from north]; the estimate's own
            pitot and compass models add their errors (the shim has no other copy of them).
        baro_alt
            The shim's barometric altitude [m] (its baro model's output).
        on_ground, ground_speed
            On the runway the pitot reads the wind, not motion: the land detector (here the
            vehicle's ground state) switches the input to the along-track speed of the belly
            slide (``ground_speed``, with the same scale error) and freezes the wind.
        """
        cfg = self.config
        # The sensors' own step: a fix handled at this t has already moved the filter's
        # clock, which used to skip this step's compass walk and climb-rate update.
        dt = 0.0 if self._t_step is None else max(0.0, t - self._t_step)
        self._t_step = t
        self.heading_bias += math.radians(cfg.heading_walk_deg) * math.sqrt(dt) * float(
            self._rng.normal())
        psi = yaw + self.heading_bias
        if on_ground:
            v = self.airspeed_scale * max(0.0, ground_speed)
        else:
            noise = float(self._rng.normal(0.0, cfg.airspeed_noise_mps))
            v = max(0.0, self.airspeed_scale * airspeed + noise)
            psi, h = _air_track(roll, pitch, psi, self.vz / v if v > 5.0 else 0.0)
            v *= h
        self._predict_to(t)
        self._u = (v * math.sin(psi), v * math.cos(psi))
        if self._have_u and dt > 0:
            self._v_f += dt / (cfg.airspeed_tau_s + dt) * (v - self._v_f)
        else:
            self._v_f = v
        self._u_fix = (self._v_f * math.sin(psi), self._v_f * math.cos(psi))
        self._have_u = True
        self._on_ground = on_ground
        # height: barometer, climb rate low-passed
        if self._have_z and dt > 0:
            a = dt / (cfg.vz_tau_s + dt)
            self.vz += a * ((baro_alt - self.z) / dt - self.vz)
        self.z = float(baro_alt)
        self._have_z = True
        if self._t is None:
            self._t = t

    def _predict_to(self, t: float) -> None:
        if self._t is None:
            self._t = t
            return
        dt = t - self._t
        if dt <= 0:
            return
        self._t = t
        if not self.has_position:
            return
        cfg = self.config
        # x += (z u + w) dt: linear in the state for the held input u (on the ground the
        # wind does not move the vehicle and is not learnt).
        H = self._velocity_jacobian()
        if self._on_ground:
            H[:, _WE:] = 0.0
        F = np.eye(_N)
        F[_X:_Y + 1, :] += dt * H
        self._x = F @ self._x
        qv = cfg.q_velocity_mps ** 2 * dt
        qa = cfg.q_air ** 2 * dt
        qw = 0.0 if self._on_ground else cfg.q_wind ** 2 * dt
        self._P = F @ self._P @ F.T + np.diag([qv, qv, qa, qa, qw, qw])


def _air_track(roll: float, pitch: float, yaw: float, sin_gamma: float) -> tuple[float, float]:
    """Horizontal direction [rad] and horizontal share of the air-relative velocity.

    The air velocity lies in the body x-z plane (no sideslip: the synthetic sideslip
    both EKFs fuse on a plane, EKF3 ``FuseSideslip``, EKF2 ``EKF2_FUSE_BETA``), at the
    angle of attack that makes its climb angle the barometer's: ``sin γ = -v_down / V``.
    In a banked turn that direction is not the heading: it lies ``α sin φ`` outside it
    (about 1.5° at 30° of bank here), which a heading-only model would learn as a
    compass error in every turn. The horizontal share is ``cos γ`` (EKF3's airspeed
    fusion predicts the true airspeed from all three velocity components)."""
    sf, cf = math.sin(roll), math.cos(roll)
    st, ct = math.sin(pitch), math.cos(pitch)
    sp, cp = math.sin(yaw), math.cos(yaw)
    # -v_down/V = sin θ cos α - cos φ cos θ sin α = sin γ  ->  α
    a, b = cf * ct, st
    r = math.hypot(a, b)
    alpha = math.atan2(b, a) - math.asin(max(-1.0, min(1.0, sin_gamma / r)))
    sa, ca = math.sin(alpha), math.cos(alpha)
    north = ct * cp * ca + (cf * st * cp + sf * sp) * sa
    east = ct * sp * ca + (cf * st * sp - sf * cp) * sa
    return math.atan2(east, north), math.hypot(east, north)


def _cov_sigma(cov: Any, default: float) -> float:
    """1-σ from the first diagonal element of a MAVLink upper-triangle covariance (NaN: none)."""
    try:
        c = float(cov[0])
    except (TypeError, IndexError, ValueError):
        return default
    if not math.isfinite(c) or c <= 0:
        return default
    return max(0.1, math.sqrt(c))


def _quat_to_dcm(q: list[float]) -> np.ndarray:
    """Body-to-NED rotation of a MAVLink quaternion (w, x, y, z)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
