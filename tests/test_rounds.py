"""A search goes on until found: the ground station's next rounds (groundstation.rounds)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from albatross.scenario import VesselPlacement, default_scenario
from groundstation import planner
from groundstation.patterns import Pose
from groundstation.rounds import SWEEPS, next_sweep, sweep_shift


def test_a_pattern_sweeps_again_from_where_the_fixed_wings_are():
    """The next sweep covers the zone again, each fixed-wing from its pose, near half then
    far half; ``offset`` moves the lanes across by half their spacing on even rounds."""
    s = default_scenario()
    first = planner.make_plan(s, "parallel")
    ids = [vp.id for vp in first.vehicles]
    ends = [Pose(vp.halves[1][-1], np.array([0.0, 1.0])) for vp in first.vehicles]
    again = next_sweep(s, "parallel", ids, ends)
    assert [vp.id for vp in again.vehicles] == ids
    assert all(np.allclose(vp.start.xy, e.xy) for vp, e in zip(again.vehicles, ends,
                                                                  strict=True))
    assert again.metrics.coverage_pct >= first.metrics.coverage_pct - 1.0
    assert again.metrics.flyable
    # the same lanes (reverse) or lanes half a spacing across (offset)
    shifted = next_sweep(s, "parallel", ids, ends, sweep_shift("offset", 2))
    assert shifted.metrics.flyable and shifted.metrics.coverage_pct >= 95.0
    for a, b in zip(again.vehicles, shifted.vehicles, strict=True):
        xa, xb = _lane_xs(a.halves[0]), _lane_xs(b.halves[0])
        assert len(xa) >= 3 and len(xb) >= 3
        step = float(np.median(np.diff(xa)))
        assert np.allclose(np.diff(xa), step, atol=1.0)
        # every inner lane of the offset sweep lies halfway between two of the first's
        mid = (xb[1:-1, None] - xa[None, :]) / step
        assert np.allclose(np.min(np.abs(mid), axis=1), 0.5, atol=0.02), (xa, xb)


def _lane_xs(wp: np.ndarray) -> np.ndarray:
    """The x of each lane (a leg along y longer than 100 m) of waypoints ``wp``, sorted."""
    d = np.diff(wp, axis=0)
    along = (np.abs(d[:, 0]) < 1e-6) & (np.abs(d[:, 1]) > 100.0)
    return np.unique(np.round(wp[:-1][along, 0], 3))


def test_sweeps_are_named_and_rounds_count_from_one():
    assert SWEEPS == ("reverse", "offset")
    assert [sweep_shift("offset", k) for k in (1, 2, 3, 4)] == [0.0, 0.5, 0.0, 0.5]
    assert [sweep_shift("reverse", k) for k in (1, 2)] == [0.0, 0.0]
    with pytest.raises(ValueError, match="sweep"):
        sweep_shift("zigzag", 2)
    with pytest.raises(ValueError, match="round"):
        sweep_shift("offset", 0)
    with pytest.raises(ValueError, match="pattern"):
        next_sweep(default_scenario(), "informed", ["fw1"], [Pose(np.zeros(2),
                                                                  np.array([0.0, 1.0]))])


@pytest.mark.sitl
def _hand_over(gs, sc, period: float) -> float:
    """Radar revolution ``sc`` handed to ground station ``gs`` as it ends, and the station
    run then; that time."""
    from groundstation import local_wire as op

    t = sc.t0 + period
    gs.on_radar(op.RadarScanMsg(1, sc.t0, sc.t.tolist(), sc.xy[:, 0].tolist(),
                                sc.xy[:, 1].tolist(), sc.sigma_m.tolist()))
    gs.set_time(t)
    gs.tick(t)
    return t


def test_a_target_outside_the_first_plan_is_found_in_the_next_round():
    """Informed, small zone, every vehicle in lockstep SITL: the target starts 260 m east
    of the zone (outside the radar map's candidates at 30 s) heading west at 3 m/s. The
    first plan visits the other vessels and is flown with no target confirmed; the station
    plans round 2 from the newest radar map, from where the fixed-wings are, sends the
    relays back for the near half, and the target is confirmed on that round."""
    from sitl.missions.mission import place_vessels, run_search
    from tests.test_search import small_search_scenario

    s = small_search_scenario()
    s = msgspec.structs.replace(s, fleet=msgspec.structs.replace(s.fleet, scan_legs=False),
                                mission=msgspec.structs.replace(s.mission, limit_s=900.0))
    seed = 0
    vs = place_vessels(msgspec.structs.replace(s, seed=seed), np.random.default_rng(seed))
    vs[0] = VesselPlacement(vs[0].letter, s.zone.x_max + 260.0, 500.0, 1.5 * math.pi, 3.0,
                            True)
    keep: dict = {}
    r = run_search(s, "informed", seed, vessels=vs,
                   on_finish=lambda w, st: keep.update(station=st))
    st = keep["station"]
    assert r.found and not r.false_confirmation, st.message
    assert r.rounds == 2 and len(st.round_starts) == 2
    first = st.round_starts[0]
    # the first plan had no candidate near the target's start; the second is made later
    assert st.round_starts[1] > first + 10.0
    assert r.time_to_detect_s > st.round_starts[1]
    assert st.plan.informed.t_map > first  # planned from a newer map


def test_an_informed_round_leaves_out_the_vessels_the_cameras_told_apart():
    """Re-tasking on, the next informed round plans from the newest map without the
    candidates of vessels the cameras identified as other types lately (three frames of
    a D where a single candidate is predicted), its other visits kept; an identification
    older than IDENTIFIED_FOR_S, or re-tasking off, leaves the round's plan whole."""
    from albatross.scenario import place_vessels
    from companion import wire
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import IDENTIFIED_FOR_S, GroundStation
    from sitl.world.radar import simulate_radar

    s = default_scenario()
    rng = np.random.default_rng(3)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng, duration_s=s.radar.duration_s)
    period = s.radar.scan_period_s

    def round_two(retask: bool, t_round: float) -> tuple[planner.Plan, planner.Plan]:
        hub = MemoryHub()
        gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)),
                           retask=retask)
        fw = MeshNode(hub.connect(101), MeshRouter(101, relay=False))
        gs.start_search(op.SearchRequest(1, "r1", "informed"), t=0.0)
        for sc in scans:
            _hand_over(gs, sc, period)
        first = gs.plan
        info = first.informed
        v = next(v for r in info.visits for v in r if v.extent <= 30.0)
        for k in range(3):  # a D, three frames at 90 s, where v's candidate is predicted
            t = 90.0 + 0.5 * k
            x, y = v.at(t, info.t_map)
            gs.set_time(t)
            fw.send(fw.make(wire.Detection, t=t, vessel=3, confidence=0.8, x=x, y=y))
            hub.poll_all()
        gs._next_round(t_round)
        return first, gs.plan

    first, left = round_two(True, 100.0)
    n = sum(len(r) for r in first.informed.visits)
    got = [v.centre for r in left.informed.visits for v in r]
    assert left is not first and len(got) == n - 1
    assert sum(v.p_target for r in left.informed.visits for v in r) == pytest.approx(1.0)
    for retask, t_round in ((False, 100.0), (True, 91.0 + IDENTIFIED_FOR_S + 5.0)):
        _, whole = round_two(retask, t_round)
        assert sum(len(r) for r in whole.informed.visits) == n


def test_a_first_round_leaves_unlikely_near_half_clusters_to_the_next_round():
    """Under the expected objective with rounds on, the first round's plan leaves the near
    half's clusters of probability below FIRST_ROUND_DEFER_P out of its routes (layout 0
    has one at P 0.001, more under 0.1), and the next round visits them; the makespan
    objective, or a search without rounds (no next round to leave them to), visits every
    cluster."""
    from albatross.scenario import place_vessels
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation
    from sitl.world.radar import simulate_radar

    s = default_scenario()
    rng = np.random.default_rng(0)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng, duration_s=s.radar.duration_s)
    period = s.radar.scan_period_s

    def first_plan(**kw) -> GroundStation:
        hub = MemoryHub()
        gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)), **kw)
        gs.start_search(op.SearchRequest(1, "r1", "informed"), t=0.0)
        for sc in scans:
            _hand_over(gs, sc, period)
        assert gs.plan is not None and gs.round == 1
        return gs

    def visited(plan: planner.Plan, xy: np.ndarray) -> bool:
        return any(np.hypot(*(v.centre - xy)) < 1.0 for r in plan.informed.visits for v in r)

    gs = first_plan(objective="expected")
    info = gs.plan.informed
    left = list(info.deferred)
    assert left and gs.plan.metrics.extra["deferred"] == len(left)
    centres = [info.centres[i] for i in left]
    for i, centre in zip(left, centres, strict=True):
        assert centre[1] <= s.zone.split_y  # a near-half cluster
        assert sum(info.p_target[j] for j in info.clusters[i]) < planner.FIRST_ROUND_DEFER_P
        assert not visited(gs.plan, centre)
    assert sum(len(r) for r in info.visits) == len(info.clusters) - len(left)
    gs._next_round(200.0)
    assert gs.round == 2 and not gs.plan.informed.deferred
    # (the same scans: the same candidates, at rest)
    assert all(visited(gs.plan, c) for c in centres)
    for kw in ({"objective": "makespan"}, {"objective": "expected", "rounds": False}):
        whole = first_plan(**kw).plan
        assert not whole.informed.deferred, kw
        assert all(visited(whole, c) for c in centres), kw


def test_a_plan_leaves_out_only_what_would_delay_it():
    """Two unlikely near-half clusters are left out beside a likely far-half one; alone,
    both are visited (a plan with nothing to fly would end its round at once); and one a
    fixed-wing can visit while it would wait for the relays anyway is visited."""
    s = default_scenario()
    starts = planner.start_poses(s, 2)
    ends: list[float] = []

    def routed(centres, p) -> planner._Router:
        n = len(p)
        c = planner._Clusters([[i] for i in range(n)], np.array(centres, float),
                              np.zeros((n, 2)), np.zeros(n), [None] * n,
                              p=np.array(p, float))
        r = planner._Router(s, 30.0, c, 0, [], list(starts), "expected", defer_below=0.02)
        r.route_half(0, np.random.default_rng(0))
        r.fill_wait()
        ends.append(float(r.elapsed.max()))  # when the first half ends
        r.wait_for_relays()
        r.route_half(1, np.random.default_rng(1))
        return r

    r = routed([[0, 400], [300, 600], [0, 1800]], [0.01, 0.01, 0.98])
    assert r.deferred == [0, 1]
    assert [v.half for vs in r.visits for v in vs] == [1]
    r = routed([[0, 400], [300, 600]], [0.01, 0.01])
    assert r.deferred == [] and sum(len(vs) for vs in r.visits) == 2
    # a likely cluster far to the west keeps one fixed-wing busy; the other, idle, visits
    # the unlikely one near the runway in that time, with no later end of the first half
    far_west = [[-900, 1000], [0, 1800]]
    routed(far_west, [0.5, 0.5])  # (the first half's end without it: ends[-2])
    r = routed(far_west + [[200, 300]], [0.5, 0.49, 0.01])
    assert r.deferred == []
    assert sorted(len([v for v in vs if v.half == 0]) for vs in r.visits) == [1, 1]
    assert ends[-1] == pytest.approx(ends[-2])


def test_an_anytime_informed_start_plans_from_the_first_revolutions_and_firms_up():
    """Anytime: the station plans from the revolutions so far as soon as their map holds a
    candidate (after ANYTIME_REVOLUTIONS of them, long before the 30 s map), plans again
    only when a firmer map's candidates differ, and stops waiting at the full map; all in
    the search's first round. Without it, the plan waits for the full map."""
    from albatross.scenario import place_vessels
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import ANYTIME_REVOLUTIONS, GroundStation
    from sitl.world.radar import simulate_radar

    s = default_scenario()
    rng = np.random.default_rng(3)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng, duration_s=s.radar.duration_s)
    period = s.radar.scan_period_s
    plans: dict[bool, list] = {}
    for anytime in (True, False):
        hub = MemoryHub()
        gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)),
                           anytime=anytime, objective="expected")
        gs.start_search(op.SearchRequest(1, "r1", "informed"), t=0.0)
        sent = plans.setdefault(anytime, [])
        for sc in scans:
            t = _hand_over(gs, sc, period)
            if gs.plan is not None and (not sent or sent[-1][1] is not gs.plan):
                sent.append((t, gs.plan))
        assert gs.round == 1 and gs.phase == "sending"
        assert gs._deferred is None  # the full map: no more waiting
    first_t, first = plans[True][0]
    assert first_t <= ANYTIME_REVOLUTIONS * period + 1e-6 < s.radar.duration_s
    assert first.informed.t_map < s.radar.duration_s and first.informed.objective == "expected"
    # later plans only from firmer maps, each ANYTIME_REVOLUTIONS revolutions apart at least
    ts = [t for t, _ in plans[True]]
    assert all(b - a >= ANYTIME_REVOLUTIONS * period - 1e-6 for a, b in
               zip(ts, ts[1:], strict=False))
    assert len(plans[True]) <= 1 + len(scans) // ANYTIME_REVOLUTIONS
    (t_full, full), = plans[False]
    assert t_full >= s.radar.duration_s - 1e-6 and full.informed.t_map >= s.radar.duration_s


def test_the_command_lines_offer_the_planners_objectives():
    from groundstation.cli.planning_args import OBJECTIVES

    assert OBJECTIVES == planner.OBJECTIVES


@pytest.mark.parametrize("rounds,limit_s,want", [(True, 3600.0, "planned"),
                                                 (False, 3600.0, "failed"),
                                                 (True, 45.0, "flown")])
def test_an_informed_search_whose_first_map_is_empty_plans_on_a_later_one(rounds, limit_s,
                                                                          want):
    """The radar's first map (30 s) holds no return, the next one the vessels: with rounds
    the station does not give up but plans again on the map at 60 s, from where the
    fixed-wings are; without rounds (one sweep) the search fails as before; past the
    mission's limit it ends there."""
    from albatross.scenario import place_vessels
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation, Phase
    from sitl.world.radar import simulate_radar

    s = msgspec.structs.replace(default_scenario(), mission=msgspec.structs.replace(
        default_scenario().mission, limit_s=limit_s))
    rng = np.random.default_rng(3)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng, duration_s=2 * s.radar.duration_s)
    period = s.radar.scan_period_s
    gs = GroundStation(s, MeshNode(MemoryHub().connect(0), MeshRouter(0, relay=False)),
                       rounds=rounds)
    gs.start_search(op.SearchRequest(1, "r1", "informed"), t=0.0)
    for sc in scans:
        empty = sc.t0 < s.radar.duration_s
        gs.on_radar(op.RadarScanMsg(1, sc.t0, [] if empty else sc.t.tolist(),
                                    [] if empty else sc.xy[:, 0].tolist(),
                                    [] if empty else sc.xy[:, 1].tolist(),
                                    [] if empty else sc.sigma_m.tolist()))
        gs.set_time(sc.t0 + period)
        gs.tick(sc.t0 + period)
        if sc.t0 + period == s.radar.duration_s:
            assert gs.plan is None
            if want == "failed":
                assert gs.phase == Phase.FAILED and "no candidate" in gs.message
                return
            assert gs.phase == Phase.PLANNING and "trying again" in gs.message, gs.message
    if want == "flown":
        assert gs.plan is None and gs.phase == Phase.FLOWN and "limit" in gs.message
        return
    assert gs.plan is not None and gs.phase == Phase.SENDING, gs.message
    assert gs.plan.informed.t_map == pytest.approx(2 * s.radar.duration_s)
    assert len(gs.plan.informed.candidates) >= 3 and gs.round == 1
