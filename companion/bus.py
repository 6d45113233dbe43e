"""Message bus between vehicles and the ground station (peers, no broker).

One small interface, :class:`Bus`, with two implementations chosen by a string
(:func:`open_bus`):

* ``"memory://"`` or ``"memory://<hub>"`` -- :class:`MemoryBus`, an in-process hub
  for in-process runs and tests: deterministic, no threads. ``publish`` queues a
  copy for every other node with a matching subscription; ``poll`` delivers the
  queue in publish order.
* ``"zenoh"`` (default peer config), ``"zenoh:<file.json5>"`` or
  ``"zenoh:{...json5...}"`` -- :class:`ZenohBus` over Eclipse Zenoh. Samples are
  queued by Zenoh's threads and handed to callbacks only inside ``poll``, in the
  caller's thread, so both implementations have the same threading contract.

In both, a node does not receive what it published itself. Payloads are bytes;
:func:`send` and :func:`subscribe_messages` add the typed wire layer
(:mod:`companion.wire`): encode with the key of the message, and decode and
validate on receipt (a bad message is logged and dropped inside ``poll``).

Key expressions follow Zenoh: chunks separated by ``/``, ``*`` matches exactly one
chunk and ``**`` any number of chunks (including none).
"""

from __future__ import annotations

import json
import logging
import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

from albatross.ratelog import DropLog
from companion import wire
from companion.zenoh_security import check_node_certificate

__all__ = [
    "Bus",
    "Callback",
    "Subscription",
    "MemoryHub",
    "MemoryBus",
    "ZenohBus",
    "open_bus",
    "key_matches",
    "send",
    "subscribe_messages",
    "zenoh_loopback_config",
]

log = logging.getLogger(__name__)
#: Messages whose :func:`subscribe_messages` handler raised, by reason (rate-limited lines).
drops = DropLog(log, "message")

#: ``callback(key, payload)`` called from :meth:`Bus.poll`.
Callback = Callable[[str, bytes], None]


@lru_cache(maxsize=65536)
def key_matches(expr: str, key: str) -> bool:
    """Whether the concrete ``key`` matches the key expression ``expr`` (``*``, ``**``).

    Cached: a mission uses a few dozen keys (topic × sender) and expressions, and the
    in-memory hub asks this for every delivery.
    """
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    head = e[0]
    if head == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    if head == "*" or head == k[0]:
        return _match(e[1:], k[1:])
    return False


class Subscription:
    """Handle of one subscription; ``close()`` stops deliveries to its callback."""

    def __init__(self, key_expr: str, callback: Callback, on_close: Callable[[], None]):
        self.key_expr = key_expr
        self.callback = callback
        self._on_close = on_close
        self.closed = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._on_close()


class Bus(ABC):
    """Publish/subscribe interface every component uses.

    Callbacks run only inside :meth:`poll`, in the calling thread.
    """

    node_id: int

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on the concrete key ``key``."""

    @abstractmethod
    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        """Call ``callback(key, payload)`` for every sample matching ``key_expr``."""

    @abstractmethod
    def poll(self) -> int:
        """Deliver every sample received so far; return how many were delivered."""

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------- memory


class MemoryHub:
    """In-process medium connecting :class:`MemoryBus` nodes.

    ``link_filter(src, dst, key, payload) -> bool`` may veto single deliveries
    (a test hook; the radio model lives in :mod:`sitl.radio.radio_bus`).
    """

    def __init__(self, link_filter: Callable[[int, int, str, bytes], bool] | None = None):
        self.nodes: dict[int, MemoryBus] = {}
        self.link_filter = link_filter

    def connect(self, node_id: int) -> MemoryBus:
        if node_id in self.nodes:
            raise ValueError(f"node {node_id} is already connected to this hub")
        bus = MemoryBus(self, node_id)
        self.nodes[node_id] = bus
        return bus

    def _route(self, src: int, key: str, payload: bytes,
               only: Sequence[int] | None = None) -> None:
        nodes = self.nodes
        targets = sorted(nodes) if only is None else sorted(set(only))
        link_filter = self.link_filter
        item = (key, payload)
        for nid in targets:  # fixed order: deterministic
            if nid == src:
                continue
            node = nodes.get(nid)
            if node is None:
                continue
            wants = node._wanted.get(key)
            if wants is None:
                wants = node._wants(key)
            if not wants:
                continue
            if link_filter is not None and not link_filter(src, nid, key, payload):
                continue
            node._inbox.append(item)

    def pending(self) -> int:
        return sum(len(n._inbox) for n in self.nodes.values())

    def poll_all(self) -> int:
        """Poll every node (in id order) until no message is pending; total delivered."""
        total = 0
        while True:
            n = sum(self.nodes[i].poll() for i in sorted(self.nodes))
            if n == 0:
                return total
            total += n


class MemoryBus(Bus):
    """One node's end of a :class:`MemoryHub` (create with ``hub.connect(id)``)."""

    def __init__(self, hub: MemoryHub, node_id: int):
        self.hub = hub
        self.node_id = node_id
        self._subs: list[Subscription] = []
        self._inbox: deque[tuple[str, bytes]] = deque()
        self.closed = False
        # Per key: whether any subscription matches, and which ones (in subscription
        # order). Both are rebuilt whenever the subscriptions change.
        self._wanted: dict[str, bool] = {}
        self._matching: dict[str, tuple[Subscription, ...]] = {}

    def _subs_changed(self) -> None:
        self._wanted.clear()
        self._matching.clear()

    def _wants(self, key: str) -> bool:
        wants = self._wanted.get(key)
        if wants is None:
            wants = self._wanted[key] = any(key_matches(s.key_expr, key) for s in self._subs)
        return wants

    def _subs_for(self, key: str) -> tuple[Subscription, ...]:
        subs = self._matching.get(key)
        if subs is None:
            subs = tuple(s for s in self._subs if key_matches(s.key_expr, key))
            self._matching[key] = subs
        return subs

    def publish(self, key: str, payload: bytes) -> None:
        if self.closed:
            raise RuntimeError("bus is closed")
        self.hub._route(self.node_id, key, bytes(payload))

    def publish_to(self, receivers: Sequence[int], key: str, payload: bytes) -> None:
        """Publish to some nodes only (a simulated radio that already knows who heard it)."""
        if self.closed:
            raise RuntimeError("bus is closed")
        self.hub._route(self.node_id, key, bytes(payload), receivers)

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        sub = Subscription(key_expr, callback, lambda: None)

        def _close() -> None:
            self._subs.remove(sub)
            self._subs_changed()

        sub._on_close = _close
        self._subs.append(sub)
        self._subs_changed()
        return sub

    def poll(self) -> int:
        # Only what is queued now; callbacks may publish, and those replies are
        # delivered by the next poll, as over a real network.
        inbox = self._inbox
        n = len(inbox)
        matching = self._matching
        for _ in range(n):
            key, payload = inbox.popleft()
            # The matching subscriptions as they are when the sample is taken (a
            # callback that subscribes or closes one changes the next samples' set).
            subs = matching.get(key)
            if subs is None:
                subs = self._subs_for(key)
            for sub in subs:
                sub.callback(key, payload)
        return n

    def close(self) -> None:
        self.closed = True
        self._subs.clear()
        self._subs_changed()
        self._inbox.clear()
        self.hub.nodes.pop(self.node_id, None)


# ---------------------------------------------------------------------- zenoh


def zenoh_loopback_config(listen_port: int, connect_ports: Sequence[int] = ()) -> str:
    """JSON5 text of a peer config on 127.0.0.1 only, without multicast scouting."""
    cfg = {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{listen_port}"]},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in connect_ports]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
    }
    return json.dumps(cfg)


class ZenohBus(Bus):
    """A node on Eclipse Zenoh (peer mode unless the config says otherwise).

    Parameters
    ----------
    config : str or zenoh.Config or None
        JSON5 text, a path to a JSON5 file, a ``zenoh.Config`` or ``None`` for the
        default peer config.
    node_id : int
        This node's agent id (for the message layer; Zenoh has its own ids).
    queue_size : int
        Samples kept per subscription between two polls; beyond it the oldest
        are dropped.
    """

    def __init__(self, config: Any = None, node_id: int = 0, queue_size: int = 4096):
        import zenoh

        self._zenoh = zenoh
        if config is None:
            cfg = zenoh.Config()
            cfg.insert_json5("mode", '"peer"')
        elif isinstance(config, zenoh.Config):
            cfg = config
        elif isinstance(config, (str, Path)) and str(config).lstrip().startswith("{"):
            cfg = zenoh.Config.from_json5(str(config))
        else:
            path = Path(config)
            if not path.is_file():
                raise FileNotFoundError(f"zenoh config file not found: {path}")
            cfg = zenoh.Config.from_file(str(path))
        # Its certificate must be its own id's (companion/zenoh_security.py).
        check_node_certificate(cfg, node_id)
        self.node_id = node_id
        self.queue_size = queue_size
        self._session = zenoh.open(cfg)
        self._pubs: dict[str, Any] = {}
        self._subs: list[tuple[Subscription, Any]] = []
        self._lock = threading.Lock()
        self.closed = False

    def publish(self, key: str, payload: bytes) -> None:
        if self.closed:
            raise RuntimeError("bus is closed")
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._session.declare_publisher(key)
            self._pubs[key] = pub
        pub.put(bytes(payload))

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        # A ring keeps the newest samples when a slow poller falls behind; a FIFO
        # would block Zenoh's receive thread instead, stalling every subscriber.
        zsub = self._session.declare_subscriber(
            key_expr,
            self._zenoh.handlers.RingChannel(self.queue_size),
            allowed_origin=self._zenoh.Locality.REMOTE,
        )
        sub = Subscription(key_expr, callback, lambda: None)
        entry = (sub, zsub)

        def _close() -> None:
            with self._lock:
                self._subs.remove(entry)
            zsub.undeclare()

        sub._on_close = _close
        with self._lock:
            self._subs.append(entry)
        return sub

    def poll(self) -> int:
        n = 0
        with self._lock:
            subs = list(self._subs)
        for sub, zsub in subs:
            while not sub.closed:
                sample = zsub.try_recv()
                if sample is None:
                    break
                sub.callback(str(sample.key_expr), sample.payload.to_bytes())
                n += 1
        return n

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for sub, _ in list(self._subs):
            sub.close()
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
        self._session.close()


# -------------------------------------------------------------------- factory

_HUBS: dict[str, MemoryHub] = {}


def open_bus(spec: str, node_id: int, *, hub: MemoryHub | None = None) -> Bus:
    """Open a bus from its description string.

    ``"memory://"`` / ``"memory://<name>"``: a node on the process-wide hub of that
    name (or on ``hub`` if given). ``"zenoh"``: default Zenoh peer. ``"zenoh:<path>"``
    or a path ending in ``.json5``/``.json``: a Zenoh config file.
    ``"zenoh:{...}"``: inline JSON5.
    """
    if spec.startswith("memory://"):
        if hub is None:
            hub = _HUBS.setdefault(spec[len("memory://") :], MemoryHub())
        return hub.connect(node_id)
    if spec == "zenoh":
        return ZenohBus(None, node_id)
    if spec.startswith("zenoh:"):
        return ZenohBus(spec[len("zenoh:") :], node_id)
    if spec.endswith((".json5", ".json")):
        return ZenohBus(spec, node_id)
    raise ValueError(f"unknown bus {spec!r}: use 'memory://', 'zenoh' or 'zenoh:<config.json5>'")


# -------------------------------------------------------------- message layer


def send(bus: Bus, msg: wire.Message) -> int:
    """Encode ``msg`` and publish it on its key; return the payload size in bytes."""
    data = wire.encode(msg)
    bus.publish(wire.key_for(msg), data)
    return len(data)


def subscribe_messages(
    bus: Bus,
    handler: Callable[[wire.AnyMessage], None],
    topic: str = "*",
) -> Subscription:
    """Subscribe to decoded, validated messages of ``topic`` (``"*"``: every topic).

    A malformed message, another version, an unknown type or a message on a key
    that does not match it is logged (one line) and dropped; ``handler`` only
    ever sees valid messages and no exception reaches the caller of ``poll`` (one the
    handler raises is counted in :data:`drops` and logged, rate-limited).
    """
    if topic != "*" and topic not in wire.TOPICS:
        raise ValueError(f"unknown topic {topic!r}; known: {sorted(wire.TOPICS)}")

    def _on(key: str, payload: bytes) -> None:
        msg = wire.decode(payload, key)
        if msg is not None:
            try:
                handler(msg)
            except Exception as exc:  # noqa: BLE001 - the docstring's promise: poll goes on
                drops.drop(f"{type(msg).__name__} handler raised {type(exc).__name__}", exc,
                           where=key[:80])

    return bus.subscribe(f"{wire.KEY_PREFIX}/{topic}/*", _on)
