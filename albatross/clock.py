"""The one clock abstraction shared by the companion, the SITL and the ground station.

Every component reads time through a :class:`Clock`; none calls the wall clock
directly. Three implementations cover the three ways of running:

* :class:`WallClock` -- real time, paced to the monotonic wall clock (hardware and
  ``--realtime`` SITL).
* :class:`SimClock` -- simulated time that only moves when its owner advances it
  (lockstep SITL and in-process runs). A companion in lockstep sets it from the
  autopilot's ``time_boot_ms`` stamps, so both sides agree on time bit for bit.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod

__all__ = ["Clock", "WallClock", "SimClock", "EpochClock"]


class Clock(ABC):
    """Seconds since the clock's epoch (start of the run)."""

    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t: float) -> None:
        """Block until ``now() >= t`` (a no-op for simulated time)."""

    @property
    def realtime(self) -> bool:
        return False


class WallClock(Clock):
    """Monotonic wall-clock time since construction."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)

    @property
    def realtime(self) -> bool:
        return True


class SimClock(Clock):
    """Simulated time, advanced explicitly; never goes backwards."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)

    def now(self) -> float:
        return self._t

    def set(self, t: float) -> None:
        if t < self._t:
            raise ValueError(f"SimClock cannot go backwards: {t} < {self._t}")
        self._t = float(t)

    def advance(self, dt: float) -> float:
        if dt < 0:
            raise ValueError(f"SimClock cannot advance by a negative step: {dt}")
        self._t += dt
        return self._t

    def sleep_until(self, t: float) -> None:
        # Simulated time does not pass by waiting; the owner advances it.
        return None


class EpochClock(WallClock):
    """Wall-clock seconds since a shared mission epoch (a Unix time).

    Agents in different processes or on different vehicles stamp mesh messages with
    it, so their times compare: the ground station (or the fleet launcher) announces
    the epoch; each vehicle's clock is disciplined (NTP/chrony) before flight.
    """

    def __init__(self, epoch_unix: float) -> None:
        self.epoch = float(epoch_unix)

    def now(self) -> float:
        return time.time() - self.epoch
