"""Every MAVLink receive path is total, and a frozen companion sends no stale targets.

* The shim (sitl/autopilot/shim.py) refuses what ArduPilot and PX4 refuse -- a quaternion that
  is not finite or not of unit length, a non-finite parameter value, a command with an
  infinite parameter or a message id that is none -- with the COMMAND_ACK the autopilot
  would send, counts it and logs one rate-limited line; a handler that fails all the same
  drops its message and the shim goes on (``handle`` never raises).
* The companion's link (companion/link.py) hands no telemetry that is not finite or out of
  range to the flight loop (an ``inf`` attitude was a ``math domain error`` in the step),
  and the estimator takes no fix that would make its state NaN.
* Stale setpoints: a companion frozen for 10 s in a lockstep in-process flight finds 10 s of
  telemetry buffered when it runs again. The shim takes whatever target it gets, as
  ArduPlane and PX4 do (neither reads a target's time_boot_ms) and counts those older than
  its command timeout; the companion drains the batch to its newest telemetry
  (companion/telemetry.py ``drain_stale``) and its link sends no target older than the
  autopilot's timeout: the shim counts none. Without the drain it counts 175 (ArduPlane).
* The fuzz targets of these paths (sitl/fuzz/mavlink.py): a short seeded run, no crash.
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from sitl_procs import ENV, EXE, free_udp_ports, stdout_lines, stop

import companion.flight as flight_mod
from albatross.fuzz import fuzz_target
from companion.estimator import HorizontalKF, PositionFix
from companion.flight import rectangle_mission
from companion.link import telemetry_invalid
from companion.mavio import mavlink2 as M
from companion.telemetry import drain_stale
from companion.vehicle import load_vehicle_config
from sitl.autopilot.shim import AutopilotShim, ShimConfig
from sitl.fuzz.mavlink import targets
from sitl.missions.single_aircraft import build_flight

_TX = M.MAVLink(None, srcSystem=1, srcComponent=191)
_AP = M.MAVLink(None, srcSystem=1, srcComponent=1)


def wire(msg: Any, mav: Any = _TX) -> Any:
    """``msg`` as a receiver decodes it."""
    rx = M.MAVLink(None)
    out = rx.parse_buffer(bytes(msg.pack(mav)))
    assert out and len(out) == 1
    return out[0]


def _shim(personality: str = "ardupilot", kind: str = "fixedwing") -> AutopilotShim:
    shim = AutopilotShim(ShimConfig(personality=personality, kind=kind,  # type: ignore[arg-type]
                                    start="airborne"))
    if shim.is_plane and personality == "ardupilot":
        shim.handle(wire(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15,
                                                        0, 0, 0, 0, 0)))
        assert shim.mode_name == "GUIDED"
    return shim


def _acks(replies: list[Any]) -> list[int]:
    return [r.result for r in replies if r.get_type() == "COMMAND_ACK"]


# == shim ======================================================================================
@pytest.mark.parametrize("personality, refused", [("ardupilot", M.MAV_RESULT_FAILED),
                                                   ("px4", M.MAV_RESULT_DENIED)])
def test_shim_refuses_commands_it_cannot_carry_out_with_an_ack(personality, refused):
    shim = _shim(personality)
    cmd = M.MAVLink_command_long_message
    inf, nan = math.inf, math.nan
    bad = [cmd(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 1e9, 0, 0, 0, 0, 0, 0),
           cmd(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, nan, 0, 0, 0, 0, 0, 0),
           cmd(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1e12, 0, 0, 0, 0, 0),
           cmd(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, nan, 0, 0, 0, 0, 0),
           cmd(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, 95.0, 54.4, 100),
           cmd(1, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, inf, 0, 0, 0, 0, 0, 0)]
    mode = shim.mode_name
    for m in bad:
        assert _acks(shim.handle(wire(m))) == [refused]
    assert shim.rx_rejected == len(bad) and shim.rx_faults == 0
    assert shim.mode_name == mode  # a NaN mode number is not ArduPlane's MANUAL (0)
    # A NaN ARM_DISARM param1 is neither arm (1) nor disarm (0): the vehicle stays armed.
    got = _acks(shim.handle(wire(cmd(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, 21196, 0,
                                     0, 0, 0, 0))))
    assert got == [M.MAV_RESULT_DENIED if personality == "px4" else M.MAV_RESULT_UNSUPPORTED]
    assert shim.armed
    # NaN stays "unused" (MAVSDK sends its unused params so): still ACCEPTED.
    ok = cmd(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 40000, nan, nan, nan, nan, nan)
    assert _acks(shim.handle(wire(ok))) == [M.MAV_RESULT_ACCEPTED]


def test_shim_refuses_a_target_that_is_not_finite_or_not_a_unit_quaternion(caplog):
    shim = _shim()
    q = [1.0, 0.0, 0.0, 0.0]
    sat = M.MAVLink_set_attitude_target_message
    with caplog.at_level(logging.WARNING, logger="sitl.autopilot.shim"):
        for m in (sat(0, 1, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5),
                  sat(0, 1, 1, 7, [2.0, 0, 0, 0], 0, 0, 0, 0.5),
                  sat(0, 1, 1, 7, q, 0, 0, 0, math.inf),
                  sat(0, 1, 1, 7, [math.inf, 0, 0, 0], 0, 0, 0, 0.5)):
            assert shim.handle(wire(m)) == []
    assert shim.rx_rejected == 4 and shim.rx_commands == 0
    lines = [r for r in caplog.records if "attitude target" in r.getMessage()]
    assert len(lines) == 1  # one line per reason and 10 s
    # The attitude ignored: the quaternion is not read, nor checked.
    shim.handle(wire(sat(0, 1, 1, 0x80 | 0x03, [0.0] * 4, 0, 0, 0, 0.6)))
    shim.handle(wire(sat(0, 1, 1, 7, q, 0, 0, 0, 0.6)))
    assert shim.rx_rejected == 4 and shim.rx_commands == 2


def test_shim_refuses_non_finite_parameters_and_clamps_integers():
    shim = _shim()
    before = shim.params["TRIM_THROTTLE"]
    ps = M.MAVLink_param_set_message
    out = shim.handle(wire(ps(1, 1, b"TRIM_THROTTLE", math.nan, M.MAV_PARAM_TYPE_INT8)))
    assert [r.get_type() for r in out] == ["PARAM_VALUE"]  # the value kept, reported back
    assert shim.params["TRIM_THROTTLE"] == before and shim.rx_rejected == 1
    shim.handle(wire(ps(1, 1, b"TRIM_THROTTLE", 1e9, M.MAV_PARAM_TYPE_INT8)))
    assert shim.params["TRIM_THROTTLE"] == 127
    shim.handle(wire(ps(1, 1, b"SR0_EXTRA1", math.inf, M.MAV_PARAM_TYPE_INT16)))
    assert shim.rx_rejected == 2
    shim.outgoing()  # the stream schedule still builds


def test_copter_refuses_a_position_target_it_cannot_fly():
    shim = _shim(kind="multirotor")
    sp = M.MAVLink_set_position_target_local_ned_message
    for x in (math.nan, math.inf, 1e12):
        shim.handle(wire(sp(0, 1, 1, 1, 0x9F8, x, 0, -30, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert shim.rx_rejected == 3 and shim.rx_commands == 0
    shim.handle(wire(sp(0, 1, 1, 1, 0x9F8, 10, 0, -30, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert shim.rx_commands == 1


def test_a_failing_handler_drops_its_message_and_the_shim_goes_on(monkeypatch, caplog):
    shim = _shim()

    def broken(msg: Any, channel: int) -> list[Any]:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(shim, "_command", broken)
    cmd = wire(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0,
                                              0, 0, 0, 0))
    with caplog.at_level(logging.WARNING, logger="sitl.autopilot.shim"):
        assert shim.handle(cmd) == []
        assert shim.handle(cmd) == []
    assert shim.rx_faults == 2
    assert sum("handler fault" in r.getMessage() for r in caplog.records) == 1
    assert "handler fault=2" in shim.rx_summary()
    monkeypatch.undo()
    assert _acks(shim.handle(cmd)) == [M.MAV_RESULT_ACCEPTED]


# == companion =================================================================================
def test_telemetry_that_is_not_finite_or_out_of_range_is_refused():
    att = M.MAVLink_attitude_message
    assert telemetry_invalid(wire(att(1000, 0.1, 0.0, 1.0, 0, 0, 0), _AP)) is None
    for m in (att(1000, math.inf, 0.0, 0.0, 0, 0, 0), att(1000, 0.0, math.nan, 0.0, 0, 0, 0),
              att(1000, 0.0, 0.0, 40.0, 0, 0, 0), att(1000, 0.0, 0.0, 0.0, 0, 1e30, 0),
              M.MAVLink_vfr_hud_message(math.inf, 25, 0, 60, 100, 0),
              M.MAVLink_scaled_pressure_message(1000, math.nan, 0, 2500),
              M.MAVLink_global_position_int_message(1000, 2_000_000_000, 0, 0, 0, 0, 0, 0, 0),
              M.MAVLink_highres_imu_message(1000, math.inf, 0, -9.8, 0, 0, 0, 0, 0, 0, 1000, 0,
                                            math.nan, 25, 0x3F)):
        assert telemetry_invalid(wire(m, _AP)) is not None, m


def test_an_inf_attitude_neither_crashes_the_companion_nor_reaches_the_autopilot():
    fl = build_flight(rectangle_mission(), load_vehicle_config())
    fl.fleet.run(3.0)
    link, comp = fl.companion.link, fl.companion
    assert link.may_send
    steps, sent = comp.steps, fl.shim.rx_commands
    t_ms = fl.shim.time_boot_ms + 20
    bad = [M.MAVLink_attitude_message(t_ms, math.inf, 0.0, 0.0, 0, 0, 0),
           M.MAVLink_attitude_message(t_ms + 1, 0.0, -math.inf, 0.0, 0, 0, 0)]
    comp.process([wire(m, _AP) for m in bad])
    assert comp.steps == steps and link.rx_rejected == 2
    fl.fleet.run(4.0)
    assert fl.shim.rx_commands > sent and fl.shim.rx_rejected == 0  # flies on, all finite


def test_a_link_handler_that_fails_drops_its_message_and_the_companion_goes_on(monkeypatch):
    fl = build_flight(rectangle_mission(), load_vehicle_config())
    fl.fleet.run(2.0)
    link = fl.companion.link

    def broken(msg: Any, now: float) -> None:
        raise ValueError("a bug")

    monkeypatch.setattr(link, "_on_timesync", broken)
    ts = wire(M.MAVLink_timesync_message(0, 5), _AP)
    assert link.handle(ts) is False and link.rx_faults == 1
    steps = fl.companion.steps
    fl.fleet.run(4.0)  # the shim's own TIMESYNC answers fail too: the flight goes on
    assert fl.companion.steps > steps + 40 and link.may_send


def test_the_estimator_takes_no_fix_that_would_make_it_nan():
    kf = HorizontalKF(0.0, 0.0, 0.0, 25.0)
    good = ((4.0, 0.0), (0.0, 4.0))
    for fix in (PositionFix(1.0, 1e308, 0.0, good), PositionFix(1.0, math.nan, 0.0, good),
                PositionFix(1.0, 0.0, 0.0, ((math.inf, 0.0), (0.0, 4.0))),
                PositionFix(1.0, 0.0, 0.0, ((-1.0, 0.0), (0.0, 4.0))),
                PositionFix(1.0, 0.0, 0.0, ((1.0, 5.0), (5.0, 1.0))),
                PositionFix(1.0, 0.0, 0.0, good, reset=True, vx=math.inf)):
        kf.update_fix(fix, None)
    assert kf.rejected_fixes == 6
    kf.update_fix(PositionFix(1.0, 3.0, 1.0, good), None)
    assert kf.rejected_fixes == 6 and all(math.isfinite(v) for v in kf.position)


def test_a_target_older_than_the_autopilot_timeout_is_not_sent():
    fl = build_flight(rectangle_mission(), load_vehicle_config())
    fl.fleet.run(3.0)
    link = fl.companion.link
    now_ms = int(round(link._att_s * 1000))
    assert link.command_timeout_s == 3.0  # ArduPlane GUIDED_TIMEOUT
    assert link.send_attitude_target(now_ms - 2900, 0.1, 0.0, 0.0, 0.5)
    assert not link.send_attitude_target(now_ms - 3100, 0.1, 0.0, 0.0, 0.5)
    assert link.stale_targets == 1


def test_a_target_is_not_sent_when_newer_telemetry_waits_in_the_socket():
    """A process stopped between reading an ATTITUDE and sending its answer: the shim ran on
    meanwhile and its newer ATTITUDEs wait unread. The link reads them before it sends (the
    target is stale against them: not sent) and the next poll hands them out, in order."""
    fl = build_flight(rectangle_mission(), load_vehicle_config())
    fl.fleet.run(3.0)
    link = fl.companion.link
    ep = link.endpoint
    now_ms = int(round(link._att_s * 1000))
    assert link.send_attitude_target(now_ms, 0.1, 0.0, 0.0, 0.5)  # nothing newer waits
    ap_mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    later = [M.MAVLink_attitude_message(now_ms + dt, 0, 0, 0, 0, 0, 0) for dt in (1000, 60_000)]
    other = M.MAVLink_attitude_message(now_ms + 900_000, 0, 0, 0, 0, 0, 0)  # another system's
    ep.transport._inbox.extend(bytes(m.pack(ap_mav)) for m in later)
    ep.transport._inbox.append(bytes(other.pack(M.MAVLink(None, srcSystem=7, srcComponent=1))))
    assert not link.send_attitude_target(now_ms, 0.1, 0.0, 0.0, 0.5)
    assert link.stale_targets == 1
    # 3 s before the newest of its own autopilot's (the other system's stamp counts not)
    assert link.send_attitude_target(now_ms + 60_000 - 2900, 0.1, 0.0, 0.0, 0.5)
    got = [(m.get_srcSystem(), m.time_boot_ms) for m in ep.poll() if m.get_type() == "ATTITUDE"]
    assert got == [(1, now_ms + 1000), (1, now_ms + 60_000), (7, now_ms + 900_000)]
    assert ep.ahead == []


def test_drain_keeps_the_newest_telemetry_and_every_unstamped_message():
    att = [wire(M.MAVLink_attitude_message(ms, 0, 0, 0, 0, 0, 0), _AP)
           for ms in (1000, 9000, 9600, 10_000)]
    hb = wire(M.MAVLink_heartbeat_message(1, 3, 0x81, 15, 4, 3), _AP)
    other = wire(M.MAVLink_attitude_message(500, 0, 0, 0, 0, 0, 0),
                 M.MAVLink(None, srcSystem=2, srcComponent=1))
    out = drain_stale([att[0], hb, att[1], other, att[2], att[3]])
    assert out == [hb, other, att[2], att[3]]
    # A restart within the batch: the last ATTITUDE is the reference, not the largest stamp.
    boot = wire(M.MAVLink_attitude_message(40, 0, 0, 0, 0, 0, 0), _AP)
    assert drain_stale([att[3], boot]) == [att[3], boot]


class _Freezable:
    """A companion whose loop stops (SIGSTOP, a stalled disk) while ``frozen``: what arrives
    stays buffered, and it all comes in one batch when the loop runs again."""

    def __init__(self, comp: Any) -> None:
        self.comp = comp
        self.held: list[Any] = []
        self.frozen = False

    @property
    def t(self) -> float:
        return self.comp.t

    def process(self, msgs: Any) -> None:
        self.held.extend(msgs)
        if not self.frozen:
            batch, self.held = self.held, []
            self.comp.process(batch)


def _frozen_flight(personality: str) -> tuple[Any, _Freezable, int]:
    fl = build_flight(rectangle_mission(), load_vehicle_config(),
                      shim_config=ShimConfig(personality=personality))  # type: ignore[arg-type]
    comp = _Freezable(fl.companion)
    fl.member.companion = comp
    fl.fleet.run(20.0)
    assert fl.companion.link.may_send and fl.shim.stale_targets == 0
    comp.frozen = True
    fl.fleet.run(30.0)
    held = len(comp.held)
    rx = fl.shim.rx_commands
    comp.frozen = False
    fl.fleet.run(40.0)
    print(f"frozen companion [{personality}]: {held} messages buffered over 10 s; after: "
          f"{fl.shim.stale_targets} stale targets at the shim, "
          f"{fl.shim.rx_commands - rx} targets flown, mode {fl.shim.mode_name}")
    return fl, comp, rx


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_a_companion_frozen_for_10_s_sends_no_stale_target(personality):
    fl, comp, rx = _frozen_flight(personality)
    assert fl.shim.stale_targets == 0
    if personality == "ardupilot":
        # GUIDED timed out meanwhile (loiter); the companion takes it back on fresh targets.
        assert fl.shim.mode_name == "GUIDED" and not fl.shim.failsafe
        assert fl.shim.rx_commands - rx > 200
    else:
        # PX4 left OFFBOARD after COM_OF_LOSS_T: the link lets go, nothing is sent.
        assert not fl.companion.link.may_send


def test_without_the_drain_the_shim_counts_the_stale_targets(monkeypatch):
    monkeypatch.setattr(flight_mod, "drain_stale", lambda msgs: list(msgs))
    fl, _, _ = _frozen_flight("ardupilot")
    assert fl.shim.stale_targets > 100  # what the fix removes (175 at this seed)


def test_a_real_companion_process_stopped_for_10_s_sends_no_stale_target(tmp_path: Path):
    """``albatross sitl --lockstep`` and ``albatross companion --sim-time`` over UDP; the
    companion is SIGSTOPped at t = 15 s for 10 s of wall time. The shim waits its lockstep
    grace, then runs on alone (some hundred seconds of simulated time); its datagrams queue
    in the stopped companion's socket. SIGCONT: every target the shim then receives answers
    an ATTITUDE of its present (the shim's tlog: none older than GUIDED_TIMEOUT, 3 s, behind
    the newest ATTITUDE it sent). Without the drain this run gave 378 targets up to 366 s
    old, which a real ArduPlane would fly."""
    port, fixes = free_udp_ports(2)
    (tmp_path / "leg.toml").write_text("waypoints = [[0, 0, 100], [0, 30000, 100]]\n"
                                       "speed = 25.0\n")
    tlog = tmp_path / "fw1.shim.tlog"
    shim_err = open(tmp_path / "sitl.log", "w")  # noqa: SIM115 - closed below
    comp_err = open(tmp_path / "companion.log", "w")  # noqa: SIM115 - closed below
    shim = subprocess.Popen(
        EXE + ["sitl", "--lockstep", "--airborne", "--mavlink", f"udpin:127.0.0.1:{port}",
               "--seed", "4", "--start", "0,0,0", "--altitude", "100", "--speed", "25",
               "--duration", "5000", "--tlog", str(tlog), "--fix-feed", f"127.0.0.1:{fixes}",
               "--progress", "--lockstep-grace", "2.0"],
        env=ENV, stdout=subprocess.PIPE, stderr=shim_err, text=True)
    comp = subprocess.Popen(
        EXE + ["companion", "--engage", "--sim-time", "--mavlink", f"udpout:127.0.0.1:{port}",
               "--mission", str(tmp_path / "leg.toml"), "--start", "0,0,0",
               "--fixes", f"127.0.0.1:{fixes}"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=comp_err)
    lines = stdout_lines(shim)
    stopped_w = resumed_w = None
    resumed_t = 0.0
    try:
        deadline = time.monotonic() + 180.0  # a hang guard: the run takes about 30 s
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                line = ""
            if line is None:
                pytest.fail("the SITL ended early:\n" + (tmp_path / "sitl.log").read_text())
            now = time.monotonic()
            t = float(line.split()[1]) if line.startswith("progress") else None
            if stopped_w is None and t is not None and t >= 15.0:
                comp.send_signal(signal.SIGSTOP)
                stopped_w = now
            elif stopped_w is not None and resumed_w is None and now - stopped_w >= 10.0:
                comp.send_signal(signal.SIGCONT)
                resumed_w = now
            elif resumed_w is not None and t is not None and not resumed_t:
                resumed_t = t
            elif resumed_w is not None and now - resumed_w >= 8.0:
                break
        assert resumed_w is not None, "the companion was never resumed"
    finally:
        if comp.poll() is None:
            comp.send_signal(signal.SIGCONT)
        stop(shim)
        stop(comp)
        shim_err.close()
        comp_err.close()
    sitl_log = (tmp_path / "sitl.log").read_text()
    assert "running on without it" in sitl_log and "lockstep resumed" in sitl_log
    log = mavutil.mavlink_connection(str(tlog))
    newest = 0
    ages, after = [], 0
    while (m := log.recv_match(type=["ATTITUDE", "SET_ATTITUDE_TARGET"])) is not None:
        if m.get_type() == "ATTITUDE":
            newest = max(newest, m.time_boot_ms)
        else:
            ages.append((newest - m.time_boot_ms) / 1000.0)
            after += m.time_boot_ms / 1000.0 > resumed_t
    log.close()
    print(f"\nSIGSTOP 10 s: resumed at t = {resumed_t:.0f} s, {len(ages)} targets, "
          f"{after} after the resume, oldest {max(ages):.2f} s behind the shim's newest ATTITUDE")
    assert after > 50  # it flies again
    assert max(ages) <= 3.0 and "stale target" not in sitl_log


# == fuzz ======================================================================================
@pytest.mark.parametrize("target", targets(), ids=lambda t: t.name)
def test_mavlink_receive_paths_survive_a_short_seeded_fuzz(target):
    stats = fuzz_target(target, 1500, seed=1)
    assert stats.crashed == 0, stats.crashes
    assert stats.accepted > 0 and stats.rejected > 0
