"""The SITL autopilot shim: one simulated vehicle behind a MAVLink 2 interface.

It behaves like ArduPlane (fixed-wing) or ArduCopter (relay/anchor) in GUIDED mode for
the messages of SPEC §3:

* sends HEARTBEAT and SYS_STATUS at 1 Hz, ATTITUDE and HIGHRES_IMU (noisy accelerometer,
  gyro and barometer) every control step, STATUSTEXT on events; **no position**;
* answers COMMAND_LONG (arm/disarm, DO_SET_MODE, SET_MESSAGE_INTERVAL) with COMMAND_ACK;
* fixed-wing: SET_ATTITUDE_TARGET (roll and pitch from the quaternion, thrust as the
  propeller command, body rates ignored) closed by the inner attitude loop; targets
  older than ``command_timeout_s`` (3 s, as ArduPlane) trigger a wings-level loiter,
  reported as MAV_STATE_CRITICAL in HEARTBEAT and by STATUSTEXT;
* multirotor: SET_POSITION_TARGET_LOCAL_NED (position, in the frame of its estimate).

The shim is transport- and clock-agnostic: a runner (:mod:`sitl.autopilot.runner`) calls
:meth:`AutopilotShim.outgoing`, feeds :meth:`AutopilotShim.handle` and calls
:meth:`AutopilotShim.advance`; the ``time_boot_ms`` a companion echoes in its target
is the lockstep acknowledgement of that step.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from companion.mavio import mavlink2
from sitl.autopilot.fixedwing import FixedWing, FixedWingConfig
from sitl.autopilot.multirotor import Multirotor, MultirotorConfig
from sitl.autopilot.sensors import (
    BaroModel,
    BaroNoise,
    ImuModel,
    ImuNoise,
    altitude_at_pressure,
    pressure_at_altitude,
)
from sitl.autopilot.truth import VehicleTruth

__all__ = ["ShimConfig", "AutopilotShim", "TruthLog", "PLANE_MODES", "COPTER_MODES"]

log = logging.getLogger(__name__)

PLANE_MODES = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "AUTO": 10, "RTL": 11,
               "LOITER": 12, "GUIDED": 15}
COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
M = mavlink2


class ShimConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    vehicle_id: str = "fw1"
    system_id: int = 1
    kind: Literal["fixedwing", "multirotor"] = "fixedwing"
    rate_hz: float = 25.0  #: sensor stream and control step rate
    command_timeout_s: float = 3.0
    seed: int = 0
    loiter_throttle: float = 0.62  #: propeller command in the wings-level failsafe
    attitude_noise_rad: float = 0.002
    fixedwing: FixedWingConfig = FixedWingConfig()
    multirotor: MultirotorConfig = MultirotorConfig()
    imu: ImuNoise = ImuNoise()
    baro: BaroNoise = BaroNoise()


class TruthLog:
    """World-truth CSV of one vehicle (never sent to the companion)."""

    COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "speed",
               "throttle", "mode", "failsafe")

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w")  # noqa: SIM115 - closed in close()
        self._f.write(",".join(self.COLUMNS) + "\n")

    def write(self, row: tuple[Any, ...]) -> None:
        self._f.write(",".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row)
                      + "\n")

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def quaternion_to_euler(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class AutopilotShim:
    """One vehicle's autopilot: physics, sensors and the MAVLink state machine."""

    def __init__(self, config: ShimConfig, truth_log: TruthLog | None = None) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        self._rng = rng
        self.period = 1.0 / config.rate_hz
        self.truth_log = truth_log
        self.is_plane = config.kind == "fixedwing"
        if self.is_plane:
            self.fw: FixedWing | None = FixedWing(config.fixedwing, rng)
            self.mr: Multirotor | None = None
            self.dt = config.fixedwing.dt
            self.modes = PLANE_MODES
            self.mode = PLANE_MODES["LOITER"]  # launched: wings level until GUIDED
            self.armed = True
        else:
            self.fw = None
            self.mr = Multirotor(config.multirotor)
            self.dt = config.multirotor.dt
            self.modes = COPTER_MODES
            self.mode = COPTER_MODES["GUIDED"]  # hovering on station
            self.armed = True
        self.substeps = max(1, int(round(self.period / self.dt)))
        if abs(self.substeps * self.dt - self.period) > 1e-9:
            raise ValueError(
                f"{config.vehicle_id}: rate_hz {config.rate_hz} is not a whole number of "
                f"physics steps of {self.dt} s"
            )
        self.imu = ImuModel(config.imu, rng)
        self.baro = BaroModel(config.baro, rng)
        self.step_index = 0
        self.last_target_t = -math.inf
        self.failsafe = False
        self._pending: list[Any] = []
        self._f_avg = np.zeros(3)
        self._w_avg = np.zeros(3)
        self._hold_alt = config.fixedwing.init.altitude_m
        self._baro_alt = self._hold_alt
        self.acked_step = -1
        self.rx_commands = 0
        self._statustext(f"{config.vehicle_id}: SITL ready", M.MAV_SEVERITY_INFO)
        self._sample_inertial()

    # -- time -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step_index * self.period

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t * 1000.0))

    # -- MAVLink out ------------------------------------------------------------------------
    def _statustext(self, text: str, severity: int) -> None:
        self._pending.append(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def heartbeat(self) -> Any:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode == self.modes["GUIDED"]:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.failsafe:
            state = M.MAV_STATE_CRITICAL
        else:
            state = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        mtype = M.MAV_TYPE_FIXED_WING if self.is_plane else M.MAV_TYPE_QUADROTOR
        return M.MAVLink_heartbeat_message(mtype, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                           self.mode, state, 3)

    def sys_status(self, rx_errors: int = 0) -> Any:
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
        return M.MAVLink_sys_status_message(sensors, sensors, sensors, 100, 22200, 5000, 80,
                                            0, min(rx_errors, 65535), 0, 0, 0, 0)

    def outgoing(self, rx_errors: int = 0) -> list[Any]:
        """Messages to send at the current step: 1 Hz status, attitude and IMU."""
        out = self._pending
        self._pending = []
        if self.step_index % int(round(self.config.rate_hz)) == 0:
            out.append(self.heartbeat())
            out.append(self.sys_status(rx_errors))
        roll, pitch, yaw, p, q, r = self._attitude()
        n = self.config.attitude_noise_rad
        e = self._rng.normal(0.0, n, 3)
        out.append(M.MAVLink_attitude_message(self.time_boot_ms, roll + e[0], pitch + e[1],
                                              _wrap(yaw + e[2]), p, q, r))
        acc, gyro = self.imu.measure(self._f_avg, self._w_avg, self.period)
        h_true = self._altitude()
        pa = self.baro.measure(pressure_at_altitude(h_true), self.period)
        self._baro_alt = altitude_at_pressure(pa)
        fields = 0x3F | 0x200 | 0x800 | 0x1000  # acc, gyro, abs pressure, alt, temperature
        out.append(M.MAVLink_highres_imu_message(
            int(round(self.t * 1e6)), *acc, *gyro, 0.0, 0.0, 0.0, pa / 100.0, 0.0,
            self._baro_alt, 25.0, fields))
        return out

    # -- MAVLink in -------------------------------------------------------------------------
    def handle(self, msg: Any) -> list[Any]:
        """Process one received message; return immediate replies (COMMAND_ACK)."""
        mtype = msg.get_type()
        if mtype == "SET_ATTITUDE_TARGET" and self.is_plane:
            if msg.target_system not in (0, self.config.system_id):
                return []
            self._mark_ack(msg.time_boot_ms)
            if self.mode == self.modes["GUIDED"] and self.armed:
                roll, pitch, _ = quaternion_to_euler(list(msg.q))
                assert self.fw is not None
                self.fw.set_targets(roll, pitch, msg.thrust)
                self.last_target_t = self.t
                self.rx_commands += 1
                if self.failsafe:
                    self.failsafe = False
                    self._statustext("attitude targets resumed", M.MAV_SEVERITY_NOTICE)
            return []
        if mtype == "SET_POSITION_TARGET_LOCAL_NED" and not self.is_plane:
            if msg.target_system not in (0, self.config.system_id):
                return []
            self._mark_ack(msg.time_boot_ms)
            if self.mode == self.modes["GUIDED"] and self.armed:
                assert self.mr is not None
                # MAVLink local NED: x north, y east, z down; ENU internally.
                self.mr.set_target(msg.y, msg.x, -msg.z, _ned_yaw_to_heading(msg.yaw))
                self.last_target_t = self.t
                self.rx_commands += 1
            return []
        if mtype == "COMMAND_LONG":
            if msg.target_system not in (0, self.config.system_id):
                return []
            return [self._command(msg)]
        if mtype == "SET_MODE":
            if msg.target_system == self.config.system_id:
                self._set_mode(int(msg.custom_mode))
            return []
        return []

    def _mark_ack(self, time_boot_ms: int) -> None:
        if time_boot_ms == self.time_boot_ms:
            self.acked_step = self.step_index

    def _command(self, msg: Any) -> Any:
        cmd = msg.command
        result = M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            want = msg.param1 > 0.5
            if want != self.armed:
                self.armed = want
                self._statustext("armed" if want else "disarmed", M.MAV_SEVERITY_INFO)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not self._set_mode(int(msg.param2)):
                result = M.MAV_RESULT_DENIED
        elif cmd in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE):
            pass  # the shim streams ATTITUDE and HIGHRES_IMU at its step rate regardless
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        return M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                            msg.get_srcComponent())

    def _set_mode(self, custom_mode: int) -> bool:
        if custom_mode not in self.modes.values():
            return False
        if custom_mode != self.mode:
            self.mode = custom_mode
            name = next(k for k, v in self.modes.items() if v == custom_mode)
            self._statustext(f"mode {name}", M.MAV_SEVERITY_INFO)
            if custom_mode == self.modes["GUIDED"]:
                self.last_target_t = self.t  # the timeout counts from entering GUIDED
        return True

    # -- physics ----------------------------------------------------------------------------
    def advance(self) -> None:
        """Run physics to the next control step, with the failsafe check."""
        self._check_timeout()
        if self.is_plane and (self.failsafe or self.mode != self.modes["GUIDED"]):
            self._wings_level()
        f_sum = np.zeros(3)
        w_sum = np.zeros(3)
        for _ in range(self.substeps):
            if self.fw is not None:
                self.fw.step()
                f_sum += self.fw.specific_force_body()
                w_sum += self.fw.attitude_state()[3:]
            else:
                assert self.mr is not None
                self.mr.step()
                f_sum += self.mr.specific_force_body()
        self._f_avg = f_sum / self.substeps
        self._w_avg = w_sum / self.substeps
        self.step_index += 1
        if self.truth_log is not None:
            self.truth_log.write(self.truth_row())

    def _sample_inertial(self) -> None:
        if self.fw is not None:
            self._f_avg = self.fw.specific_force_body()
            self._w_avg = np.array(self.fw.attitude_state()[3:])
        else:
            assert self.mr is not None
            self._f_avg = self.mr.specific_force_body()

    def _check_timeout(self) -> None:
        if not self.is_plane or self.mode != self.modes["GUIDED"] or self.failsafe:
            return
        if self.t - self.last_target_t > self.config.command_timeout_s:
            self.failsafe = True
            self._hold_alt = self._baro_alt
            log.warning("%s: no attitude target for %.1f s: wings-level loiter",
                        self.config.vehicle_id, self.t - self.last_target_t)
            self._statustext("GUIDED timeout: wings-level loiter", M.MAV_SEVERITY_CRITICAL)

    def _wings_level(self) -> None:
        """Failsafe and pre-GUIDED flight: wings level, hold altitude on the barometer."""
        assert self.fw is not None
        pitch = math.radians(3.0) + 0.04 * (self._hold_alt - self._baro_alt)
        pitch = max(-0.2, min(0.25, pitch))
        self.fw.set_targets(0.0, pitch, self.config.loiter_throttle)

    def _attitude(self) -> tuple[float, float, float, float, float, float]:
        if self.fw is not None:
            return self.fw.attitude_state()
        assert self.mr is not None
        roll, pitch = self.mr.tilt()
        return roll, pitch, self.mr.yaw, 0.0, 0.0, 0.0

    def _altitude(self) -> float:
        if self.fw is not None:
            return self.fw.altitude
        assert self.mr is not None
        return float(self.mr.p[2])

    def truth(self) -> VehicleTruth:
        if self.fw is not None:
            return self.fw.truth()
        assert self.mr is not None
        return self.mr.truth()

    def truth_row(self) -> tuple[Any, ...]:
        tr = self.truth()
        return (self.t, tr.x, tr.y, tr.z, tr.vx, tr.vy, tr.vz, tr.roll, tr.pitch, tr.yaw,
                tr.airspeed, tr.throttle, self.mode, int(self.failsafe))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ned_yaw_to_heading(yaw: float) -> float | None:
    # In MAVLink local NED, yaw is already clockwise from north: same as our heading.
    return yaw if math.isfinite(yaw) else None
