"""A short seeded fuzz pass over every receive path (``sitl.fuzz.all_targets``).

Each path gets ``ALBATROSS_FUZZ_INPUTS`` inputs (default 3000: random bytes, mutated valid
encodings, in-range messages with extreme fields and forged ids, valid ones): none may
crash its receiver, and the valid inputs must still be accepted. ``bench/fuzz.py`` is the
long run (10^6 inputs a path).
"""

from __future__ import annotations

import os
import random

import pytest

from albatross.fuzz import fuzz_target
from sitl.fuzz import all_targets

N_INPUTS = int(os.environ.get("ALBATROSS_FUZZ_INPUTS", "3000"))
TARGETS = {t.name: t for t in all_targets()}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_no_input_crashes_the_receive_path(name):
    target = TARGETS[name]
    stats = fuzz_target(target, N_INPUTS, seed=0)
    assert stats.crashed == 0, "\n".join(f"{k}: {d} -> {tb}" for k, d, tb in stats.crashes)
    assert stats.accepted > 0 and stats.rejected > 0
    # The valid inputs, each once into a fresh receiver: a path that took none of them would
    # be "total" by refusing everything.
    feed = target.setup()
    seeds = list(target.seeds(random.Random(f"{name}:seeds")))
    taken = sum(bool(feed(s)) for s in seeds)
    assert taken >= (len(seeds) if name.startswith("wire.") else 1), (taken, len(seeds))


def test_parse_key_refuses_digits_int_reads_otherwise():
    from companion import wire

    for sid in ("\u0661", "\u00b2", "\uff11", "\U0001d7d9", "1\u0662", "+1", " 1", "1_0",
                "65536", "", "0x1"):
        with pytest.raises(wire.WireError):
            wire.parse_key(f"albatross/v2/state/{sid}")
        assert wire.decode(wire.encode(wire.State(sender=1, seq=0, role=1)),
                           f"albatross/v2/state/{sid}") is None
    assert wire.parse_key("albatross/v2/state/65535") == ("state", 65535)


def test_a_forged_sender_is_refused_and_a_handler_error_does_not_end_the_loop():
    from companion import wire
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter

    hub = MemoryHub()
    raw = hub.connect(9)
    node = MeshNode(hub.connect(101), MeshRouter(101, relay=True), roster={0, 21, 101})
    got = []

    def boom(msg):
        raise ZeroDivisionError("a handler's bug")

    node.on(wire.State, boom)
    node.on(None, got.append)
    ok = wire.State(sender=21, seq=1, role=2)
    raw.publish("albatross/v2/state/21", wire.encode(ok))
    raw.publish("albatross/v2/state/22", wire.encode(wire.State(sender=22, seq=1, role=2)))
    raw.publish("albatross/v2/state/22", wire.encode(ok))  # claimed sender is not the key's
    raw.publish("albatross/v2/ranges/21", wire.encode(wire.RangeSet(
        sender=21, seq=2, peers=[101, 5000], ranges=[10.0, 20.0])))  # a peer nobody flies
    raw.publish("albatross/v2/detack/21", wire.encode(wire.DetectionAck(
        sender=21, seq=3, target=101, seqs=[1])))  # only the station acknowledges
    node.poll()
    assert got == [ok]
    assert node.drops.counts == {
        "State handler raised ZeroDivisionError": 1, "sender not in the fleet": 1,
        "sender is not the key's": 1, "names an id not in the fleet": 1,
        "station's kind from another node": 1}
    assert node.router.stats.forwarded == 1  # the forgeries are not spread


def test_the_station_refuses_a_state_dated_far_ahead():
    from albatross.scenario import default_scenario
    from companion import wire
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation.station import MAX_AHEAD_S, GroundStation

    gs = GroundStation(default_scenario(), MeshNode(MemoryHub().connect(0),
                                                    MeshRouter(0, relay=False)))
    gs.set_time(100.0)
    gs._on_state(wire.State(sender=101, seq=1, t=100.0 + MAX_AHEAD_S + 1, role=3))
    assert 101 not in gs.views and gs.node.drops.counts == {"State dated ahead": 1}
    gs._on_state(wire.State(sender=101, seq=2, t=100.5, role=3, x=5.0))
    assert gs.views[101].x == 5.0


def test_range_book_and_localization_stay_bounded_under_forged_ids():
    from companion import wire
    from companion.localization import RelativeLocalizer
    from companion.ranging import RangeBook, RangeMeasurement

    book = RangeBook(max_age_s=2.5, owner=101)
    for t in range(3):
        for p in (1, 2, 3, 21):
            book.add(RangeMeasurement(float(t), 101, p, 300.0 + p))
        for k in range(40):  # 40 forged senders of 120 forged peers each, some claiming us
            peers = [10_000 + 120 * k + i for i in range(120)]
            peers[0] = 101 if k % 4 == 0 else peers[0]
            book.add_range_set(wire.RangeSet(sender=5000 + k, seq=t, t=float(t), peers=peers,
                                             ranges=[500.0] * 120))
        book.add_range_set(wire.RangeSet(sender=5999, seq=t, t=1e7, peers=[101],
                                         ranges=[1.0]))  # dated far ahead
    assert len(book._slot) <= book.max_pairs and len(book.agents()) <= book.max_agents
    assert all(len(v) <= book.max_pairs_per_agent for v in book._pairs_of.values())
    assert {1, 2, 3, 21, 101} <= book.agents() and 5999 not in book.agents()
    ids = sorted(book.agents())
    D, S = book.matrix(ids, 2.0)
    loc = RelativeLocalizer()
    res = loc.solve(ids, D, {}, S=S, warm={101: (0.0, 0.0)})
    assert loc.trimmed == 1 and len(res.ids) == len(ids)
    assert sum(res.observed) <= loc.max_agents


def test_the_confirmer_keeps_a_bounded_record(monkeypatch):
    from companion import wire
    from groundstation import confirm

    monkeypatch.setattr(confirm, "MAX_DETECTIONS", 200)
    monkeypatch.setattr(confirm, "MAX_CLUSTERS", 50)
    c = confirm.TargetConfirmer("E")
    for k in range(2000):  # each far from the others: a cluster of its own
        c.add(wire.Detection(sender=101, seq=k, t=1.0 + k * 1e-3, vessel=4, confidence=0.1,
                             x=100.0 * k, y=0.0), 1.0)
    assert len(c.detections) <= 200 and len(c.clusters) <= 50 and c.confirmed is None
    # one cluster hit again and again keeps its latest MAX_PLACES places for the type share
    c = confirm.TargetConfirmer("E")
    for k in range(3 * confirm.MAX_PLACES):
        c.add(wire.Detection(sender=101, seq=k, t=1.0 + k, vessel=4, confidence=0.1,
                             x=0.0, y=0.0), 1.0 + k)
    (cl,) = c.clusters
    assert len(cl.places) == confirm.MAX_PLACES and cl.places[-1][0] == 3.0 * confirm.MAX_PLACES
