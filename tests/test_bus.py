"""Bus: memory hub semantics, the typed message layer and a real Zenoh round trip
(loopback only)."""

import logging
import socket
import time

import msgspec
import pytest
from test_wire import _bad_variants, samples

from companion import wire
from companion.bus import (
    MemoryHub,
    ZenohBus,
    key_matches,
    open_bus,
    send,
    subscribe_messages,
    zenoh_loopback_config,
)
from companion.wire import Role, State, encode, key_for


def test_key_matching():
    assert key_matches("albatross/v2/*/*", "albatross/v2/state/3")
    assert key_matches("albatross/**", "albatross/v2/state/3")
    assert key_matches("albatross/**/3", "albatross/v2/state/3")
    assert key_matches("a/**", "a")
    assert not key_matches("albatross/v2/*", "albatross/v2/state/3")
    assert not key_matches("albatross/v2/ranges/*", "albatross/v2/state/3")


def test_memory_bus_delivers_in_order_not_to_self():
    hub = MemoryHub()
    a, b, c = hub.connect(1), hub.connect(2), hub.connect(3)
    got = {1: [], 2: [], 3: []}
    for bus in (a, b, c):
        bus.subscribe("x/**", lambda k, p, i=bus.node_id: got[i].append((k, p)))
    a.publish("x/1", b"one")
    a.publish("x/2", b"two")
    b.publish("y/1", b"nobody")
    assert got[2] == []  # nothing before poll
    assert b.poll() == 2 and c.poll() == 2 and a.poll() == 0
    assert got[2] == [("x/1", b"one"), ("x/2", b"two")] == got[3]
    assert got[1] == []
    with pytest.raises(ValueError):
        hub.connect(2)


def test_memory_bus_close_and_unsubscribe():
    hub = MemoryHub()
    a, b = hub.connect(1), hub.connect(2)
    got = []
    sub = b.subscribe("k", lambda k, p: got.append(p))
    a.publish("k", b"1")
    sub.close()
    a.publish("k", b"2")
    b.poll()
    assert got == []  # queued before close, but the callback is gone
    b.close()
    assert 2 not in hub.nodes
    a.publish("k", b"3")  # no receiver left, no error


def test_open_bus_strings():
    hub = MemoryHub()
    bus = open_bus("memory://", 5, hub=hub)
    assert bus.node_id == 5 and hub.nodes[5] is bus
    n1 = open_bus("memory://t-open", 1)
    n2 = open_bus("memory://t-open", 2)
    assert n1.hub is n2.hub
    with pytest.raises(ValueError, match="unknown bus"):
        open_bus("carrier-pigeon://", 1)
    with pytest.raises(FileNotFoundError):
        open_bus("zenoh:/nonexistent/cfg.json5", 1)


def test_typed_layer_and_bad_messages_on_every_topic(caplog, monkeypatch):
    from companion import wire

    # No rate limit here: every bad message has its line (albatross.ratelog limits them).
    monkeypatch.setattr(wire.drops, "every_s", 0.0)
    hub = MemoryHub()
    tx, rx = hub.connect(1), hub.connect(2)
    got = []
    subscribe_messages(rx, got.append)
    for m in samples():
        assert send(tx, m) == len(encode(m))
    rx.poll()
    assert got == samples()

    got.clear()
    n_bad = 0
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        for m in samples():
            for data in _bad_variants(m).values():
                tx.publish(key_for(m), data)
                n_bad += 1
            tx.publish(f"albatross/v2/{m.TOPIC}/{m.sender + 1}", encode(m))  # wrong key
            n_bad += 1
        tx.publish("albatross/v2/nosuchtopic/1", encode(samples()[0]))
        n_bad += 1
        rx.poll()  # must not raise
    assert got == []
    drops = [r for r in caplog.records if "dropped message" in r.getMessage()]
    assert len(drops) == n_bad == len(caplog.records)
    # A valid message after the garbage still gets through.
    send(tx, samples()[0])
    rx.poll()
    assert got == [samples()[0]]


def test_subscribe_single_topic():
    hub = MemoryHub()
    tx, rx = hub.connect(1), hub.connect(2)
    got = []
    subscribe_messages(rx, got.append, topic="ranges")
    for m in samples():
        send(tx, m)
    rx.poll()
    assert [type(m) for m in got] == [wire.RangeSet]
    with pytest.raises(ValueError):
        subscribe_messages(rx, got.append, topic="nope")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _poll_until(bus, cond, timeout=5.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        bus.poll()
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_real_zenoh_loopback_round_trip_and_bad_message(caplog, monkeypatch):
    from companion import wire

    monkeypatch.setattr(wire.drops, "every_s", 0.0)  # a line for each (no rate limit)
    p1 = _free_port()
    a = ZenohBus(zenoh_loopback_config(p1), node_id=1)
    b = open_bus("zenoh:" + zenoh_loopback_config(_free_port(), [p1]), 2)
    try:
        got, own = [], []
        subscribe_messages(b, got.append)
        subscribe_messages(a, own.append)
        m = State(sender=1, seq=1, t=1.0, role=Role.RELAY, x=5.0)
        # Peers need a moment to connect; resend until the first one lands.
        assert _poll_until(b, lambda: send(a, m) and bool(got), timeout=5.0)
        assert got[0] == m
        a.poll()
        assert own == []  # no local echo
        caplog.clear()
        expected = []
        with caplog.at_level(logging.WARNING, logger="companion.wire"):
            for good in samples():  # a wrong version and a truncated copy on every topic
                bad = msgspec.msgpack.decode(encode(good))
                bad[0] = 99
                a.publish(key_for(good), msgspec.msgpack.encode(bad))
                a.publish(key_for(good), encode(good)[:-1])
                expected += [f"dropped message on {key_for(good)}: version 99, expected "
                             f"{wire.WIRE_VERSION}",
                             f"dropped message on {key_for(good)}: bad"]
            m2 = State(sender=1, seq=2, t=2.0, role=Role.RELAY)
            send(a, m2)
            assert _poll_until(b, lambda: got[-1] == m2)
        logged = [r.getMessage() for r in caplog.records]
        assert len(logged) == len(expected) == 2 * len(samples())
        for line, want in zip(sorted(logged), sorted(expected), strict=True):
            assert line.startswith(want)
        assert got[-1] == m2 and all(x == m for x in got[:-1])  # only valid ones got through
    finally:
        a.close()
        b.close()


def test_memory_bus_subscription_changes_take_effect_at_once():
    hub = MemoryHub()
    a, b = hub.connect(1), hub.connect(2)
    got = []
    a.publish("x/1", b"0")  # b has no subscription yet: not queued
    s1 = b.subscribe("x/*", lambda k, p: got.append(("s1", p)))
    a.publish("x/1", b"1")
    b.poll()
    s2 = b.subscribe("x/1", lambda k, p: got.append(("s2", p)))
    a.publish("x/1", b"2")
    a.publish("y/1", b"-")  # matches nothing
    b.poll()
    s1.close()
    a.publish("x/1", b"3")
    b.poll()
    s2.close()
    a.publish("x/1", b"4")
    assert b.poll() == 0
    assert got == [("s1", b"1"), ("s1", b"2"), ("s2", b"2"), ("s2", b"3")]
