"""Autopilot-side navigation of the SITL fixed-wing: what ArduPlane or PX4 fly by themselves.

The shim's inner attitude loop (:mod:`sitl.autopilot.attitude`, through
:meth:`FixedWing.set_targets`) flies roll, pitch and throttle targets. This module makes
those targets for the autopilot's own modes, on the autopilot's own position estimate
(:class:`sitl.autopilot.nav_estimate.NavEstimate`) and its barometric altitude:

* lateral: ArduPilot's L1 guidance (``libraries/AP_L1_Control/AP_L1_Control.cpp``:
  ``update_loiter`` with its capture/circle switch-over, ``update_waypoint``,
  ``update_heading_hold``; NAVL1_PERIOD 17 s, NAVL1_DAMPING 0.75), roll = atan(a_lat / g);
* longitudinal: a small total-energy law (TECS-like, after ``libraries/AP_TECS``): throttle
  closes the total energy rate (flight-path plus acceleration error), pitch the energy
  balance, each with an integrator; climb/sink limited; speed priority in the take-off.

Behaviours (the shim maps its personality's modes onto them):

* ``"loiter"``: circle a centre (ArduPlane LOITER, ``ArduPlane/mode_loiter.cpp``: the
  current location and altitude on entry, WP_LOITER_RAD, its sign the direction; PX4
  AUTO.LOITER/Hold: NAV_LOITER_RAD).
* ``"rtl"``: ``ArduPlane/mode_rtl.cpp`` navigates with ``update_loiter`` around home at
  RTL_ALTITUDE (RTL_RADIUS, 0 = WP_LOITER_RAD) and loiters there (RTL_AUTOLAND 0). PX4
  AUTO.RTL (``src/modules/navigator/rtl*.cpp``, ``rtl_params.c``): home at RTL_RETURN_ALT,
  loiter down to RTL_DESCEND_ALT (NAV_LOITER_RAD), then after RTL_LAND_DELAY land there
  (the Land corkscrew round home); RTL_LAND_DELAY −1 loiters for ever. Its default is 0 in
  the newer parameter file and −1 in older ones; 0 is used.
* ``"takeoff"``: ``ArduPlane/mode_takeoff.cpp``: needs a position and home, else throttle 0;
  on the ground, armed: the catapult launch (the Aerosonde has no wheels), then full throttle,
  heading hold (wings level below TKOFF_LVL_ALT), pitch up to TKOFF_LVL_PITCH with speed
  priority, until TKOFF_ALT − 2 m or TKOFF_DIST from the start; then it loiters round the
  point TKOFF_DIST ahead at TKOFF_ALT (still in TAKEOFF). Already flying: climb and loiter.
  PX4 AUTO.TAKEOFF (docs.px4.io flight_modes_fw/takeoff: hand or catapult launch by default,
  "take off to a specified height and then enter Hold mode"; the controller is
  ``src/modules/fw_pos_control/FixedwingPositionControl.cpp``): the same climb to
  MIS_TAKEOFF_ALT (at least the clearance FW_CLMBOUT_DIFF), then Hold, i.e. the behaviour
  changes to ``"loiter"``. The climb-out to 200 m is this module's, not a PX4 parameter.
* ``"land"``, ArduPlane: approach home along the take-off heading (as AUTOLAND or a
  DO_LAND_START mission would): fly to the approach point ``approach_dist_m`` before home at
  ``approach_alt_m``, turn onto final there (height and cruise airspeed held, bank at most
  ``approach_turn_roll_deg``), track the final leg down a straight glide slope at the landing
  airspeed, flare below LAND_FLARE_ALT (throttle off, sink-rate hold), belly touchdown;
  landed, then disarm after LAND_DISARMDELAY (20 s). ArduPlane has no MAV_CMD_NAV_LAND
  handler; the shim decides which command reaches this behaviour.
* ``"land"``, PX4 AUTO.LAND (docs.px4.io/v1.16 flight_modes_fw/land): a descending circle
  (corkscrew) round where the mode was engaged (round home when RTL ends in it), radius
  NAV_LOITER_RAD, sinking at FW_LND_ANG on the landing airspeed; below FW_LND_FLALT (here
  at least 3 m: the barometer is the only height source) wings level and flare; disarm
  COM_DISARM_LAND (2 s) after the land detector.
* ``"guided"``: ArduPlane GUIDED (``ArduPlane/mode_guided.cpp``: the guided waypoint is where
  GUIDED was entered, ``update_loiter(0)`` around it, or the last DO_REPOSITION):
  SET_ATTITUDE_TARGET axes (roll, pitch, throttle) override the loiter, each timing out on its
  own after GUIDED_TIMEOUT (3 s, hard-coded before 4.7) back to the loiter.
* ``"offboard"``: PX4 OFFBOARD: the attitude setpoint is flown; after COM_OF_LOSS_T without
  one, the COM_OBL_RC_ACT action (``src/modules/commander/failsafe/failsafe.cpp``
  fromOffboardLossActParam: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
  6 Terminate, 7 Disarm). Up to 1.16 the manual modes are taken **without RC too** (read in
  the failsafe.cpp that still has COM_POSCTL_NAVL, i.e. before 1.17):
  ``checkModeFallback`` switches to the mode and ``FailsafeBase::modeCanRun`` does not
  check the manual control signal (``framework.cpp``: "mode_req_manual_control: is handled
  separately", PR 21403, April 2023); the RC-loss check that could apply NAV_RCL_ACT
  instead is skipped with ``COM_RC_IN_MODE`` 4 (the table's value) and while manual
  control was already lost at arming (``_manual_control_lost_at_arming``), the SITL's case
  either way. PR 26289 ("failsafe: Prevent Offboard to Position without RC", January 2026,
  in 1.17; the release branch of its backport, PR 26391, was not checked) takes NAV_RCL_ACT
  instead when there is no manual control; this shim imitates 1.15.
* ``"position"``, ``"altitude"``, ``"stabilized"``: PX4's fixed-wing Position, Altitude and
  Stabilized modes with no stick input, entered by that offboard loss. Position
  (docs.px4.io/v1.14/en/flight_modes: centred sticks give "level flight that follows a
  straight line ground track in the current direction against any wind";
  ``FixedwingPositionControl`` heading hold: the
  yaw locks once its rate is below 0.15 rad/s, then a line from 100 m behind to 3000 m
  ahead, re-extended) and altitude held, at cruise airspeed: the aircraft flies on,
  away. Altitude: wings level and altitude held, no track. Stabilized is flown as Altitude
  (its pitch and throttle follow sticks that are not there; not modelled).
* ``"ground"`` and disarmed in any behaviour: throttle 0, surfaces neutral.

Nothing reads a clock: every method takes the shim's time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import msgspec

from sitl.autopilot.nav_estimate import NavEstimate

if TYPE_CHECKING:
    from sitl.autopilot.fixedwing import FixedWing

__all__ = ["Behaviour", "NavConfig", "NavOutput", "Navigator", "FlightStack",
           "MAV_LANDED_STATE_ON_GROUND", "MAV_LANDED_STATE_IN_AIR",
           "MAV_LANDED_STATE_TAKEOFF", "MAV_LANDED_STATE_LANDING"]

G = 9.80665
Behaviour = Literal["ground", "takeoff", "loiter", "rtl", "land", "guided", "offboard",
                    "terminate", "position", "altitude", "stabilized"]
BEHAVIOURS: tuple[str, ...] = ("ground", "takeoff", "loiter", "rtl", "land", "guided",
                               "offboard", "terminate", "position", "altitude", "stabilized")
#: FixedwingPositionControl's heading hold: the yaw locks below this rate [rad/s]; the line
#: runs from this far behind [m] to this far ahead [m].
HDG_HOLD_YAWRATE = 0.15
HDG_HOLD_BACK_M = 100.0
HDG_HOLD_AHEAD_M = 3000.0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

# The stock defaults of what this module reads, per personality; the shim's table overrides.
ARDUPLANE_DEFAULTS: dict[str, float] = {
    "TKOFF_ALT": 50.0, "TKOFF_DIST": 200.0, "TKOFF_LVL_ALT": 10.0, "TKOFF_LVL_PITCH": 15.0,
    "TKOFF_THR_MAX": 100.0, "WP_LOITER_RAD": 60.0, "RTL_ALTITUDE": 100.0, "RTL_RADIUS": 0.0,
    "GUIDED_TIMEOUT": 3.0, "LAND_DISARMDELAY": 20.0, "LAND_FLARE_ALT": 3.0,
    "ROLL_LIMIT_DEG": 45.0, "LEVEL_ROLL_LIMIT": 5.0, "NAVL1_PERIOD": 17.0,
    "NAVL1_DAMPING": 0.75, "PTCH_LIM_MAX_DEG": 20.0, "PTCH_LIM_MIN_DEG": -25.0,
}
PX4_DEFAULTS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5, "FW_CLMBOUT_DIFF": 10.0, "NAV_LOITER_RAD": 80.0,
    "RTL_RETURN_ALT": 60.0, "RTL_DESCEND_ALT": 30.0, "RTL_LAND_DELAY": 0.0,
    "FW_LND_ANG": 5.0, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0,
    "NAV_RCL_ACT": 2.0, "COM_DISARM_LAND": 2.0, "FW_R_LIM": 50.0, "FW_P_LIM_MAX": 30.0,
    "FW_P_LIM_MIN": -30.0, "FW_LND_FLALT": 3.0, "NAVL1_PERIOD": 17.0, "NAVL1_DAMPING": 0.75,
}


class NavConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Airframe figures of the Aerosonde (not personality parameters)."""

    #: Cruise airspeed (ArduPlane AIRSPEED_CRUISE / PX4 FW_AIRSPD_TRIM as set up for the
    #: airframe; the stock 15 m/s would stall the Aerosonde in a loiter bank) [m/s].
    cruise_airspeed: float = 20.0
    land_airspeed: float = 18.0
    min_airspeed: float = 16.0
    #: Catapult release speed and pitch.
    launch_speed: float = 22.0
    launch_pitch_deg: float = 8.0
    #: Throttle for level flight at cruise (the integrator finds the rest).
    trim_throttle: float = 0.45
    climb_max: float = 5.0  #: TECS_CLMB_MAX [m/s]
    sink_max: float = 4.0  #: TECS_SINK_MAX [m/s]
    #: Height error to climb-rate gain (1 / TECS_TIME_CONST) [1/s].
    k_height: float = 0.2
    k_speed: float = 0.2  #: speed error to acceleration demand [1/s]
    k_thr_p: float = 1.0
    k_thr_i: float = 0.15
    k_pitch_p: float = 1.0
    k_pitch_i: float = 0.25
    #: Landing approach geometry (AUTOLAND-like: a final leg along the take-off heading).
    approach_dist_m: float = 450.0
    approach_alt_m: float = 30.0
    #: Bank limit of the turn onto final [deg]: the Aerosonde holds its height at cruise
    #: airspeed in it (its RTL loiter banks 34 degrees).
    approach_turn_roll_deg: float = 35.0
    #: Climb-rate demand during the flare [m/s, negative down].
    flare_sink_mps: float = -0.8
    #: Ground speed below which the land detector says landed [m/s].
    landed_speed_mps: float = 0.5


@dataclass
class NavOutput:
    """One step's targets and events for the shim."""

    roll: float = 0.0
    pitch: float = 0.0
    throttle: float = 0.0
    #: Call ``FixedWing.launch()`` now (once, in take-off).
    launch: bool = False
    #: Disarm now (landed plus the personality's delay, or an offboard-loss Disarm).
    disarm: bool = False
    #: The behaviour after this step; it changes by itself on PX4 take-off completion
    #: (-> loiter), offboard loss (-> the action) and RTL_LAND_DELAY (-> land).
    behaviour: str = "ground"
    landed: bool = True
    #: MAV_LANDED_STATE for EXTENDED_SYS_STATE.
    landed_state: int = MAV_LANDED_STATE_ON_GROUND
    #: Texts for STATUSTEXT (already worded like the autopilot's).
    events: list[str] = field(default_factory=list)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    """2-D cross product in AP_L1_Control's north-east convention (``a % b``)."""
    return ax * by - ay * bx


class _L1:
    """AP_L1_Control's lateral guidance in north-east coordinates (lat. accel, + = right)."""

    def __init__(self, period: float, damping: float) -> None:
        self.period = period
        self.damping = damping
        self._last_nu = 0.0

    def loiter(self, pn: float, pe: float, vn: float, ve: float, cn: float, ce: float,
               radius: float, direction: int, yaw: float) -> float:
        omega = 2 * math.pi / self.period
        kx = omega * omega
        kv = 2.0 * self.damping * omega
        k_l1 = 4.0 * self.damping * self.damping
        gs = max(math.hypot(vn, ve), 1.0)
        l1_dist = self.damping * self.period * gs / math.pi
        an, ae = pn - cn, pe - ce
        dist = math.hypot(an, ae)
        if dist > 0.1:
            un, ue = an / dist, ae / dist
        elif math.hypot(vn, ve) > 0.1:
            un, ue = vn / math.hypot(vn, ve), ve / math.hypot(vn, ve)
        else:
            un, ue = math.cos(yaw), math.sin(yaw)
        xtrack_vel_cap = _cross(un, ue, vn, ve)
        ltrack_vel_cap = -(vn * un + ve * ue)
        nu = math.atan2(xtrack_vel_cap, ltrack_vel_cap)
        # AP_L1_Control::_prevent_indecision: moving away from the centre and pointing away
        # from it, a turn decision that flips sign keeps the last one (else, with the centre
        # dead astern, the roll demand chatters between the limits for seconds).
        bearing = math.atan2(ce - pe, cn - pn)
        if (abs(nu) > 0.9 * math.pi and abs(self._last_nu) > 0.9 * math.pi
                and abs(_wrap(bearing - yaw)) > math.radians(120.0)
                and nu * self._last_nu < 0.0):
            nu = self._last_nu
        self._last_nu = nu
        nu = _clip(nu, -math.pi / 2, math.pi / 2)
        lat_cap = k_l1 * gs * gs / l1_dist * math.sin(nu)
        xtrack_vel_circ = -ltrack_vel_cap
        xtrack_err_circ = dist - radius
        pd = xtrack_err_circ * kx + xtrack_vel_circ * kv
        vel_tangent = xtrack_vel_cap * direction
        if ltrack_vel_cap < 0.0 and vel_tangent < 0.0:
            pd = max(pd, 0.0)
        ctr = vel_tangent * vel_tangent / max(0.5 * radius, radius + xtrack_err_circ)
        lat_circ = direction * (pd + ctr)
        if xtrack_err_circ > 0.0 and direction * lat_cap < direction * lat_circ:
            return lat_cap
        return lat_circ

    def waypoint(self, pn: float, pe: float, vn: float, ve: float, an_: float, ae_: float,
                 bn: float, be: float, yaw: float) -> float:
        k_l1 = 4.0 * self.damping * self.damping
        gs = math.hypot(vn, ve)
        if gs < 0.1:
            gs = 0.1
            vn, ve = math.cos(yaw) * gs, math.sin(yaw) * gs
        l1_dist = self.damping * self.period * gs / math.pi
        abn, abe = bn - an_, be - ae_
        ab_len = math.hypot(abn, abe)
        if ab_len < 1e-6:
            abn, abe = bn - pn, be - pe
            ab_len = math.hypot(abn, abe) or 1.0
        abn, abe = abn / ab_len, abe / ab_len
        a_n, a_e = pn - an_, pe - ae_
        xtrack = _cross(a_n, a_e, abn, abe)
        wp_a_dist = math.hypot(a_n, a_e)
        along = a_n * abn + a_e * abe
        if wp_a_dist > l1_dist and along / max(wp_a_dist, 1.0) < -0.7071:
            un, ue = -a_n / wp_a_dist, -a_e / wp_a_dist
            nu = math.atan2(_cross(vn, ve, un, ue), vn * un + ve * ue)
        elif along > ab_len + gs * 3:
            b_n, b_e = pn - bn, pe - be
            d = math.hypot(b_n, b_e) or 1.0
            un, ue = -b_n / d, -b_e / d
            nu = math.atan2(_cross(vn, ve, un, ue), vn * un + ve * ue)
        else:
            nu2 = math.atan2(_cross(vn, ve, abn, abe), vn * abn + ve * abe)
            sin_nu1 = _clip(xtrack / max(l1_dist, 0.1), -0.7071, 0.7071)
            nu = math.asin(sin_nu1) + nu2
        nu = _clip(nu, -math.pi / 2, math.pi / 2)
        return k_l1 * gs * gs / l1_dist * math.sin(nu)

    def heading_hold(self, heading: float, yaw: float, gs: float) -> float:
        omega_a = 4.4428 / self.period
        nu = _clip(_wrap(heading - yaw), -math.pi / 2, math.pi / 2)
        return 2.0 * math.sin(nu) * gs * omega_a


class _Tecs:
    """Total-energy control of height and airspeed (throttle: total, pitch: balance)."""

    def __init__(self, cfg: NavConfig) -> None:
        self.cfg = cfg
        self.thr_i = 0.0
        self.pitch_i = 0.0
        self._v_prev: float | None = None
        self._vdot = 0.0

    def reset_integrators(self) -> None:
        self.thr_i = 0.0
        self.pitch_i = 0.0

    def update(self, dt: float, h: float, hdot: float, v: float, h_dem: float, v_dem: float,
               pitch_lim: tuple[float, float], thr_max: float = 1.0,
               hdot_dem: float | None = None) -> tuple[float, float]:
        cfg = self.cfg
        v = max(v, 3.0)
        if self._v_prev is not None and dt > 0:
            a = dt / (0.5 + dt)
            self._vdot += a * ((v - self._v_prev) / dt - self._vdot)
        self._v_prev = v
        if hdot_dem is None:
            hdot_dem = _clip(cfg.k_height * (h_dem - h), -cfg.sink_max, cfg.climb_max)
        # Underspeed: speed first (AP_TECS _flags.underspeed): no climb demanded.
        if v < cfg.min_airspeed:
            hdot_dem = min(hdot_dem, 0.0)
            v_dem = max(v_dem, cfg.min_airspeed + 2.0)
        vdot_dem = _clip(cfg.k_speed * (v_dem - v), -1.5, 1.5)
        gamma_err = (hdot_dem - hdot) / v
        acc_err = (vdot_dem - self._vdot) / G
        # Trim: level-flight throttle at cruise, plus the climb's share of the power.
        thr_ff = cfg.trim_throttle + 0.9 * hdot_dem / v
        total = gamma_err + acc_err
        thr = thr_ff + cfg.k_thr_p * total + self.thr_i
        if 0.0 < thr < thr_max or (thr >= thr_max and total < 0) or (thr <= 0 and total > 0):
            self.thr_i = _clip(self.thr_i + cfg.k_thr_i * total * dt, -0.4, 0.4)
        thr = _clip(thr, 0.0, thr_max)
        balance = gamma_err - acc_err
        pitch_ff = _trim_alpha(v) + math.asin(_clip(hdot_dem / v, -0.5, 0.5))
        pitch = pitch_ff + cfg.k_pitch_p * balance + self.pitch_i
        lo, hi = pitch_lim
        if lo < pitch < hi or (pitch >= hi and balance < 0) or (pitch <= lo and balance > 0):
            self.pitch_i = _clip(self.pitch_i + cfg.k_pitch_i * balance * dt, -0.2, 0.2)
        return _clip(pitch, lo, hi), thr


def _trim_alpha(speed: float, rho: float = 1.213) -> float:
    """Angle of attack of level flight (Aerosonde: CL0 0.23, CLα 5.61, 11 kg, 0.55 m²)."""
    cl = 11.0 * G / (0.5 * rho * speed * speed * 0.55)
    return _clip((cl - 0.23) / 5.61, -0.05, 0.25)


class Navigator:
    """Roll/pitch/throttle targets for the autopilot's own modes (see the module doc)."""

    def __init__(self, personality: Literal["ardupilot", "px4"], params: Mapping[str, float],
                 config: NavConfig | None = None) -> None:
        if personality not in ("ardupilot", "px4"):
            raise ValueError(f"personality must be 'ardupilot' or 'px4', not {personality!r}")
        self.personality = personality
        self.params = params  # read live
        self.cfg = cfg = config or NavConfig()
        self._defaults = ARDUPLANE_DEFAULTS if personality == "ardupilot" else PX4_DEFAULTS
        self.l1 = _L1(self.p("NAVL1_PERIOD"), self.p("NAVL1_DAMPING"))
        self.tecs = _Tecs(cfg)
        self.behaviour: str = "ground"
        self.home: tuple[float, float, float] | None = None
        self.home_heading = 0.0
        self._t_prev: float | None = None
        # loiter / guided / rtl targets
        self.center: tuple[float, float] | None = None
        self.target_alt = 0.0
        self.radius = 60.0
        self.direction = 1
        self.guided_wp: tuple[float, float, float] | None = None
        self._axis_t = {"roll": -math.inf, "pitch": -math.inf, "throttle": -math.inf}
        self._axis_v = {"roll": 0.0, "pitch": 0.0, "throttle": 0.0}
        self._offboard_t = -math.inf
        # PX4 Position mode's heading hold: (x, y, yaw) where the yaw locked
        self.hold_line: tuple[float, float, float] | None = None
        self._yaw_prev: float | None = None
        # take-off / landing state
        self.stage = ""
        self._start: tuple[float, float, float] | None = None
        self._course = 0.0
        self._launched = False
        self._landed_t: float | None = None
        self._disarm_sent = False
        self._was_flying = False
        self._rtl_arrived_t: float | None = None
        self._land_prev: tuple[float, float] | None = None
        self._flare_i = 0.0
        self._told_no_pos = False
        self._wp_relocked = False
        self._events: list[str] = []
        self.flying = False

    # -- parameters -------------------------------------------------------------------------
    def p(self, name: str) -> float:
        """A parameter from the live table, else the personality's stock default."""
        v = self.params.get(name)
        if v is None:
            return self._defaults[name]
        return float(v)

    def _loiter_radius(self) -> tuple[float, int]:
        if self.personality == "ardupilot":
            r = self.p("WP_LOITER_RAD")
            return max(abs(r), 10.0), (-1 if r < 0 else 1)
        r = self.p("NAV_LOITER_RAD")
        return max(abs(r), 10.0), (-1 if r < 0 else 1)

    def _roll_limit(self) -> float:
        name = "ROLL_LIMIT_DEG" if self.personality == "ardupilot" else "FW_R_LIM"
        return math.radians(self.p(name))

    def _pitch_limits(self) -> tuple[float, float]:
        if self.personality == "ardupilot":
            lo, hi = self.p("PTCH_LIM_MIN_DEG"), self.p("PTCH_LIM_MAX_DEG")
            return math.radians(lo), math.radians(hi)
        return math.radians(self.p("FW_P_LIM_MIN")), math.radians(self.p("FW_P_LIM_MAX"))

    # -- commands from the shim -------------------------------------------------------------
    def set_home(self, x: float, y: float, alt: float, heading: float) -> None:
        """Home (the runway point, ENU) and the take-off heading [rad] the landing follows."""
        self.home = (float(x), float(y), float(alt))
        self.home_heading = float(heading)

    def enter(self, behaviour: str, t: float, est: NavEstimate, baro_alt: float, yaw: float,
              center: tuple[float, float] | None = None, radius: float | None = None,
              direction: int | None = None, alt: float | None = None) -> None:
        """Start a behaviour (on every mode change; re-entering restarts it)."""
        if behaviour not in BEHAVIOURS:
            raise ValueError(f"unknown behaviour {behaviour!r}; one of {BEHAVIOURS}")
        self.behaviour = behaviour
        # A mode change zeroes the GUIDED override timers (ArduPlane/mode.cpp Mode::enter).
        self._axis_t = dict.fromkeys(self._axis_t, -math.inf)
        self._offboard_t = t  # PX4 counts the loss from the switch (setpoints were streaming)
        self._rtl_arrived_t = None
        here = (est.x, est.y) if est.has_position else None
        r0, d0 = self._loiter_radius()
        self.radius = r0 if radius is None else max(abs(radius), 10.0)
        self.direction = d0 if direction is None else (1 if direction >= 0 else -1)
        self.stage = ""
        if behaviour in ("loiter", "offboard"):
            self.center = center if center is not None else here
            self.target_alt = baro_alt if alt is None else alt
        elif behaviour in ("position", "altitude", "stabilized"):
            # Pitch stick centred: hold the altitude it had; the heading locks later.
            self.target_alt = baro_alt if alt is None else alt
            self.hold_line = None
        elif behaviour == "guided":
            c = center if center is not None else here
            a = baro_alt if alt is None else alt
            self.guided_wp = None if c is None else (c[0], c[1], a)
            self.center = c
            self.target_alt = a
        elif behaviour == "rtl":
            self._enter_rtl(baro_alt)
        elif behaviour == "takeoff":
            self.stage = "wait"
            self._launched = False
        elif behaviour == "land":
            self.stage = "entry" if self.personality == "ardupilot" else "corkscrew"
            self._flare_i = 0.0
            self._landed_t = None
            self._land_prev = here
            self.center = center if center is not None else here
        if behaviour in ("takeoff", "ground"):
            self.tecs.reset_integrators()

    def _enter_rtl(self, baro_alt: float) -> None:
        # No home yet: nowhere to return to until one is set (wings level meanwhile).
        self.center = (self.home[0], self.home[1]) if self.home is not None else None
        if self.personality == "ardupilot":
            alt = self.p("RTL_ALTITUDE")
            self.target_alt = baro_alt if alt < 0 else alt + (self.home[2] if self.home else 0.0)
            rr = self.p("RTL_RADIUS")
            if rr != 0:
                self.radius, self.direction = abs(rr), (-1 if rr < 0 else 1)
        else:
            home_alt = self.home[2] if self.home else 0.0
            self.target_alt = max(baro_alt, self.p("RTL_RETURN_ALT") + home_alt)

    def reposition(self, t: float, x: float, y: float, alt: float | None = None,
                   radius: float | None = None, direction: int | None = None) -> None:
        """DO_REPOSITION: a new guided waypoint (ArduPlane param3 radius, param4 CCW)."""
        a = self.target_alt if alt is None else float(alt)
        self.guided_wp = (float(x), float(y), a)
        if self.behaviour == "guided":
            self.center = (float(x), float(y))
            self.target_alt = a
            if radius is not None and radius > 0:
                self.radius = max(float(radius), 10.0)
            if direction is not None:
                self.direction = 1 if direction >= 0 else -1

    def attitude_target(self, t: float, roll: float | None = None, pitch: float | None = None,
                        throttle: float | None = None) -> None:
        """A SET_ATTITUDE_TARGET (None: that axis ignored by the type mask)."""
        for name, v in (("roll", roll), ("pitch", pitch), ("throttle", throttle)):
            if v is not None:
                self._axis_t[name] = t
                self._axis_v[name] = float(v)
        if roll is not None or pitch is not None or throttle is not None:
            self._offboard_t = t

    def guided_axes_fresh(self, t: float) -> dict[str, bool]:
        timeout = self.p("GUIDED_TIMEOUT") if self.personality == "ardupilot" else math.inf
        return {k: t - v <= timeout for k, v in self._axis_t.items()}

    @property
    def guided_timed_out(self) -> bool:
        """True once targets came in GUIDED and no axis is overridden any more (all back on
        the loiter); entering GUIDED with no target yet is ArduPlane's guided loiter, not a
        timeout."""
        t = self._t_prev if self._t_prev is not None else 0.0
        return (self.behaviour == "guided"
                and any(math.isfinite(v) for v in self._axis_t.values())
                and not any(self.guided_axes_fresh(t).values()))

    # -- the step ---------------------------------------------------------------------------
    def update(self, t: float, est: NavEstimate, baro_alt: float, airspeed: float, yaw: float,
               armed: bool, on_ground: bool, ground_speed: float = 0.0) -> NavOutput:
        """Targets for this control step.

        Parameters
        ----------
        est
            The autopilot's position estimate (horizontal navigation uses only it).
        baro_alt, airspeed, yaw
            Barometric altitude [m], airspeed [m/s], AHRS heading [rad].
        armed, on_ground, ground_speed
            Arming state and the land detector's inputs (the vehicle's ground state and speed).
        """
        dt = 0.04 if self._t_prev is None else max(1e-3, t - self._t_prev)
        self._t_prev = t
        self._events = []
        out = NavOutput()
        landed = on_ground and ground_speed < self.cfg.landed_speed_mps
        if not on_ground:
            self._was_flying = True
        self.flying = not landed
        if not armed:
            out.roll, out.pitch, out.throttle = 0.0, (0.0 if on_ground else -0.05), 0.0
            if self.behaviour == "takeoff" and on_ground:
                self.stage = "wait"
        else:
            handler = {
                "ground": self._ground, "takeoff": self._takeoff, "loiter": self._loiter,
                "rtl": self._rtl, "land": self._land, "guided": self._guided,
                "offboard": self._offboard, "terminate": self._terminate,
                "position": self._position, "altitude": self._wings_level,
                "stabilized": self._wings_level,
            }[self.behaviour]
            handler(out, t, dt, est, baro_alt, airspeed, yaw, on_ground, ground_speed)
        # Auto-disarm once landed: ArduPlane only after its own landing (LAND_DISARMDELAY);
        # PX4's land detector in any mode (COM_DISARM_LAND).
        if armed and landed and self._was_flying:
            if self._landed_t is None:
                self._landed_t = t
                self._events.append("Landed")
            auto = self.behaviour == "land" if self.personality == "ardupilot" else True
            delay = self.p("LAND_DISARMDELAY" if self.personality == "ardupilot"
                           else "COM_DISARM_LAND")
            if auto and delay >= 0 and t - self._landed_t >= delay and not self._disarm_sent:
                out.disarm = True
                self._disarm_sent = True
                self._events.append("Auto disarmed")
        elif not landed:
            self._landed_t = None
            self._disarm_sent = False
        if not armed and landed:
            self._was_flying = False
        out.behaviour = self.behaviour
        out.landed = landed
        if landed:
            out.landed_state = MAV_LANDED_STATE_ON_GROUND
        elif self.behaviour == "takeoff" and self.stage == "climb":
            out.landed_state = MAV_LANDED_STATE_TAKEOFF
        elif self.behaviour == "land":
            out.landed_state = MAV_LANDED_STATE_LANDING
        else:
            out.landed_state = MAV_LANDED_STATE_IN_AIR
        out.events = self._events
        return out

    # -- helpers ----------------------------------------------------------------------------
    def _roll_from_acc(self, lat_acc: float, limit: float | None = None) -> float:
        lim = self._roll_limit() if limit is None else limit
        return _clip(math.atan(lat_acc / G), -lim, lim)

    def _loiter_roll(self, est: NavEstimate, yaw: float, center: tuple[float, float] | None,
                     radius: float, direction: int) -> float:
        if center is None or not est.has_position:
            return 0.0  # no position: AP_L1 keeps its last demand; wings level here
        lat = self.l1.loiter(est.y, est.x, est.vy, est.vx, center[1], center[0], radius,
                             direction, yaw)
        return self._roll_from_acc(lat)

    def _alt_speed(self, out: NavOutput, dt: float, est: NavEstimate, baro_alt: float,
                   airspeed: float, h_dem: float, v_dem: float | None = None,
                   hdot_dem: float | None = None) -> None:
        out.pitch, out.throttle = self.tecs.update(
            dt, baro_alt, est.vz, airspeed, h_dem,
            self.cfg.cruise_airspeed if v_dem is None else v_dem, self._pitch_limits(),
            hdot_dem=hdot_dem)

    # -- behaviours -------------------------------------------------------------------------
    def _ground(self, out: NavOutput, *_: object) -> None:
        out.roll = out.pitch = out.throttle = 0.0

    def _terminate(self, out: NavOutput, *_: object) -> None:
        # Flight termination: motor off, surfaces to their failsafe (neutral) positions.
        out.roll, out.pitch, out.throttle = 0.0, 0.0, 0.0

    def _loiter(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
                airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        if on_ground:
            out.roll = out.pitch = out.throttle = 0.0
            return
        if self.center is None and est.has_position:
            self.center = (est.x, est.y)  # position arrived after the mode change
        out.roll = self._loiter_roll(est, yaw, self.center, self.radius, self.direction)
        self._alt_speed(out, dt, est, baro_alt, airspeed, self.target_alt)

    def _rtl(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
             airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        if self.center is None and self.home is not None:
            self.center = (self.home[0], self.home[1])
        self._loiter(out, t, dt, est, baro_alt, airspeed, yaw, on_ground, ground_speed)
        if self.personality != "px4" or self.center is None or not est.has_position:
            return
        near = math.hypot(est.x - self.center[0], est.y - self.center[1]) < self.radius * 1.5
        home_alt = self.home[2] if self.home is not None else 0.0
        if near and self.stage == "":
            # PX4 loiters down to RTL_DESCEND_ALT over home (never climbs for it).
            self.stage = "descend"
            self.target_alt = min(self.target_alt, home_alt + self.p("RTL_DESCEND_ALT"))
        if self.stage == "descend" and abs(baro_alt - self.target_alt) < 3.0:
            self.stage = "wait"
            self._rtl_arrived_t = t
        delay = self.p("RTL_LAND_DELAY")
        if self._rtl_arrived_t is not None and delay >= 0 and t - self._rtl_arrived_t >= delay:
            self._switch("land", t, est, baro_alt, yaw, center=self.center)

    def _guided(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
                airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        if self.guided_wp is None and est.has_position:
            self.guided_wp = (est.x, est.y, self.target_alt)
        if self.guided_wp is not None:
            self.center = (self.guided_wp[0], self.guided_wp[1])
            self.target_alt = self.guided_wp[2]
        self._loiter(out, t, dt, est, baro_alt, airspeed, yaw, on_ground, ground_speed)
        fresh = self.guided_axes_fresh(t)
        if fresh["roll"]:
            out.roll = _clip(self._axis_v["roll"], -self._roll_limit(), self._roll_limit())
        if fresh["pitch"]:
            lo, hi = self._pitch_limits()
            out.pitch = _clip(self._axis_v["pitch"], lo, hi)
        if fresh["throttle"]:
            out.throttle = _clip(self._axis_v["throttle"], 0.0, 1.0)
        if any(fresh.values()):
            # Keep TECS from winding up against the companion's pitch and throttle.
            self.tecs.reset_integrators()

    def _offboard(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
                  airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        if t - self._offboard_t > self.p("COM_OF_LOSS_T"):
            action = int(self.p("COM_OBL_RC_ACT"))
            # 0-2 are taken as they are, RC or not (PX4 1.15/1.16; the module doc has the
            # source); out-of-range values fall to Position like fromOffboardLossActParam's
            # default.
            target, text = {
                1: ("altitude", "Altitude"), 2: ("stabilized", "Stabilized"),
                3: ("rtl", "Return"), 4: ("land", "Land"), 5: ("loiter", "Hold"),
                6: ("terminate", "Terminate"), 7: ("terminate", "Disarm"),
            }.get(action, ("position", "Position"))
            self._events.append(f"Failsafe activated: offboard lost, {text}")
            self._switch(target, t, est, baro_alt, yaw)
            if action == 7:
                out.disarm = True
            handler = {"rtl": self._rtl, "land": self._land, "loiter": self._loiter,
                       "terminate": self._terminate, "position": self._position,
                       "altitude": self._wings_level, "stabilized": self._wings_level}[target]
            handler(out, t, dt, est, baro_alt, airspeed, yaw, on_ground, ground_speed)
            return
        out.roll = _clip(self._axis_v["roll"], -self._roll_limit(), self._roll_limit())
        lo, hi = self._pitch_limits()
        out.pitch = _clip(self._axis_v["pitch"], lo, hi)
        out.throttle = _clip(self._axis_v["throttle"], 0.0, 1.0)
        self.tecs.reset_integrators()

    def _wings_level(self, out: NavOutput, t: float, dt: float, est: NavEstimate,
                     baro_alt: float, airspeed: float, yaw: float, on_ground: bool,
                     ground_speed: float) -> None:
        """Roll stick centred (wings level), pitch stick centred (altitude held)."""
        self._yaw_prev = yaw
        out.roll = 0.0
        self._alt_speed(out, dt, est, baro_alt, airspeed, self.target_alt)

    def _position(self, out: NavOutput, t: float, dt: float, est: NavEstimate,
                  baro_alt: float, airspeed: float, yaw: float, on_ground: bool,
                  ground_speed: float) -> None:
        """PX4 fixed-wing Position mode, sticks centred: heading hold on a straight line."""
        prev, self._yaw_prev = self._yaw_prev, yaw
        if self.hold_line is None and est.has_position and prev is not None:
            rate = abs(math.remainder(yaw - prev, math.tau)) / dt
            if rate < HDG_HOLD_YAWRATE:
                self.hold_line = (est.x, est.y, yaw)
        if self.hold_line is None:
            out.roll = 0.0  # wings level until the yaw settles
        else:
            x0, y0, psi = self.hold_line
            ex, ny = math.sin(psi), math.cos(psi)
            along = (est.x - x0) * ex + (est.y - y0) * ny
            # The line moves on with the aircraft (PX4 re-extends it 1000 m before its end).
            ax, ay = x0 + (along - HDG_HOLD_BACK_M) * ex, y0 + (along - HDG_HOLD_BACK_M) * ny
            bx, by = x0 + (along + HDG_HOLD_AHEAD_M) * ex, y0 + (along + HDG_HOLD_AHEAD_M) * ny
            lat = self.l1.waypoint(est.y, est.x, est.vy, est.vx, ay, ax, by, bx, yaw)
            out.roll = self._roll_from_acc(lat)
        self._alt_speed(out, dt, est, baro_alt, airspeed, self.target_alt)

    def _switch(self, behaviour: str, t: float, est: NavEstimate, baro_alt: float,
                yaw: float, center: tuple[float, float] | None = None) -> None:
        self.enter(behaviour, t, est, baro_alt, yaw, center=center)

    def _takeoff(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
                 airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        home_alt = self.home[2] if self.home is not None else 0.0
        if self.personality == "ardupilot":
            alt = self.p("TKOFF_ALT")
        else:
            alt = max(self.p("MIS_TAKEOFF_ALT"), self.p("FW_CLMBOUT_DIFF"))
        dist = self.p("TKOFF_DIST") if self.personality == "ardupilot" else 200.0
        if self.stage == "wait":
            if not est.has_position or (self.personality == "ardupilot" and self.home is None):
                # ArduPlane/mode_takeoff.cpp: no position and home -> throttle 0.
                out.roll = out.pitch = out.throttle = 0.0
                if not self._told_no_pos:
                    self._events.append("Takeoff: waiting for position")
                    self._told_no_pos = True
                return
            self._told_no_pos = False
            self._wp_relocked = False
            self._course = yaw
            self._start = (est.x, est.y, baro_alt)
            if on_ground:
                out.launch = True
                self._launched = True
                self.stage = "climb"
                if self.personality == "ardupilot":  # mode_takeoff.cpp's text
                    self._events.append(
                        f"Takeoff to {alt:.0f}m for {dist:.1f}m heading "
                        f"{math.degrees(yaw) % 360:.1f} deg")
                else:  # the land detector's event
                    self._events.append("Takeoff detected")
            elif baro_alt - home_alt >= alt:
                self._events.append("Above TKOFF alt - loitering")
                self.center = (est.x, est.y)
                self.stage = "loiter"
            else:
                self._events.append("Climbing to TKOFF alt then loitering")
                self.stage = "climb"
            sx, sy, _ = self._start
            if self.stage == "climb":
                self.center = (sx + dist * math.sin(self._course),
                               sy + dist * math.cos(self._course))
            self.target_alt = home_alt + alt
            if on_ground:
                out.roll, out.throttle = 0.0, 1.0
                out.pitch = math.radians(self.cfg.launch_pitch_deg)
                return
        if self.stage == "climb":
            assert self._start is not None
            sx, sy, sz = self._start
            climbed = baro_alt - sz
            gone = math.hypot(est.x - sx, est.y - sy) if est.has_position else 0.0
            lvl_alt = self.p("TKOFF_LVL_ALT") if self.personality == "ardupilot" else 10.0
            if not self._wp_relocked and (climbed >= lvl_alt or gone >= dist) and gone > 1.0:
                # mode_takeoff.cpp: past TKOFF_LVL_ALT the loiter point is put on the
                # bearing actually flown from the start (corrects a yaw error at launch).
                self._wp_relocked = True
                self._course = math.atan2(est.x - sx, est.y - sy)
                self.center = (sx + dist * math.sin(self._course),
                               sy + dist * math.cos(self._course))
            if baro_alt >= self.target_alt - 2.0 or gone >= dist:
                self._events.append("Takeoff complete")
                if self.personality == "px4":
                    # AUTO.TAKEOFF ends in Hold around the current position.
                    self._switch("loiter", t, est, baro_alt, yaw)
                    self.target_alt = home_alt + alt
                    self._loiter(out, t, dt, est, baro_alt, airspeed, yaw, on_ground,
                                 ground_speed)
                    return
                self.stage = "loiter"
            else:
                lvl = lvl_alt
                lim = math.radians(self.p("LEVEL_ROLL_LIMIT") if self.personality == "ardupilot"
                                   else 5.0)
                if climbed > lvl:
                    lim = self._roll_limit() * min(1.0, climbed / max(3 * lvl, 1.0))
                lat = self.l1.heading_hold(self._course, yaw, max(airspeed, 1.0))
                out.roll = self._roll_from_acc(lat, lim)
                top = math.radians(self.p("TKOFF_LVL_PITCH") if self.personality == "ardupilot"
                                   else 15.0)
                # Speed priority (TECS SPDWEIGHT 2 in take-off): pitch trades speed for climb.
                v_ref = self.cfg.min_airspeed + 3.0
                out.pitch = _clip(top + 0.06 * (airspeed - v_ref), math.radians(2.0), top)
                ap = self.personality == "ardupilot"
                out.throttle = self.p("TKOFF_THR_MAX") / 100.0 if ap else 1.0
                return
        # loiter at the take-off point (ArduPlane: still TAKEOFF mode)
        out.roll = self._loiter_roll(est, yaw, self.center, self.radius, self.direction)
        self._alt_speed(out, dt, est, baro_alt, airspeed, self.target_alt)

    # -- landing ----------------------------------------------------------------------------
    def _final_geometry(self) -> tuple[tuple[float, float], tuple[float, float],
                                       tuple[float, float]]:
        """(approach point A, aim point, far end) of the final leg, ENU."""
        assert self.home is not None
        hx, hy, _ = self.home
        s, c = math.sin(self.home_heading), math.cos(self.home_heading)
        d = self.cfg.approach_dist_m
        return (hx - d * s, hy - d * c), (hx, hy), (hx + 400.0 * s, hy + 400.0 * c)

    def _land(self, out: NavOutput, t: float, dt: float, est: NavEstimate, baro_alt: float,
              airspeed: float, yaw: float, on_ground: bool, ground_speed: float) -> None:
        cfg = self.cfg
        if on_ground:
            self.stage = "rollout"
            out.roll = out.pitch = out.throttle = 0.0
            return
        if self.personality == "px4":
            self._land_px4(out, dt, est, baro_alt, airspeed, yaw)
            return
        if self.home is None or not est.has_position:
            # Nowhere to go: land straight ahead (PX4 "Landing at current position").
            if self.home is None and est.has_position:
                self.set_home(est.x, est.y, 0.0, yaw)
            else:
                out.roll = 0.0
                self._alt_speed(out, dt, est, baro_alt, airspeed, baro_alt,
                                v_dem=cfg.land_airspeed, hdot_dem=-1.0)
                if baro_alt < self.p("LAND_FLARE_ALT" if self.personality == "ardupilot"
                                     else "FW_LND_FLALT"):
                    self._flare(out, dt, est, baro_alt, airspeed)
                return
        (ax, ay), (hx, hy), (fx, fy) = self._final_geometry()
        home_alt = self.home[2]
        s, c = math.sin(self.home_heading), math.cos(self.home_heading)
        along = (est.x - hx) * s + (est.y - hy) * c  # negative before the aim point
        cross = (est.x - hx) * c - (est.y - hy) * s
        flare_alt = self.p("LAND_FLARE_ALT" if self.personality == "ardupilot"
                           else "FW_LND_FLALT")
        if self.stage == "entry":
            heading_ok = abs(_wrap(yaw - self.home_heading)) < math.radians(40)
            on_final = (-cfg.approach_dist_m * 1.05 <= along < -150.0 and abs(cross) < 40.0
                        and heading_ok)
            if on_final or math.hypot(est.x - ax, est.y - ay) < 60.0:
                self.stage = "final"
                self._events.append("Landing approach")
            else:
                # Out to the approach point at the approach height.
                lat = self._to_point(est, yaw, ax, ay)
                out.roll = self._roll_from_acc(lat)
                self._alt_speed(out, dt, est, baro_alt, airspeed,
                                home_alt + cfg.approach_alt_m)
                return
        if self.stage == "final":
            lat = self.l1.waypoint(est.y, est.x, est.vy, est.vx, ay, ax, fy, fx, yaw)
            d_to_aim = max(0.0, -along)
            # Full bank on the final leg; gentle over the last stretch (LEVEL_ROLL_LIMIT-like).
            lim = self._roll_limit() if d_to_aim > 150.0 else math.radians(20.0)
            out.roll = self._roll_from_acc(lat, lim)
            lined_up = (abs(_wrap(yaw - self.home_heading)) < math.radians(40)
                        and abs(cross) < 40.0)
            if not lined_up and d_to_aim > 150.0:
                # The turn onto final, at the approach height and cruise airspeed; the glide
                # and the landing airspeed begin once lined up. This TECS has no load-factor
                # compensation (ArduPlane's TECS_RLL2THR, update_load_factor): at the full
                # roll limit and the landing airspeed the Aerosonde sank 27 m in this turn.
                out.roll = self._roll_from_acc(lat, min(lim, math.radians(
                    cfg.approach_turn_roll_deg)))
                self._alt_speed(out, dt, est, baro_alt, airspeed,
                                home_alt + cfg.approach_alt_m)
                return
            h_dem = home_alt + cfg.approach_alt_m * min(1.0, d_to_aim / cfg.approach_dist_m)
            gs = max(math.hypot(est.vx, est.vy), 5.0)
            slope_rate = -cfg.approach_alt_m / cfg.approach_dist_m * gs
            hdot_dem = _clip(slope_rate + cfg.k_height * (h_dem - baro_alt), -cfg.sink_max,
                             cfg.climb_max)
            self._alt_speed(out, dt, est, baro_alt, airspeed, h_dem, v_dem=cfg.land_airspeed,
                            hdot_dem=hdot_dem)
            if baro_alt - home_alt < flare_alt:
                self.stage = "flare"
                self._events.append("Flare")
            else:
                return
        # flare: throttle off, wings nearly level along the final line, hold a small sink.
        lat = self.l1.waypoint(est.y, est.x, est.vy, est.vx, ay, ax, fy, fx, yaw)
        out.roll = self._roll_from_acc(lat, math.radians(5.0))
        self._flare(out, dt, est, baro_alt, airspeed)

    def _land_px4(self, out: NavOutput, dt: float, est: NavEstimate, baro_alt: float,
                  airspeed: float, yaw: float) -> None:
        cfg = self.cfg
        ground = self.home[2] if self.home is not None else 0.0
        if self.center is None and est.has_position:
            self.center = (est.x, est.y)
        if self.stage == "corkscrew":
            out.roll = self._loiter_roll(est, yaw, self.center, self.radius, self.direction)
            sink = cfg.land_airspeed * math.tan(math.radians(self.p("FW_LND_ANG")))
            self._alt_speed(out, dt, est, baro_alt, airspeed, ground,
                            v_dem=cfg.land_airspeed, hdot_dem=-min(sink, cfg.sink_max))
            if baro_alt - ground < max(self.p("FW_LND_FLALT"), 3.0):
                self.stage = "flare"
                self._course = yaw
                self._events.append("Landing, flaring")
            return
        # flare: wings level on the heading it had, throttle off
        lat = self.l1.heading_hold(self._course, yaw, max(airspeed, 1.0))
        out.roll = self._roll_from_acc(lat, math.radians(5.0))
        self._flare(out, dt, est, baro_alt, airspeed)

    def _flare(self, out: NavOutput, dt: float, est: NavEstimate, baro_alt: float,
               airspeed: float) -> None:
        """Throttle off; pitch holds the flare sink rate alone (TECS SPDWEIGHT 0: the speed
        bleeds off as it will)."""
        v = max(airspeed, 5.0)
        err = self.cfg.flare_sink_mps - est.vz
        self._flare_i = _clip(self._flare_i + 0.1 * err * dt, -0.1, 0.1)
        pitch = (_trim_alpha(v) + math.asin(_clip(self.cfg.flare_sink_mps / v, -0.5, 0.5))
                 + 0.08 * err + self._flare_i)
        out.pitch = _clip(pitch, math.radians(-2.0), math.radians(12.0))
        out.throttle = 0.0

    def _to_point(self, est: NavEstimate, yaw: float, x: float, y: float) -> float:
        """L1 guidance straight at a point (AP_L1's track from here to it)."""
        if self._land_prev is None:
            self._land_prev = (est.x, est.y)
        px, py = self._land_prev
        return self.l1.waypoint(est.y, est.x, est.vy, est.vx, py, px, y, x, yaw)


class FlightStack:
    """FixedWing + NavEstimate + Navigator wired for one control step (the shim's helper).

    :meth:`control` runs the estimate's step, the navigator and hands the targets to the
    vehicle (launching it when asked); the caller then runs the physics substeps. GUIDED /
    OFFBOARD setpoints go to :meth:`Navigator.attitude_target`; nothing else is needed.
    """

    def __init__(self, fw: FixedWing, est: NavEstimate, nav: Navigator) -> None:
        self.fw = fw
        self.est = est
        self.nav = nav

    def control(self, t: float, baro_alt: float, armed: bool) -> NavOutput:
        fw = self.fw
        tr = fw.truth()
        gs = math.hypot(tr.vx, tr.vy)
        self.est.step(t, tr.airspeed, tr.yaw, baro_alt, on_ground=fw.on_ground, ground_speed=gs,
                      roll=tr.roll, pitch=tr.pitch)
        out = self.nav.update(t, self.est, baro_alt, tr.airspeed, tr.yaw, armed, fw.on_ground,
                              gs)
        if out.launch and fw.ground_state == "parked":
            fw.launch(self.nav.cfg.launch_speed, self.nav.cfg.launch_pitch_deg)
        fw.set_targets(out.roll, out.pitch, out.throttle)
        return out
