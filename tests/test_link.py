"""The companion's autopilot link against a small scripted autopilot over a memory pipe.

The fake autopilot speaks real MAVLink 2 (pymavlink) and does only what each test scripts:
heartbeat, SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE; COMMAND_ACK with scripted results;
DO_SET_MODE per autopilot family; TIMESYNC answers with a clock offset. It does not depend
on the SITL shim.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import pytest

from albatross.clock import SimClock
from albatross.config import ConfigError
from companion.autopilots import (
    ARDUCOPTER,
    ARDUPLANE,
    PX4_FW,
    profile_for,
    px4_custom_mode,
    select_profile,
)
from companion.commands import TIMEOUT, CommandSender
from companion.extnav import body_from_ned, enu_to_ned
from companion.link import (
    MAX_STREAM_REQUESTS,
    RATE_REASKS,
    AutopilotLink,
    ControlState,
    Release,
    ReleaseCause,
)
from companion.mavio import MavEndpoint, memory_pipe
from companion.mavio import mavlink2 as M
from companion.vehicle import LinkConfig, VehicleConfig

DT = 0.04
AP = M.MAV_AUTOPILOT_ARDUPILOTMEGA
PX4 = M.MAV_AUTOPILOT_PX4
FW = M.MAV_TYPE_FIXED_WING
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
PX4_LOITER = px4_custom_mode(4, 3)
PX4_OFFBOARD = px4_custom_mode(6)


class FakeAutopilot:
    """A scripted autopilot (system 1, component 1)."""

    def __init__(self, clock: SimClock, transport: Any, autopilot: int = AP,
                 vtype: int = FW, mode: int = 12, armed: bool = True,
                 status: int = M.MAV_STATE_ACTIVE, landed: int | None = None,
                 sensors_ok: bool = True, offset_s: float = 0.0,
                 hb_on_mode_change: bool = True) -> None:
        self.clock = clock
        self.ep = MavEndpoint(transport, 1, 1, name="fake-autopilot")
        self.autopilot, self.vtype = autopilot, vtype
        self.mode, self.armed, self.status, self.landed = mode, armed, status, landed
        self.sensors_ok = sensors_ok
        self.offset_s = offset_s
        self.hb_on_mode_change = hb_on_mode_change
        #: command id -> MAV_RESULT, or None: never answered
        self.results: dict[int, int | None] = {}
        #: message id -> MAV_RESULT for SET_MESSAGE_INTERVAL
        self.stream_results: dict[int, int | None] = {}
        self.rx: list[tuple[float, Any]] = []
        self.step_index = 0
        self.silent = False  #: sends nothing, hears nothing (a radio dropout)
        #: ATTITUDE every this many steps (1: the companion's 25 Hz); a SET_MESSAGE_INTERVAL
        #: for it sets it back to 1 unless `attitude_sticky`
        self.attitude_every = 1
        self.attitude_sticky = False

    # -- out
    def heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        self.ep.send(M.MAVLink_heartbeat_message(self.vtype, self.autopilot, base, self.mode,
                                                 self.status, 3))

    def sys_status(self) -> None:
        health = SENSORS if self.sensors_ok else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_3D_GYRO
        self.ep.send(M.MAVLink_sys_status_message(SENSORS, SENSORS, health, 100, 12000, 1000,
                                                  80, 0, 0, 0, 0, 0, 0))

    def telemetry(self) -> None:
        """What the autopilot sends this step: 1 Hz heartbeat + SYS_STATUS, 2 Hz landed
        state, ATTITUDE every step."""
        if self.silent:
            return
        k = self.step_index
        if k % 25 == 0:
            self.heartbeat()
            self.sys_status()
        if self.landed is not None and k % 12 == 0:
            self.ep.send(M.MAVLink_extended_sys_state_message(0, self.landed))
        if k % self.attitude_every == 0:
            self.ep.send(M.MAVLink_attitude_message(self.time_ms, 0.0, 0.0, 0.0, 0, 0, 0))
        self.step_index += 1

    @property
    def time_ms(self) -> int:
        return int(round((self.clock.now() + self.offset_s) * 1000))

    def set_mode(self, mode: int) -> None:
        """A mode change of the autopilot's own (pilot's switch, failsafe)."""
        self.mode = mode
        if self.hb_on_mode_change:
            self.heartbeat()

    # -- in
    def process(self) -> None:
        for m in self.ep.poll():
            if self.silent:
                continue
            self.rx.append((self.clock.now(), m))
            mtype = m.get_type()
            if mtype == "COMMAND_LONG":
                self._command(m)
            elif mtype == "TIMESYNC" and m.tc1 == 0:
                tc1 = int(round((self.clock.now() + self.offset_s) * 1e9))
                self.ep.send(M.MAVLink_timesync_message(tc1, m.ts1))

    def _command(self, m: Any) -> None:
        cmd = m.command
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.stream_results.get(int(m.param1), M.MAV_RESULT_ACCEPTED)
            if (int(m.param1) == M.MAVLINK_MSG_ID_ATTITUDE and result == M.MAV_RESULT_ACCEPTED
                    and not self.attitude_sticky):
                self.attitude_every = 1
        else:
            result = self.results.get(cmd, M.MAV_RESULT_ACCEPTED)
        if result is None:
            return
        if cmd == M.MAV_CMD_DO_SET_MODE and result == M.MAV_RESULT_ACCEPTED:
            if self.autopilot == PX4:
                main, sub = int(m.param2), int(m.param3)
                if main in (1, 2, 3, 4, 5, 6, 7):  # unknown main modes: accepted, no change
                    self.set_mode(px4_custom_mode(main, sub))
            else:
                self.set_mode(int(m.param2))
        self.ep.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(),
                                                   m.get_srcComponent()))

    # -- what it heard
    def received(self, mtype: str) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.rx if m.get_type() == mtype]

    def commands(self, command: int) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received("COMMAND_LONG") if m.command == command]


class Rig:
    """A link and a fake autopilot stepped together on one simulated clock."""

    def __init__(self, **fake: Any) -> None:
        link_kw = {k: fake.pop(k) for k in ("autopilot_setting", "lockstep") if k in fake}
        self.clock = SimClock()
        a, b = memory_pipe()
        self.ap = FakeAutopilot(self.clock, a, **fake)
        self.ep = MavEndpoint(b, 190, 191, name="companion")
        self.link = AutopilotLink(self.ep, self.clock, target_system=1,
                                  autopilot=link_kw.get("autopilot_setting", "auto"),
                                  lockstep=link_kw.get("lockstep", False))
        self.releases: list[str] = []
        self.causes: list[ReleaseCause] = []

        def released(r: Release) -> None:
            self.releases.append(str(r))
            self.causes.append(r.cause)

        self.link.on_release = released
        self.targets_sent = 0

    def step(self, on_msg: Callable[[Any], None] | None = None,
             send_targets: bool = False) -> None:
        self.ap.telemetry()
        for m in self.ep.poll():
            self.link.handle(m)
            if on_msg is not None:
                on_msg(m)
            if send_targets and m.get_type() == "ATTITUDE":
                if self.link.send_attitude_target(m.time_boot_ms, 0.1, 0.05, 0.0, 0.6):
                    self.targets_sent += 1
        self.link.service()
        self.ap.process()
        self.clock.advance(DT)

    def run(self, seconds: float, **kw: Any) -> None:
        for _ in range(int(round(seconds / DT))):
            self.step(**kw)


def _mode_sets(rig: Rig) -> list[tuple[float, Any]]:
    return rig.ap.commands(M.MAV_CMD_DO_SET_MODE)


def _assert_never_armed_in_flight_or_disarmed(rig: Rig) -> None:
    for _, m in rig.ap.commands(M.MAV_CMD_COMPONENT_ARM_DISARM):
        assert m.param1 >= 0.5, "the companion sent a DISARM"
        assert rig.ap.landed == M.MAV_LANDED_STATE_ON_GROUND, "ARM sent in flight"


# == profiles ===================================================================================
def test_profile_chosen_from_the_heartbeat():
    assert profile_for(AP, FW) is ARDUPLANE
    assert profile_for(AP, M.MAV_TYPE_QUADROTOR) is ARDUCOPTER
    assert profile_for(PX4, FW) is PX4_FW
    assert profile_for(M.MAV_AUTOPILOT_GENERIC, FW) is None
    for autopilot, expected in ((AP, ARDUPLANE), (PX4, PX4_FW)):
        rig = Rig(autopilot=autopilot)
        assert rig.link.profile is None
        rig.run(0.2)
        assert rig.link.profile is expected


def test_unknown_autopilot_has_no_profile_and_is_never_engaged(caplog):
    rig = Rig(autopilot=M.MAV_AUTOPILOT_GENERIC)
    rig.link.engage()
    with caplog.at_level(logging.WARNING, logger="companion.link"):
        rig.run(3.0)
    assert rig.link.profile is None and rig.link.control is ControlState.RELEASED
    assert rig.causes == [ReleaseCause.NOT_READY]
    assert not _mode_sets(rig) and not rig.link.may_send
    assert sum("has no profile" in r.getMessage() for r in caplog.records) == 1
    assert rig.link.engage() is False  # told again: refused at once


@pytest.mark.parametrize("heartbeat,setting,start", [
    (AP, "px4", 12),  # PX4's OFFBOARD main mode 6 is ArduPlane's FBWB
    (PX4, "ardupilot", PX4_LOITER),  # PX4 ACCEPTs "main mode 15" and changes nothing
])
def test_forced_profile_against_the_heartbeat_is_no_profile(caplog, heartbeat, setting,
                                                             start):
    rig = Rig(autopilot=heartbeat, autopilot_setting=setting, mode=start,
              landed=M.MAV_LANDED_STATE_IN_AIR)
    assert rig.link.profile is not None  # forced: known before any heartbeat
    rig.link.engage()
    with caplog.at_level(logging.ERROR, logger="companion.link"):
        rig.run(4.0, send_targets=True)
    assert rig.link.profile is None and rig.link.control is ControlState.RELEASED
    assert not _mode_sets(rig) and rig.targets_sent == 0 and rig.ap.mode == start
    assert not rig.ap.commands(M.MAV_CMD_SET_MESSAGE_INTERVAL)
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and repr(setting) in errors[0]
    assert str(heartbeat) in errors[0]


def test_forced_profile_settles_what_the_heartbeat_leaves_open():
    rig = Rig(autopilot=PX4, autopilot_setting="px4", mode=PX4_LOITER)
    assert rig.link.profile is PX4_FW  # known before any heartbeat
    rig.run(0.2)
    assert rig.link.profile is PX4_FW and rig.link.mode_name == "AUTO.LOITER"
    rig = Rig(autopilot=AP, vtype=M.MAV_TYPE_QUADROTOR, autopilot_setting="ardupilot")
    rig.run(0.2)
    assert rig.link.profile is ARDUCOPTER
    with pytest.raises(ValueError, match="autopilot 'inav'"):
        AutopilotLink(rig.ep, rig.clock, autopilot="inav")
    assert select_profile("auto") is None


def test_vehicle_config_validates_link_autopilot():
    assert LinkConfig().autopilot == "auto"
    VehicleConfig(link=LinkConfig(autopilot="px4")).validate("v.toml")
    with pytest.raises(ConfigError, match=r"v\.toml: `link.autopilot` = 'apm'"):
        VehicleConfig(link=LinkConfig(autopilot="apm")).validate("v.toml")


def test_do_set_mode_params_per_autopilot():
    flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert ARDUPLANE.set_mode_params("GUIDED")[:3] == (flag, 15.0, 0.0)
    assert ARDUPLANE.set_mode_params("RTL")[:2] == (flag, 11.0)
    # PX4: main and sub mode as small integers, never the packed word.
    assert PX4_FW.set_mode_params("OFFBOARD")[:3] == (flag, 6.0, 0.0)
    assert PX4_FW.set_mode_params("AUTO.LOITER")[:3] == (flag, 4.0, 3.0)
    assert PX4_FW.set_mode_params("AUTO.RTL")[:3] == (flag, 4.0, 5.0)
    assert PX4_FW.custom_mode("OFFBOARD") == 6 << 16
    assert PX4_FW.mode_name(px4_custom_mode(4, 6)) == "AUTO.LAND"
    assert ARDUPLANE.mode_name(99) == "MODE(99)"
    with pytest.raises(KeyError, match="ArduPlane has no mode 'OFFBOARD'"):
        ARDUPLANE.custom_mode("OFFBOARD")


def test_operator_sequences_per_autopilot():
    rig = Rig(autopilot=AP)
    rig.run(0.5)
    assert rig.link.takeoff() and rig.link.return_to_launch() and rig.link.land()
    rig.run(0.5)
    sent = [(m.command, m.param2) for _, m in rig.ap.received("COMMAND_LONG")
            if m.command != M.MAV_CMD_SET_MESSAGE_INTERVAL
            and m.command != M.MAV_CMD_REQUEST_MESSAGE]
    # (the second DO_SET_MODE waits for the first one's ACK)
    assert sorted(sent) == [(M.MAV_CMD_DO_SET_MODE, 11.0), (M.MAV_CMD_DO_SET_MODE, 13.0),
                            (M.MAV_CMD_DO_LAND_START, 0.0)]
    rig = Rig(autopilot=PX4, mode=PX4_LOITER)
    rig.run(0.5)
    assert rig.link.takeoff(120.0) and rig.link.return_to_launch() and rig.link.land()
    rig.run(0.5)
    cmds = [m for _, m in rig.ap.received("COMMAND_LONG")
            if m.command not in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE)]
    assert [m.command for m in cmds] == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                         M.MAV_CMD_NAV_LAND]
    assert cmds[0].param7 == 120.0
    assert math.isnan(cmds[0].param1)  # a minimum pitch, not a flag: the autopilot's


# == streams ====================================================================================
def _interval_requests(rig: Rig) -> list[tuple[float, int, float]]:
    return [(t, int(m.param1), m.param2) for t, m in rig.ap.commands(
        M.MAV_CMD_SET_MESSAGE_INTERVAL)]


def test_streams_requested_once_connected_one_at_a_time():
    rig = Rig()
    rig.run(0.04)
    rig.run(2.0)
    reqs = _interval_requests(rig)
    asked = {msg_id: interval for _, msg_id, interval in reqs}
    for req in ARDUPLANE.streams:
        assert asked[req.msg_id] == pytest.approx(1e6 / req.hz)
    assert asked[M.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(40_000)
    # A COMMAND_ACK names only the command: one SET_MESSAGE_INTERVAL in flight at a time.
    times = [t for t, _, _ in reqs]
    assert len(set(times)) == len(times)
    # ATTITUDE, HEARTBEAT-paced SYS_STATUS arrive: those are seen, not re-asked.
    assert rig.link.streams["ATTITUDE"].state == "seen"
    assert rig.link.streams["SYS_STATUS"].state == "seen"
    assert rig.ap.commands(M.MAV_CMD_REQUEST_MESSAGE)[0][1].param1 == (
        M.MAVLINK_MSG_ID_HOME_POSITION)


def test_refused_highres_imu_falls_back_to_raw_and_scaled_imu(caplog):
    rig = Rig()
    rig.ap.stream_results[M.MAVLINK_MSG_ID_HIGHRES_IMU] = M.MAV_RESULT_UNSUPPORTED
    with caplog.at_level(logging.INFO):
        rig.run(2.0)
    ids = [msg_id for _, msg_id, _ in _interval_requests(rig)]
    assert ids.count(M.MAVLINK_MSG_ID_HIGHRES_IMU) == 1
    assert M.MAVLINK_MSG_ID_RAW_IMU in ids and M.MAVLINK_MSG_ID_SCALED_IMU in ids
    assert rig.link.streams["HIGHRES_IMU"].state == "refused"
    # The fallback is the handled case: no refusal warning for it.
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING
                and "HIGHRES_IMU" in r.getMessage()]


def test_silent_stream_re_requested_within_bounds(caplog):
    rig = Rig()  # the fake accepts VFR_HUD but never sends one
    with caplog.at_level(logging.WARNING):
        rig.run(30.0)
    vfr = [t for t, msg_id, _ in _interval_requests(rig) if msg_id == M.MAVLINK_MSG_ID_VFR_HUD]
    assert len(vfr) == MAX_STREAM_REQUESTS
    assert all(b - a >= 3.0 for a, b in zip(vfr, vfr[1:], strict=False))
    assert rig.link.streams["VFR_HUD"].state == "gave_up"
    assert sum("VFR_HUD accepted" in r.getMessage() for r in caplog.records) == 1


def test_unanswered_stream_request_retried_then_re_requested_within_bounds(caplog):
    rig = Rig()
    rig.ap.stream_results[M.MAVLINK_MSG_ID_VFR_HUD] = None  # never ACKed
    with caplog.at_level(logging.WARNING):
        rig.run(40.0)
    vfr = [m for _, m in rig.ap.commands(M.MAV_CMD_SET_MESSAGE_INTERVAL)
           if int(m.param1) == M.MAVLINK_MSG_ID_VFR_HUD]
    assert len(vfr) == 3 * MAX_STREAM_REQUESTS  # 3 tries per request
    assert [m.confirmation for m in vfr[:3]] == [0, 1, 2]
    assert rig.link.streams["VFR_HUD"].state == "gave_up"
    # The other streams were not held up behind it for ever.
    assert rig.link.streams["SYS_STATUS"].state == "seen"


def test_a_control_stream_set_down_by_another_client_is_asked_for_again(caplog):
    # A ground station on the channel sets ATTITUDE down to 4 Hz (ArduPilot's
    # REQUEST_DATA_STREAM, MAVProxy's default): the control loop would step at 4 Hz.
    rig = Rig()
    rig.run(3.0)
    assert rig.link.streams["ATTITUDE"].state == "seen"
    before = len(_interval_requests(rig))
    rig.ap.attitude_every = 6  # 25 Hz / 6 ~ 4 Hz
    with caplog.at_level(logging.WARNING):
        rig.run(12.0)
    again = [r for r in _interval_requests(rig)[before:] if r[1] == M.MAVLINK_MSG_ID_ATTITUDE]
    assert len(again) == 1 and again[0][2] == pytest.approx(40_000)
    assert rig.ap.attitude_every == 1  # the autopilot took the companion's interval again
    said = [r.getMessage() for r in caplog.records if "ATTITUDE arrives at" in r.getMessage()]
    assert len(said) == 1 and "asked for 25 Hz" in said[0]
    # Nothing else was asked again because of it: the same run at 25 Hz throughout asks
    # for the other streams alike (the fake never sends some of them: asked within bounds).
    calm = Rig()
    calm.run(15.0)
    others = [r[1:] for r in _interval_requests(rig) if r[1] != M.MAVLINK_MSG_ID_ATTITUDE]
    assert others == [r[1:] for r in _interval_requests(calm)
                      if r[1] != M.MAVLINK_MSG_ID_ATTITUDE]


def test_a_control_stream_held_down_is_asked_for_a_bounded_number_of_times(caplog):
    rig = Rig()
    rig.run(3.0)
    before = len(_interval_requests(rig))
    rig.ap.attitude_every, rig.ap.attitude_sticky = 6, True  # a client that insists
    with caplog.at_level(logging.WARNING):
        rig.run(40.0)
    again = [r for r in _interval_requests(rig)[before:] if r[1] == M.MAVLINK_MSG_ID_ATTITUDE]
    assert len(again) == RATE_REASKS
    assert sum("not asking again" in r.getMessage() for r in caplog.records) == 1


def test_temporarily_rejected_stream_re_requested():
    rig = Rig()
    rig.ap.stream_results[M.MAVLINK_MSG_ID_ATTITUDE] = M.MAV_RESULT_TEMPORARILY_REJECTED
    rig.run(3.0)
    rig.ap.stream_results[M.MAVLINK_MSG_ID_ATTITUDE] = M.MAV_RESULT_ACCEPTED
    rig.run(3.0)
    att = [t for t, i, _ in _interval_requests(rig) if i == M.MAVLINK_MSG_ID_ATTITUDE]
    assert 2 <= len(att) <= MAX_STREAM_REQUESTS
    assert rig.link.streams["ATTITUDE"].state == "seen"


# == commands ===================================================================================
def test_refused_command_logged_once_with_its_name_and_result(caplog):
    rig = Rig(autopilot=PX4, mode=PX4_LOITER)
    rig.ap.results[M.MAV_CMD_NAV_RETURN_TO_LAUNCH] = M.MAV_RESULT_TEMPORARILY_REJECTED
    rig.run(0.5)
    with caplog.at_level(logging.WARNING, logger="companion.commands"):
        rig.link.return_to_launch()
        rig.run(5.0)
    lines = [r.getMessage() for r in caplog.records if "NAV_RETURN_TO_LAUNCH" in r.getMessage()]
    assert len(lines) == 1
    assert "TEMPORARILY_REJECTED" in lines[0]
    assert len(rig.ap.commands(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)) == 1  # a refusal is final


def test_unanswered_command_retried_with_confirmation_then_timed_out(caplog):
    rig = Rig()
    rig.ap.results[M.MAV_CMD_DO_LAND_START] = None
    rig.run(0.5)
    got: list[int] = []
    with caplog.at_level(logging.WARNING, logger="companion.commands"):
        rig.link.command(M.MAV_CMD_DO_LAND_START, on_result=got.append)
        rig.run(6.0)
    sent = rig.ap.commands(M.MAV_CMD_DO_LAND_START)
    assert [m.confirmation for _, m in sent] == [0, 1, 2]
    assert sent[1][0] - sent[0][0] == pytest.approx(1.0, abs=DT + 1e-9)
    assert got == [TIMEOUT]
    lines = [r.getMessage() for r in caplog.records if "DO_LAND_START" in r.getMessage()]
    assert len(lines) == 1 and "TIMEOUT" in lines[0]


def test_ack_for_another_client_is_not_ours():
    clock = SimClock()
    a, b = memory_pipe()
    ap = MavEndpoint(a, 1, 1)
    ep = MavEndpoint(b, 190, 191)
    sender = CommandSender(ep, clock, 1)
    got: list[int] = []
    sender.send(M.MAV_CMD_DO_SET_MODE, (1, 10), on_result=got.append)
    ap.poll()
    ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED, 0, 0,
                                          245, 190))  # a MAVSDK's
    ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 0, 0,
                                          190, 191))
    msgs = ep.poll()
    assert [sender.handle(m) for m in msgs] == [False, True]
    assert got == [M.MAV_RESULT_ACCEPTED]


# == engagement ====================================================================================
@pytest.mark.parametrize("mode", [5, 13])  # FBWA (a hand launch), ArduPlane's TAKEOFF
def test_engage_on_the_ground_is_refused_and_the_launch_stays_the_pilots(mode):
    rig = Rig(mode=mode, armed=mode == 13, status=M.MAV_STATE_STANDBY)
    rig.run(2.0)
    assert rig.link.in_air is False
    assert rig.link.engage() is False
    assert rig.link.control is ControlState.RELEASED
    assert rig.causes == [ReleaseCause.NOT_AIRBORNE]
    rig.ap.armed, rig.ap.status = True, M.MAV_STATE_ACTIVE  # launched, a few metres up
    rig.run(5.0, send_targets=True)
    assert not _mode_sets(rig) and rig.targets_sent == 0 and rig.ap.mode == mode
    assert rig.link.control is ControlState.RELEASED


def test_engage_told_before_anything_is_heard_decides_on_the_first_heartbeat():
    rig = Rig(armed=False, status=M.MAV_STATE_STANDBY, landed=M.MAV_LANDED_STATE_ON_GROUND)
    assert rig.link.engage() is True  # nothing known yet: the autopilot will tell
    rig.step()
    assert rig.causes == [ReleaseCause.NOT_AIRBORNE] and not _mode_sets(rig)


def test_engaging_waits_for_healthy_then_switches_once():
    rig = Rig(landed=M.MAV_LANDED_STATE_IN_AIR, sensors_ok=False)  # flying, a gyro unhealthy
    rig.link.engage()
    rig.run(3.0, send_targets=True)
    assert not _mode_sets(rig) and not rig.link.healthy
    assert not rig.ap.received("SET_ATTITUDE_TARGET")
    assert rig.link.control is ControlState.ENGAGING
    rig.ap.sensors_ok = True
    rig.run(1.5, send_targets=True)
    sets = _mode_sets(rig)
    assert len(sets) == 1 and sets[0][1].param2 == 15.0
    assert rig.link.control is ControlState.ENGAGED and rig.link.may_send
    # Targets only once ENGAGED (ArduPilot takes them only in GUIDED).
    first_target = rig.ap.received("SET_ATTITUDE_TARGET")[0][0]
    assert first_target > sets[0][0]
    _assert_never_armed_in_flight_or_disarmed(rig)


@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_engaging_gives_up_when_not_ready_in_time(rate):
    """The wait is the autopilot's time: a lockstep SITL 4x faster than the link gives up
    after 5 s of its own time, not 20."""
    rig = Rig(landed=M.MAV_LANDED_STATE_IN_AIR, sensors_ok=False)
    rig.link.engage()
    while rig.link.control is ControlState.ENGAGING and rig.clock.now() < 10.0:
        rig.ap.offset_s = (rate - 1.0) * rig.clock.now()
        rig.step()
    assert rig.causes == [ReleaseCause.NOT_READY] and "not healthy" in rig.releases[0]
    assert rig.clock.now() * rate == pytest.approx(5.0, abs=3 * rate * DT)
    rig.ap.sensors_ok = True  # healthy ten minutes later: not taken
    rig.run(5.0)
    assert not _mode_sets(rig) and rig.link.control is ControlState.RELEASED


def test_a_mode_change_while_engaging_releases_before_the_switch():
    rig = Rig(mode=12, landed=M.MAV_LANDED_STATE_IN_AIR, sensors_ok=False)
    rig.link.engage()
    rig.run(1.0)
    rig.ap.set_mode(5)  # the pilot takes it in FBWA while the companion waits
    rig.step()
    assert rig.releases == ["mode FBWA before the switch"]
    assert rig.causes == [ReleaseCause.MODE_CHANGE]
    rig.ap.sensors_ok = True
    rig.run(3.0)
    assert not _mode_sets(rig) and rig.ap.mode == 5


def test_px4_rtl_during_the_warm_up_is_not_overridden():
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, armed=True, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.run(2.0)
    assert rig.link.engage() is True
    rig.run(0.4, send_targets=True)
    assert rig.link.may_send  # warming up
    rig.ap.set_mode(px4_custom_mode(4, 5))  # a failsafe (or the pilot): AUTO.RTL
    rig.run(3.0, send_targets=True)
    assert rig.releases == ["mode AUTO.RTL before the switch"]
    assert not _mode_sets(rig) and rig.ap.mode == px4_custom_mode(4, 5)


def test_ardupilot_engaged_on_the_accepting_ack_without_waiting_for_a_heartbeat():
    rig = Rig(hb_on_mode_change=False)  # the mode shows only in the next 1 Hz heartbeat
    rig.link.engage()
    rig.step()  # heartbeat + SYS_STATUS: ready, GUIDED asked for
    assert len(_mode_sets(rig)) == 1 and not rig.link.may_send
    rig.step()  # the ACK
    assert rig.link.control is ControlState.ENGAGED and rig.link.may_send


def test_arducopter_already_guided_is_engaged_at_once():
    rig = Rig(vtype=M.MAV_TYPE_QUADROTOR, mode=4)
    rig.link.engage()
    states = []
    rig.step(on_msg=lambda m: states.append((m.get_type(), rig.link.may_send)))
    assert rig.link.profile is ARDUCOPTER and rig.link.control is ControlState.ENGAGED
    # Engaged before the step's first sensor message: its set-point goes out.
    assert ("ATTITUDE", True) in states
    assert not _mode_sets(rig)


def test_px4_streams_setpoints_for_a_second_before_offboard():
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.run(0.5)
    rig.link.engage()
    rig.run(5.0, send_targets=True)
    sets = _mode_sets(rig)
    assert len(sets) == 1
    t_switch, cmd = sets[0]
    assert (cmd.param2, cmd.param3) == (6.0, 0.0)
    targets = [t for t, _ in rig.ap.received("SET_ATTITUDE_TARGET")]
    before = [t for t in targets if t <= t_switch]
    assert t_switch - before[0] >= 1.0
    assert max(b - a for a, b in zip(before, before[1:], strict=False)) <= 0.5  # >= 2 Hz
    assert rig.link.control is ControlState.ENGAGED and rig.ap.mode == PX4_OFFBOARD


@pytest.mark.parametrize("rate", [4.0, 0.5])
def test_px4_warm_up_is_timed_on_the_autopilot_clock(rate):
    """A lockstep SITL runs 4x faster (or 2x slower) than the link's wall clock: the
    second of setpoints PX4 wants is a second of its own time, whatever the link's."""
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    stamps: list[int] = []
    for _ in range(int(6.0 / DT)):
        rig.ap.offset_s = (rate - 1.0) * rig.clock.now()  # autopilot time = rate * link time
        rig.step(send_targets=True)
        stamps.append(rig.ap.time_ms)
        if _mode_sets(rig):
            break
    sets = _mode_sets(rig)
    assert len(sets) == 1
    sent = [m.time_boot_ms for _, m in rig.ap.received("SET_ATTITUDE_TARGET")]
    # Switched after 1.2 s of setpoint stamps, not after 1.2 s of link time.
    assert 1.2 - 1e-6 <= (sent[-1] - sent[0]) / 1000.0 <= 1.2 + 2 * rate * DT
    assert rig.link.control is ControlState.ENGAGING or rig.link.control is ControlState.ENGAGED


def test_px4_without_setpoints_never_switches():
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(5.0)  # the flight code never sends
    assert rig.link.may_send and not _mode_sets(rig)
    assert rig.link.control is ControlState.ENGAGING


def test_px4_accepted_but_not_entered_releases():
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, landed=M.MAV_LANDED_STATE_IN_AIR)
    def accept_without_change(m: Any) -> None:  # PX4's answer to an unknown main mode
        rig.ap.ep.send(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED, 0, 0,
                                                     190, 191))

    rig.ap._command = accept_without_change  # type: ignore[method-assign]
    rig.link.engage()
    rig.run(8.0, send_targets=True)
    assert rig.link.control is ControlState.RELEASED
    assert "not entered" in (rig.link.release_reason or "")
    assert len(_mode_sets(rig)) == 1


def test_refused_switch_releases_with_the_result():
    rig = Rig()
    rig.ap.results[M.MAV_CMD_DO_SET_MODE] = M.MAV_RESULT_FAILED
    rig.link.engage()
    rig.run(3.0)
    assert rig.link.control is ControlState.RELEASED
    assert rig.releases == ["mode change to GUIDED refused: FAILED"]
    assert len(_mode_sets(rig)) == 1


@pytest.mark.parametrize("autopilot,other,name", [
    (AP, 5, "mode FBWA"),  # the pilot's switch
    (AP, 11, "mode RTL"),  # the autopilot's own failsafe
    (PX4, px4_custom_mode(2), "mode ALTCTL"),
])
def test_a_mode_change_releases_at_once_and_for_good(autopilot, other, name):
    start = 12 if autopilot == AP else PX4_LOITER
    rig = Rig(autopilot=autopilot, mode=start, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(3.0, send_targets=True)
    assert rig.link.control is ControlState.ENGAGED
    n_sets = len(_mode_sets(rig))
    # The pilot's heartbeat arrives in the same batch as the next ATTITUDE: the link must
    # have let go before that ATTITUDE is handled (no target for it).
    seen: list[tuple[str, bool]] = []
    rig.ap.set_mode(other)
    rig.step(on_msg=lambda m: seen.append((m.get_type(), rig.link.may_send)),
             send_targets=True)
    assert ("ATTITUDE", False) in seen and ("ATTITUDE", True) not in seen
    assert rig.link.control is ControlState.RELEASED and rig.link.release_reason == name
    assert rig.releases == [name]
    t_release = rig.clock.now()
    rig.run(10.0, send_targets=True)
    assert len(_mode_sets(rig)) == n_sets  # never takes it back by itself
    assert not [t for t, _ in rig.ap.received("SET_ATTITUDE_TARGET") if t >= t_release]
    assert rig.ap.mode == other and rig.releases == [name]
    rig.link.engage()  # told again
    rig.run(3.0, send_targets=True)
    assert len(_mode_sets(rig)) == n_sets + 1 and rig.link.control is ControlState.ENGAGED
    _assert_never_armed_in_flight_or_disarmed(rig)


def test_disarm_releases_and_nothing_re_arms():
    rig = Rig(landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(2.0, send_targets=True)
    assert rig.link.control is ControlState.ENGAGED
    rig.ap.armed = False
    rig.ap.heartbeat()
    rig.run(10.0, send_targets=True)
    assert rig.releases == ["disarmed"]
    assert not rig.ap.commands(M.MAV_CMD_COMPONENT_ARM_DISARM)


def test_release_before_the_switch_is_answered_ignores_its_late_answer():
    rig = Rig()
    rig.ap.results[M.MAV_CMD_DO_SET_MODE] = None  # the switch goes unanswered
    rig.link.engage()
    rig.run(0.5)
    assert len(_mode_sets(rig)) == 1
    rig.link.release("operator stop")
    assert not rig.link.may_send
    rig.run(5.0)
    assert len(_mode_sets(rig)) == 1
    assert rig.releases == ["operator stop"] and rig.causes == [ReleaseCause.OPERATOR]


def test_the_switch_is_sent_once_never_over_a_pilots_unheard_mode_change():
    rig = Rig(mode=12, hb_on_mode_change=False, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.run(2.0)
    rig.ap.results[M.MAV_CMD_DO_SET_MODE] = None  # the first switch is lost
    rig.link.engage()
    rig.run(0.5)
    rig.ap.mode = 5  # the pilot's FBWA; its heartbeat is lost
    rig.ap.results[M.MAV_CMD_DO_SET_MODE] = M.MAV_RESULT_ACCEPTED
    beat = rig.ap.heartbeat
    lost = [1]

    def heartbeat() -> None:
        if lost:
            lost.pop()
            return
        beat()

    rig.ap.heartbeat = heartbeat  # type: ignore[method-assign]
    rig.run(3.0)
    assert len(_mode_sets(rig)) == 1 and rig.ap.mode == 5  # no re-send took it back
    assert rig.causes == [ReleaseCause.NO_ANSWER]
    assert rig.link.control is ControlState.RELEASED


def test_an_unanswered_switch_the_heartbeat_confirms_engages():
    rig = Rig(mode=12, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.run(2.0)

    def switch_without_ack(m: Any) -> None:  # the ACK lost, the mode changed
        if m.command == M.MAV_CMD_DO_SET_MODE:
            rig.ap.set_mode(int(m.param2))

    rig.ap._command = switch_without_ack  # type: ignore[method-assign]
    rig.link.engage()
    rig.run(3.0)
    assert rig.link.control is ControlState.ENGAGED and len(_mode_sets(rig)) == 1


def test_operator_command_releases_first():
    rig = Rig(landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(2.0, send_targets=True)
    rig.link.return_to_launch()
    assert rig.link.control is ControlState.RELEASED and not rig.link.may_send
    assert rig.releases == ["operator return"]


def test_only_the_autopilot_component_is_listened_to():
    rig = Rig(mode=12, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(2.0)
    assert rig.link.control is ControlState.ENGAGED
    gimbal = MavEndpoint(rig.ap.ep.transport, 1, 154, name="gimbal")  # same system
    gimbal.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GIMBAL, M.MAV_AUTOPILOT_GENERIC, 0, 0,
                                            M.MAV_STATE_ACTIVE, 3))
    gimbal.send(M.MAVLink_sys_status_message(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    gimbal.send(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND))
    rig.run(0.08)
    assert rig.link.control is ControlState.ENGAGED and not rig.releases
    assert rig.link.armed and rig.link.mode_name == "GUIDED" and rig.link.healthy
    assert rig.link.in_air is True


def test_an_ack_for_another_component_of_our_system_is_not_ours():
    rig = Rig(mode=12, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.ap.results[M.MAV_CMD_DO_SET_MODE] = None  # our own switch: no answer
    rig.run(2.0)
    rig.link.engage()
    rig.run(0.08)
    assert len(_mode_sets(rig)) == 1
    # A second client with the companion's system id (190) but another component.
    rig.ap.ep.send(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED,
                                                 0, 0, 190, 250))
    rig.run(0.08)
    assert rig.link.control is ControlState.ENGAGING
    rig.run(2.0)
    assert rig.causes == [ReleaseCause.NO_ANSWER]


def test_no_target_or_estimate_that_is_not_finite_is_sent(caplog):
    rig = Rig(mode=15, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.link.engage()
    rig.run(1.0)
    assert rig.link.may_send
    nan, inf = math.nan, math.inf
    with caplog.at_level(logging.ERROR, logger="companion.link"):
        assert rig.link.send_attitude_target(1234, nan, 0.0, 0.0, 0.5) is False
        assert rig.link.send_attitude_target(1234, 0.0, 0.0, 0.0, nan) is False
        assert rig.link.send_position_target(1234, 1.0, inf, 3.0) is False
        assert rig.link.send_external_nav((nan, 0.0, 50.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                          3.0) is False
        assert rig.link.send_external_nav((0.0, 0.0, 50.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                          inf) is False
        assert rig.link.send_external_nav((0.0, 0.0, 50.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                          0.0) is False
    rig.ap.process()
    assert not rig.ap.received("SET_ATTITUDE_TARGET")
    assert not rig.ap.received("SET_POSITION_TARGET_LOCAL_NED")
    assert not rig.ap.received("ODOMETRY") and not rig.ap.received("SET_GPS_GLOBAL_ORIGIN")
    kinds = [r.getMessage().split(": ")[1].split(" not ")[0] for r in caplog.records]
    assert kinds == ["attitude target", "position target", "external navigation",
                     "external navigation sigma"]  # one line per kind
    assert rig.link.send_attitude_target(1234, 0.1, 0.0, 0.0, 0.5) is True


def _stream_asks(rig: Rig, name: str) -> int:
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
    return sum(1 for _, i, _ in _interval_requests(rig) if i == msg_id)


def test_streams_and_timesync_set_up_again_after_the_link_is_restored():
    rig = Rig(offset_s=50.0)
    rig.run(5.0)
    assert _stream_asks(rig, "ATTITUDE") == 1 and rig.link.clock_offset_s is not None
    rig.ap.silent = True
    rig.run(3.0)
    assert rig.link.lost
    rig.ap.silent = False
    rig.ap.offset_s = 0.0  # (the same clock would do; a new one shows the reset)
    rig.step()
    assert not rig.link.lost and rig.link.clock_offset_s is None
    rig.run(5.0)
    assert _stream_asks(rig, "ATTITUDE") == 2 and _stream_asks(rig, "SYS_STATUS") == 2
    assert rig.link.streams["ATTITUDE"].state == "seen"
    assert rig.link.clock_offset_s == pytest.approx(0.0, abs=DT)


def test_streams_timesync_and_home_set_up_again_after_the_autopilot_restarts():
    rig = Rig(offset_s=100.0)
    rig.run(5.0)
    homes = len(rig.ap.commands(M.MAV_CMD_REQUEST_MESSAGE))
    assert _stream_asks(rig, "SYS_STATUS") == 1
    assert rig.link.clock_offset_s == pytest.approx(100.0, abs=DT)
    rig.ap.offset_s = -rig.clock.now()  # rebooted: its boot clock starts again at 0
    rig.step()
    assert rig.link.clock_offset_s is None
    rig.run(5.0)
    assert _stream_asks(rig, "ATTITUDE") == 2 and _stream_asks(rig, "SYS_STATUS") == 2
    assert len(rig.ap.commands(M.MAV_CMD_REQUEST_MESSAGE)) > homes
    assert rig.link.clock_offset_s == pytest.approx(-5.0, abs=DT)
    # Jitter and reordering of a few stamps are not a restart.
    rig.ap.offset_s -= 1.0
    rig.run(2.0)
    assert _stream_asks(rig, "ATTITUDE") == 2


# == arming ======================================================================================
def test_never_arms_in_flight_never_disarms(caplog):
    rig = Rig(armed=False, status=M.MAV_STATE_STANDBY, landed=M.MAV_LANDED_STATE_IN_AIR)
    rig.run(1.0)
    with caplog.at_level(logging.WARNING):
        assert rig.link.arm() is False  # disarmed but flying: no ARM
        assert rig.link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) is False
        assert rig.link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) is False
        assert rig.link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) is False
    rig.run(1.0)
    assert not rig.ap.commands(M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert sum("refusing" in r.getMessage() for r in caplog.records) == 4


def test_arm_unknown_in_air_is_refused():
    rig = Rig(autopilot=PX4, armed=False, status=M.MAV_STATE_STANDBY, mode=PX4_LOITER)
    rig.run(1.0)  # PX4 without EXTENDED_SYS_STATE: in the air unknown
    assert rig.link.in_air is None and rig.link.arm() is False


def test_operator_arm_on_the_ground():
    rig = Rig(armed=False, status=M.MAV_STATE_STANDBY, landed=M.MAV_LANDED_STATE_ON_GROUND)
    rig.run(1.0)
    assert rig.link.in_air is False
    assert rig.link.arm() is True
    rig.run(0.5)
    arms = rig.ap.commands(M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert len(arms) == 1 and arms[0][1].param1 == 1.0
    rig.ap.armed = True
    rig.run(1.0)
    assert rig.link.arm() is False  # already armed


def test_in_air_from_ardupilot_system_status_without_extended_sys_state():
    rig = Rig(status=M.MAV_STATE_ACTIVE)
    rig.run(0.1)
    assert rig.link.in_air is True
    rig = Rig(status=M.MAV_STATE_STANDBY, armed=False)
    rig.run(0.1)
    assert rig.link.in_air is False
    rig = Rig(autopilot=PX4, mode=PX4_LOITER, status=M.MAV_STATE_ACTIVE)
    rig.run(0.1)
    assert rig.link.in_air is None  # PX4 is ACTIVE whenever armed


# == TIMESYNC ====================================================================================
def test_timesync_offset_estimated():
    rig = Rig(offset_s=123.456)
    assert rig.link.clock_offset_s is None
    rig.run(5.0)
    # The fake stamps tc1 when it reads the request, one step before the answer arrives.
    assert rig.link.clock_offset_s == pytest.approx(123.456, abs=DT / 2 + 1e-6)
    assert rig.link.timesync_rtt_s == pytest.approx(DT, abs=1e-6)
    t = rig.clock.now()
    assert rig.link.autopilot_time(t) == pytest.approx(t + 123.456, abs=0.03)
    assert rig.link.link_time(rig.link.autopilot_time(t)) == pytest.approx(t)
    assert len(rig.ap.received("TIMESYNC")) >= 4


def test_answers_the_autopilots_timesync_request():
    rig = Rig()
    rig.run(0.1)
    rig.ap.ep.send(M.MAVLink_timesync_message(0, 987654321))
    rig.step()
    replies = [m for _, m in rig.ap.received("TIMESYNC") if m.ts1 == 987654321]
    assert replies and replies[0].tc1 > 0


# == lockstep, external navigation ===============================================================
def test_lockstep_ack_only_when_asked():
    rig = Rig(lockstep=True)
    assert rig.link.lockstep_ack(1234)
    rig.run(0.04)
    acks = rig.ap.received("NAMED_VALUE_INT")
    assert len(acks) == 1 and acks[0][1].name == "LOCKSTEP" and acks[0][1].time_boot_ms == 1234
    rig = Rig()
    assert rig.link.lockstep_ack(1234) is False
    rig.run(0.04)
    assert not rig.ap.received("NAMED_VALUE_INT")


def test_ardupilot_odometry_frames_origin_and_rate():
    rig = Rig()
    rig.run(0.1)
    t0 = rig.clock.now()
    sent = 0
    due = 0
    for _ in range(50):  # 2 s of 25 Hz steps
        due += rig.link.external_nav_due()
        sent += rig.link.send_external_nav((100.0, 200.0, 80.0), (25.0, 0.0, 0.0),
                                           (0.0, 0.0, math.pi / 2), 3.0, 0.5)
        rig.step()
    assert due == sent  # the caller may skip the estimate's uncertainty when not due
    origins = rig.ap.received("SET_GPS_GLOBAL_ORIGIN")
    odo = rig.ap.received("ODOMETRY")
    assert len(origins) == 1 and origins[0][0] <= odo[0][0]
    o = origins[0][1]
    assert (o.latitude, o.longitude, o.altitude) == (244_000_000, 544_000_000, 0)
    assert sent == len(odo) and 5 * 2 <= len(odo) <= 11 * 2  # >= 5 Hz, about 10 Hz
    gaps = [b - a for (a, _), (b, _) in zip(odo, odo[1:], strict=False)]
    assert max(gaps) <= 0.2 + 1e-6
    m = odo[0][1]
    assert (m.frame_id, m.child_frame_id) == (M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_BODY_FRD)
    assert (m.x, m.y, m.z) == pytest.approx((200.0, 100.0, -80.0))  # north, east, down
    # Heading east at 25 m/s east: all of it along the body's forward axis.
    assert (m.vx, m.vy, m.vz) == pytest.approx((25.0, 0.0, 0.0), abs=1e-4)
    assert m.pose_covariance[0] == m.pose_covariance[6] == m.pose_covariance[11] == 9.0
    assert m.pose_covariance[1] == 0.0 and m.velocity_covariance[0] == 0.25
    assert m.time_usec == pytest.approx(t0 * 1e6, abs=1)


def test_px4_vision_position_estimate():
    rig = Rig(autopilot=PX4, mode=PX4_LOITER)
    rig.run(0.1)
    assert rig.link.send_external_nav((10.0, 20.0, 50.0), (0.0, 20.0, 0.0), (0.1, 0.0, 0.0), 2.0)
    rig.step()
    v = rig.ap.received("VISION_POSITION_ESTIMATE")
    assert len(v) == 1 and len(rig.ap.received("SET_GPS_GLOBAL_ORIGIN")) == 1
    m = v[0][1]
    assert (m.x, m.y, m.z) == pytest.approx((20.0, 10.0, -50.0))
    assert (m.roll, m.yaw) == pytest.approx((0.1, 0.0))
    assert m.covariance[0] == m.covariance[6] == m.covariance[11] == 4.0
    assert not rig.ap.received("ODOMETRY")


def test_frame_conversions():
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    # Pitched up 10 degrees, flying north level: the body sees the speed forward and down.
    vb = body_from_ned((10.0, 0.0, 0.0), 0.0, math.radians(10), 0.0)
    assert vb == pytest.approx((10 * math.cos(math.radians(10)), 0.0,
                                10 * math.sin(math.radians(10))))


# == targets ====================================================================================
def test_targets_send_nothing_unless_may_send():
    rig = Rig(vtype=M.MAV_TYPE_QUADROTOR, mode=4)
    rig.run(0.5)
    assert rig.link.control is ControlState.IDLE
    assert rig.link.send_attitude_target(0, 0.0, 0.0, 0.0, 0.5) is False
    assert rig.link.send_position_target(0, 1.0, 2.0, 3.0) is False
    rig.run(0.1)
    assert not rig.ap.received("SET_ATTITUDE_TARGET")
    assert not rig.ap.received("SET_POSITION_TARGET_LOCAL_NED")
    rig.link.engage()
    assert rig.link.send_position_target(0, 1.0, 2.0, 3.0) is True
    rig.run(0.1)
    (_, m), = rig.ap.received("SET_POSITION_TARGET_LOCAL_NED")
    assert (m.x, m.y, m.z) == (2.0, 1.0, -3.0)


# == against the SITL shim's personalities ======================================================
class _Flyer:
    """A minimal companion on the in-process fleet: level-flight targets on every ATTITUDE
    while the link allows, the lockstep answer, the link serviced each step."""

    def __init__(self, link: AutopilotLink) -> None:
        self.link, self.t = link, 0.0
        self.target_times: list[float] = []

    def process(self, msgs: list[Any]) -> None:
        for m in msgs:
            self.link.handle(m)
            if m.get_type() == "ATTITUDE":
                self.t = m.time_boot_ms / 1000.0
                self.link.lockstep_ack(m.time_boot_ms)
                if self.link.send_attitude_target(m.time_boot_ms, 0.0, 0.05, 0.0, 0.62):
                    self.target_times.append(self.link.clock.now())
        self.link.service()


def _shim_rig(personality: str, start: str = "airborne"):
    from sitl.autopilot.runner import InProcessFleet
    from sitl.autopilot.shim import AutopilotShim, ShimConfig

    fleet = InProcessFleet(SimClock())
    shim = AutopilotShim(ShimConfig(personality=personality, start=start))
    member = fleet.add(shim)
    link = AutopilotLink(member.companion_ep, fleet.clock, target_system=1)
    flyer = _Flyer(link)
    member.companion = flyer
    return fleet, shim, link, flyer


def _pilot_set_mode(shim: Any, custom_mode: int) -> None:
    """A ground station (system 255) on the shim's second channel sends SET_MODE."""
    a, b = memory_pipe()
    gcs = MavEndpoint(a, 255, 190)
    rx = MavEndpoint(b, 1, 1)
    gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode))
    for msg in rx.poll():
        shim.handle(msg, 1)


@pytest.mark.parametrize("personality,other,name", [
    ("ardupilot", 5, "mode FBWA"),
    ("px4", px4_custom_mode(4, 3), "mode AUTO.LOITER"),
])
def test_shim_personality_engage_release(personality, other, name):
    fleet, shim, link, flyer = _shim_rig(personality)
    link.engage()
    fleet.run(4.0)
    expected = ARDUPLANE if personality == "ardupilot" else PX4_FW
    assert link.profile is expected and link.in_air is True and link.healthy
    assert link.control is ControlState.ENGAGED and link.guided
    assert link.streams["ATTITUDE"].state == "seen"
    assert link.streams["EXTENDED_SYS_STATE"].state == "seen"
    assert link.streams["VFR_HUD"].state == "seen" and link.airspeed
    assert link.clock_offset_s is not None and abs(link.clock_offset_s) < 0.1
    switch = [t for t, cmd, r in link.commands.log
              if cmd == M.MAV_CMD_DO_SET_MODE and r == M.MAV_RESULT_ACCEPTED]
    assert len(switch) == 1
    if personality == "px4":
        assert switch[0] - flyer.target_times[0] >= 1.0  # the offboard warm-up
    else:
        assert switch[0] <= 0.2  # engaged at once from the airborne start
    _pilot_set_mode(shim, other)
    fleet.run(fleet.clock.now() + 0.1)
    assert link.control is ControlState.RELEASED and link.release_reason == name
    n_targets = len(flyer.target_times)
    fleet.run(fleet.clock.now() + 5.0)
    assert len(flyer.target_times) == n_targets and link.mode == other
    assert len([1 for _, cmd, _ in link.commands.log if cmd == M.MAV_CMD_DO_SET_MODE]) == 1


def test_shim_ground_start_arms_only_on_the_ground():
    fleet, shim, link, _ = _shim_rig("ardupilot", start="ground")
    fleet.run(2.0)
    assert link.in_air is False and not link.armed
    assert link.engage() is False  # on the runway: refused, not waited on
    fleet.run(4.0)
    assert link.control is ControlState.RELEASED
    assert link.release_cause is ReleaseCause.NOT_AIRBORNE
    assert not [1 for _, cmd, _ in link.commands.log if cmd == M.MAV_CMD_DO_SET_MODE]
