"""What the companion must know of each autopilot it flies with.

One :class:`AutopilotProfile` per autopilot family: ArduPlane 4.5 and later, PX4 fixed-wing
1.15 and later, and a minimal ArduCopter one for the hovering relays and anchors. A profile
holds the mode numbers and names, how the offboard mode is entered (which command, with
which parameters, after how long a setpoint warm-up), the telemetry the companion asks
for, and the command sequences of the operator's takeoff, return and landing.

The facts and the source files and documentation pages they come from are in
``docs/autopilots.md``; the link (:mod:`companion.link`) is the only user.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from companion.mavio import mavlink2 as M

__all__ = [
    "AUTOPILOT_SETTINGS",
    "StreamRequest",
    "CommandSpec",
    "AutopilotProfile",
    "ARDUPLANE",
    "ARDUCOPTER",
    "PX4_FW",
    "px4_custom_mode",
    "profile_for",
    "select_profile",
]

#: Values of the vehicle config's ``link.autopilot``.
AUTOPILOT_SETTINGS = ("auto", "ardupilot", "px4")

ExtNavKind = Literal["ardupilot_odometry", "px4_vision"]

_MULTIROTOR_TYPES = frozenset({
    M.MAV_TYPE_QUADROTOR, M.MAV_TYPE_COAXIAL, M.MAV_TYPE_HELICOPTER, M.MAV_TYPE_HEXAROTOR,
    M.MAV_TYPE_OCTOROTOR, M.MAV_TYPE_TRICOPTER, M.MAV_TYPE_DODECAROTOR,
    M.MAV_TYPE_DECAROTOR})


@dataclass(frozen=True)
class StreamRequest:
    """A message the companion asks to receive at ``hz`` (SET_MESSAGE_INTERVAL).

    ``fallback``: what to ask for instead when the autopilot refuses this one (many
    ArduPlane builds have no HIGHRES_IMU: RAW_IMU and SCALED_IMU then)."""

    name: str
    hz: float
    fallback: tuple[StreamRequest, ...] = ()

    @property
    def msg_id(self) -> int:
        return int(getattr(M, f"MAVLINK_MSG_ID_{self.name}"))


@dataclass(frozen=True)
class CommandSpec:
    """One COMMAND_LONG of an operator sequence (up to 7 parameters)."""

    command: int
    params: tuple[float, ...] = ()

    def padded(self) -> tuple[float, ...]:
        return tuple(self.params) + (0.0,) * (7 - len(self.params))


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: main mode in byte 2, sub mode in byte 3
    (``px4_custom_mode.h``)."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class AutopilotProfile:
    """Mode encoding, offboard entry and telemetry of one autopilot family.

    ``ack_confirms_mode``: ArduPilot's ACCEPTED to DO_SET_MODE means the mode has changed
    (``set_mode`` ran and succeeded), so the companion may take control on the ACK; PX4
    ACCEPTs an unknown main mode and changes nothing, so only the HEARTBEAT counts there.
    ``warmup_s``: how long setpoints must already stream (>= 2 Hz) before the switch:
    PX4's offboard "proof of life" (> 1 s; 0.2 s more so a dropped or late setpoint does not
    get the switch refused); ArduPilot takes targets only once in GUIDED.
    """

    name: str
    label: str
    autopilot: int  #: HEARTBEAT.autopilot (MAV_AUTOPILOT_*)
    modes: Mapping[str, int]  #: mode name -> HEARTBEAT.custom_mode
    offboard_mode: str
    warmup_s: float
    ack_confirms_mode: bool
    streams: tuple[StreamRequest, ...]
    extnav: ExtNavKind
    #: ArduPilot's HEARTBEAT.system_status is ACTIVE only while flying (ArduPlane
    #: ``is_flying()``, ArduCopter not ``land_complete``): an in-air source when no
    #: EXTENDED_SYS_STATE arrives. PX4 sets ACTIVE whenever armed: no use.
    status_active_means_flying: bool
    takeoff_mode: str | None = None  #: takeoff by mode change (ArduPlane TAKEOFF)
    return_mode: str | None = None  #: return by mode change (ArduPlane RTL)
    #: whether the link asks again for a control-loop stream set down by another client
    #: (``companion.link.RATE_WINDOW_S``): the fixed-wing's attitude loop steps on every
    #: ATTITUDE; a relay's position hold does not need 25 Hz (and the SITL's in-process
    #: relays, stepped at 5 Hz, send no more)
    watch_stream_rates: bool = True
    _names: Mapping[int, str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_names", {v: k for k, v in self.modes.items()})

    # -- modes ------------------------------------------------------------------------
    def mode_name(self, custom_mode: int | None) -> str | None:
        """The mode's name (``"GUIDED"``, ``"AUTO.LOITER"``); unknown numbers as
        ``"MODE(<n>)"``; None for None."""
        if custom_mode is None:
            return None
        return self._names.get(int(custom_mode), f"MODE({int(custom_mode)})")

    def custom_mode(self, name: str) -> int:
        """HEARTBEAT.custom_mode of ``name``; KeyError naming the profile if unknown."""
        try:
            return self.modes[name]
        except KeyError:
            raise KeyError(f"{self.label} has no mode {name!r}") from None

    def is_offboard(self, custom_mode: int | None) -> bool:
        return custom_mode is not None and int(custom_mode) == self.modes[self.offboard_mode]

    def set_mode_params(self, name: str) -> tuple[float, ...]:
        """The 7 parameters of MAV_CMD_DO_SET_MODE for mode ``name``.

        ArduPilot: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the mode number.
        PX4: param2 = main mode, param3 = sub mode as small integers (the receiver casts
        them to uint8: the packed custom_mode word there would read as main mode 0, which
        PX4 ACCEPTs and ignores)."""
        cm = self.custom_mode(name)
        flag = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.autopilot == M.MAV_AUTOPILOT_PX4:
            main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
            return (flag, float(main), float(sub), 0.0, 0.0, 0.0, 0.0)
        return (flag, float(cm), 0.0, 0.0, 0.0, 0.0, 0.0)

    # -- operator sequences ---------------------------------------------------------------
    def set_mode_command(self, name: str) -> CommandSpec:
        return CommandSpec(M.MAV_CMD_DO_SET_MODE, self.set_mode_params(name))

    def takeoff_commands(self, altitude_m: float | None = None) -> list[CommandSpec]:
        """ArduPlane: TAKEOFF mode (MAV_CMD_NAV_TAKEOFF is a QuadPlane-only command there;
        TKOFF_ALT sets the height); PX4: MAV_CMD_NAV_TAKEOFF -> AUTO.TAKEOFF (param7 the
        altitude AMSL, NaN: MIS_TAKEOFF_ALT)."""
        if self.takeoff_mode is not None:
            return [self.set_mode_command(self.takeoff_mode)]
        alt = math.nan if altitude_m is None else float(altitude_m)
        # param1 is a minimum pitch, not a flag: NaN leaves it to the autopilot (as MAVSDK).
        return [CommandSpec(M.MAV_CMD_NAV_TAKEOFF,
                            (math.nan, 0.0, 0.0, math.nan, math.nan, math.nan, alt))]

    def return_commands(self) -> list[CommandSpec]:
        """ArduPlane: RTL mode by DO_SET_MODE (its NAV_RETURN_TO_LAUNCH ACCEPTs even when the
        mode change fails; DO_SET_MODE's ACK tells); PX4: NAV_RETURN_TO_LAUNCH."""
        if self.return_mode is not None:
            return [self.set_mode_command(self.return_mode)]
        return [CommandSpec(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]

    def land_commands(self) -> list[CommandSpec]:
        """ArduPlane has no MAV_CMD_NAV_LAND handler for fixed-wing: DO_LAND_START jumps to
        the mission's landing sequence (AUTO); PX4: NAV_LAND (AUTO.LAND, at the current
        position); ArduCopter: LAND mode."""
        if self.autopilot == M.MAV_AUTOPILOT_PX4:
            return [CommandSpec(M.MAV_CMD_NAV_LAND,
                                (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan))]
        if "LAND" in self.modes:
            return [self.set_mode_command("LAND")]
        return [CommandSpec(M.MAV_CMD_DO_LAND_START)]


# -- the telemetry the companion asks for --------------------------------------------------
_IMU_FALLBACK = (StreamRequest("RAW_IMU", 25.0), StreamRequest("SCALED_IMU", 25.0))

_FIXED_WING_STREAMS = (
    StreamRequest("ATTITUDE", 25.0),  # the control step
    StreamRequest("HIGHRES_IMU", 25.0, _IMU_FALLBACK),
    StreamRequest("VFR_HUD", 5.0),  # airspeed, the no-IMU velocity pseudo-measurement
    StreamRequest("SCALED_PRESSURE", 5.0),
    StreamRequest("EXTENDED_SYS_STATE", 2.0),  # landed state: in_air
    StreamRequest("GLOBAL_POSITION_INT", 2.0),  # display; a start in flight (flight.py)
    StreamRequest("SYS_STATUS", 1.0),  # sensor health
)

_COPTER_STREAMS = (
    StreamRequest("ATTITUDE", 25.0),
    StreamRequest("HIGHRES_IMU", 25.0, _IMU_FALLBACK),  # the hover companion's step
    StreamRequest("EXTENDED_SYS_STATE", 2.0),
    StreamRequest("SYS_STATUS", 1.0),
)

# ArduPlane/mode.h Mode::Number.
_PLANE_MODES = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5,
    "FBWB": 6, "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12,
    "TAKEOFF": 13, "AVOID_ADSB": 14, "GUIDED": 15, "INITIALISING": 16, "QSTABILIZE": 17,
    "QHOVER": 18, "QLOITER": 19, "QLAND": 20, "QRTL": 21, "QAUTOTUNE": 22, "QACRO": 23,
    "THERMAL": 24, "LOITER_ALT_QLAND": 25, "AUTOLAND": 26,
}

# ArduCopter/mode.h Mode::Number.
_COPTER_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
    "AUTOROTATE": 26, "AUTO_RTL": 27,
}

# src/modules/commander/px4_custom_mode.h.
_PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "ACRO": 5, "OFFBOARD": 6,
             "STABILIZED": 7, "RATTITUDE": 8, "TERMINATION": 10}
_PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                 "FOLLOW_TARGET": 8, "PRECLAND": 9, "VTOL_TAKEOFF": 10}
_PX4_MODES = {name: px4_custom_mode(main) for name, main in _PX4_MAIN.items()}
_PX4_MODES.update({f"AUTO.{name}": px4_custom_mode(4, sub)
                   for name, sub in _PX4_AUTO_SUB.items()})

ARDUPLANE = AutopilotProfile(
    name="ardupilot", label="ArduPlane", autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_PLANE_MODES, offboard_mode="GUIDED", warmup_s=0.0, ack_confirms_mode=True,
    streams=_FIXED_WING_STREAMS, extnav="ardupilot_odometry",
    status_active_means_flying=True, takeoff_mode="TAKEOFF", return_mode="RTL")

ARDUCOPTER = AutopilotProfile(
    name="arducopter", label="ArduCopter", autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_COPTER_MODES, offboard_mode="GUIDED", warmup_s=0.0, ack_confirms_mode=True,
    streams=_COPTER_STREAMS, extnav="ardupilot_odometry",
    status_active_means_flying=True, takeoff_mode=None, return_mode="RTL",
    watch_stream_rates=False)

PX4_FW = AutopilotProfile(
    name="px4", label="PX4 fixed-wing", autopilot=M.MAV_AUTOPILOT_PX4,
    modes=_PX4_MODES, offboard_mode="OFFBOARD", warmup_s=1.2, ack_confirms_mode=False,
    streams=_FIXED_WING_STREAMS, extnav="px4_vision",
    status_active_means_flying=False)


def profile_for(autopilot: int, vehicle_type: int) -> AutopilotProfile | None:
    """The profile of a HEARTBEAT's ``autopilot`` and ``type``; None if not supported."""
    if autopilot == M.MAV_AUTOPILOT_PX4:
        return PX4_FW
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUCOPTER if vehicle_type in _MULTIROTOR_TYPES else ARDUPLANE
    return None


def select_profile(setting: str, autopilot: int | None = None,
                   vehicle_type: int | None = None) -> AutopilotProfile | None:
    """The profile for the vehicle config's ``link.autopilot`` (``"auto"``: from the
    HEARTBEAT; ``"ardupilot"``: ArduPlane, ArduCopter for a multirotor's HEARTBEAT;
    ``"px4"``). None while ``"auto"`` has no HEARTBEAT yet. ValueError for another value."""
    if setting not in AUTOPILOT_SETTINGS:
        raise ValueError(f"autopilot {setting!r} is none of {', '.join(AUTOPILOT_SETTINGS)}")
    if setting == "px4":
        return PX4_FW
    if setting == "ardupilot":
        return ARDUCOPTER if vehicle_type in _MULTIROTOR_TYPES else ARDUPLANE
    if autopilot is None or vehicle_type is None:
        return None
    return profile_for(autopilot, vehicle_type)
