"""Simulated radio: a bus adapter that passes every message through the channel.

:class:`RadioBus` wraps any :class:`~companion.bus.Bus` (the in-memory hub or
Zenoh) of one agent. On ``publish`` it takes the truth positions of every agent
at send time from a callable supplied by the simulation, makes one channel draw
per other agent (:meth:`sitl.channel.RadioChannel.transmit`: range limit, fading
loss for the message size, the sender's rate cap) and sends the payload in a
small radio frame naming the agents that received it. On receipt, a frame that
does not name this agent is discarded (it was lost on the air); the payload of a
frame that does is handed to the subscriber unchanged. Each delivery is thus a
single hop; multi-hop traffic is made by the relays (:mod:`companion.mesh`).

Every agent draws from its own generator, ``numpy.random.default_rng([seed,
node_id])``, so a run is repeatable whatever the order in which agents send.
The message size ``N_B`` used for the drop probability is the payload size, the
frame header is not counted.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from functools import lru_cache

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from albatross.clock import Clock
from companion.bus import Bus, Callback, Subscription
from sitl.channel import ChannelParams, RadioChannel

__all__ = ["RadioBus", "RadioStats", "PositionsFn"]

log = logging.getLogger(__name__)

#: ``positions() -> {agent_id: (x, y, z)}``: truth positions now [m].
PositionsFn = Callable[[], Mapping[int, ArrayLike]]


class _Frame(msgspec.Struct, array_like=True, frozen=True):
    tx: int
    t: float
    to: list[int]
    payload: bytes


_ENC = msgspec.msgpack.Encoder()
_DEC = msgspec.msgpack.Decoder(_Frame)


@lru_cache(maxsize=512)
def _decode_frame(data: bytes) -> _Frame:
    # One frame reaches every agent on the medium; decode it once, not once each.
    return _DEC.decode(data)


class RadioStats(msgspec.Struct):
    sent: int = 0
    attempted: int = 0  # receiver draws made
    delivered: int = 0  # receiver draws that succeeded
    out_of_range: int = 0
    received: int = 0
    bad_frames: int = 0


class RadioBus(Bus):
    """One agent's bus, seen through the simulated radio.

    Parameters
    ----------
    inner : Bus
        The bus that carries the frames (every agent's ``RadioBus`` must wrap a
        bus on the same medium).
    positions : callable
        ``positions() -> {agent_id: xyz}`` truth positions at the current time;
        agents absent from it can neither send nor receive.
    clock : Clock
        Simulated time, for the rate cap.
    seed : int
        Scenario seed; this agent draws from ``default_rng([seed, node_id])``.
    params : ChannelParams, optional
        Channel parameters (default SPEC section 5).
    """

    def __init__(
        self,
        inner: Bus,
        positions: PositionsFn,
        clock: Clock,
        seed: int,
        params: ChannelParams | None = None,
    ):
        self.inner = inner
        self.node_id = inner.node_id
        self.positions = positions
        self.clock = clock
        self.channel = RadioChannel(params, np.random.default_rng([seed, self.node_id]))
        self.stats = RadioStats()

    def publish(self, key: str, payload: bytes) -> None:
        t = self.clock.now()
        pos = self.positions()
        if self.node_id not in pos:
            return
        me = np.asarray(pos[self.node_id], dtype=float)
        others = sorted(i for i in pos if i != self.node_id)
        self.stats.sent += 1
        if not others:
            return
        xyz = np.asarray([pos[i] for i in others], dtype=float)
        dist = np.linalg.norm(xyz - me, axis=1)
        ok = self.channel.transmit(self.node_id, dist, len(payload), t)
        self.stats.attempted += len(others)
        self.stats.out_of_range += int((dist > self.channel.params.d_max_m).sum())
        to = [i for i, k in zip(others, ok, strict=True) if k]
        self.stats.delivered += len(to)
        if to:
            frame = _ENC.encode(_Frame(self.node_id, t, to, bytes(payload)))
            publish_to = getattr(self.inner, "publish_to", None)
            if publish_to is not None:  # in-memory medium: skip the agents that lost it
                publish_to(to, key, frame)
            else:
                self.inner.publish(key, frame)

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        def _on(key: str, data: bytes) -> None:
            try:
                frame = _decode_frame(data)
            except msgspec.DecodeError as exc:
                self.stats.bad_frames += 1
                log.warning("dropped radio frame on %s: %s", key, exc)
                return
            if self.node_id in frame.to:
                self.stats.received += 1
                callback(key, frame.payload)

        return self.inner.subscribe(key_expr, _on)

    def poll(self) -> int:
        return self.inner.poll()

    def close(self) -> None:
        self.inner.close()
