"""A vehicle lost, re-planned for, and back: the ground station's side.

Fast: the real GroundStation on a memory hub, the vehicles' States sent by hand; one short
in-process mission with a companion killed (marked ``sitl``).
"""

from __future__ import annotations

import logging

import msgspec
import numpy as np
import pytest

from albatross.nodes import node_ids
from albatross.scenario import default_scenario, place_vessels
from companion import wire
from companion.bus import MemoryHub
from companion.mesh import MeshNode, MeshRouter
from groundstation import local_wire as op
from groundstation.station import GroundStation
from groundstation.vehicle_loss import DEFAULT_LOST_S, LossWatch
from sitl.world.radar import simulate_radar

R = msgspec.structs.replace


class _Fleet:
    """The station and a mesh node per vehicle, on one memory hub."""

    def __init__(self, s, names, **kw) -> None:
        self.s = s
        self.hub = MemoryHub()
        self.ids = node_ids(s)
        self.gs = GroundStation(s, MeshNode(self.hub.connect(0), MeshRouter(0, relay=False)),
                                **kw)
        self.nodes = {n: MeshNode(self.hub.connect(self.ids[n]),
                                  MeshRouter(self.ids[n], relay=False)) for n in names}

    def state(self, name, t, x=0.0, y=0.0, vx=0.0, vy=25.0, mode=wire.Mode.SEARCH,
              role=wire.Role.FIXED_WING, **progress) -> None:
        node = self.nodes[name]
        node.send(node.make(wire.State, t=t, role=int(role), mode=int(mode), x=x, y=y,
                            vx=vx, vy=vy, **progress))

    def step(self, t) -> None:
        self.gs.set_time(t)
        self.gs.node.poll()
        self.gs.tick(t)

    def fly(self, name, t, along: np.ndarray, k: int, **progress) -> None:
        """A State of ``name`` at waypoint ``k`` of ``along``, heading to the next
        (``progress``: the State's ``plan_id`` and ``wp``, if given)."""
        a, b = along[k], along[min(k + 1, len(along) - 1)]
        d = (b - a) / max(np.linalg.norm(b - a), 1e-9) * 25.0
        self.state(name, t, float(a[0]), float(a[1]), float(d[0]), float(d[1]), **progress)


def test_a_vehicle_is_lost_after_the_silence_and_not_before(caplog):
    s = default_scenario()
    f = _Fleet(s, ["fw1", "fw2"])
    lost_s = f.gs.loss.lost_s
    assert lost_s == s.mission.vehicle_lost_s == DEFAULT_LOST_S == 45.0
    caplog.set_level(logging.WARNING)
    t = 0.0
    while t < 40.0:  # fw2 heard every second; fw1 with a 30 s gap (a lossy mesh's)
        f.state("fw2", t)
        if not 5.0 < t < 35.0:
            f.state("fw1", t)
        f.step(t)
        t += 0.5
    assert not f.gs.loss.lost and "lost" not in caplog.text
    for k in range(200):  # fw1 goes silent at 39.5 s
        t = 40.0 + 0.25 * k
        f.state("fw2", t)
        f.step(t)
        lost = f.gs.loss.is_lost(f.ids["fw1"])
        assert lost == (t - 39.5 > lost_s), t
    st = f.gs.status(t)
    v1 = next(v for v in st.vehicles if v.name == "fw1")
    v2 = next(v for v in st.vehicles if v.name == "fw2")
    assert v1.lost and v1.silent_s == pytest.approx(t - 39.5) and not v2.lost
    assert st.lost == ["fw1"]
    # once, in the words the fleet's tests look for; on the operators' wire too
    assert caplog.text.count("vehicle fw1 lost (silent for 45.2 s)") == 1
    back = op.decode(op.encode(st), op.StationStatus)
    assert back is not None and back.lost == ["fw1"]
    # heard again: back, and said so
    f.state("fw1", t + 1.0)
    f.step(t + 1.0)
    assert not f.gs.loss.lost and "vehicle fw1 back (heard again after" in caplog.text
    assert f.gs.status(t + 1.0).lost == []


def test_the_loss_watch_refuses_a_silence_that_is_not_a_time():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="lost_s"):
            LossWatch({1: "fw1"}, bad)


def _informed_fleet(seed=3):
    s = default_scenario()
    f = _Fleet(s, ["fw1", "fw2"], seed=seed)
    rng = np.random.default_rng(seed)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    for sc in scans:
        f.gs.on_radar(op.RadarScanMsg(1, sc.t0, sc.t.tolist(), sc.xy[:, 0].tolist(),
                                      sc.xy[:, 1].tolist(), sc.sigma_m.tolist()))
    t = s.radar.duration_s
    f.step(t)
    f.gs.start_search(op.SearchRequest(1, "r1", "informed"), t)
    assert f.gs.phase == "sending" and f.gs.plan.informed is not None
    return s, f, t


def _route(f, name) -> np.ndarray:
    m = f.gs.pending[f.ids[name]].msgs
    return np.array([w[:2] for w in m[0]["waypoints"] + m[1]["waypoints"]], float)


def _acks(f, t) -> None:
    for n, node in f.nodes.items():
        p = f.gs.pending.get(f.ids[n])
        if p is not None:
            node.send(node.make(wire.Command, t=t, target=0,
                                code=int(wire.CommandCode.PLAN_RECEIVED),
                                params=[float(p.plan_id)]))


def test_a_lost_fixed_wing_s_candidates_are_re_planned_among_the_others():
    s, f, t = _informed_fleet()
    gs = f.gs
    plan = gs.plan
    k1 = [vp.id for vp in plan.vehicles].index("fw1")
    w1, w2 = _route(f, "fw1"), _route(f, "fw2")
    _acks(f, t)
    # both fly: fw1 gets past its first pass, then goes silent
    first = plan.informed.visits[k1][0]
    end1 = int(np.flatnonzero(np.hypot(*(w1 - first.spiral[-1]).T) < 1.5)[0])
    for k in range(1, end1 + 2):
        t += 1.0
        f.fly("fw1", t, w1, k)
        f.fly("fw2", t, w2, 1)
        f.step(t)
    assert gs.phase == "searching"
    lost_from = t
    while t < lost_from + gs.loss.lost_s + 0.5:
        t += 0.5
        f.fly("fw2", t, w2, 1)
        f.step(t)
    assert gs.loss.is_lost(f.ids["fw1"]) and gs.replans == 1
    # no plan for fw1 any more; fw2's new plan flies every visit not flown
    assert f.ids["fw1"] not in gs.pending and f.ids["fw2"] in gs.pending
    assert [vp.id for vp in gs.plan.vehicles] == ["fw2"]
    old_t = plan.informed.t_map
    left = [v for k, vs in enumerate(plan.informed.visits) for j, v in enumerate(vs)
            if not (k == k1 and j == 0)]
    new = gs.plan.informed
    got = np.array([v.centre for v in new.visits[0]])
    for v in left:
        assert np.hypot(*(got - v.at(new.t_map, old_t)).T).min() < 1.0
    assert len(new.visits[0]) == len(left)
    # the plan sent to fw2 flies every one of those passes, from where fw2 is
    w = _route(f, "fw2")
    for v in new.visits[0]:
        for p in v.spiral:
            assert np.hypot(*(w - p).T).min() < 1.5
    assert np.hypot(*(gs.plan.vehicles[0].start.xy - w2[1])) < 1.0
    # its first half lasts as long as the relays' move at least: it does not reach the far
    # half before them
    transit = gs.relay_orders.command.transit_s
    lap_s = (10.0 - 4 * (2 - np.pi / 2)) * s.fixed_wing.min_turn_radius / 25.0
    assert gs.plan.metrics.half0_time_s["fw2"] >= transit - lap_s / 2
    # fw1 heard again: it gets a plan back, the visits left shared out with it
    t += 1.0
    f.fly("fw1", t, w1, end1 + 1)
    f.fly("fw2", t, w, 1)
    f.step(t)
    assert not gs.loss.lost and gs.replans == 2
    assert {vp.id for vp in gs.plan.vehicles} == {"fw1", "fw2"}
    assert f.ids["fw1"] in gs.pending and not gs.pending[f.ids["fw1"]].acked
    assert sum(len(vs) for vs in gs.plan.informed.visits) == len(left)
    st = gs.status(t)
    assert st.replans == 2 and st.lost == []


def _pattern_fw1_lost():
    """Parallel lines, fw1 lost after three waypoints' States: the fleet, the time, the
    routes as first sent, fw1's plan id and the waypoint it flew towards, and the others'
    progress when it was lost."""
    s = default_scenario()
    f = _Fleet(s, ["fw1", "fw2", "fw3"])
    gs = f.gs
    t = 0.0
    gs.start_search(op.SearchRequest(1, "p1", "parallel"), t)
    routes = {n: _route(f, n) for n in ("fw1", "fw2", "fw3")}
    pid = gs.pending[f.ids["fw1"]].plan_id
    _acks(f, t)
    for k in range(1, 4):
        t += 1.0
        for n, w in routes.items():
            f.fly(n, t, w, k)
        f.step(t)
    # fw1 flies towards waypoint h: its lane from the one before is not flown
    h = gs.progress.passed(f.ids["fw1"])
    assert 3 <= h <= 4
    silent = t
    passed = {}
    while t < silent + gs.loss.lost_s + 0.5:
        t += 0.5
        for n in ("fw2", "fw3"):
            f.fly(n, t, routes[n], 3)
        if not gs.loss.lost:
            passed = {n: gs.progress.passed(f.ids[n]) for n in ("fw2", "fw3")}
        f.step(t)
    assert gs.loss.is_lost(f.ids["fw1"]) and f.ids["fw1"] not in gs.pending
    return f, t, routes, pid, h, passed


def test_a_lost_fixed_wing_s_lanes_go_to_the_others_and_come_back_to_it():
    f, t, routes, _, h, passed = _pattern_fw1_lost()
    gs = f.gs
    left1 = routes["fw1"][h - 1:]
    new = np.vstack([_route(f, n) for n in ("fw2", "fw3")])
    for p in left1:  # every waypoint fw1 had left is flown by one of the others
        assert np.hypot(*(new - p).T).min() < 1e-6
    # and each keeps its own lanes
    for n in ("fw2", "fw3"):
        w = _route(f, n)
        for p in routes[n][passed[n]:]:
            assert np.hypot(*(w - p).T).min() < 1e-6
    # fw1 back: it gets its lanes back (a new plan, as a restarted companion needs)
    t += 1.0
    f.fly("fw1", t, routes["fw1"], 3)
    f.step(t)
    w = _route(f, "fw1")
    assert gs.pending[f.ids["fw1"]].plan_id == gs.plan_id
    for p in left1:
        assert np.hypot(*(w - p).T).min() < 1e-6


def test_a_fixed_wing_back_that_flew_on_unheard_is_given_back_only_what_it_has_not_flown():
    """A pattern's fixed-wing lost while it flew on out of the mesh says, heard again, how
    far it got along the plan it was lost with: it is given back its lanes from there on,
    not from where it was last heard."""
    f, t, routes, pid, h, _ = _pattern_fw1_lost()
    gs = f.gs
    w1 = routes["fw1"]
    wp = h + 4  # flew four more waypoints unheard
    t += 1.0
    f.fly("fw1", t, w1, wp - 1, plan_id=pid, wp=wp)
    f.step(t)
    assert gs.pending[f.ids["fw1"]].plan_id == gs.plan_id != pid
    w = _route(f, "fw1")
    for p in w1[wp - 1:]:  # the rest, from the segment it flies
        assert np.hypot(*(w - p).T).min() < 1e-6
    for p in w1[h - 1:wp - 1]:  # not what it flew unheard
        assert np.hypot(*(w - p).T).min() > 1.0


def test_a_lost_relay_s_place_is_taken_by_the_one_the_mesh_misses_least():
    from groundstation.planner import relay_setup
    from groundstation.relays import cover_for_lost

    s = default_scenario()
    cfgs, _, _ = relay_setup(s)
    far = cfgs[1]
    # r13 is on the far half's spine: without it the far half is cut off the base
    cfg, before, after = cover_for_lost(far, {"r13"}, s.fleet.base_station, s.zone.half(1),
                                        s.radio.range_m, s.fixed_wing.altitude_m)
    assert before == 0.0 and after > 0.98 and "r13" not in cfg.ids
    slot = far.positions[far.ids.index("r13")]
    (who,) = [r for r, p in zip(cfg.ids, cfg.positions, strict=True) if p == slot]
    assert who.startswith("r") and who != "r13"  # a lattice relay the others stand in for
    # a lattice corner lost: a relay whose place the others cover stands in for it
    cfg, before, after = cover_for_lost(far, {"r1"}, s.fleet.base_station, s.zone.half(1),
                                        s.radio.range_m, s.fixed_wing.altitude_m)
    assert 0.98 < before < 1.0 and after == 1.0
    # with nothing to gain, nobody moves
    cfg, before, after = cover_for_lost(far, {"r2"}, s.fleet.base_station, s.zone.half(1),
                                        s.radio.range_m, s.fixed_wing.altitude_m)
    assert before == after == 1.0 and cfg.positions == [p for r, p in
                                                         zip(far.ids, far.positions,
                                                             strict=True) if r != "r2"]


def _r13_falls_silent(s):
    """A parallel search; relays r13 and r2 and fw1 heard for 4 s, then r13 silent until it
    is lost. The fleet and the time."""
    f = _Fleet(s, ["fw1", "r13", "r2"])
    gs = f.gs
    gs.start_search(op.SearchRequest(1, "p1", "parallel"), 0.0)
    t = 0.0
    for _ in range(4):
        t += 1.0
        for n in ("r13", "r2"):
            f.state(n, t, role=wire.Role.RELAY, mode=wire.Mode.LOITER, vy=0.0)
        f.state("fw1", t)
        f.step(t)
    while t < 4.0 + gs.loss.lost_s + 1.0:
        t += 0.5
        f.state("fw1", t)
        f.state("r2", t, role=wire.Role.RELAY, mode=wire.Mode.LOITER, vy=0.0)
        f.step(t)
    return f, t


def test_a_lost_relay_is_declared_and_the_move_to_the_far_half_fills_its_place():
    s = default_scenario()
    f, t = _r13_falls_silent(s)
    gs = f.gs
    assert gs.loss.is_lost(f.ids["r13"]) and gs.status(t).lost == ["r13"]
    assert "relay r13 lost: half 0 100.0 % covered by the mesh without it" in gs.message
    cmd = gs.relay_orders.command
    assert "r13" not in {m.id for m in cmd.moves}
    assert gs.supervisor.command == cmd  # the plan's move, when the fixed-wings ask
    cfgs = __import__("groundstation.planner", fromlist=["relay_setup"]).relay_setup(s)[0]
    slot = cfgs[1].positions[cfgs[1].ids.index("r13")]
    assert any((m.x, m.y, m.z) == slot for m in cmd.moves)


def test_a_relay_heard_again_is_back_in_service_and_the_move_takes_it_again():
    """r13 declared lost (the far half's move re-made without it), then heard again: it is
    back in the configuration, the move to the far half is the plan's own again, and every
    relay is ordered to its place. Before, it stayed a spare for good, and with every false
    loss (a relay unheard in transit) the mesh lost a relay and moved others."""
    from groundstation.planner import relay_setup

    s = default_scenario()
    f, t = _r13_falls_silent(s)
    gs = f.gs
    assert gs.loss.is_lost(f.ids["r13"])
    assert "r13" not in {m.id for m in gs.relay_orders.command.moves}
    gs.relay_orders.due(t + 100.0)  # (the orders of the loss sent)
    t += 0.5
    f.state("r13", t, role=wire.Role.RELAY, mode=wire.Mode.LOITER, vy=0.0)
    f.step(t)
    assert not gs.loss.is_lost(f.ids["r13"])
    assert "relay r13 back in service" in gs.message
    cfgs, plan_move, _ = relay_setup(s)
    assert gs.relay_orders.command.moves == plan_move.moves  # the plan's own move again
    assert gs.supervisor.command == gs.relay_orders.command
    orders = {o["target"]: (o["x"], o["y"], o["z"]) for o in gs.relay_orders.due(t + 200.0)}
    assert orders == {f.ids[r]: tuple(p) for r, p in zip(cfgs[0].ids, cfgs[0].positions,
                                                           strict=True)}


def test_a_relay_ordered_to_move_is_not_lost_while_in_transit():
    """LossWatch: a relay excused until the end of its transit is lost only ``lost_s``
    after that end (if still unheard); the station excuses each relay it orders for its
    distance at the relays' speed."""
    w = LossWatch({5: "r1"}, lost_s=45.0)
    w.heard(5, 0.0)
    w.excuse(5, 100.0)
    assert w.due(60.0) == [] and w.due(145.0) == []
    assert w.due(145.5) == [5]
    s = default_scenario()
    f = _Fleet(s, ["fw1", "r1"])
    f.state("r1", 1.0, x=0.0, y=500.0, role=wire.Role.RELAY, mode=wire.Mode.LOITER, vy=0.0)
    f.step(1.0)
    f.gs.relay_orders.order_config([(f.ids["r1"], 1, 0.0, 1500.0, 40.0)])
    f.step(2.0)  # sent: 1000 m at 10 m/s
    from groundstation.station import TRANSIT_SLACK_S

    assert f.gs.loss.excused[f.ids["r1"]] == pytest.approx(
        2.0 + 1000.0 / s.relays.speed_mps + TRANSIT_SLACK_S)


def test_a_fixed_wing_unheard_while_the_relays_move_is_not_lost_for_it():
    """The relays leave for the far half before the fixed-wings have flown the near one
    (to be there when they come): one flying the near half's far lanes is out of the mesh
    meanwhile. A fixed-wing of the search is excused, as each relay is, until the relays'
    transit ends; still unheard ``lost_s`` after that end, it is lost."""
    s = default_scenario()
    fws = ("fw1", "fw2", "fw3")
    f = _Fleet(s, list(fws))
    gs = f.gs
    t = 0.0
    gs.start_search(op.SearchRequest(1, "p1", "parallel"), t)
    routes = {n: _route(f, n) for n in fws}
    _acks(f, t)
    t = 1.0
    for n in fws:
        f.fly(n, t, routes[n], 1)
        node = f.nodes[n]
        node.send(node.make(wire.Command, t=t, target=0,
                            code=int(wire.CommandCode.REQUEST_RELAY_CONFIG), params=[1.0]))
    f.step(t)
    assert gs.supervisor.issued_at == t  # every fixed-wing asked: the relays move
    fw1 = f.ids["fw1"]
    moved = [f.ids[r] for r in s.fleet.relays if f.ids[r] in gs.loss.excused]
    assert moved
    while t < gs.loss.excused[fw1] + gs.loss.lost_s - 1.0:  # fw1 unheard from the move on
        t += 1.0
        for n in ("fw2", "fw3"):
            f.fly(n, t, routes[n], 1)
        f.step(t)
        assert not gs.loss.is_lost(fw1), t
    # (each order is sent three times, each copy excusing from when it is sent)
    end = max(gs.loss.excused[r] for r in moved)
    assert gs.loss.excused[fw1] == pytest.approx(end) and end > 1.0 + gs.loss.lost_s
    f.step(end + gs.loss.lost_s + 0.5)
    assert gs.loss.is_lost(fw1)


@pytest.mark.sitl
def test_a_search_with_a_fixed_wing_killed_still_confirms_the_target():
    """A small zone, the fixed-wings circling while the radar scans; fw1's companion is
    killed at t = 1 s, and the routes made at the map (30 s) give it the target's candidate.
    The station declares fw1 lost 45 s after its last word, gives its visits to fw2, and
    fw2 confirms the target (layout 3)."""
    from sitl.missions.mission import Fault, run_search
    from tests.test_search import small_search_scenario

    s = small_search_scenario()
    s = R(s, fleet=R(s.fleet, scan_legs=False))
    keep: dict = {}
    r = run_search(s, "informed", 3, faults=[Fault.parse("kill:fw1@1")],
                   on_finish=lambda w, st: keep.update(station=st))
    st = keep["station"]
    assert r.fault == "kill:fw1@1" and r.vehicles_lost == 1 and r.replans == 1
    assert st.loss.is_lost(node_ids(s)["fw1"]) and [vp.id for vp in st.plan.vehicles] == ["fw2"]
    assert r.found and not r.false_confirmation
    assert r.time_to_detect_s > 1.0 + st.loss.lost_s  # after the re-plan
    # what was seen after the kill, fw2 saw
    assert {d.sender for d in st.confirmer.detections if d.t > 1.5} == {node_ids(s)["fw2"]}


def test_a_fault_is_parsed_or_refused_with_its_reason():
    from sitl.missions.mission import Fault

    f = Fault.parse("kill:fw1@60")
    assert (f.kind, f.vehicle, f.t, str(f)) == ("kill", "fw1", 60.0, "kill:fw1@60")
    for bad in ("kill:fw1", "stop:fw1@3", "kill:@3", "kill:fw1@x", "kill:fw1@nan",
                "kill:fw1@-1"):
        with pytest.raises(ValueError, match="fault"):
            Fault.parse(bad)


def test_the_mesh_floods_around_a_lost_relay():
    """Base 0 and fixed-wing 11 out of each other's reach, relays 20 and 21 each in reach of
    both: a State from 11 reaches the base through either, and through 21 alone once 20 is
    gone (its node off the hub, as a killed companion's radio)."""
    links = {(0, 20), (0, 21), (11, 20), (11, 21)}
    hub = MemoryHub(link_filter=lambda a, b, key, p: (a, b) in links or (b, a) in links)
    base = MeshNode(hub.connect(0), MeshRouter(0, relay=False))
    fw = MeshNode(hub.connect(11), MeshRouter(11, relay=False))
    relays = {i: MeshNode(hub.connect(i), MeshRouter(i, relay=True)) for i in (20, 21)}
    got: list = []
    base.on(wire.State, got.append)

    def round_trip(t: float) -> None:
        fw.send(fw.make(wire.State, t=t, role=int(wire.Role.FIXED_WING)))
        for _ in range(2):
            for r in list(relays.values()):
                r.poll()
        base.poll()

    round_trip(1.0)
    assert [m.t for m in got] == [1.0]  # once: the second copy is a duplicate
    del relays[20]
    hub.nodes.pop(20)
    round_trip(2.0)
    assert [m.t for m in got] == [1.0, 2.0] and got[-1].hops == 1


def test_the_search_summary_sets_the_found_share_with_a_fault_beside_without():
    from sitl.missions.experiments import method_label, search_key, summarise_search

    def row(seed, found, fault=""):
        return {"method": "informed", "seed": seed, "found": found, "fault": fault,
                "time_to_detect_s": 100.0 if found else float("inf"),
                "false_confirmation": False, "position_error_m": 5.0, "sim_time_s": 100.0,
                "wall_time_s": 10.0, "vehicles_lost": 1 if fault else 0}

    rows = [row(0, True), row(1, True), row(0, True, "kill:fw1@60"),
            row(1, False, "kill:fw1@60")]
    assert method_label(rows[2]) == "informed, kill:fw1@60"
    assert search_key({**rows[2], "footprint": "paper", "camera_rate_hz": 2.0})[4] == \
        "kill:fw1@60"
    s = summarise_search(rows, boot=10)
    assert s["methods"]["informed"]["found_pct"] == 100.0
    assert s["methods"]["informed, kill:fw1@60"]["found_pct"] == 50.0
    r = s["fault_ratios"]["informed, kill:fw1@60"]
    assert (r["layouts"], r["found_ratio"], r["lost_declared"], r["lost_declared_without"]) == \
        (2, 0.5, 2, 0)


def test_a_companion_restarted_before_it_is_lost_gets_the_rest_of_its_route(caplog):
    """Seen flying its plan, fw1 says it loiters halfway along its route (its companion
    restarted within the loss time, with no plan): it is sent the rest under a new id, once."""
    s = default_scenario()
    f = _Fleet(s, ["fw1", "fw2", "fw3"])
    gs = f.gs
    gs.start_search(op.SearchRequest(1, "p1", "parallel"), 0.0)
    routes = {n: _route(f, n) for n in ("fw1", "fw2", "fw3")}
    _acks(f, 0.0)
    t = 0.0
    for k in range(1, 4):
        t += 1.0
        for n, w in routes.items():
            f.fly(n, t, w, k)
        f.step(t)
    old = gs.pending[f.ids["fw1"]].plan_id
    h = gs.progress.passed(f.ids["fw1"])
    caplog.set_level(logging.WARNING)
    for _ in range(2):
        t += 1.0
        p = routes["fw1"][3]
        f.state("fw1", t, float(p[0]), float(p[1]), mode=wire.Mode.LOITER)
        f.step(t)
    assert "fw1 loiters" in caplog.text and "its plan 1 is lost" in caplog.text
    new = gs.pending[f.ids["fw1"]]
    assert new.plan_id > old and not new.acked and caplog.text.count("fw1 loiters") == 1
    w = _route(f, "fw1")
    for q in routes["fw1"][h - 1:]:
        assert np.hypot(*(w - q).T).min() < 1e-6
    # the others fly on with theirs
    assert all(gs.pending[f.ids[n]].plan_id == old for n in ("fw2", "fw3"))


def test_the_relays_move_without_waiting_for_a_lost_fixed_wing_s_request():
    from groundstation.planner import relay_setup
    from groundstation.relay_supervisor import RelayOrders

    s = default_scenario()
    ids = node_ids(s)
    orders = RelayOrders(relay_setup(s)[1], ids)
    orders.new_plan([ids["fw1"], ids["fw2"]], 0.0)
    ask = wire.Command(sender=ids["fw2"], seq=1, t=50.0, target=0,
                       code=int(wire.CommandCode.REQUEST_RELAY_CONFIG), params=[1.0])
    orders.on_command(ask, 50.0)
    assert orders.supervisor.issued_at is None  # fw1 has not asked
    orders.stop_waiting_for(ids["fw1"], 105.0)  # lost before it asked
    assert orders.supervisor.issued_at == 105.0 and orders.due(105.0)


def test_a_lone_fixed_wing_s_replan_aims_no_pass_outside_the_search_area():
    """Every candidate of the map carried on at 3 m/s eastwards for 10 minutes (a lone
    fixed-wing's long route after a loss): the passes are aimed no further out than the
    zone grown by the candidates' margin, inside the relays' reach; before, the fit carried
    them a kilometre and more out of the zone, where the vehicle flew on unheard."""
    from dataclasses import replace

    from groundstation.candidates import ZONE_MARGIN_M
    from groundstation.planner import replan_informed, start_poses

    s, f, _ = _informed_fleet()
    old = f.gs.plan.informed
    east = [replace(v, vel=np.array([3.0, 0.0])) for vs in old.visits for v in vs]
    t = old.t_map + 600.0
    new = replan_informed(s, old, east, t, ["fw2"], start_poses(s, 1),
                          np.random.default_rng(0)).informed
    x0, x1, y0, y1 = s.zone.bounds()
    aims = np.array([aim for _, aim in new.aims])
    assert len(aims) == len(east)
    assert aims[:, 0].max() <= x1 + ZONE_MARGIN_M + 1e-9
    assert aims[:, 0].min() >= x0 - ZONE_MARGIN_M - 1e-9
    assert ((aims[:, 1] >= y0 - ZONE_MARGIN_M) & (aims[:, 1] <= y1 + ZONE_MARGIN_M)).all()
    # (the unclamped prediction of the easternmost is far out: the test tests something)
    assert max(v.at(t, old.t_map)[0] for v in east) > x1 + 1000.0


class _Alone:
    """The informed fleet with fw1 lost (silent after its first State), fw2 flying the whole
    search alone, its re-made plan acknowledged: ``report`` sends fw2's State at waypoint
    ``k`` of that route with its plan's progress."""

    def __init__(self) -> None:
        self.s, f, t = _informed_fleet()
        self.f, gs = f, f.gs
        _acks(f, t)
        w1, w2 = _route(f, "fw1"), _route(f, "fw2")
        t += 1.0
        f.fly("fw1", t, w1, 1)
        f.fly("fw2", t, w2, 1)
        f.step(t)
        silent = t
        while t < silent + gs.loss.lost_s + 0.5:
            t += 0.5
            f.fly("fw2", t, w2, 1)
            f.step(t)
        assert gs.loss.is_lost(f.ids["fw1"]) and gs.replans == 1
        self.fw2 = f.ids["fw2"]
        _acks(f, t)
        f.step(t)
        self.t, self.w = t, _route(f, "fw2")
        self.plan_id = gs.pending[self.fw2].plan_id

    def report(self, t, k, mode=wire.Mode.SEARCH, xy=None, wp=None) -> None:
        x, y = (self.w[k] if xy is None else xy)
        node = self.f.nodes["fw2"]
        node.send(node.make(wire.State, t=t, role=int(wire.Role.FIXED_WING), mode=int(mode),
                            x=float(x), y=float(y), vx=0.0, vy=25.0, plan_id=self.plan_id,
                            wp=k if wp is None else wp))
        self.f.step(t)


def test_a_lone_fixed_wing_heard_again_flies_on_and_what_it_flew_unheard_counts(caplog):
    """fw1 is lost and fw2 flies the search alone; fw2 then flies out of the mesh's reach
    and is lost too (no one is left to re-plan for). Heard again, it is not re-planned (it
    would fly the same visit again, out of reach again: the loop that ran searches to their
    limit); the progress its State reports counts, the visits it flew unheard are flown;
    and a State saying its plan is flown ends the plan, and the round, although it loiters
    over the base."""
    a = _Alone()
    s, f, gs, t, w, fw2, plan_id, report = (a.s, a.f, a.f.gs, a.t, a.w, a.fw2, a.plan_id,
                                            a.report)
    assert gs.pending[fw2].acked and gs.progress.plan_ids[fw2] == plan_id
    for _ in range(2):
        t += 1.0
        report(t, 1)
    visits = gs.plan.informed.visits
    ends = [int(np.flatnonzero(np.hypot(*(w - v.spiral[-1]).T) < 1.5)[0]) for v in visits[0]]
    before = gs.progress.unvisited(visits)
    h = gs.progress.passed(fw2)
    silent2 = t
    while t < silent2 + gs.loss.lost_s + 0.5:  # fw2 out of reach: lost, nobody to fly it
        t += 0.5
        f.step(t)
    assert gs.loss.is_lost(fw2) and gs.replans == 1
    # heard again far along its route (two more passes flown unheard)
    k = [e for e in ends if e >= h][1] + 1
    caplog.set_level(logging.INFO)
    t += 1.0
    report(t, k)
    assert not gs.loss.is_lost(fw2) and gs.replans == 1, "re-planned: the loop"
    assert gs.pending[fw2].plan_id == plan_id and "fw2 back: it flies on" in caplog.text
    left = gs.progress.unvisited(visits)
    assert [id(v) for v in left] == [id(v) for v, e in zip(visits[0], ends, strict=True) if e >= k]
    assert len(left) == len(before) - 2
    # it flies its route's end unheard and comes back to loiter over the base
    t += 60.0
    bx, by, _ = s.fleet.base_station
    report(t, k, wire.Mode.LOITER, xy=(bx, by), wp=len(w))
    assert "fw2 has flown its plan" in caplog.text
    assert "round 2 of the search: plan 2 flown" in caplog.text  # the next round, at once
    assert "is lost (a restarted companion)" not in caplog.text  # it said it flew it


@pytest.mark.parametrize("names_plan", [True, False])
def test_a_fixed_wing_that_left_its_plan_or_lost_it_is_sent_the_rest(names_plan, caplog):
    """fw2, flying its plan, says it loiters over the base: its State naming the plan short
    of its end (it left it: ``failsafe.gcs_loss_action = return``) or naming none (its
    companion restarted). Either way the rest of its route is sent again, from where it
    says it left off; one that says it flew the plan to its end is done with it."""
    s, f, t = _informed_fleet()
    gs = f.gs
    _acks(f, t)
    t += 1.0
    f.step(t)
    w1, w2 = _route(f, "fw1"), _route(f, "fw2")
    fw2 = f.ids["fw2"]
    pid = gs.pending[fw2].plan_id
    node = f.nodes["fw2"]

    def state(t, xy, mode, wp):
        node.send(node.make(wire.State, t=t, role=int(wire.Role.FIXED_WING), mode=int(mode),
                            x=float(xy[0]), y=float(xy[1]), vx=0.0, vy=25.0,
                            plan_id=pid if names_plan else 0, wp=wp))

    for k in (1, 2, 3):
        t += 1.0
        f.fly("fw1", t, w1, 1)
        state(t, w2[k], wire.Mode.SEARCH, k)
        f.step(t)
    caplog.set_level(logging.WARNING)
    bx, by, _ = s.fleet.base_station
    t += 1.0
    f.fly("fw1", t, w1, 1)
    state(t, (bx, by), wire.Mode.LOITER, 3)
    f.step(t)
    new = gs.pending[fw2]
    assert new.plan_id > pid and not new.acked
    why = "it left its plan 1 at waypoint 3" if names_plan else "its plan 1 is lost"
    assert why in caplog.text
    w = _route(f, "fw2")
    for q in w2[3:]:  # the rest, from the waypoint it flew towards
        assert np.hypot(*(w - q).T).min() < 1e-6


@pytest.mark.parametrize("past_trigger", [False, True])
def test_a_lone_fixed_wing_back_in_the_near_half_gets_the_relays_back(past_trigger):
    """fw1 lost, fw2 flies alone and is lost too in the near half: the relays' move, no one
    left to ask for it, goes at once. fw2 heard again flies on with its plan: the relays
    come back to the near half, and the move waits for fw2's request again; heard again
    past the point where it would have asked (it says so), they stay where they went."""
    a = _Alone()
    f, gs, t, fw2, pid, report = a.f, a.f.gs, a.t, a.fw2, a.plan_id, a.report
    t += 1.0
    report(t, 1)
    t1 = t
    while t < t1 + gs.loss.lost_s + 0.5:
        t += 0.5
        f.step(t)
    assert gs.loss.is_lost(fw2) and gs.supervisor.issued_at is not None  # moved, unasked
    route = gs.progress.routes[fw2]
    assert route.half0_len > 3
    trigger = route.relay_after or route.half0_len - 1
    t += 1.0
    report(t, trigger + 1 if past_trigger else 2)
    assert gs.message == "fw2 back: it flies on with its plan"
    assert gs.pending[fw2].plan_id == pid
    if past_trigger:
        assert gs.supervisor.issued_at is not None
    else:
        assert gs.supervisor.issued_at is None and gs.supervisor.fixed_wings == {fw2}


def test_a_state_saying_its_plan_is_flown_while_it_flies_ends_nothing():
    s, f, t = _informed_fleet()
    gs = f.gs
    _acks(f, t)
    t += 1.0
    f.step(t)
    for n in ("fw1", "fw2"):
        node, fid = f.nodes[n], f.ids[n]
        w = _route(f, n)
        node.send(node.make(wire.State, t=t, role=int(wire.Role.FIXED_WING),
                            mode=int(wire.Mode.SEARCH), x=float(w[1][0]), y=float(w[1][1]),
                            vx=0.0, vy=25.0, plan_id=gs.pending[fid].plan_id, wp=len(w)))
    t += 1.0
    f.step(t)
    assert gs.flights.flown_t is None and gs.round == 1
