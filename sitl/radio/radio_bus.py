"""Simulated radio: a bus adapter that passes every message through the channel.

:class:`RadioBus` wraps any :class:`~companion.bus.Bus` (the in-memory hub or
Zenoh) of one agent. On ``publish`` it takes the truth positions of every agent
at send time from a callable supplied by the simulation, makes one channel draw
per other agent (:meth:`sitl.radio.channel.RadioChannel.transmit`: range limit, fading
loss for the message size, the sender's rate cap) and sends the payload in a
small radio frame naming the agents that received it. On receipt, a frame that
does not name this agent is discarded (it was lost on the air); the payload of a
frame that does is handed to the subscriber unchanged. Each delivery is thus a
single hop; multi-hop traffic is made by the relays (:mod:`companion.mesh`).

Every agent draws from its own generator, ``numpy.random.default_rng([seed,
node_id])``, so a run is repeatable whatever the order in which agents send.
The message size ``N_B`` used for the drop probability is the payload size, the
frame header is not counted.

Between two moves nothing about the geometry changes, so the distances between every
pair of agents and their mean received power are computed once per snapshot of the
positions and shared by every ``RadioBus`` (:class:`_Geometry`). A snapshot is
recognised by the identity of the mapping and of each position in it, and the time:
the simulation replaces a moved agent's position (as :class:`sitl.world.mesh_world.MeshWorld`
does every step), it does not modify the array in place.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from functools import lru_cache
from operator import is_
from typing import Annotated, Any

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from albatross.clock import Clock
from albatross.ratelog import DropLog
from companion.bus import Bus, Callback, Subscription
from sitl.radio.channel import ChannelParams, RadioChannel, mean_rx_power

__all__ = ["RadioBus", "RadioStats", "PositionsFn"]

log = logging.getLogger(__name__)

#: ``positions() -> {agent_id: (x, y, z)}``: truth positions now [m].
PositionsFn = Callable[[], Mapping[int, ArrayLike]]


class _Frame(msgspec.Struct, array_like=True, frozen=True):
    tx: Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
    t: Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]
    to: Annotated[list[Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]],
                  msgspec.Meta(max_length=1024)]
    payload: Annotated[bytes, msgspec.Meta(max_length=65536)]


_ENC = msgspec.msgpack.Encoder()
_DEC = msgspec.msgpack.Decoder(_Frame)


@lru_cache(maxsize=512)
def _decode_frame(data: bytes) -> _Frame:
    # One frame reaches every agent on the medium; decode it once, not once each.
    return _DEC.decode(data)


class _Geometry:
    """Distances and mean received powers between the agents of one positions snapshot."""

    __slots__ = ("pos", "values", "t", "ids", "index", "others", "dist", "_mu")

    def __init__(self, pos: Mapping[int, ArrayLike], t: float):
        self.pos = pos
        self.values = list(pos.values())  # kept: their identity marks the snapshot
        self.t = t
        ids = sorted(pos)
        self.ids = ids
        self.index = {a: k for k, a in enumerate(ids)}
        self.others = _others(tuple(ids))
        n = len(ids)
        xyz = np.asarray([pos[i] for i in ids], dtype=float).reshape(n, -1)
        # Row k: distance from agent k to every other agent, in id order (as
        # norm(xyz_others - me, axis=1) gives it, the same floating-point operations).
        full = np.linalg.norm(xyz[None, :, :] - xyz[:, None, :], axis=2)
        self.dist = full[~np.eye(n, dtype=bool)].reshape(n, n - 1) if n > 1 else full[:, :0]
        self._mu: dict[ChannelParams, tuple[np.ndarray, list[int], list[Any]]] = {}

    def matches(self, pos: Mapping[int, ArrayLike], t: float) -> bool:
        if pos is not self.pos or t != self.t or len(pos) != len(self.values):
            return False
        return all(map(is_, pos.values(), self.values))

    def mean_power(self, k: int, params: ChannelParams) -> tuple[np.ndarray, int, np.ndarray]:
        """Sender ``k``'s mean received power at every other agent, how many of them
        are out of range, and the indices of those in range."""
        hit = self._mu.get(params)
        if hit is None:
            mu = mean_rx_power(self.dist, params)
            hit = (mu, (self.dist > params.d_max_m).sum(axis=1).tolist(), [None] * len(mu))
            self._mu[params] = hit
        mu, oor, inr = hit
        idx = inr[k]
        if idx is None:
            idx = inr[k] = np.flatnonzero(mu[k] > -np.inf)
        return mu[k], oor[k], idx


@lru_cache(maxsize=16)
def _others(ids: tuple[int, ...]) -> list[list[int]]:
    return [[b for b in ids if b != a] for a in ids]


# The snapshot last computed, shared by every RadioBus (in lockstep they all send
# within one step of the same world).
_geometry: list[_Geometry | None] = [None]


def _geometry_of(pos: Mapping[int, ArrayLike], t: float) -> _Geometry:
    g = _geometry[0]
    if g is None or not g.matches(pos, t):
        g = _Geometry(pos, t)
        _geometry[0] = g
    return g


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
        #: frames dropped, by reason (one rate-limited line each)
        self.drops = DropLog(log, "radio frame")

    def publish(self, key: str, payload: bytes) -> None:
        t = self.clock.now()
        pos = self.positions()
        if self.node_id not in pos:
            return
        geo = _geometry[0]
        if geo is None or not geo.matches(pos, t):
            geo = _geometry_of(pos, t)
        k = geo.index[self.node_id]
        others = geo.others[k]
        stats = self.stats
        stats.sent += 1
        if not others:
            return
        mu, out_of_range, in_range = geo.mean_power(k, self.channel.params)
        got = self.channel.receivers(self.node_id, mu, len(payload), t, in_range)
        stats.attempted += len(others)
        stats.out_of_range += out_of_range
        to = [others[i] for i in got.tolist()]
        stats.delivered += len(to)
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
            except Exception as exc:  # noqa: BLE001 - a bad frame is a drop, never a crash
                self.stats.bad_frames += 1
                self.drops.drop("bad frame", f"{type(exc).__name__}: {exc}",
                                where=str(key)[:80])
                return
            if self.node_id in frame.to:
                self.stats.received += 1
                callback(key, frame.payload)

        return self.inner.subscribe(key_expr, _on)

    def poll(self) -> int:
        return self.inner.poll()

    def close(self) -> None:
        self.inner.close()
