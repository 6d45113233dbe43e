"""A fixed-wing's flight phases, from its autopilot's telemetry and the operator's orders.

Pure logic (no I/O, no clock): :class:`FlightPhases` is stepped by the companion process
(:mod:`companion.process`) with a :class:`Telemetry` snapshot of its
:class:`~companion.link.AutopilotLink` (armed, in the air, the mode's name, the link's
control state) after each pass, and told of each order the process carries out. It says

* which :class:`Phase` the vehicle is in: ``on_ground -> takeoff -> airborne -> engaged ->
  return -> landing -> landed`` (an engaged vehicle the pilot takes back is ``airborne``
  again, in the pilot's hands);
* what its ``State`` reports (:meth:`FlightPhases.wire_mode`: a ``wire.Mode``; FAILSAFE
  while the autopilot link is lost);
* whether an order may be carried out now (:meth:`FlightPhases.allows`): ARM only on the
  ground; ENGAGE only in free flight (not on the ground, in the takeoff's climb or the
  landing: the companion never takes a vehicle from its pilot at launch). Nothing here
  ever arms in flight, and there is no order to disarm: the companion never disarms (the
  autopilot disarms itself after landing).

The phase follows what the autopilot says, not what was asked: a return refused by the
autopilot leaves the phase ``airborne``. Orders only fill what telemetry cannot tell yet:
a takeoff asked for before the autopilot reports itself in the air, and ArduPlane's landing,
flown in AUTO (a landing sequence), which its mode alone does not tell from a mission.

Mode names are those of :mod:`companion.autopilots` (ArduPlane's ``RTL``, PX4's
``AUTO.RTL``...); :func:`reason_code` turns the link's typed release cause
(:class:`~companion.link.ReleaseCause`) into the ``wire.ReleaseReason`` a ``Command
RELEASED`` carries.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion import wire
from companion.link import Release, ReleaseCause

if TYPE_CHECKING:
    from companion.link import AutopilotLink

__all__ = ["Phase", "Order", "ORDER_OF_CODE", "Telemetry", "FlightPhases", "reason_code",
           "RETURN_MODES",
           "LANDING_MODES", "TAKEOFF_MODES", "AUTO_MODES"]

#: Modes in which the autopilot flies home on its own (ArduPlane RTL/QRTL, PX4 AUTO.RTL).
RETURN_MODES = frozenset({"RTL", "QRTL", "AUTO.RTL"})
#: Modes in which it lands (PX4 AUTO.LAND/PRECLAND; ArduPlane AUTOLAND and the Q-modes).
LANDING_MODES = frozenset({"LAND", "AUTO.LAND", "AUTO.PRECLAND", "AUTOLAND", "QLAND",
                           "LOITER_ALT_QLAND"})
#: Modes of the autopilot's own takeoff (ArduPlane TAKEOFF, PX4 AUTO.TAKEOFF).
TAKEOFF_MODES = frozenset({"TAKEOFF", "AUTO.TAKEOFF", "AUTO.VTOL_TAKEOFF"})
#: Mission modes: ArduPlane lands in AUTO (DO_LAND_START), so after a LAND order AUTO is
#: the landing.
AUTO_MODES = frozenset({"AUTO", "AUTO.MISSION"})

#: ``EXTENDED_SYS_STATE.landed_state`` values (MAVLink MAV_LANDED_STATE).
LANDED_STATE_LANDING = 4


class Phase(enum.StrEnum):
    """Where a fixed-wing is in its flight (a string in the log and in comparisons)."""

    ON_GROUND = "on_ground"  #: on the runway (disarmed, or armed before its takeoff)
    TAKEOFF = "takeoff"  #: the autopilot's takeoff: launch and climb
    AIRBORNE = "airborne"  #: in the air, flown by the autopilot (its loiter) or the pilot
    ENGAGED = "engaged"  #: the companion has control: flying the plan
    RETURN = "return"  #: the autopilot's return to launch
    LANDING = "landing"  #: the autopilot's landing
    LANDED = "landed"  #: back on the ground after a flight


class Order(enum.StrEnum):
    """What an operator (or ``--engage``) may ask of the vehicle's autopilot."""

    ARM = "arm"
    TAKEOFF = "takeoff"
    ENGAGE = "engage"
    RETURN = "return"
    LAND = "land"


#: The ``wire.CommandCode`` of each order, for the mesh.
ORDER_OF_CODE: dict[int, Order] = {
    wire.CommandCode.ARM: Order.ARM,
    wire.CommandCode.TAKEOFF: Order.TAKEOFF,
    wire.CommandCode.ENGAGE: Order.ENGAGE,
    wire.CommandCode.RETURN: Order.RETURN,
    wire.CommandCode.LAND: Order.LAND,
}


@dataclass(frozen=True)
class Telemetry:
    """What the link knows of the autopilot now (:meth:`from_link` reads one).

    ``in_air`` None: not known yet (no EXTENDED_SYS_STATE heard). ``control`` is the link's
    control state's name (``IDLE``, ``ENGAGING``, ``ENGAGED``, ``RELEASED``).
    """

    armed: bool = False
    in_air: bool | None = None
    mode_name: str | None = None
    control: str = "IDLE"
    connected: bool = True
    #: heard before, silent for the link's ``loss_timeout_s`` since (``AutopilotLink.lost``)
    lost: bool = False
    #: MAVLink landed_state (EXTENDED_SYS_STATE), None if not heard
    landed_state: int | None = None
    #: altitude above home [m] (GLOBAL_POSITION_INT.relative_alt), None if not heard
    altitude_m: float | None = None

    @classmethod
    def from_link(cls, link: AutopilotLink) -> Telemetry:
        """The snapshot of an :class:`~companion.link.AutopilotLink`. The altitude is the
        height above home only (``relative_alt``), not the link's ``altitude`` fallback:
        VFR_HUD's is AMSL on ArduPilot, which would end a takeoff at once on a high field."""
        in_air = link.in_air
        alt = link.relative_alt
        return cls(armed=bool(link.armed),
                   in_air=None if in_air is None else bool(in_air),
                   mode_name=link.mode_name,
                   control=link.control.name,
                   connected=bool(link.connected),
                   lost=bool(link.lost),
                   landed_state=link.landed_state,
                   altitude_m=None if alt is None else float(alt))


class FlightPhases:
    """The flight phase of one fixed-wing (see the module docstring).

    Parameters
    ----------
    takeoff_altitude_m : float or None
        Altitude above home at which a takeoff is done (ArduPlane's TKOFF_ALT): ArduPlane's
        TAKEOFF mode loiters on in TAKEOFF once there. None: ``takeoff`` while the mode is a
        takeoff mode.
    """

    def __init__(self, takeoff_altitude_m: float | None = None) -> None:
        self.takeoff_altitude_m = takeoff_altitude_m
        self.phase = Phase.ON_GROUND
        #: the phases passed through, in order (for the log and tests)
        self.history: list[Phase] = [Phase.ON_GROUND]
        self._flown = False  # airborne since the last takeoff or arming on the ground
        self._takeoff_asked = False
        self._land_asked = False
        self._released = False  # let go since the last engagement
        # the takeoff's climb reached its altitude: ArduPlane's TAKEOFF mode then loiters
        # on, and dipping below the mark in that loiter is not a second takeoff
        self._climb_done = False

    # -- orders ---------------------------------------------------------------------------
    def allows(self, order: Order, tel: Telemetry) -> tuple[bool, str]:
        """Whether ``order`` may be carried out now, and if not, why. ARM: only known to be
        on the ground (``in_air`` False) and not armed yet. ENGAGE: not on the ground, in
        the takeoff's climb, landing or landed; with nothing heard of the autopilot yet
        (``in_air`` None) the link decides on its first word (it refuses on the ground).
        RETURN and LAND are explicit operator orders: allowed in flight. The autopilot has
        the last word on all of them."""
        if order is Order.ARM:
            if tel.in_air is not False:
                return False, ("in flight: never armed in the air" if tel.in_air
                               else "not known to be on the ground")
            if tel.armed:
                return False, "already armed"
            return True, ""
        if order is Order.ENGAGE and tel.in_air is not None:
            if not tel.in_air or self.phase in (Phase.ON_GROUND, Phase.LANDED):
                return False, "not airborne: on the ground"
            if self.phase is Phase.TAKEOFF:
                return False, "not airborne yet: the takeoff's climb is not done"
            if self.phase is Phase.LANDING:
                return False, "landing"
        if order is Order.TAKEOFF and tel.in_air:
            return False, "already in the air"
        if order in (Order.RETURN, Order.LAND) and tel.in_air is False:
            return False, "on the ground"
        return True, ""

    def ordered(self, order: Order) -> None:
        """An order carried out (sent to the link)."""
        if order in (Order.ARM, Order.TAKEOFF):
            self._flown = False
            self._land_asked = False
            self._climb_done = False
        if order is Order.TAKEOFF:
            self._takeoff_asked = True
        elif order is Order.LAND:
            self._land_asked = True
        elif order is Order.ENGAGE:
            self._released = False
            self._land_asked = False

    def released(self) -> None:
        """The link let go (its ``on_release``)."""
        self._released = True

    # -- telemetry ------------------------------------------------------------------------
    def update(self, tel: Telemetry) -> Phase | None:
        """Step on the latest telemetry; the new phase if it changed, else None."""
        new = self._phase_of(tel)
        if new is self.phase:
            return None
        self.phase = new
        self.history.append(new)
        return new

    def _phase_of(self, tel: Telemetry) -> Phase:
        mode = (tel.mode_name or "").upper()
        if tel.in_air is None:
            return self.phase  # no evidence yet either way
        if not tel.in_air:
            if self._flown:
                return Phase.LANDED
            if self._takeoff_asked and tel.armed:
                return Phase.TAKEOFF  # launched, not yet reported in the air
            if not tel.armed:
                self._takeoff_asked = False
            return Phase.ON_GROUND
        self._flown = True
        self._takeoff_asked = False
        if (tel.landed_state == LANDED_STATE_LANDING or mode in LANDING_MODES
                or (self._land_asked and mode in AUTO_MODES)):
            return Phase.LANDING
        if mode in RETURN_MODES:
            return Phase.RETURN
        if tel.control == "ENGAGED":
            return Phase.ENGAGED
        if mode in TAKEOFF_MODES and not self._climb_done:
            if not self._climbed(tel):
                return Phase.TAKEOFF
            self._climb_done = True
        return Phase.AIRBORNE

    def _climbed(self, tel: Telemetry) -> bool:
        return (self.takeoff_altitude_m is not None and tel.altitude_m is not None
                and tel.altitude_m >= self.takeoff_altitude_m - 2.0)

    def wire_mode(self, plan_mode: wire.Mode, tel: Telemetry | None = None) -> wire.Mode:
        """The mode the vehicle's ``State`` reports: FAILSAFE while the autopilot link is
        lost (whatever the phase was: the companion neither knows nor flies it then); else
        the plan's (``plan_mode``: SEARCH, TRANSIT, LOITER) while engaged, else its phase's;
        an airborne vehicle the companion has let go says RELEASED."""
        if tel is not None and tel.lost:
            return wire.Mode.FAILSAFE
        p = self.phase
        if p is Phase.ENGAGED:
            return plan_mode
        if p is Phase.AIRBORNE:
            released = self._released or (tel is not None and tel.control == "RELEASED")
            return wire.Mode.RELEASED if released else wire.Mode.LOITER
        return {Phase.ON_GROUND: wire.Mode.IDLE, Phase.TAKEOFF: wire.Mode.TAKEOFF,
                Phase.RETURN: wire.Mode.RETURN, Phase.LANDING: wire.Mode.LANDING,
                Phase.LANDED: wire.Mode.LANDED}[p]


#: The wire's reason for each of the link's release causes.
_WIRE_REASON: dict[ReleaseCause, wire.ReleaseReason] = {
    ReleaseCause.MODE_CHANGE: wire.ReleaseReason.MODE_CHANGE,
    ReleaseCause.DISARMED: wire.ReleaseReason.DISARMED,
    ReleaseCause.NOT_AIRBORNE: wire.ReleaseReason.NOT_AIRBORNE,
    ReleaseCause.REFUSED: wire.ReleaseReason.REFUSED,
    ReleaseCause.NO_ANSWER: wire.ReleaseReason.NO_ANSWER,
    ReleaseCause.NOT_READY: wire.ReleaseReason.NOT_READY,
    ReleaseCause.OPERATOR: wire.ReleaseReason.OPERATOR,
    ReleaseCause.LINK_LOST: wire.ReleaseReason.LINK_LOST,
}


def reason_code(release: Release | ReleaseCause) -> wire.ReleaseReason:
    """The ``wire.ReleaseReason`` of the link's release (its typed cause; the text is for
    people and is not read)."""
    cause = release.cause if isinstance(release, Release) else release
    return _WIRE_REASON.get(cause, wire.ReleaseReason.UNKNOWN)
