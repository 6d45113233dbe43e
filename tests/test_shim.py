"""Contract of the SITL autopilot shim, driven through real MAVLink over memory pipes.

The personalities' MAVLink details are in tests/test_personality.py; this file checks the
shim as the in-process fleet runs it: streams, the attitude targets flown, the GUIDED
timeout, the multirotor relays.
"""

import math

import numpy as np
import pytest

from albatross.clock import SimClock
from companion.link import euler_to_quaternion
from companion.mavio import mavlink2 as M
from sitl.autopilot.multirotor import MultirotorConfig
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import (
    COMPANION_STREAMS,
    AutopilotShim,
    ShimConfig,
    TelemetryConfig,
    quaternion_to_euler,
)

POSITION_MESSAGES = {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "GPS_RAW_INT",
                     "GPS2_RAW", "HIL_GPS", "GPS_INPUT"}


class Recorder:
    """A scripted companion on the fleet's companion endpoint: records, answers each step."""

    def __init__(self, ep, answer=None):
        self.ep, self.answer, self.t = ep, answer, 0.0
        self.msgs = []
        self.silent = False

    def process(self, msgs):
        for m in msgs:
            self.msgs.append(m)
            if m.get_type() == "ATTITUDE":
                self.t = m.time_boot_ms / 1e3
                if self.answer is not None and not self.silent:
                    self.answer(self, m)

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.ep.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def attitude(self, att, roll, pitch, thrust):
        self.ep.send(M.MAVLink_set_attitude_target_message(
            att.time_boot_ms, 1, 1, 0x07, euler_to_quaternion(roll, pitch, 0.0), 0, 0, 0,
            thrust))

    def texts(self):
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]


def _fleet(kind="fixedwing", answer=None, **cfg):
    fleet = InProcessFleet(SimClock())
    if kind == "fixedwing":
        cfg.setdefault("start", "airborne")
        cfg.setdefault("telemetry", TelemetryConfig(stream_hz=COMPANION_STREAMS))
    shim = AutopilotShim(ShimConfig(kind=kind, **cfg))
    member = fleet.add(shim)
    rec = Recorder(member.companion_ep, answer)
    member.companion = rec
    return fleet, shim, member, rec


def _level(rec, att):
    rec.attitude(att, 0.0, 0.05, 0.66)


def _guided(fleet, rec):
    rec.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
    fleet.step()


def test_streams_attitude_imu_and_the_estimate():
    fleet, shim, _, rec = _fleet(answer=_level)
    _guided(fleet, rec)
    fleet.run(3.0)
    types = [m.get_type() for m in rec.msgs]
    assert types.count("HEARTBEAT") >= 3
    assert types.count("SYS_STATUS") >= 3
    assert types.count("ATTITUDE") == types.count("HIGHRES_IMU") == 75  # 25 Hz × 3 s
    # Position only as the autopilot's own estimate; never a GNSS message.
    assert types.count("GLOBAL_POSITION_INT") == 3
    assert not (POSITION_MESSAGES - {"GLOBAL_POSITION_INT"}) & set(types)
    imus = [m for m in rec.msgs if m.get_type() == "HIGHRES_IMU"]
    imu = imus[-1]
    # Specific force in level flight: about −g on body z.
    assert np.mean([m.zacc for m in imus[25:]]) == pytest.approx(-9.8, abs=0.5)
    assert imu.pressure_alt == pytest.approx(100.0, abs=2.0)
    assert imu.abs_pressure == pytest.approx(1001.3, abs=1.0)  # hPa at 100 m


def test_airborne_start_is_armed_and_accepts_guided():
    fleet, shim, _, rec = _fleet(answer=_level)
    fleet.step()
    assert shim.armed and shim.mode == 12  # LOITER
    rec.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # what the old companion kept sending
    _guided(fleet, rec)
    fleet.run(1.0)
    acks = {(a.command, a.result) for a in rec.msgs if a.get_type() == "COMMAND_ACK"}
    assert (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED) in acks
    assert (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED) in acks
    assert shim.mode == 15 and shim.armed


def test_attitude_targets_are_flown():
    def bank(rec, att):
        rec.attitude(att, math.radians(25), 0.05, 0.66)

    fleet, shim, _, rec = _fleet(answer=bank)
    _guided(fleet, rec)
    fleet.run(8.0)
    assert math.degrees(shim.truth().roll) == pytest.approx(25.0, abs=2.0)


def test_targets_outside_guided_are_ignored():
    def bank(rec, att):
        rec.attitude(att, math.radians(30), 0.05, 0.66)

    fleet, shim, _, rec = _fleet(answer=bank)
    fleet.run(6.0)  # LOITER: its own bank, not the 30° asked
    assert shim.rx_commands == 0


def test_guided_timeout_loiters_at_the_guided_waypoint_and_resumes():
    def maybe(rec, att):
        rec.attitude(att, math.radians(25), 0.05, 0.66)

    fleet, shim, _, rec = _fleet(answer=maybe)
    _guided(fleet, rec)
    fleet.run(6.0)
    assert not shim.failsafe
    wp = shim.nav.guided_wp
    rec.silent = True
    t_stop = fleet.clock.now()
    t_fs = None
    while fleet.clock.now() < t_stop + 60:
        fleet.step()
        if shim.failsafe and t_fs is None:
            t_fs = fleet.clock.now()
    assert t_fs is not None and 3.0 <= t_fs - t_stop <= 3.2
    assert shim.mode == 15  # still GUIDED: a timeout changes no mode in ArduPlane
    tr = shim.truth()
    # Back on the loiter round where GUIDED was entered (WP_LOITER_RAD 60 m).
    assert math.hypot(tr.x - wp[0], tr.y - wp[1]) == pytest.approx(60, abs=25)
    assert tr.z == pytest.approx(wp[2], abs=8)
    rec.silent = False
    fleet.run(fleet.clock.now() + 2)
    assert not shim.failsafe


def test_multirotor_tracks_position_target_within_limits():
    target = (200.0, -100.0, 40.0)

    def goto(rec, att):
        x, y, z = target
        rec.ep.send(M.MAVLink_set_position_target_local_ned_message(
            att.time_boot_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8 | 0x400, y, x, -z,
            0, 0, 0, 0, 0, 0, 0, 0))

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
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.custom_mode == 4  # ArduCopter GUIDED
    types = [m.get_type() for m in rec.msgs]
    assert types.count("ATTITUDE") == types.count("HIGHRES_IMU") == 1500  # every step


def test_anchor_holds_position_without_commands():
    fleet, shim, _, rec = _fleet(kind="multirotor", multirotor=MultirotorConfig(x=25, y=25))
    fleet.run(20.0)
    tr = shim.truth()
    assert (tr.x, tr.y, tr.z) == (25.0, 25.0, 30.0)


def test_ground_start_is_parked_and_disarmed():
    fleet, shim, _, rec = _fleet(start="ground")
    fleet.run(2.0)
    tr = shim.truth()
    assert (tr.z, tr.airspeed) == (0.0, 0.0) and not shim.armed and shim.landed


def test_quaternion_roundtrip():
    for angles in [(0.3, -0.2, 1.0), (-0.5, 0.1, -2.5)]:
        assert quaternion_to_euler(euler_to_quaternion(*angles)) == pytest.approx(angles)


def test_bad_rate_is_a_clear_error():
    with pytest.raises(ValueError, match="rate_hz"):
        AutopilotShim(ShimConfig(rate_hz=33.0))
