"""Ground-station loss on a fixed-wing: how long the station may be silent, and what then.

Pure logic (no I/O, no clock of its own). The companion hears the ground station over the
mesh: its plans, orders, relay orders, detection acknowledgements and its heartbeat (a
``State`` from node 0, role BASE, which a station sends every second so that one with
nothing to say is still heard; the watch is armed by the first one, see :class:`GcsWatch`).
:class:`GcsWatch` is told of each message from the station (:meth:`GcsWatch.heard`) and
asked on each step (:meth:`GcsWatch.update`); after ``gcs_loss_s`` of silence it says the
station is lost, once, and the companion process carries out the configured
:class:`GcsLossAction`:

``finish`` (the default)
    fly the plan to its end, then loiter over the base instead of over the plan's last
    waypoint; with no plan being flown (none yet, or already flown), go and loiter over the
    base now;
``return``
    go and loiter over the base now, the plan abandoned;
``continue``
    nothing changes (the plan's end is loitered over as ever).

This is the companion's own failsafe and flies only while the companion has control; the
autopilot's own ground-station failsafe (ArduPlane FS_GCS_ENABL, PX4 NAV_DLL_ACT) watches its
own telemetry radio and is configured on the autopilot (``docs/safety.md``). The base loiter
keeps the vehicle on the relay mesh's localization, within reach of the station when it comes
back. When the station is heard again the loss is over (:meth:`GcsWatch.update` says so
once); the vehicle keeps what it is doing until the station sends a new plan or an order: it
never turns back into a plan on its own.
"""

from __future__ import annotations

import enum
import math

import msgspec

from albatross.config import ConfigError, check_range

__all__ = ["GcsLossAction", "FailsafeConfig", "GcsWatch", "GCS_LOSS_S"]

#: Default ground-station silence [s] before the companion acts: long enough for the
#: station's heartbeat and its resent orders to get through a mesh that drops many frames,
#: short enough that a vehicle does not fly on for long with no one watching.
GCS_LOSS_S = 60.0


class GcsLossAction(enum.StrEnum):
    """What a fixed-wing does once the ground station is lost (see the module docstring)."""

    FINISH = "finish"
    RETURN = "return"
    CONTINUE = "continue"


class FailsafeConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The vehicle config's ``[failsafe]`` table."""

    #: ground-station silence [s] after which ``gcs_loss_action`` is taken
    gcs_loss_s: float = GCS_LOSS_S
    #: ``finish``, ``return`` or ``continue``
    gcs_loss_action: str = GcsLossAction.FINISH.value

    def validate(self, source: str) -> None:
        """ConfigError naming ``source`` and the key for a value out of range."""
        check_range(source, "failsafe.gcs_loss_s", self.gcs_loss_s, 1.0, 3600.0)
        if self.gcs_loss_action not in GcsLossAction._value2member_map_:
            choices = ", ".join(repr(a.value) for a in GcsLossAction)
            raise ConfigError(f"{source}: `failsafe.gcs_loss_action` = "
                              f"{self.gcs_loss_action!r} is none of {choices}")

    @property
    def action(self) -> GcsLossAction:
        return GcsLossAction(self.gcs_loss_action)


class GcsWatch:
    """Whether the ground station is still heard (see the module docstring).

    The watch is armed by the station's first heartbeat: only a station that promises to
    speak every second can be judged by its silence (one that sends no heartbeat -- a
    station of an older version, a test's -- is never declared lost, and a companion that
    has not heard the station yet has nothing to lose). From then on the silence counts
    from the latest message of any kind.
    """

    def __init__(self, loss_s: float = GCS_LOSS_S) -> None:
        if not (math.isfinite(loss_s) and loss_s > 0):
            raise ValueError(f"gcs_loss_s {loss_s} must be a positive number of seconds")
        self.loss_s = loss_s
        self.last_heard: float | None = None
        self.armed = False  #: a heartbeat has been heard
        self.lost = False
        self.losses = 0  #: times the station was declared lost

    def heard(self, t: float, heartbeat: bool = False) -> None:
        """A message from the station arrived at time ``t`` (``heartbeat``: its State)."""
        self.armed = self.armed or heartbeat
        if self.last_heard is None or t > self.last_heard:
            self.last_heard = t

    def update(self, t: float) -> str | None:
        """``"lost"`` when the station has just been silent for ``loss_s``, ``"back"`` when
        it has just been heard again after that, else None."""
        if not self.armed or self.last_heard is None:
            return None
        silent = t - self.last_heard
        if not self.lost and silent >= self.loss_s:
            self.lost = True
            self.losses += 1
            return "lost"
        if self.lost and silent < self.loss_s:
            self.lost = False
            return "back"
        return None
