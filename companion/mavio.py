"""MAVLink 2 byte transports and a message endpoint over them.

Every link is one small transport with ``write / recv / wait / close`` (the shape of
crazyflie-lib's CRTP drivers), chosen by a connection string:

* any pymavlink connection string (``udpin:127.0.0.1:14550``, ``udpout:…``,
  ``tcp:…``, ``/dev/ttyACM0:921600`` …) -- :class:`MavutilTransport`;
* an in-memory byte pipe for in-process runs -- :func:`memory_pipe`.

:class:`MavEndpoint` encodes and decodes real MAVLink 2 frames over a transport,
counts and drops malformed bytes, and records every frame to a ``.tlog``.
"""

from __future__ import annotations

import logging
import os
import select
import struct
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

__all__ = [
    "mavlink2",
    "Transport",
    "MemoryTransport",
    "memory_pipe",
    "MavutilTransport",
    "open_transport",
    "TlogWriter",
    "MavEndpoint",
]

log = logging.getLogger(__name__)


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...

    def recv(self) -> bytes:
        """Return the bytes available now (b"" if none); never blocks."""
        ...

    def wait(self, timeout: float) -> bool:
        """Block up to ``timeout`` wall seconds for input; True if some is ready."""
        ...

    def close(self) -> None: ...


class MemoryTransport:
    """One end of an in-memory, lossless byte pipe (in-process runs)."""

    def __init__(self) -> None:
        self._inbox: deque[bytes] = deque()
        self.peer: MemoryTransport | None = None
        self.closed = False

    def write(self, data: bytes) -> None:
        if self.peer is not None and not self.peer.closed:
            self.peer._inbox.append(bytes(data))

    def recv(self) -> bytes:
        if not self._inbox:
            return b""
        data = b"".join(self._inbox)
        self._inbox.clear()
        return data

    def wait(self, timeout: float) -> bool:
        return bool(self._inbox)

    def close(self) -> None:
        self.closed = True


def memory_pipe() -> tuple[MemoryTransport, MemoryTransport]:
    """Two connected ends: what one writes, the other receives."""
    a, b = MemoryTransport(), MemoryTransport()
    a.peer, b.peer = b, a
    return a, b


class MavutilTransport:
    """Any pymavlink connection string, used as a raw byte transport."""

    def __init__(self, connection: str, baud: int = 921600) -> None:
        self.connection = connection
        try:
            self._conn = mavutil.mavlink_connection(connection, baud=baud, autoreconnect=True)
        except Exception as exc:  # pymavlink raises bare exceptions for bad strings
            raise ValueError(f"cannot open MAVLink connection `{connection}`: {exc}") from exc
        self._fd = getattr(self._conn, "fd", None)

    def write(self, data: bytes) -> None:
        try:
            self._conn.write(data)
        except OSError as exc:  # peer not up yet (ECONNREFUSED) and the like
            log.debug("%s: write failed: %s", self.connection, exc)

    def recv(self) -> bytes:
        try:
            data = self._conn.recv(65535)
        except OSError as exc:
            log.debug("%s: recv failed: %s", self.connection, exc)
            return b""
        if not data:
            return b""
        return data if isinstance(data, bytes | bytearray) else data.encode("latin-1")

    def wait(self, timeout: float) -> bool:
        if self._fd is None:
            return True
        r, _, _ = select.select([self._fd], [], [], max(timeout, 0.0))
        return bool(r)

    def close(self) -> None:
        self._conn.close()


def open_transport(connection: str) -> Transport:
    """Open the transport named by a pymavlink connection string."""
    return MavutilTransport(connection)


class TlogWriter:
    """Telemetry log as pymavlink's ``mavlogdump`` reads it: 8-byte big-endian µs + frame."""

    def __init__(self, path: str | Path, epoch_us: int = 0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.epoch_us = epoch_us

    def write(self, t: float, frame: bytes) -> None:
        self._f.write(struct.pack(">Q", self.epoch_us + int(round(t * 1e6))) + frame)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class MavEndpoint:
    """Encode/decode MAVLink 2 over a :class:`Transport`.

    Malformed input (bad CRC, garbage, truncated frames) is counted in
    :attr:`rx_errors` and dropped, never raised. ``time_source`` stamps tlog records.
    """

    def __init__(
        self,
        transport: Transport,
        system_id: int,
        component_id: int,
        tlog: TlogWriter | None = None,
        time_source: Callable[[], float] | None = None,
        name: str = "mavlink",
    ) -> None:
        self.transport = transport
        self.tlog = tlog
        self.name = name
        self._time = time_source or (lambda: 0.0)
        self.mav = mavlink2.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.rx_count = 0
        self.rx_errors = 0
        self.tx_count = 0

    # pymavlink's MAVLink object writes encoded frames to its ``file``: this endpoint.
    def write(self, buf: bytes) -> None:
        self.transport.write(buf)
        self.tx_count += 1
        if self.tlog is not None:
            self.tlog.write(self._time(), bytes(buf))

    def send(self, msg: Any) -> None:
        self.mav.send(msg)

    def send_batch(self, msgs: list[Any]) -> None:
        """Send several messages as one write (one UDP datagram): fewer wake-ups per step."""
        frames = []
        for m in msgs:
            frames.append(bytes(m.pack(self.mav)))
            self.mav.seq = (self.mav.seq + 1) % 256
        if not frames:
            return
        self.transport.write(b"".join(frames))
        self.tx_count += len(frames)
        if self.tlog is not None:
            t = self._time()
            for f in frames:
                self.tlog.write(t, f)

    def poll(self) -> list[Any]:
        """Decode everything that has arrived; return the valid messages."""
        data = self.transport.recv()
        out: list[Any] = []
        while data:
            try:
                msgs = self.mav.parse_buffer(data)
            except Exception as exc:  # pymavlink raises MAVError and friends on odd input
                self.rx_errors += 1
                log.warning("%s: dropped malformed MAVLink input: %s", self.name, exc)
                msgs = None
            for m in msgs or ():
                if m.get_type() == "BAD_DATA":
                    self.rx_errors += 1
                    log.debug("%s: bad MAVLink data: %s", self.name, m.reason)
                    continue
                self.rx_count += 1
                if self.tlog is not None:
                    self.tlog.write(self._time(), bytes(m.get_msgbuf()))
                out.append(m)
            data = self.transport.recv()
        return out

    def close(self) -> None:
        self.transport.close()
        if self.tlog is not None:
            self.tlog.close()
