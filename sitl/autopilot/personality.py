"""What an autopilot looks like on MAVLink: ArduPlane (4.5+) and PX4 fixed-wing (1.15+).

A :class:`Personality` is data plus small pure functions: the mode numbers and how a
heartbeat encodes them, what a DO_SET_MODE / SET_MODE asks for, the default message
rates, the parameter table and the texts the autopilot says. The shim
(:mod:`sitl.autopilot.shim`) owns the state machine; everything that differs between
the two autopilots lives here so that the shim's logic reads the same for both.

Every behaviour below was read in the autopilots' source; the fact sheet
(shared/reference/autopilot-facts.md) lists the files, cited by path where used:

* ArduPilot: ``ArduPlane/mode.h`` (mode numbers), ``ArduPlane/GCS_MAVLink_Plane.cpp``
  (``base_mode()``, the SR stream groups, NAV_TAKEOFF only for QuadPlane),
  ``libraries/GCS_MAVLink/GCS_Common.cpp`` (DO_SET_MODE, ARM/DISARM with 21196,
  SET_MESSAGE_INTERVAL: "No ap_message for mavlink id (%u)", REQUEST_MESSAGE),
  ``ArduPlane/AP_Arming_Plane.cpp`` (no GCS disarm while ``is_flying()``),
  ``ArduPlane/Parameters.cpp`` (TKOFF_*, RTL_ALTITUDE, WP_LOITER_RAD ...).
* PX4: ``src/modules/commander/px4_custom_mode.h`` (main<<16 | sub<<24),
  ``src/modules/mavlink/mavlink_receiver.cpp`` (SET_MODE unpacked into DO_SET_MODE
  param2/param3), ``src/modules/commander/Commander.cpp`` ("Disarming denied: not
  landed", NAV_TAKEOFF/LAND/RTL -> AUTO sub-modes, an unknown main mode ACCEPTED without
  a change), ``src/modules/commander/commander_params.c`` (COM_OF_LOSS_T,
  COM_OBL_RC_ACT), ``src/modules/mavlink/mavlink_main.cpp`` (onboard stream rates).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Literal

from companion.mavio import mavlink2 as M
from companion.param_file import load_kit

__all__ = ["Personality", "ARDUPLANE", "PX4", "ARDUCOPTER", "personality", "Param",
           "px4_mode", "BEHAVIOURS", "AIRFRAME_PARAMS", "airframe_params"]

#: What the flight layer (:mod:`sitl.autopilot.navigation`) is asked to do in a mode.
#: ``attitude``: the offboard/GUIDED attitude targets; ``wings_level``: a manual or
#: stabilised mode with the sticks centred (flown as a loiter: the shim has no pilot);
#: ``terminate``: PX4 flight termination.
BEHAVIOURS = ("attitude", "loiter", "rtl", "takeoff", "land", "wings_level", "terminate")

_INT8, _INT16, _INT32, _REAL32 = (M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_INT16,
                                   M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32)


@dataclass(frozen=True)
class Param:
    """One parameter: its stock value and MAV_PARAM_TYPE, and where the autopilot's source
    documents them, the admissible range (``lo``..``hi``) or values (``values``), against
    which tests/test_deploy.py checks the deployment kit."""

    value: float
    type: int = _REAL32
    lo: float | None = None
    hi: float | None = None
    values: tuple[float, ...] = ()


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode: ``main << 16 | sub << 24`` (px4_custom_mode.h)."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Personality:
    """One autopilot's MAVLink face (see the module docstring for the sources)."""

    name: Literal["ardupilot", "px4", "arducopter"]
    autopilot: int  #: HEARTBEAT.autopilot
    modes: dict[str, int]  #: mode name -> HEARTBEAT.custom_mode
    behaviour: dict[str, str]  #: mode name -> flight behaviour (BEHAVIOURS)
    offboard: str  #: the mode in which attitude targets are flown
    loiter: str
    rtl: str
    takeoff: str | None
    land: str | None
    manual: str  #: the mode a pilot's stick override would be (FBWA / STABILIZED)
    #: message name -> default rate [Hz] on every channel (0: not sent unless asked).
    streams: dict[str, float]
    params: dict[str, Param]
    version: tuple[int, int, int]
    capabilities: int
    #: PARAM_VALUE encoding of integer parameters: "cast" (ArduPilot: the value as a
    #: float) or "bytewise" (PX4: the int32's bytes in the float's place).
    param_encoding: Literal["cast", "bytewise"]
    texts: dict[str, str] = field(default_factory=dict)

    # -- modes ------------------------------------------------------------------------------
    def mode_name(self, custom_mode: int) -> str:
        for k, v in self.modes.items():
            if v == custom_mode:
                return k
        return f"MODE{custom_mode}"

    def behaviour_of(self, mode: str) -> str:
        return self.behaviour.get(mode, "wings_level")

    def set_mode_request(self, base_mode: float, p2: float, p3: float
                         ) -> tuple[str | None, int]:
        """What a DO_SET_MODE asks for: ``(mode name or None, result if None)``.

        ArduPilot (GCS_Common.cpp ``handle_command_do_set_mode``): the custom-mode flag
        is required (else UNSUPPORTED), param2 is the mode number, an unknown number
        FAILED. PX4 (Commander.cpp): param2 main, param3 sub as small integers; an
        unknown main mode is ACCEPTED and changes nothing (``None, ACCEPTED``); AUTO
        with sub 0 means MISSION.
        """
        if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None, M.MAV_RESULT_UNSUPPORTED
        if self.name == "px4":
            main, sub = int(p2) & 0xFF, int(p3) & 0xFF
            if main == 4 and sub == 0:
                sub = 4
            if main != 4:
                sub = 0
            custom = px4_mode(main, sub)
            for k, v in self.modes.items():
                if v == custom:
                    return k, M.MAV_RESULT_ACCEPTED
            return None, M.MAV_RESULT_ACCEPTED
        for k, v in self.modes.items():
            if v == int(p2) and k != "INITIALISING":
                return k, M.MAV_RESULT_ACCEPTED
        return None, M.MAV_RESULT_FAILED

    def set_mode_message(self, custom_mode: int) -> tuple[str | None, int]:
        """The SET_MODE message: ArduPilot takes the number, PX4 unpacks main/sub
        (mavlink_receiver.cpp ``handle_message_set_mode``) into a DO_SET_MODE."""
        if self.name == "px4":
            return self.set_mode_request(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        return self.set_mode_request(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, 0)

    def base_mode(self, mode: str, armed: bool) -> int:
        """HEARTBEAT.base_mode. ArduPlane ``GCS_MAVLINK_Plane::base_mode()``: manual
        modes MANUAL_INPUT, stabilised ones STABILIZE, position modes GUIDED|STABILIZE,
        MANUAL_INPUT in every mode (stick mixing). PX4
        ``src/modules/mavlink/streams/HEARTBEAT.hpp``, from the control-mode flags:
        MANUAL_INPUT when manual, STABILIZE when attitude-controlled, AUTO|GUIDED|STABILIZE
        in the auto modes; OFFBOARD (attitude setpoints) STABILIZE only."""
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        beh = self.behaviour_of(mode)
        if self.name == "px4":
            if beh in ("loiter", "rtl", "takeoff", "land"):
                base |= (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
                         | M.MAV_MODE_FLAG_STABILIZE_ENABLED)
            elif beh == "attitude":
                base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
            elif mode != "TERMINATION":
                base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                if mode not in ("MANUAL", "ACRO"):
                    base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            if beh in ("attitude", "loiter", "rtl", "takeoff", "land"):
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            elif mode != "MANUAL":
                base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    # -- parameters -------------------------------------------------------------------------
    def encode_param(self, value: float, ptype: int) -> float:
        """PARAM_VALUE.param_value for ``value`` of type ``ptype``."""
        if ptype == _REAL32 or self.param_encoding == "cast":
            return float(value)
        return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]

    def decode_param(self, wire: float, ptype: int) -> float:
        """The value a PARAM_SET carries (the inverse of :meth:`encode_param`)."""
        if ptype == _REAL32 or self.param_encoding == "cast":
            return float(wire)
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    @property
    def flight_sw_version(self) -> int:
        """AUTOPILOT_VERSION.flight_sw_version: major.minor.patch + FIRMWARE_VERSION_TYPE
        OFFICIAL (255) in the low byte, as both autopilots pack it."""
        a, b, c = self.version
        return (a << 24) | (b << 16) | (c << 8) | 255


_CAPS = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
         | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
         | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# ArduPlane 4.5 SRx defaults (fact sheet §5): every group 1 Hz; HIGHRES_IMU and
# EXTENDED_SYS_STATE in no group (sent only when asked for).
_AP_STREAMS = {
    "SYS_STATUS": 1.0,  # EXT_STAT
    "ATTITUDE": 1.0,  # EXTRA1
    "VFR_HUD": 1.0,  # EXTRA2
    "GLOBAL_POSITION_INT": 1.0,  # POSITION
    "RAW_IMU": 1.0,  # RAW_SENS
    "SCALED_IMU2": 1.0,  # RAW_SENS
    "SCALED_PRESSURE": 1.0,  # RAW_SENS
    "HIGHRES_IMU": 0.0,
    "SCALED_IMU": 0.0,
    "EXTENDED_SYS_STATE": 0.0,
    "HOME_POSITION": 0.0,
}
#: The SR parameter group of each ArduPilot stream (SRn_<group>, n = the channel).
AP_STREAM_GROUP = {"SYS_STATUS": "EXT_STAT", "ATTITUDE": "EXTRA1", "VFR_HUD": "EXTRA2",
                   "GLOBAL_POSITION_INT": "POSITION", "RAW_IMU": "RAW_SENS",
                   "SCALED_IMU2": "RAW_SENS", "SCALED_PRESSURE": "RAW_SENS"}
#: REQUEST_DATA_STREAM's stream ids -> SR groups (GCS_Common.cpp, MAV_DATA_STREAM).
AP_DATA_STREAMS = {1: ("RAW_SENS",), 2: ("EXT_STAT",), 6: ("POSITION",), 10: ("EXTRA1",),
                   11: ("EXTRA2",), 12: ("EXTRA3",),
                   0: ("RAW_SENS", "EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3")}

_AP_MODES = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5,
             "FBWB": 6, "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12,
             "TAKEOFF": 13, "GUIDED": 15, "INITIALISING": 16}
_AP_BEHAVIOUR = {"CIRCLE": "loiter", "AUTO": "loiter", "RTL": "rtl", "LOITER": "loiter",
                 "TAKEOFF": "takeoff", "GUIDED": "attitude"}

_AP_PARAMS = {
    "SYSID_THISMAV": Param(1, _INT16), "SYSID_MYGCS": Param(255, _INT16),
    "TKOFF_ALT": Param(50.0), "TKOFF_DIST": Param(200.0), "TKOFF_LVL_ALT": Param(10.0),
    "TKOFF_LVL_PITCH": Param(15, _INT8), "TKOFF_THR_MINSPD": Param(0.0),
    "TKOFF_THR_MINACC": Param(0.0), "TKOFF_THR_DELAY": Param(2, _INT8),
    "RTL_ALTITUDE": Param(100.0), "RTL_RADIUS": Param(0, _INT16),
    "RTL_AUTOLAND": Param(0, _INT8), "RTL_CLIMB_MIN": Param(0, _INT16),
    "WP_LOITER_RAD": Param(60, _INT16), "WP_RADIUS": Param(90, _INT16),
    # 4.7 (PR ArduPilot/ardupilot#31032); 4.5/4.6 hard-code the same 3 s (mode_guided.cpp).
    "GUIDED_TIMEOUT": Param(3.0),
    # 4.5 renamed LIM_ROLL_CD (cdeg, 0..9000, default 4500) to degrees.
    "ROLL_LIMIT_DEG": Param(45.0, lo=0.0, hi=90.0), "PTCH_LIM_MAX_DEG": Param(20.0),
    "PTCH_LIM_MIN_DEG": Param(-25.0), "TRIM_THROTTLE": Param(45, _INT8),
    "THR_MAX": Param(100, _INT8), "AIRSPEED_CRUISE": Param(25.0),
    "LAND_FLARE_ALT": Param(3.0), "LAND_DISARMDELAY": Param(20, _INT8),
    # ArduPlane/Parameters.cpp (the failsafe enums, ArduPlane/defines.h): short 0 best
    # guess .. 4 FBWB, long 0 continue .. 5 AUTOLAND, GCS 0 off .. 3 heartbeat in AUTO.
    "FS_SHORT_ACTN": Param(0, _INT8, values=(0, 1, 2, 3, 4)),
    "FS_LONG_ACTN": Param(0, _INT8, values=(0, 1, 2, 3, 4, 5)),
    "FS_LONG_TIMEOUT": Param(5.0), "FS_GCS_ENABL": Param(0, _INT8, values=(0, 1, 2, 3)),
    "ARMING_CHECK": Param(1, _INT32), "ARMING_REQUIRE": Param(1, _INT8),
    # Stock values: external navigation needs VISO_TYPE 1 (MAVLink) and EK3_SRC1_POSXY /
    # VELXY 6 set (fact sheet §6); the shim's estimate reads VISO_TYPE (nav_estimate.py).
    "AHRS_EKF_TYPE": Param(3, _INT8), "GPS_TYPE": Param(1, _INT8),
    # libraries/AP_VisualOdom/AP_VisualOdom.cpp (0 none, 1 MAVLink, 2 T265, 3 VOXL) and
    # libraries/AP_NavEKF/AP_NavEKF_Source.cpp (6 ExternalNav; GPS 3, baro 1 stock).
    "VISO_TYPE": Param(0, _INT8, values=(0, 1, 2, 3)),
    "EK3_SRC1_POSXY": Param(3, _INT8, values=(0, 3, 4, 6)),
    "EK3_SRC1_VELXY": Param(3, _INT8, values=(0, 3, 4, 5, 6, 7)),
    "EK3_SRC1_POSZ": Param(1, _INT8, values=(0, 1, 2, 3, 4, 6)),
    "EK3_SRC1_YAW": Param(1, _INT8),
    # libraries/AP_SerialManager/AP_SerialManager.cpp: TELEM2 MAVLink2 at 57600 by default
    # (DEFAULT_SERIAL2_PROTOCOL, AP_SERIALMANAGER_MAVLINK_BAUD/1000); the baud is coded.
    "SERIAL2_PROTOCOL": Param(2, _INT8, lo=-1),
    "SERIAL2_BAUD": Param(57, _INT32, values=(1, 2, 4, 9, 19, 38, 57, 111, 115, 230, 256,
                                              460, 500, 921, 1500, 2000)),
    **{f"SR{n}_{g}": Param(1, _INT16) for n in range(3)
       for g in ("RAW_SENS", "EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3")},
}

ARDUPLANE = Personality(
    name="ardupilot", autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA, modes=_AP_MODES,
    behaviour=_AP_BEHAVIOUR, offboard="GUIDED", loiter="LOITER", rtl="RTL",
    takeoff="TAKEOFF", land=None, manual="FBWA", streams=_AP_STREAMS, params=_AP_PARAMS,
    version=(4, 5, 7), capabilities=_CAPS | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION,
    param_encoding="cast",
    texts={"armed": "Throttle armed", "disarmed": "Throttle disarmed",
           "no_position": "PreArm: Need Position Estimate",
           "banner": "ArduPlane V4.5.7 (SITL shim)"},
)

_PX4_MODES = {"MANUAL": px4_mode(1), "ALTCTL": px4_mode(2), "POSCTL": px4_mode(3),
              "AUTO.READY": px4_mode(4, 1), "AUTO.TAKEOFF": px4_mode(4, 2),
              "AUTO.LOITER": px4_mode(4, 3), "AUTO.MISSION": px4_mode(4, 4),
              "AUTO.RTL": px4_mode(4, 5), "AUTO.LAND": px4_mode(4, 6), "ACRO": px4_mode(5),
              "OFFBOARD": px4_mode(6), "STABILIZED": px4_mode(7), "TERMINATION": px4_mode(10)}
_PX4_BEHAVIOUR = {"AUTO.TAKEOFF": "takeoff", "AUTO.LOITER": "loiter", "AUTO.MISSION": "loiter",
                  "AUTO.READY": "loiter", "AUTO.RTL": "rtl", "AUTO.LAND": "land",
                  "OFFBOARD": "attitude", "TERMINATION": "terminate"}
# Onboard-mode rates (mavlink_main.cpp, fact sheet §11); ATTITUDE's 100 Hz is capped at
# the shim's step rate. PX4 has no RAW_IMU/SCALED_IMU in the onboard set.
_PX4_STREAMS = {"ATTITUDE": 100.0, "HIGHRES_IMU": 50.0, "GLOBAL_POSITION_INT": 50.0,
                "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0, "HOME_POSITION": 0.5,
                "VFR_HUD": 4.0, "RAW_IMU": 0.0, "SCALED_IMU": 0.0,
                "SCALED_IMU2": 0.0, "SCALED_PRESSURE": 0.0}
_PX4_PARAMS = {
    "MAV_SYS_ID": Param(1, _INT32), "COM_OF_LOSS_T": Param(1.0, lo=0.0, hi=60.0),
    # COM_OBL_RC_ACT 0 = Position, taken in 1.15/1.16 even without RC: COM_RC_IN_MODE 4
    # (stick input disabled) skips the RC-loss check that could replace it (failsafe.cpp;
    # sitl/autopilot/navigation.py has the sources). commander_params.c: 0 Position ..
    # 7 Disarm; COM_OBC_LOSS_T only warns; COM_RCL_EXCEPT bits 0 Mission, 1 Hold/auto,
    # 2 Offboard (the shim has no RC, so it changes nothing here).
    "COM_OBL_RC_ACT": Param(0, _INT32, lo=0, hi=7),
    "COM_OBC_LOSS_T": Param(5.0, lo=0.0, hi=60.0),
    "COM_RCL_EXCEPT": Param(0, _INT32, lo=0, hi=31),
    # src/modules/mavlink/module.yaml: instance 1 (TELEM2, the companion link) disabled
    # (0) by default, in Onboard mode (2); Tools/serial/generate_config.py: TELEM 2 is port
    # 102, 921600 baud by default. None of them changes the shim's one channel per endpoint.
    "MAV_1_CONFIG": Param(0, _INT32, values=(0, 6, 101, 102, 103, 104, 201, 202, 203, 300,
                                             301, 401, 1000)),
    "MAV_1_MODE": Param(2, _INT32, values=(0, 1, 2, 3, 4, 5, 7, 8, 10, 11, 12)),
    "SER_TEL2_BAUD": Param(921600, _INT32),
    # module.yaml: MAV_n_FORWARD default [true, false, false]. The shim's channel n is
    # MAVLink instance n (channel 0 TELEM1's, 1 TELEM2's): a message crosses from one to
    # another only when both forward (Mavlink::handle_message, forward_message).
    "MAV_0_FORWARD": Param(1, _INT32, values=(0, 1)),
    "MAV_1_FORWARD": Param(0, _INT32, values=(0, 1)),
    "MAV_2_FORWARD": Param(0, _INT32, values=(0, 1)),
    "COM_DISARM_LAND": Param(2.0), "COM_RC_IN_MODE": Param(4, _INT32),
    # 2.5 m in commander_params.c is a multicopter default; fixed-wing airframes set more.
    "MIS_TAKEOFF_ALT": Param(50.0), "RTL_RETURN_ALT": Param(60.0),
    "RTL_DESCEND_ALT": Param(30.0), "NAV_LOITER_RAD": Param(80.0),
    "NAV_ACC_RAD": Param(10.0), "FW_AIRSPD_TRIM": Param(25.0), "FW_R_LIM": Param(50.0),
    "FW_P_LIM_MAX": Param(30.0), "FW_P_LIM_MIN": Param(-30.0), "FW_THR_TRIM": Param(0.6),
    "FW_LND_ANG": Param(5.0), "FW_TKO_PITCH_MIN": Param(10.0),
    # Stock: EKF2_EV_CTRL 0 fuses no external vision until its bits are set
    # (params_external_vision.yaml: 0 hpos, 1 vpos, 2 vel, 3 yaw).
    # EKF2_HGT_REF (ekf2's parameters): 0 baro, 1 GNSS (stock), 2 range, 3 vision.
    "EKF2_EV_CTRL": Param(0, _INT32, lo=0, hi=15),
    "EKF2_HGT_REF": Param(1, _INT32, values=(0, 1, 2, 3)),
    "EKF2_GPS_CTRL": Param(7, _INT32), "EKF2_EV_DELAY": Param(0.0),
}

PX4 = Personality(
    name="px4", autopilot=M.MAV_AUTOPILOT_PX4, modes=_PX4_MODES, behaviour=_PX4_BEHAVIOUR,
    offboard="OFFBOARD", loiter="AUTO.LOITER", rtl="AUTO.RTL", takeoff="AUTO.TAKEOFF",
    land="AUTO.LAND", manual="STABILIZED", streams=_PX4_STREAMS, params=_PX4_PARAMS,
    version=(1, 15, 4), capabilities=_CAPS | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
    param_encoding="bytewise",
    texts={"armed": "Armed by external command", "disarmed": "Disarmed by external command",
           # Worded after Commander's "Arming denied: ..." texts (a STATUSTEXT holds 50).
           "no_position": "Arming denied: no valid position estimate",
           "disarm_in_air": "Disarming denied: not landed",
           "offboard_unavailable": "Switching to Offboard is currently not available",
           "banner": "PX4 v1.15.4 (SITL shim)"},
)

# The relays' and anchors' autopilot, kept as it was (ArduCopter in GUIDED, every stream
# at the step rate): the personalities leave the multirotor path alone.
ARDUCOPTER = Personality(
    name="arducopter", autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9},
    behaviour={"GUIDED": "attitude"}, offboard="GUIDED", loiter="LOITER", rtl="RTL",
    takeoff=None, land="LAND", manual="STABILIZE", streams={}, params={}, version=(4, 5, 7),
    capabilities=_CAPS, param_encoding="cast",
)


def personality(name: str) -> Personality:
    """The personality called ``name`` ("ardupilot" or "px4")."""
    table = {"ardupilot": ARDUPLANE, "px4": PX4}
    if name not in table:
        raise ValueError(f"unknown autopilot personality {name!r} (ardupilot, px4)")
    return table[name]


#: The Albatross airframe's parameter file, over each personality's stock table: what an
#: operator loads into the autopilot before the companion flies it, read from the
#: deployment kit itself (deploy/ardupilot/albatross.parm, deploy/px4/albatross.params;
#: docs/deploy.md says why each value), so that the SITL boots what the operator loads and
#: ``albatross preflight`` checks. The companion's external navigation is the horizontal
#: position and velocity source (the sea area has no GNSS; height stays barometric), the
#: autopilot's roll limit is the companion course loop's (``lateral.bank_limit_deg`` of
#: companion/vehicles/aerosonde.toml), so the autopilot does not clip the targets it is
#: sent, and PX4 returns when the companion's setpoints stop.
AIRFRAME_PARAMS: dict[str, dict[str, float]] = {
    name: load_kit(name).values() for name in ("ardupilot", "px4")}


def airframe_params(name: str) -> dict[str, float]:
    """:data:`AIRFRAME_PARAMS` of personality ``name`` (none for the relays' copter)."""
    return dict(AIRFRAME_PARAMS.get(name, {}))
