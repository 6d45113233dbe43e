"""Failsafes of the companion process against the SITL shim, in-process and seeded.

The companion process (:class:`companion.process.CompanionProcess`, the very object
``albatross companion`` runs) flies an airborne shim of each personality over an in-memory
MAVLink pipe, on one simulated clock, with a ground station of the test's on a memory bus:

* **Autopilot loss.** Everything the shim sends (and everything sent to it) is dropped for
  a few seconds. The companion lets go (``Command RELEASED`` LINK_LOST) and says so in a
  ``State`` of mode FAILSAFE, measured from the autopilot's last message (budget 2 s: the
  link's ``loss_timeout_s`` of 1.5 s plus one pass of the loop). When the link comes back it
  sends no setpoint -- ArduPlane is still in GUIDED after its GUIDED timeout, PX4 in its
  offboard-loss action's mode -- until the station orders ENGAGE again.
* **Ground-station loss.** The station sends its heartbeat and a plan, then falls silent;
  after ``failsafe.gcs_loss_s`` the fixed-wing takes the configured action: ``finish`` flies
  the plan to its end and then loiters over the base, ``return`` goes there at once,
  ``continue`` loiters over the plan's end as ever. Positions are the shim's truth.

The autopilot loss is also measured in real time: a ``--realtime`` shim process frozen with
SIGSTOP under the companion process over UDP. Companion loss (the companion stops, the
autopilot's own failsafe flies) is tests/test_companion_loss.py. Each case prints one
``failsafe [...]`` line (``pytest -s``).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from sitl_procs import ENV, EXE, free_udp_ports, stop

from albatross.clock import SimClock
from albatross.scenario import default_scenario
from companion import process as process_mod
from companion import wire
from companion.bus import open_bus, send, subscribe_messages
from companion.gcs_watch import FailsafeConfig, GcsWatch
from companion.link import ControlState, ReleaseCause
from companion.mavio import MavEndpoint, memory_pipe
from companion.phases import FlightPhases, Phase, Telemetry
from companion.process import CompanionOptions, CompanionProcess
from companion.vehicle import DEFAULT_VEHICLE_CONFIG, load_vehicle_config
from sitl.autopilot.fixedwing import FixedWingInit
from sitl.autopilot.personality import airframe_params, px4_mode
from sitl.autopilot.shim import AutopilotShim, ShimConfig
from sitl.world.truth_fixes import NoisyTruthFixes

SEED = 3
NODE = 101  #: fw1's mesh id
ALT = 100.0
SPEED = 25.0
#: the issue's budget: autopilot silent -> the mesh hears it [s]
REPORT_BUDGET_S = 2.0
ARDUPLANE_GUIDED = 15
#: MAV_LANDED_STATE_IN_AIR
M_IN_AIR = 2


class Rig:
    """A shim, the companion process over a memory pipe, and a station on a memory bus,
    stepped together on one simulated clock (the shim's)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, name: str, personality: str = "ardupilot",
                 vehicle_config: Path = DEFAULT_VEHICLE_CONFIG, await_plan: bool = False) -> None:
        self.clock = SimClock()
        vehicle = load_vehicle_config(vehicle_config)
        curve = vehicle.speed_curve()
        base = ShimConfig(personality=personality)  # type: ignore[arg-type]
        init = FixedWingInit(x=0.0, y=0.0, altitude_m=ALT, heading_deg=0.0, speed_mps=SPEED,
                             throttle=curve.command_for(SPEED))
        cfg = msgspec.structs.replace(
            base, seed=SEED, fixedwing=msgspec.structs.replace(base.fixedwing, init=init),
            loiter_throttle=curve.command_for(SPEED), start="airborne",
            params={**airframe_params(personality), **base.params})
        self.shim = AutopilotShim(cfg)
        a, b = memory_pipe()
        self.shim_ep = MavEndpoint(a, cfg.system_id, 1, name="shim")
        monkeypatch.setattr(process_mod, "open_transport", lambda conn, baud=None: b)
        bus = f"memory://test-failsafes-{name}"
        self.station = open_bus(bus, 0)
        self.heard: list[wire.Message] = []
        subscribe_messages(self.station, self.heard.append)
        opts = CompanionOptions(vehicle="fw1", bus=bus, mavlink="udpout:127.0.0.1:9",
                                vehicle_config=vehicle_config, engage=True,
                                await_plan=await_plan)
        self.proc = CompanionProcess(opts, clock=self.clock)
        self.proc.build()
        comp = self.proc.companion
        assert comp is not None
        # Position fixes from the truth (the mesh's localization needs the relays and
        # anchors this test does not fly), so the companion's estimate stays honest.
        comp.fix_source = NoisyTruthFixes(self.shim.truth, 2.0, 1.0,
                                          np.random.default_rng(SEED + 1000))
        self.autopilot_silent = False
        self.t_last_ap = 0.0  #: the time of the autopilot's last message to get through
        self.track: list[tuple[float, float, float]] = []  #: (t, x, y) truth
        self._seq = 0
        self.t_station_last = -math.inf  #: the time of the station's last message

    # -- stepping
    def step(self) -> None:
        shim = self.shim
        for msg in shim.outgoing(self.shim_ep.rx_errors):
            if not self.autopilot_silent:
                self.shim_ep.send(msg)
                self.t_last_ap = self.clock.now()
        self.proc.step()
        for msg in self.shim_ep.poll():
            if self.autopilot_silent:
                continue  # the link is down both ways
            for reply in shim.handle(msg):
                self.shim_ep.send(reply)
        shim.advance()
        self.clock.set(shim.t)
        self.station.poll()
        tr = shim.truth()
        self.track.append((shim.t, float(tr.x), float(tr.y)))

    def run(self, seconds: float, each_s: float | None = None, every=None) -> None:
        end = self.clock.now() + seconds
        next_each = self.clock.now()
        while self.clock.now() < end - 1e-9:
            if every is not None and each_s is not None and self.clock.now() >= next_each:
                every()
                next_each += each_s
            self.step()

    # -- the station's side
    def say(self, cls: type[wire.Message], **fields: Any) -> None:
        self._seq += 1
        self.t_station_last = self.clock.now()
        send(self.station, cls(sender=0, seq=self._seq, t=self.clock.now(), **fields))

    def heartbeat(self) -> None:
        self.say(wire.State, role=int(wire.Role.BASE), x=0.0, y=0.0, z=2.0)

    def engage(self, order_id: int) -> None:
        self.say(wire.Command, target=NODE, code=int(wire.CommandCode.ENGAGE),
                 params=[float(order_id)])

    def states(self, since: float = -math.inf) -> list[wire.State]:
        return [m for m in self.heard if isinstance(m, wire.State) and m.sender == NODE
                and m.t >= since]

    def released(self) -> list[wire.Command]:
        return [m for m in self.heard if isinstance(m, wire.Command) and m.sender == NODE
                and m.code == wire.CommandCode.RELEASED]

    def close(self) -> None:
        self.proc.shutdown()
        self.station.close()


# -- autopilot loss -------------------------------------------------------------------------
@pytest.mark.sitl
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_autopilot_loss_is_on_the_mesh_within_2_s_and_control_is_not_taken_back(
        monkeypatch, capsys, personality):
    rig = Rig(monkeypatch, f"ap-loss-{personality}", personality)
    try:
        rig.run(15.0)
        link = rig.proc.link
        assert link is not None and link.control is ControlState.ENGAGED
        assert rig.states()[-1].mode == wire.Mode.SEARCH  # flying its mission
        rig.autopilot_silent = True
        t_cut = rig.clock.now()
        rig.run(5.0)
        t_last = rig.t_last_ap
        assert t_last <= t_cut
        failsafe = [s for s in rig.states(since=t_last) if s.mode == wire.Mode.FAILSAFE]
        assert failsafe, "no State said the autopilot link was lost"
        latency = failsafe[0].t - t_last
        rel = rig.released()
        assert [int(r.params[0]) for r in rel] == [wire.ReleaseReason.LINK_LOST]
        rel_latency = rel[0].t - t_last
        assert latency < REPORT_BUDGET_S and rel_latency < REPORT_BUDGET_S
        assert link.control is ControlState.RELEASED and not link.may_send
        # Every State while silent says so (none says the plan's mode).
        assert all(s.mode == wire.Mode.FAILSAFE for s in rig.states(since=failsafe[0].t))
        # The link comes back: the autopilot flies its own failsafe, and the companion
        # sends nothing and does not claim control until the station engages it again.
        rig.autopilot_silent = False
        mode_back = rig.shim.mode
        commands = rig.shim.rx_commands
        t_back = rig.clock.now()
        rig.run(8.0)
        assert link.connected and link.control is ControlState.RELEASED
        assert rig.shim.rx_commands == commands, "setpoints sent without being told"
        # ArduPlane's GUIDED timeout keeps GUIDED (a loiter round the guided waypoint):
        # let go; the kit's PX4 COM_OBL_RC_ACT 3 is Return: the autopilot's own return.
        expected = {"ardupilot": (ARDUPLANE_GUIDED, wire.Mode.RELEASED),
                    "px4": (px4_mode(4, 5), wire.Mode.RETURN)}[personality]
        assert mode_back == expected[0]
        name_back = link.mode_name
        after = rig.states(since=t_back + 1.0)
        assert after and all(s.mode == expected[1] for s in after), [s.mode for s in after]
        # Told again, it engages by the usual rules: ArduPlane at once; PX4 not while its
        # failsafe says CRITICAL (not healthy) -- the operator must clear it first.
        rig.engage(1)
        rig.run(8.0)
        if personality == "ardupilot":
            assert link.control is ControlState.ENGAGED
            assert rig.shim.rx_commands > commands + 25
            assert rig.states()[-1].mode == wire.Mode.SEARCH
        else:
            assert link.control is ControlState.RELEASED and not link.healthy
            assert rig.shim.rx_commands == commands
            assert [int(r.params[0]) for r in rig.released()][-1] == \
                wire.ReleaseReason.NOT_READY
    finally:
        rig.close()
    out = capsys.readouterr()
    assert "autopilot link lost" in out.err and "autopilot link back" in out.out
    with capsys.disabled():
        print(f"\nfailsafe [autopilot loss, {personality}]: State FAILSAFE +{latency:.2f} s "
              f"after the autopilot's last message, Command RELEASED link_lost "
              f"+{rel_latency:.2f} s (budget {REPORT_BUDGET_S:g} s); back in mode "
              f"{name_back} (State {wire.Mode(expected[1]).name}), no setpoint until ENGAGE")


# -- ground-station loss ----------------------------------------------------------------------
#: The station's plan: north 700 m, east 300 m (about 45 s at 25 m/s).
HALF0 = [(0.0, 300.0, ALT), (0.0, 700.0, ALT)]
HALF1 = [(300.0, 700.0, ALT)]
GCS_LOSS_S = 10.0
#: The station speaks until this time, then falls silent.
SILENT_FROM_S = 12.0


def _vehicle_with(tmp_path: Path, action: str) -> Path:
    text = DEFAULT_VEHICLE_CONFIG.read_text()
    path = tmp_path / "vehicle.toml"
    path.write_text(text + f'\n[failsafe]\ngcs_loss_s = {GCS_LOSS_S}\n'
                    f'gcs_loss_action = "{action}"\n')
    return path


def _fly_with_a_silent_station(monkeypatch, tmp_path, action: str, after_s: float) -> Rig:
    rig = Rig(monkeypatch, f"gcs-{action}", vehicle_config=_vehicle_with(tmp_path, action),
              await_plan=True)
    h0 = dict(target=NODE, plan_id=1, half=0, waypoints=HALF0, speed=SPEED)

    def station_speaks() -> None:
        rig.heartbeat()
        rig.say(wire.Plan, **h0)
        rig.say(wire.Plan, **{**h0, "half": 1, "waypoints": HALF1})

    rig.run(SILENT_FROM_S, each_s=1.0, every=station_speaks)
    f = rig.proc.follower
    assert f is not None and f.plans.current == 1 and f.flying_a_plan()
    assert rig.proc.link is not None and rig.proc.link.control is ControlState.ENGAGED
    rig.run(after_s)
    return rig


def _dist(rig: Rig, t0: float, xy: tuple[float, float]) -> np.ndarray:
    return np.array([math.hypot(x - xy[0], y - xy[1]) for t, x, y in rig.track if t >= t0])


def _centre(rig: Rig) -> tuple[float, float]:
    comp = rig.proc.companion
    assert comp is not None and comp.mission is not None
    pts = np.array(comp.mission.waypoints)
    return float(pts[:, 0].mean()), float(pts[:, 1].mean())


@pytest.mark.sitl
def test_ground_station_lost_finish_flies_the_plan_to_its_end_then_loiters_over_the_base(
        monkeypatch, tmp_path, capsys):
    rig = _fly_with_a_silent_station(monkeypatch, tmp_path, "finish", 130.0)
    try:
        f = rig.proc.follower
        assert f is not None and rig.proc.gcs is not None and rig.proc.gcs.losses == 1
        assert f.at_base and f.done_t is not None
        # The plan was flown to its end first: past its last waypoint before the base.
        end = HALF1[-1][:2]
        assert _dist(rig, 0.0, end).min() < 60.0
        base = default_scenario().fleet.base_station[:2]
        assert _centre(rig) == pytest.approx(base, abs=1e-6)
        radius = default_scenario().fixed_wing.min_turn_radius
        last = _dist(rig, rig.clock.now() - 40.0, base)
        # hold_mission's square: half-side 2.5 R; its fillets stay within its corners.
        assert last.max() < 2.5 * radius * math.sqrt(2) + 30.0, last.max()
        assert rig.states()[-1].mode == wire.Mode.LOITER
    finally:
        rig.close()
    out = capsys.readouterr().out
    assert f"ground station lost: nothing heard for {GCS_LOSS_S:g} s; finish" in out
    with capsys.disabled():
        print(f"\nfailsafe [ground station lost, finish]: lost at "
              f"+{GCS_LOSS_S:g} s of silence, plan done at t={f.done_t:.0f} s, then over "
              f"the base within {last.max():.0f} m for the last 40 s")


@pytest.mark.sitl
def test_ground_station_lost_return_heads_for_the_base_at_once(monkeypatch, tmp_path):
    rig = _fly_with_a_silent_station(monkeypatch, tmp_path, "return", GCS_LOSS_S + 30.0)
    try:
        f = rig.proc.follower
        assert f is not None and f.at_base
        t_lost = f.done_t
        assert t_lost is not None
        # Lost gcs_loss_s after its last message (within the loop's step).
        assert 0.0 <= t_lost - (rig.t_station_last + GCS_LOSS_S) <= 0.1
        base = default_scenario().fleet.base_station[:2]
        assert _centre(rig) == pytest.approx(base, abs=1e-6)
        d = _dist(rig, t_lost, base)
        assert d[-1] < d[0] - 300.0  # turned back toward the base, plan abandoned
        assert _dist(rig, 0.0, HALF1[-1][:2]).min() > 200.0
    finally:
        rig.close()


@pytest.mark.sitl
def test_ground_station_lost_continue_loiters_over_the_plans_end(monkeypatch, tmp_path):
    rig = _fly_with_a_silent_station(monkeypatch, tmp_path, "continue", 60.0)
    try:
        f = rig.proc.follower
        assert f is not None and rig.proc.gcs is not None and rig.proc.gcs.losses == 1
        assert f.done and not f.at_base
        assert _centre(rig) == pytest.approx(HALF1[-1][:2], abs=1e-6)
    finally:
        rig.close()


# -- the watch itself -------------------------------------------------------------------------
def test_the_watch_is_armed_by_a_heartbeat_and_any_station_message_keeps_it_quiet():
    w = GcsWatch(10.0)
    w.heard(0.0)  # a plan, no heartbeat yet: a station that never promised to speak
    assert w.update(100.0) is None and not w.lost
    w.heard(100.0, heartbeat=True)
    assert w.update(109.9) is None
    w.heard(105.0)  # an older stamp changes nothing
    w.heard(109.0)  # any message
    assert w.update(118.9) is None
    assert w.update(119.0) == "lost" and w.lost
    assert w.update(130.0) is None  # once per loss
    w.heard(131.0)
    assert w.update(131.0) == "back" and not w.lost
    assert w.losses == 1
    with pytest.raises(ValueError, match="gcs_loss_s"):
        GcsWatch(math.nan)


@pytest.mark.parametrize(("table", "key"), [
    ("gcs_loss_s = nan", "failsafe.gcs_loss_s"),
    ("gcs_loss_s = 0.0", "failsafe.gcs_loss_s"),
    ('gcs_loss_action = "land"', "failsafe.gcs_loss_action"),
])
def test_a_bad_failsafe_table_names_the_file_and_the_key(tmp_path, table, key):
    from albatross.config import ConfigError

    path = tmp_path / "v.toml"
    path.write_text(f"[failsafe]\n{table}\n")
    with pytest.raises(ConfigError, match=key) as e:
        load_vehicle_config(path)
    assert str(path) in str(e.value)
    assert load_vehicle_config(DEFAULT_VEHICLE_CONFIG).failsafe == FailsafeConfig()


def test_a_lost_autopilot_link_is_failsafe_in_the_state_whatever_the_phase():
    ph = FlightPhases()
    for phase in Phase:
        ph.phase = phase
        lost = Telemetry(armed=True, in_air=True, control="RELEASED", connected=False, lost=True)
        assert ph.wire_mode(wire.Mode.SEARCH, lost) == wire.Mode.FAILSAFE
    ph.phase = Phase.ENGAGED
    assert ph.wire_mode(wire.Mode.SEARCH, Telemetry(control="ENGAGED")) == wire.Mode.SEARCH
    # Nothing heard yet is not a loss: on the ground as far as anyone knows.
    ph.phase = Phase.ON_GROUND
    assert ph.wire_mode(wire.Mode.SEARCH, Telemetry(connected=False)) == wire.Mode.IDLE


@pytest.mark.parametrize("engage", [True, False])
def test_the_station_process_sends_its_heartbeat_and_the_in_process_coverage_does_not(engage):
    from companion.mesh import MeshNode, MeshRouter
    from companion.vehicle import load_vehicle_config
    from groundstation.station import HEARTBEAT_S, GroundStation
    from sitl.missions.mission import build_world

    # The in-process searches (rounds) beat as the station process does, which arms their
    # fixed-wings' watches; the one-round coverage missions (the paper's figures) do not.
    for rounds in (True, False):
        world, station = build_world(default_scenario(), load_vehicle_config(), 0,
                                     ["fw1"], rounds=rounds)
        world.close()
        assert station.heartbeat is rounds

    bus = f"memory://test-failsafes-heartbeat-{engage}"
    heard: list[wire.Message] = []
    listener = open_bus(bus, NODE)
    subscribe_messages(listener, heard.append)
    node = MeshNode(open_bus(bus, 0), MeshRouter(0, relay=False))
    try:
        gs = GroundStation(default_scenario(), node, engage=engage)
        for k in range(26):
            gs.tick(0.2 * k)  # 5 s
        listener.poll()
    finally:
        node.close()
        listener.close()
    beats = [m for m in heard if isinstance(m, wire.State) and m.sender == 0]
    assert len(beats) == (int(5.0 / HEARTBEAT_S) + 1 if engage else 0)
    assert all(b.role == wire.Role.BASE for b in beats)
    # Each arms and refreshes a companion's watch.
    w = GcsWatch(10.0)
    for b in beats:
        w.heard(b.t, heartbeat=True)
    assert w.armed is engage


# -- the same in real time, against a shim process --------------------------------------------
@pytest.mark.sitl
def test_a_stopped_autopilot_process_is_on_the_mesh_within_2_wall_seconds():
    """``albatross sitl --realtime --airborne`` (ArduPlane) frozen with SIGSTOP under an engaged
    companion process (wall clock, UDP): the wall time from the last MAVLink batch the
    companion read to the FAILSAFE State on the bus; then SIGCONT, and no setpoint."""
    p_sitl, p_fix = free_udp_ports(2)
    shim = subprocess.Popen(EXE + [
        "sitl", "--realtime", "--airborne", "--personality", "ardupilot", "--seed", str(SEED),
        "--duration", "300", "--mavlink", f"udpin:127.0.0.1:{p_sitl}",
        "--fix-feed", f"127.0.0.1:{p_fix}"], env=ENV, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    bus = "memory://test-failsafes-realtime"
    station = open_bus(bus, 0)
    heard: list[tuple[float, wire.Message]] = []
    subscribe_messages(station, lambda m: heard.append((time.monotonic(), m)))
    proc = CompanionProcess(CompanionOptions(
        vehicle="fw1", bus=bus, mavlink=f"udpout:127.0.0.1:{p_sitl}", engage=True,
        fixes=("127.0.0.1", p_fix)))
    last_rx = [0.0]
    targets = [0]
    try:
        proc.build()
        ep, link = proc.endpoint, proc.link
        assert ep is not None and link is not None
        poll, send_ep = ep.poll, ep.send

        def timed_poll() -> list[Any]:
            msgs = poll()
            if msgs:
                last_rx[0] = time.monotonic()
            return msgs

        def counting_send(msg: Any) -> Any:
            if msg.get_type() == "SET_ATTITUDE_TARGET":
                targets[0] += 1
            return send_ep(msg)

        ep.poll = timed_poll  # type: ignore[method-assign]
        ep.send = counting_send  # type: ignore[method-assign]

        def run_until(done, wall_s: float) -> None:
            deadline = time.monotonic() + wall_s
            while not done() and time.monotonic() < deadline:
                proc.step()
                station.poll()

        run_until(lambda: link.control is ControlState.ENGAGED, 60.0)
        assert link.control is ControlState.ENGAGED, (link.control, link.release_reason)
        t0 = time.monotonic()
        run_until(lambda: time.monotonic() - t0 > 3.0, 10.0)
        assert targets[0] > 25
        os.kill(shim.pid, signal.SIGSTOP)
        t_stop = time.monotonic()

        def failsafe_heard() -> bool:
            return any(isinstance(m, wire.State) and m.sender == NODE
                       and m.mode == wire.Mode.FAILSAFE for _, m in heard)

        run_until(failsafe_heard, 10.0)
        assert failsafe_heard()
        t_state = next(t for t, m in heard if isinstance(m, wire.State) and m.sender == NODE
                       and m.mode == wire.Mode.FAILSAFE)
        latency = t_state - last_rx[0]
        assert last_rx[0] <= t_stop + 0.1 and latency < REPORT_BUDGET_S, latency
        assert link.control is ControlState.RELEASED
        os.kill(shim.pid, signal.SIGCONT)
        sent = targets[0]
        t1 = time.monotonic()
        run_until(lambda: time.monotonic() - t1 > 3.0, 10.0)
        assert link.connected and link.control is ControlState.RELEASED
        assert targets[0] == sent, "setpoints after the link came back, untold"
    finally:
        proc.shutdown()
        station.close()
        with contextlib.suppress(ProcessLookupError):
            os.kill(shim.pid, signal.SIGCONT)
        stop(shim)
    print(f"\nfailsafe [autopilot loss, real time]: State FAILSAFE on the bus "
          f"{latency:.2f} wall s after the companion's last MAVLink batch (budget "
          f"{REPORT_BUDGET_S:g} s)")


@pytest.mark.parametrize("release_on_loss", [True, False])
def test_a_lost_link_releases_a_fixed_wing_but_a_relay_holds_on(release_on_loss):
    """The link alone, against test_link's scripted autopilot: a fixed-wing's link lets go
    (LINK_LOST) and stays let go when the autopilot is back; a relay's (``release_on_loss``
    off, as the process builds it) stays engaged and sends its targets again."""
    from test_link import Rig as LinkRig

    rig = LinkRig(landed=M_IN_AIR)
    rig.link.release_on_loss = release_on_loss
    rig.link.engage()
    rig.run(3.0, send_targets=True)
    assert rig.link.control is ControlState.ENGAGED
    rig.ap.silent = True
    rig.run(3.0, send_targets=True)
    assert rig.link.lost
    rig.ap.silent = False
    sent = rig.targets_sent
    rig.run(3.0, send_targets=True)
    assert rig.link.connected
    if release_on_loss:
        assert rig.link.control is ControlState.RELEASED
        assert rig.causes == [ReleaseCause.LINK_LOST] and rig.targets_sent == sent
    else:
        assert rig.link.control is ControlState.ENGAGED
        assert rig.causes == [] and rig.targets_sent > sent + 25
