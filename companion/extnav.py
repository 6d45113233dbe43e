"""The companion's position estimate, told to the autopilot as external navigation.

In a GNSS-denied area the autopilot's own fallbacks (loiter, RTL, landing) need a
position; the companion has one (SMACOF fixes + Kalman filter). Each autopilot takes it
in its own message and frame:

* ArduPilot: ODOMETRY with ``frame_id`` MAV_FRAME_LOCAL_FRD and ``child_frame_id``
  MAV_FRAME_BODY_FRD (any other pair is dropped silently by ``handle_odometry``): position
  in the local frame (x north, y east, z down), attitude quaternion, velocity in the body
  frame (ArduPilot rotates it by the quaternion), covariance; the EKF origin set first by
  SET_GPS_GLOBAL_ORIGIN (needed without GNSS; ignored once an origin exists).
  Sources: EK3_SRC1_POSXY/VELXY = 6 (ExternalNav), VISO_TYPE = MAV.
* PX4: VISION_POSITION_ESTIMATE (local NED, Euler attitude, covariance), fused when
  EKF2_EV_CTRL has bit 0 (horizontal position); SET_GPS_GLOBAL_ORIGIN too, so its global
  position (RTL) exists.

The companion's frame is ENU (x east, y north, z up) with yaw the heading clockwise from
north (ATTITUDE.yaw); MAVLink's local frames are NED. Sent at ``rate_hz`` (>= 5: ArduPilot
wants >= 4 Hz, PX4 suggests 30-50 Hz for vision; 10 Hz is the default).

The way back: a companion that starts while the vehicle flies (restarted in flight) has
no estimate of its own, and the autopilot's is the best there is (it holds what it was
last told and dead-reckons since). :func:`autopilot_position` reads it, in the companion's
frame, from LOCAL_POSITION_NED (the EKF's own local frame, whose origin is the one this
frame's SET_GPS_GLOBAL_ORIGIN set: the extnav frame itself) or GLOBAL_POSITION_INT (lat/lon
on the WGS-84 tangent plane at ``origin``, as the SITL shim's frame; ArduPilot's own
location offsets use a sphere, a 0.5 % scale difference at these latitudes: 5 m at 1 km
from the origin). Both autopilots send GLOBAL_POSITION_INT (ArduPilot SRx_POSITION with
LOCAL_POSITION_NED; PX4 onboard at 50 Hz, LOCAL_POSITION_NED at 30 Hz), neither one while
it has no position.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.autopilots import ExtNavKind
from companion.mavio import mavlink2 as M

__all__ = [
    "MIN_RATE_HZ",
    "ExternalNav",
    "AutopilotPosition",
    "autopilot_position",
    "geodetic_to_enu",
    "enu_to_ned",
    "body_from_ned",
    "upper_triangle",
    "euler_to_quaternion",
]

MIN_RATE_HZ = 5.0
#: How often the EKF origin is sent again [s].
ORIGIN_REPEAT_S = 10.0
#: Attitude 1-σ reported with the pose [rad]: the autopilot's own AHRS is better; this
#: only keeps the covariance meaningful (ArduPilot derives an angle error from it).
ATTITUDE_SIGMA_RAD = 0.05


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """ENU (east, north, up) -> NED (north, east, down)."""
    return y, x, -z


#: WGS-84 semi-major axis [m] and first eccentricity squared.
_WGS84_A, _WGS84_E2 = 6378137.0, 6.69437999014e-3
#: A position further than this from the origin [m] is none of this system's (a km-scale
#: zone): a corrupted message, not an estimate to start from.
MAX_AUTOPILOT_POSITION_M = 1e6


def geodetic_to_enu(lat_deg: float, lon_deg: float,
                    origin: tuple[float, float, float]) -> tuple[float, float]:
    """East, north [m] of a latitude and longitude [deg] on the WGS-84 tangent plane at
    ``origin`` (lat, lon [deg], alt): the meridian and prime-vertical radii at the origin,
    accurate to centimetres over a mission's few kilometres."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    s = math.sin(lat0)
    w = 1.0 - _WGS84_E2 * s * s
    m = _WGS84_A * (1.0 - _WGS84_E2) / w**1.5
    n = _WGS84_A / math.sqrt(w)
    return ((math.radians(lon_deg) - lon0) * n * math.cos(lat0),
            (math.radians(lat_deg) - lat0) * m)


@dataclass(frozen=True)
class AutopilotPosition:
    """The autopilot's own horizontal estimate in the companion's ENU frame."""

    t: float  #: its stamp [s, the autopilot's boot clock]
    x: float
    y: float
    vx: float
    vy: float
    source: str  #: the message it came in


def autopilot_position(msg: Any, origin: tuple[float, float, float]) -> AutopilotPosition | None:
    """The autopilot's estimate from a LOCAL_POSITION_NED or GLOBAL_POSITION_INT (None for
    any other message, and for one not finite or further than
    :data:`MAX_AUTOPILOT_POSITION_M` from the origin)."""
    mtype = msg.get_type()
    try:  # a received message: never raises (a field of another type is no position)
        if mtype == "LOCAL_POSITION_NED":
            vals = (float(msg.y), float(msg.x), float(msg.vy), float(msg.vx))
        elif mtype == "GLOBAL_POSITION_INT":
            e, n = geodetic_to_enu(msg.lat / 1e7, msg.lon / 1e7, origin)
            vals = (e, n, msg.vy / 100.0, msg.vx / 100.0)
        else:
            return None
        t = float(msg.time_boot_ms) / 1000.0
    except (TypeError, ValueError, AttributeError, OverflowError):
        return None
    if not all(math.isfinite(v) for v in (t, *vals)):
        return None
    if max(abs(vals[0]), abs(vals[1])) > MAX_AUTOPILOT_POSITION_M or max(abs(vals[2]),
                                                                         abs(vals[3])) > 1e3:
        return None
    return AutopilotPosition(t, *vals, source=mtype)


def _rotation_ned_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def body_from_ned(v_ned: Sequence[float], roll: float, pitch: float,
                  yaw: float) -> tuple[float, float, float]:
    """A NED vector in the body FRD frame of the z-y-x Euler attitude."""
    r = _rotation_ned_from_body(roll, pitch, yaw)
    v = r.T @ np.asarray(v_ned, float)
    return float(v[0]), float(v[1]), float(v[2])


def upper_triangle(diagonal: Sequence[float]) -> list[float]:
    """MAVLink's row-major upper triangle (21 values for 6x6) of a diagonal covariance."""
    n = len(diagonal)
    out: list[float] = []
    for i in range(n):
        for j in range(i, n):
            out.append(float(diagonal[i]) if i == j else 0.0)
    return out


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """[w, x, y, z] of the z-y-x Euler angles (MAVLink's attitude quaternion)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class ExternalNav:
    """Builds the external-navigation messages of one autopilot family, rate-limited.

    ``origin``: latitude, longitude [deg] and altitude AMSL [m] of the companion's ENU
    frame origin, sent once as SET_GPS_GLOBAL_ORIGIN before the first estimate.
    """

    def __init__(self, kind: ExtNavKind, target_system: int,
                 origin: tuple[float, float, float], rate_hz: float = 10.0) -> None:
        if rate_hz < MIN_RATE_HZ:
            raise ValueError(f"external navigation rate {rate_hz:g} Hz is below "
                             f"{MIN_RATE_HZ:g} Hz")
        if kind not in ("ardupilot_odometry", "px4_vision"):
            raise ValueError(f"unknown external navigation kind {kind!r}")
        self.kind = kind
        self.target_system = target_system
        self.origin = origin
        self.period = 1.0 / rate_hz
        self.origin_sent = False
        self.sent = 0
        self._next = -math.inf
        self._origin_next = -math.inf

    def due(self, now: float) -> bool:
        # Half a millisecond of slack: a 25 Hz step sequence must not skip a due slot
        # because of float rounding.
        return now >= self._next - 5e-4

    def messages(self, now: float, time_usec: int, position_enu: Sequence[float],
                 velocity_enu: Sequence[float], attitude: Sequence[float],
                 pos_sigma_m: float, vel_sigma_mps: float,
                 reset_counter: int = 0) -> list[Any]:
        """The messages to send now (the origin first, once), or [] when not due.

        ``attitude``: roll, pitch, yaw [rad] (yaw clockwise from north); ``time_usec``: the
        stamp of the estimate on the link's clock [µs]."""
        if not self.due(now):
            return []
        self._next = max(self._next + self.period, now + self.period - 5e-4)
        out: list[Any] = []
        # The origin again every ORIGIN_REPEAT_S: a datagram may be lost, or the autopilot
        # may boot after the first. ArduPilot ignores it once it has an origin; PX4 sets it
        # again, and it is the same one.
        if now >= self._origin_next - 5e-4:
            self._origin_next = now + ORIGIN_REPEAT_S
            lat, lon, alt = self.origin
            out.append(M.MAVLink_set_gps_global_origin_message(
                self.target_system, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round(alt * 1000.0)), int(time_usec)))
            self.origin_sent = True
        roll, pitch, yaw = (float(a) for a in attitude)
        n, e, d = enu_to_ned(*(float(p) for p in position_enu))
        pv = float(pos_sigma_m) ** 2
        av = ATTITUDE_SIGMA_RAD ** 2
        pose_cov = upper_triangle([pv, pv, pv, av, av, av])
        if self.kind == "ardupilot_odometry":
            v_ned = enu_to_ned(*(float(v) for v in velocity_enu))
            vb = body_from_ned(v_ned, roll, pitch, yaw)
            vv = float(vel_sigma_mps) ** 2
            vel_cov = upper_triangle([vv, vv, vv, math.nan, math.nan, math.nan])
            out.append(M.MAVLink_odometry_message(
                int(time_usec), M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, n, e, d,
                euler_to_quaternion(roll, pitch, yaw), *vb, math.nan, math.nan, math.nan,
                pose_cov, vel_cov, reset_counter % 256, M.MAV_ESTIMATOR_TYPE_NAIVE, 0))
        else:
            out.append(M.MAVLink_vision_position_estimate_message(
                int(time_usec), n, e, d, roll, pitch, yaw, pose_cov, reset_counter % 256))
        self.sent += 1
        return out
