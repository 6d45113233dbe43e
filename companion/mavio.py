"""MAVLink 2 byte transports and a message endpoint over them.

Every link is one small transport with ``write / recv / wait / close`` (the shape of
crazyflie-lib's CRTP drivers), chosen by a connection string (:func:`open_transport`):

* ``serial:/dev/ttyAMA0:921600``, ``serial:/dev/ttyACM0`` (the baud from ``baud``, else
  921600) or a bare ``/dev/ttyUSB0[:BAUD]`` -- a UART or USB serial port opened with pyserial
  (:class:`SerialTransport`): raw 8N1, no flow control, non-blocking, locked against a
  second opener, and reopened when the device comes back after a USB autopilot's reboot;
* ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udp:HOST:PORT`` (= udpin, as pymavlink has
  it), ``tcp:HOST:PORT`` (client), ``tcpin:HOST:PORT`` (server) -- pymavlink's sockets
  (:class:`MavutilTransport`);
* an in-memory byte pipe for in-process runs -- :func:`memory_pipe`.

A malformed string, an unknown scheme, a bad port or baud, a missing device or a missing
pyserial is a :class:`ValueError` naming the string and what is wrong, before anything opens.

:class:`MavEndpoint` encodes and decodes real MAVLink 2 frames over a transport,
counts and drops malformed bytes, and records every frame to a ``.tlog``; given a
:class:`~companion.signing.Signing`, it signs what it sends and refuses what is not signed
with the key (:mod:`companion.signing`).
:func:`addressed_to` says whether a message is for a given system and component (MAVLink's
``target_system`` / ``target_component``, 0 for everyone).
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import select
import struct
import termios
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

if TYPE_CHECKING:
    from companion.signing import Signing

__all__ = [
    "mavlink2",
    "COMPANION_COMPONENT_ID",
    "AUTOPILOT_COMPONENT_ID",
    "DEFAULT_BAUD",
    "BAUD_RATES",
    "Transport",
    "MemoryTransport",
    "memory_pipe",
    "LinkSpec",
    "parse_connection",
    "SerialTransport",
    "MavutilTransport",
    "open_transport",
    "addressed_to",
    "TlogWriter",
    "MavEndpoint",
]

log = logging.getLogger(__name__)

#: MAV_COMP_ID_ONBOARD_COMPUTER: the companion's component id, under the autopilot's own
#: system id (docs/autopilots.md, "Links").
COMPANION_COMPONENT_ID = 191
#: MAV_COMP_ID_AUTOPILOT1: the flight controller itself.
AUTOPILOT_COMPONENT_ID = 1
#: What a companion port of either autopilot is set to (ArduPilot SERIALn_BAUD 921, PX4
#: SER_TEL2_BAUD 921600): the baud of a serial string that names none.
DEFAULT_BAUD = 921600
#: Bauds a serial string may name: those ArduPilot's SERIALn_BAUD offers (1200 ... 2000000)
#: and the usual UART ones above. Anything else is more likely a typo (92160) than a port
#: set that way, and a wrong baud shows only as silence and CRC errors.
BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 100000, 111100, 115200, 230400,
              256000, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000, 4000000)
_SOCKET_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")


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


# -- connection strings ------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection string: ``kind`` "serial" (``device``, ``baud``) or one of the
    socket schemes (``host``, ``port``)."""

    connection: str
    kind: str
    device: str | None = None
    baud: int | None = None
    host: str | None = None
    port: int | None = None

    @property
    def label(self) -> str:
        """The link as a person reads it: ``serial:/dev/ttyAMA0:921600``, ``udpin:…``."""
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _bad(connection: str, what: str) -> ValueError:
    return ValueError(f"MAVLink connection `{connection}`: {what}")


def _check_baud(connection: str, baud: int, where: str) -> int:
    if baud not in BAUD_RATES:
        raise _bad(connection, f"bad baud {baud}{where}: not one an autopilot port takes "
                   f"({', '.join(str(b) for b in BAUD_RATES)})")
    return baud


def parse_connection(connection: str, baud: int | None = None) -> LinkSpec:
    """Parse a connection string (the module docstring lists them); ValueError naming the
    string and the problem. ``baud`` is the ``--baud`` of the command line: a serial
    string's baud when it names none (else :data:`DEFAULT_BAUD`); one that contradicts the
    string's is an error, not a silent choice."""
    text = connection.strip()
    if baud is not None:
        _check_baud(connection, baud, " (--baud)")
    if not text:
        raise _bad(connection, "empty")
    scheme, sep, rest = text.partition(":")
    if text.startswith("/") or scheme == "serial":
        device = text if text.startswith("/") else rest
        if not device:
            raise _bad(connection, "no serial device (serial:/dev/ttyAMA0:921600)")
        in_string: int | None = None
        head, colon, tail = device.rpartition(":")
        # A device path may hold colons itself (/dev/serial/by-path/...-usb-0:1.2:1.0):
        # a trailing ":…" is a baud only when the whole is not an existing path.
        if colon and not os.path.exists(device):
            if tail.isdigit():
                device, in_string = head, _check_baud(connection, int(tail), "")
            elif os.path.exists(head):
                raise _bad(connection, f"bad baud `{tail}`: not a number")
        if not device.startswith("/"):
            raise _bad(connection, f"serial device `{device}` is not a path (/dev/...)")
        if in_string is not None and baud is not None and in_string != baud:
            raise _bad(connection, f"baud {in_string} in the string and --baud {baud} "
                       "disagree: give one")
        return LinkSpec(connection, "serial", device=device,
                        baud=in_string or baud or DEFAULT_BAUD)
    if not sep or scheme not in _SOCKET_SCHEMES:
        known = "serial:DEVICE[:BAUD], /dev/DEVICE[:BAUD], " + ", ".join(
            f"{s}:HOST:PORT" for s in _SOCKET_SCHEMES)
        what = f"unknown scheme `{scheme}`" if sep else "no scheme"
        raise _bad(connection, f"{what} (known: {known})")
    host, colon, port_text = rest.rpartition(":")
    if not colon or not host:
        raise _bad(connection, f"expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise _bad(connection, f"bad port `{port_text}`: not a number") from None
    if not 1 <= port <= 65535:
        raise _bad(connection, f"bad port {port}: not in 1..65535")
    if baud is not None:
        log.debug("%s: --baud %d ignored (not a serial link)", connection, baud)
    return LinkSpec(connection, scheme, host=host, port=port)


class SerialTransport:
    """A serial port (UART, USB CDC) as a MAVLink byte transport, through pyserial.

    Opened raw (no line discipline: 8N1, no echo, no CR/LF mapping), without flow control,
    non-blocking, and locked (pyserial's ``exclusive`` flock and the kernel's TIOCEXCL: a
    second opener, a forgotten MAVProxy, ModemManager probing, fails instead of stealing
    half the bytes; root may still open it). Writes that do not fit the driver's buffer wait in
    an outgoing queue of at most :attr:`MAX_PENDING` bytes; beyond that a whole write is
    dropped (counted in :attr:`tx_dropped`), never half of one. A device that goes away (a
    USB autopilot rebooting, a cable pulled) is logged once and reopened every
    :attr:`REOPEN_S` seconds: the process goes on, as the link's loss detection expects.
    """

    REOPEN_S = 1.0
    #: About 0.35 s of a 921600 baud line: older output is not worth sending any more.
    MAX_PENDING = 32768

    def __init__(self, device: str, baud: int = DEFAULT_BAUD, connection: str | None = None,
                 ) -> None:
        self.device, self.baud = device, baud
        self.connection = connection or f"serial:{device}:{baud}"
        try:
            import serial  # noqa: F401 - checked here, so the error names the string
        except ImportError:
            raise _bad(self.connection, "pyserial is not installed (pip install pyserial)"
                       ) from None
        if not os.path.exists(device):
            raise _bad(self.connection, f"no such device {device} (is the autopilot powered "
                       "and plugged in? ls /dev/serial/by-id/)")
        self._port: Any = None
        self._pending = bytearray()
        self.tx_dropped = 0
        self.reopens = 0
        self._next_try = 0.0
        self._closed = False
        try:
            self._port = self._open()
        except OSError as exc:  # serial.SerialException is an OSError
            raise _bad(self.connection, _open_error(exc)) from exc

    def _open(self) -> Any:
        import serial

        port = serial.Serial(self.device, self.baud, bytesize=serial.EIGHTBITS,
                             parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE,
                             timeout=0, write_timeout=0, xonxoff=False, rtscts=False,
                             dsrdtr=False, exclusive=True)
        # pyserial's `exclusive` is an advisory flock, which only programs that ask for it
        # respect (pymavlink and ModemManager do not): TIOCEXCL makes the kernel refuse any
        # further open of the tty (EBUSY) while this one holds it, root's excepted.
        try:
            fcntl.ioctl(port.fd, termios.TIOCEXCL)
        except OSError as exc:  # not a tty (a test's pipe): the flock still holds
            log.debug("%s: TIOCEXCL refused: %s", self.connection, exc)
        return port

    @property
    def is_open(self) -> bool:
        return self._port is not None

    @property
    def fd(self) -> int | None:
        return self._port.fd if self._port is not None else None

    def _lost(self, why: str) -> None:
        log.warning("%s: serial device lost (%s): reopening every %.0f s", self.connection,
                    why, self.REOPEN_S)
        try:
            self._port.close()
        except OSError:
            pass
        self._port = None
        self._pending.clear()
        self._next_try = time.monotonic() + self.REOPEN_S

    def _reopen(self) -> bool:
        if self._closed:
            return False
        now = time.monotonic()
        if now < self._next_try:
            return False
        self._next_try = now + self.REOPEN_S
        if not os.path.exists(self.device):
            return False
        try:
            self._port = self._open()
        except OSError as exc:
            log.debug("%s: reopen failed: %s", self.connection, exc)
            return False
        self.reopens += 1
        log.warning("%s: serial device back, reopened", self.connection)
        return True

    def _flush(self) -> None:
        while self._pending and self._port is not None:
            try:
                n = os.write(self._port.fd, self._pending)
            except BlockingIOError:
                return
            except OSError as exc:
                self._lost(exc.strerror or str(exc))
                return
            del self._pending[:n]

    def write(self, data: bytes) -> None:
        if self._port is None and not self._reopen():
            self.tx_dropped += 1
            return
        if len(self._pending) + len(data) > self.MAX_PENDING:
            self.tx_dropped += 1
            if self.tx_dropped == 1 or self.tx_dropped % 1000 == 0:
                log.warning("%s: output backed up (%d bytes queued): %d writes dropped",
                            self.connection, len(self._pending), self.tx_dropped)
            self._flush()
            return
        self._pending += data
        self._flush()

    def recv(self) -> bytes:
        if self._port is None and not self._reopen():
            return b""
        self._flush()
        if self._port is None:
            return b""
        fd = self._port.fd
        chunks = []
        while True:
            try:
                # With VMIN = 0 (pyserial's timeout 0) an empty tty reads as b"", like a
                # hang-up: only "ready, yet nothing" is one (pyserial's own test).
                if not select.select([fd], [], [], 0)[0]:
                    break
                data = os.read(fd, 65536)
            except BlockingIOError:
                break
            except (OSError, ValueError) as exc:
                # EIO: a pty whose other end closed, a USB device gone.
                self._lost(getattr(exc, "strerror", None) or str(exc))
                break
            if not data:
                self._lost("ready to read but no data: disconnected")
                break
            chunks.append(data)
            if len(data) < 65536:
                break
        return b"".join(chunks)

    def wait(self, timeout: float) -> bool:
        timeout = max(timeout, 0.0)
        if self._port is None and not self._reopen():
            # Nothing to wait on: pace the caller's loop as the timeout would.
            time.sleep(min(timeout, max(self._next_try - time.monotonic(), 0.0)))
            return False
        fd = self._port.fd
        try:
            r, w, _ = select.select([fd], [fd] if self._pending else [], [], timeout)
        except (OSError, ValueError) as exc:
            self._lost(str(exc))
            return False
        if w:
            self._flush()
        return bool(r)

    def close(self) -> None:
        self._closed = True
        if self._port is not None:
            self._flush()
            try:
                self._port.close()
            except OSError:
                pass
            self._port = None


def _open_error(exc: OSError) -> str:
    text = str(exc)
    code = exc.errno
    if code is None and exc.args and isinstance(exc.args[0], int):
        code = exc.args[0]
    if code == errno.EACCES:
        return f"{text} (add the user to the `dialout` group)"
    if "exclusively lock" in text or code in (errno.EBUSY, errno.EWOULDBLOCK):
        return f"{text} (in use by another program: a MAVProxy, ModemManager?)"
    return text


class MavutilTransport:
    """A pymavlink socket connection string (udpin/udpout/udp/tcp/tcpin), used as a raw
    byte transport."""

    def __init__(self, connection: str, baud: int = DEFAULT_BAUD) -> None:
        self.connection = connection
        try:
            self._conn = mavutil.mavlink_connection(connection, baud=baud, autoreconnect=True)
        except Exception as exc:  # pymavlink raises bare exceptions for bad strings
            raise _bad(connection, f"cannot open: {exc}") from exc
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


def open_transport(connection: str, baud: int | None = None) -> Transport:
    """Open the transport named by ``connection`` (see :func:`parse_connection`); ``baud``
    (``--baud``) for a serial string that names none. ValueError naming the string and
    the problem."""
    spec = parse_connection(connection, baud)
    if spec.kind == "serial":
        assert spec.device is not None and spec.baud is not None
        return SerialTransport(spec.device, spec.baud, connection=connection)
    return MavutilTransport(f"{spec.kind}:{spec.host}:{spec.port}")


def addressed_to(msg: Any, system: int, component: int) -> bool:
    """Whether ``msg`` is for ``system`` / ``component``: a message without target fields is
    for everyone, and so is a target of 0 (MAVLink broadcast); a target_component counts
    only with its target_system (a message for another system is not ours whatever its
    component)."""
    target_system = getattr(msg, "target_system", 0)
    if target_system not in (0, system):
        return False
    return getattr(msg, "target_component", 0) in (0, component)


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
    ``signing``: sign every frame sent and refuse unsigned, badly signed and replayed frames
    (counted in :attr:`rx_refused`, not in :attr:`rx_errors`: they are well formed), with
    ``link_id`` in the signatures; ``secure`` accepts unsigned frames on this link (an
    autopilot's USB port, ArduPilot's channel 0).
    """

    def __init__(
        self,
        transport: Transport,
        system_id: int,
        component_id: int,
        tlog: TlogWriter | None = None,
        time_source: Callable[[], float] | None = None,
        name: str = "mavlink",
        signing: Signing | None = None,
        link_id: int = 0,
        secure: bool = False,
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
        self.rx_bytes = 0  #: bytes received (frames and garbage alike)
        self.tx_bytes = 0  #: bytes sent: the link's load
        self.rx_refused = 0  #: frames refused by signing (unsigned, other key, replayed)
        #: messages decoded by :meth:`read_ahead`, not yet handed out by :meth:`poll`
        self.ahead: list[Any] = []
        self.signing = signing
        if signing is not None:
            signing.attach(self.mav, link_id, secure=secure, name=name)

    # pymavlink's MAVLink object writes encoded frames to its ``file``: this endpoint.
    def write(self, buf: bytes) -> None:
        self.transport.write(buf)
        self.tx_count += 1
        self.tx_bytes += len(buf)
        if self.tlog is not None:
            self.tlog.write(self._time(), bytes(buf))

    def forward(self, msg: Any) -> None:
        """Send a received message on as it came (its sender's ids, sequence and CRC): what
        an autopilot routing between its channels does."""
        self.write(bytes(msg.get_msgbuf()))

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
        data = b"".join(frames)
        self.transport.write(data)
        self.tx_count += len(frames)
        self.tx_bytes += len(data)
        if self.tlog is not None:
            t = self._time()
            for f in frames:
                self.tlog.write(t, f)

    def poll(self) -> list[Any]:
        """Decode everything that has arrived; return the valid messages (those
        :meth:`read_ahead` decoded first)."""
        if self.signing is not None:
            self.signing.tick()
        out, self.ahead = self.ahead, []
        out.extend(self._decode())
        return out

    def read_ahead(self) -> list[Any]:
        """Decode what has arrived since the last :meth:`poll` without handing it out: it
        stays in :attr:`ahead`, and the next poll returns it first, in order. The link looks
        here before it sends a target (a process stopped between reading its telemetry and
        answering it finds the autopilot's present in its socket)."""
        self.ahead.extend(self._decode())
        return self.ahead

    def _decode(self) -> list[Any]:
        data = self.transport.recv()
        out: list[Any] = []
        while data:
            self.rx_bytes += len(data)
            try:
                msgs = self.mav.parse_buffer(data)
            except Exception as exc:  # pymavlink raises MAVError and friends on odd input
                self.rx_errors += 1
                log.warning("%s: dropped malformed MAVLink input: %s", self.name, exc)
                msgs = None
            for m in msgs or ():
                if m.get_type() == "BAD_DATA":
                    if self.signing is not None and m.reason == _REFUSED:
                        self.rx_refused += 1  # logged, rate-limited, by the signing
                        continue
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
        if self.signing is not None:
            self.signing.close()  # the timestamp stored at exit


#: pymavlink's BAD_DATA reason for a frame its signature check refused
#: (companion.signing.REFUSED_REASON; not imported, to keep this module's imports light).
_REFUSED = "Invalid signature"

