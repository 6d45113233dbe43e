"""Companion killed in flight: what each autopilot personality then does by itself.

The companion takes control at the start point (ArduPlane GUIDED / PX4 OFFBOARD entered
there), flies a 250 m square circuit through it -- the stretch of flight with turns that
any real flight has before its autopilot must dead-reckon -- and then a straight leg due
north, sending external navigation every step as companion/flight.py does; 580 m out along
that leg it dies. From then on only the autopilot flies, and everything
is read from the shim's truth log (world truth plus the autopilot's own estimate est_x,
est_y) and from what the companion's end of the link still hears.

* ArduPlane (fact sheet §1, §7: no companion failsafe; each attitude axis times out after
  GUIDED_TIMEOUT, 3 s, back to GUIDED's loiter round the guided waypoint -- where GUIDED was
  entered, or the last DO_REPOSITION -- on TECS altitude): it holds the last attitude for 3 s,
  turns back, loiters at WP_LOITER_RAD round that point at its altitude, armed, in GUIDED 15.
  Flown once with a real process kill (``albatross sitl --lockstep`` and ``albatross companion
  --engage --sim-time`` over UDP, SIGKILL; the shim's lockstep grace lets it run on without
  acknowledgements) and once in-process, where the shim's own guided waypoint can be compared
  with the one read from the truth log.
* PX4 (§10): after COM_OF_LOSS_T (1 s) of no setpoint, the COM_OBL_RC_ACT action. The
  default 0 is Position even with no RC in 1.15 and 1.16 (sitl/autopilot/navigation.py
  cites failsafe.cpp / framework.cpp: no manual-control check in ``modeCanRun``, and the
  RC-loss failsafe is off with COM_RC_IN_MODE 4 or when armed without RC; 1.17 changed
  it): the fixed-wing holds the heading it had and its altitude, and flies on, away from
  home. 3 is Return, 5 Hold. The mode shows in the HEARTBEAT (POSCTL / AUTO.RTL /
  AUTO.LOITER), with a CRITICAL "Failsafe activated" STATUSTEXT and system status.
* Altitude: the loiter holds the waypoint's altitude within 10 m (asserted). The reversal at
  the roll limit on the way there can cost about as much (5-10 m below for a few seconds at
  this seed; the navigator's TECS has no load-factor compensation): printed, not asserted.
* The autopilot's estimate after the kill is dead reckoning on airspeed and heading with
  the pitot scale, compass error and wind it learnt jointly while external navigation came
  (sitl/autopilot/nav_estimate.py). Acceptance: within 20 m of the truth for 60 s, asserted
  at seeds 0-4 for ArduPlane, PX4 Return and PX4 Hold, and at SEED for PX4 Position (this
  file stays within a minute). Over seeds 0-19 of this flight the worst error of the minute
  is 7.3-19.5 m (ArduPlane, median 12.1 m), 5.2-16.5 m (PX4 Return, median 9.1 m),
  4.0-12.3 m (PX4 Hold, median 7.8 m), 1.9-17.0 m (PX4 Position, median 5.9 m): 20 of 20
  within 20 m each. Without the circuit (the straight leg alone cannot tell a compass bias
  or a pitot scale from a wind) the same model gives 14-91 m (ArduPlane, median 51 m),
  14-132 m (PX4 Return), 6-101 m (PX4 Hold), no better than the wind-only model it replaced
  on that leg (6.5-112 m, 9.5-114 m, 8.9-85 m).
* Stock parameters (no external navigation accepted: ArduPlane VISO_TYPE 0 / EK3_SRC1_POSXY 3,
  PX4 EKF2_EV_CTRL 0; §6, §11): on the runway the autopilot has no position at all -- no
  GLOBAL_POSITION_INT, no home, arming refused; ArduPlane enters TAKEOFF (Mode::enter has no
  position check) but holds throttle at 0, PX4 refuses Takeoff. Started airborne (its estimate
  initialised at the start point) it dead-reckons from there for the whole flight and its
  failsafes fly on that estimate.

Each case prints one ``companion loss [...]`` line of figures (run with ``pytest -s``).
"""

from __future__ import annotations

import math
import queue
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from sitl_procs import ENV, EXE, free_udp_ports, stdout_lines, stop

from companion.flight import FixedWingCompanion, Mission
from companion.link import AutopilotLink
from companion.mavio import mavlink2 as M
from companion.vehicle import load_vehicle_config
from sitl.autopilot.personality import AIRFRAME_PARAMS, personality, px4_mode
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import MISSION_TELEMETRY, AutopilotShim, ShimConfig, TruthLog
from sitl.missions.single_aircraft import build_flight

pytestmark = pytest.mark.sitl

SEED = 4
#: The estimate's acceptance is asserted at each of these seeds (the flights at SEED assert
#: everything else as well).
ESTIMATE_SEEDS = range(5)
ALT = 100.0
SPEED = 25.0
#: Side of the square circuit flown through the start point before the northern leg.
CIRCUIT_M = 250.0
#: The companion dies this long after taking control: the circuit takes about 37 s, then
#: 580 m out along the northern leg.
KILL_S = 56.0
#: How long the autopilot flies alone afterwards (the turn, ~25 s back, two loiter laps).
AFTER_S = 95.0
#: The estimate is judged over this long after the kill (the acceptance's minute).
ESTIMATE_S = 60.0
#: The loiter is judged over the last this many seconds (two laps of a 60 m circle at 25 m/s).
LOITER_WINDOW_S = 30.0
#: L1 loiter tracking in calm air, on the autopilot's own estimate, once settled: it holds
#: the circle within a metre here (60.2-60.7 m, PX4 80.4-80.6 m); 5 m leaves room for a
#: retuned navigator. The truth is off that circle by the estimate's error on top, so the
#: truth's margin is this plus the worst estimate error over the same window.
L1_TRACK_M = 5.0
#: PX4 Position's heading hold: the estimate's distance from the held line [m].
LINE_TRACK_M = 20.0
#: Altitude band round the guided waypoint's altitude (the issue's figure).
ALT_BAND_M = 10.0
PERIOD = 0.04
VEHICLE = load_vehicle_config()
LEG = Mission.from_points(
    [(0.0, 0.0, ALT), (0.0, CIRCUIT_M, ALT), (CIRCUIT_M, CIRCUIT_M, ALT), (CIRCUIT_M, 0.0, ALT),
     (0.0, 0.0, ALT), (0.0, 5000.0, ALT)], speed=SPEED)
COLUMNS = TruthLog.COLUMNS


def _stock(name: str) -> dict[str, float]:
    """The autopilot's own values of what the Albatross airframe sets (no external nav)."""
    table = personality(name).params
    return {k: float(table[k].value) for k in AIRFRAME_PARAMS[name]}


class Tap:
    """Stands between the link and the companion: what the companion's end still hears,
    stamped with the autopilot's time (a ground station on the link hears the same)."""

    KINDS = ("HEARTBEAT", "STATUSTEXT", "GLOBAL_POSITION_INT", "HOME_POSITION")

    def __init__(self, companion: FixedWingCompanion, shim: AutopilotShim) -> None:
        self.companion = companion
        self.shim = shim
        self.heard: list[tuple[float, Any]] = []

    @property
    def t(self) -> float:
        return self.companion.t

    def process(self, msgs: Sequence[Any]) -> None:
        self.heard += [(self.shim.t, m) for m in msgs if m.get_type() in self.KINDS]
        self.companion.process(msgs)

    def of(self, kind: str) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.heard if m.get_type() == kind]


@dataclass
class Track:
    """Truth-log rows as columns."""

    rows: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[:, COLUMNS.index(name)]

    def est_error(self) -> np.ndarray:
        return np.hypot(self["x"] - self["est_x"], self["y"] - self["est_y"])


@dataclass
class Killed:
    """One in-process flight whose companion was killed at ``t_last``."""

    shim: AutopilotShim
    tap: Tap
    track: Track
    t_last: float  #: the autopilot time of the last attitude target it received
    wall_s: float
    notes: dict[str, Any] = field(default_factory=dict)


def fly_and_kill(name: str, params: dict[str, float] | None = None,
                 after_s: float = AFTER_S, seed: int = SEED) -> Killed:
    """Airborne start, the companion engaged at t = 0 flying LEG, killed at KILL_S: from then
    on nothing it sends reaches the autopilot (FleetMember.mute_companion)."""
    w0 = time.perf_counter()
    cfg = ShimConfig(personality=name, telemetry=MISSION_TELEMETRY,  # type: ignore[arg-type]
                     params=dict(params or {}))
    setup = build_flight(LEG, VEHICLE, seed, start=(0.0, 0.0, 0.0), shim_config=cfg)
    shim = setup.shim
    tap = Tap(setup.companion, shim)
    setup.member.companion = tap
    rows: list[tuple] = []
    notes: dict[str, Any] = {}

    def record(t: float) -> None:
        rows.append(shim.truth_row())
        if "guided_wp" not in notes and shim.nav.guided_wp is not None:
            notes["guided_wp"] = shim.nav.guided_wp

    rows.append(shim.truth_row())  # the state at t = 0, before the first step
    setup.fleet.run(KILL_S, on_step=record)
    assert shim.rx_commands > 400, "the companion never flew the leg"
    t_last, n_targets = shim.last_target_t, shim.rx_commands
    notes["extnav_accepted"] = shim.est.accepted
    notes["extnav_rejected"] = shim.est.rejected
    notes["source_at_kill"] = shim.est.source(shim.t)
    setup.member.mute_companion = True
    setup.fleet.run(KILL_S + after_s, on_step=record)
    assert shim.rx_commands == n_targets  # nothing reached the autopilot after the kill
    track = Track(np.array([[float(v) for v in r] for r in rows]))
    return Killed(shim, tap, track, t_last, time.perf_counter() - w0, notes)


# -- ArduPlane -----------------------------------------------------------------------------
@dataclass
class GuidedLoiter:
    timeout_s: float  #: last target -> the shim's failsafe (guided timeout) flag
    turn_s: float  #: last target -> the first bank beyond 15°
    radius_m: float  #: mean truth distance to the guided waypoint over the loiter window
    radius_range: tuple[float, float]
    radius_est_range: tuple[float, float]  #: the same on the autopilot's own estimate
    alt_err_m: float  #: worst |altitude - waypoint altitude| after the kill
    alt_err_loiter_m: float  #: the same over the loiter window
    est_err_m: float  #: worst estimate error over ESTIMATE_S after the kill
    est_err_window_m: float  #: worst estimate error over the loiter window

    def line(self, case: str, wall_s: float) -> str:
        return (f"companion loss [{case}]: timeout +{self.timeout_s:.2f} s after the last "
                f"target, turn (bank > 15°) +{self.turn_s:.2f} s; loiter radius "
                f"{self.radius_m:.1f} m (truth {self.radius_range[0]:.1f}-"
                f"{self.radius_range[1]:.1f}, estimate {self.radius_est_range[0]:.1f}-"
                f"{self.radius_est_range[1]:.1f}, WP_LOITER_RAD 60); altitude error max "
                f"{self.alt_err_loiter_m:.1f} m in the loiter, {self.alt_err_m:.1f} m "
                f"including the turn back; estimate error max {self.est_err_m:.1f} m over "
                f"{ESTIMATE_S:.0f} s; armed, mode 15; wall {wall_s:.1f} s")


def guided_wp_from_truth(tr: Track) -> tuple[float, float, float]:
    """Where GUIDED was entered: the autopilot's estimate (and altitude) in the row before the
    first one in mode 15 (the mode change is handled between those two steps)."""
    i = int(np.argmax(tr["mode"] == 15))
    assert tr["mode"][i] == 15 and i > 0, "GUIDED never entered"
    return float(tr["est_x"][i - 1]), float(tr["est_y"][i - 1]), float(tr["z"][i - 1])


def check_guided_loiter(tr: Track, t_last: float, wp: tuple[float, float, float],
                        radius: float = 60.0) -> GuidedLoiter:
    """The ArduPlane acceptance on a truth log: hold, time out, turn back, loiter, hold
    altitude, stay armed in GUIDED."""
    t = tr["t"]
    after = t > t_last + 1e-6
    assert after.any() and t[-1] - t_last > ESTIMATE_S + 20.0
    assert np.all(tr["armed"][after] == 1), "disarmed after the kill"
    assert np.all(tr["mode"][after] == 15), "left GUIDED after the kill"
    assert not np.any(tr["failsafe"][(t > t_last) & (t <= t_last + 3.0)]), \
        "timed out before GUIDED_TIMEOUT"
    fs = after & (tr["failsafe"] == 1)
    assert fs.any(), "no GUIDED timeout"
    t_fs = float(t[fs][0])
    # The timeout is decided in the step at t_last + 3.04 s (the first > 3 s); its row is
    # logged at the end of that step.
    assert 3.0 < t_fs - t_last <= 3.0 + 3 * PERIOD + 1e-6, t_fs - t_last
    hold = after & (t <= t_last + 3.0)
    roll = np.degrees(tr["roll"])
    assert np.all(np.abs(roll[hold]) < 10.0), "did not hold the straight leg's attitude"
    banked = after & (np.abs(roll) > 15.0)
    assert banked.any()
    t_turn = float(t[banked][0])
    assert t_turn - t_fs < 1.0, "no turn at the timeout"
    # It turns back: 20 s after the timeout it flies towards the waypoint.
    x, y = tr["x"], tr["y"]
    d = np.hypot(x - wp[0], y - wp[1])
    later = t > t_fs + 20.0
    i_late = int(np.argmax(later))
    assert d[i_late + 25] < d[i_late] - 15.0, "not coming back"
    win = t > t[-1] - LOITER_WINDOW_S
    d_est = np.hypot(tr["est_x"] - wp[0], tr["est_y"] - wp[1])
    err = tr.est_error()
    err_win = float(err[win].max())
    # On its own estimate the loiter is the L1 circle; the truth is off it by the estimate's
    # error on top.
    assert np.all(np.abs(d_est[win] - radius) < L1_TRACK_M), (d_est[win].min(), d_est[win].max())
    assert np.all(np.abs(d[win] - radius) < L1_TRACK_M + err_win), (d[win].min(), d[win].max())
    # The loiter holds the waypoint's altitude; the turn back (a reversal at the roll limit)
    # costs some on the way, reported (see the module doc).
    alt_err = float(np.abs(tr["z"][after] - wp[2]).max())
    alt_err_loiter = float(np.abs(tr["z"][win] - wp[2]).max())
    assert alt_err_loiter < ALT_BAND_M, alt_err_loiter
    est_win = after & (t <= t_last + ESTIMATE_S)
    return GuidedLoiter(
        timeout_s=t_fs - t_last, turn_s=t_turn - t_last, radius_m=float(d[win].mean()),
        radius_range=(float(d[win].min()), float(d[win].max())),
        radius_est_range=(float(d_est[win].min()), float(d_est[win].max())),
        alt_err_m=alt_err, alt_err_loiter_m=alt_err_loiter,
        est_err_m=float(err[est_win].max()), est_err_window_m=err_win)


@pytest.mark.parametrize("extnav", [True, False], ids=["extnav", "stock-params"])
def test_arduplane_loiters_round_the_guided_waypoint_after_the_companion_dies(extnav):
    k = fly_and_kill("ardupilot", None if extnav else _stock("ardupilot"))
    tr = k.track
    wp = guided_wp_from_truth(tr)
    # The shim's own guided waypoint is the one read from the truth log: where GUIDED was
    # entered, at the altitude it had.
    swp = k.notes["guided_wp"]
    assert math.hypot(swp[0] - wp[0], swp[1] - wp[1]) < 0.01 and abs(swp[2] - ALT) < 2.0
    assert k.shim.nav.guided_wp == swp  # no DO_REPOSITION: it never moved
    assert math.hypot(wp[0], wp[1]) < 5.0  # the start point, where the companion engaged
    g = check_guided_loiter(tr, k.t_last, swp, k.shim.nav.radius)
    # The companion's end of the link: GUIDED in every heartbeat; ArduPlane says nothing.
    beats = [m for t, m in k.tap.of("HEARTBEAT") if t > k.t_last]
    assert beats and all(m.custom_mode == 15 for m in beats)
    assert all(m.system_status == M.MAV_STATE_ACTIVE for m in beats)
    positions = [t for t, _ in k.tap.of("GLOBAL_POSITION_INT") if t > k.t_last]
    assert positions, "no GLOBAL_POSITION_INT from the estimate after the kill"
    if extnav:
        assert k.notes["extnav_accepted"] > 100 and k.notes["source_at_kill"] == "extnav"
        assert g.est_err_m < 20.0, g.est_err_m
        case = "ardupilot, external nav, in-process"
    else:
        # VISO_TYPE 0: every ODOMETRY dropped; the estimate is dead reckoning from the
        # airborne start the whole time, and GUIDED's loiter flies on it (§6, §7).
        assert k.notes["extnav_accepted"] == 0 and k.notes["extnav_rejected"] > 100
        assert k.notes["source_at_kill"] == "dead_reckoning"
        assert np.all(np.isfinite(tr["est_x"]))
        case = "ardupilot, stock params (dead reckoning from the start), in-process"
    assert k.shim.est.source(k.shim.t) == "dead_reckoning"
    print(f"\n{g.line(case, k.wall_s)}; estimate error at the kill "
          f"{tr.est_error()[tr['t'] <= k.t_last][-1]:.1f} m")


def test_arduplane_real_companion_process_killed_mid_flight(tmp_path: Path):
    """Two processes over UDP in lockstep; the companion is SIGKILLed once the shim reports
    KILL_S of simulated time. The shim waits its lockstep grace for an acknowledgement that
    never comes, then runs on alone: GUIDED_TIMEOUT, the turn and the loiter follow."""
    w0 = time.monotonic()
    port, fixes = free_udp_ports(2)
    (tmp_path / "leg.toml").write_text(
        f"waypoints = {[list(p) for p in LEG.waypoints]}\nspeed = {SPEED}\n")
    truth, tlog = tmp_path / "fw1.truth.csv", tmp_path / "fw1.shim.tlog"
    duration = KILL_S + AFTER_S
    shim_err = open(tmp_path / "sitl.log", "w")  # noqa: SIM115 - closed below
    comp_err = open(tmp_path / "companion.log", "w")  # noqa: SIM115 - closed below
    shim = subprocess.Popen(
        EXE + ["sitl", "--lockstep", "--airborne", "--mavlink", f"udpin:127.0.0.1:{port}",
               "--seed", str(SEED), "--start", "0,0,0", "--altitude", str(ALT),
               "--speed", str(SPEED), "--duration", str(duration), "--truth-log", str(truth),
               "--tlog", str(tlog), "--fix-feed", f"127.0.0.1:{fixes}", "--progress",
               "--lockstep-grace", "2.0"],
        env=ENV, stdout=subprocess.PIPE, stderr=shim_err, text=True)
    comp = subprocess.Popen(
        EXE + ["companion", "--engage", "--sim-time", "--mavlink", f"udpout:127.0.0.1:{port}",
               "--mission", str(tmp_path / "leg.toml"), "--start", "0,0,0",
               "--fixes", f"127.0.0.1:{fixes}"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=comp_err)
    lines = stdout_lines(shim)
    killed_at = None
    try:
        deadline = time.monotonic() + 120.0  # a hang guard only: the run takes seconds
        while True:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail("the SITL made no progress; see sitl.log / companion.log")
            if line is None:
                break
            if line.startswith("progress") and killed_at is None \
                    and float(line.split()[1]) >= KILL_S:
                assert comp.poll() is None, "the companion ended by itself"
                comp.send_signal(signal.SIGKILL)
                comp.wait(timeout=10)
                killed_at = float(line.split()[1])
        assert shim.wait(timeout=60) == 0, (tmp_path / "sitl.log").read_text()[-2000:]
    finally:
        stop(comp)
        stop(shim)
        shim_err.close()
        comp_err.close()
    assert killed_at is not None and comp.returncode == -signal.SIGKILL
    sitl_log = (tmp_path / "sitl.log").read_text()
    assert "running on without it" in sitl_log  # the lockstep grace, not a hang
    # The last attitude target the autopilot received, from its own telemetry log.
    log = mavutil.mavlink_connection(str(tlog))
    stamps = []
    while (m := log.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
        stamps.append(m._timestamp)
    log.close()
    assert len(stamps) > 400 and stamps[-1] >= KILL_S - 1.0
    t_last = stamps[-1]
    arr = np.genfromtxt(truth, delimiter=",", names=True)
    tr = Track(np.column_stack([arr[c] for c in COLUMNS]))
    assert tr["t"][-1] >= duration - PERIOD
    wp = guided_wp_from_truth(tr)
    # Over UDP the companion takes control once its streams and the mode change went round:
    # within the leg's first second.
    assert math.hypot(wp[0], wp[1]) < SPEED * 1.0
    g = check_guided_loiter(tr, t_last, wp)
    assert g.est_err_m < 20.0, g.est_err_m
    print(f"\n{g.line('ardupilot, external nav, real process SIGKILL', time.monotonic() - w0)}"
          f"; companion killed at t={t_last:.2f} s (last target)")


# -- PX4 -----------------------------------------------------------------------------------
OFFBOARD = px4_mode(6)
POSCTL = px4_mode(3)
AUTO_RTL = px4_mode(4, 5)
AUTO_LOITER = px4_mode(4, 3)
MODE_NAMES = {POSCTL: "POSCTL", AUTO_RTL: "AUTO.RTL", AUTO_LOITER: "AUTO.LOITER"}


@pytest.mark.parametrize(("action", "params", "mode", "word"), [
    # PX4's default 0 (the airframe's parameter file sets Return: deploy/px4/albatross.params).
    ("default", {"COM_OBL_RC_ACT": 0.0}, POSCTL, "Position"),
    ("Return", {"COM_OBL_RC_ACT": 3.0}, AUTO_RTL, "Return"),
    ("Hold", {"COM_OBL_RC_ACT": 5.0}, AUTO_LOITER, "Hold"),
], ids=["default", "return", "hold"])
def test_px4_takes_its_offboard_loss_action_after_the_companion_dies(action, params, mode,
                                                                     word):
    k = fly_and_kill("px4", params)
    tr, t = k.track, k.track["t"]
    beats = k.tap.of("HEARTBEAT")
    before = [m for tb, m in beats if 5.0 < tb <= k.t_last]
    assert before and all(m.custom_mode == OFFBOARD for m in before)
    changed = [(tb, m) for tb, m in beats if tb > k.t_last and m.custom_mode != OFFBOARD]
    assert changed, "still OFFBOARD after the loss"
    t_mode, hb = changed[0]
    # Decided in the step at t_last + 1.04 s (the first > COM_OF_LOSS_T), heard one step on.
    assert 1.0 < t_mode - k.t_last <= 1.0 + 3 * PERIOD + 1e-6, t_mode - k.t_last
    assert hb.custom_mode == mode and hb.system_status == M.MAV_STATE_CRITICAL
    assert all(m.custom_mode == mode for tb, m in beats if tb >= t_mode)
    texts = [(tb, m) for tb, m in k.tap.of("STATUSTEXT")
             if m.text.startswith("Failsafe activated: offboard lost")]
    assert len(texts) == 1 and texts[0][1].text.endswith(word)
    assert texts[0][1].severity == M.MAV_SEVERITY_CRITICAL
    assert abs(texts[0][0] - t_mode) <= PERIOD + 1e-6
    after = t > k.t_last + 1e-6
    assert np.all(tr["mode"][t > t_mode] == mode)
    x, y, z = tr["x"], tr["y"], tr["z"]
    i_loss = int(np.argmax(t >= t_mode))
    err = tr.est_error()
    est_win = after & (t <= k.t_last + ESTIMATE_S)
    est_err = float(err[est_win].max())
    radius = float(personality("px4").params["NAV_LOITER_RAD"].value)
    if word == "Position":
        # Heading hold on the line it had (north) at the altitude it had: it flies on and
        # never turns back for home; the estimate flies the line, the truth is off it by
        # the estimate's error.
        assert k.shim.nav.hold_line is not None
        x0, y0, psi = k.shim.nav.hold_line
        assert abs(math.degrees(math.remainder(psi, math.tau))) < 10.0
        # L1 on the line has no integrator: a steady lateral offset of some metres grows in
        # (up to about 10 m here), so the band is wider than the loiter's.
        flying = after & (t > t_mode + 5.0)
        cross_est = np.abs(tr["est_x"][flying] - x0)
        assert np.all(cross_est < LINE_TRACK_M), cross_est.max()
        assert np.all(np.abs(x[flying] - x0) < LINE_TRACK_M + est_err)
        assert np.all(np.diff(y[after][::25]) > 15.0)  # north, > 15 m/s, all the way
        assert np.all(np.abs(z[after] - z[i_loss]) < ALT_BAND_M)
        assert np.all(tr["armed"][after] == 1)
        figure = (f"Position, heading hold {math.degrees(psi):+.1f}° on x = {x0:.1f} m: "
                  f"{y[-1] - y[i_loss]:.0f} m on north in {t[-1] - t_mode:.0f} s, cross-track "
                  f"(estimate) max {cross_est.max():.1f} m, altitude "
                  f"{z[after].min():.0f}-{z[after].max():.0f} m")
    elif word == "Return":
        home = k.shim.home
        assert home is not None and math.hypot(home[0], home[1]) < 1.0  # the start point
        d = np.hypot(x - home[0], y - home[1])
        near = after & (d < 1.5 * radius)
        assert near.any(), "never came home"
        t_home = float(t[near][0])
        # RTL_RETURN_ALT 60 is below it: it comes home at its altitude (the turn's bank
        # costs some), then loiters down towards RTL_DESCEND_ALT 30 and lands there.
        way_home = after & (t < t_home)
        cruise = way_home & (t > t_mode + 15.0)  # the turn flown
        assert cruise.any() and np.all(np.abs(z[cruise] - ALT) < ALT_BAND_M)
        assert z[t > t_home + 15.0].min() < 40.0
        figure = (f"home (within 1.5 NAV_LOITER_RAD) +{t_home - k.t_last:.1f} s from "
                  f"{d[i_loss]:.0f} m, altitude on the way {z[way_home].min():.0f}-"
                  f"{z[way_home].max():.0f} m, then down to {z[after].min():.0f} m"
                  f"{', landed' if tr['landed'][-1] else ''}")
        # Armed until PX4's land detector disarms it (COM_DISARM_LAND) on the ground.
        assert np.all(tr["armed"][after & (tr["landed"] == 0)] == 1)
    else:
        # Hold loiters round the estimate where the failsafe struck (its row is the first
        # logged in the new mode).
        assert k.shim.nav.center is not None
        centre = k.shim.nav.center
        assert math.hypot(centre[0] - tr["est_x"][i_loss], centre[1] - tr["est_y"][i_loss]) \
            < 0.01
        d = np.hypot(x - centre[0], y - centre[1])
        win = t > t[-1] - LOITER_WINDOW_S
        d_est = np.hypot(tr["est_x"] - centre[0], tr["est_y"] - centre[1])
        err_win = float(err[win].max())
        assert np.all(np.abs(d_est[win] - radius) < L1_TRACK_M), (d_est[win].min(),
                                                                   d_est[win].max())
        assert np.all(np.abs(d[win] - radius) < L1_TRACK_M + err_win)
        assert np.all(tr["armed"][after] == 1)
        alt_err = float(np.abs(z[after] - z[i_loss]).max())
        figure = (f"Hold round where it was lost: radius {d[win].mean():.1f} m (truth "
                  f"{d[win].min():.1f}-{d[win].max():.1f}, estimate {d_est[win].min():.1f}-"
                  f"{d_est[win].max():.1f}, NAV_LOITER_RAD {radius:.0f}), altitude error max "
                  f"{alt_err:.1f} m")
    # The acceptance's estimate figure, at this seed (the other seeds: below).
    assert est_err < 20.0, est_err
    assert k.shim.est.source(k.shim.t) == "dead_reckoning"
    print(f"\ncompanion loss [px4, COM_OBL_RC_ACT {action}, in-process]: {MODE_NAMES[mode]} "
          f"+{t_mode - k.t_last:.2f} s after the last target; {figure}; estimate error max "
          f"{est_err:.1f} m over {ESTIMATE_S:.0f} s; wall {k.wall_s:.1f} s")


# PX4 Position (the default action) flies straight on, where the estimate's error grows
# least (seeds 0-19: see the module doc); it is asserted at SEED only, to keep this file
# within a minute.
@pytest.mark.parametrize(("name", "params"), [
    ("ardupilot", {}), ("px4", {"COM_OBL_RC_ACT": 3.0}), ("px4", {"COM_OBL_RC_ACT": 5.0}),
], ids=["ardupilot", "px4-return", "px4-hold"])
def test_the_estimate_stays_within_20_m_for_a_minute_at_every_seed(name, params):
    """The acceptance's estimate figure at ESTIMATE_SEEDS, not one seed: each seed draws its
    own pitot scale and compass bias (and walk). Only the minute after the kill is flown."""
    w0 = time.perf_counter()
    worst = {}
    for seed in ESTIMATE_SEEDS:
        if seed == SEED:
            continue  # flown, and its estimate asserted, by the tests above
        k = fly_and_kill(name, params, after_s=ESTIMATE_S + PERIOD, seed=seed)
        assert k.notes["source_at_kill"] == "extnav"
        t = k.track["t"]
        win = (t > k.t_last + 1e-6) & (t <= k.t_last + ESTIMATE_S)
        worst[seed] = float(k.track.est_error()[win].max())
        assert k.shim.est.source(k.shim.t) == "dead_reckoning"
    assert all(v < 20.0 for v in worst.values()), worst
    print(f"\ncompanion loss [{name} {params or 'default'}]: estimate error max over "
          f"{ESTIMATE_S:.0f} s by seed " + ", ".join(f"{s}: {v:.1f}" for s, v in worst.items())
          + f" m; wall {time.perf_counter() - w0:.1f} s")


def test_px4_stock_params_dead_reckon_from_the_airborne_start_and_still_return():
    """EKF2_EV_CTRL 0 (stock): no external vision fused; Return (COM_OBL_RC_ACT 3) flies on
    dead reckoning."""
    k = fly_and_kill("px4", {**_stock("px4"), "COM_OBL_RC_ACT": 3.0}, after_s=60.0)
    assert k.notes["extnav_accepted"] == 0 and k.notes["extnav_rejected"] > 100
    assert k.notes["source_at_kill"] == "dead_reckoning"
    changed = [(tb, m) for tb, m in k.tap.of("HEARTBEAT")
               if tb > k.t_last and m.custom_mode != OFFBOARD]
    assert changed and changed[0][1].custom_mode == AUTO_RTL
    assert 1.0 < changed[0][0] - k.t_last <= 1.0 + 3 * PERIOD + 1e-6
    tr, t = k.track, k.track["t"]
    assert np.all(np.isfinite(tr["est_x"]))
    home = k.shim.home
    assert home is not None
    # It flies home on its estimate: the estimate arrives over home; the truth is off by the
    # estimate's error.
    d_est = np.hypot(tr["est_x"] - home[0], tr["est_y"] - home[1])
    assert d_est[t > k.t_last].min() < 1.5 * 80.0
    err = tr.est_error()
    print(f"\ncompanion loss [px4, stock params (dead reckoning from the start), in-process]: "
          f"AUTO.RTL +{changed[0][0] - k.t_last:.2f} s; estimate error {err[t <= k.t_last][-1]:.1f}"
          f" m at the kill, max {err[t > k.t_last].max():.1f} m over 60 s; wall {k.wall_s:.1f} s")


# -- stock parameters on the runway: no position at all ------------------------------------
@pytest.mark.parametrize("name", ["ardupilot", "px4"])
def test_stock_params_on_the_runway_give_the_autopilot_no_position(name):
    """The companion sends external navigation every step (flight.py), but the stock tables
    ignore it (§6 VISO_TYPE 0 / EK3_SRC1_POSXY 3; §11 EKF2_EV_CTRL 0): the autopilot never has
    a position -- nothing to report, no home, no take-off. ArduPlane enters TAKEOFF (§6: no
    position check on entry) and holds its throttle at 0 even when armed past the checks
    (§6, mode_takeoff.cpp); PX4 refuses Takeoff (Commander's mode requirements). That arming
    itself is refused without a position is the shim's rule, worded as the autopilots word
    their checks (§3, §11); the fact sheet has no source for that check itself."""
    w0 = time.perf_counter()
    shim = AutopilotShim(ShimConfig(personality=name, start="ground", seed=SEED))
    fleet = InProcessFleet()
    member = fleet.add(shim)
    link = AutopilotLink(member.companion_ep, fleet.clock, target_system=1)
    comp = FixedWingCompanion(VEHICLE, link, None, (0.0, 0.0, 0.0))
    tap = Tap(comp, shim)
    member.companion = tap
    rows: list[tuple] = []
    fleet.run(5.0, on_step=lambda t: rows.append(shim.truth_row()))
    assert link.profile is not None and link.in_air is False
    assert link.takeoff()
    assert link.arm()
    fleet.run(10.0, on_step=lambda t: rows.append(shim.truth_row()))
    results = {cmd: res for _, cmd, res in link.commands.log}
    texts = [m.text for _, m in tap.of("STATUSTEXT")]
    if name == "ardupilot":
        # Mode::enter has no position check: TAKEOFF is entered; arming fails its checks.
        assert results[M.MAV_CMD_DO_SET_MODE] == M.MAV_RESULT_ACCEPTED
        assert shim.mode_name == "TAKEOFF"
        assert results[M.MAV_CMD_COMPONENT_ARM_DISARM] == M.MAV_RESULT_FAILED
        assert "PreArm: Need Position Estimate" in texts
        # Armed past the checks (param2 2989), TAKEOFF still holds the throttle at 0:
        # mode_takeoff.cpp needs a position and home.
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 2989.0)
        fleet.run(20.0, on_step=lambda t: rows.append(shim.truth_row()))
        assert shim.armed and "Takeoff: waiting for position" in [
            m.text for _, m in tap.of("STATUSTEXT")]
        tr_now = shim.truth()
        assert shim.fw is not None and shim.fw.ground_state == "parked"
        assert tr_now.z == 0.0 and tr_now.throttle == 0.0
    else:
        assert results[M.MAV_CMD_NAV_TAKEOFF] == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert "Switching to Takeoff is currently not available" in texts
        assert results[M.MAV_CMD_COMPONENT_ARM_DISARM] == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert "Arming denied: no valid position estimate" in texts
        assert not shim.armed and shim.mode_name == "AUTO.LOITER"
    tr = Track(np.array([[float(v) for v in r] for r in rows]))
    assert np.all(np.isnan(tr["est_x"])) and np.all(tr["z"] == 0.0)
    assert not shim.est.has_position and shim.est.source(shim.t) == "none"
    assert shim.est.accepted == 0 and shim.est.rejected > 50
    assert not tap.of("GLOBAL_POSITION_INT") and not tap.of("HOME_POSITION")
    assert link.home is None and shim.home is None
    takeoff = "held at throttle 0" if name == "ardupilot" else "refused"
    print(f"\ncompanion loss [{name}, stock params, runway]: no position for {shim.t:.0f} s "
          f"({shim.est.rejected} external-nav messages ignored), no GLOBAL_POSITION_INT, no "
          f"home, arm refused, take-off {takeoff}; wall {time.perf_counter() - w0:.1f} s")
