"""Fuzz targets of the mesh-side receive paths (see :mod:`albatross.fuzz`).

Every target feeds the real receiver, set up as in flight, in-process on the memory bus:

* ``wire.decode.<kind>``: :func:`companion.wire.decode` of each message kind, with and
  without its key; a message it accepts must encode again (the receiver's rules);
* ``wire.parse_key``: key expressions, Unicode digits among them;
* ``radio.bridge.route``: the world's radio bridge on a transmitted frame and its key;
* ``radio.client.rx``: an agent's :class:`~sitl.radio.client.SimRadioBus` receiving a
  frame, with a mesh node on top;
* ``radio.bus.rx``: the in-process :class:`~sitl.radio.radio_bus.RadioBus` frame a flying
  fixed-wing's node hears;
* ``ranging.line``: the ranging radio's line protocol (:class:`~companion.ranging.
  LineRangingSource`);
* ``station.on_message``: the ground station's mesh intake during a search (its node knows
  the fleet's roster, as the in-process world's does), ticking as it runs;
* ``companion.fixed_wing.mesh`` / ``companion.relay.mesh``: a flying fixed-wing's and a
  relay's mesh intake in the in-process world (the MeshAgent, the plan follower, the
  station's orders), the world stepped every few inputs so that localization and the
  control loop run on what was taken in;
* ``fixes.udp``: a fix datagram (:func:`companion.fixes.decode_fix`) handed to a flying
  fixed-wing's estimator, which must stay finite;
* ``world.on_tx`` / ``world.lockstep``: the world process's radio frames and shim reports;
* ``operator.search``, ``operator.command``, ``operator.radar``: the operator's and the
  base radar's payloads decoded (:mod:`groundstation.local_wire`) and handed to the station.

The structured generator sends in-range messages with extreme fields (ids, plan ids,
counts, repeated waypoints, NaN/inf where the encoding lets them through) and forged
senders and keys.
"""

from __future__ import annotations

import copy
import itertools
import math
import random
import socket
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from albatross.fuzz import EXTREMES, Target
from albatross.nodes import node_ids
from albatross.scenario import Scenario, default_scenario
from companion import wire

__all__ = ["targets", "wire_seeds"]

Feed = Callable[[Any], bool]

_S: Scenario | None = None


def _scenario() -> Scenario:
    global _S
    if _S is None:
        _S = default_scenario()
    return _S


def _ids() -> dict[str, int]:
    return node_ids(_scenario())


# -- messages -------------------------------------------------------------------------------

def _fleet() -> tuple[list[int], list[int], list[int]]:
    """(anchors, relays, fixed-wings) ids of the default scenario."""
    ids = _ids()
    s = _scenario()
    return ([ids[a.id] for a in s.fleet.anchors], [ids[r] for r in s.fleet.relays],
            [ids[f] for f in s.fleet.fixed_wings])


def _messages(rng: random.Random, t: float = 10.0, fw: int | None = None) -> list[wire.Message]:
    """One valid message of every kind an agent of the default fleet hears, ``fw`` (a
    fixed-wing id) the target of the station's."""
    anchors, relays, fws = _fleet()
    fw = fws[0] if fw is None else fw
    r, a = relays[0], anchors[0]
    seq = rng.randrange(1 << 31)
    others = [i for i in (*anchors, *relays[:3], *fws) if i != r]
    return [
        wire.State(sender=r, seq=seq, t=t, role=wire.Role.RELAY, mode=wire.Mode.LOITER,
                   x=100.0, y=200.0, z=30.0),
        wire.State(sender=fws[-1], seq=seq + 1, t=t, role=wire.Role.FIXED_WING,
                   mode=wire.Mode.SEARCH, armed=True, x=-300.0, y=900.0, z=100.0, vx=20.0,
                   vy=-10.0, pos_std=4.0, battery=0.8, plan_id=3, wp=7),
        wire.RangeSet(sender=r, seq=seq + 2, t=t, z=30.0, peers=others[:5],
                      ranges=[150.0 + 40 * k for k in range(len(others[:5]))]),
        wire.RangeSet(sender=a, seq=seq + 3, t=t, z=2.0, peers=[fw], ranges=[420.0],
                      stds=[0.5]),
        wire.PositionEstimate(sender=r, seq=seq + 4, t=t, agent=r, tier=2, x=100.0, y=200.0,
                              z=30.0, cov_xx=9.0, cov_yy=9.0),
        wire.PositionEstimate(sender=a, seq=seq + 5, t=t, agent=a, tier=1, x=0.0, y=0.0,
                              cov_xx=1e-4, cov_yy=1e-4),
        wire.Detection(sender=fws[-1], seq=seq + 6, t=t, vessel=4, confidence=0.8, x=500.0,
                       y=1500.0, std=8.0),
        wire.Plan(sender=0, seq=seq + 7, t=t, target=fw, plan_id=rng.randrange(1, 50),
                  half=0, waypoints=[(0.0, 100.0, 100.0), (500.0, 100.0, 100.0),
                                     (500.0, 600.0, 100.0)], relay_after=2),
        wire.Plan(sender=0, seq=seq + 8, t=t, target=fw, plan_id=rng.randrange(1, 50),
                  half=1, waypoints=[(500.0, 900.0, 100.0), (0.0, 900.0, 100.0)]),
        wire.Command(sender=0, seq=seq + 9, t=t, target=fw, code=wire.CommandCode.ENGAGE,
                     params=[float(rng.randrange(100))]),
        wire.Command(sender=0, seq=seq + 10, t=t, target=wire.BROADCAST,
                     code=wire.CommandCode.REQUEST_RELAY_CONFIG, params=[1.0]),
        wire.Command(sender=fws[-1], seq=seq + 11, t=t, target=0,
                     code=wire.CommandCode.PLAN_RECEIVED, params=[3.0]),
        wire.Command(sender=fws[-1], seq=seq + 12, t=t, target=0,
                     code=wire.CommandCode.RELEASED, params=[1.0, 5.0]),
        wire.RelayReposition(sender=0, seq=seq + 13, t=t, target=r, config=1, x=300.0,
                             y=800.0, z=30.0),
        wire.DetectionAck(sender=0, seq=seq + 14, t=t, target=fw, seqs=[1, 2, 3]),
    ]


def wire_seeds(rng: random.Random) -> list[bytes]:
    """Valid encodings of every message kind."""
    return [wire.encode(m) for m in _messages(rng)]


def _keyed(rng: random.Random) -> list[tuple[str, bytes]]:
    return [(wire.key_for(m), wire.encode(m)) for m in _messages(rng)]


#: Sender ids a forger tries: the fleet's own most often, then the edges and strangers.
def _forged_id(rng: random.Random) -> int:
    anchors, relays, fws = _fleet()
    return rng.choice([0, *anchors, *relays, *fws, 0xFFFF, 65534, 5000, 999, 1, 100])


_UNICODE_DIGITS = ("\u0661", "\u06f3", "\u0967", "\uff11", "\u00b2", "\u2460", "\U0001d7d9",
                   "\u0e51", "\u1369")


def _forged_key(rng: random.Random, topic: str, sender: int) -> str:
    """A key for ``topic``/``sender``, or one of the keys a forger (or a bug) makes."""
    k = rng.randrange(10)
    if k < 5:
        return f"{wire.KEY_PREFIX}/{topic}/{sender}"
    if k == 5:
        return f"{wire.KEY_PREFIX}/{topic}/{rng.choice(_UNICODE_DIGITS)}{sender}"
    if k == 6:
        return f"{wire.KEY_PREFIX}/{topic}/{_forged_id(rng)}"
    if k == 7:
        return f"{wire.KEY_PREFIX}/{rng.choice(list(wire.TOPICS))}/{sender}"
    if k == 8:
        return rng.choice([f"{wire.KEY_PREFIX}/{topic}/-1", f"{wire.KEY_PREFIX}/{topic}/",
                           f"{wire.KEY_PREFIX}/{topic}/65536", f"{wire.KEY_PREFIX}/{topic}/0x1",
                           f"{wire.KEY_PREFIX}/{topic}/{sender}/x", "albatross/v1/state/1",
                           f"{wire.KEY_PREFIX}/{topic}/ 1", f"{wire.KEY_PREFIX}/{topic}/1" * 40])
    return f"{wire.KEY_PREFIX}/{topic}/{sender:05d}"


def _extreme_fields(rng: random.Random, m: wire.Message) -> list[Any]:
    """``m`` as its wire array with one to three fields extreme (NaN, inf, huge, wrong
    type) or, for list fields, long, repeated or odd lists."""
    raw = list(msgspec.msgpack.decode(wire.encode(m)))
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(2, len(raw))
        v = raw[i]
        if isinstance(v, list) and v and rng.random() < 0.6:
            op = rng.randrange(4)
            if op == 0:
                raw[i] = v * rng.choice((2, 50, 300))
            elif op == 1:
                raw[i] = [v[0]] * rng.randint(2, 1100)
            elif op == 2:
                raw[i] = v[: rng.randrange(len(v))]
            else:
                j = rng.randrange(len(v))
                x = v[j]
                raw[i] = [*v[:j], list(x[:-1]) + [rng.choice(EXTREMES)] if isinstance(x, list)
                          else rng.choice(EXTREMES), *v[j + 1:]]
        else:
            raw[i] = rng.choice(EXTREMES)
    return raw


def _in_range(rng: random.Random, m: wire.Message) -> wire.Message | None:
    """``m`` with fields at the edges of their ranges (still a valid message), or None
    when the draw breaks a cross-field rule."""
    edges: dict[str, Any] = {}
    big = rng.choice((1e6, -1e6, 999_999.9, 0.0, -0.0, 1e-300))
    for f in m.__struct_fields__:
        if f in ("version", "kind") or rng.random() < 0.6:
            continue
        v = getattr(m, f)
        if f in ("sender", "target", "agent"):
            edges[f] = _forged_id(rng)
        elif f in ("seq", "plan_id"):
            edges[f] = rng.choice((0, 1, 0xFFFFFFFF, 0xFFFFFFFE, 1 << 31))
        elif f == "t":
            edges[f] = rng.choice((0.0, 1e7, 9.99e6, 1e-9, 10.0 + rng.random()))
        elif f == "hops":
            edges[f] = rng.choice((0, 1, 7, 254, 255))
        elif f == "waypoints":
            w = rng.choice([(big, big, big), (0.0, 0.0, 0.0), (1.0, 1.0, 100.0)])
            edges[f] = rng.choice([[w] * rng.randint(1, 1024), [w, w],
                                   [(rng.uniform(-1e6, 1e6), rng.uniform(-1e6, 1e6), 100.0)
                                    for _ in range(rng.randint(0, 60))]])
        elif f == "seqs":
            edges[f] = [rng.choice((0, 0xFFFFFFFF, rng.randrange(100)))
                        for _ in range(rng.randint(1, 64))]
        elif f in ("peers",):
            n = rng.randint(0, 128)
            edges["peers"] = rng.sample(range(0, 0xFFFF), n)
            edges["ranges"] = [rng.choice((0.0, 1e5, rng.uniform(0, 2000))) for _ in range(n)]
            edges["stds"] = [] if rng.random() < 0.5 else [rng.choice((0.0, 1e5, 1.0))
                                                           for _ in range(n)]
        elif f in ("ranges", "stds"):
            continue
        elif f == "params":
            edges[f] = [rng.choice((0.0, -1.0, 4294967295.0, 0.5, 1e9, -4294967295.0))
                        for _ in range(rng.randint(0, 8))]
        elif f == "code":
            edges[f] = rng.choice(list(wire.CommandCode))
        elif isinstance(v, bool):
            edges[f] = not v
        elif isinstance(v, int):
            edges[f] = rng.choice((0, 1, 3, 6, 255))
        elif isinstance(v, float):
            edges[f] = rng.choice((big, 0.0, 1e10, 300.0, -300.0, 1.0, 1e5))
    try:
        out = msgspec.structs.replace(m, **edges)
        wire.encode(out)
    except (ValueError, TypeError, wire.WireError, msgspec.ValidationError):
        return None
    return out


def _structured_message(rng: random.Random, fw: int | None = None) -> tuple[str, bytes]:
    """One (key, payload): an in-range message with edge fields, or one with extreme
    fields the decoder must refuse, under a real or forged key."""
    m = rng.choice(_messages(rng, t=rng.choice((10.0, 12.5, 0.0, 1e7)), fw=fw))
    if rng.random() < 0.5:
        edge = _in_range(rng, m)
        if edge is not None:
            return _forged_key(rng, edge.TOPIC, edge.sender), wire.encode(edge)
    raw = _extreme_fields(rng, m)
    try:
        data = _pack(raw, wire.encode(m))
    except (TypeError, OverflowError):
        data = wire.encode(m)
    sender = raw[2] if isinstance(raw[2], int) and not isinstance(raw[2], bool) else m.sender
    return _forged_key(rng, m.TOPIC, sender), data


def _pack(obj: Any, fallback: bytes = b"\x90") -> bytes:
    """MessagePack of ``obj``; ``fallback`` for what MessagePack cannot hold (ints beyond
    64 bits)."""
    try:
        return msgspec.msgpack.encode(obj)
    except (TypeError, OverflowError):
        return fallback


def _took(node: Any, deliver: Callable[[], Any]) -> bool:
    """Run ``deliver`` (one sample into ``node``): whether the node took the message (it
    decoded and passed the intake's rules: delivered, or a duplicate) and no handler
    dropped it."""
    st, drops = node.router.stats, node.drops
    n, d = st.received, drops.total
    deliver()
    return st.received > n and drops.total == d


def _split(data: Any, default_key: str) -> tuple[str, Any]:
    """A feed's input as (key, payload): a (key, bytes) pair as it is, bytes under the key
    their header names (so mutated encodings reach the handlers), else ``default_key``."""
    if isinstance(data, tuple):
        return data
    try:
        head = msgspec.msgpack.decode(data)
        cls = wire._TYPES.get(head[1]) if isinstance(head, list) and len(head) > 2 else None
        if cls is not None and isinstance(head[2], int) and 0 <= head[2] <= 0xFFFF:
            return f"{wire.KEY_PREFIX}/{cls.TOPIC}/{head[2]}", data
    except Exception:  # noqa: BLE001 - only a guess of the key, the receiver judges
        pass
    return default_key, data


# -- wire -----------------------------------------------------------------------------------

def _decode_target(kind: type[wire.Message]) -> Target:
    def seeds(rng: random.Random) -> list[Any]:
        ms = [m for m in _messages(rng) if type(m) is kind]
        out: list[Any] = [wire.encode(m) for m in ms]
        out += [(wire.key_for(m), wire.encode(m)) for m in ms]
        return out

    def structured(rng: random.Random) -> Any:
        for _ in range(20):
            key, data = _structured_message(rng)
            if key.split("/")[2:3] == [kind.TOPIC] or rng.random() < 0.1:
                return (key, data) if rng.random() < 0.7 else data
        return data

    def setup() -> Feed:
        def feed(data: Any) -> bool:
            key, payload = data if isinstance(data, tuple) else (None, data)
            msg = wire.decode(payload, key)
            if msg is None:
                return False
            wire.encode(msg)  # an accepted message must pass the receiver's rules again
            return True
        return feed

    return Target(f"wire.decode.{kind.TOPIC}", setup, seeds, structured, reset_every=0)


def _parse_key_target() -> Target:
    def seeds(rng: random.Random) -> list[Any]:
        return [wire.key_for(m).encode() for m in _messages(rng)]

    def structured(rng: random.Random) -> Any:
        return _forged_key(rng, rng.choice(list(wire.TOPICS)), _forged_id(rng))

    def setup() -> Feed:
        def feed(data: Any) -> bool:
            key = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
            try:
                topic, sender = wire.parse_key(key)
            except wire.WireError:
                return False
            if f"{wire.KEY_PREFIX}/{topic}/{sender}" != key and not key.split("/")[3][0] == "0":
                raise AssertionError(f"{key!r} parsed as {topic}/{sender}")
            return True
        return feed

    return Target("wire.parse_key", setup, seeds, structured, reset_every=0)


# -- radio ----------------------------------------------------------------------------------

def _bridge_target() -> Target:
    from sitl.radio.bridge import RadioBridge
    from sitl.radio.channel import ChannelParams
    from sitl.radio.client import encode_tx, tx_key

    anchors, relays, fws = _fleet()
    pos = {0: np.zeros(3), relays[0]: np.array([300.0, 0, 30]), fws[0]: np.array([600.0, 0, 100]),
           anchors[0]: np.array([0.0, 50, 2])}

    def seeds(rng: random.Random) -> list[Any]:
        return [encode_tx(k, d) for k, d in _keyed(rng)]

    def structured(rng: random.Random) -> Any:
        key, data = _structured_message(rng)
        sender = rng.choice(list(pos))
        txk = rng.choice([tx_key(sender), tx_key(sender), f"albatross/radio/tx/{_forged_id(rng)}",
                          f"albatross/radio/tx/{rng.choice(_UNICODE_DIGITS)}",
                          "albatross/radio/tx/", "albatross/radio/tx/99999999999"])
        frame = rng.choice([encode_tx(key, data), _pack(
            [rng.choice((1, 2, -1)), rng.choice((key, "", "*", "/a", 5, None)),
             rng.choice((data, b"", "str", 7))])])
        return (txk, frame)

    def setup() -> Feed:
        bridge = RadioBridge(seed=1, params=ChannelParams(loss=False))

        def feed(data: Any) -> bool:
            key, frame = data if isinstance(data, tuple) else (tx_key(relays[0]), data)
            return bool(bridge.route(key, frame, pos, 5.0))
        return feed

    return Target("radio.bridge.route", setup, seeds, structured)


def _client_target() -> Target:
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from sitl.radio.client import SimRadioBus, encode_rx, rx_key

    _anchors, relays, fws = _fleet()

    def seeds(rng: random.Random) -> list[Any]:
        return [encode_rx(relays[0], k, d) for k, d in _keyed(rng)]

    def structured(rng: random.Random) -> Any:
        key, data = _structured_message(rng)
        return rng.choice([encode_rx(rng.choice((relays[0], fws[0], 0)), key, data),
                           _pack([1, _forged_id(rng), key, data]),
                           _pack([1, rng.choice(EXTREMES), key, data]),
                           _pack([1, 5, rng.choice(("*", "a/**", "", key)),
                                                   rng.choice((data, None, 3))])])

    def setup() -> Feed:
        hub = MemoryHub()
        radio = SimRadioBus(hub.connect(fws[0]), fws[0])
        node = MeshNode(radio, MeshRouter(fws[0], relay=False), roster=set(_ids().values()))
        got: list[Any] = []
        node.on(None, got.append)
        key = rx_key(fws[0])

        def feed(data: Any) -> bool:
            ok = _took(node, lambda: radio._on_rx(key, data))
            got.clear()
            return ok
        return feed

    return Target("radio.client.rx", setup, seeds, structured)


# -- the in-process world: a flying fleet ---------------------------------------------------

class _World:
    """The default scenario's world of a parallel search, flown a few seconds with its plan
    out (built once per target set-up: about 2 s). A feed does not step the whole world
    (a dozen vehicles' physics, tens of ms): it ticks the receiving agent's mesh duties
    (:meth:`tick`), ranging, announcing and localizing on what was taken in."""

    def __init__(self) -> None:
        from companion.vehicle import load_vehicle_config
        from sitl.missions.mission import ask_for_search, build_world, fixed_wings_of

        s = _scenario()
        self.world, self.station = build_world(s, load_vehicle_config(None), 0,
                                               fixed_wings_of(s, "parallel"))
        ask_for_search(self.station, "parallel")
        for _ in range(40):  # the plan out, the mesh running
            self.world.step()
        self.n = 0
        self.t = self.world.clock.now()

    def now(self) -> float:
        return self.world.clock.now()

    def tick(self, agent: Any, every: int) -> None:
        """Every ``every`` calls, 0.1 s on for ``agent``'s mesh (a localization a second)."""
        self.n += 1
        if self.n % every == 0:
            self.t += 0.1
            agent.mesh.tick(self.t)


def _agent_target(name: str, role: str, every: int = 10) -> Target:
    def pick(w: _World) -> Any:
        if role == "fixed_wing":
            return w.world.fixed_wings[0]
        return next(a for a in w.world.agents.values() if a.role == wire.Role.RELAY)

    def seeds(rng: random.Random) -> list[Any]:
        return _keyed(rng)

    def structured(rng: random.Random) -> Any:
        return _structured_message(rng)

    def setup() -> Feed:
        w = _World()
        agent = pick(w)
        node = agent.mesh.node

        def feed(data: Any) -> bool:
            key, payload = _split(data, f"{wire.KEY_PREFIX}/state/21")
            ok = _took(node, lambda: node._on_payload(key, payload))
            w.tick(agent, every)
            c = agent.companion
            kf = getattr(c, "kf", None)
            if kf is not None and not np.all(np.isfinite(kf.position)):
                raise AssertionError("the fixed-wing's estimate is not finite")
            return ok
        return feed

    return Target(name, setup, seeds, structured, reset_every=20_000)


def _radio_bus_target() -> Target:
    from sitl.radio.radio_bus import _ENC, _Frame

    _anchors, relays, fws = _fleet()

    def seeds(rng: random.Random) -> list[Any]:
        return [(k, _ENC.encode(_Frame(relays[0], 10.0, [fws[0]], d))) for k, d in _keyed(rng)]

    def structured(rng: random.Random) -> Any:
        key, data = _structured_message(rng)
        to = rng.choice(([fws[0]], [], [fws[0]] * 3, [_forged_id(rng)]))
        frame = rng.choice([_ENC.encode(_Frame(relays[0], 10.0, to, data)),
                            _pack([rng.choice(EXTREMES), 1.0, to, data]),
                            _pack([5, rng.choice(EXTREMES), to, data]),
                            _pack([5, 1.0, rng.choice(EXTREMES), data])])
        return (key, frame)

    def setup() -> Feed:
        w = _World()
        agent = w.world.fixed_wings[0]
        inner = w.world.hub.nodes[agent.node_id]
        node = agent.mesh.node

        def feed(data: Any) -> bool:
            key, frame = data if isinstance(data, tuple) else (f"{wire.KEY_PREFIX}/state/21",
                                                               data)
            inner._inbox.append((key, frame))
            ok = _took(node, inner.poll)
            w.tick(agent, 10)
            return ok
        return feed

    return Target("radio.bus.rx", setup, seeds, structured, reset_every=20_000)


def _ranging_target() -> Target:
    from companion.ranging import LineRangingSource, format_line, nmea_checksum

    class _Nothing:
        def read(self) -> bytes:
            return b""

        def close(self) -> None:
            pass

    def seeds(rng: random.Random) -> list[Any]:
        return [format_line(1000 + k, 21 + k, 100.0 + 37 * k, 0.5 if k % 2 else None)
                for k in range(8)]

    def structured(rng: random.Random) -> Any:
        fields = [str(rng.choice((0, 1, -1, 2**63, 10**30, rng.randrange(10**6)))),
                  str(rng.choice((21, 0, 101, 65535, 65536, -1, "\u0661", "1e3"))),
                  str(rng.choice(("nan", "inf", "-inf", "1e308", "0", "-0.0", "4999.9",
                                  "5000.1", "12.5", "1_000", "\u0661\u0662"))),
                  str(rng.choice(("nan", "0.3", "-1", "inf", "")))]
        body = ("RNG," + ",".join(fields[: rng.randint(2, 4)])).encode("utf-8")
        cs = nmea_checksum(body) if rng.random() < 0.8 else rng.randrange(256)
        return b"$" + body + f"*{cs:02X}\r\n".encode()

    def setup() -> Feed:
        src = LineRangingSource(_Nothing(), local_id=101)
        t = [0.0]

        def feed(data: Any) -> bool:
            t[0] += 0.01
            out = src.feed(data, t[0])
            for m in out:
                if not (math.isfinite(m.range_m) and math.isfinite(m.std_m)):
                    raise AssertionError(f"non-finite range accepted: {m}")
            if len(src._last_ms) > 70_000:
                raise AssertionError("per-peer table beyond the id space")
            return bool(out)
        return feed

    return Target("ranging.line", setup, seeds, structured)


def _station_target() -> Target:
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    def seeds(rng: random.Random) -> list[Any]:
        return _keyed(rng)

    def structured(rng: random.Random) -> Any:
        return _structured_message(rng)

    def setup() -> Feed:
        s = _scenario()
        node = MeshNode(MemoryHub().connect(0), MeshRouter(0, relay=False),
                        roster=set(_ids().values()))
        gs = GroundStation(s, node, engage=True)
        gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "fuzz", "parallel"), 0.0)
        t = [0.0]
        n = [0]
        fleet = [i for i in _ids().values() if i != 0]
        beat = [1 << 30]

        def feed(data: Any) -> bool:
            key, payload = _split(data, f"{wire.KEY_PREFIX}/state/101")
            gs.set_time(t[0])
            ok = _took(node, lambda: node._on_payload(key, payload))
            n[0] += 1
            if n[0] % 20 == 0:
                t[0] += 0.5
                # Every vehicle's heartbeat, as in flight (silent ones would be declared
                # lost and re-planned for: the station's own work, not its intake's).
                for vid in fleet:
                    node._on_payload(f"{wire.KEY_PREFIX}/state/{vid}", wire.encode(wire.State(
                        sender=vid, seq=beat[0], t=t[0], role=1, mode=wire.Mode.SEARCH)))
                beat[0] += 1
                gs.tick(t[0])
                node.bus._inbox.clear()  # type: ignore[attr-defined]
                gs.status(t[0])
            return ok
        return feed

    return Target("station.on_message", setup, seeds, structured, reset_every=20_000)


def _fixes_target() -> Target:
    from companion.estimator import PositionFix
    from companion.fixes import FixMessage, decode_fix, encode_fix

    def seeds(rng: random.Random) -> list[Any]:
        return [encode_fix(PositionFix(10.0 + k, 100.0 * k, -50.0 * k,
                                       ((25.0, 1.0), (1.0, 16.0)))) for k in range(6)]

    def structured(rng: random.Random) -> Any:
        vals = [1, 10.0, 100.0, -50.0, 25.0, 1.0, 16.0]
        for _ in range(rng.randint(1, 3)):
            vals[rng.randrange(1, 7)] = rng.choice(EXTREMES)
        try:
            return _pack(vals)
        except (TypeError, OverflowError):
            return _pack(FixMessage(1, math.nan, 0.0, 0.0, 1.0, 0.0, 1.0))

    def setup() -> Feed:
        w = _World()
        kf = w.world.fixed_wings[0].companion.kf
        start = copy.deepcopy(kf)
        n = [0]

        def feed(data: Any) -> bool:
            nonlocal kf
            n[0] += 1
            if n[0] % 1000 == 0:  # back to the flight's state (a run of fixes walks it off)
                kf = copy.deepcopy(start)
            try:
                fix = decode_fix(data)
            except ValueError:
                return False
            kf.predict(0.04)
            kf.update_fix(PositionFix(fix.t, fix.x, fix.y, fix.cov), None)
            if not np.all(np.isfinite(kf.position)):
                raise AssertionError(f"a fix {fix} made the estimate non-finite")
            return True
        return feed

    return Target("fixes.udp", setup, seeds, structured, reset_every=200_000)


# -- the world process ---------------------------------------------------------------------

class _WorldProc:
    #: A fresh hub name per world: ``id(self)`` repeats once an old world is collected, and
    #: the process-wide hub of that name still holds the old world's node.
    _serial = itertools.count()

    def __init__(self) -> None:
        from sitl.fleet.world_process import WorldOptions, WorldProcess

        self._tmp = tempfile.TemporaryDirectory()
        s = _scenario()
        ids = _ids()
        initial = {n: (float(100 * k), 0.0, 30.0) for k, n in enumerate(ids) if n != "base"}
        self.proc = WorldProcess(WorldOptions(scenario=s, run=Path(self._tmp.name),
                                              bus=f"memory://fuzz-world-{next(self._serial)}",
                                              initial=initial))


def _world_tx_target() -> Target:
    from sitl.radio.client import encode_tx, tx_key

    _anchors, relays, fws = _fleet()

    def seeds(rng: random.Random) -> list[Any]:
        return [(tx_key(relays[0]), encode_tx(k, d)) for k, d in _keyed(rng)]

    def structured(rng: random.Random) -> Any:
        key, data = _structured_message(rng)
        txk = rng.choice([tx_key(rng.choice(relays + fws)), f"albatross/radio/tx/{_forged_id(rng)}",
                          f"albatross/radio/tx/{rng.choice(_UNICODE_DIGITS)}{rng.randrange(9)}",
                          "albatross/radio/tx/x"])
        return (txk, encode_tx(key, data) if rng.random() < 0.8 else data)

    def setup() -> Feed:
        wp = _WorldProc()

        def feed(data: Any) -> bool:
            key, frame = data if isinstance(data, tuple) else (tx_key(relays[0]), data)
            n = wp.proc.bridge.stats.frames
            wp.proc._on_tx(key, frame)
            return wp.proc.bridge.stats.frames > n
        feed.world = wp  # type: ignore[attr-defined]  (kept alive with the feed)
        return feed

    return Target("world.on_tx", setup, seeds, structured, reset_every=50_000)


def _world_lockstep_target() -> Target:
    from sitl.fleet.lockstep import LINK_VERSION, Report, encode

    names = [n for n in _ids() if n != "base"]

    def seeds(rng: random.Random) -> list[Any]:
        return [encode(Report(LINK_VERSION, n, 0.2 * k, 10.0 * k, 5.0, 100.0))
                for k, n in enumerate(names[:6])]

    def structured(rng: random.Random) -> Any:
        vals: list[Any] = [LINK_VERSION, rng.choice(names + ["ghost", "", "x" * 300]), 1.0,
                           0.0, 0.0, 100.0]
        for _ in range(rng.randint(0, 3)):
            vals[rng.randrange(6)] = rng.choice(EXTREMES)
        try:
            return _pack([1, *vals])  # tag 1: a Report
        except (TypeError, OverflowError):
            return b"\x91\x01"

    def setup() -> Feed:
        wp = _WorldProc()
        proc = wp.proc
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        addr = proc.sock.getsockname()

        def feed(data: Any) -> bool:
            n = len(proc.master.reports), dict(proc.master.reports)
            tx.sendto(data[:4096], addr)
            for _ in range(3):
                proc._take_reports()
            if len(proc.master.reports) > len(proc.expected):
                raise AssertionError("reports kept of shims not in the fleet")
            return proc.master.reports != n[1] or len(proc.master.reports) != n[0]
        feed.world = (wp, tx)  # type: ignore[attr-defined]
        return feed

    return Target("world.lockstep", setup, seeds, structured, reset_every=50_000)


# -- operator links -------------------------------------------------------------------------

#: The patterns' plans, per (strategy, resumed), shared by every set-up of the operator
#: target (each takes the planner a second or more).
_PLANS: dict[tuple[str, bool], Any] = {}


def _operator_target(what: str) -> Target:
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.station import GroundStation

    names = [n for n in _ids() if n != "base"]

    def seeds(rng: random.Random) -> list[Any]:
        if what == "search":
            return [op.encode(op.SearchRequest(1, f"req-{k}", st))
                    for k, st in enumerate(("parallel", "informed", "spiral", "lawnmower"))]
        if what == "command":
            return [op.encode(op.VehicleCommand(1, f"c{k}", names[k % len(names)], c))
                    for k, c in enumerate(op.VEHICLE_COMMANDS)]
        return [op.encode(op.RadarScanMsg(1, 5.0 * k, [5.0 * k + 0.1 * i for i in range(4)],
                                          [100.0 * i for i in range(4)], [50.0] * 4,
                                          [10.0] * 4)) for k in range(4)]

    def structured(rng: random.Random) -> Any:
        if what == "search":
            return _pack({"version": rng.choice((1, 1, 2)),
                                           "request_id": rng.choice(("r", "", "x" * 80,
                                                                     "\u0661", "a\nb",
                                                                     f"r{rng.random()}")),
                                           "strategy": rng.choice(("parallel", "informed", "",
                                                                   "nope", 7, None))})
        if what == "command":
            return _pack({"version": 1, "request_id": f"c{rng.random()}",
                                           "vehicle": rng.choice(names + ["base", "ghost", ""]),
                                           "command": rng.choice((*op.VEHICLE_COMMANDS,
                                                                  "disarm", "", "x" * 20))})
        n = rng.choice((0, 1, 5, 300))
        vals = [[rng.choice((1.0, 5.0, 1e7, 0.0)) for _ in range(n)] for _ in range(4)]
        if rng.random() < 0.5:
            vals[rng.randrange(4)] = [rng.choice(EXTREMES)] * max(n, 1)
        try:
            return _pack([1, rng.choice((5.0, 0.0, 1e7, math.nan)), *vals])
        except (TypeError, OverflowError):
            return b"\x92\x01\x00"

    class _Station(GroundStation):
        """The real station, its plans memoized per strategy: a pattern takes the planner
        seconds (its own benchmark's business); the intake around it is what is fuzzed."""

        plans = _PLANS

        def _make_plan(self, req: Any, t: float, resumed: bool) -> Any:
            key = (req.strategy, resumed)
            if req.strategy == "informed" or key not in self.plans:
                plan = super()._make_plan(req, t, resumed)
                if req.strategy == "informed":
                    return plan
                self.plans[key] = plan
            return self.plans[key]

    def setup() -> Feed:
        s = _scenario()
        gs = _Station(s, MeshNode(MemoryHub().connect(0), MeshRouter(0, relay=False)),
                      engage=True)
        from groundstation.planner import STRATEGIES

        for st in STRATEGIES if what == "search" else ():  # (planned before the run)
            if st != "informed" and (st, False) not in gs.plans:
                gs._make_plan(op.SearchRequest(1, "warm", st), 0.0, False)
        t = [0.0]

        def feed(data: Any) -> bool:
            t[0] += 0.05
            if what == "search":
                req = op.decode(data, op.SearchRequest)
                if req is None:
                    return False
                gs.start_search(req, t[0])
            elif what == "command":
                cmd = op.decode(data, op.VehicleCommand)
                if cmd is None:
                    return False
                gs.vehicle_command(cmd, t[0])
            else:
                scan = op.decode(data, op.RadarScanMsg)
                if scan is None:
                    return False
                gs.on_radar(scan)
            gs.node.bus._inbox.clear()  # type: ignore[attr-defined]
            return True
        return feed

    return Target(f"operator.{what}", setup, seeds, structured, reset_every=5_000)


def targets() -> list[Target]:
    """Every mesh-side receive path."""
    kinds = [wire.State, wire.RangeSet, wire.PositionEstimate, wire.Detection, wire.Plan,
             wire.Command, wire.RelayReposition, wire.DetectionAck]
    return [
        *(_decode_target(k) for k in kinds),
        _parse_key_target(),
        _bridge_target(),
        _client_target(),
        _radio_bus_target(),
        _ranging_target(),
        _station_target(),
        _agent_target("companion.fixed_wing.mesh", "fixed_wing"),
        _agent_target("companion.relay.mesh", "relay"),
        _fixes_target(),
        _world_tx_target(),
        _world_lockstep_target(),
        _operator_target("search"),
        _operator_target("command"),
        _operator_target("radar"),
    ]
