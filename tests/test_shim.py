"""Contract of the SITL autopilot shim, driven through real MAVLink over memory pipes."""

import math

import numpy as np
import pytest

from albatross.clock import SimClock
from companion.link import AutopilotLink, euler_to_quaternion
from companion.mavio import mavlink2 as M
from sitl.autopilot.multirotor import MultirotorConfig
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import AutopilotShim, ShimConfig, quaternion_to_euler

POSITION_MESSAGES = {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "GPS_RAW_INT",
                     "GPS2_RAW", "HIL_GPS", "GPS_INPUT"}


class Recorder:
    """A scripted companion: records what it hears, answers each step as told."""

    def __init__(self, link, answer=None):
        self.link, self.answer, self.t = link, answer, 0.0
        self.msgs = []

    def process(self, msgs):
        for m in msgs:
            self.link.handle(m)
            self.msgs.append(m)
            if m.get_type() == "HIGHRES_IMU":
                self.t = m.time_usec / 1e6
                if self.answer is not None:
                    self.answer(self, m)
                self.link.service()


def _fleet(kind="fixedwing", answer=None, **cfg):
    fleet = InProcessFleet(SimClock())
    shim = AutopilotShim(ShimConfig(kind=kind, **cfg))
    member = fleet.add(shim)
    link = AutopilotLink(member.companion_ep, fleet.clock)
    rec = Recorder(link, answer)
    member.companion = rec
    return fleet, shim, member, rec


def _level(rec, imu):
    rec.link.send_attitude_target(imu.time_usec // 1000, 0.0, 0.05, 0.0, 0.66)


def test_streams_status_attitude_imu_and_never_position():
    fleet, shim, _, rec = _fleet(answer=_level)
    fleet.run(3.0)
    types = [m.get_type() for m in rec.msgs]
    assert types.count("HEARTBEAT") >= 3
    assert types.count("SYS_STATUS") >= 3
    assert types.count("ATTITUDE") == types.count("HIGHRES_IMU") == 75  # 25 Hz × 3 s
    assert not POSITION_MESSAGES & set(types)
    imus = [m for m in rec.msgs if m.get_type() == "HIGHRES_IMU"]
    imu = imus[-1]
    # Specific force in level flight: about −g on body z.
    assert np.mean([m.zacc for m in imus[25:]]) == pytest.approx(-9.8, abs=0.5)
    assert imu.pressure_alt == pytest.approx(100.0, abs=2.0)
    assert imu.abs_pressure == pytest.approx(1001.3, abs=1.0)  # hPa at 100 m


def test_companion_gets_guided_and_armed_with_acks():
    fleet, shim, _, rec = _fleet(answer=_level)
    fleet.run(3.0)
    acks = [m for m in rec.msgs if m.get_type() == "COMMAND_ACK"]
    assert any(a.command == M.MAV_CMD_DO_SET_MODE and a.result == M.MAV_RESULT_ACCEPTED
               for a in acks)
    assert shim.mode == 15 and rec.link.guided and rec.link.armed


def test_command_results():
    fleet, shim, member, rec = _fleet(answer=_level)
    fleet.run(0.2)
    rec.link.command(M.MAV_CMD_DO_SET_MODE, 1, 99)  # no such ArduPlane mode
    rec.link.command(M.MAV_CMD_NAV_TAKEOFF)  # not supported by the shim
    rec.link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    fleet.run(0.5)
    res = {a.command: a.result for a in rec.msgs if a.get_type() == "COMMAND_ACK"}
    assert res[M.MAV_CMD_NAV_TAKEOFF] == M.MAV_RESULT_UNSUPPORTED
    assert res[M.MAV_CMD_COMPONENT_ARM_DISARM] == M.MAV_RESULT_ACCEPTED
    assert any(a.command == M.MAV_CMD_DO_SET_MODE and a.result == M.MAV_RESULT_DENIED
               for a in rec.msgs if a.get_type() == "COMMAND_ACK")


def test_attitude_targets_are_flown():
    def bank(rec, imu):
        rec.link.send_attitude_target(imu.time_usec // 1000, math.radians(25), 0.05, 0.0, 0.66)

    fleet, shim, _, rec = _fleet(answer=bank)
    fleet.run(8.0)
    assert math.degrees(shim.truth().roll) == pytest.approx(25.0, abs=2.0)


def test_command_timeout_falls_back_to_wings_level_and_resumes():
    state = {"silent": False}

    def maybe(rec, imu):
        if not state["silent"]:
            rec.link.send_attitude_target(imu.time_usec // 1000, math.radians(25), 0.05, 0, 0.66)

    fleet, shim, _, rec = _fleet(answer=maybe)
    fleet.run(6.0)
    assert not shim.failsafe
    state["silent"] = True
    t_stop = fleet.clock.now()
    t_fs = None
    while fleet.clock.now() < t_stop + 10:
        fleet.step()
        if shim.failsafe and t_fs is None:
            t_fs = fleet.clock.now()
    assert t_fs is not None and 3.0 <= t_fs - t_stop <= 3.2
    assert abs(math.degrees(shim.truth().roll)) < 3.0  # wings level
    assert rec.link.autopilot_failsafe  # reported in HEARTBEAT system_status
    assert any("timeout" in t for _, t in rec.link.status_texts)
    state["silent"] = False
    fleet.run(fleet.clock.now() + 2)
    assert not shim.failsafe


def test_companion_detects_silent_autopilot_within_2s():
    fleet, shim, member, rec = _fleet(answer=_level)
    fleet.run(3.0)
    assert rec.link.connected
    member.mute_shim = True
    t0 = fleet.clock.now()
    while not rec.link.lost:
        fleet.step()
        rec.link.service()  # the companion keeps servicing its link on its own clock
        assert fleet.clock.now() - t0 < 2.2
    assert fleet.clock.now() - t0 <= 2.1


def test_multirotor_tracks_position_target_within_limits():
    target = (200.0, -100.0, 40.0)

    def goto(rec, imu):
        rec.link.send_position_target(imu.time_usec // 1000, *target)

    cfg = MultirotorConfig(dt=0.04, x=0, y=0, altitude_m=30, max_speed_mps=10,
                           max_accel_mps2=2.5)
    fleet, shim, _, rec = _fleet(kind="multirotor", answer=goto, multirotor=cfg)
    speeds = []
    fleet.run(60.0, on_step=lambda t: speeds.append(math.hypot(shim.truth().vx,
                                                               shim.truth().vy)))
    tr = shim.truth()
    assert (tr.x, tr.y, tr.z) == pytest.approx(target, abs=0.5)
    assert max(speeds) <= 10.0 + 1e-6
    acc = np.abs(np.diff(speeds)) / 0.04
    assert acc.max() <= 2.5 + 1e-6
    hb = [m for m in rec.msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.type == M.MAV_TYPE_QUADROTOR


def test_anchor_holds_position_without_commands():
    fleet, shim, _, rec = _fleet(kind="multirotor", multirotor=MultirotorConfig(x=25, y=25))
    fleet.run(20.0)
    tr = shim.truth()
    assert (tr.x, tr.y, tr.z) == (25.0, 25.0, 30.0)


def test_quaternion_roundtrip():
    for angles in [(0.3, -0.2, 1.0), (-0.5, 0.1, -2.5)]:
        assert quaternion_to_euler(euler_to_quaternion(*angles)) == pytest.approx(angles)


def test_bad_rate_is_a_clear_error():
    with pytest.raises(ValueError, match="rate_hz"):
        AutopilotShim(ShimConfig(rate_hz=33.0))
