"""The companion's side of its MAVLink link to one autopilot.

Heartbeats both ways (1 Hz), GUIDED mode and arming requested until confirmed, attitude
and position targets stamped with the autopilot time they answer, and loss detection:
``lost`` once nothing valid has arrived for ``loss_timeout_s`` on the link's clock.
Works the same against the SITL shim, ArduPlane/ArduCopter or PX4 (their GUIDED/offboard
semantics differ only in the mode number, which is configurable).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from albatross.clock import Clock
from companion.mavio import MavEndpoint, mavlink2

__all__ = ["AutopilotLink", "euler_to_quaternion"]

log = logging.getLogger(__name__)
M = mavlink2

GUIDED_PLANE = 15
GUIDED_COPTER = 4


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """[w, x, y, z] of the z-y-x Euler angles (MAVLink's attitude quaternion)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


class AutopilotLink:
    """Link supervision and command helpers over a :class:`MavEndpoint`."""

    def __init__(
        self,
        endpoint: MavEndpoint,
        clock: Clock,
        target_system: int = 1,
        loss_timeout_s: float = 2.0,
        heartbeat_hz: float = 1.0,
        guided_mode: int | None = None,
        name: str = "companion",
    ) -> None:
        self.endpoint = endpoint
        self.clock = clock
        self.target_system = target_system
        self.loss_timeout_s = loss_timeout_s
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.guided_mode = guided_mode
        self.name = name
        self.last_rx: float | None = None
        self.lost = False
        self.loss_events = 0
        self.mode: int | None = None
        self.armed = False
        self.autopilot_state: int | None = None
        self.vehicle_type: int | None = None
        self.status_texts: list[tuple[float, str]] = []
        self._next_heartbeat = -math.inf
        self._next_request = -math.inf

    # -- receiving --------------------------------------------------------------------------
    def handle(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.target_system:
            return
        self.last_rx = self.clock.now()
        if self.lost:
            self.lost = False
            log.warning("%s: autopilot link restored", self.name)
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS or msg.type == M.MAV_TYPE_ONBOARD_CONTROLLER:
                return
            self.vehicle_type = msg.type
            self.mode = msg.custom_mode
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.autopilot_state = msg.system_status
            if self.guided_mode is None:
                plane = msg.type == M.MAV_TYPE_FIXED_WING
                self.guided_mode = GUIDED_PLANE if plane else GUIDED_COPTER
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.status_texts.append((self.clock.now(), text))
            log.info("%s: autopilot says: %s", self.name, text)

    @property
    def connected(self) -> bool:
        return self.last_rx is not None and not self.lost

    @property
    def guided(self) -> bool:
        return self.mode is not None and self.mode == self.guided_mode

    @property
    def autopilot_failsafe(self) -> bool:
        return self.autopilot_state == M.MAV_STATE_CRITICAL

    # -- periodic service -------------------------------------------------------------------
    def service(self) -> None:
        """Heartbeat, mode/arm requests, loss check; call every step or wait cycle."""
        now = self.clock.now()
        if now >= self._next_heartbeat:
            self.endpoint.send(M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                M.MAV_STATE_ACTIVE, 3))
            self._next_heartbeat = now + self.heartbeat_period
        if self.last_rx is not None and not self.lost and now - self.last_rx > self.loss_timeout_s:
            self.lost = True
            self.loss_events += 1
            log.warning("%s: autopilot link lost (silent for %.1f s)", self.name,
                        now - self.last_rx)
        if self.connected and now >= self._next_request and self.guided_mode is not None:
            if not self.guided:
                self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                             self.guided_mode)
            if not self.armed:
                self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self._next_request = now + 1.0

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.endpoint.send(M.MAVLink_command_long_message(self.target_system, 1, command, 0, *p))

    # -- targets ----------------------------------------------------------------------------
    def send_attitude_target(self, time_boot_ms: int, roll: float, pitch: float, yaw: float,
                             thrust: float) -> None:
        mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        self.endpoint.send(M.MAVLink_set_attitude_target_message(
            time_boot_ms, self.target_system, 1, mask, euler_to_quaternion(roll, pitch, yaw),
            0.0, 0.0, 0.0, min(max(thrust, 0.0), 1.0)))

    def send_position_target(self, time_boot_ms: int, x: float, y: float, z: float,
                             yaw: float = math.nan) -> None:
        """Position set-point in ENU metres (sent as MAVLink local NED)."""
        mask = 0x9F8  # ignore velocity, acceleration and yaw rate: position (+ yaw) only
        if not math.isfinite(yaw):
            mask |= 0x400  # ignore yaw too
            yaw = 0.0
        self.endpoint.send(M.MAVLink_set_position_target_local_ned_message(
            time_boot_ms, self.target_system, 1, M.MAV_FRAME_LOCAL_NED, mask & 0xFFFF,
            y, x, -z, 0, 0, 0, 0, 0, 0, yaw, 0))
