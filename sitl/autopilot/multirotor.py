"""Kinematic quadrotor for relays and anchors (SPEC §3): speed- and acceleration-limited.

The vehicle tracks a position set-point: v_des = sat_{v_max}(k_p (p_target − p)), and
the velocity approaches v_des with at most a_max of acceleration. Anchors are the same
model that is never commanded, so they hold their position.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from sitl.autopilot.truth import VehicleTruth

__all__ = ["MultirotorConfig", "Multirotor"]


class MultirotorConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    dt: float = 0.04
    x: float = 0.0
    y: float = 0.0
    altitude_m: float = 30.0
    heading_deg: float = 0.0
    max_speed_mps: float = 12.0
    max_accel_mps2: float = 3.0
    max_climb_mps: float = 3.0
    position_gain: float = 0.8
    #: Error of the vehicle's own position estimate (truth = estimate − offset) [m]:
    #: set-points arrive in the estimate's frame, so it hovers off by this much.
    frame_offset_x: float = 0.0
    frame_offset_y: float = 0.0


class Multirotor:
    def __init__(self, config: MultirotorConfig) -> None:
        self.config = config
        self.t = 0.0
        self._offset = np.array([config.frame_offset_x, config.frame_offset_y, 0.0])
        self.p = np.array([config.x, config.y, config.altitude_m], float) - self._offset
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.target = self.p.copy()
        self.yaw = math.radians(config.heading_deg)

    def set_target(self, x: float, y: float, z: float, yaw: float | None = None) -> None:
        """Position set-point in the frame of the vehicle's own estimate."""
        self.target = np.array([x, y, z], float) - self._offset
        if yaw is not None and math.isfinite(yaw):
            self.yaw = yaw

    def step(self) -> None:
        c, dt = self.config, self.config.dt
        e = self.target - self.p
        v_des = c.position_gain * e
        h = float(np.hypot(v_des[0], v_des[1]))
        if h > c.max_speed_mps:
            v_des[:2] *= c.max_speed_mps / h
        v_des[2] = float(np.clip(v_des[2], -c.max_climb_mps, c.max_climb_mps))
        dv = v_des - self.v
        n = float(np.linalg.norm(dv))
        lim = c.max_accel_mps2 * dt
        if n > lim:
            dv *= lim / n
        self.a = dv / dt
        self.v = self.v + dv
        self.p = self.p + self.v * dt
        self.t += dt

    def tilt(self) -> tuple[float, float]:
        """Roll and pitch a real quadrotor would hold for the current acceleration."""
        g = 9.80665
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        fwd = self.a[0] * sy + self.a[1] * cy
        right = self.a[0] * cy - self.a[1] * sy
        return math.atan2(right, g), -math.atan2(fwd, g)

    def truth(self) -> VehicleTruth:
        roll, pitch = self.tilt()
        return VehicleTruth(self.t, *map(float, self.p), *map(float, self.v), roll, pitch,
                            self.yaw, float(np.hypot(self.v[0], self.v[1])), 0.0)

    def specific_force_body(self) -> np.ndarray:
        """Accelerometer reading in body FRD (small-angle, level body)."""
        g = 9.80665
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        fwd = self.a[0] * sy + self.a[1] * cy
        right = self.a[0] * cy - self.a[1] * sy
        return np.array([fwd, right, -(g + self.a[2])])
