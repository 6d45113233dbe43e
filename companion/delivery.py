"""Acknowledged delivery of detections over the lossy mesh: nothing seen is lost.

A fixed-wing's camera often sees a vessel where no relay path reaches the base (out at a
zone's edge, between relay configurations, or just unlucky draws of the radio channel): on
informed search layout 99, 8 of the target's 15 detections never reached the ground
station, and it was not confirmed. So every detection is kept until the ground station
acknowledges it.

* :class:`DetectionOutbox` (vehicle side) keeps each detection sent, resends the ones not
  acknowledged within ``ack_timeout_s`` under a fresh sequence number (relays that heard the
  first copy drop repeats of a ``(sender, seq)``), waiting twice as long after each resend
  up to ``max_wait_s``, a few per call, oldest first.
* :class:`DetectionInbox` (ground-station side) tells a resent copy from a new detection by
  its content (sender, frame time, type, position: a resend changes only ``seq``), and once
  every ``ack_every_s`` acknowledges every copy received, new or not, with one
  ``wire.DetectionAck`` per sender (a lost acknowledgement only costs a resend, acknowledged
  again).

Pure logic: times come in as arguments, messages go out as return values.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec

from companion import wire

__all__ = ["DetectionOutbox", "DetectionInbox", "OutboxStats"]

log = logging.getLogger(__name__)


@dataclass
class OutboxStats:
    sent: int = 0  #: detections sent (first copies)
    resent: int = 0  #: copies sent again
    acked: int = 0  #: detections acknowledged
    #: acknowledged on a resent copy: the first copy, or its acknowledgement, was lost
    recovered: int = 0
    dropped: int = 0  #: given up on, the outbox being full


@dataclass
class _Entry:
    msg: wire.Detection  #: as first sent
    seqs: list[int]  #: of every copy sent
    next_t: float  #: when to resend if not acknowledged by then
    wait_s: float


@dataclass
class DetectionOutbox:
    """The detections of one vehicle not yet acknowledged by the ground station."""

    ack_timeout_s: float = 5.0
    max_wait_s: float = 20.0
    #: copies resent per :meth:`resend` call at most (a link coming back gets no burst)
    burst: int = 4
    #: detections kept at most; the oldest is given up (with a log line) beyond
    capacity: int = 1024
    #: sequence numbers remembered per detection, the latest copies' (an acknowledgement
    #: of an older copy, minutes late, is not recognised and costs one more resend)
    max_copies: int = 16
    stats: OutboxStats = field(default_factory=OutboxStats)

    def __post_init__(self) -> None:
        if self.ack_timeout_s <= 0 or self.max_wait_s < self.ack_timeout_s:
            raise ValueError("need 0 < ack_timeout_s <= max_wait_s")
        if self.burst < 1 or self.capacity < 1 or self.max_copies < 1:
            raise ValueError("burst, capacity and max_copies must be at least 1")
        self._entries: dict[int, _Entry] = {}  # by the first copy's seq, oldest first
        self._by_seq: dict[int, int] = {}  # seq of any copy -> first copy's seq
        self._next_due = float("inf")

    def __len__(self) -> int:
        return len(self._entries)

    def sent(self, msg: wire.Detection, t: float) -> None:
        """Keep ``msg``, just sent at time ``t``, until it is acknowledged."""
        if len(self._entries) >= self.capacity:
            first = next(iter(self._entries))
            self._forget(first)
            self.stats.dropped += 1
            log.warning("detection outbox full (%d): gave up detection seq %d",
                        self.capacity, first)
        self._entries[msg.seq] = _Entry(msg, [msg.seq], t + self.ack_timeout_s,
                                        self.ack_timeout_s)
        self._by_seq[msg.seq] = msg.seq
        self._next_due = min(self._next_due, t + self.ack_timeout_s)
        self.stats.sent += 1

    def ack(self, seqs: list[int]) -> int:
        """Forget the detections any copy of which is in ``seqs``; how many there were."""
        n = 0
        for s in seqs:
            first = self._by_seq.get(s)
            if first is None:
                continue  # a second acknowledgement, or not ours
            self._forget(first)
            n += 1
            self.stats.acked += 1
            if s != first:
                self.stats.recovered += 1
        return n

    def resend(self, t: float, next_seq: Callable[[], int]) -> list[wire.Detection]:
        """The copies to send again now (fresh sequence numbers from ``next_seq``)."""
        if t < self._next_due:
            return []
        out: list[wire.Detection] = []
        for e in self._entries.values():
            if len(out) == self.burst:
                break
            if e.next_t <= t:
                copy = msgspec.structs.replace(e.msg, seq=next_seq())
                e.seqs.append(copy.seq)
                self._by_seq[copy.seq] = e.msg.seq
                if len(e.seqs) > self.max_copies:
                    self._by_seq.pop(e.seqs.pop(0), None)
                e.wait_s = min(2.0 * e.wait_s, self.max_wait_s)
                e.next_t = t + e.wait_s
                out.append(copy)
        self.stats.resent += len(out)
        self._next_due = min((e.next_t for e in self._entries.values()), default=float("inf"))
        return out

    def _forget(self, first: int) -> None:
        for s in self._entries.pop(first).seqs:
            self._by_seq.pop(s, None)


class DetectionInbox:
    """The ground station's record of the detections received, and what to acknowledge."""

    def __init__(self, ack_every_s: float = 1.0, memory: int = 65536) -> None:
        if ack_every_s <= 0:
            raise ValueError("ack_every_s must be positive")
        if memory < 1:
            raise ValueError("memory must be at least 1")
        self.ack_every_s = ack_every_s
        #: detections remembered for telling a resent copy from a new one, the latest
        #: ``memory`` (a day of three cameras at 2 Hz is ~500 000; a copy of one forgotten
        #: would be used a second time)
        self.memory = memory
        self._seen: OrderedDict[tuple[int, float, int, float, float], None] = OrderedDict()
        self._pending: dict[int, list[int]] = {}  # sender -> seqs to acknowledge
        self._last_ack = -float("inf")
        self.received = 0  #: copies received
        self.duplicates = 0  #: copies of a detection received before

    def receive(self, msg: wire.Detection) -> bool:
        """Note a copy received; True if its detection is new (to be used), False for a
        copy of one received before."""
        self.received += 1
        self._pending.setdefault(msg.sender, []).append(msg.seq)
        key = (msg.sender, msg.t, msg.vessel, msg.x, msg.y)
        if key in self._seen:
            self.duplicates += 1
            return False
        self._seen[key] = None
        if len(self._seen) > self.memory:
            self._seen.popitem(last=False)
        return True

    def acks(self, t: float) -> list[tuple[int, list[int]]]:
        """``(sender, seqs)`` to acknowledge now (at most one round every
        ``ack_every_s``); each is one ``wire.DetectionAck``."""
        if not self._pending or t - self._last_ack < self.ack_every_s:
            return []
        self._last_ack = t
        out = [(sender, seqs[i:i + wire.DETECTION_ACK_MAX_SEQS])
               for sender, seqs in sorted(self._pending.items())
               for i in range(0, len(seqs), wire.DETECTION_ACK_MAX_SEQS)]
        self._pending.clear()
        return out
