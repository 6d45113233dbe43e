"""Acknowledged delivery of detections (companion.delivery): what a lossy mesh loses is
sent again until the ground station acknowledges it, and counted there once."""

import logging

import msgspec
import pytest

from companion import wire
from companion.bus import MemoryHub
from companion.delivery import DetectionInbox, DetectionOutbox
from companion.mesh import MeshNode, MeshRouter


def _det(seq, t=10.0, x=500.0, sender=12):
    return wire.Detection(sender=sender, seq=seq, t=t, vessel=4, confidence=0.8, x=x,
                          y=900.0, std=5.0)


class _Seq:
    def __init__(self, start):
        self.n = start

    def __call__(self):
        self.n += 1
        return self.n


def test_unacknowledged_detections_are_resent_with_fresh_seqs_and_backing_off():
    box = DetectionOutbox(ack_timeout_s=5.0, max_wait_s=20.0)
    box.sent(_det(1), 10.0)
    seq = _Seq(100)
    assert box.resend(14.9, seq) == []
    first = box.resend(15.0, seq)
    assert [m.seq for m in first] == [101]
    assert first[0] == msgspec.structs.replace(_det(1), seq=101)
    # waits 10 s, then 20 s, then stays at 20 s
    times = []
    for t in [x * 0.5 for x in range(31, 200)]:
        if box.resend(t, seq):
            times.append(t)
    assert times[:4] == [25.0, 45.0, 65.0, 85.0]
    assert box.stats.sent == 1 and box.stats.resent == 5


def test_an_ack_of_any_copy_clears_the_detection_and_counts_it_recovered():
    box = DetectionOutbox()
    box.sent(_det(1), 0.0)
    box.sent(_det(2, x=600.0), 0.0)
    (copy, _) = box.resend(5.0, _Seq(10))
    assert copy.seq == 11
    assert box.ack([11]) == 1  # the resent copy of seq 1 got through
    assert box.ack([1, 11]) == 0  # a late ack of the first copy: already forgotten
    assert len(box) == 1
    assert box.ack([2]) == 1
    assert len(box) == 0 and box.resend(100.0, _Seq(20)) == []
    assert (box.stats.acked, box.stats.recovered) == (2, 1)


def test_resends_come_a_few_at_a_time_oldest_first():
    box = DetectionOutbox(burst=2)
    for i in range(5):
        box.sent(_det(i, x=100.0 * i), 0.0)
    seq = _Seq(100)
    assert [m.x for m in box.resend(5.0, seq)] == [0.0, 100.0]
    assert [m.x for m in box.resend(5.04, seq)] == [200.0, 300.0]
    assert [m.x for m in box.resend(5.08, seq)] == [400.0]


def test_a_full_outbox_gives_up_the_oldest_with_a_log_line(caplog):
    box = DetectionOutbox(capacity=2)
    with caplog.at_level(logging.WARNING, logger="companion.delivery"):
        for i in range(3):
            box.sent(_det(i, x=100.0 * i), 0.0)
    assert len(box) == 2 and box.stats.dropped == 1
    assert "gave up detection seq 0" in caplog.text
    assert box.ack([0]) == 0 and box.ack([1, 2]) == 2


def test_only_the_latest_copies_seqs_are_remembered():
    box = DetectionOutbox(ack_timeout_s=1.0, max_wait_s=1.0, max_copies=3)
    box.sent(_det(1), 0.0)
    seq = _Seq(100)
    for t in range(1, 6):
        assert len(box.resend(float(t), seq)) == 1  # copies 101..105
    # Copies 1, 101 and 102 are forgotten: a very late acknowledgement of them clears nothing.
    assert box.ack([1, 101, 102]) == 0 and len(box) == 1
    assert box.ack([103]) == 1 and len(box) == 0
    assert box.stats.recovered == 1


def test_the_inbox_remembers_the_latest_detections_only():
    box = DetectionInbox(memory=2)
    for x in (1.0, 2.0, 3.0):
        assert box.receive(_det(int(x), x=x))
    assert not box.receive(_det(9, x=3.0)) and not box.receive(_det(10, x=2.0))
    assert box.receive(_det(11, x=1.0))  # forgotten: taken as new


def test_bad_outbox_and_inbox_settings_are_refused():
    with pytest.raises(ValueError):
        DetectionOutbox(ack_timeout_s=0.0)
    with pytest.raises(ValueError):
        DetectionOutbox(ack_timeout_s=30.0, max_wait_s=20.0)
    with pytest.raises(ValueError):
        DetectionOutbox(burst=0)
    with pytest.raises(ValueError):
        DetectionOutbox(max_copies=0)
    with pytest.raises(ValueError):
        DetectionInbox(ack_every_s=0.0)
    with pytest.raises(ValueError):
        DetectionInbox(memory=0)


def test_the_inbox_uses_a_resent_copy_once_and_acknowledges_every_copy():
    box = DetectionInbox(ack_every_s=1.0)
    assert box.receive(_det(1))
    assert not box.receive(_det(7))  # the same detection, resent as seq 7
    assert box.receive(_det(8, x=501.0))  # another one
    assert box.receive(_det(3, sender=13))
    assert box.acks(0.0) == [(12, [1, 7, 8]), (13, [3])]
    assert box.acks(0.5) == []
    assert not box.receive(_det(9))
    assert box.acks(0.9) == []
    assert box.acks(1.0) == [(12, [9])]
    assert (box.received, box.duplicates) == (5, 2)


def test_acks_are_split_to_fit_the_message():
    box = DetectionInbox()
    for i in range(130):
        box.receive(_det(i, x=float(i)))
    acks = box.acks(0.0)
    assert [len(s) for _, s in acks] == [64, 64, 2]
    for target, seqs in acks:  # each one is a valid message
        wire.decode_strict(wire.encode(wire.DetectionAck(sender=0, seq=0, target=target,
                                                         seqs=seqs)))


class _NoRanges:
    def read(self, t):
        return []


def test_a_detection_lost_on_the_mesh_reaches_the_ground_station_once_the_link_is_back():
    """A fixed-wing's MeshAgent and the fleet's GroundStation on a hub that delivers nothing
    for the first 12 s: the detection made at t = 1 s is resent until it gets through, the
    station uses it once and acknowledges it, and the vehicle stops resending."""
    from albatross.nodes import node_ids
    from albatross.scenario import default_scenario
    from companion.agent import MeshAgent, OwnState
    from companion.vision import Detection
    from groundstation.station import GroundStation

    s = default_scenario()
    fw_id = node_ids(s)["fw1"]
    up = [False]
    hub = MemoryHub(link_filter=lambda src, dst, key, payload: up[0])
    gs = GroundStation(s, MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    fw = MeshAgent(MeshNode(hub.connect(fw_id), MeshRouter(fw_id, relay=False)),
                   wire.Role.FIXED_WING, _NoRanges(), lambda: OwnState(0.0, 0.0, 100.0), {})
    for k in range(400):
        t = 0.1 * k
        up[0] = t >= 12.0
        fw.tick(t)
        if k == 10:
            fw.send_detection(Detection("E", 0.8, 10.0, 20.0, t, (0, 0, 1, 1), 300.0))
        gs.tick(t)
        hub.poll_all()
    assert gs.inbox.received - gs.inbox.duplicates == 1
    assert len(fw.outbox) == 0
    st = fw.outbox.stats
    assert (st.sent, st.acked, st.recovered) == (1, 1, 1)
    assert st.resent == 2  # at 6 s (lost) and 16 s (through); none after the ack


def test_late_detections_still_confirm_the_target_and_identify_other_vessels():
    """Resent detections come late, after newer ones of other vehicles: fw1's three frames
    of the target at t = 50-52 s, arriving after fw2's detection of another vessel at
    t = 200 s, still confirm it; fw1's three late frames of a tug still identify it."""
    from companion.detector_config import CLASS_NAMES
    from groundstation.confirm import TargetConfirmer
    from groundstation.retask import OtherVessels

    target = CLASS_NAMES.index("E")
    conf = TargetConfirmer("E")
    others = OtherVessels(target)
    far = wire.Detection(sender=13, seq=1, t=200.0, vessel=5, confidence=0.9, x=-900.0,
                         y=100.0)
    conf.add(far, 201.0)
    others.add(far)
    for k in range(3):
        late = wire.Detection(sender=12, seq=10 + k, t=50.0 + k, vessel=target,
                              confidence=0.8, x=500.0 + k, y=900.0)
        c = conf.add(late, 210.0 + k)
    assert c is not None and abs(c.x - 501.0) < 1.0
    ident = None
    for k in range(3):
        tug = wire.Detection(sender=12, seq=20 + k, t=60.0 + k, vessel=5, confidence=0.8,
                             x=-200.0, y=300.0 + k)
        ident = others.add(tug) or ident
    assert ident is not None and ident.vessel == 5


def test_the_station_uses_a_resent_copy_once():
    from albatross.scenario import default_scenario
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    hub = MemoryHub()
    gs = GroundStation(default_scenario(), MeshNode(hub.connect(0), MeshRouter(0, relay=False)))
    gs.start_search(op.SearchRequest(1, "r1", "parallel"), t=0.0)
    for seq in (1, 9, 9):  # a copy, a resent copy, and that copy again
        gs._on_detection(_det(seq))
    assert gs.status(1.0).detections == 1
    assert [m for _, m in gs.received] == [_det(1)]  # the mission report's record: once
    assert gs.inbox.acks(0.0) == [(12, [1, 9, 9])]  # every copy acknowledged
