"""Relay mesh over the simulated radio: three hops reach the base exactly once."""

import math

import numpy as np
import pytest

from albatross.clock import SimClock
from companion import wire
from companion.bus import MemoryHub
from companion.mesh import MeshNode, MeshRouter, random_first_seq
from sitl.radio.channel import ChannelParams, expected_drop_probability
from sitl.radio.radio_bus import RadioBus

BASE, R1, R2, FW = 0, 1, 2, 11
CHAIN = {BASE: (0.0, 0.0, 0.0), R1: (400.0, 0.0, 30.0), R2: (800.0, 0.0, 30.0),
         FW: (1200.0, 0.0, 30.0)}


def make_chain(params, seed=1, hop_limit=8):
    hub = MemoryHub()
    clock = SimClock()
    nodes = {}
    for i in CHAIN:
        bus = RadioBus(hub.connect(i), lambda: CHAIN, clock, seed, params)
        nodes[i] = MeshNode(bus, MeshRouter(i, relay=i in (R1, R2), hop_limit=hop_limit))
    return hub, clock, nodes


def test_router_rules():
    r = MeshRouter(5, relay=True, hop_limit=3)
    m = wire.State(sender=1, seq=7, role=wire.Role.FIXED_WING)
    d = r.on_receive(m)
    assert d.deliver and d.forward is not None and d.forward.hops == 1
    assert r.on_receive(m) == r.on_receive(m.forwarded()) and not r.on_receive(m).deliver
    assert r.stats.duplicates == 3
    # Received after 2 radio hops: one more would make 3 = hop_limit, allowed.
    assert r.on_receive(wire.State(sender=1, seq=8, hops=1, role=1)).forward is not None
    # Received after 3 radio hops: no further copy.
    d = r.on_receive(wire.State(sender=1, seq=9, hops=2, role=1))
    assert d.deliver and d.forward is None and r.stats.hop_limited == 1
    # Own echo.
    own = wire.State(sender=5, seq=0, role=2)
    r.originate(own)
    assert not r.on_receive(own).deliver
    # Non-relays deliver, never forward.
    leaf = MeshRouter(9, relay=False)
    assert leaf.on_receive(m).forward is None
    # Bounded memory: the oldest identity is forgotten.
    small = MeshRouter(9, relay=False, memory=2)
    for s in range(3):
        small.on_receive(wire.State(sender=1, seq=s, role=1))
    assert small.on_receive(wire.State(sender=1, seq=0, role=1)).deliver
    with pytest.raises(ValueError):
        MeshRouter(1, relay=True, hop_limit=0)


def test_three_hops_exactly_once_lossless():
    hub, clock, nodes = make_chain(ChannelParams(loss=False))
    got = {i: [] for i in CHAIN}
    for i, n in nodes.items():
        n.on(wire.State, got[i].append)
    msg = nodes[FW].make(wire.State, t=0.0, role=wire.Role.FIXED_WING, x=1200.0)
    nodes[FW].send(msg)
    hub.poll_all()
    assert len(got[BASE]) == 1
    assert got[BASE][0].hops == 2  # re-sent by R2 then R1: three radio hops
    assert msgspec_equal_but_hops(got[BASE][0], msg)
    assert len(got[R1]) == 1 and len(got[R2]) == 1 and got[FW] == []
    # The relays heard each other's copies and dropped them as duplicates.
    assert nodes[R2].router.stats.duplicates == 1 and nodes[R1].router.stats.duplicates == 0
    # Direct link base <-> fixed-wing is out of range: nothing but the relay copy arrived.
    assert nodes[BASE].router.stats.received == 1
    # And the way back: a command from the base reaches the fixed-wing once.
    nodes[BASE].send(nodes[BASE].make(wire.Command, t=0.0, target=FW,
                                      code=wire.CommandCode.START_SEARCH))
    got_cmd = []
    nodes[FW].on(wire.Command, got_cmd.append)
    hub.poll_all()
    assert len(got_cmd) == 1 and got_cmd[0].hops == 2


def msgspec_equal_but_hops(a, b):
    import msgspec

    return msgspec.structs.replace(a, hops=0) == msgspec.structs.replace(b, hops=0)


def test_hop_limit_stops_the_flood():
    hub, _, nodes = make_chain(ChannelParams(loss=False), hop_limit=2)
    got = []
    nodes[BASE].on(None, got.append)
    nodes[FW].send(nodes[FW].make(wire.State, t=0.0, role=wire.Role.FIXED_WING))
    hub.poll_all()
    assert got == [] and nodes[R1].router.stats.delivered == 1  # R1 got it after 2 hops


def run_seeded(seed, n=400):
    hub, clock, nodes = make_chain(ChannelParams(), seed=seed)
    got = []
    nodes[BASE].on(wire.State, got.append)
    size = 0
    for k in range(n):
        clock.set(float(k))
        m = nodes[FW].make(wire.State, t=float(k), role=wire.Role.FIXED_WING, x=1200.0)
        size = len(wire.encode(m))
        nodes[FW].send(m)
        hub.poll_all()
    return got, size, nodes


def test_three_hops_real_channel_seeded():
    n = 400
    got, size, nodes = run_seeded(seed=7, n=n)
    seqs = [m.seq for m in got]
    assert len(seqs) == len(set(seqs))  # never twice
    assert all(m.hops == 2 for m in got)
    # Each hop is one independent draw at 400 m: P(arrive) = (1 - p)^3.
    p = expected_drop_probability(400.0, size)
    p_arrive = (1 - p) ** 3
    tol = 4 * math.sqrt(p_arrive * (1 - p_arrive) / n)
    assert abs(len(got) / n - p_arrive) < tol
    assert 0 < len(got) < n
    # Repeatable from the seed; another seed gives another realisation.
    again, _, _ = run_seeded(seed=7, n=n)
    assert [m.seq for m in again] == seqs
    other, _, _ = run_seeded(seed=8, n=n)
    assert [m.seq for m in other] != seqs


def test_radio_bus_respects_range_and_positions():
    hub = MemoryHub()
    clock = SimClock()
    pos = {1: np.zeros(3), 2: np.array([499.0, 0, 0]), 3: np.array([501.0, 0, 0])}
    buses = {i: RadioBus(hub.connect(i), lambda: pos, clock, 0, ChannelParams(loss=False))
             for i in pos}
    got = {i: [] for i in pos}
    for i, b in buses.items():
        b.subscribe("k/*", lambda k, p, i=i: got[i].append(p))
    buses[1].publish("k/1", b"hello")
    hub.poll_all()
    assert got == {1: [], 2: [b"hello"], 3: []}
    assert buses[1].stats.out_of_range == 1
    pos[3] = np.array([100.0, 0, 0])  # moved into range: truth at send time counts
    buses[1].publish("k/1", b"again")
    hub.poll_all()
    assert got[3] == [b"again"]


def test_per_kind_hop_limits():
    from companion.mesh import KIND_HOP_LIMITS, LOCAL_HOP_LIMIT

    assert KIND_HOP_LIMITS[wire.Kind.RANGE_SET] == LOCAL_HOP_LIMIT == 2
    assert KIND_HOP_LIMITS[wire.Kind.POSITION_ESTIMATE] == LOCAL_HOP_LIMIT
    for k in (wire.Kind.STATE, wire.Kind.DETECTION, wire.Kind.PLAN, wire.Kind.COMMAND,
              wire.Kind.RELAY_REPOSITION):  # must reach the base or a fixed-wing
        assert k not in KIND_HOP_LIMITS
    r = MeshRouter(5, relay=True)
    rs = wire.RangeSet(sender=1, seq=0, peers=[2], ranges=[100.0])
    est = wire.PositionEstimate(sender=1, seq=1, agent=1, x=0.0, y=0.0, cov_xx=1.0, cov_yy=1.0)
    # Heard directly (1 radio hop): re-sent once, so the sender's neighbours' neighbours hear it.
    assert r.on_receive(rs).forward.hops == 1 and r.on_receive(est).forward is not None
    # Heard through a relay (2 hops): delivered, not re-sent.
    d = r.on_receive(wire.RangeSet(sender=1, seq=2, hops=1, peers=[2], ranges=[100.0]))
    assert d.deliver and d.forward is None and r.stats.hop_limited == 1
    # A State at the same hop count still floods.
    assert r.on_receive(wire.State(sender=1, seq=3, hops=1, role=1)).forward.hops == 2
    # No kind limits: everything floods up to hop_limit.
    flood = MeshRouter(5, relay=True, kind_hop_limits={})
    assert flood.on_receive(wire.RangeSet(sender=1, seq=2, hops=1, peers=[2],
                                          ranges=[1.0])).forward is not None
    # A kind's limit never exceeds the router's.
    assert MeshRouter(5, relay=True, hop_limit=1,
                      kind_hop_limits={wire.Kind.RANGE_SET: 4}).limit_for(wire.Kind.RANGE_SET) == 1
    assert r.limit_for(wire.Kind.STATE) == 8 and r.limit_for(wire.Kind.RANGE_SET) == 2
    with pytest.raises(ValueError):
        MeshRouter(1, relay=True, kind_hop_limits={wire.Kind.RANGE_SET: 0})


def test_range_sets_travel_two_hops_states_the_whole_chain():
    hub, _, nodes = make_chain(ChannelParams(loss=False))
    got = {i: [] for i in CHAIN}
    for i, n in nodes.items():
        n.on(None, got[i].append)
    fw = nodes[FW]
    fw.send(fw.make(wire.RangeSet, t=0.0, z=30.0, peers=[R2], ranges=[400.0]))
    fw.send(fw.make(wire.State, t=0.0, role=wire.Role.FIXED_WING))
    hub.poll_all()
    kinds = {i: sorted(type(m).__name__ for m in ms) for i, ms in got.items()}
    assert kinds[R2] == ["RangeSet", "State"] and kinds[R1] == ["RangeSet", "State"]
    assert kinds[BASE] == ["State"]  # three hops away: the ranges stay local
    assert nodes[R1].router.stats.hop_limited == 1


def test_forwarded_copies_are_shared_and_the_original_untouched():
    m = wire.decode(wire.encode(wire.State(sender=1, seq=4, role=1)), "albatross/v2/state/1")
    a, b = MeshRouter(5, relay=True), MeshRouter(6, relay=True)
    fa, fb = a.on_receive(m).forward, b.on_receive(m).forward
    assert fa is fb and fa.hops == 1 and m.hops == 0
    # The same message decoded again is the same (cached) object: same copy again.
    again = wire.decode(wire.encode(wire.State(sender=1, seq=4, role=1)), "albatross/v2/state/1")
    assert MeshRouter(7, relay=True).on_receive(again).forward == fa


def test_handlers_by_type_and_registered_late():
    hub = MemoryHub()
    a = MeshNode(hub.connect(1), MeshRouter(1, relay=False))
    b = MeshNode(hub.connect(2), MeshRouter(2, relay=False))
    seen = []
    b.on(wire.State, lambda m: seen.append(("state", m.seq)))
    b.on(None, lambda m: seen.append(("any", m.seq)))
    a.send(a.make(wire.State, t=0.0, role=1))
    hub.poll_all()
    b.on(wire.State, lambda m: seen.append(("late", m.seq)))
    a.send(a.make(wire.State, t=0.0, role=1))
    a.send(a.make(wire.Command, t=0.0, target=2, code=wire.CommandCode.ARM))
    hub.poll_all()
    assert seen == [("state", 0), ("any", 0), ("state", 1), ("any", 1), ("late", 1),
                    ("any", 2)]


def test_radio_geometry_follows_moves_and_other_worlds():
    hub = MemoryHub()
    clock = SimClock()
    pos = {1: np.zeros(3), 2: np.array([100.0, 0, 0])}
    buses = {i: RadioBus(hub.connect(i), lambda: pos, clock, 0, ChannelParams(loss=False))
             for i in pos}
    got = []
    buses[2].subscribe("k/*", lambda k, p: got.append(p))
    buses[1].publish("k/1", b"a")
    pos[2] = np.array([900.0, 0, 0])  # moved out of range at the same time
    buses[1].publish("k/1", b"b")
    # Another medium with its own positions in between.
    hub2 = MemoryHub()
    other = {1: np.zeros(3), 2: np.array([10.0, 0, 0])}
    RadioBus(hub2.connect(1), lambda: other, clock, 0, ChannelParams(loss=False)).publish("k/1",
                                                                                         b"x")
    clock.set(1.0)
    pos[2] = np.array([50.0, 0, 0])
    buses[1].publish("k/1", b"c")
    hub.poll_all()
    assert got == [b"a", b"c"]
    assert buses[1].stats.out_of_range == 1 and buses[1].stats.attempted == 3


def test_mesh_node_drops_a_malformed_message_with_one_log_line(caplog):
    import logging

    hub = MemoryHub()
    raw = hub.connect(1)
    node = MeshNode(hub.connect(2), MeshRouter(2, relay=True))
    got = []
    node.on(None, got.append)
    good = wire.encode(wire.State(sender=1, seq=0, role=1))
    with caplog.at_level(logging.WARNING):
        raw.publish("albatross/v2/state/1", b"\x93garbage")
        raw.publish("albatross/v2/ranges/1", good)  # a State on the RangeSet key
        raw.publish("albatross/v2/state/1", good)
        node.poll()
    assert [m.seq for m in got] == [0] and node.router.stats.received == 1
    assert len([r for r in caplog.records if "dropped message" in r.getMessage()]) == 2


def test_a_restarted_agent_is_heard_only_if_it_does_not_count_from_zero_again():
    hub = MemoryHub()
    relay = MeshNode(hub.connect(R1), MeshRouter(R1, relay=True))
    heard = []
    relay.on(wire.State, heard.append)
    fw = MeshNode(hub.connect(FW), MeshRouter(FW, relay=False))
    for _ in range(3):
        fw.send(fw.make(wire.State, t=0.0, role=wire.Role.FIXED_WING))
    hub.poll_all()
    assert [m.seq for m in heard] == [0, 1, 2]
    # The companion restarts: counting from 0 again, the relay takes its news for repeats.
    fw.close()
    again = MeshNode(hub.connect(FW), MeshRouter(FW, relay=False))
    again.send(again.make(wire.State, t=9.0, role=wire.Role.FIXED_WING))
    hub.poll_all()
    assert len(heard) == 3 and relay.router.stats.duplicates == 1
    # Started at a random first sequence number (as the processes do), it is heard.
    again.close()
    first = random_first_seq()
    fresh = MeshNode(hub.connect(FW), MeshRouter(FW, relay=False), first_seq=first)
    fresh.send(fresh.make(wire.State, t=9.5, role=wire.Role.FIXED_WING))
    hub.poll_all()
    assert heard[-1].t == 9.5 and heard[-1].seq == first
    assert 0 <= first < 2**32 and random_first_seq() != random_first_seq()
