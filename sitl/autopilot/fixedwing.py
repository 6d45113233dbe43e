"""JSBSim-backed fixed-wing vehicle: the Aerosonde flown by the shim's attitude loop.

The vehicle takes roll and pitch targets plus a normalised propeller command (the
motor voltage fraction, so steady propeller speed rises with it), runs the inner
attitude loop of :mod:`sitl.autopilot.attitude` at the physics rate and exposes truth (for the
world log only) and noisy IMU/barometer samples (for the autopilot's MAVLink stream).

Ground handling. The Aerosonde model has no wheels, only three STRUCTURE contacts, so a
runway take-off roll cannot be flown; real Aerosonde-class aircraft are catapult-launched
and belly-land. The vehicle therefore has three ground states (:attr:`FixedWing.ground_state`):

* ``"air"``: JSBSim integrates as before (the only state of an airborne start, whose
  figures must not move);
* ``"parked"``: on the runway at altitude 0, not moving; **JSBSim is not integrated**
  (:meth:`FixedWing.step` only advances the clock), so a disarmed aircraft cannot creep or
  bounce on its structure springs;
* ``"sliding"``: after touchdown (CG below :data:`TOUCHDOWN_AGL_M`), a kinematic belly slide
  along the touchdown track with Coulomb friction (the contacts' dynamic friction 0.5), wings
  level, altitude 0, ending ``"parked"``; JSBSim's spring contacts are not used because they
  bounce and cartwheel a belly-lander at 100 Hz.

:meth:`FixedWing.launch` is the catapult: JSBSim is re-initialised just above the runway at
flying speed along the parked heading (the launch stroke itself is not modelled).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import jsbsim
import msgspec
import numpy as np

from sitl.autopilot.attitude import AttitudeController, AttitudeGains
from sitl.autopilot.geodesy import LocalFrame
from sitl.autopilot.sensors import (
    BaroModel,
    BaroNoise,
    ImuModel,
    ImuNoise,
    pressure_at_altitude,
)
from sitl.autopilot.truth import VehicleTruth

__all__ = ["JSBSIM_ROOT", "FixedWingInit", "FixedWingConfig", "FixedWing", "GroundState",
           "TOUCHDOWN_AGL_M"]

JSBSIM_ROOT = Path(__file__).with_name("jsbsim")
jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
FT = 0.3048
PSF_TO_PA = 47.880258888889
G0 = 9.80665
#: CG height above the runway at which the belly touches (the STRUCTURE contacts sit 0.1 to
#: 0.15 m below the reference point; a little margin for the fuselage) [m].
TOUCHDOWN_AGL_M = 0.3
#: Dynamic friction of the belly on the runway (the contacts' ``dynamic_friction``).
SLIDE_FRICTION = 0.5
#: CG height at the catapult's release [m].
LAUNCH_HEIGHT_M = 1.5
GroundState = Literal["air", "parked", "sliding"]


class FixedWingInit(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Initial state: in flight over the runway (ENU metres, heading from north)."""

    x: float = 0.0
    y: float = 0.0
    altitude_m: float = 100.0
    heading_deg: float = 0.0
    speed_mps: float = 25.0
    throttle: float = 0.55


class FixedWingConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    aircraft: str = "aerosonde"
    dt: float = 0.01
    origin_lat_deg: float = 24.4
    origin_lon_deg: float = 54.4
    wind_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    init: FixedWingInit = FixedWingInit()
    imu: ImuNoise = ImuNoise()
    baro: BaroNoise = BaroNoise()


def _trim_alpha(speed: float, rho: float = 1.213) -> float:
    """Angle of attack for level flight: CL0 + CLα α = m g / (q̄ S) (Aerosonde)."""
    cl = 11.0 * G0 / (0.5 * rho * speed * speed * 0.55)
    return (cl - 0.23) / 5.61


class FixedWing:
    """One Aerosonde in JSBSim with the shim's attitude loop and sensor models."""

    def __init__(self, config: FixedWingConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.frame = LocalFrame(config.origin_lat_deg, config.origin_lon_deg)
        fdm = jsbsim.FGFDMExec(str(JSBSIM_ROOT), None)
        fdm.set_debug_level(0)
        fdm.set_aircraft_path("aircraft")
        fdm.set_engine_path("engine")
        fdm.set_systems_path("systems")
        if not fdm.load_model(config.aircraft):
            raise ValueError(f"aircraft `{config.aircraft}` not found under {JSBSIM_ROOT}")
        fdm.set_dt(config.dt)
        self._fdm = fdm
        self.attitude = AttitudeController(AttitudeGains())
        self.imu = ImuModel(config.imu, rng)
        self.baro = BaroModel(config.baro, rng)
        self.roll_cmd = 0.0
        self.pitch_cmd = 0.0
        self.throttle_cmd = config.init.throttle
        self.ground_state: GroundState = "air"
        # While JSBSim is not integrated (parked, sliding) the clock runs on here.
        self._t_offset = 0.0
        self._gx = self._gy = 0.0
        self._gheading = 0.0  # [rad]
        self._gspeed = 0.0
        self._init_state(config.init)

    def _init_state(self, init: FixedWingInit) -> None:
        fdm = self._fdm
        lat, lon = self.frame.to_geodetic_deg(init.x, init.y)
        alpha = _trim_alpha(init.speed_mps)
        fdm["ic/lat-geod-deg"] = lat
        fdm["ic/long-gc-deg"] = lon
        fdm["ic/h-sl-ft"] = init.altitude_m / FT
        fdm["ic/psi-true-deg"] = init.heading_deg
        fdm["ic/u-fps"] = init.speed_mps * math.cos(alpha) / FT
        fdm["ic/w-fps"] = init.speed_mps * math.sin(alpha) / FT
        fdm["ic/theta-rad"] = alpha
        if not fdm.run_ic():
            raise RuntimeError("JSBSim initial conditions failed")
        self._set_wind()
        fdm["propulsion/set-running"] = -1
        # A trim guess from the Aerosonde's derivatives (level flight at the initial
        # speed); the attitude loop's integrator removes what is left within seconds.
        # Spin the propeller up to its steady speed before the first step.
        fdm["propulsion/engine/propeller-rpm"] = 4600.0
        fdm["fcs/throttle-cmd-norm"] = self.throttle_cmd
        self.pitch_cmd = alpha
        # Seed the pitch integrator with the elevator trim: Cm0 + Cmα α + Cmδe δe = 0.
        de_trim = (0.0135 - 2.74 * alpha) / 0.99
        self.attitude._pitch_integral = -de_trim
        fdm["ap/elevator-cmd-rad"] = de_trim
        fdm["fcs/elevator-pos-rad"] = de_trim

    def _set_wind(self) -> None:
        # After run_ic: JSBSim's initial conditions reset the atmosphere's wind to zero.
        fdm = self._fdm
        we, wn, wu = self.config.wind_enu_mps
        fdm["atmosphere/wind-north-fps"] = wn / FT
        fdm["atmosphere/wind-east-fps"] = we / FT
        fdm["atmosphere/wind-down-fps"] = -wu / FT

    # -- commands ---------------------------------------------------------------------------
    def set_targets(self, roll: float, pitch: float, throttle: float) -> None:
        self.roll_cmd = float(roll)
        self.pitch_cmd = float(pitch)
        self.throttle_cmd = min(max(float(throttle), 0.0), 1.0)

    # -- ground -----------------------------------------------------------------------------
    @property
    def on_ground(self) -> bool:
        return self.ground_state != "air"

    def park(self, x: float | None = None, y: float | None = None,
             heading_deg: float | None = None) -> None:
        """Put the aircraft on the runway, at rest (default: the initial x, y and heading)."""
        init = self.config.init
        self._gx = init.x if x is None else float(x)
        self._gy = init.y if y is None else float(y)
        self._gheading = math.radians(init.heading_deg if heading_deg is None else heading_deg)
        self._gspeed = 0.0
        self.ground_state = "parked"
        self.attitude.reset()

    def launch(self, speed_mps: float = 22.0, pitch_deg: float = 8.0) -> None:
        """Catapult launch from the parked pose: flying speed along the heading, in the air.

        JSBSim is re-initialised :data:`LAUNCH_HEIGHT_M` above the runway with the body
        pitched ``pitch_deg`` and the velocity along the body axis at the trim angle of
        attack, which is what a rail launcher gives at release.
        """
        if self.ground_state != "parked":
            raise RuntimeError("launch needs the aircraft parked on the runway")
        fdm = self._fdm
        lat, lon = self.frame.to_geodetic_deg(self._gx, self._gy)
        alpha = _trim_alpha(speed_mps)
        t_before = self.t
        fdm["ic/lat-geod-deg"] = lat
        fdm["ic/long-gc-deg"] = lon
        fdm["ic/h-sl-ft"] = LAUNCH_HEIGHT_M / FT
        fdm["ic/psi-true-deg"] = math.degrees(self._gheading)
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/theta-rad"] = math.radians(pitch_deg)
        fdm["ic/u-fps"] = speed_mps * math.cos(alpha) / FT
        fdm["ic/v-fps"] = 0.0
        fdm["ic/w-fps"] = speed_mps * math.sin(alpha) / FT
        fdm["ic/p-rad_sec"] = 0.0
        fdm["ic/q-rad_sec"] = 0.0
        fdm["ic/r-rad_sec"] = 0.0
        if not fdm.run_ic():
            raise RuntimeError("JSBSim launch initial conditions failed")
        self._set_wind()
        fdm["propulsion/set-running"] = -1
        fdm["propulsion/engine/propeller-rpm"] = 4600.0
        self._t_offset = t_before - float(fdm["simulation/sim-time-sec"])
        self.ground_state = "air"

    def _touchdown(self) -> None:
        fdm = self._fdm
        self._gx, self._gy = self.frame.to_enu(fdm["position/lat-geod-rad"],
                                               fdm["position/long-gc-rad"])
        ve = fdm["velocities/v-east-fps"] * FT
        vn = fdm["velocities/v-north-fps"] * FT
        self._gspeed = math.hypot(ve, vn)
        self._gheading = math.atan2(ve, vn) if self._gspeed > 0.5 else fdm["attitude/psi-rad"]
        self._t_offset = self.t
        self.ground_state = "sliding"
        self.attitude.reset()

    def _ground_step(self) -> None:
        dt = self.config.dt
        self._t_offset += dt
        if self.ground_state == "sliding":
            v = max(0.0, self._gspeed - SLIDE_FRICTION * G0 * dt)
            d = 0.5 * (self._gspeed + v) * dt
            self._gx += d * math.sin(self._gheading)
            self._gy += d * math.cos(self._gheading)
            self._gspeed = v
            if v <= 0.0:
                self.ground_state = "parked"

    # -- physics ----------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one physics step: attitude loop, then JSBSim (on the ground: kinematics)."""
        if self.ground_state != "air":
            self._ground_step()
            return
        fdm = self._fdm
        da, de, dr = self.attitude.update(
            self.roll_cmd,
            self.pitch_cmd,
            fdm["attitude/phi-rad"],
            fdm["attitude/theta-rad"],
            fdm["velocities/p-rad_sec"],
            fdm["velocities/q-rad_sec"],
            fdm["aero/beta-rad"],
            fdm["aero/qbar-psf"] * PSF_TO_PA,
            self.config.dt,
        )
        fdm["ap/aileron-cmd-rad"] = da
        fdm["ap/elevator-cmd-rad"] = de
        fdm["ap/rudder-cmd-rad"] = dr
        fdm["fcs/throttle-cmd-norm"] = self.throttle_cmd
        fdm.run()
        if fdm["position/h-agl-ft"] * FT < TOUCHDOWN_AGL_M and fdm["velocities/h-dot-fps"] <= 0:
            self._touchdown()

    @property
    def t(self) -> float:
        if self.ground_state != "air":
            return self._t_offset
        return float(self._fdm["simulation/sim-time-sec"]) + self._t_offset

    def truth(self) -> VehicleTruth:
        if self.ground_state != "air":
            vx = self._gspeed * math.sin(self._gheading)
            vy = self._gspeed * math.cos(self._gheading)
            return VehicleTruth(t=self.t, x=self._gx, y=self._gy, z=0.0, vx=vx, vy=vy, vz=0.0,
                                roll=0.0, pitch=0.0, yaw=self._gheading % (2 * math.pi),
                                airspeed=self._air_relative_speed(vx, vy),
                                throttle=self.throttle_cmd)
        fdm = self._fdm
        x, y = self.frame.to_enu(fdm["position/lat-geod-rad"], fdm["position/long-gc-rad"])
        return VehicleTruth(
            t=self.t,
            x=x,
            y=y,
            z=fdm["position/h-sl-meters"],
            vx=fdm["velocities/v-east-fps"] * FT,
            vy=fdm["velocities/v-north-fps"] * FT,
            vz=-fdm["velocities/v-down-fps"] * FT,
            roll=fdm["attitude/phi-rad"],
            pitch=fdm["attitude/theta-rad"],
            yaw=fdm["attitude/psi-rad"],
            airspeed=fdm["velocities/vt-fps"] * FT,
            throttle=self.throttle_cmd,
        )

    def _air_relative_speed(self, vx: float, vy: float) -> float:
        we, wn, _ = self.config.wind_enu_mps
        return math.hypot(vx - we, vy - wn)

    def attitude_state(self) -> tuple[float, float, float, float, float, float]:
        """True (roll, pitch, yaw, p, q, r) as the autopilot's AHRS would report them."""
        if self.ground_state != "air":
            return (0.0, 0.0, self._gheading % (2 * math.pi), 0.0, 0.0, 0.0)
        fdm = self._fdm
        return (
            fdm["attitude/phi-rad"],
            fdm["attitude/theta-rad"],
            fdm["attitude/psi-rad"],
            fdm["velocities/p-rad_sec"],
            fdm["velocities/q-rad_sec"],
            fdm["velocities/r-rad_sec"],
        )

    def specific_force_body(self) -> np.ndarray:
        """What an ideal accelerometer at the CG reads, body FRD axes [m/s²]."""
        if self.ground_state == "parked":
            return np.array([0.0, 0.0, -G0])
        if self.ground_state == "sliding":
            return np.array([-SLIDE_FRICTION * G0 if self._gspeed > 0 else 0.0, 0.0, -G0])
        fdm = self._fdm
        return np.array(
            [
                fdm["accelerations/a-pilot-x-ft_sec2"],
                fdm["accelerations/a-pilot-y-ft_sec2"],
                fdm["accelerations/a-pilot-z-ft_sec2"],
            ]
        ) * FT

    @property
    def altitude(self) -> float:
        """True altitude above sea level [m] (the runway is at 0)."""
        if self.ground_state != "air":
            return 0.0
        return float(self._fdm["position/h-sl-meters"])

    def static_pressure_pa(self) -> float:
        if self.ground_state != "air":
            return pressure_at_altitude(0.0)  # JSBSim's standard atmosphere is the ISA
        return float(self._fdm["atmosphere/P-psf"]) * PSF_TO_PA
