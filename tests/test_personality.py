"""The shim's ArduPlane and PX4 personalities at the MAVLink level.

Each test drives a shim through real MAVLink 2 frames over a memory pipe from a scripted
ground station, and checks what the autopilot it imitates would answer (the sources are
cited in sitl/autopilot/personality.py and shim.py).
"""

from __future__ import annotations

import math
import struct
import threading
import time

import numpy as np
import pytest

from albatross.clock import WallClock
from companion.mavio import MavEndpoint, MemoryTransport, memory_pipe
from companion.mavio import mavlink2 as M
from sitl.autopilot.personality import ARDUPLANE, PX4, airframe_params, px4_mode
from sitl.autopilot.runner import run_shim
from sitl.autopilot.shim import AutopilotShim, ShimConfig, TelemetryConfig, TruthLog

RATE = 25


class Bench:
    """A shim and a scripted ground station (system 255) joined by a memory pipe."""

    def __init__(self, **cfg):
        a, b = memory_pipe()
        self.shim = AutopilotShim(ShimConfig(**cfg))
        self.ap = MavEndpoint(a, self.shim.config.system_id, 1)
        self.gcs = MavEndpoint(b, 255, 190)
        self.rx: list = []

    def step(self, n: int = 1, answer=None) -> None:
        for _ in range(n):
            for m in self.shim.outgoing():
                self.ap.send(m)
            got = self.gcs.poll()
            self.rx += got
            if answer is not None:
                answer(self, got)
            for m in self.ap.poll():
                for r in self.shim.handle(m):
                    self.ap.send(r)
            self.shim.advance()
        self.rx += self.gcs.poll()

    def run(self, seconds: float, answer=None) -> None:
        self.step(int(round(seconds * RATE)), answer)

    def send(self, msg) -> None:
        self.gcs.send(msg)

    def command(self, cmd: int, *params: float) -> int:
        """Send a COMMAND_LONG and return the result of its (one) COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.rx)
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        self.step()
        acks = [m for m in self.rx[n0:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, f"command {cmd}: {len(acks)} acks"
        return acks[0].result

    def since(self, n0: int, mtype: str) -> list:
        return [m for m in self.rx[n0:] if m.get_type() == mtype]

    def heartbeat(self):
        return [m for m in self.rx if m.get_type() == "HEARTBEAT"][-1]

    def texts(self) -> list[str]:
        return [m.text for m in self.rx if m.get_type() == "STATUSTEXT"]


def setpoint(b: Bench, got) -> None:
    """An offboard/GUIDED companion: a level attitude target on every ATTITUDE."""
    for m in got:
        if m.get_type() == "ATTITUDE":
            q = [1.0, 0.0, 0.0, 0.0]
            b.send(M.MAVLink_set_attitude_target_message(m.time_boot_ms, 1, 1, 0x07, q, 0, 0, 0,
                                                         0.6))


# -- heartbeat and modes ---------------------------------------------------------------------
def test_heartbeat_encodes_each_autopilot():
    ap = Bench(start="airborne")
    ap.step()
    hb = ap.heartbeat()
    assert (hb.autopilot, hb.type, hb.custom_mode) == (M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                       M.MAV_TYPE_FIXED_WING, 12)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    px = Bench(personality="px4", start="airborne")
    px.step()
    hb = px.heartbeat()
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER
    ground = Bench()
    ground.step()
    hb = ground.heartbeat()
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 0 and hb.system_status == M.MAV_STATE_STANDBY  # MANUAL


def test_arduplane_do_set_mode():
    b = Bench(start="airborne")
    b.step()
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 15) == M.MAV_RESULT_ACCEPTED
    b.step()
    assert b.heartbeat().custom_mode == 15
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 99) == M.MAV_RESULT_FAILED
    assert b.command(M.MAV_CMD_DO_SET_MODE, 0, 11) == M.MAV_RESULT_UNSUPPORTED  # no custom flag
    assert b.shim.mode == 15
    n0 = len(b.rx)
    b.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11))
    b.step()
    ack = b.since(n0, "COMMAND_ACK")
    assert [(a.command, a.result) for a in ack] == [(11, M.MAV_RESULT_ACCEPTED)]
    b.step()
    assert b.heartbeat().custom_mode == 11  # RTL


def test_px4_do_set_mode_main_and_sub():
    b = Bench(personality="px4", start="airborne")
    b.step()
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 5) == M.MAV_RESULT_ACCEPTED
    b.step()
    assert b.heartbeat().custom_mode == px4_mode(4, 5)  # AUTO.RTL
    # The packed word cast to a main mode is no mode: ACCEPTED, nothing changes.
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, float(px4_mode(6))) == M.MAV_RESULT_ACCEPTED
    b.step()
    assert b.heartbeat().custom_mode == px4_mode(4, 5)
    # OFFBOARD needs a setpoint stream for more than 1 s.
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    b.step()
    assert any("Offboard" in t for t in b.texts())
    b.run(1.5, setpoint)
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED
    b.step()
    hb = b.heartbeat()
    assert hb.custom_mode == px4_mode(6)
    # HEARTBEAT.hpp: offboard attitude control is no auto mode.
    assert hb.base_mode & M.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert not hb.base_mode & (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED)
    n0 = len(b.rx)
    b.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_mode(4, 3)))
    b.step()
    assert [(a.command, a.result) for a in b.since(n0, "COMMAND_ACK")] == [
        (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED)]
    b.step()
    assert b.heartbeat().custom_mode == px4_mode(4, 3)


def test_mode_change_sends_a_heartbeat_at_once():
    b = Bench(start="airborne")
    b.step(3)  # past the 1 Hz heartbeat of step 0
    n0 = len(b.rx)
    b.command(M.MAV_CMD_DO_SET_MODE, 1, 11)
    b.step()
    assert [h.custom_mode for h in b.since(n0, "HEARTBEAT")] == [11]


# -- arming ----------------------------------------------------------------------------------
@pytest.mark.parametrize("pers, refused", [("ardupilot", M.MAV_RESULT_FAILED),
                                           ("px4", M.MAV_RESULT_TEMPORARILY_REJECTED)])
def test_disarm_in_flight_refused_unless_forced(pers, refused):
    b = Bench(personality=pers, start="airborne")
    b.step()
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED  # armed already
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == refused
    assert b.shim.armed and b.shim.truth().throttle > 0.1
    b.step()
    if pers == "px4":
        assert "Disarming denied: not landed" in b.texts()
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    b.run(1.0)
    assert not b.shim.armed
    assert not b.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    b.step(5)
    assert b.shim.truth().throttle == 0.0  # the motor stops with the disarm


@pytest.mark.parametrize("pers, refused", [("ardupilot", M.MAV_RESULT_FAILED),
                                           ("px4", M.MAV_RESULT_TEMPORARILY_REJECTED)])
def test_arming_on_the_ground_needs_a_position(pers, refused):
    b = Bench(personality=pers)
    b.step()
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == refused
    assert not b.shim.armed
    b.step()
    assert b.texts()[-1] == (ARDUPLANE if pers == "ardupilot" else PX4).texts["no_position"]
    assert not b.since(0, "GLOBAL_POSITION_INT")
    if pers == "ardupilot":  # 2989 skips the checks
        assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == M.MAV_RESULT_ACCEPTED
        assert b.shim.armed
        assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED  # on ground
        assert not b.shim.armed


def test_external_nav_gives_a_position_home_and_arming():
    stock = Bench()
    stock.send(M.MAVLink_vision_position_estimate_message(0, 0, 0, 0, 0, 0, 0))
    stock.step()
    assert not stock.shim.est.has_position  # VISO_TYPE 0: no visual odometry backend
    b = Bench(params={"VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6})
    b.step()
    o_lat, o_lon = 24.4, 54.4
    b.send(M.MAVLink_set_gps_global_origin_message(1, int(o_lat * 1e7), int(o_lon * 1e7), 0))
    for k in range(10):
        b.send(M.MAVLink_odometry_message(
            k * 200_000, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0,
            [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.1] + [0] * 20, [0.1] + [0] * 20))
        b.step(5)
    assert b.shim.est.has_position
    st = b.since(0, "SYS_STATUS")[-1]
    assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    assert b.command(M.MAV_CMD_REQUEST_MESSAGE, 242) == M.MAV_RESULT_ACCEPTED
    assert b.since(0, "HOME_POSITION")
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    b.run(1.0)
    gpi = b.since(0, "GLOBAL_POSITION_INT")[-1]
    assert gpi.lat / 1e7 == pytest.approx(o_lat, abs=1e-4)
    assert gpi.lon / 1e7 == pytest.approx(o_lon, abs=1e-4)


# -- flight commands -------------------------------------------------------------------------
def test_arduplane_flight_commands():
    b = Bench(start="airborne")
    b.step()
    assert b.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 50) == M.MAV_RESULT_FAILED
    assert b.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_UNSUPPORTED
    assert b.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert b.shim.mode == 11
    assert b.command(M.MAV_CMD_DO_LAND_START) == M.MAV_RESULT_ACCEPTED
    assert b.shim.mode == 10 and b.shim.nav.behaviour == "land"
    assert b.command(31999) == M.MAV_RESULT_UNSUPPORTED


def test_px4_flight_commands():
    b = Bench(personality="px4", start="airborne")
    b.step()
    # Commander.cpp 1.15: NAV_TAKEOFF is the mode change, in the air too (climb, then Hold).
    assert b.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
    assert b.shim.mode == px4_mode(4, 2)
    assert b.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    assert b.shim.mode == px4_mode(4, 5)
    assert b.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert b.shim.mode == px4_mode(4, 6)
    b.step()
    assert b.shim.nav.behaviour == "land"
    assert "Landing at current position" in b.texts()
    ground = Bench(personality="px4")
    ground.step()
    # No position: AUTO modes are not available.
    assert ground.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_do_reposition_per_personality():
    lat, lon = 24.401, 54.401
    for pers, without_flag in (("ardupilot", M.MAV_RESULT_FAILED),
                               ("px4", M.MAV_RESULT_UNSUPPORTED)):
        b = Bench(personality=pers, start="airborne")
        b.step()
        n0 = len(b.rx)
        b.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                             M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                             int(lat * 1e7), int(lon * 1e7), 80))
        b.step()
        assert b.since(n0, "COMMAND_ACK")[0].result == without_flag
        n0 = len(b.rx)
        b.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                             M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, 0,
                                             int(lat * 1e7), int(lon * 1e7), 80))
        b.step()
        assert b.since(n0, "COMMAND_ACK")[0].result == M.MAV_RESULT_ACCEPTED
        assert b.shim.mode_name == ("GUIDED" if pers == "ardupilot" else "AUTO.LOITER")
        x, y = b.shim.fw.frame.to_enu(math.radians(lat), math.radians(lon))
        if pers == "ardupilot":
            assert b.shim.nav.guided_wp[:2] == pytest.approx((x, y))


# -- telemetry -------------------------------------------------------------------------------
def _count(b: Bench, n0: int, mtype: str) -> int:
    return len(b.since(n0, mtype))


def test_arduplane_default_rates_and_set_message_interval():
    b = Bench(start="airborne")
    b.run(4.0)
    assert _count(b, 0, "ATTITUDE") == 4  # SR EXTRA1 1 Hz
    assert _count(b, 0, "HIGHRES_IMU") == 0  # in no stream group
    assert _count(b, 0, "EXTENDED_SYS_STATE") == 0
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 40_000) == M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 40_000) == M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 200_000) == M.MAV_RESULT_ACCEPTED
    n0 = len(b.rx)
    b.run(2.0)
    assert _count(b, n0, "ATTITUDE") == 50
    assert _count(b, n0, "HIGHRES_IMU") == 50
    assert _count(b, n0, "EXTENDED_SYS_STATE") == 10
    assert b.since(n0, "EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_IN_AIR
    n0 = len(b.rx)
    assert b.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 30) == M.MAV_RESULT_ACCEPTED
    iv = b.since(n0, "MESSAGE_INTERVAL")
    assert [(m.message_id, m.interval_us) for m in iv] == [(30, 40_000)]
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == M.MAV_RESULT_ACCEPTED
    n0 = len(b.rx)
    b.run(2.0)
    assert _count(b, n0, "ATTITUDE") == 0
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == M.MAV_RESULT_ACCEPTED  # default
    n0 = len(b.rx)
    b.run(3.0)
    assert _count(b, n0, "ATTITUDE") == 3
    # Faster than the step: every step, no more.
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 500) == M.MAV_RESULT_ACCEPTED
    n0 = len(b.rx)
    b.run(1.0)
    assert _count(b, n0, "ATTITUDE") == 25
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_FAILED


def test_px4_onboard_rates():
    b = Bench(personality="px4", start="airborne")
    b.run(2.0)
    assert _count(b, 0, "ATTITUDE") == 50  # 100 Hz capped at the step rate
    assert _count(b, 0, "HIGHRES_IMU") == 50
    assert _count(b, 0, "EXTENDED_SYS_STATE") == 10
    assert _count(b, 0, "SYS_STATUS") == 10
    assert _count(b, 0, "GLOBAL_POSITION_INT") == 50


def test_rates_are_per_channel():
    b = Bench(start="airborne")
    b.step()
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 40_000) == M.MAV_RESULT_ACCEPTED
    s = b.shim
    s.outgoing(0, 1)  # a second endpoint appears (e.g. a ground station's)
    s.advance()
    got = []
    for _ in range(25):
        b.step()
        got += [m.get_type() for m in s.outgoing(0, 1)]
    assert got.count("ATTITUDE") == 1  # channel 1 keeps its SR1 default
    assert _count(b, len(b.rx) - 200, "ATTITUDE") >= 25


def test_highres_imu_absent_build():
    b = Bench(start="airborne", telemetry=TelemetryConfig(highres_imu=False))
    b.step()
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 40_000) == M.MAV_RESULT_FAILED
    b.step()
    assert "No ap_message for mavlink id (105)" in b.texts()
    assert b.command(M.MAV_CMD_REQUEST_MESSAGE, 105) == M.MAV_RESULT_FAILED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 27, 40_000) == M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 26, 40_000) == M.MAV_RESULT_ACCEPTED
    n0 = len(b.rx)
    b.run(2.0)
    assert _count(b, n0, "HIGHRES_IMU") == 0
    raw = b.since(n0, "RAW_IMU")
    assert len(raw) == 50 and len(b.since(n0, "SCALED_IMU")) == 50
    assert -1300 < np.mean([m.zacc for m in raw]) < -950  # mG: 1 g and a loiter's bank
    with pytest.raises(ValueError, match="stream_hz.HIGHRES_IMU"):
        AutopilotShim(ShimConfig(telemetry=TelemetryConfig(highres_imu=False,
                                                           stream_hz={"HIGHRES_IMU": 25})))


def test_attitude_and_imu_stamped_apart_with_jitter():
    tel = TelemetryConfig(att_imu_offset_ms=3.5, jitter_ms=5.0,
                          stream_hz={"ATTITUDE": 25, "HIGHRES_IMU": 25})
    b = Bench(personality="px4", start="airborne", telemetry=tel)
    b.run(40.0)
    att = [m.time_boot_ms for m in b.since(0, "ATTITUDE")]
    imu = [m.time_usec / 1000 for m in b.since(0, "HIGHRES_IMU")]
    assert len(att) == len(imu) == 1000
    d = np.array(att) - np.array(imu)
    assert d.mean() == pytest.approx(3.5, abs=0.6)
    assert d.std() == pytest.approx(5.0, abs=0.6)
    assert np.all(np.diff(att) > 0)  # kept monotonic
    plain = Bench(start="airborne", telemetry=TelemetryConfig(stream_hz={"ATTITUDE": 25,
                                                                         "HIGHRES_IMU": 25}))
    plain.run(1.0)
    assert ([m.time_boot_ms for m in plain.since(0, "ATTITUDE")]
            == [m.time_usec // 1000 for m in plain.since(0, "HIGHRES_IMU")])


def test_drop_fraction_spares_command_acks():
    b = Bench(personality="px4", start="airborne",
              telemetry=TelemetryConfig(drop_fraction=0.05))
    b.run(60.0)
    n = _count(b, 0, "ATTITUDE")
    assert 1500 * 0.92 < n < 1500 * 0.98
    heavy = Bench(start="airborne", telemetry=TelemetryConfig(drop_fraction=0.5))
    for _ in range(40):
        heavy.command(M.MAV_CMD_REQUEST_MESSAGE, 148)  # asserts one ack each
    assert len(heavy.since(0, "AUTOPILOT_VERSION")) == 40
    with pytest.raises(ValueError, match="drop_fraction"):
        AutopilotShim(ShimConfig(telemetry=TelemetryConfig(drop_fraction=1.0)))


def test_impairments_leave_the_flight_alone():
    """The impairments draw from their own random stream: the vehicle flies the same."""
    a = Bench(start="airborne")
    b = Bench(start="airborne", telemetry=TelemetryConfig(att_imu_offset_ms=3.5, jitter_ms=5,
                                                          drop_fraction=0.05))
    a.run(5.0)
    b.run(5.0)
    ta, tb = a.shim.truth(), b.shim.truth()
    assert (ta.x, ta.y, ta.z) == (tb.x, tb.y, tb.z)


def test_requested_messages_are_sent():
    for pers in ("ardupilot", "px4"):
        b = Bench(personality=pers, start="airborne")
        b.step()
        n0 = len(b.rx)
        assert b.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        (v,) = b.since(n0, "AUTOPILOT_VERSION")
        major = v.flight_sw_version >> 24
        assert major == (4 if pers == "ardupilot" else 1)
        assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        n0 = len(b.rx)
        assert b.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
        assert len(b.since(n0, "AUTOPILOT_VERSION")) == 1
        n0 = len(b.rx)
        assert b.command(M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
        (h,) = b.since(n0, "HOME_POSITION")
        assert h.latitude / 1e7 == pytest.approx(24.4, abs=1e-5) and h.altitude == 0
        n0 = len(b.rx)
        assert b.command(M.MAV_CMD_REQUEST_MESSAGE, 30) == M.MAV_RESULT_ACCEPTED
        assert len(b.since(n0, "ATTITUDE")) >= 1
        assert b.command(M.MAV_CMD_REQUEST_MESSAGE, 4321) == M.MAV_RESULT_FAILED
    ground = Bench()
    ground.step()
    assert ground.command(M.MAV_CMD_REQUEST_MESSAGE, 242) == M.MAV_RESULT_FAILED  # no home
    assert ground.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0) == M.MAV_RESULT_FAILED
    n0 = len(ground.rx)
    ground.send(M.MAVLink_autopilot_version_request_message(1, 1))
    ground.step()
    assert len(ground.since(n0, "AUTOPILOT_VERSION")) == 1


def test_global_position_from_the_estimate_only():
    b = Bench(start="airborne")
    b.run(3.0)
    gpi = b.since(0, "GLOBAL_POSITION_INT")
    assert len(gpi) == 3
    assert gpi[-1].relative_alt / 1000 == pytest.approx(b.shim.truth().z, abs=5)
    ground = Bench(personality="px4")
    ground.run(3.0)
    assert not ground.since(0, "GLOBAL_POSITION_INT")
    ess = ground.since(0, "EXTENDED_SYS_STATE")
    assert ess and ess[-1].landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_sys_status_and_vfr_hud():
    b = Bench(start="airborne")
    b.run(2.0)
    st = b.since(0, "SYS_STATUS")[-1]
    need = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
    assert st.onboard_control_sensors_health & need == need
    hud = b.since(0, "VFR_HUD")[-1]
    assert hud.airspeed == pytest.approx(b.shim.truth().airspeed, abs=0.5)
    assert hud.alt == pytest.approx(b.shim.truth().z, abs=3)
    ground = Bench()
    ground.step()
    st = ground.since(0, "SYS_STATUS")[-1]
    assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_timesync_answers_with_own_clock():
    b = Bench(start="airborne")
    b.step(10)
    n0 = len(b.rx)
    b.send(M.MAVLink_timesync_message(0, 123456789))
    b.step()
    (ts,) = b.since(n0, "TIMESYNC")
    assert ts.ts1 == 123456789
    assert ts.tc1 == pytest.approx(10 * 0.04 * 1e9, abs=1e6)


# -- parameters ------------------------------------------------------------------------------
def _param_id(m) -> str:
    return m.param_id if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")


def test_parameter_protocol():
    b = Bench(personality="px4", start="airborne", params={"COM_OF_LOSS_T": 2.0})
    b.step()
    b.send(M.MAVLink_param_request_list_message(1, 1))
    b.run(1.0)
    vals = b.since(0, "PARAM_VALUE")
    names = {_param_id(m): m for m in vals}
    assert len(vals) == vals[0].param_count == len(names)
    assert sorted(m.param_index for m in vals) == list(range(len(vals)))
    assert names["COM_OF_LOSS_T"].param_value == pytest.approx(2.0)
    # PX4 sends integers bytewise in the float's place.
    act = names["COM_OBL_RC_ACT"]
    assert act.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 0
    n0 = len(b.rx)
    wire = struct.unpack("<f", struct.pack("<i", 5))[0]
    b.send(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire, M.MAV_PARAM_TYPE_INT32))
    b.step()
    (pv,) = b.since(n0, "PARAM_VALUE")
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 5
    assert b.shim.params["COM_OBL_RC_ACT"] == 5
    n0 = len(b.rx)
    b.send(M.MAVLink_param_request_read_message(1, 1, b"NAV_LOITER_RAD", -1))
    b.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    b.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
    b.step()
    assert [_param_id(m) for m in b.since(n0, "PARAM_VALUE")] == ["NAV_LOITER_RAD"]
    ap = Bench(start="airborne")
    ap.step()
    n0 = len(ap.rx)
    ap.send(M.MAVLink_param_request_read_message(1, 1, b"WP_LOITER_RAD", -1))
    ap.step()
    (pv,) = ap.since(n0, "PARAM_VALUE")
    assert pv.param_value == 60.0 and pv.param_type == M.MAV_PARAM_TYPE_INT16  # cast
    with pytest.raises(ValueError, match="params.COM_OF_LOSS_T"):
        AutopilotShim(ShimConfig(params={"COM_OF_LOSS_T": 1.0}))  # not an ArduPlane one


def test_sr_parameter_and_request_data_stream_set_group_rates():
    b = Bench(start="airborne")
    b.step()
    b.send(M.MAVLink_param_set_message(1, 1, b"SR0_EXTRA1", 5.0, M.MAV_PARAM_TYPE_INT16))
    b.step()
    n0 = len(b.rx)
    b.run(2.0)
    assert _count(b, n0, "ATTITUDE") == 10
    b.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1))
    b.step()
    n0 = len(b.rx)
    b.run(2.0)
    assert _count(b, n0, "GLOBAL_POSITION_INT") == 10


# -- GUIDED / OFFBOARD -----------------------------------------------------------------------
def test_arduplane_guided_timeout_keeps_the_mode(tmp_path):
    log = TruthLog(tmp_path / "t.csv")
    b = Bench(start="airborne", telemetry=TelemetryConfig(stream_hz={"ATTITUDE": 25}))
    b.shim.truth_log = log
    b.step()
    b.command(M.MAV_CMD_DO_SET_MODE, 1, 15)
    b.run(2.0, setpoint)
    assert not b.shim.failsafe
    b.run(3.2)
    assert b.shim.failsafe and b.shim.mode == 15
    assert b.heartbeat().system_status == M.MAV_STATE_ACTIVE  # not a failsafe for ArduPlane
    b.run(1.0, setpoint)
    assert not b.shim.failsafe
    log.close()
    rows = np.genfromtxt(tmp_path / "t.csv", delimiter=",", names=True)
    assert rows["failsafe"].max() == 1 and rows["failsafe"][-1] == 0
    assert np.all(np.isfinite(rows["est_x"])) and rows["armed"].min() == 1


def test_px4_offboard_loss_takes_the_configured_action():
    b = Bench(personality="px4", start="airborne", params={"COM_OBL_RC_ACT": 4})  # Land
    b.run(1.5, setpoint)
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED
    b.run(2.0, setpoint)
    assert b.shim.mode == px4_mode(6)
    b.run(1.3)  # silence > COM_OF_LOSS_T (1 s)
    assert b.shim.mode == px4_mode(4, 6)  # AUTO.LAND
    b.step()
    assert b.heartbeat().system_status == M.MAV_STATE_CRITICAL
    assert any(t.startswith("Failsafe") for t in b.texts())


# -- lockstep --------------------------------------------------------------------------------
def test_lockstep_waits_only_for_sent_attitudes():
    b = Bench(start="airborne")  # ATTITUDE at 1 Hz
    s = b.shim
    s.outgoing()
    assert s.awaiting_ack
    stamp = s.att_stamp_ms
    s.handle(_nvi(stamp + 1))
    assert s.awaiting_ack  # a wrong stamp is no acknowledgement
    s.handle(_nvi(stamp))
    assert not s.awaiting_ack
    s.advance()
    s.outgoing()
    assert not s.awaiting_ack  # no ATTITUDE this step: nothing to wait for
    dropped = AutopilotShim(ShimConfig(start="airborne", telemetry=TelemetryConfig(
        drop_fraction=0.5, stream_hz={"ATTITUDE": 25})))
    waits = []
    for _ in range(200):
        dropped.outgoing()
        waits.append(dropped.awaiting_ack)
        dropped.advance()
    assert 60 < sum(waits) < 140


def _nvi(stamp: int):
    return _decoded(M.MAVLink_named_value_int_message(stamp, b"LOCKSTEP", 0))


def _decoded(msg):
    a, b = memory_pipe()
    MavEndpoint(a, 190, 191).send(msg)
    (m,) = MavEndpoint(b, 1, 1).poll()
    return m


def test_run_shim_lockstep_on_named_value_acks():
    """run_shim waits for each sent ATTITUDE's LOCKSTEP ack and for nothing else."""
    a, b = memory_pipe()
    shim = AutopilotShim(ShimConfig(start="airborne"))  # ATTITUDE at 1 Hz
    ep = MavEndpoint(a, 1, 1)
    comp = MavEndpoint(b, 190, 191)
    acked = []

    def companion():
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and len(acked) < 3:
            for m in comp.poll():
                if m.get_type() == "ATTITUDE":
                    acked.append(m.time_boot_ms)
                    comp.send(M.MAVLink_named_value_int_message(m.time_boot_ms, b"LOCKSTEP", 0))
            time.sleep(0.002)

    th = threading.Thread(target=companion)
    th.start()
    t0 = time.monotonic()
    run_shim(shim, [ep], "lockstep", duration=2.5,
             should_stop=lambda: time.monotonic() - t0 > 15)
    th.join()
    assert shim.t == pytest.approx(2.52, abs=0.05)
    assert acked == [0, 1000, 2000]


def test_realtime_speedup():
    a, _ = memory_pipe()
    shim = AutopilotShim(ShimConfig(start="airborne"))
    clock = WallClock()
    run_shim(shim, [MavEndpoint(a, 1, 1)], "realtime", duration=2.0, clock=clock, speedup=10)
    assert 0.15 < clock.now() < 1.0
    with pytest.raises(ValueError, match="speedup"):
        run_shim(shim, [MavEndpoint(MemoryTransport(), 1, 1)], "realtime", speedup=0)


def test_nan_params_and_ftp_get_answers():
    """MAVSDK sends unused params as NaN to PX4; MAVProxy asks for params over FTP first."""
    b = Bench(personality="px4", start="airborne")
    b.step()
    nan = math.nan
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, nan) == \
        M.MAV_RESULT_TEMPORARILY_REJECTED
    assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3, nan) == M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_NAV_LAND, nan, nan, nan, nan, nan, nan, nan) == \
        M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_DO_REPOSITION, nan, nan) == M.MAV_RESULT_UNSUPPORTED
    n0 = len(b.rx)
    req = (7).to_bytes(2, "little") + bytes([0, 4, 0, 0, 0, 0]) + bytes(4) + b"@PARAM/param.pck"
    b.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req.ljust(251, b"\0"))))
    b.step()
    (ftp,) = b.since(n0, "FILE_TRANSFER_PROTOCOL")
    pl = bytes(ftp.payload)
    assert int.from_bytes(pl[0:2], "little") == 8 and pl[3] == 129 and pl[5] == 4  # NAK


def test_run_shim_runs_on_when_the_companion_only_heartbeats():
    """A companion that is alive but does not acknowledge does not hold the shim forever."""
    a, b = memory_pipe()
    shim = AutopilotShim(ShimConfig(start="airborne", telemetry=TelemetryConfig(
        stream_hz={"ATTITUDE": 25})))
    comp = MavEndpoint(b, 190, 191)
    stop = threading.Event()

    def heartbeats():
        while not stop.is_set():
            comp.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                  M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
            comp.poll()
            time.sleep(0.05)

    th = threading.Thread(target=heartbeats)
    th.start()
    t0 = time.monotonic()
    try:
        run_shim(shim, [MavEndpoint(a, 1, 1)], "lockstep", duration=5.0, lockstep_grace_s=0.3,
                 should_stop=lambda: time.monotonic() - t0 > 10)
    finally:
        stop.set()
        th.join()
    assert shim.t == pytest.approx(5.0, abs=0.05)
    assert time.monotonic() - t0 < 5


def test_sitl_cli_options_reach_the_config():
    import argparse

    from sitl.cli.sitl import _shim_config, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args([
        "sitl", "--personality", "px4", "--airborne", "--att-offset-ms", "3.5",
        "--att-jitter-ms", "5", "--drop", "0.05", "--no-highres-imu", "--stream", "ATTITUDE=25",
        "--param", "COM_OF_LOSS_T=2", "--speedup", "4"])
    cfg = _shim_config(args)
    assert (cfg.personality, cfg.start) == ("px4", "airborne")
    assert cfg.telemetry == TelemetryConfig(att_imu_offset_ms=3.5, jitter_ms=5.0,
                                            drop_fraction=0.05, highres_imu=False,
                                            stream_hz={"ATTITUDE": 25.0})
    # The airframe's parameter file (the deployment kit's) under the command line's --param.
    assert cfg.params == {**airframe_params("px4"), "COM_OF_LOSS_T": 2.0}
    assert cfg.params["EKF2_EV_CTRL"] == 5 and cfg.params["FW_R_LIM"] == 50.0
    assert args.speedup == 4.0
    plain = _shim_config(parser.parse_args(["sitl"]))
    assert (plain.personality, plain.start) == ("ardupilot", "ground")
    assert plain.params == airframe_params("ardupilot")
    assert {k: plain.params[k] for k in ("VISO_TYPE", "EK3_SRC1_POSXY", "EK3_SRC1_VELXY",
                                         "ROLL_LIMIT_DEG")} == {
        "VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6, "ROLL_LIMIT_DEG": 50.0}
    assert _shim_config(parser.parse_args(["sitl", "--stock-params"])).params == {}
    relay = _shim_config(parser.parse_args(["sitl", "--kind", "multirotor"]))
    assert relay.params == {}
    with pytest.raises(SystemExit, match="--param"):
        _shim_config(parser.parse_args(["sitl", "--param", "NOVALUE"]))


@pytest.mark.parametrize("pers", ["ardupilot", "px4"])
def test_ground_start_takes_off_over_mavlink(pers):
    """Runway, external navigation, arm, take off the way each autopilot does it."""
    params = ({"VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6} if pers == "ardupilot"
              else {"EKF2_EV_CTRL": 5})
    b = Bench(personality=pers, params=params)
    b.send(M.MAVLink_set_gps_global_origin_message(1, int(24.4e7), int(54.4e7), 0))

    def extnav(b, got):  # a companion's position at 5 Hz (here the truth)
        s = b.shim
        if s.step_index % 5 == 0:
            tr = s.truth()
            b.send(M.MAVLink_vision_position_estimate_message(
                int(s.t * 1e6), tr.y, tr.x, -tr.z, tr.roll, tr.pitch, tr.yaw))

    b.run(1.0, extnav)
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 500_000) == M.MAV_RESULT_ACCEPTED
    if pers == "ardupilot":
        assert b.command(M.MAV_CMD_DO_SET_MODE, 1, 13) == M.MAV_RESULT_ACCEPTED  # TAKEOFF
    else:
        assert b.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == M.MAV_RESULT_ACCEPTED
    b.run(1.0, extnav)
    assert b.since(0, "EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    b.run(12.0, extnav)
    assert b.shim.truth().z > 25
    assert b.since(0, "EXTENDED_SYS_STATE")[-1].landed_state != M.MAV_LANDED_STATE_ON_GROUND
    assert b.heartbeat().system_status == M.MAV_STATE_ACTIVE
    gpi = b.since(0, "GLOBAL_POSITION_INT")[-1]
    assert gpi.relative_alt / 1000 == pytest.approx(b.shim.truth().z, abs=5)
    # Disarm refused now that it flies.
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) != M.MAV_RESULT_ACCEPTED


def test_the_relays_copter_sends_what_it_accepts_and_refuses_what_it_never_sends():
    b = Bench(kind="multirotor", rate_hz=5.0)
    b.step()
    assert not b.since(0, "EXTENDED_SYS_STATE")  # in no stream until asked
    ess = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, ess, 5e5) == M.MAV_RESULT_ACCEPTED
    n0 = len(b.rx)
    b.step(10)  # 2 s at 5 Hz
    states = b.since(n0, "EXTENDED_SYS_STATE")
    assert 4 <= len(states) <= 5  # 2 Hz over 2 s, the window's ends either side
    assert {m.landed_state for m in states} == {M.MAV_LANDED_STATE_IN_AIR}
    assert (b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 5e5)
            == M.MAV_RESULT_FAILED)
    assert (b.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            == M.MAV_RESULT_FAILED)
