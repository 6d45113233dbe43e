"""The world's side of the simulated radio across processes (pure logic, no I/O).

Every agent of a SITL fleet transmits on ``albatross/radio/tx/<id>``
(:class:`sitl.radio.client.SimRadioBus`). :class:`RadioBridge` takes one such frame,
checks it, draws the channel of :mod:`sitl.radio.channel` once per other agent at the truth
distances of the moment (range limit, fading loss for the payload size, the sender's
rate cap; the same model and the same per-sender generators ``default_rng([seed, id])``
as :class:`sitl.radio.radio_bus.RadioBus`) and returns the frames to hand to each receiver on
``albatross/radio/rx/<id>``. Each delivery is a single hop. The caller owns the bus.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import msgspec
import numpy as np
from numpy.typing import ArrayLike

from albatross.ratelog import DropLog
from sitl.radio.channel import ChannelParams, RadioChannel
from sitl.radio.client import TX_PREFIX, RadioFrameError, decode_tx, encode_rx, rx_key

__all__ = ["BridgeStats", "RadioBridge"]

log = logging.getLogger(__name__)


class BridgeStats(msgspec.Struct):
    frames: int = 0  #: frames transmitted (valid)
    attempted: int = 0  #: receiver draws
    delivered: int = 0
    out_of_range: int = 0
    bad_frames: int = 0
    unknown_sender: int = 0


class RadioBridge:
    """Channel draws for frames sent by the agents of one simulated fleet.

    Parameters
    ----------
    seed : int
        Scenario seed; sender ``i`` draws from ``default_rng([seed, i])``.
    params : ChannelParams, optional
        Channel parameters (default SPEC section 5).
    """

    def __init__(self, seed: int, params: ChannelParams | None = None) -> None:
        self.seed = seed
        self.params = params or ChannelParams()
        self._channels: dict[int, RadioChannel] = {}
        self.stats = BridgeStats()
        #: per sender: [frames, delivered]
        self.per_sender: dict[int, list[int]] = {}
        #: frames dropped, by reason (one rate-limited line each)
        self.drops = DropLog(log, "radio frame")

    def _channel(self, sender: int) -> RadioChannel:
        ch = self._channels.get(sender)
        if ch is None:
            ch = RadioChannel(self.params, np.random.default_rng([self.seed, sender]))
            self._channels[sender] = ch
        return ch

    @staticmethod
    def sender_of(key: str) -> int | None:
        """The agent id of a ``albatross/radio/tx/<id>`` key (None if it is not one)."""
        if not isinstance(key, str):
            return None
        head, _, tail = key.rpartition("/")
        # ASCII digits only: str.isdigit() takes other scripts' digits, which int() refuses
        # (the crash that ended the world process, and with it every node).
        if head != TX_PREFIX or not 0 < len(tail) <= 5 or not tail.isascii() \
                or not tail.isdigit() or int(tail) > 0xFFFF:
            return None
        return int(tail)

    def route(self, key: str, data: bytes, positions: Mapping[int, ArrayLike],
              t: float) -> list[tuple[str, bytes]]:
        """The ``(rx key, frame)`` deliveries of one transmitted frame.

        ``positions`` maps every agent on the air to its truth position now; a frame from
        an agent not in it, or one that does not decode, is dropped with one log line.
        """
        sender = self.sender_of(key)
        if sender is None or sender not in positions:
            self.stats.unknown_sender += 1
            self.drops.drop("unknown transmitter", where=str(key)[:80])
            return []
        try:
            frame = decode_tx(data)
        except RadioFrameError as exc:
            self.stats.bad_frames += 1
            self.drops.drop("bad frame", exc, where=str(key)[:80])
            return []
        me = np.asarray(positions[sender], dtype=float)
        others = sorted(i for i in positions if i != sender)
        self.stats.frames += 1
        counts = self.per_sender.setdefault(sender, [0, 0])
        counts[0] += 1
        if not others:
            return []
        xyz = np.asarray([positions[i] for i in others], dtype=float)
        dist = np.linalg.norm(xyz - me, axis=1)
        ok = self._channel(sender).transmit(sender, dist, len(frame.payload), t)
        self.stats.attempted += len(others)
        self.stats.out_of_range += int((dist > self.params.d_max_m).sum())
        to = [i for i, k in zip(others, ok, strict=True) if k]
        self.stats.delivered += len(to)
        counts[1] += len(to)
        if not to:
            return []
        out = encode_rx(sender, frame.key, frame.payload)
        return [(rx_key(i), out) for i in to]
