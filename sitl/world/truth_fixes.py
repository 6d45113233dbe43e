"""SITL-only test source of position fixes: truth plus Gaussian noise.

Stands in for relative localization until it runs (SPEC §6): it reads the simulator's
truth, which the flight code never sees directly. In-process runs hand the companion a
:class:`NoisyTruthFixes` object; a separate shim process sends the same fixes as
versioned datagrams to the companion's :class:`companion.fixes.UdpFixSource`.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.estimator import PositionFix
from companion.fixes import encode_fix

__all__ = ["NoisyTruthFixes", "TruthFixSender"]


class NoisyTruthFixes:
    """Fixes at ``rate_hz`` with isotropic noise of ``sigma_m`` around the truth.

    ``outage`` (t → bool) suppresses fixes while it returns True, to test dead reckoning.
    """

    def __init__(self, truth: Callable[[], Any], sigma_m: float = 2.0, rate_hz: float = 1.0,
                 rng: np.random.Generator | None = None,
                 outage: Callable[[float], bool] | None = None) -> None:
        if sigma_m <= 0 or rate_hz <= 0:
            raise ValueError("sigma_m and rate_hz must be positive")
        self.truth = truth
        self.sigma = sigma_m
        self.period = 1.0 / rate_hz
        self.rng = rng or np.random.default_rng(0)
        self.outage = outage
        self._next = 0.0

    def poll(self, t: float) -> PositionFix | None:
        if t + 1e-9 < self._next:
            return None
        self._next = t + self.period
        if self.outage is not None and self.outage(t):
            return None
        tr = self.truth()
        e = self.rng.normal(0.0, self.sigma, 2)
        s2 = self.sigma**2
        return PositionFix(t, float(tr.x + e[0]), float(tr.y + e[1]), ((s2, 0.0), (0.0, s2)))


class TruthFixSender:
    """Send :class:`NoisyTruthFixes` over UDP to ``host:port`` each step (shim process)."""

    def __init__(self, fixes: NoisyTruthFixes, host: str, port: int) -> None:
        self.fixes = fixes
        self.addr = (host, port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def __call__(self, t: float) -> None:
        fix = self.fixes.poll(t)
        if fix is not None:
            self._sock.sendto(encode_fix(fix), self.addr)

    def close(self) -> None:
        self._sock.close()
