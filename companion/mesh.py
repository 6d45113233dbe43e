"""Relay mesh: multi-hop flooding with duplicate suppression and a hop limit.

Paper section II-B: every radio delivery is a single hop, so quadrotor relays
forward what they hear until the fixed-wings reach the base station.

:class:`MeshRouter` is the pure decision logic (no I/O): for each received message
it says whether to hand it to the application and whether, and as what, to
re-send it. :class:`MeshNode` is the thin adapter joining a router to a
:class:`~companion.bus.Bus` and the typed wire layer.

Hop count
---------
``msg.hops`` counts the relays that have re-sent a message: 0 as originated, so a
message received with ``hops = h`` has travelled ``h + 1`` radio hops. A router
re-sends a message only while its copy can still arrive within ``hop_limit``
radio hops, i.e. iff ``h + 2 <= hop_limit``.

Per-kind hop limits
-------------------
Not every message needs the whole mesh. ``RangeSet`` and ``PositionEstimate`` feed the
localization of agents that range to their sender (RF ranging reaches ~1200 m, a radio
hop 500 m), so they travel at most :data:`LOCAL_HOP_LIMIT` radio hops (the sender's
neighbours and theirs); ``State``, ``Detection``, ``DetectionAck``, ``Plan``, ``Command``
and ``RelayReposition`` must reach the base station or a fixed-wing anywhere and keep the
router's ``hop_limit``. A kind's limit never exceeds ``hop_limit`` (see
:data:`KIND_HOP_LIMITS` and docs/mesh.md).

Duplicate suppression
---------------------
A message is identified by ``(sender, seq)``. A router remembers the last
``memory`` identities it has seen (its own originated messages included) in LRU
order; a message seen before is neither delivered nor forwarded again.

Intake guard
------------
:meth:`MeshNode._on_payload` is the one door of every received sample: a payload that
does not decode, a message from a sender outside the fleet's roster or a RangeSet naming
one (when the node knows the roster), a kind only the ground station sends (``Plan``,
``RelayReposition``, ``DetectionAck``) from another sender, and a handler that raises are
each dropped, counted by reason in :attr:`MeshNode.drops`
(:class:`albatross.ratelog.DropLog`, one rate-limited line per reason) and the loop goes
on: no message kills the process that heard it.
Dropped messages are not forwarded either, so a relay does not spread a forgery.
"""

from __future__ import annotations

import logging
import secrets
from collections import OrderedDict
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import msgspec

from albatross.ratelog import DropLog
from companion import wire
from companion.bus import Bus, Subscription, send

__all__ = [
    "MeshRouter",
    "MeshNode",
    "random_first_seq",
    "RouteDecision",
    "MeshStats",
    "LOCAL_HOP_LIMIT",
    "KIND_HOP_LIMITS",
    "STATION_ID",
    "STATION_KINDS",
]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=wire.Message)


#: Radio hops of the messages only neighbours (and their neighbours) use.
LOCAL_HOP_LIMIT = 2
#: Default hop limit per message kind; kinds not listed use the router's ``hop_limit``.
KIND_HOP_LIMITS: Mapping[int, int] = {
    wire.Kind.RANGE_SET: LOCAL_HOP_LIMIT,
    wire.Kind.POSITION_ESTIMATE: LOCAL_HOP_LIMIT,
}


#: The ground station's mesh id (:data:`albatross.nodes.BASE_ID`).
STATION_ID = 0
#: Kinds only the ground station originates: the same kind from anyone else is forged.
STATION_KINDS: frozenset[type[wire.Message]] = frozenset(
    {wire.Plan, wire.RelayReposition, wire.DetectionAck})


@dataclass(frozen=True)
class RouteDecision:
    """What to do with one received message."""

    deliver: bool
    forward: wire.Message | None = None
    reason: str = ""


@dataclass
class MeshStats:
    received: int = 0
    delivered: int = 0
    duplicates: int = 0
    own_echoes: int = 0
    forwarded: int = 0
    hop_limited: int = 0
    originated: int = 0
    by_hops: dict[int, int] = field(default_factory=dict)


class MeshRouter:
    """Pure flooding router of one agent.

    Parameters
    ----------
    node_id : int
        This agent's id.
    relay : bool
        Whether this agent re-sends what it hears (relays, possibly anchors);
        fixed-wings and the base station only originate and consume.
    hop_limit : int
        Maximum number of radio hops a message may travel (>= 1).
    memory : int
        Number of ``(sender, seq)`` identities remembered for duplicate suppression.
    kind_hop_limits : mapping kind -> int, optional
        Smaller hop limits of some message kinds (default :data:`KIND_HOP_LIMITS`;
        ``{}``: every kind floods up to ``hop_limit``).
    """

    def __init__(self, node_id: int, *, relay: bool, hop_limit: int = 8, memory: int = 4096,
                 kind_hop_limits: Mapping[int, int] | None = None):
        if hop_limit < 1:
            raise ValueError("hop_limit must be at least 1")
        if memory < 1:
            raise ValueError("memory must be at least 1")
        limits = KIND_HOP_LIMITS if kind_hop_limits is None else kind_hop_limits
        if any(v < 1 for v in limits.values()):
            raise ValueError("every kind's hop limit must be at least 1")
        self.node_id = node_id
        self.relay = relay
        self.hop_limit = hop_limit
        self.memory = memory
        #: Effective hop limit of each kind that has its own (capped at ``hop_limit``).
        self.kind_hop_limits: dict[int, int] = {int(k): min(int(v), hop_limit)
                                                for k, v in limits.items()}
        self._seen: OrderedDict[tuple[int, int], None] = OrderedDict()
        self.stats = MeshStats()

    def limit_for(self, kind: int) -> int:
        """Radio hops a message of ``kind`` may travel through this router."""
        return self.kind_hop_limits.get(kind, self.hop_limit)

    def _remember(self, ident: tuple[int, int]) -> bool:
        """Record ``ident``; return False if it was already known."""
        if ident in self._seen:
            self._seen.move_to_end(ident)
            return False
        self._seen[ident] = None
        if len(self._seen) > self.memory:
            self._seen.popitem(last=False)
        return True

    def originate(self, msg: wire.Message) -> None:
        """Note a message this agent sends itself (its echoes are then ignored)."""
        self._remember((msg.sender, msg.seq))
        self.stats.originated += 1

    def on_receive(self, msg: wire.Message) -> RouteDecision:
        """Decide about a received, already validated message."""
        stats = self.stats
        stats.received += 1
        if msg.sender == self.node_id:
            stats.own_echoes += 1
            return _OWN
        # Inlined _remember: this runs for every copy of every message heard.
        seen = self._seen
        ident = (msg.sender, msg.seq)
        if ident in seen:
            seen.move_to_end(ident)
            stats.duplicates += 1
            return _DUPLICATE
        seen[ident] = None
        if len(seen) > self.memory:
            seen.popitem(last=False)
        stats.delivered += 1
        h = msg.hops + 1
        stats.by_hops[h] = stats.by_hops.get(h, 0) + 1
        if not self.relay:
            return _DELIVER
        if getattr(msg, "target", None) == self.node_id:
            return _ADDRESSED
        if msg.hops + 2 > self.kind_hop_limits.get(msg.kind, self.hop_limit):
            stats.hop_limited += 1
            return _HOP_LIMITED
        stats.forwarded += 1
        return RouteDecision(True, _forwarded(msg), "")


# The decisions without a forward are always the same: made once.
_OWN = RouteDecision(False, None, "own message")
_DUPLICATE = RouteDecision(False, None, "duplicate")
_DELIVER = RouteDecision(True, None, "")
_ADDRESSED = RouteDecision(True, None, "addressed to this agent")
_HOP_LIMITED = RouteDecision(True, None, "hop limit")

# Every relay that hears the same (decoded once, shared) message forwards the same
# copy with hops + 1: build it, and encode and validate it, once for all of them.
# Keyed by the identity of the received message; the entry keeps that message alive
# so its id cannot be reused while it is cached. Messages are frozen.
_FORWARD_CACHE_SIZE = 4096
_forward_cache: dict[int, tuple[wire.Message, wire.Message]] = {}
_encode_cache: dict[int, tuple[wire.Message, str, bytes]] = {}


def _forwarded(msg: wire.Message) -> wire.Message:
    hit = _forward_cache.get(id(msg))
    if hit is not None and hit[0] is msg:
        return hit[1]
    fwd = msg.forwarded()
    if len(_forward_cache) >= _FORWARD_CACHE_SIZE:
        del _forward_cache[next(iter(_forward_cache))]
    _forward_cache[id(msg)] = (msg, fwd)
    return fwd


def _encoded(msg: wire.Message) -> tuple[str, bytes]:
    """``(key, bytes)`` of a message to forward, as :func:`companion.bus.send` makes them."""
    hit = _encode_cache.get(id(msg))
    if hit is not None and hit[0] is msg:
        return hit[1], hit[2]
    key, data = wire.key_for(msg), wire.encode(msg)
    if len(_encode_cache) >= _FORWARD_CACHE_SIZE:
        del _encode_cache[next(iter(_encode_cache))]
    _encode_cache[id(msg)] = (msg, key, data)
    return key, data


def _names_outside(msg: wire.Message, roster: Collection[int]) -> bool:
    """Whether ``msg`` is a RangeSet with a peer outside ``roster``: ids that nobody flies
    would each cost the localization a row. (A target outside it is left to its
    addressee: nobody acts on it, and an in-process world may leave out some of the
    scenario's vehicles the station still addresses.)"""
    return type(msg) is wire.RangeSet and not all(
        p in roster for p in msg.peers)  # type: ignore[attr-defined]


def random_first_seq() -> int:
    """A random first sequence number for a process joining a running mesh."""
    return secrets.randbits(32)


class MeshNode:
    """An agent on the mesh: a :class:`MeshRouter` joined to a bus.

    Received messages are validated (bad ones logged and dropped by the wire
    layer), deduplicated, handed to the handlers registered with :meth:`on`, and
    forwarded if this agent is a relay. Everything happens inside :meth:`poll`.

    ``first_seq`` is this agent's first sequence number. A process that can restart
    while the mesh runs on (a companion, the ground station) starts at a random one
    (:func:`random_first_seq`): counting from 0 again, its new messages could be taken
    by the relays for old ones they remember, and an acknowledgement of an old
    detection for a new one. In-process runs start at 0, to stay repeatable.

    Examples
    --------
    >>> from companion.bus import MemoryHub
    >>> hub = MemoryHub()
    >>> gs = MeshNode(hub.connect(0), MeshRouter(0, relay=False))
    >>> fw = MeshNode(hub.connect(11), MeshRouter(11, relay=False))
    >>> got = []
    >>> gs.on(wire.State, got.append)
    >>> fw.send(fw.make(wire.State, t=1.0, role=wire.Role.FIXED_WING))
    >>> _ = hub.poll_all()
    >>> got[0].sender, got[0].seq
    (11, 0)
    """

    def __init__(self, bus: Bus, router: MeshRouter, first_seq: int = 0, *,
                 roster: Collection[int] | None = None,
                 station_id: int | None = STATION_ID):
        if bus.node_id != router.node_id:
            raise ValueError("bus and router belong to different agents")
        #: The fleet's ids (None: not known, any id is taken): a message from another
        #: sender, or a RangeSet naming another agent, is dropped.
        #: Kept as given, so an in-process world can add the agents it builds later.
        self.roster: Collection[int] | None = roster
        #: Only this sender's :data:`STATION_KINDS` are taken (None: anyone's).
        self.station_id = station_id
        #: What this node dropped, by reason (the process's status and summary show it).
        self.drops = DropLog(log, f"message at node {router.node_id}")
        self.bus = bus
        self.router = router
        self.node_id = router.node_id
        self._seq = wire.SeqCounter(first_seq)
        self._handlers: list[tuple[type[wire.Message] | None, Callable[[Any], None]]] = []
        # message type -> its handlers, in registration order (rebuilt by on()).
        self._dispatch: dict[type, tuple[Callable[[Any], None], ...]] = {}
        # As subscribe_messages() would, with one call level less per copy heard.
        self._sub: Subscription = bus.subscribe(f"{wire.KEY_PREFIX}/*/*", self._on_payload)
        self.bytes_sent = 0

    def next_seq(self) -> int:
        """The next sequence number of this agent (for messages built by hand)."""
        return self._seq()

    def make(self, cls: type[M], *, t: float, **fields: Any) -> M:
        """A new message of type ``cls`` from this agent with the next sequence number."""
        return cls(sender=self.node_id, seq=self._seq(), t=t, **fields)

    def send(self, msg: wire.Message) -> None:
        """Originate ``msg`` (its ``sender`` must be this agent)."""
        if msg.sender != self.node_id:
            raise ValueError(f"agent {self.node_id} cannot originate a message of {msg.sender}")
        if msg.hops != 0:
            msg = msgspec.structs.replace(msg, hops=0)
        self.router.originate(msg)
        self.bytes_sent += send(self.bus, msg)

    def on(self, cls: type[M] | None, handler: Callable[[M], None]) -> None:
        """Call ``handler(msg)`` for each delivered message of type ``cls`` (None: all)."""
        self._handlers.append((cls, handler))
        self._dispatch.clear()

    def _handlers_for(self, typ: type) -> tuple[Callable[[Any], None], ...]:
        hs = self._dispatch.get(typ)
        if hs is None:
            hs = tuple(h for cls, h in self._handlers if cls is None or issubclass(typ, cls))
            self._dispatch[typ] = hs
        return hs

    def _on_payload(self, key: str, payload: bytes) -> None:
        try:
            msg = wire.decode_strict(payload, key)
        except wire.WireError as exc:
            self.drops.drop(exc.reason, exc, where=str(key)[:80])
            return
        except Exception as exc:  # noqa: BLE001 - no payload may end the receive loop
            self.drops.drop("decoder error", f"{type(exc).__name__}: {exc}")
            return
        typ = type(msg)
        roster = self.roster
        if roster is not None:
            if msg.sender not in roster:
                self.drops.drop("sender not in the fleet", f"{typ.__name__} from {msg.sender}")
                return
            if _names_outside(msg, roster):
                self.drops.drop("names an id not in the fleet",
                                f"{typ.__name__} from {msg.sender}")
                return
        if (self.station_id is not None and typ in STATION_KINDS
                and msg.sender != self.station_id):
            self.drops.drop("station's kind from another node",
                            f"{typ.__name__} from {msg.sender}")
            return
        try:
            decision = self.router.on_receive(msg)
            if decision.forward is not None:
                key, data = _encoded(decision.forward)
                self.bus.publish(key, data)
                self.bytes_sent += len(data)
        except Exception as exc:  # noqa: BLE001 - no payload may end the receive loop
            self.drops.drop("forward failed", f"{typ.__name__}: {type(exc).__name__}: {exc}")
            return
        if decision.deliver:
            handlers = self._dispatch.get(typ)
            if handlers is None:
                handlers = self._handlers_for(typ)
            for handler in handlers:
                try:
                    handler(msg)
                except Exception as exc:  # noqa: BLE001 - one message must not kill the node
                    # A handler's bug on one (valid but unforeseen) message: the others
                    # still get it and the loop goes on; the count and the line say so.
                    self.drops.drop(f"{typ.__name__} handler raised {type(exc).__name__}",
                                    f"{getattr(handler, '__qualname__', handler)}: {exc}")

    def poll(self) -> int:
        """Process everything received so far; returns the number of samples."""
        return self.bus.poll()

    def close(self) -> None:
        self._sub.close()
        self.bus.close()
