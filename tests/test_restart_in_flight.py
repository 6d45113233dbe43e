"""A companion restarted in flight starts from the autopilot's estimate, not from ``--start``.

``fleet up`` (and systemd on a vehicle) restarts a crashed companion while its fixed-wing
flies; its command line still says ``--start`` = the runway. Started there, its external
navigation dragged the autopilot's estimate km off within a second (the GNSS-denied EKF
holds what it is told). Here, in a lockstep in-process SITL: a companion flies a
rectangle engaged, on mesh-like fixes; it stops (nothing for RESTART_GAP_S, as a crash
and the supervisor's delay); a NEW companion object with its own link, as the restarted
process builds it (``in_flight_start="autopilot"``, ``start`` = (0, 0, 0), 1.5 km from the
vehicle), starts on the same shim, with no fixes for FIXES_BACK_S (the mesh agent's gate
holds a restarted companion's first fixes back), then engages and flies its plan again.

The ``given`` case is the hazard itself (the companion before the fix): asserted, so the
figure is measured in the same run.
"""

from __future__ import annotations

import math
import time

import msgspec
import numpy as np
import pytest
from test_telemetry_loop import RecordingLink, attitude, highres, wire

from companion.estimator import HorizontalKF, PositionFix
from companion.extnav import autopilot_position, geodetic_to_enu
from companion.flight import (
    AUTOPILOT_POSITION_WAIT_S,
    AUTOPILOT_START_SIGMA_M,
    FixedWingCompanion,
    Mission,
)
from companion.link import DEFAULT_ORIGIN, AutopilotLink
from companion.mavio import mavlink2 as M
from companion.vehicle import load_vehicle_config
from sitl.autopilot.geodesy import LocalFrame
from sitl.autopilot.personality import airframe_params
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import MISSION_TELEMETRY, AutopilotShim, ShimConfig, TruthLog
from sitl.missions.single_aircraft import build_flight
from sitl.world.truth_fixes import NoisyTruthFixes

SEED = 3
VEHICLE = load_vehicle_config()
ALT, SPEED = 100.0, 25.0
#: A long rectangle, first leg due north: at the restart the vehicle is ~1.5 km from (0, 0).
CORNERS = [(0.0, 100.0), (0.0, 2600.0), (400.0, 2600.0), (400.0, 100.0)]
MISSION = Mission.from_points([(x, y, ALT) for x, y in CORNERS], closed=True, laps=3,
                              speed=SPEED)
KILL_S = 60.0
RESTART_GAP_S = 5.0
#: The new companion's fixes come back this long after it starts.
FIXES_BACK_S = 20.0
#: Flown after the restart (the northern leg's end, the short leg, the long leg back).
AFTER_S = 150.0
#: The autopilot's estimate may move this far from the truth [m] while the new companion
#: starts (its dead reckoning over the gap is a few metres).
DRAG_LIMIT_M = 50.0
#: ... and at most this much more than it does with no companion at all [m].
DRAG_ADDED_M = 20.0
COLUMNS = TruthLog.COLUMNS


def _xte_on_legs(x: np.ndarray, y: np.ndarray, margin: float) -> np.ndarray:
    """Distance to the rectangle's nearest edge, for samples on a straight (further than
    ``margin`` from every corner along the edge they are nearest)."""
    out = []
    for px, py in zip(x, y, strict=True):
        best = math.inf
        for (ax, ay), (bx, by) in zip(CORNERS, CORNERS[1:] + CORNERS[:1], strict=True):
            L = math.hypot(bx - ax, by - ay)
            ux, uy = (bx - ax) / L, (by - ay) / L
            s = (px - ax) * ux + (py - ay) * uy
            if margin < s < L - margin:
                best = min(best, abs(-(px - ax) * uy + (py - ay) * ux))
        out.append(best)
    a = np.asarray(out)
    return a[np.isfinite(a)]


def fly_restart(name: str, in_flight_start: str | None) -> dict[str, float]:
    """The flight, the stop and the restart (``in_flight_start`` None: no new companion,
    the autopilot dead-reckons alone: the reference for the drag)."""
    w0 = time.perf_counter()
    cfg = ShimConfig(personality=name, telemetry=MISSION_TELEMETRY)  # type: ignore[arg-type]
    setup = build_flight(MISSION, VEHICLE, SEED, start=(0.0, 0.0, 0.0), shim_config=cfg)
    shim, member, fleet = setup.shim, setup.member, setup.fleet
    rows: list[tuple] = []
    fleet.run(KILL_S, on_step=lambda t: rows.append(shim.truth_row()))
    first = np.array([[float(v) for v in r] for r in rows])
    member.companion = None  # crashed: nothing heard, nothing sent
    fleet.run(KILL_S + RESTART_GAP_S, on_step=lambda t: rows.append(shim.truth_row()))
    t0 = shim.t
    tr0 = shim.truth()
    est0 = (shim.est.x, shim.est.y)
    assert math.hypot(tr0.x, tr0.y) > 1000.0  # far from the runway the new one is told
    if in_flight_start is None:
        fleet.run(t0 + FIXES_BACK_S, on_step=lambda t: rows.append(shim.truth_row()))
        tr = np.array([[float(v) for v in r] for r in rows])
        err = np.hypot(tr[:, 1] - tr[:, COLUMNS.index("est_x")],
                       tr[:, 2] - tr[:, COLUMNS.index("est_y")])
        return {"drag_max": float(err[tr[:, 0] > t0].max())}
    link = AutopilotLink(member.companion_ep, fleet.clock, target_system=cfg.system_id,
                         loss_timeout_s=VEHICLE.link.loss_timeout_s,
                         autopilot=VEHICLE.link.autopilot)
    fixes = NoisyTruthFixes(shim.truth, 2.0, 1.0, np.random.default_rng(SEED + 7),
                            outage=lambda t: t < t0 + FIXES_BACK_S)
    events: list[str] = []
    comp = FixedWingCompanion(VEHICLE, link, MISSION, (0.0, 0.0, 0.0), fixes,
                              in_flight_start=in_flight_start,  # type: ignore[arg-type]
                              on_event=events.append)
    member.companion = comp
    link.engage()
    start: dict[str, float] = {}

    def record(t: float) -> None:
        rows.append(shim.truth_row())
        if "d_start" not in start and comp.nav_source is not None and comp.steps > 0 \
                and comp.history:
            x, y = comp.kf.position
            start["d_start"] = math.hypot(x - shim.est.x, y - shim.est.y)
            start["t_start"] = t - t0

    fleet.run(t0 + AFTER_S, on_step=record)
    tr = np.array([[float(v) for v in r] for r in rows])
    c = {k: COLUMNS.index(k) for k in ("t", "x", "y", "est_x", "est_y")}
    t = tr[:, c["t"]]
    err = np.hypot(tr[:, c["x"]] - tr[:, c["est_x"]], tr[:, c["y"]] - tr[:, c["est_y"]])
    win = (t > t0) & (t <= t0 + FIXES_BACK_S)
    margin = 3.0 * VEHICLE.turn_radius(SPEED)
    before = first[first[:, 0] > 20.0]
    after = tr[t > t0 + FIXES_BACK_S + 20.0]
    xte_before = _xte_on_legs(before[:, 1], before[:, 2], margin)
    xte_after = _xte_on_legs(after[:, c["x"]], after[:, c["y"]], margin)
    return {
        "err_at_restart": float(err[t <= t0][-1]),
        "est0_x": est0[0], "est0_y": est0[1],
        "drag_max": float(err[win].max()),
        "d_start": start.get("d_start", math.nan),
        "t_start": start.get("t_start", math.nan),
        "xte_before_max": float(xte_before.max()), "xte_after_max": float(xte_after.max()),
        "xte_after_rms": float(np.sqrt(np.mean(xte_after**2))),
        "n_after": float(len(xte_after)),
        "err_end": float(err[-1]),
        "nav_autopilot": float(comp.nav_source == "autopilot"),
        "engaged": float(link.may_send),
        "wall_s": time.perf_counter() - w0,
        "events": events,  # type: ignore[dict-item]
    }


@pytest.mark.sitl
@pytest.mark.parametrize("name", ["ardupilot", "px4"])
def test_a_companion_restarted_in_flight_starts_from_the_autopilots_estimate(name):
    """ArduPlane re-engages and flies its plan; PX4 has taken its offboard-loss action
    (RTL), and its HEARTBEAT says CRITICAL while in it, so the link does not engage: the
    companion tells it its own estimate back (no drag) and flies nothing."""
    r = fly_restart(name, "autopilot")
    alone = fly_restart(name, None)["drag_max"]
    print(f"\nrestart in flight [{name}, from the autopilot]: autopilot estimate error "
          f"{r['err_at_restart']:.1f} m at the restart, max {r['drag_max']:.1f} m over the "
          f"{FIXES_BACK_S:.0f} s without fixes (dead reckoning alone: {alone:.1f} m); "
          f"engaged {bool(r['engaged'])}; new estimate {r['d_start']:.1f} m from the "
          f"autopilot's, {r['t_start']:.2f} s after the start; cross-track max "
          f"{r['xte_before_max']:.1f} m before, {r['xte_after_max']:.1f} m after (RMS "
          f"{r['xte_after_rms']:.1f}); wall {r['wall_s']:.1f} s; {r['events']}")
    assert r["nav_autopilot"] == 1.0
    assert any("started from the autopilot's" in e for e in r["events"])
    # What the companion adds to the autopilot's own dead-reckoning error.
    assert r["drag_max"] < alone + DRAG_ADDED_M, (r, alone)
    assert r["d_start"] < 30.0 and r["t_start"] < 3.0, r
    if name == "ardupilot":
        assert r["engaged"] and r["drag_max"] < DRAG_LIMIT_M, r
        assert r["n_after"] > 500, r
        assert r["xte_after_max"] < max(2.0 * r["xte_before_max"], 10.0), r
        assert r["err_end"] < 20.0, r


@pytest.mark.sitl
def test_the_hazard_a_restart_at_its_given_start_drags_the_autopilot_off():
    """The companion before the fix (``given``: its start is the runway, 1.5 km off)."""
    r = fly_restart("ardupilot", "given")
    print(f"\nrestart in flight [ardupilot, at --start (0, 0), the hazard]: autopilot "
          f"estimate error {r['err_at_restart']:.1f} m at the restart, max "
          f"{r['drag_max']:.1f} m over the {FIXES_BACK_S:.0f} s without fixes; wall "
          f"{r['wall_s']:.1f} s")
    assert r["drag_max"] > 500.0, r


@pytest.mark.sitl
@pytest.mark.parametrize("name", ["ardupilot", "px4"])
def test_on_the_ground_the_estimate_starts_at_start_as_before(name):
    """Parked and disarmed: the estimate starts at rest at ``start`` and goes out as external
    navigation at once (the autopilot arms on it); the autopilot's own position plays no
    part."""
    base = ShimConfig(personality=name, start="ground", seed=SEED)  # type: ignore[arg-type]
    cfg = msgspec.structs.replace(base, params={**airframe_params(name), **base.params})
    shim = AutopilotShim(cfg)
    fleet = InProcessFleet()
    member = fleet.add(shim)
    link = AutopilotLink(member.companion_ep, fleet.clock, target_system=1)
    comp = FixedWingCompanion(VEHICLE, link, None, (10.0, 20.0, 0.0),
                              in_flight_start="autopilot")
    member.companion = comp
    fleet.run(5.0)
    assert link.in_air is False and comp.nav_source == "start"
    x, y = comp.kf.position
    assert math.hypot(x - 10.0, y - 20.0) < 0.5
    assert shim.est.has_position and math.hypot(shim.est.x - 10.0, shim.est.y - 20.0) < 1.0


# -- the pieces, without a simulator ---------------------------------------------------------
def _gpi(ms: int, e: float, n: float, ve: float = 0.0, vn: float = 25.0) -> object:
    lat, lon = LocalFrame(DEFAULT_ORIGIN[0], DEFAULT_ORIGIN[1]).to_geodetic_deg(e, n)
    return wire(M.MAVLink_global_position_int_message(
        ms, int(round(lat * 1e7)), int(round(lon * 1e7)), 100_000, 100_000,
        int(vn * 100), int(ve * 100), 0, 0))


def test_the_autopilots_position_in_the_companions_frame():
    """GLOBAL_POSITION_INT on the origin's tangent plane (the shim's frame: a decimetre from
    its 1e-7° quantisation at 3 km), LOCAL_POSITION_NED as it is; nothing out of range."""
    ap = autopilot_position(_gpi(5000, 1200.0, -3000.0, 3.0, 24.0), DEFAULT_ORIGIN)
    assert ap is not None and ap.source == "GLOBAL_POSITION_INT" and ap.t == 5.0
    assert math.hypot(ap.x - 1200.0, ap.y + 3000.0) < 0.1
    assert (ap.vx, ap.vy) == pytest.approx((3.0, 24.0))
    e, n = geodetic_to_enu(*LocalFrame(24.0, 54.0).to_geodetic_deg(-500.0, 800.0),
                           (24.0, 54.0, 0.0))
    assert math.hypot(e + 500.0, n - 800.0) < 1e-6
    lp = wire(M.MAVLink_local_position_ned_message(7000, 40.0, -10.0, -100.0, 20.0, 1.0, 0.0))
    ap = autopilot_position(lp, DEFAULT_ORIGIN)
    assert ap is not None and (ap.x, ap.y, ap.vx, ap.vy) == pytest.approx((-10.0, 40.0, 1.0,
                                                                           20.0))
    bad = wire(M.MAVLink_local_position_ned_message(7000, math.nan, 0, 0, 0, 0, 0))
    assert autopilot_position(bad, DEFAULT_ORIGIN) is None
    far = wire(M.MAVLink_local_position_ned_message(7000, 5e6, 0, 0, 0, 0, 0))
    assert autopilot_position(far, DEFAULT_ORIGIN) is None
    assert autopilot_position(attitude(1000), DEFAULT_ORIGIN) is None


def test_a_filter_restarted_takes_the_new_state_and_forgets_its_last_fix():
    kf = HorizontalKF(0.0, 0.0)
    kf.update_fix(PositionFix(1.0, 1.0, 1.0, ((4.0, 0.0), (0.0, 4.0))), None)
    kf.restart(100.0, 200.0, 3.0, 24.0, 30.0, 3.0)
    assert kf.position == (100.0, 200.0) and kf.velocity == (3.0, 24.0)
    assert np.allclose(kf.position_cov, np.diag([900.0, 900.0]))
    assert kf._last_fix is None


class _Fixes:
    def __init__(self) -> None:
        self.next: PositionFix | None = None

    def poll(self, t: float) -> PositionFix | None:
        fix, self.next = self.next, None
        return fix


def _in_flight(vehicle_link: RecordingLink, fixes: _Fixes | None = None):
    vehicle_link.origin = DEFAULT_ORIGIN  # type: ignore[attr-defined]
    events: list[str] = []
    c = FixedWingCompanion(VEHICLE, vehicle_link, MISSION, (0.0, 0.0, 0.0), fixes,
                           in_flight_start="autopilot", on_event=events.append)
    return c, events


def test_in_flight_the_estimate_starts_from_the_autopilots_and_extnav_waits_for_it():
    link = RecordingLink()
    c, events = _in_flight(link)
    for k in range(50):  # 2 s: the autopilot's position comes at 1 s
        msgs = [attitude(40 * k), highres(40_000 * k)]
        if k == 25:
            msgs.append(_gpi(1000, 300.0, 1500.0))
        c.process(msgs)
    assert c.nav_source == "autopilot" and len(link.acks) == 50
    n_wait = 25
    assert len(link.extnav) == 50 - n_wait and len(link.targets) == 50 - n_wait
    x0, y0 = link.extnav[0][1][:2]
    assert math.hypot(x0 - 300.0, y0 - 1500.0) < 2.0  # its own estimate back, not (0, 0)
    assert c.pos_std == pytest.approx(AUTOPILOT_START_SIGMA_M, rel=0.05)
    assert len(events) == 1 and "started from the autopilot's" in events[0]


def test_an_autopilot_without_a_position_leaves_extnav_off_until_a_mesh_fix():
    """One line once the autopilot has reported no position for AUTOPILOT_POSITION_WAIT_S;
    a mesh fix then starts the estimate (a reset, at the airspeed along the heading)."""
    link = RecordingLink()
    fixes = _Fixes()
    c, events = _in_flight(link, fixes)
    n = int((AUTOPILOT_POSITION_WAIT_S + 2.0) / 0.04)
    for k in range(n):
        c.process([attitude(40 * k), highres(40_000 * k)])
    assert c.nav_source is None and not link.extnav and not link.targets
    assert len(link.acks) == n
    assert len(events) == 1 and "reported no position" in events[0]
    fixes.next = PositionFix(n * 0.04, 800.0, -400.0, ((9.0, 0.0), (0.0, 9.0)))
    c.process([attitude(40 * n), highres(40_000 * n)])
    assert c.nav_source == "fix" and len(link.extnav) == 1
    assert math.hypot(link.extnav[0][1][0] - 800.0, link.extnav[0][1][1] + 400.0) < 3.0
    assert "mesh fix" in events[-1]


def test_a_telemetry_gap_in_flight_starts_the_estimate_again_from_the_autopilots():
    link = RecordingLink()
    c, events = _in_flight(link)
    c.process([attitude(0), highres(0), _gpi(0, 0.0, 1000.0)])
    for k in range(1, 25):
        c.process([attitude(40 * k), highres(40_000 * k)])
    assert c.nav_source == "autopilot"
    sent = len(link.extnav)
    c.process([attitude(6000), highres(6_000_000)])  # 5 s later: nothing fresh to start on
    assert c.nav_source is None and len(link.extnav) == sent
    c.process([attitude(6040), highres(6_040_000), _gpi(6040, 100.0, 1120.0)])
    assert c.nav_source == "autopilot" and len(link.extnav) == sent + 1
    assert math.hypot(link.extnav[-1][1][0] - 100.0, link.extnav[-1][1][1] - 1120.0) < 2.0
    assert any("telemetry gap" in e for e in events)


def test_on_the_ground_or_given_the_start_is_as_before():
    link = RecordingLink()
    link.in_air, link.armed = False, False
    c, _ = _in_flight(link)
    c.process([attitude(0, pitch=0.0), highres(0, alt=0.0), _gpi(0, 500.0, 500.0)])
    assert c.nav_source == "start" and len(link.extnav) == 1
    assert math.hypot(*link.extnav[0][1][:2]) < 0.01
    given = FixedWingCompanion(VEHICLE, RecordingLink(), MISSION, (0.0, 0.0, 0.0))
    given.process([attitude(0), highres(0), _gpi(0, 500.0, 500.0)])
    assert given.nav_source == "start" and given.autopilot_position is None


def test_the_companion_process_starts_in_flight_from_the_autopilot_and_engages_only_then(capsys):
    """An ENGAGE told before the estimate has started waits for it (refused, the station
    would not engage the vehicle again)."""
    from test_companion_process import _silent_udp

    from companion.phases import Order
    from companion.process import CompanionOptions, CompanionProcess

    proc = CompanionProcess(CompanionOptions(vehicle="fw1", mavlink=_silent_udp(),
                                             await_plan=True, sim_time=True, duration=1.0))
    proc.build()
    try:
        c = proc.companion
        assert isinstance(c, FixedWingCompanion) and c.in_flight_start == "autopilot"
        c.nav_source = None  # (a start in flight until the autopilot's position has come)
        assert proc.link is not None
        engaged: list[bool] = []
        proc.link.engage = lambda: engaged.append(True) or True  # type: ignore[method-assign]
        assert not proc.carry_out(Order.ENGAGE) and not engaged
        proc.step()
        assert not engaged
        c.nav_source = "autopilot"
        proc.step()
        assert engaged == [True]
    finally:
        proc.shutdown()
    out = capsys.readouterr().out
    assert "ENGAGE deferred: no position estimate yet" in out
    assert "carrying out the deferred ENGAGE" in out and "released control" not in out


@pytest.mark.sitl
def test_a_real_companion_process_killed_and_started_again_in_flight(tmp_path):
    """Two processes over UDP in lockstep, ArduPlane: the companion flies a leg north on
    truth fixes, is SIGKILLed 1.4 km out and started again at once with the same
    ``--start 0,0,0`` (what ``fleet up`` and systemd do), without fixes: the autopilot's
    estimate is not dragged to the runway (judged over FIXES_BACK_S, as in-process)."""
    import queue
    import signal
    import subprocess

    from sitl_procs import ENV, EXE, free_udp_ports, stdout_lines, stop

    port, fixes = free_udp_ports(2)
    (tmp_path / "leg.toml").write_text("waypoints = [[0.0, 0.0, 100.0], [0.0, 5000.0, 100.0]]"
                                       f"\nspeed = {SPEED}\n")
    truth = tmp_path / "fw1.truth.csv"
    kill_s, duration = 56.0, 130.0
    logs = [open(tmp_path / n, "w") for n in ("sitl.log", "c1.log", "c2.log")]  # noqa: SIM115
    shim = subprocess.Popen(
        EXE + ["sitl", "--lockstep", "--airborne", "--mavlink", f"udpin:127.0.0.1:{port}",
               "--seed", str(SEED), "--start", "0,0,0", "--altitude", str(ALT),
               "--speed", str(SPEED), "--duration", str(duration), "--truth-log", str(truth),
               "--fix-feed", f"127.0.0.1:{fixes}", "--progress", "--lockstep-grace", "15.0"],
        env=ENV, stdout=subprocess.PIPE, stderr=logs[0], text=True)
    args = ["companion", "--engage", "--sim-time", "--mavlink", f"udpout:127.0.0.1:{port}",
            "--mission", str(tmp_path / "leg.toml"), "--start", "0,0,0"]
    comp = subprocess.Popen(EXE + args + ["--fixes", f"127.0.0.1:{fixes}"], env=ENV,
                            stdout=logs[1], stderr=subprocess.STDOUT)
    comp2 = None
    lines = stdout_lines(shim)
    killed_at = None
    try:
        deadline = time.monotonic() + 180.0  # a hang guard only
        while True:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail("the SITL made no progress; see sitl.log / c1.log / c2.log")
            if line is None:
                break
            if line.startswith("progress") and killed_at is None \
                    and float(line.split()[1]) >= kill_s:
                comp.send_signal(signal.SIGKILL)
                comp.wait(timeout=10)
                killed_at = float(line.split()[1])
                comp2 = subprocess.Popen(EXE + args, env=ENV, stdout=logs[2],
                                         stderr=subprocess.STDOUT)
        assert shim.wait(timeout=60) == 0
    finally:
        for p in (comp, comp2, shim):
            if p is not None:
                stop(p)
        for f in logs:
            f.close()
    assert killed_at is not None
    out2 = (tmp_path / "c2.log").read_text()
    assert "estimate started from the autopilot's (GLOBAL_POSITION_INT)" in out2, out2[-3000:]
    arr = np.genfromtxt(truth, delimiter=",", names=True)
    t = arr["t"]
    err = np.hypot(arr["x"] - arr["est_x"], arr["y"] - arr["est_y"])
    after = t > killed_at
    win = after & (t <= killed_at + FIXES_BACK_S)
    assert math.hypot(arr["x"][after][0], arr["y"][after][0]) > 1000.0
    # Past the window the estimate is the companion's IMU dead reckoning alone, told to the
    # autopilot (no fixes at all here): it drifts as that does, reported.
    print(f"\nrestart in flight [ardupilot, real processes]: killed at t={killed_at:.1f} s, "
          f"autopilot estimate error {err[~after][-1]:.1f} m then, max {err[win].max():.1f} m "
          f"over the next {FIXES_BACK_S:.0f} s, {err[after].max():.1f} m by t={t[-1]:.0f} s "
          f"(no fixes); {[ln for ln in out2.splitlines() if 'in flight' in ln]}")
    assert err[win].max() < DRAG_LIMIT_M


def test_waiting_long_the_uncertainty_stays_one_a_state_can_carry():
    """No position from the autopilot and no fix for 10 min: the filter does not predict
    while it waits, so its sigma stays UNKNOWN_POSITION_SIGMA_M (a State's ``pos_std`` is at
    most 1e5 m)."""
    from companion.flight import UNKNOWN_POSITION_SIGMA_M

    link = RecordingLink()
    c, events = _in_flight(link)
    for k in range(0, 15_000, 5):  # every fifth step of 10 min
        c.process([attitude(40 * k), highres(40_000 * k)])
    assert c.nav_source is None and not link.extnav
    assert c.pos_std == pytest.approx(UNKNOWN_POSITION_SIGMA_M, rel=1e-3)
    assert sum("reported no position" in e for e in events) == 1
