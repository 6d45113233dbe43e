"""Lockstep across vehicles: the world process is the fleet's master clock.

Protocol (UDP datagrams, versioned MessagePack arrays, validated on receipt):

* shim -> world, :class:`Report`: "I have run every step before ``t``; my truth now is
  ...". A shim sends one when it reaches the end of its grant, and again every
  ``resend_s`` wall seconds while it waits (lost datagrams, a world that starts late).
* world -> shim, :class:`Grant`: "run every step that starts before ``until``".

The world grants in ticks of ``tick_s`` (0.2 s: five 25 Hz fixed-wing steps, one 5 Hz
hover step). It sends the next grant once every shim it waits for has reported the
current one, after it has moved the vessels, sent the ranges and routed the radio; in
real-time mode it also waits for the wall clock (× speedup). Within a grant, each shim
still runs in lockstep with its own companion (:func:`sitl.autopilot.runner.run_shim`).

:class:`LockstepMaster` is the world's pure bookkeeping; :class:`WorldLink` the shim's
UDP client (used from the shim's per-step hook).
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from typing import Annotated

import msgspec

from albatross.clock import Clock, WallClock

__all__ = ["LINK_VERSION", "Report", "Grant", "encode", "decode", "LockstepMaster",
           "WorldLink"]

log = logging.getLogger(__name__)

LINK_VERSION = 1
_F = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
_Name = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]


class Report(msgspec.Struct, array_like=True, frozen=True, tag=1):
    version: int
    name: _Name
    t: Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]
    x: _F
    y: _F
    z: _F
    vx: _F = 0.0
    vy: _F = 0.0
    vz: _F = 0.0
    roll: _F = 0.0
    pitch: _F = 0.0
    yaw: _F = 0.0


class Grant(msgspec.Struct, array_like=True, frozen=True, tag=2):
    version: int
    until: Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]


_ENC = msgspec.msgpack.Encoder()
_DEC = msgspec.msgpack.Decoder(Report | Grant)


def encode(msg: Report | Grant) -> bytes:
    return _ENC.encode(msg)


def decode(data: bytes) -> Report | Grant | None:
    """The message in ``data``, or None (one log line) if it is malformed."""
    try:
        msg = _DEC.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        log.warning("dropped lockstep datagram: %s", exc)
        return None
    if msg.version != LINK_VERSION:
        log.warning("dropped lockstep datagram: version %d != %d", msg.version, LINK_VERSION)
        return None
    return msg


class LockstepMaster:
    """Which shims have reached the current grant; the world's side, pure.

    ``expected`` names every shim of the fleet. A shim not heard from for
    ``stall_s`` (the caller's clock; one that never reported: ``startup_s`` from the
    first report of any shim) is no longer waited for, so one crashed or never started vehicle
    does not freeze the world; it is waited for again as soon as it reports.
    """

    def __init__(self, expected: set[str] | frozenset[str], tick_s: float = 0.2,
                 stall_s: float = 10.0, startup_s: float = 120.0) -> None:
        if tick_s <= 0:
            raise ValueError("tick_s must be positive")
        self.expected = set(expected)
        self.tick_s = tick_s
        self.stall_s = stall_s
        self.startup_s = startup_s
        self.until = 0.0  # the current grant
        self.reports: dict[str, Report] = {}
        self.addresses: dict[str, tuple[str, int]] = {}
        self.last_heard: dict[str, float] = {}
        self.stalled: set[str] = set()
        self.first_heard: float | None = None  #: when the first shim reported

    def on_report(self, msg: Report, addr: tuple[str, int], now: float) -> None:
        if msg.name not in self.expected:
            log.warning("lockstep report from unknown vehicle %r ignored", msg.name)
            return
        if self.first_heard is None:
            self.first_heard = now
        self.reports[msg.name] = msg
        self.addresses[msg.name] = addr
        self.last_heard[msg.name] = now
        if msg.name in self.stalled:
            self.stalled.discard(msg.name)
            log.warning("%s reports again; waited for once more", msg.name)

    def waiting_for(self, now: float) -> list[str]:
        """Shims that have not yet reached the current grant (stalled ones left out)."""
        out = []
        for name in sorted(self.expected):
            r = self.reports.get(name)
            if r is not None and r.t >= self.until - 1e-6:
                continue
            # A shim never heard is waited for stall_s from the first report of any.
            heard = self.last_heard.get(name)
            limit = self.stall_s
            if heard is None:
                heard, limit = self.first_heard, self.startup_s
            if heard is not None and now - heard > limit:
                if name not in self.stalled:
                    self.stalled.add(name)
                    log.warning("%s silent for %.0f s: no longer waited for", name,
                                now - heard)
                continue
            out.append(name)
        return out

    def all_reported(self, now: float) -> bool:
        return not self.waiting_for(now)

    def next_grant(self) -> float:
        self.until = round(self.until + self.tick_s, 9)
        return self.until

    def behind(self) -> list[tuple[str, int]]:
        """Addresses of shims whose latest report is older than the current grant."""
        return [self.addresses[n] for n, r in self.reports.items()
                if r.t < self.until - 1e-6 and n in self.addresses]


class WorldLink:
    """A shim's connection to the world's lockstep master (UDP).

    Call :meth:`step_done` after every physics step; it returns at once while the
    current grant lasts, else reports and blocks until the next grant (or until
    ``should_stop()``).
    """

    def __init__(self, host: str, port: int, name: str, resend_s: float = 0.25,
                 clock: Clock | None = None) -> None:
        self.addr = (host, port)
        self.name = name
        self.resend_s = resend_s
        self.clock = clock or WallClock()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "", 0))
        self.until = 0.0
        self.waited_s = 0.0

    def _send(self, report: Report) -> None:
        try:
            self.sock.sendto(encode(report), self.addr)
        except OSError as exc:
            log.warning("lockstep report not sent: %s", exc)

    def step_done(self, t: float, report: Callable[[], Report],
                  should_stop: Callable[[], bool] | None = None) -> bool:
        """Block until a grant covers a step starting at ``t``; False if stopped."""
        if t < self.until - 1e-6:
            return True
        msg = report()
        t0 = self.clock.now()
        self._send(msg)
        last = t0
        while t >= self.until - 1e-6:
            if should_stop is not None and should_stop():
                return False
            self.sock.settimeout(0.05)
            try:
                data, _ = self.sock.recvfrom(4096)
            except TimeoutError:
                data = b""
            except OSError as exc:
                log.warning("lockstep receive failed: %s", exc)
                data = b""
            if data:
                g = decode(data)
                if isinstance(g, Grant) and g.until > self.until:
                    self.until = g.until
                continue
            now = self.clock.now()
            if now - last >= self.resend_s:
                self._send(msg)
                last = now
        self.waited_s += self.clock.now() - t0
        return True

    def close(self) -> None:
        self.sock.close()
