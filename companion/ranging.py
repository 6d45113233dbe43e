"""RF ranging: the interface the companion reads ranges from, a hardware backend,
and the book of ranges an agent knows (its own and those heard over the mesh).

* :class:`RangeSource` -- anything with ``read(t) -> list[RangeMeasurement]``: the
  measurements that arrived since the last call, stamped with the caller's time.
  The SITL backend is :class:`sitl.radio.sim_ranging.SimRanging`; the hardware one is
  :class:`LineRangingSource`.
* :class:`LineRangingSource` parses the ASCII line protocol of a ranging radio
  from a byte transport (serial port or UDP), validating every line.
* :class:`RangeBook` keeps the latest range of every pair and builds the distance
  matrix the localization solves (:mod:`companion.localization`); it also turns
  an agent's own measurements into the :class:`~companion.wire.RangeSet` it shares.

Line protocol of the ranging radio
----------------------------------
One measurement per line, NMEA style, ASCII, ``\\n`` or ``\\r\\n`` terminated::

    $RNG,<device_ms>,<peer_id>,<range_m>[,<std_m>]*<CS>

``device_ms`` a non-negative integer (the radio's own clock, used only to reject
repeats), ``peer_id`` 0..65535, ``range_m`` a decimal in [0, max_range_m],
``std_m`` optional, positive; ``CS`` two hex digits, the XOR of every byte between
``$`` and ``*``. A line that breaks any rule is logged (one line) and dropped;
bytes that never end a line are discarded after 256 bytes.
"""

from __future__ import annotations

import logging
import math
import socket
from collections.abc import Iterable, Sequence
from typing import Protocol, runtime_checkable
from urllib.parse import parse_qs, urlparse

import msgspec
import numpy as np
from numpy.typing import NDArray

from companion import wire

__all__ = [
    "RangeMeasurement",
    "RangeSource",
    "ByteTransport",
    "LineRangingSource",
    "UdpTransport",
    "SerialTransport",
    "open_ranging",
    "nmea_checksum",
    "format_line",
    "RangeBook",
]

log = logging.getLogger(__name__)


class RangeMeasurement(msgspec.Struct, frozen=True):
    """One range between agents ``a`` and ``b`` measured at time ``t``.

    ``range_m`` is the slant distance between the two antennas; ``std_m`` its
    standard deviation (0: unknown, use the model default).
    """

    t: float
    a: int
    b: int
    range_m: float
    std_m: float = 0.0


@runtime_checkable
class RangeSource(Protocol):
    """Where a companion gets its own range measurements from."""

    def read(self, t: float) -> list[RangeMeasurement]:
        """Measurements that arrived since the last call (non-blocking)."""
        ...


@runtime_checkable
class ByteTransport(Protocol):
    """Non-blocking byte source: ``read()`` returns what is available (maybe b"")."""

    def read(self) -> bytes: ...

    def close(self) -> None: ...


def nmea_checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the text between ``$`` and ``*``)."""
    cs = 0
    for ch in body:
        cs ^= ch
    return cs


def format_line(device_ms: int, peer: int, range_m: float, std_m: float | None = None) -> bytes:
    """One protocol line (what a ranging radio sends), for tests and simulators."""
    body = f"RNG,{device_ms},{peer},{range_m:.3f}"
    if std_m is not None:
        body += f",{std_m:.3f}"
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode()


class LineRangingSource:
    """Hardware ranging backend: parses the line protocol from a byte transport.

    Parameters
    ----------
    transport : ByteTransport
        Serial port, UDP socket, or a fake byte stream in tests.
    local_id : int
        Agent id of the radio's own vehicle (``a`` of every measurement).
    max_range_m : float
        Ranges above this are rejected as invalid.
    max_line : int
        Longest accepted line in bytes.
    """

    def __init__(
        self,
        transport: ByteTransport,
        local_id: int,
        *,
        max_range_m: float = 5000.0,
        max_line: int = 256,
    ):
        self.transport = transport
        self.local_id = local_id
        self.max_range_m = max_range_m
        self.max_line = max_line
        self._buf = b""
        self._last_ms: dict[int, int] = {}
        self.n_ok = 0
        self.n_bad = 0

    def _reject(self, line: bytes, why: str) -> None:
        self.n_bad += 1
        log.warning("dropped ranging line %r: %s", line[:80], why)

    def parse_line(self, line: bytes, t: float) -> RangeMeasurement | None:
        """Validate one line (without its terminator); None (logged) if bad."""
        line = line.strip(b"\r\n ")
        if not line:
            return None
        if not line.startswith(b"$") or len(line) < 4 or line[-3:-2] != b"*":
            self._reject(line, "not a $...*CS line")
            return None
        body, cs_txt = line[1:-3], line[-2:]
        try:
            cs = int(cs_txt, 16)
        except ValueError:
            self._reject(line, "checksum is not hex")
            return None
        if cs != nmea_checksum(body):
            self._reject(line, f"checksum {cs:02X} != {nmea_checksum(body):02X}")
            return None
        try:
            fields = body.decode("ascii").split(",")
        except UnicodeDecodeError:
            self._reject(line, "not ASCII")
            return None
        if fields[0] != "RNG":
            self._reject(line, f"unknown sentence {fields[0]!r}")
            return None
        if len(fields) not in (4, 5):
            self._reject(line, f"{len(fields) - 1} fields, expected 3 or 4")
            return None
        try:
            dev_ms, peer = int(fields[1]), int(fields[2])
            rng_m = float(fields[3])
            std = float(fields[4]) if len(fields) == 5 else 0.0
        except ValueError as exc:
            self._reject(line, f"bad number: {exc}")
            return None
        if dev_ms < 0:
            self._reject(line, "negative device time")
            return None
        if not 0 <= peer <= 0xFFFF or peer == self.local_id:
            self._reject(line, f"bad peer id {peer}")
            return None
        if not (math.isfinite(rng_m) and 0.0 <= rng_m <= self.max_range_m):
            self._reject(line, f"range {rng_m} outside [0, {self.max_range_m}]")
            return None
        if not (math.isfinite(std) and 0.0 <= std <= self.max_range_m):
            self._reject(line, f"bad std {std}")
            return None
        last = self._last_ms.get(peer)
        if last is not None and dev_ms <= last:
            self._reject(line, f"device time {dev_ms} not after {last} (repeat)")
            return None
        self._last_ms[peer] = dev_ms
        self.n_ok += 1
        return RangeMeasurement(t, self.local_id, peer, rng_m, std)

    def feed(self, data: bytes, t: float) -> list[RangeMeasurement]:
        """Parse the complete lines in ``data`` (plus what was buffered)."""
        self._buf += data
        out: list[RangeMeasurement] = []
        *lines, self._buf = self._buf.split(b"\n")
        for line in lines:
            if len(line) > self.max_line:
                self._reject(line, "line too long")
                continue
            m = self.parse_line(line, t)
            if m is not None:
                out.append(m)
        if len(self._buf) > self.max_line:
            self._reject(self._buf, "no line end")
            self._buf = b""
        return out

    def read(self, t: float) -> list[RangeMeasurement]:
        out: list[RangeMeasurement] = []
        while True:
            try:
                data = self.transport.read()
            except OSError as exc:
                log.warning("ranging transport error: %s", exc)
                break
            if not data:
                break
            out.extend(self.feed(data, t))
        return out

    def close(self) -> None:
        self.transport.close()


class UdpTransport:
    """Datagrams from a ranging radio's UDP output, non-blocking."""

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def read(self) -> bytes:
        try:
            return self.sock.recv(65536)
        except BlockingIOError:
            return b""

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """A serial port (needs the ``pyserial`` package), non-blocking reads."""

    def __init__(self, device: str, baud: int = 115200):
        try:
            import serial  # type: ignore[import-not-found]
        except ImportError:
            raise RuntimeError("serial ranging needs the 'pyserial' package") from None
        self.port = serial.Serial(device, baud, timeout=0)

    def read(self) -> bytes:
        return self.port.read(self.port.in_waiting or 1)

    def close(self) -> None:
        self.port.close()


def open_ranging(url: str, local_id: int, **kw: float) -> LineRangingSource:
    """Open a hardware ranging radio: ``udp://HOST:PORT`` or ``serial:///dev/X?baud=N``."""
    u = urlparse(url)
    if u.scheme == "udp":
        if u.hostname is None or u.port is None:
            raise ValueError(f"ranging url {url!r} needs udp://HOST:PORT")
        return LineRangingSource(UdpTransport(u.hostname, u.port), local_id, **kw)  # type: ignore[arg-type]
    if u.scheme == "serial":
        baud = int(parse_qs(u.query).get("baud", ["115200"])[0])
        return LineRangingSource(SerialTransport(u.path, baud), local_id, **kw)  # type: ignore[arg-type]
    raise ValueError(f"unknown ranging url {url!r}: use udp://HOST:PORT or serial:///dev/..")


class RangeBook:
    """Latest range of every pair of agents, from own measurements and the mesh.

    Bounded whatever the mesh sends: a pair not updated for ``keep_s`` is forgotten, an
    agent keeps at most ``max_pairs_per_agent`` pairs and the book ``max_pairs`` (the
    oldest go first), a range dated more than ``keep_s`` ahead of the book's clock is
    refused, and :meth:`agents` -- the ids the localization solves for, whose cost grows
    with their square at least -- returns at most ``max_agents``: those of the freshest
    pairs nearest (in hops of fresh ranges) to the book's owner. A real fleet is far
    below every cap, so they change nothing for it; a forged ``RangeSet`` naming
    thousands of ids costs a receiver a bounded table and a bounded solve.

    The book's clock is the receiver's own: the time of its own measurements
    (:meth:`add`), of its :meth:`own_range_set` and of :meth:`matrix`, never a received
    message's stamp.

    Parameters
    ----------
    max_age_s : float
        Ranges older than this are left out of the matrix (pair treated missing).
    rel_std : float
        Range standard deviation as a fraction of the range, when none is given.
    min_std_m : float
        Floor of the range standard deviation.
    keep_s : float
        A pair (and an altitude) not updated for this long is forgotten.
    max_pairs_per_agent, max_pairs, max_agents : int
        The caps (see above). ``owner`` is the agent whose book this is (default: the
        sender of the first :meth:`own_range_set`).
    """

    def __init__(self, max_age_s: float = 3.0, rel_std: float = 0.01, min_std_m: float = 0.3,
                 *, keep_s: float = 120.0, max_pairs_per_agent: int = 64,
                 max_pairs: int = 4096, max_agents: int = 64, owner: int | None = None):
        self.max_age_s = max_age_s
        self.rel_std = rel_std
        self.min_std_m = min_std_m
        self.keep_s = max(keep_s, max_age_s)
        self.max_pairs_per_agent = max_pairs_per_agent
        self.max_pairs = max_pairs
        self.max_agents = max_agents
        self.owner = owner
        #: the receiver's latest time (see the class docstring); -inf before any
        self.now = -math.inf
        self._pruned_at = -math.inf
        #: ranges refused or pairs evicted by the bounds, by reason
        self.dropped: dict[str, int] = {}
        # The latest range of each pair (i < j), one slot per pair, in columns: ids, time,
        # range, std. matrix() works on whole columns; a removed pair's slot is filled
        # with the last one.
        self._slot: dict[tuple[int, int], int] = {}
        self._col_i: list[int] = []
        self._col_j: list[int] = []
        self._col_t: list[float] = []
        self._col_r: list[float] = []
        self._col_s: list[float] = []
        self._pairs_of: dict[int, list[tuple[int, int]]] = {}  # agent -> its pairs
        self.altitudes: dict[int, tuple[float, float]] = {}  # id -> (t, z)
        self._lut = np.full(0x10000, -1, dtype=np.int32)  # id -> row, in matrix() only

    def _count(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    def _tick(self, t: float) -> None:
        if t > self.now:
            self.now = t
        if self.now - self._pruned_at >= 1.0:
            self._prune()

    def _new_pair(self, key: tuple[int, int], t: float, r: float, std: float) -> None:
        for a in key:
            pairs = self._pairs_of.get(a)
            if pairs is not None and len(pairs) >= self.max_pairs_per_agent:
                self._count("pairs per agent")
                self._remove(min(pairs, key=lambda p: self._col_t[self._slot[p]]))
        if len(self._col_i) >= self.max_pairs:
            # Full: the oldest eighth goes at once (one sort, not one scan per new pair).
            order = sorted(range(len(self._col_t)), key=self._col_t.__getitem__)
            gone = [(self._col_i[k], self._col_j[k]) for k in order[: max(1, self.max_pairs // 8)]]
            self._count("pairs", len(gone))
            for p in gone:
                self._remove(p)
        self._slot[key] = len(self._col_i)
        self._col_i.append(key[0])
        self._col_j.append(key[1])
        self._col_t.append(t)
        self._col_r.append(r)
        self._col_s.append(std)
        for a in key:
            pairs = self._pairs_of.get(a)
            if pairs is None:
                pairs = self._pairs_of[a] = []
            pairs.append(key)

    def _remove(self, key: tuple[int, int]) -> None:
        """Forget one pair: the last slot moves into its place."""
        k = self._slot.pop(key)
        last = len(self._col_i) - 1
        cols = (self._col_i, self._col_j, self._col_t, self._col_r, self._col_s)
        if k != last:
            for c in cols:
                c[k] = c[last]
            self._slot[(self._col_i[k], self._col_j[k])] = k
        for c in cols:
            c.pop()
        for a in key:
            pairs = self._pairs_of[a]
            pairs.remove(key)
            if not pairs:
                del self._pairs_of[a]

    def _prune(self) -> None:
        """Forget the pairs and altitudes older than ``keep_s`` (by the book's clock)."""
        self._pruned_at = self.now
        old = self.now - self.keep_s
        ahead = self.now + self.keep_s  # (taken in before this book had a clock)
        gone = [(i, j) for i, j, tt in zip(self._col_i, self._col_j, self._col_t, strict=True)
                if tt < old or tt > ahead]
        for key in gone:
            self._remove(key)
        stale = [a for a, (tt, _) in self.altitudes.items()
                 if (tt < old or tt > ahead) and a not in self._pairs_of]
        for a in stale:
            del self.altitudes[a]

    def _too_new(self, t: float) -> bool:
        # A stamp far ahead of this receiver's clock would keep its range fresh forever.
        return self.now > -math.inf and t > self.now + self.keep_s

    def add(self, m: RangeMeasurement) -> None:
        """Keep ``m`` unless a newer range of the same pair is known (an own measurement:
        its time is this receiver's)."""
        if m.a == m.b:
            return
        self._tick(m.t)
        key = (m.a, m.b) if m.a < m.b else (m.b, m.a)
        slot = self._slot.get(key)
        if slot is None:
            self._new_pair(key, m.t, m.range_m, m.std_m)
        elif m.t >= self._col_t[slot]:
            self._col_t[slot] = m.t
            self._col_r[slot] = m.range_m
            self._col_s[slot] = m.std_m

    def agents(self) -> set[int]:
        """The agents to localize: every agent of a stored range, at most ``max_agents``
        of them (see the class docstring); the owner first, then by hops from it over
        ranges of the last ``max_age_s``, the freshest first."""
        agents = self._pairs_of
        if len(agents) <= self.max_agents:
            return set(agents)
        return self._nearest(self.max_agents)

    def _nearest(self, n: int) -> set[int]:
        fresh = self.now - self.max_age_s
        col_t, slot = self._col_t, self._slot

        def newest(a: int) -> float:
            return max(col_t[slot[p]] for p in self._pairs_of[a])

        if self.owner is not None and self.owner in self._pairs_of:
            frontier = [self.owner]
        else:  # no owner yet: the agents of the freshest ranges
            return set(sorted(self._pairs_of, key=newest, reverse=True)[:n])
        out = {self.owner}
        while frontier and len(out) < n:
            nxt: dict[int, float] = {}
            for a in frontier:
                for p in self._pairs_of.get(a, ()):
                    tt = col_t[slot[p]]
                    b = p[1] if p[0] == a else p[0]
                    if tt >= fresh and b not in out and tt > nxt.get(b, -math.inf):
                        nxt[b] = tt
            ranked = sorted(nxt, key=lambda b: (-nxt[b], b))[: n - len(out)]
            out.update(ranked)
            frontier = ranked
        return out

    def add_many(self, ms: Iterable[RangeMeasurement]) -> None:
        for m in ms:
            self.add(m)

    def set_altitude(self, agent: int, z: float, t: float) -> None:
        if self._too_new(t):
            return
        old = self.altitudes.get(agent)
        if old is None:
            if len(self.altitudes) >= self.max_pairs:
                self._count("altitudes")
                return
        elif t < old[0]:
            return
        self.altitudes[agent] = (t, z)

    def add_range_set(self, msg: wire.RangeSet) -> None:
        """Take in a RangeSet heard over the mesh (and the sender's altitude)."""
        t, a = msg.t, msg.sender
        if self._too_new(t):
            self._count("dated ahead")
            return
        self.set_altitude(a, msg.z, t)
        stds = msg.stds or [0.0] * len(msg.ranges)
        slot_of, col_t, col_r, col_s = self._slot, self._col_t, self._col_r, self._col_s
        own = self._pairs_of.get(a)
        # add() inlined (a RangeSet has no self-range, the wire layer checks it).
        for peer, r, std in zip(msg.peers, msg.ranges, stds, strict=True):
            key = (a, peer) if a < peer else (peer, a)
            slot = slot_of.get(key)
            if slot is None:
                # A sender claims at most max_pairs_per_agent pairs: the rest of a longer
                # list is refused, not swapped for its older ones (cheap, and no churn).
                if own is not None and len(own) >= self.max_pairs_per_agent:
                    self._count("pairs per sender")
                    continue
                self._new_pair(key, t, r, std)
                if own is None:
                    own = self._pairs_of.get(a)
            elif t >= col_t[slot]:
                col_t[slot] = t
                col_r[slot] = r
                col_s[slot] = std

    def own_range_set(
        self, sender: int, seq: int, t: float, z: float, since: float
    ) -> wire.RangeSet:
        """The RangeSet to share: ``sender``'s ranges measured at or after ``since``."""
        if self.owner is None:
            self.owner = sender
        self._tick(t)
        peers, ranges, stds = [], [], []
        for i, j in sorted(self._pairs_of.get(sender, ())):
            k = self._slot[(i, j)]
            if self._col_t[k] >= since:
                r, sd = self._col_r[k], self._col_s[k]
                peers.append(j if i == sender else i)
                ranges.append(r)
                stds.append(sd if sd > 0 else max(self.min_std_m, self.rel_std * r))  # _std
        return wire.RangeSet(sender=sender, seq=seq, t=t, z=z, peers=peers, ranges=ranges,
                             stds=stds)

    def _std(self, m: RangeMeasurement) -> float:
        return m.std_m if m.std_m > 0 else max(self.min_std_m, self.rel_std * m.range_m)

    def matrix(
        self, ids: Sequence[int], t: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Slant-range matrix ``D`` and std matrix ``S`` over ``ids`` (NaN: missing)."""
        self._tick(t)
        idx = {a: k for k, a in enumerate(ids)}
        n = len(ids)
        D = np.full((n, n), np.nan)
        S = np.full((n, n), np.nan)
        np.fill_diagonal(D, 0.0)
        if not self._col_i:
            return D, S
        # ids -> rows through a table over the whole id space (one numpy gather per
        # column, not a dict lookup per pair: the book may hold thousands of pairs).
        lut = self._lut
        rows = np.fromiter(idx.keys(), dtype=np.int64, count=len(idx))
        ok = (rows >= 0) & (rows <= 0xFFFF)
        lut[rows[ok]] = np.fromiter(idx.values(), dtype=np.int32, count=len(idx))[ok]
        a = lut[np.asarray(self._col_i, dtype=np.int64)]
        b = lut[np.asarray(self._col_j, dtype=np.int64)]
        lut[rows[ok]] = -1
        keep = (a >= 0) & (b >= 0) & (t - np.array(self._col_t) <= self.max_age_s)
        if keep.any():
            a, b = a[keep], b[keep]
            r = np.array(self._col_r)[keep]
            sd = np.array(self._col_s)[keep]
            std = np.where(sd > 0, sd, np.maximum(self.min_std_m, self.rel_std * r))  # _std()
            D[a, b] = r
            D[b, a] = r
            S[a, b] = std
            S[b, a] = std
        return D, S

    def altitude_vector(self, ids: Sequence[int], default: float = 0.0) -> NDArray[np.float64]:
        return np.array([self.altitudes.get(a, (0.0, default))[1] for a in ids], dtype=float)
