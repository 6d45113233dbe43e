"""Wire protocol: round trips, compactness, and rejection of bad messages."""

import logging

import msgspec
import pytest

from companion import wire
from companion.wire import (
    Command,
    CommandCode,
    Detection,
    DetectionAck,
    Plan,
    PositionEstimate,
    RangeSet,
    RelayReposition,
    Role,
    State,
    WireError,
    decode,
    decode_strict,
    encode,
    key_for,
)


def samples():
    return [
        State(sender=11, seq=1, t=3.5, role=Role.FIXED_WING, x=10.0, y=-20.0, z=100.0, vx=25.0),
        RangeSet(sender=4, seq=2, t=4.0, z=30.0, peers=[1, 2, 11], ranges=[25.0, 50.1, 900.0]),
        PositionEstimate(
            sender=11, seq=3, agent=11, x=1.0, y=2.0, cov_xx=4.0, cov_xy=0.5, cov_yy=9.0
        ),
        Detection(sender=12, seq=4, vessel=4, confidence=0.9, x=500.0, y=1500.0, std=8.0,
                  banked=True),
        Plan(sender=0, seq=5, target=11, plan_id=7, waypoints=[(0.0, 100.0, 100.0)] * 3),
        Command(sender=0, seq=6, target=wire.BROADCAST, code=CommandCode.REQUEST_RELAY_CONFIG,
                params=[1.0]),
        RelayReposition(sender=0, seq=7, target=5, config=1, x=100.0, y=900.0, z=30.0),
        DetectionAck(sender=0, seq=8, t=9.0, target=12, seqs=[4, 40, 2**32 - 1]),
    ]


def test_every_type_round_trips_with_its_key():
    topics = set()
    for m in samples():
        data = encode(m)
        back = decode_strict(data, key_for(m))
        assert back == m and type(back) is type(m)
        assert key_for(m) == f"albatross/v2/{m.TOPIC}/{m.sender}"
        topics.add(m.TOPIC)
    assert topics == set(wire.TOPICS)


def test_a_detection_without_the_later_banked_field_still_decodes():
    """``banked`` was added at the end with a default: a message from before reads as a
    detection from a frame within the envelope."""
    m = samples()[3]
    raw = msgspec.msgpack.decode(encode(m))
    assert raw[-1] is True
    old = decode_strict(msgspec.msgpack.encode(raw[:-1]), key_for(m))
    assert old == msgspec.structs.replace(m, banked=False)


def test_compact_positional_encoding():
    m = samples()[1]
    data = encode(m)
    assert b"ranges" not in data and b"sender" not in data  # no field names on the wire
    assert len(data) < 60
    raw = msgspec.msgpack.decode(data)
    assert raw[:5] == [wire.WIRE_VERSION, wire.Kind.RANGE_SET, 4, 2, 0]


def test_forwarded_increments_hops_only():
    m = samples()[0]
    f = m.forwarded().forwarded()
    assert f.hops == 2 and msgspec.structs.replace(f, hops=0) == m


def _bad_variants(m):
    """Malformed forms of a valid message m (each must be rejected)."""
    raw = msgspec.msgpack.decode(encode(m))
    out = {}
    v = list(raw)
    v[0] = wire.WIRE_VERSION + 1
    out["wrong version"] = msgspec.msgpack.encode(v)
    v = list(raw)
    v[1] = 99
    out["unknown kind"] = msgspec.msgpack.encode(v)
    v = list(raw)
    v[2] = "eleven"
    out["sender not an int"] = msgspec.msgpack.encode(v)
    v = list(raw)
    v[2] = 70000
    out["sender out of range"] = msgspec.msgpack.encode(v)
    v = list(raw)
    v[5] = float("nan")
    out["nan time"] = msgspec.msgpack.encode(v)
    v = list(raw)
    v.append(1)
    v.extend([2] * 30)
    out["too many fields"] = msgspec.msgpack.encode(v)
    out["truncated"] = encode(m)[:-2]
    out["garbage"] = b"\xc1\xff\x00garbage"
    out["empty"] = b""
    out["not an array"] = msgspec.msgpack.encode({"version": 1})
    return out


@pytest.mark.parametrize("m", samples(), ids=lambda m: m.TOPIC)
def test_bad_messages_rejected_with_one_log_line(m, caplog, monkeypatch):
    # No rate limit here: every bad message has its line (the limit is tested below).
    monkeypatch.setattr(wire.drops, "every_s", 0.0)
    for what, data in _bad_variants(m).items():
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="companion.wire"):
            assert decode(data, key_for(m)) is None, what
        assert len(caplog.records) == 1, what
        assert "dropped message" in caplog.records[0].getMessage()
        with pytest.raises(WireError):
            decode_strict(data)


def test_field_and_cross_field_rules():
    rs = msgspec.msgpack.decode(encode(samples()[1]))
    rs[7] = [1, 2]  # two peers, three ranges
    with pytest.raises(WireError, match="length"):
        decode_strict(msgspec.msgpack.encode(rs))
    rs = msgspec.msgpack.decode(encode(samples()[1]))
    rs[8] = [25.0, -1.0, 3.0]  # negative range
    with pytest.raises(WireError, match=r"\$\[8\]"):
        decode_strict(msgspec.msgpack.encode(rs))
    det = msgspec.msgpack.decode(encode(samples()[3]))
    det[7] = 1.5  # confidence above 1
    with pytest.raises(WireError):
        decode_strict(msgspec.msgpack.encode(det))
    cmd = msgspec.msgpack.decode(encode(samples()[5]))
    cmd[7] = 200  # no such command
    with pytest.raises(WireError, match="command code"):
        decode_strict(msgspec.msgpack.encode(cmd))
    plan = wire.Plan(sender=0, seq=1, target=101, plan_id=1, waypoints=[(0, 0, 100)] * 2,
                     relay_after=2)
    assert decode_strict(encode(plan)) == plan
    older = msgspec.msgpack.decode(encode(plan))[:-1]  # a plan from before transit
    assert decode_strict(msgspec.msgpack.encode(older)).transit is False
    older = older[:-1]  # from before relay_after
    assert decode_strict(msgspec.msgpack.encode(older)).relay_after == 0
    for pos, value in ((11, 3), (8, 1)):  # beyond the waypoints; on half 1
        raw = msgspec.msgpack.decode(encode(plan))
        raw[pos] = value
        with pytest.raises(WireError, match="relay_after"):
            decode_strict(msgspec.msgpack.encode(raw))
    for seqs in ([], list(range(65)), [-1], [2**32]):  # none, too many, out of range
        ack = msgspec.msgpack.decode(encode(samples()[7]))
        ack[7] = seqs
        with pytest.raises(WireError):
            decode_strict(msgspec.msgpack.encode(ack))
    st = msgspec.msgpack.decode(encode(samples()[0]))
    st[1] = wire.Kind.DETECTION  # a State body labelled as a Detection
    with pytest.raises(WireError):
        decode_strict(msgspec.msgpack.encode(st))


def test_key_must_match_message():
    m = samples()[0]
    with pytest.raises(WireError):
        decode_strict(encode(m), "albatross/v2/ranges/11")  # wrong topic
    with pytest.raises(WireError):
        decode_strict(encode(m), "albatross/v2/state/12")  # wrong sender
    with pytest.raises(WireError):
        decode_strict(encode(m), "albatross/v1/state/11")  # a version not ours
    assert decode_strict(encode(m), "albatross/v2/state/11") == m


def test_constructor_checks_kind():
    with pytest.raises(ValueError):
        State(sender=1, seq=1, role=Role.RELAY, kind=wire.Kind.PLAN)


def test_seq_counter_wraps():
    c = wire.SeqCounter(0xFFFFFFFF)
    assert [c(), c(), c()] == [0xFFFFFFFF, 0, 1]


def test_encode_accepts_numpy_and_rejects_invalid_at_source():
    import numpy as np

    m = State(sender=3, seq=np.int64(4), role=Role.RELAY, x=np.float64(1.5), y=np.float32(2.0))
    back = decode_strict(encode(m))
    assert back.x == 1.5 and back.y == 2.0 and back.seq == 4
    rs = RangeSet(sender=3, seq=1, peers=list(np.array([1, 2])), ranges=np.array([5.0, 6.0]))
    assert decode_strict(encode(rs)).ranges == [5.0, 6.0]
    with pytest.raises(WireError, match="invalid"):
        encode(State(sender=3, seq=1, role=Role.RELAY, x=float("nan")))
    with pytest.raises(ValueError):  # cross-field rules already hold at construction
        RangeSet(sender=3, seq=1, peers=[1], ranges=[])
    assert encode(State(sender=3, seq=1, role=Role.RELAY, x=float("nan")), validate=False)
