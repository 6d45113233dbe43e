"""The multi-process SITL fleet: radio bridge, lockstep bookkeeping, plans, and one whole
tiny fleet brought up, searched and brought down."""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
from sitl_procs import stop_fleet_up

from albatross.config import dump_toml
from albatross.scenario import Anchor, default_scenario
from companion import wire
from companion.bus import MemoryHub, send, subscribe_messages
from companion.plan_follower import PlanAssembler, RelayTrigger
from sitl.fleet.lockstep import Grant, LockstepMaster, Report, decode, encode
from sitl.fleet.manifest import vehicles
from sitl.fleet.processes import alive
from sitl.radio.bridge import RadioBridge
from sitl.radio.channel import ChannelParams
from sitl.radio.client import (
    RadioFrameError,
    SimRadioBus,
    decode_rx,
    decode_tx,
    encode_rx,
    encode_tx,
    rx_key,
    tx_key,
)

R = msgspec.structs.replace


def tiny_scenario():
    s = default_scenario()
    return R(s, name="tiny",
             zone=R(s.zone, x_min=-200.0, x_max=200.0, y_min=100.0, y_max=700.0,
                    split_y=400.0),
             coast=R(s.coast, polygon=[]), vessels=R(s.vessels, n_others=2),
             radar=R(s.radar, duration_s=10.0),
             fleet=R(s.fleet, fixed_wings=["fw1"], relays=["r1", "r2"],
                     informed_fixed_wings=1,
                     anchors=[Anchor("a1", -25.0, -25.0, 2.0), Anchor("a2", 25.0, 25.0, 2.0)]),
             mission=R(s.mission, limit_s=600.0))


# -- the radio across processes ---------------------------------------------------------------
def test_bridge_drops_beyond_range_and_rejects_malformed_frames(caplog):
    bridge = RadioBridge(seed=1, params=ChannelParams(loss=False))
    bridge.drops.every_s = 0.0  # a line for each bad frame (no rate limit)
    pos = {0: (0.0, 0.0, 0.0), 5: (300.0, 0.0, 0.0), 7: (800.0, 0.0, 0.0)}
    payload = b"x" * 60
    out = bridge.route(tx_key(0), encode_tx("albatross/v2/state/0", payload), pos, 0.0)
    assert [k for k, _ in out] == [rx_key(5)]  # 7 is 800 m away: beyond d_max = 500 m
    frame = decode_rx(out[0][1])
    assert (frame.tx, frame.key, frame.payload) == (0, "albatross/v2/state/0", payload)
    assert bridge.stats.out_of_range == 1 and bridge.stats.delivered == 1
    with caplog.at_level(logging.WARNING, logger="sitl.radio.bridge"):
        assert bridge.route(tx_key(5), b"\x93\x01garbage", pos, 0.0) == []
        assert bridge.route(tx_key(5), msgspec.msgpack.encode([2, "k", b""]), pos, 0.0) == []
        assert bridge.route(tx_key(99), encode_tx("k/a", b"1"), pos, 0.0) == []  # unknown
    lines = [r for r in caplog.records if r.name == "sitl.radio.bridge"]
    assert len(lines) == 3 and all("dropped radio frame" in r.getMessage() for r in lines)
    assert bridge.stats.bad_frames == 2 and bridge.stats.unknown_sender == 1


def test_lossy_bridge_draws_per_sender_and_repeats_from_the_seed():
    pos = {0: (0.0, 0.0, 0.0), 1: (450.0, 0.0, 0.0), 2: (100.0, 0.0, 0.0)}

    def run() -> list[list[str]]:
        b = RadioBridge(seed=3)
        return [[k for k, _ in b.route(tx_key(0), encode_tx("a/b", b"y" * 200), pos, i * 0.1)]
                for i in range(50)]

    first = run()
    assert first == run()
    near = sum(rx_key(2) in d for d in first)
    far = sum(rx_key(1) in d for d in first)
    assert near > far  # more loss at 450 m than at 100 m


def test_sim_radio_bus_carries_wire_messages_through_a_bridge(caplog):
    hub = MemoryHub()
    world = hub.connect(1000)
    a, b = SimRadioBus(hub.connect(1), 1), SimRadioBus(hub.connect(2), 2)
    bridge = RadioBridge(seed=0, params=ChannelParams(loss=False))
    pos = {1: (0.0, 0.0, 0.0), 2: (100.0, 0.0, 0.0)}
    world.subscribe("albatross/radio/tx/*", lambda k, d: [
        world.publish(rk, f) for rk, f in bridge.route(k, d, pos, 0.0)])
    got: list[wire.AnyMessage] = []
    subscribe_messages(b, got.append)
    send(a, wire.State(sender=1, seq=1, t=0.5, role=wire.Role.ANCHOR, mode=4, armed=True,
                       x=1, y=2, z=3, vx=0, vy=0, vz=0, pos_std=0, battery=1))
    hub.poll_all()
    assert len(got) == 1 and got[0].sender == 1 and got[0].x == 1
    # A malformed rx frame: one log line, no exception, nothing delivered.
    with caplog.at_level(logging.WARNING, logger="sitl.radio.client"):
        world.publish(rx_key(2), b"\xff\x00")
        hub.poll_all()
    assert b.bad_frames == 1 and len(got) == 1
    with pytest.raises(RadioFrameError):
        decode_tx(encode_rx(1, "k/a", b""))


# -- lockstep bookkeeping and plans -----------------------------------------------------------
def test_lockstep_master_waits_for_every_shim_then_gives_up_on_a_silent_one():
    m = LockstepMaster({"a", "b"}, tick_s=0.2, stall_s=5.0, startup_s=20.0)
    rep = lambda n, t: Report(1, n, t, 0.0, 0.0, 0.0)  # noqa: E731
    m.on_report(rep("a", 0.0), ("127.0.0.1", 1), now=0.0)
    assert m.waiting_for(1.0) == ["b"]
    assert m.waiting_for(25.0) == []  # never started: no longer waited for
    m.on_report(rep("b", 0.0), ("127.0.0.1", 2), now=26.0)
    m.on_report(rep("a", 0.0), ("127.0.0.1", 1), now=26.0)
    assert m.next_grant() == pytest.approx(0.2) and m.waiting_for(26.1) == ["a", "b"]
    m.on_report(rep("a", 0.2), ("127.0.0.1", 1), now=26.2)
    assert m.waiting_for(26.3) == ["b"] and m.waiting_for(40.0) == []  # b silent 14 s
    assert isinstance(decode(encode(Grant(1, 0.4))), Grant)
    assert decode(b"\x01\x02") is None and decode(encode(Grant(2, 0.4))) is None


def test_plan_assembler_needs_both_halves_and_ignores_repeats():
    pa = PlanAssembler(101, trigger=RelayTrigger(repeat_s=10.0, max_requests=2))
    h0 = wire.Plan(sender=0, seq=1, t=0, target=101, plan_id=1, half=0,
                   waypoints=[(0, 0, 100), (0, 500, 100)])
    h1 = R(h0, seq=2, half=1, waypoints=[(100, 500, 100)])
    assert pa.add(h0) is None and pa.ack_for(h0) is None  # half a plan: nothing to fly yet
    m = pa.add(h1)
    assert m is not None and len(m.waypoints) == 3 and pa.half0_len == 2
    # every copy of the plan flown is acknowledged, a repeat too; not another's
    assert pa.ack_for(h1) == 1 and pa.add(h0) is None and pa.ack_for(h0) == 1
    assert pa.ack_for(R(h0, target=102)) is None
    assert pa.add(h1) is None and pa.add(R(h0, target=102, plan_id=2)) is None
    trig = pa.trigger  # reset by the new mission; a plan without relay_after: old rule
    assert not trig.due(0.0, 0)
    assert trig.due(0.0, 1) and not trig.due(5.0, 1) and trig.due(10.0, 2)
    assert not trig.due(30.0, 2)
    # with relay_after, the request is due once that many waypoints are passed
    h0 = R(h0, plan_id=3, waypoints=[(0, 0, 100), (0, 250, 100), (0, 500, 100)],
           relay_after=1)
    assert pa.add(h0) is None and pa.add(R(h1, plan_id=3)) is not None
    assert (pa.half0_len, pa.relay_after) == (3, 1)
    assert not trig.due(0.0, 0) and trig.due(0.0, 1)
    # a relay point past the mission's last waypoint index (half 1 empty) is pulled back to it
    h0 = R(h0, plan_id=4, relay_after=3)
    assert pa.add(h0) is None and pa.add(R(h1, plan_id=4, waypoints=[])) is not None
    assert pa.relay_after == 2 and not trig.due(0.0, 1) and trig.due(0.0, 2)
    assert not pa.transit
    # a transit (the informed scan leg) is flown, and never asks for the relays
    leg = R(h0, plan_id=5, waypoints=[(0, 0, 100), (0, 750, 100), (0, 1000, 100)],
            relay_after=0, transit=True)
    assert pa.add(leg) is None and pa.add(R(h1, plan_id=5, waypoints=[], transit=True))
    assert pa.transit and not any(trig.due(t, i) for t in (0.0, 50.0) for i in range(3))
    assert pa.add(R(h0, plan_id=6)) is None and pa.add(R(h1, plan_id=6)) is not None
    assert not pa.transit


def test_scan_leg_points_go_on_past_a_full_leg_and_stop_at_a_near_aim():
    import numpy as np

    from groundstation.planner import scan_leg_points

    full = scan_leg_points(np.array([[0.0, 0.0], [0.0, 750.0]]), 30.0, 25.0)
    assert np.allclose(full, [[0, 0], [0, 750], [0, 1000]])  # 10 s more, straight on
    near = scan_leg_points(np.array([[0.0, 0.0], [300.0, 400.0]]), 30.0, 25.0)
    assert np.allclose(near, [[0, 0], [300, 400]])  # the aim, 500 m off: circle there


def test_relay_trigger_on_short_first_halves():
    # One waypoint in half 0 (the ground station's relay_after = 1): the mission starts on
    # the line out of it (path index 1), so the request is due at once; an empty half 0
    # (all the work in half 1): never, the ground station does not wait for it.
    trig = RelayTrigger(repeat_s=10.0, max_requests=1)
    trig.reset(1, 1)
    assert trig.due(0.0, 1) and not trig.due(20.0, 2)
    trig.reset(0, 0)
    assert not any(trig.due(t, i) for t in (0.0, 50.0) for i in (0, 1, 5))


def test_a_plan_is_flown_from_where_the_fixed_wing_is_and_asks_for_the_relays_as_made():
    """The plan's paths begin at the vehicle's pose: the follower puts the vehicle's own
    estimate first, so the path manager flies to the first waypoint rather than joining the
    line out of it (which would cut off a pattern's climb-out), and the relay request stays
    at the plan's point (its index shifted by the waypoint put first)."""
    from types import SimpleNamespace

    import numpy as np

    from companion.plan_follower import PlanFollower

    flown = []
    comp = SimpleNamespace(t=0.0, mission=None, path=None,
                           kf=SimpleNamespace(position=np.array([0.0, -10.0])),
                           set_mission=flown.append)
    sent = []
    f = PlanFollower(101, comp, lambda code, params: sent.append((code, params)), radius=76.0)
    half0 = [(0.0, 80.0, 100.0), (-300.0, 150.0, 100.0), (-300.0, 600.0, 100.0)]
    half1 = [(-300.0, 900.0, 100.0)]
    for h, wps in enumerate((half0, half1)):
        f.on_plan(wire.Plan(sender=0, seq=h, t=0.0, target=101, plan_id=1, half=h,
                            speed=25.0, waypoints=wps, relay_after=2 if h == 0 else 0))
    mission, = flown
    assert mission.waypoints == ((0.0, -10.0, 100.0), *half0, *half1)
    # due once the plan's first two waypoints are passed: heading to mission index 3
    assert (f.plans.trigger.half0_len, f.plans.trigger.after) == (4, 3)
    assert [c for c, _ in sent] == [wire.CommandCode.PLAN_RECEIVED]
    # already at the first waypoint: nothing put first
    comp.kf.position = np.array([-300.0, 900.4])
    f.on_plan(wire.Plan(sender=0, seq=3, t=0.0, target=101, plan_id=2, half=0, speed=25.0,
                        waypoints=[(-300.0, 900.0, 100.0), (0.0, 900.0, 100.0)]))
    f.on_plan(wire.Plan(sender=0, seq=4, t=0.0, target=101, plan_id=2, half=1, speed=25.0))
    assert flown[-1].waypoints == ((-300.0, 900.0, 100.0), (0.0, 900.0, 100.0))
    assert (f.plans.trigger.half0_len, f.plans.trigger.after) == (2, 1)
    # already past the first waypoint along the first leg (a route handed over beyond the
    # end of its scan leg): it joins that leg, never sent back to reverse its course
    comp.kf.position = np.array([-150.0, 902.0])
    f.on_plan(wire.Plan(sender=0, seq=5, t=0.0, target=101, plan_id=3, half=0, speed=25.0,
                        waypoints=[(-300.0, 900.0, 100.0), (0.0, 900.0, 100.0)]))
    f.on_plan(wire.Plan(sender=0, seq=6, t=0.0, target=101, plan_id=3, half=1, speed=25.0))
    assert flown[-1].waypoints == ((-300.0, 900.0, 100.0), (0.0, 900.0, 100.0))


def test_a_fixed_wing_s_state_tells_its_plan_and_the_plan_s_waypoint_it_flies_towards():
    """MISSION_CURRENT for our own plans: the State names the plan flown and the index of its
    waypoint the vehicle flies towards (the waypoint put first not counted), the plan's
    waypoint count once flown to its end, and where it left off for a plan it left."""
    from types import SimpleNamespace

    import numpy as np

    from companion.plan_follower import PlanFollower

    comp = SimpleNamespace(t=0.0, mission=None, path=None, finished=False, altitude=100.0,
                           pos_std=3.0, kf=SimpleNamespace(position=np.array([0.0, -10.0]),
                                                           velocity=np.array([0.0, 25.0])))

    def set_mission(m):
        comp.mission, comp.path = m, SimpleNamespace(i=1)

    comp.set_mission = set_mission
    comp.hold_at_last_waypoint = lambda radius: None
    f = PlanFollower(101, comp, lambda code, params: None, radius=76.0)
    assert (f.own_state().plan_id, f.own_state().wp) == (0, 0)  # no plan yet
    wps = [(0.0, 80.0, 100.0), (-300.0, 150.0, 100.0), (-300.0, 600.0, 100.0)]
    for h, half in enumerate((wps, [(-300.0, 900.0, 100.0)])):
        f.on_plan(wire.Plan(sender=0, seq=h, t=0.0, target=101, plan_id=4, half=h,
                            speed=25.0, waypoints=half))
    assert len(comp.mission.waypoints) == 5  # the vehicle's own estimate put first
    seen = []
    for i in (1, 2, 3, 4):  # mission index i: the plan's waypoint i - 1
        comp.path.i = i
        f.step()
        me = f.own_state()
        seen.append((me.plan_id, me.wp))
    assert seen == [(4, 0), (4, 1), (4, 2), (4, 3)]
    comp.finished = True
    f.step()
    assert (f.own_state().plan_id, f.own_state().wp) == (4, 4)  # flown to its end
    # a new plan, left halfway for the base (the station lost, ``return``)
    comp.finished = False
    comp.kf.position = np.array([-300.0, 900.0])
    for h, half in enumerate(([(-300.0, 900.0, 100.0), (0.0, 900.0, 100.0),
                               (0.0, 1200.0, 100.0)], [])):
        f.on_plan(wire.Plan(sender=0, seq=5 + h, t=0.0, target=101, plan_id=5, half=h,
                            speed=25.0, waypoints=half))
    assert (f.own_state().plan_id, f.own_state().wp) == (5, 0)
    comp.path.i = 2
    f.step()
    f.go_to_base((0.0, 0.0, 100.0))
    comp.path.i = 3
    f.step()
    assert (f.own_state().plan_id, f.own_state().wp) == (5, 2)
    m = f.own_state()
    st = wire.State(sender=101, seq=1, role=int(wire.Role.FIXED_WING), mode=int(m.mode),
                    plan_id=m.plan_id, wp=m.wp)
    assert wire.decode_strict(wire.encode(st)) == st


def test_layout_has_every_vehicle_and_links_companions_only_to_the_world(tmp_path):
    from sitl.fleet.manifest import layout

    s = tiny_scenario()
    vs = {v.name: v for v in vehicles(s)}
    assert set(vs) == {"a1", "a2", "r1", "r2", "fw1"}
    assert (vs["a1"].node_id, vs["r1"].node_id, vs["fw1"].node_id) == (1, 21, 101)
    ports = {"world_udp": 1, "world_zenoh": 2, "station_zenoh": 3}
    ports.update({f"{n}.{k}": 10 + i for i, n in enumerate(vs) for k in ("mavlink", "ranging")})
    procs = layout(s, tmp_path / "s.toml", tmp_path, "lockstep", 1.0, ports)
    assert len(procs) == 2 + 2 * len(vs)
    for p in procs:
        if p.kind != "companion":
            continue
        cfg = json.loads(p.argv[p.argv.index("--bus") + 1][len("zenoh:"):])
        assert cfg["connect"]["endpoints"] == ["tcp/127.0.0.1:2"]
        assert cfg["listen"]["endpoints"] == [] and not cfg["scouting"]["gossip"]["enabled"]
        assert "--sim-radio" in p.argv and "--sim-time" in p.argv
    gs = {p.name: p for p in procs}["groundstation"]
    assert "--no-retask" in gs.argv and "--retask" not in gs.argv
    procs = layout(s, tmp_path / "s.toml", tmp_path, "lockstep", 1.0, ports, retask=True)
    gs = {p.name: p for p in procs}["groundstation"]
    assert "--retask" in gs.argv and "--no-retask" not in gs.argv
    # The operator's commands re-task by default; --no-retask flies the plan as made.
    from albatross.cli import build_parser

    for argv in (["fleet", "up"], ["mission"], ["groundstation"]):
        assert build_parser().parse_args(argv).retask
        assert not build_parser().parse_args([*argv, "--no-retask"]).retask


# -- the whole fleet ------------------------------------------------------------------------
def _procs_with(text: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if text.encode() in cmd:
            out.append(int(d.name))
    return out


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "albatross.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.sitl
def test_fleet_up_search_down(tmp_path):
    scen = tmp_path / "tiny.toml"
    scen.write_text(dump_toml(tiny_scenario()))
    run = tmp_path / "run"
    up = subprocess.Popen([sys.executable, "-m", "albatross.cli", "fleet", "up", "--scenario",
                           str(scen), "--run", str(run), "--lockstep", "--camera", "--quiet"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          start_new_session=True)
    pids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        status: dict = {}
        while time.monotonic() < deadline:  # every vehicle heard by the ground station
            time.sleep(1.0)
            if not (run / "fleet.json").exists():
                continue
            r = _cli("fleet", "status", "--run", str(run), "--json")
            if r.returncode == 0:
                status = json.loads(r.stdout)
                if all(v is not None for v in status["vehicles"].values()):
                    break
        assert status and all(p["alive"] for p in status["procs"].values()), status
        assert all(v is not None and v["heard"] > 0 for v in status["vehicles"].values()), status
        pids = [p["pid"] for p in status["procs"].values()]
        assert len(pids) == 2 + 2 * 5
        human = _cli("fleet", "status", "--run", str(run))
        assert human.returncode == 0 and "fw1" in human.stdout and "LOITER" in human.stdout
        s = _cli("search", "--strategy", "parallel", "--run", str(run), "--wall-timeout", "150",
                 "--json", timeout=180)
        assert s.returncode == 0, s.stdout + s.stderr
        res = json.loads(s.stdout.strip().splitlines()[-1])
        # world.json is rewritten once a wall second: read one written after the confirmation
        # (the tiny fleet can confirm within a wall second of the plan being sent).
        for _ in range(50):
            world = json.loads((run / "world.json").read_text())
            if world["t"] >= res.get("t", 0.0):
                break
            time.sleep(0.2)
        (tx, ty), = world["target_truth"]
        assert res["confirmed"] and abs(res["x"] - tx) < 60 and abs(res["y"] - ty) < 60
        # the position is the target's at its detections' frame time, before the confirmation
        assert 0.0 < res["seen_t"] < res["t"]
        # the companion acknowledged its plan (Command PLAN_RECEIVED)
        assert json.loads((run / "groundstation.json").read_text())["plan_acked"] == ["fw1"]
        # Every mesh message went through the world's channel: it saw every agent transmit.
        assert set(world["radio_per_sender"]) == {"base", "a1", "a2", "r1", "r2", "fw1"}
        assert world["radio"]["bad_frames"] == 0
        # The base radar keeps turning past its first map (radar.duration_s = 10 s here).
        period = tiny_scenario().radar.scan_period_s
        assert world["t"] > 15.0 and world["radar_scans"] >= world["t"] // period, world
        assert (run / "tlogs" / "fw1.tlog").stat().st_size > 0
        t0 = time.monotonic()
        d = _cli("fleet", "down", "--run", str(run))
        assert d.returncode == 0, d.stderr
        assert time.monotonic() - t0 < 15
        up.wait(timeout=20)
        assert not any(alive(p) for p in pids)
        assert _procs_with(str(run)) == []
        assert not (run / "fleet.json").exists()
        # the ground station acknowledged the fixed-wing's detections (companion.delivery)
        line, = [ln for ln in (run / "logs" / "fw1.companion.log").read_text().splitlines()
                 if ln.startswith("companion: detections sent")]
        sent, acked = (int(w) for w in re.findall(r"\b(?:sent|acknowledged) (\d+)", line))
        assert 3 <= sent and 0 < acked <= sent, line
        again = _cli("fleet", "down", "--run", str(run))
        assert again.returncode == 1 and "nothing to stop" in again.stderr
    finally:
        stop_fleet_up(up, timeout=20)
        for p in _procs_with(str(run)):
            os.kill(p, signal.SIGKILL)


def test_stale_fleet_file_is_reported_and_removed(tmp_path):
    from sitl.fleet.manifest import FleetFile, ProcSpec

    run = tmp_path / "run"
    run.mkdir()
    FleetFile(str(run), "lockstep", 1.0, "x.toml", 0.0, 2**22 + 12345, {}, [],
              [ProcSpec("world", "world", ["x"], "w.log", 2**22 + 12346, 1)]).write(
        run / "fleet.json")
    st = _cli("fleet", "status", "--run", str(run))
    assert st.returncode == 0 and "stale" in st.stdout
    d = _cli("fleet", "down", "--run", str(run))
    assert d.returncode == 0 and "stale" in d.stdout and not (run / "fleet.json").exists()


FLOWN = "plan 1 flown: every fixed-wing has finished its route, and no target is confirmed"


@pytest.mark.acceptance
@pytest.mark.parametrize("failure", ["silent", "clock", "starting", "flown"])
def test_search_gives_up_when_the_ground_station_or_its_clock_stops(tmp_path, failure):
    """`albatross search` against a stand-in ground station that answers the request for a
    few seconds, then falls silent (fleet down) or keeps answering with a frozen time (world
    stopped): the client must end with exit 1 and say which, not wait forever. A clock that
    has not moved since the client first heard it is a fleet still starting: waited for.
    A station that says its plan is flown with no target confirmed ends it too."""
    import socket

    from companion.bus import ZenohBus
    from groundstation import local_wire as op
    from sitl.fleet.manifest import zenoh_config
    from sitl.fleet.processes import free_ports

    port, = free_ports(1, kind=socket.SOCK_STREAM)
    run = tmp_path / "run"
    run.mkdir()
    (run / "station_bus.json5").write_text(zenoh_config([port]))  # as `fleet up` writes it
    bus = ZenohBus(zenoh_config([], listen=port), node_id=0)
    requests: list[op.SearchRequest] = []
    bus.subscribe(op.SEARCH_KEY, lambda _k, d: requests.append(op.decode(d, op.SearchRequest)))
    search = subprocess.Popen([sys.executable, "-m", "albatross.cli", "search", "--strategy",
                               "parallel", "--run", str(run), "--stale-after", "3",
                               "--wall-timeout", "15", "--json"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0, t = time.monotonic(), 0.0
        while search.poll() is None and time.monotonic() - t0 < 60:
            bus.poll()
            early = time.monotonic() - t0 < 8.0
            if requests and (early or failure != "silent"):
                if failure in ("silent", "flown") or (failure == "clock" and early):
                    t += 0.5
                phase = "flown" if failure == "flown" and not early else "searching"
                bus.publish(op.STATUS_KEY, op.encode(op.StationStatus(
                    op.OPERATOR_VERSION, t, [], requests[-1].request_id, "parallel",
                    phase, FLOWN if phase == "flown" else "")))
            time.sleep(0.5)
        out, err = search.communicate(timeout=30)
    finally:
        if search.poll() is None:
            search.kill()
        bus.close()
    assert requests, "the search never asked"
    assert search.returncode == 1, out + err
    assert time.monotonic() - t0 < 25
    res = json.loads(out.strip().splitlines()[-1])
    want = {"silent": "ground station lost", "clock": "fleet clock stopped",
            "starting": "wall timeout", "flown": FLOWN}[failure]
    assert res == {"strategy": "parallel", "confirmed": False, "message": want}, res
    assert "started at" in err  # it followed the search before giving up


def _ask_for_the_relays(fw, gs, hub, t: float) -> None:
    """Fixed-wing ``fw`` asks for the second relay configuration at ``t``; the ground station
    takes it in and sends what it orders."""
    fw.send(fw.make(wire.Command, t=t, target=0,
                    code=int(wire.CommandCode.REQUEST_RELAY_CONFIG), params=[1.0]))
    gs.set_time(t)
    hub.poll_all()
    gs.tick(t)
    hub.poll_all()


def _ack_plan(fw, plan_id: int, t: float) -> None:
    fw.send(fw.make(wire.Command, t=t, target=0, code=int(wire.CommandCode.PLAN_RECEIVED),
                    params=[float(plan_id)]))


def test_ground_station_sends_plans_until_acked_and_orders_the_relays():
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), resend_s=3.0)
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    got: list[wire.AnyMessage] = []
    fw.on(None, got.append)
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=0.0)
    assert gs.phase == "planning"  # the radar has not scanned radar.duration_s yet
    gs.tick(0.0)
    hub.poll_all()
    assert {(m.half, m.transit) for m in got} == {(0, True), (1, True)}  # the scan leg
    got.clear()
    gs.start_search(op.SearchRequest(1, "r2", "parallel"), t=1.0)
    assert gs.phase == "sending"
    gs.tick(1.0)
    hub.poll_all()
    plans = [m for m in got if isinstance(m, wire.Plan)]
    assert not any(p.transit for p in plans)
    assert sorted(p.half for p in plans) == [0, 1] and all(p.target == 101 for p in plans)
    gs.tick(2.0)
    hub.poll_all()
    assert len([m for m in got if isinstance(m, wire.Plan)]) == 2  # not yet resent
    gs.tick(4.5)
    hub.poll_all()
    assert len([m for m in got if isinstance(m, wire.Plan)]) == 4  # resent: no ack yet
    # a State saying SEARCH is no acknowledgement (it may fly an older plan), nor is the
    # acknowledgement of another plan
    fw.send(fw.make(wire.State, t=5.0, role=wire.Role.FIXED_WING, mode=int(wire.Mode.SEARCH),
                    armed=True, x=0, y=0, z=100, vx=0, vy=25, vz=0, pos_std=3, battery=1))
    _ack_plan(fw, plans[0].plan_id - 1, 5.0)
    hub.poll_all()
    assert gs.phase == "sending" and not gs.pending[101].acked
    _ack_plan(fw, plans[0].plan_id, 5.0)
    hub.poll_all()
    assert gs.phase == "searching" and gs.status(5.0).plan_acked == ["fw1"]
    gs.tick(9.0)
    hub.poll_all()
    assert len([m for m in got if isinstance(m, wire.Plan)]) == 4  # acked: no more copies
    _ask_for_the_relays(fw, gs, hub, 6.0)
    moves = [m for m in got if isinstance(m, wire.RelayReposition)]
    assert {m.target for m in moves} == {21, 22}
    assert gs.status(6.0).relays_repositioned_t == 6.0


def _state(fw, t: float, mode: wire.Mode, at: tuple[float, float] = (0.0, 0.0)) -> None:
    fw.send(fw.make(wire.State, t=t, role=wire.Role.FIXED_WING, mode=int(mode), armed=True,
                    x=at[0], y=at[1], z=100, vx=0, vy=25, vz=0, pos_std=3, battery=1))


def _route_end(gs, fid: int) -> tuple[float, float]:
    """Where a fixed-wing done with its plan loiters (the station takes a LOITER far from
    there for a companion that lost its plan)."""
    x, y = gs.progress.routes[fid].waypoints[-1][:2]
    return (float(x), float(y))


def _at(gs, hub, t: float, send) -> None:
    """At station time ``t``: ``send()`` the vehicles' messages, deliver them, tick."""
    gs.set_time(t)
    send()
    hub.poll_all()
    gs.tick(t)


def test_ground_station_in_one_round_says_when_its_plan_is_flown_with_no_target():
    # Before, `albatross search` waited for its timeout while the fixed-wings loitered at
    # the ends of their routes. In one round (a coverage mission) the station says "flown"
    # once each has flown its plan (SEARCH, then LOITER) and a grace for late detections
    # has passed; as in-process.
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    # The script's States are minutes apart (a fleet sends one a second): no loss here.
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"]),
          mission=R(s.mission, vehicle_lost_s=3600.0))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)),
                       flown_grace_s=60.0, rounds=False)
    fws = [MeshNode(hub.connect(i), MeshRouter(i, relay=False)) for i in (101, 102)]

    def at(t: float, send) -> None:
        _at(gs, hub, t, send)

    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=0.0)
    gs.tick(0.0)
    plan_id = gs.pending[101].plan_id
    at(1.0, lambda: _state(fws[0], 1.0, wire.Mode.LOITER))  # still loitering from before
    for fw in fws:
        at(2.0, lambda fw=fw: _ack_plan(fw, plan_id, 2.0))
        at(2.5, lambda fw=fw: _state(fw, 2.5, wire.Mode.LOITER))  # not flown yet
    at(70.0, lambda: None)
    assert gs.phase == "searching"  # acknowledged, but neither said SEARCH yet
    for fw in fws:
        at(71.0, lambda fw=fw: _state(fw, 71.0, wire.Mode.SEARCH))
    at(100.0, lambda: _state(fws[0], 100.0, wire.Mode.LOITER, _route_end(gs, 101)))  # fw1 done
    at(200.0, lambda: None)
    assert gs.phase == "searching"
    at(210.0, lambda: _state(fws[1], 210.0, wire.Mode.LOITER, _route_end(gs, 102)))
    at(269.0, lambda: None)
    assert gs.phase == "searching"  # late detections may still come
    at(270.0, lambda: None)
    st = gs.status(270.0)
    assert st.phase == "flown" and "no target is confirmed" in st.message
    # A late detection still confirms it.
    _see_target(s, gs, fws[1], hub, 271.0, 4)
    assert gs.phase == "confirmed"
    # A new search starts over.
    gs.start_search(op.SearchRequest(1, "r2", "parallel"), t=300.0)
    gs.tick(300.0)
    at(400.0, lambda: _state(fws[0], 400.0, wire.Mode.LOITER))
    at(500.0, lambda: None)
    assert gs.phase == "sending"


def test_ground_station_plans_the_next_round_until_the_mission_limit():
    """A search goes on until found: once both fixed-wings have flown the parallel lines
    with no target confirmed, the station sends the next sweep at once, from where they
    are (round 2, a new plan id), and at ``mission.limit_s`` after the request it says
    the search has ended; a late detection still confirms the target."""
    import numpy as np

    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"]),
          mission=R(s.mission, vehicle_lost_s=3600.0, limit_s=500.0))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    fws = [MeshNode(hub.connect(i), MeshRouter(i, relay=False)) for i in (101, 102)]

    def at(t: float, send) -> None:
        _at(gs, hub, t, send)

    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=10.0)
    first = gs.plan
    plan_id = gs.pending[101].plan_id
    for fw in fws:
        at(12.0, lambda fw=fw: _ack_plan(fw, plan_id, 12.0))
        at(13.0, lambda fw=fw: _state(fw, 13.0, wire.Mode.SEARCH))
    at(100.0, lambda: _state(fws[0], 100.0, wire.Mode.LOITER, _route_end(gs, 101)))
    assert gs.phase == "searching" and gs.plan is first  # fw2 still flies
    end = _route_end(gs, 102)
    at(210.0, lambda: _state(fws[1], 210.0, wire.Mode.LOITER, end))
    assert gs.plan is not first and gs.round == 2 and gs.phase == "sending"
    assert "round 2" in gs.message and gs.pending[102].plan_id > plan_id
    # the next sweep starts where fw2 is
    fw2 = next(vp for vp in gs.plan.vehicles if vp.id == "fw2")
    assert np.allclose(fw2.start.xy, end)
    at(509.0, lambda: None)
    assert gs.phase == "sending"
    at(510.0, lambda: None)  # the limit, from the request at t = 10 s
    st = gs.status(510.0)
    assert st.phase == "flown" and "mission limit reached" in st.message, st.message
    _see_target(s, gs, fws[1], hub, 511.0, 4)
    assert gs.phase == "confirmed"


def test_a_replan_with_the_near_half_to_fly_again_brings_the_relays_back():
    """Parallel lines, two fixed-wings: both ask for the relay move, the relays go to the
    far half; fw1 falls silent with lanes of the near half left. The re-plan gives them to
    fw2, and the relays are ordered back to the near half's places first (fw2 would fly
    there out of the mesh); a new supervisor moves them again once fw2 asks."""
    import numpy as np

    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.planner import relay_setup
    from groundstation.station import GroundStation

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"]),
          mission=R(s.mission, vehicle_lost_s=20.0))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)),
                       order_repeats=1)
    fws = [MeshNode(hub.connect(i), MeshRouter(i, relay=False)) for i in (101, 102)]
    orders: list = []
    relay = MeshNode(hub.connect(201), MeshRouter(201, relay=False))
    relay.on(wire.RelayReposition, orders.append)
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=0.0)
    plan_id = gs.pending[101].plan_id
    for fw in fws:
        _at(gs, hub, 1.0, lambda fw=fw: _ack_plan(fw, plan_id, 1.0))
        _at(gs, hub, 2.0, lambda fw=fw: _state(fw, 2.0, wire.Mode.SEARCH))
    for fw in fws:
        _ask_for_the_relays(fw, gs, hub, 3.0)
    assert gs.supervisor.issued_at == 3.0
    hub.poll_all()
    assert orders and {o.config for o in orders} == {1}
    orders.clear()
    # fw1 is excused while the relays move (it may fly out of the mesh meanwhile); after
    # that, 20 s silent and it is lost. fw2 is heard each second.
    lost_at = gs.loss.excused[101] + 20.0
    for k in range(int(lost_at) + 8):
        t = 4.0 + k
        _at(gs, hub, t, lambda t=t: _state(fws[1], t, wire.Mode.SEARCH))
    hub.poll_all()
    assert gs.loss.is_lost(101) and gs.replans == 1
    assert gs.loss.lost[101] > lost_at
    back = {o.target: (o.x, o.y) for o in orders if o.config == 0}
    cfg0 = relay_setup(s)[0][0]
    assert back and all(np.allclose(xy, cfg0.positions[cfg0.ids.index(gs.names[r])][:2])
                        for r, xy in back.items())
    assert gs.supervisor.issued_at is None  # moves again when fw2 asks
    _ask_for_the_relays(fws[1], gs, hub, 40.0)
    assert gs.supervisor.issued_at == 40.0


def test_a_fixed_wing_with_nothing_to_fly_is_not_waited_for(monkeypatch):
    # A vehicle given fewer than two waypoints ignores its plan and never acknowledges it:
    # the station resent it forever, stayed "sending", and so never said "flown".
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation import station
    from groundstation.station import GroundStation

    real = station.plan_messages

    def fw2_gets_nothing(*a, **k):
        msgs = real(*a, **k)
        for h in msgs[102]:
            h["waypoints"] = []
        return msgs

    monkeypatch.setattr(station, "plan_messages", fw2_gets_nothing)
    s = tiny_scenario()
    # The script's States are tens of seconds apart (a fleet sends one a second): no loss.
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"]),
          mission=R(s.mission, vehicle_lost_s=3600.0))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)),
                       flown_grace_s=10.0, rounds=False)
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=0.0)
    assert set(gs.pending) == {101} and gs.status(0.0).plan_vehicles == ["fw1"]
    for t, heard in ((1.0, lambda: _ack_plan(fw, gs.plan_id, 1.0)),
                     (2.0, lambda: _state(fw, 2.0, wire.Mode.SEARCH)),
                     (50.0, lambda: _state(fw, 50.0, wire.Mode.LOITER, _route_end(gs, 101))),
                     (61.0, lambda: None)):
        gs.set_time(t)
        heard()
        hub.poll_all()
        gs.tick(t)
    assert gs.phase == "flown"


def test_a_search_waiting_for_the_first_map_plans_from_it_whatever_comes_after():
    # The radar keeps turning: revolutions after the first map may reach the station before
    # the search that waits for it resumes, and must not shift its map.
    import numpy as np

    from albatross.scenario import place_vessels
    from groundstation import local_wire as op
    from groundstation.planner import plan_from_scans
    from sitl.world.radar import simulate_radar

    s, hub, gs, fws, got = _legs_station()  # asked for at t = 4 s; the map is at 10 s
    legs = gs._legs
    rng = np.random.default_rng(5)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng, duration_s=20.0)  # 8 revolutions
    for sc in scans:
        gs.on_radar(op.RadarScanMsg(1, sc.t0, sc.t.tolist(), sc.xy[:, 0].tolist(),
                                    sc.xy[:, 1].tolist(), sc.sigma_m.tolist()))
    gs.tick(20.0)
    assert gs.phase == "sending" and gs.plan.informed.t_map == s.radar.duration_s
    want = plan_from_scans(s, scans[:4], s.radar.duration_s, np.random.default_rng([0, 17]),
                           flown=legs)
    assert all(np.array_equal(np.vstack(a.halves), np.vstack(b.halves))
               for a, b in zip(gs.plan.vehicles, want.vehicles, strict=True))
    # A later search with fewer revolutions than a map (a station restarted): refused.
    gs.scans = scans[:2]
    gs.start_search(op.SearchRequest(1, "r2", "informed"), t=30.0)
    assert gs.phase == "failed" and "radar map is incomplete: 2 of 4" in gs.message


def _legs_station():
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"], informed_fixed_wings=2))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), resend_s=3.0)
    fws = {i: MeshNode(hub.connect(i), MeshRouter(i, relay=False)) for i in (101, 102)}
    got: dict[int, list] = {i: [] for i in fws}
    for i, n in fws.items():
        n.on(wire.Plan, lambda m, i=i: got[i].append(m) if m.target == i else None)
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=4.0)
    gs.tick(4.0)
    hub.poll_all()
    return s, hub, gs, fws, got


def _see_target(s, gs, fw, hub, t0: float, n: int) -> None:
    target = "ABCDEFG".index(s.vessels.target_type)
    for k in range(n):
        gs.set_time(t0 + k)
        fw.send(fw.make(wire.Detection, t=t0 + k, vessel=target, confidence=0.9,
                        x=10.0, y=600.0))
        hub.poll_all()


def test_informed_fleet_flies_scan_legs_while_the_radar_scans():
    # As the in-process missions do: asked for an informed search before the radar map, the
    # station sends the informed fixed-wings their scan legs at once (transit plans) and
    # counts what they see: a target confirmed from the legs needs no routes.
    import numpy as np

    from albatross.scenario import place_vessels
    from groundstation import local_wire as op
    from groundstation.planner import scan_leg_paths, start_poses
    from sitl.world.radar import simulate_radar

    s, hub, gs, fws, got = _legs_station()
    assert gs.phase == "planning" and "scan legs" in gs.message
    legs = scan_leg_paths(s, start_poses(s, 2), s.radar.duration_s - 4.0)
    for k, i in enumerate(fws):
        h0, h1 = sorted(got[i], key=lambda m: m.half)
        assert h0.transit and h1.transit and h1.waypoints == [] and h0.relay_after == 0
        a, b = np.array(h0.waypoints[0][:2]), np.array(h0.waypoints[1][:2])
        assert np.allclose([a, b], legs[k])
        # 6 s of flight: the leg ends at the map time (and goes on straight 10 s more)
        assert np.linalg.norm(b - a) == pytest.approx(6.0 * s.fixed_wing.speed_mps)
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=5.0)  # a repeat: nothing anew
    gs.tick(5.0)
    hub.poll_all()
    assert all(len(v) == 2 for v in got.values())
    _ack_plan(fws[101], 1, 6.0)
    hub.poll_all()
    assert gs.pending[101].acked and not gs.pending[102].acked
    assert gs.phase == "planning"  # a leg's acknowledgement does not start the routes
    gs.tick(7.5)  # fw2 has not acknowledged its leg: resent
    hub.poll_all()
    assert len(got[102]) == 4 and len(got[101]) == 2
    _see_target(s, gs, fws[101], hub, 6.0, 4)
    assert gs.phase == "confirmed" and gs.status(9.0).detections == 4
    gs.tick(s.radar.duration_s)
    hub.poll_all()
    assert gs.plan is None and len(got[101]) == 2  # no routes to fly
    assert set(gs.pending) == set()  # nor the legs, any more
    # a new search later starts afresh: its own confirmation, routes from the runway
    rng = np.random.default_rng(5)
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    gs.start_search(op.SearchRequest(1, "r2", "informed"), t=40.0)
    gs.tick(40.0)
    hub.poll_all()
    assert gs.phase == "sending" and gs.confirmation is None and gs.plan_id == 2
    h0 = next(m for m in got[101] if m.plan_id == 2 and m.half == 0)
    assert not np.allclose(h0.waypoints[0][:2], legs[0][1])


def test_a_deferred_informed_search_after_a_confirmed_one_is_planned():
    # Without scan legs: the last search's confirmation must not cancel the new one.
    import numpy as np

    from albatross.scenario import place_vessels
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, scan_legs=False))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=1.0)
    _see_target(s, gs, fw, hub, 2.0, 4)
    assert gs.phase == "confirmed"
    gs.start_search(op.SearchRequest(1, "r2", "informed"), t=6.0)
    assert gs.phase == "planning" and gs.confirmation is None
    rng = np.random.default_rng(5)
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    gs.tick(s.radar.duration_s)
    assert gs.phase == "sending" and gs.plan is not None and gs.plan.strategy == "informed"


def test_a_later_informed_search_plans_from_the_latest_map_and_where_the_fixed_wings_are():
    # The world's radar scanned only for radar.duration_s, so an informed search asked for
    # later (the fleet left loitering, or a second search after a plan flown) was planned
    # from that first map, the vessels since moved by up to 3 m/s, and from the runway.
    # The radar keeps turning now; the station keeps one map's worth of revolutions.
    import numpy as np

    from albatross.scenario import place_vessels
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, scan_legs=False),
          vessels=R(s.vessels, speed_min_mps=2.5, speed_max_mps=3.0))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    rng = np.random.default_rng(3)
    first = place_vessels(s, rng)
    scans, now = simulate_radar(s, first, rng, duration_s=60.0)  # 24 revolutions, to 60 s
    for sc in scans:
        gs.on_radar(op.RadarScanMsg(1, sc.t0, sc.t.tolist(), sc.xy[:, 0].tolist(),
                                    sc.xy[:, 1].tolist(), sc.sigma_m.tolist()))
    assert gs.status(60.0).radar_scans == 24 and len(gs.scans) == gs.radar_window + 2
    gs.set_time(60.0)
    fw.send(fw.make(wire.State, t=60.0, role=wire.Role.FIXED_WING, mode=int(wire.Mode.LOITER),
                    armed=True, x=120.0, y=250.0, z=100, vx=-25.0, vy=0.0, vz=0, pos_std=3,
                    battery=1))
    hub.poll_all()
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=60.0)
    assert gs.phase == "sending", gs.message
    info = gs.plan.informed
    assert info.t_map == pytest.approx(60.0)
    vp = gs.plan.vehicles[0]
    assert np.allclose(vp.start.xy, [120.0, 250.0]) and np.allclose(vp.start.heading, [-1, 0])
    # Every vessel is found where it is now, not where the first map had it (75+ m away).
    centres = info.centres
    for v0, v in zip(first, now, strict=True):
        assert np.hypot(v.x - v0.x, v.y - v0.y) > 60.0
        d = np.hypot(*(centres - [v.x, v.y]).T).min()
        assert d < 30.0, (v, centres)


def test_informed_fleet_routes_start_where_the_scan_legs_end():
    import numpy as np

    from albatross.scenario import place_vessels
    from groundstation.planner import scan_leg_paths, start_poses
    from sitl.world.radar import simulate_radar

    s, hub, gs, fws, got = _legs_station()
    legs = scan_leg_paths(s, start_poses(s, 2), s.radar.duration_s - 4.0)
    _ack_plan(fws[101], 1, 5.0)
    _see_target(s, gs, fws[101], hub, 6.0, 2)  # seen from the leg: not yet confirmed
    rng = np.random.default_rng(5)
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    gs.tick(s.radar.duration_s)
    hub.poll_all()
    assert gs.phase == "sending" and gs.status(10.0).detections == 2  # the legs' still count
    for k, i in enumerate(fws):
        h0 = next(m for m in got[i] if m.half == 0 and m.plan_id == 2)
        assert not h0.transit
        assert np.allclose(h0.waypoints[0][:2], legs[k][1])  # the route starts at the leg end
    assert not gs.pending[101].acked  # the leg's acknowledgement is not the routes'
    _ack_plan(fws[101], 2, 11.0)
    _ack_plan(fws[102], 2, 11.0)
    hub.poll_all()
    assert gs.phase == "searching"


def test_ground_station_confirms_only_within_a_search():
    # A fleet loiters until the operator asks for a search; what its cameras see meanwhile
    # must not confirm a target (a long-running fleet confirmed one with no search).
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    target = "ABCDEFG".index(s.vessels.target_type)

    def see(t0: float) -> None:
        for k in range(4):
            gs.set_time(t0 + k)
            fw.send(fw.make(wire.Detection, t=t0 + k, vessel=target, confidence=0.9,
                            x=100.0, y=300.0))
            hub.poll_all()

    see(1.0)
    assert gs.confirmation is None and gs.status(5.0).detections == 0
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=5.0)
    see(6.0)
    c = gs.confirmation
    assert c is not None and gs.phase == "confirmed" and (c.x, c.y) == (100.0, 300.0)
    assert gs.status(10.0).detections == 4


def _station_and_fw(s, **kw):
    """A ground station and one fixed-wing (node 101) on a memory hub."""
    from companion.mesh import MeshNode, MeshRouter
    from groundstation.station import GroundStation

    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), **kw)
    return hub, gs, MeshNode(hub.connect(101), MeshRouter(101, relay=False))


def test_a_confirmation_is_not_before_the_frames_it_confirms():
    # The fleet's station keeps the time of the last world tick it heard; frames of the tick
    # under way come later than that. The heavy fleet test saw seen_t > confirmed_t.
    from groundstation import local_wire as op

    s = tiny_scenario()
    target = "ABCDEFG".index(s.vessels.target_type)
    for shared in (True, False):
        hub, gs, fw = _station_and_fw(s, shared_clock=shared)
        gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=5.0)
        gs.set_time(10.0)
        for t in (10.02, 10.08, 10.14, 10.19):
            fw.send(fw.make(wire.Detection, t=t, vessel=target, confidence=0.9, x=100.0,
                            y=300.0))
        hub.poll_all()
        c = gs.confirmation
        assert c is not None and gs.status(10.0).confirmed_t == c.t
        if shared:
            assert c.t >= 10.14 and c.seen_t < c.t
        else:  # (off SITL the two clocks need not compare: the station's own time)
            assert c.t == 10.0


def test_a_new_search_is_not_confirmed_by_frames_from_before_it():
    # Fleet check of 845cde5: a second informed search, asked for 1.6 s after the first was
    # confirmed, was "confirmed 0.0 s after the start" by detections of frames taken before
    # it (resent or late copies reaching the station after the request).
    from groundstation import local_wire as op

    s = tiny_scenario()
    hub, gs, fw = _station_and_fw(s)

    def heard(t_station: float, t_vehicle: float) -> None:
        gs.set_time(t_station)
        _state(fw, t_vehicle, wire.Mode.SEARCH)
        hub.poll_all()

    heard(50.0, 50.0)  # last heard at 50 s: the States after are lost
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=51.0)
    _see_target(s, gs, fw, hub, 100.0, 4)
    assert gs.phase == "confirmed"
    gs.set_time(110.0)
    gs.start_search(op.SearchRequest(1, "r2", "parallel"), t=110.0)
    _see_target(s, gs, fw, hub, 105.0, 4)  # frames of 105-108 s arriving now
    _see_target(s, gs, fw, hub, 80.0, 4)  # and older ones
    assert gs.confirmation is None and gs.status(110.0).detections == 0
    _see_target(s, gs, fw, hub, 111.0, 4)
    c = gs.confirmation
    assert c is not None and c.seen_t > 110.0 and gs.status(115.0).detections == 4
    # Each vehicle by its own clock: off SITL a companion stamps its mission time, which
    # need not be the station's (here 1000 s behind), and its new frames count.
    heard(1199.0, 199.0)
    gs.set_time(1200.0)
    gs.start_search(op.SearchRequest(1, "r3", "parallel"), t=1200.0)
    _see_target(s, gs, fw, hub, 196.0, 4)  # (196-199 s by its clock: before the request)
    _see_target(s, gs, fw, hub, 201.0, 4)
    assert gs.confirmation is not None and gs.status(1205.0).detections == 4


def test_informed_search_moves_the_relays_when_its_fixed_wings_have_asked():
    # The informed plan flies informed_fixed_wings of the fleet's fixed-wings; the others
    # loiter and never ask for the relay move, so the ground station must not wait for them.
    import numpy as np

    from albatross.scenario import place_vessels
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2"], informed_fixed_wings=1))
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    rng = np.random.default_rng(5)
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=s.radar.duration_s)
    assert gs.phase == "sending" and set(gs.pending) == {101}  # fw2 is not in the plan
    assert gs.supervisor.fixed_wings == {101}
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    got: list[wire.AnyMessage] = []
    fw.on(wire.RelayReposition, got.append)
    _ask_for_the_relays(fw, gs, hub, 40.0)
    assert {m.target for m in got} == {21, 22} and gs.status(40.0).relays_repositioned_t == 40.0


def test_informed_ground_station_re_tasks_on_a_vessel_told_apart():
    # Three frames of a tug where the route will pass over a candidate: the station sends
    # the fixed-wing a new plan without that visit, the rest of the route as it was.
    import numpy as np

    from albatross.scenario import place_vessels
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = tiny_scenario()
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), retask=True)
    rng = np.random.default_rng(6)  # fw1 visits two candidates in half 0, one in half 1
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    t0 = s.radar.duration_s
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=t0)
    visits = gs.plan.informed.visits[0]
    j = next(j for j in range(len(visits) - 1) if visits[j].half == visits[j + 1].half)
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    plans: list[wire.Plan] = []
    fw.on(wire.Plan, plans.append)
    gs.tick(t0)
    hub.poll_all()
    old = [p for p in plans if p.plan_id == 1]
    old_wps = [w for h in sorted(old, key=lambda p: p.half) for w in h.waypoints]
    start = np.array(old_wps[0][:2])
    fw.send(fw.make(wire.State, t=t0 + 1, role=wire.Role.FIXED_WING, mode=int(wire.Mode.SEARCH),
                    armed=True, x=start[0], y=start[1], z=100, vx=0, vy=25, vz=0, pos_std=3,
                    battery=1))
    hub.poll_all()
    for n in range(3):
        t = t0 + 2 + 0.5 * n
        x, y = visits[j].at(t, gs.plan.informed.t_map)
        gs.set_time(t)
        fw.send(fw.make(wire.Detection, t=t, vessel=5, confidence=0.8, x=x, y=y))
        hub.poll_all()
    assert gs.visits_skipped == 1 and gs.message.startswith("re-tasking fw1: visit")
    gs.tick(t0 + 4)
    hub.poll_all()
    # sent until acknowledged (the vehicle already says SEARCH: only an ack tells)
    for k in range(1, 5):
        gs.tick(t0 + 4 + 3.0 * k)
        hub.poll_all()
    assert len([p for p in plans if p.plan_id == 2]) == 10 and not gs.pending[101].acked
    _ack_plan(fw, 2, t0 + 17)
    hub.poll_all()
    gs.tick(t0 + 30)
    hub.poll_all()
    assert len([p for p in plans if p.plan_id == 2]) == 10 and gs.pending[101].acked
    new = sorted([p for p in plans if p.plan_id == 2], key=lambda p: p.half)[::5]
    assert [p.half for p in new] == [0, 1] and all(p.target == 101 for p in new)
    wps = np.array([w[:2] for h in new for w in h.waypoints])
    assert np.allclose(wps[0], start)  # from where the vehicle is
    gone = visits[j].spiral
    assert not any(np.hypot(*(wps - p).T).min() < 1.0 for p in gone)
    # the half's last pass as planned (then laps for the time saved), the second half too
    nxt = visits[j + 1].spiral
    k = int(np.argmin(np.hypot(*(wps - nxt[0]).T)))
    assert np.allclose(wps[k:k + len(nxt)], nxt)
    assert new[1].waypoints == old[1].waypoints
    assert np.allclose(new[0].waypoints[-1][:2], nxt[-1])


def test_ground_station_follows_a_route_round_a_sharp_corner():
    import numpy as np

    from groundstation.retask import FlownRoute as _Route

    # 135° corner at (0, 500): a fillet of R = 76 m never reaches y = 500 on the way round
    w = np.array([[0.0, 0.0], [0.0, 500.0], [-300.0, 200.0], [-300.0, -100.0]])
    r = _Route(0, w, 4, 0)
    for x, y in [(0.0, 300.0), (-10.0, 460.0), (-60.0, 440.0)]:
        r.follow(x, y, 0.0, 25.0)
    assert r.heading_to == 2
    r.follow(-200.0, 300.0, -18.0, -18.0)
    assert r.heading_to == 2
    r.follow(-300.0, 150.0, 0.0, -25.0)
    assert r.heading_to == 3


def test_informed_ground_station_takes_out_a_vessel_seen_while_the_radar_scanned():
    # As the in-process missions do: what the cameras told apart before the plan counts,
    # once the vehicle is heard flying its route.
    import numpy as np

    from albatross.scenario import place_vessels
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = tiny_scenario()
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), retask=True)
    rng = np.random.default_rng(6)
    gs.scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
    t0 = s.radar.duration_s
    from groundstation.planner import plan_from_scans

    visits = plan_from_scans(s, gs.scans, t0, np.random.default_rng([0, 17])).informed.visits
    for n in range(3):
        t = t0 - 5 + 0.5 * n
        x, y = visits[0][0].at(t, t0)
        gs.set_time(t)
        fw.send(fw.make(wire.Detection, t=t, vessel=5, confidence=0.8, x=x, y=y))
        hub.poll_all()
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=t0)
    assert gs.visits_skipped == 0  # not heard flying it yet
    fw.send(fw.make(wire.State, t=t0 + 1, role=wire.Role.FIXED_WING, mode=int(wire.Mode.SEARCH),
                    armed=True, x=0, y=50, z=100, vx=0, vy=25, vz=0, pos_std=3, battery=1))
    hub.poll_all()
    assert gs.visits_skipped == 1


def test_which_fixed_wings_the_relays_wait_for():
    from groundstation.station import asks_for_relays

    def h(*ns):
        return [{"waypoints": [(0.0, float(k), 100.0) for k in range(n)]} for n in ns]
    assert asks_for_relays(h(1, 3)) and asks_for_relays(h(2, 0))  # one half-0 point is enough
    assert not asks_for_relays(h(0, 4))   # past half 0 from the start
    assert not asks_for_relays(h(1, 0))   # nothing to fly: the companion ignores the plan


def test_ground_station_waits_for_the_fixed_wings_with_a_first_half(monkeypatch):
    import numpy as np

    import groundstation.planner as gplan
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    s = R(s, fleet=R(s.fleet, fixed_wings=["fw1", "fw2", "fw3"]))
    plan = gplan.make_plan(s, "parallel")
    assert [vp.id for vp in plan.vehicles] == ["fw1", "fw2", "fw3"]
    plan.vehicles[0].halves[0] = plan.vehicles[0].halves[0][:1]  # one point: asks
    plan.vehicles[1].halves[0] = np.zeros((0, 2))                # none: past half 0
    monkeypatch.setattr(gplan, "make_plan", lambda *a, **k: plan)
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=1.0)
    assert gs.supervisor.fixed_wings == {101, 103} and gs.supervisor.issued_at is None


def test_relays_move_at_once_when_no_fixed_wing_has_a_first_half(monkeypatch):
    # An informed map with nothing in the near half leaves every half 0 empty: nobody will
    # ask, so the ground station orders the second configuration with the plan.
    import numpy as np

    import groundstation.planner as gplan
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    s = tiny_scenario()
    plan = gplan.make_plan(s, "parallel")
    for vp in plan.vehicles:
        vp.halves[0] = np.zeros((0, 2))
    monkeypatch.setattr(gplan, "make_plan", lambda *a, **k: plan)
    hub = MemoryHub()
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    relay = MeshNode(hub.connect(21), MeshRouter(21, relay=False))
    got: list[wire.AnyMessage] = []
    relay.on(wire.RelayReposition, got.append)
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=1.0)
    gs.tick(1.0)
    hub.poll_all()
    assert gs.supervisor.fixed_wings == frozenset() and gs.status(1.0).relays_repositioned_t == 1.0
    assert 21 in {m.target for m in got}
