"""Where position fixes come from: the interface the estimator reads, and a UDP feed.

On the aircraft the fixes come from relative localization over RF ranges; any other
external positioning system can feed the same interface. :class:`UdpFixSource` receives
versioned, validated fix messages on a local UDP port (used by the SITL's truth-based
test feed until localization runs, and by external positioning systems).
"""

from __future__ import annotations

import logging
import math
import socket
from typing import Protocol

import msgspec

from companion.estimator import PositionFix

__all__ = ["FixSource", "FixMessage", "FIX_WIRE_VERSION", "encode_fix", "decode_fix",
           "UdpFixSource"]

log = logging.getLogger(__name__)

FIX_WIRE_VERSION = 1


class FixSource(Protocol):
    def poll(self, t: float) -> PositionFix | None:
        """The newest not-yet-used fix stamped at or before ``t``, if any."""
        ...


class FixMessage(msgspec.Struct, array_like=True, forbid_unknown_fields=True):
    version: int
    t: float
    x: float
    y: float
    cov_xx: float
    cov_xy: float
    cov_yy: float


_decoder = msgspec.msgpack.Decoder(FixMessage)


def encode_fix(fix: PositionFix) -> bytes:
    (cxx, cxy), (_, cyy) = fix.cov
    return msgspec.msgpack.encode(FixMessage(FIX_WIRE_VERSION, fix.t, fix.x, fix.y, cxx, cxy, cyy))


def decode_fix(data: bytes) -> PositionFix:
    """Decode and validate a fix; raise ValueError naming the problem."""
    try:
        m = _decoder.decode(data)
    except msgspec.DecodeError as exc:
        raise ValueError(f"malformed fix message: {exc}") from exc
    if m.version != FIX_WIRE_VERSION:
        raise ValueError(f"fix message version {m.version}, expected {FIX_WIRE_VERSION}")
    # Finite and bounded first: an overflowing field (1e308 squared) raised OverflowError
    # here, which the receive loop did not expect, and a NaN position passed.
    vals = (m.t, m.x, m.y, m.cov_xx, m.cov_xy, m.cov_yy)
    if not all(isinstance(v, float | int) and math.isfinite(v) and abs(v) <= 1e10
               for v in vals):
        raise ValueError("fix message field not finite or out of range")
    if not (m.cov_xx > 0 and m.cov_yy > 0 and m.cov_xy * m.cov_xy < m.cov_xx * m.cov_yy):
        raise ValueError("fix covariance is not positive definite")
    return PositionFix(m.t, m.x, m.y, ((m.cov_xx, m.cov_xy), (m.cov_xy, m.cov_yy)))


class UdpFixSource:
    """Fixes arriving as :class:`FixMessage` datagrams on ``host:port``."""

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self._queue: list[PositionFix] = []
        self.rejected = 0

    def _drain(self) -> None:
        while True:
            try:
                data = self._sock.recv(4096)
            except BlockingIOError:
                return
            try:
                self._queue.append(decode_fix(data))
            except ValueError as exc:
                self.rejected += 1
                log.warning("dropped fix datagram: %s", exc)

    def poll(self, t: float) -> PositionFix | None:
        self._drain()
        ready = [f for f in self._queue if f.t <= t + 1e-9]
        if not ready:
            return None
        self._queue = [f for f in self._queue if f.t > t + 1e-9]
        return max(ready, key=lambda f: f.t)

    def close(self) -> None:
        self._sock.close()
