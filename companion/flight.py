"""The companion's per-step flight logic for a fixed-wing, and a hover holder for relays.

:class:`FixedWingCompanion` is fed decoded MAVLink messages. Each ATTITUDE stamped newer
than any before is one step (:mod:`companion.telemetry`: a real autopilot stamps its IMU
messages apart from it, jittered, and a link drops, repeats and reorders); the step takes
the IMU sample stamped nearest it if one is fresh (HIGHRES_IMU, SCALED_IMU or RAW_IMU),
else attitude and airspeed alone, and runs, in order: estimation
(:mod:`companion.estimator`), the fillet path manager (:mod:`companion.pathmanager`),
path following (:mod:`companion.pathfollow`) and the two PID loops plus the speed curve
(:mod:`companion.control`); it answers with one SET_ATTITUDE_TARGET stamped with the
ATTITUDE's ``time_boot_ms`` while the link lets it fly (``link.may_send``), and with the
lockstep acknowledgement always; then, if it has one, the vision pipeline
(:mod:`companion.vision`) runs on the same estimate. Without a mission it circles its
start point until :meth:`FixedWingCompanion.set_mission` hands it one (a ground-station
plan). It reads no wall clock and nothing from the simulator.

Where the estimate starts: on the ground (the autopilot says so), at rest at ``start``.
In the air, ``in_flight_start`` decides: ``"given"`` (the in-process missions, which place
the vehicle and its companion together) starts at ``start`` at the mission's speed;
``"autopilot"`` (the companion process, which may be a restart in flight: ``start`` is
then the runway, km from the vehicle) starts from the autopilot's own estimate
(LOCAL_POSITION_NED or GLOBAL_POSITION_INT, :func:`companion.extnav.autopilot_position`)
with the 1-σ :data:`AUTOPILOT_START_SIGMA_M` of dead reckoning, or from the first mesh fix
if that comes first. Until one of them has, the companion sends no external navigation (it
would drag the autopilot's estimate to ``start``), no attitude target, and runs no vision;
an autopilot that has reported no position for :data:`AUTOPILOT_POSITION_WAIT_S` is said
so in one line. The same holds after a telemetry gap of more than
:data:`REINIT_GAP_S` in flight (the link lost and back): its own estimate has only
predicted across the gap, the autopilot's has dead-reckoned through it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import msgspec
import numpy as np

from albatross.config import ConfigError, check_range, load_toml
from companion.control import LateralController, LongitudinalController
from companion.estimator import AltitudeFilter, HorizontalKF, ImuAcceleration, fix_usable
from companion.extnav import AutopilotPosition, autopilot_position
from companion.fixes import FixSource
from companion.link import AutopilotLink
from companion.pathfollow import follow_orbit, follow_straight_line
from companion.pathmanager import FilletPathManager, Line
from companion.telemetry import (
    IMU_KINDS,
    AirData,
    AttitudeSteps,
    ImuSample,
    ImuStore,
    drain_stale,
    imu_sample,
)
from companion.vehicle import VehicleConfig

if TYPE_CHECKING:
    from companion.vision import VisionPipeline

__all__ = ["Mission", "MissionFile", "load_mission", "rectangle_mission", "hold_mission",
           "StepRecord",
           "FixedWingCompanion", "HoverCompanion"]


#: Longest ΔT the PID loops and the complementary filters integrate over in one step [s]
#: (after a telemetry gap); the Kalman filter predicts across the whole gap.
MAX_CONTROL_DT_S = 0.25
#: 1-σ of the airspeed-along-heading velocity pseudo-measurement without an IMU [m/s]: the
#: unknown wind and sideslip.
AIRSPEED_VEL_SIGMA = 1.5
#: σ of the zero-velocity update while disarmed on the ground [m/s].
ZUPT_SIGMA = 0.05
#: How long [s] a companion that was not told waits for the autopilot to say whether it is
#: on the ground before it assumes flight.
START_WAIT_S = 3.0
#: Without an IMU, the time constant [s] with which the altitude filter's climb rate
#: follows the autopilot's (VFR_HUD ``climb``).
CLIMB_TAU_S = 0.5
#: 1-σ [m] of the autopilot's own estimate when a companion starts from it in flight: it
#: has dead-reckoned since its last external navigation, for as long as the companion was
#: down (a restart: seconds; unknown to the new one). The shim's dead reckoning stays within
#: 20 m for a minute (tests/test_companion_loss.py); 30 m covers that, and lets the mesh
#: agent's 6-σ gate take the first fixes that pull it in.
AUTOPILOT_START_SIGMA_M = 30.0
#: 1-σ [m/s] of its velocity (ground velocity from the same message; the wind is in it).
AUTOPILOT_START_VEL_SIGMA = 3.0
#: The autopilot's position is fresh for a start this long after its stamp [s] (both
#: autopilots stream it at >= 1 Hz; the companion asks for 2 Hz).
AUTOPILOT_POSITION_FRESH_S = 2.0
#: How long [s] a companion starting in flight waits for the autopilot's position before it
#: says, once, that it has none (it waits on for a mesh fix, its extnav off).
AUTOPILOT_POSITION_WAIT_S = 5.0
#: 1-σ [m] of the estimate while it waits: none at all (the first mesh fix is taken whole,
#: and the agent's gate lets any through).
UNKNOWN_POSITION_SIGMA_M = 1e4
#: A telemetry gap longer than this in flight [s] (the link lost and back, a frozen
#: companion) starts the estimate again as a start in flight does: the link's loss timeout.
REINIT_GAP_S = 2.0

log = logging.getLogger(__name__)

#: Where an estimate started in flight comes from (see the module docstring).
InFlightStart = Literal["given", "autopilot"]


@dataclass(frozen=True)
class Mission:
    """Waypoints (ENU x, y, altitude) to fly at ``speed``; ``laps`` circuits if closed."""

    waypoints: tuple[tuple[float, float, float], ...]
    closed: bool = False
    laps: int = 1
    speed: float = 25.0
    #: Fillet radius the plan was made for; None: the vehicle's V²/(g tan φ_turn).
    radius: float | None = None

    @classmethod
    def from_points(cls, points: Sequence[Sequence[float]], **kw: Any) -> Mission:
        return cls(tuple((float(p[0]), float(p[1]), float(p[2])) for p in points), **kw)


@dataclass(frozen=True)
class StepRecord:
    t: float
    x: float
    y: float
    h: float
    vx: float
    vy: float
    roll_c: float
    pitch_c: float
    thrust: float
    segment: str
    index: int
    fix: bool


class FixedWingCompanion:
    def __init__(
        self,
        config: VehicleConfig,
        link: AutopilotLink,
        mission: Mission | None,
        start: tuple[float, float, float],
        fix_source: FixSource | None = None,
        vision: VisionPipeline | None = None,
        loiter_speed: float = 25.0,
        loiter_altitude: float = 100.0,
        on_ground: bool | None = None,
        in_flight_start: InFlightStart = "given",
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        if in_flight_start not in ("given", "autopilot"):
            raise ValueError(f"in_flight_start {in_flight_start!r} is neither 'given' nor "
                             "'autopilot'")
        self.config = config
        self.link = link
        self.fix_source = fix_source
        self.vision = vision
        x0, y0, heading0 = start
        v0 = mission.speed if mission is not None else loiter_speed
        est = config.estimator
        # On the runway it is still; in the air it flies at its speed along its heading.
        # None: the autopilot says which (see step()); until then it is not estimated.
        self._start_known = on_ground is not None
        self.in_flight_start: InFlightStart = in_flight_start
        self.on_event = on_event
        #: where the estimate was started from: "start" (the given one), "autopilot",
        #: "fix" (a mesh fix); None while a start in flight waits for one of them
        self.nav_source: str | None = "start"
        #: the autopilot's own estimate, newest (read only for a start in flight)
        self.autopilot_position: AutopilotPosition | None = None
        self._origin = getattr(link, "origin", None)
        self._pending_since: float | None = None
        self._said_no_position = False
        self._start_xy = (x0, y0)
        v_start = 0.0 if on_ground else v0
        self.kf = HorizontalKF(x0, y0, v_start * math.sin(heading0),
                               v_start * math.cos(heading0),
                               pos_sigma0=5.0, jerk_psd=est.jerk_psd,
                               accel_sigma=est.accel_sigma)
        if on_ground is False and in_flight_start == "autopilot":
            self._await_position(None)  # told it flies: from the autopilot's estimate
        self.alt = AltitudeFilter(omega=est.baro_crossover_rad_s)
        self.acc = ImuAcceleration(est.accel_lowpass_tau_s)
        lat, lon = config.lateral, config.longitudinal
        self.lateral = LateralController(lat.kp, lat.ki, math.radians(lat.bank_limit_deg))
        self.longitudinal = LongitudinalController(
            lon.kp, lon.ki, lon.kd, math.radians(lon.pitch_limit_deg),
            math.radians(lon.theta_trim_deg))
        self.curve = config.speed_curve()
        self.chi_inf = math.radians(config.path.chi_inf_deg)
        self.attitudes = AttitudeSteps()
        self.imu = ImuStore()
        self.air = AirData()
        #: The IMU sample the last step used (None: it had none, see :meth:`step`).
        self.last_imu: ImuSample | None = None
        self.imu_steps = 0  #: steps that had an IMU sample
        self._last_target: tuple[int, float, float, float, float] | None = None
        self._t_prev: float | None = None
        self._t_first: float | None = None
        self.t = 0.0
        self.history: list[StepRecord] = []
        self.steps = 0
        #: Fixed propeller command instead of the speed curve (calibration trials).
        self.thrust_override: float | None = None
        self.mission: Mission | None = None
        self.path: FilletPathManager | None = None
        self.speed = v0
        # Loiter circle before a mission: radius R, the start point on it, turning right.
        r = config.turn_radius(v0)
        self._loiter = (np.array([x0 + r * math.cos(heading0), y0 - r * math.sin(heading0)]),
                        r, loiter_altitude)
        if mission is not None:
            self.set_mission(mission)

    def set_mission(self, mission: Mission) -> None:
        """Fly ``mission`` from now on (from its first waypoint, fillets at its radius)."""
        self.mission = mission
        self.speed = mission.speed
        self.radius = mission.radius or self.config.turn_radius(mission.speed)
        self.path = FilletPathManager(mission.waypoints, self.radius, mission.closed,
                                      self.config.turn_lead(mission.speed, self.radius))

    def hold_at_last_waypoint(self, radius: float) -> None:
        """Once the plan is flown: circle a square around its last waypoint
        (:func:`hold_mission`) at the mission's speed."""
        assert self.mission is not None
        wx, wy, wz = self.mission.waypoints[-1]
        self.set_mission(hold_mission(wx, wy, wz, self.mission.speed, radius))

    @property
    def pos_std(self) -> float:
        """1-σ horizontal uncertainty of the estimate along its worst axis [m]: the square
        root of the position covariance's larger eigenvalue (what a State and a detection
        report)."""
        return math.sqrt(float(np.max(np.linalg.eigvalsh(self.kf.position_cov))))

    @property
    def altitude(self) -> float:
        """The barometric altitude estimate [m]; before its first one, the altitude the
        vehicle was told to loiter at."""
        return self.alt.h if self.alt.h is not None else self._loiter[2]

    @property
    def finished(self) -> bool:
        if self.mission is None or self.path is None:
            return False
        if self.mission.closed:
            return self.path.laps >= self.mission.laps
        return self.path.finished

    def process(self, msgs: Sequence[Any]) -> None:
        """Take in a batch of decoded MAVLink messages; one step per new ATTITUDE.

        Each ATTITUDE stamped newer than any before is stepped once, at the end of the
        batch or when the next new one arrives (:class:`~companion.telemetry.AttitudeSteps`),
        with the IMU sample nearest its stamp; repeats and older stamps are not stepped.
        """
        for m in drain_stale(msgs):  # a frozen companion steps on the present only
            if not self.link.handle(m):
                continue  # another system's or component's, or addressed to someone else
            mtype = m.get_type()
            if mtype == "ATTITUDE":
                due, repeat = self.attitudes.offer(m)
                if due is not None:
                    self.step(*due)
                if repeat:
                    self._answer_again(int(m.time_boot_ms))
            elif mtype in IMU_KINDS:
                sample = imu_sample(m, self.attitudes.now_s)
                if sample is not None:
                    self.imu.add(sample)
            elif mtype in ("VFR_HUD", "SCALED_PRESSURE"):
                self.air.handle(m, self.attitudes.now_s)
            elif (mtype in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")
                  and self.in_flight_start == "autopilot" and self._origin is not None):
                ap = autopilot_position(m, self._origin)
                if ap is not None and (mtype == "LOCAL_POSITION_NED"
                                       or self.autopilot_position is None
                                       or self.autopilot_position.source != "LOCAL_POSITION_NED"
                                       or ap.t - self.autopilot_position.t > 1.0):
                    # The EKF's own frame is preferred while it comes (no projection).
                    self.autopilot_position = ap
        due = self.attitudes.take()
        if due is not None:
            self.step(*due)

    def step(self, att: Any, t: float | None = None) -> None:
        """One control step on the ATTITUDE ``att`` at companion time ``t`` (by default its
        stamp): estimation always; the attitude target only while the link lets the
        companion fly (``link.may_send``); the lockstep answer in any case."""
        if t is None:
            t = att.time_boot_ms / 1000.0
        t_att = att.time_boot_ms / 1000.0  # the autopilot's own clock, as its IMU stamps
        if not self._start_known and not self._learn_start(t):
            self.link.lockstep_ack(int(att.time_boot_ms))
            self.link.service()
            return
        imu = self.imu.for_step(t_att)
        # Round to the µs so a steady stream keeps one ΔT (and one F_k, Q) for the filter.
        dt = 0.04 if self._t_prev is None else max(round(t - self._t_prev, 6), 1e-3)
        # After a telemetry gap the filter predicts across all of it, but the PID
        # integrators and the complementary filters must not take one giant Euler step.
        dt_c = min(dt, MAX_CONTROL_DT_S)
        self._t_prev = t
        self.t = t
        self.steps += 1
        roll, pitch, yaw = att.roll, att.pitch, att.yaw
        if (dt > REINIT_GAP_S and self.in_flight_start == "autopilot"
                and self.nav_source is not None and self.link.in_air is not False):
            self._say(f"telemetry gap of {dt:.1f} s in flight at t={t:.1f} s: the estimate "
                      "starts again from the autopilot's, external navigation off until then")
            self._await_position(t)
        # Estimation. (Waiting for a start in flight there is nothing to predict: the
        # uncertainty stays UNKNOWN_POSITION_SIGMA_M, which a State can carry, however long.)
        if self.nav_source is not None:
            self.kf.predict(dt)
        fix = self.fix_source.poll(t) if self.fix_source is not None else None
        if self.nav_source is None:
            fix = self._start_in_flight(t, t_att, fix, yaw)
            if self.nav_source is None:
                # Nothing to fly or tell the autopilot on: its own estimate stays its own.
                self.lateral.reset()
                self.longitudinal.reset()
                self._last_target = None
                self.link.lockstep_ack(int(att.time_boot_ms))
                self.link.service()
                return
        if imu is not None:
            self.imu_steps += 1
            a_w, a_f = self.acc.update(imu.acc, roll, pitch, yaw, dt_c)
            a_xy: np.ndarray | None = a_f[:2]
            a_up = float(a_w[2])
            h_baro = imu.pressure_alt if imu.pressure_alt is not None else self.air.altitude(t_att)
        else:
            # No IMU: attitude and airspeed. The paper's no-wind simplification again:
            # the velocity is the airspeed along the heading, wind inside its sigma.
            a_xy, a_up, h_baro = None, 0.0, self.air.altitude(t_att)
            # Nor a vertical acceleration: the barometer alone gives ĥ̇ seconds late, and
            # the pitch loop's damping on it turns into a ±3 m phugoid. The autopilot's
            # own climb rate (VFR_HUD) pulls ĥ̇ instead, within CLIMB_TAU_S.
            climb = self.air.climb(t_att)
            if climb is not None:
                a_up = (climb - self.alt.h_dot) / CLIMB_TAU_S
            v_air = self.air.airspeed(t_att)
            if v_air is not None:
                self.kf.update_velocity(
                    np.array([v_air * math.sin(yaw), v_air * math.cos(yaw)]), AIRSPEED_VEL_SIGMA)
        if fix is not None:
            self.kf.update_fix(fix, a_xy)
        elif a_xy is not None:
            self.kf.update_acceleration(a_xy)
        if self.link.in_air is False and not self.link.armed:
            # Disarmed on the ground it is not moving: a zero-velocity update keeps the
            # estimate (and the external navigation the autopilot arms on) still.
            self.kf.update_velocity(np.zeros(2), ZUPT_SIGMA)
        if h_baro is not None:
            h = self.alt.update(h_baro, a_up, dt_c)
        else:
            h = self.altitude
        self.last_imu = imu
        x, y = self.kf.position
        vx, vy = self.kf.velocity
        # The autopilot's position source in a GNSS-denied area, whoever flies: its own
        # loiter, return and landing need it most when the companion does not.
        if self.link.external_nav_due(t_att):  # pos_std is an eigen-decomposition
            self.link.send_external_nav((x, y, h), (vx, vy, self.alt.h_dot),
                                        (roll, pitch, yaw), self.pos_std, stamp_s=t_att)
        # Guidance: course = heading (paper's no-wind simplification).
        chi = yaw
        g = self.config.path
        if self.path is None:
            c, r, alt = self._loiter
            cmd = follow_orbit(np.array([c[0], c[1], alt]), r, 1, x, y, chi, g.k_orbit,
                               self.speed)
            state, index = "loiter", -1
        else:
            seg = self.path.update(x, y)
            if isinstance(seg, Line):
                cmd = follow_straight_line(seg.r, seg.q, x, y, chi, self.chi_inf, g.k_path)
            else:
                cmd = follow_orbit(seg.c, seg.rho, seg.lam, x, y, chi, g.k_orbit, self.speed)
            state, index = self.path.segment_id()
        roll_c = self.lateral.update(cmd.chi_c, chi, dt_c, cmd.phi_ff)
        pitch_c = self.longitudinal.update(cmd.h_c, h, self.alt.h_dot, dt_c, roll)
        n = 1.0 / max(math.cos(roll), 0.3)
        if self.thrust_override is not None:
            thrust = self.thrust_override
        else:
            thrust = (self.curve.command_for(self.speed)
                      + self.config.speed.k_turn * (n - 1))
        stamp = int(att.time_boot_ms)
        if self.link.may_send:
            self.link.send_attitude_target(stamp, roll_c, pitch_c, yaw, thrust)
            self._last_target = (stamp, roll_c, pitch_c, yaw, thrust)
        else:
            # The autopilot (or the pilot) flies: the loops follow along without
            # integrating, so that taking control again starts them clean.
            self.lateral.reset()
            self.longitudinal.reset()
            self._last_target = None
        self.link.lockstep_ack(stamp)
        self.link.service()
        self.history.append(StepRecord(t, x, y, h, vx, vy, roll_c, pitch_c, thrust, state,
                                       index, fix is not None))
        if self.vision is not None:
            self.vision.step(t, np.array([x, y, h]), roll, pitch, yaw)

    def _learn_start(self, t: float) -> bool:
        """Whether it is on the runway or flying, from the autopilot (ArduPilot's HEARTBEAT
        state, EXTENDED_SYS_STATE), before the first estimation step: at rest on the ground,
        else at its speed; unknown after START_WAIT_S, flying (a companion restarted in
        flight must not stop its estimate). Flying, ``in_flight_start`` "autopilot" then
        waits for the autopilot's estimate or a mesh fix (:meth:`_start_in_flight`). False
        while it waits."""
        if self._t_first is None:
            self._t_first = t
        in_air = self.link.in_air
        if in_air is None and t - self._t_first < START_WAIT_S:
            return False
        if in_air is False:
            self.kf.at_rest()
        elif self.in_flight_start == "autopilot":
            self._await_position(t)
        self._start_known = True
        return True

    def _await_position(self, t: float | None) -> None:
        """A start in flight: no estimate until the autopilot's or a mesh fix gives one."""
        self.nav_source = None
        self._pending_since = t
        self._said_no_position = False
        x, y = self.kf.position if self._start_known else self._start_xy
        self.kf.restart(x, y, 0.0, 0.0, UNKNOWN_POSITION_SIGMA_M, AUTOPILOT_START_VEL_SIGMA)

    def _start_in_flight(self, t: float, t_att: float, fix: Any, yaw: float) -> Any:
        """Start the estimate from the autopilot's own (fresh) or from a usable mesh fix,
        whichever is there first; the fix to apply this step (a mesh fix that starts it
        becomes a ``reset`` one, at the airspeed along the heading)."""
        ap = self.autopilot_position
        if ap is not None and -1.0 <= t_att - ap.t <= AUTOPILOT_POSITION_FRESH_S:
            age = max(t_att - ap.t, 0.0)
            x, y = ap.x + ap.vx * age, ap.y + ap.vy * age
            self.kf.restart(x, y, ap.vx, ap.vy, AUTOPILOT_START_SIGMA_M,
                            AUTOPILOT_START_VEL_SIGMA)
            self.nav_source = "autopilot"
            self._say(f"in flight at t={t:.1f} s: estimate started from the autopilot's "
                      f"({ap.source}) at ({x:.0f}, {y:.0f}), sigma "
                      f"{AUTOPILOT_START_SIGMA_M:g} m")
            return fix
        if fix is not None and fix_usable(fix):
            v = self.air.airspeed(t_att) or self.speed
            fix = replace(fix, reset=True, vx=v * math.sin(yaw), vy=v * math.cos(yaw))
            self.nav_source = "fix"
            self._say(f"in flight at t={t:.1f} s: estimate started from a mesh fix at "
                      f"({fix.x:.0f}, {fix.y:.0f})")
            return fix
        if self._pending_since is None:
            self._pending_since = t
        if not self._said_no_position and t - self._pending_since >= AUTOPILOT_POSITION_WAIT_S:
            self._said_no_position = True
            self._say(f"in flight at t={t:.1f} s: the autopilot has reported no position for "
                      f"{AUTOPILOT_POSITION_WAIT_S:g} s; external navigation stays off until "
                      "a mesh fix")
        return None

    def _say(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)
        else:
            log.warning("%s", text)

    def _answer_again(self, stamp: int) -> None:
        """A lockstep autopilot resends a step whose answer it did not get: answer it
        again (the lockstep value, or the same target once more), without a step."""
        if self.link.lockstep_ack(stamp):
            return
        if self._last_target is not None and self._last_target[0] == stamp:
            self.link.send_attitude_target(*self._last_target)


class HoverCompanion:
    """Relay/anchor companion: streams its position set-point every autopilot step.

    ``on_step(t)`` runs the role's other duties (the mesh agent) once per step. A move
    (:meth:`move_to`) is flown straight at ``speed_mps`` after accelerating at
    ``accel_mps2``; :meth:`believed` is where the vehicle then thinks it is (there is no
    position fix of its own: it hovers where it was sent, and in transit follows that
    straight-line profile).
    """

    def __init__(self, link: AutopilotLink, target: tuple[float, float, float],
                 on_step: Callable[[float], None] | None = None, speed_mps: float = 10.0,
                 accel_mps2: float = 3.0) -> None:
        if speed_mps <= 0 or accel_mps2 <= 0:
            raise ValueError("a hover vehicle's speed and acceleration must be positive")
        self.link = link
        self.target = target
        self.on_step = on_step
        self.speed = speed_mps
        self.accel = accel_mps2
        self.t = 0.0
        self.steps = 0
        self._from = target
        self._t0 = 0.0
        self._transit_s = 0.0  #: the current move's transit time, from _t0
        self.attitudes = AttitudeSteps()

    def move_to(self, xyz: tuple[float, float, float]) -> float:
        """Head for ``xyz`` from where it believes it is now; returns the transit time [s]:
        cruise, plus 5 s to accelerate and settle.

        The same target again (the ground station repeats each relay order, the radio may
        lose one) changes nothing: the autopilot flies on toward it, so the believed
        profile goes on too (restarted from rest it would lag the vehicle by up to
        ``speed² / 2·accel``, and the relay would announce itself where it is not); the
        time left of the transit is returned."""
        target = (float(xyz[0]), float(xyz[1]), float(xyz[2]))
        if math.dist(target, self.target) < 1e-3:
            return max(self._t0 + self._transit_s - self.t, 0.0)
        self._from = self.believed(self.t)
        self._t0 = self.t
        self.target = target
        self._transit_s = math.dist(self._from, self.target) / self.speed + 5.0
        return self._transit_s

    @property
    def position(self) -> tuple[float, float, float]:
        """Where it believes it is now (:meth:`believed` at its autopilot time)."""
        return self.believed(self.t)

    def believed(self, t: float) -> tuple[float, float, float]:
        """The position it believes it has at ``t``: along the straight line of the last
        move, at the distance of a rest-to-cruise profile, the target once reached."""
        d = math.dist(self._from, self.target)
        dt = max(t - self._t0, 0.0)
        t_acc = self.speed / self.accel
        run = (0.5 * self.accel * dt * dt if dt < t_acc
               else self.speed * dt - 0.5 * self.speed * t_acc)
        if d < 1e-9 or run >= d:
            return self.target
        f = run / d
        a, b = self._from, self.target
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))

    def process(self, msgs: Sequence[Any]) -> None:
        """One step per new ATTITUDE (the copter shim's and ArduCopter's step), as
        :meth:`FixedWingCompanion.process`: repeats and older stamps are not stepped."""
        for m in drain_stale(msgs):
            if not self.link.handle(m):
                continue
            if m.get_type() == "ATTITUDE":
                due, repeat = self.attitudes.offer(m)
                if due is not None:
                    self._step(*due)
                if repeat and not self.link.lockstep_ack(int(m.time_boot_ms)):
                    self.link.send_position_target(int(m.time_boot_ms), *self.target)
        due = self.attitudes.take()
        if due is not None:
            self._step(*due)

    def _step(self, att: Any, t: float) -> None:
        self.t = t
        self.steps += 1
        stamp = int(att.time_boot_ms)
        self.link.send_position_target(stamp, *self.target)  # nothing unless link.may_send
        self.link.lockstep_ack(stamp)
        self.link.service()
        if self.on_step is not None:
            self.on_step(self.t)


class MissionFile(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """TOML form of a :class:`Mission`."""

    waypoints: list[tuple[float, float, float]]
    speed: float = 25.0
    closed: bool = False
    laps: int = 1


def hold_mission(x: float, y: float, alt: float, speed: float, radius: float) -> Mission:
    """A closed square around a point: where a fixed-wing waits once its plan is flown."""
    a = 2.5 * radius
    pts = [(x - a, y - a, alt), (x - a, y + a, alt), (x + a, y + a, alt), (x + a, y - a, alt)]
    # Fillets of the radius the square is sized for (leaving 3R of straight per side),
    # not the vehicle's default turn radius, which may be larger than the square allows.
    return Mission.from_points(pts, closed=True, laps=10**6, speed=speed, radius=radius)


def load_mission(path: str | Path) -> Mission:
    src = str(path)
    mf = load_toml(path, MissionFile)
    if len(mf.waypoints) < 2:
        raise ConfigError(f"{src}: `waypoints` needs at least two points")
    check_range(src, "speed", mf.speed, 10.0, 40.0)
    check_range(src, "laps", mf.laps, 1, 1000)
    return Mission.from_points(mf.waypoints, closed=mf.closed, laps=mf.laps, speed=mf.speed)


def rectangle_mission(length: float = 2000.0, width: float = 300.0, altitude: float = 100.0,
                      speed: float = 25.0, origin: tuple[float, float] = (0.0, 100.0),
                      laps: int = 1) -> Mission:
    """The slice's test pattern: a closed rectangle, first leg due north from ``origin``."""
    x0, y0 = origin
    pts = [(x0, y0, altitude), (x0, y0 + length, altitude), (x0 + width, y0 + length, altitude),
           (x0 + width, y0, altitude)]
    return Mission.from_points(pts, closed=True, laps=laps, speed=speed)
