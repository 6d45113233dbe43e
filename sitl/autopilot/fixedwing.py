"""JSBSim-backed fixed-wing vehicle: the Aerosonde flown by the shim's attitude loop.

The vehicle takes roll and pitch targets plus a normalised propeller command (the
motor voltage fraction, so steady propeller speed rises with it), runs the inner
attitude loop of :mod:`sitl.autopilot.attitude` at the physics rate and exposes truth (for the
world log only) and noisy IMU/barometer samples (for the autopilot's MAVLink stream).
"""

from __future__ import annotations

import math
from pathlib import Path

import jsbsim
import msgspec
import numpy as np

from sitl.autopilot.attitude import AttitudeController, AttitudeGains
from sitl.autopilot.geodesy import LocalFrame
from sitl.autopilot.sensors import BaroModel, BaroNoise, ImuModel, ImuNoise
from sitl.autopilot.truth import VehicleTruth

__all__ = ["JSBSIM_ROOT", "FixedWingInit", "FixedWingConfig", "FixedWing"]

JSBSIM_ROOT = Path(__file__).with_name("jsbsim")
jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
FT = 0.3048
PSF_TO_PA = 47.880258888889
G0 = 9.80665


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
        we, wn, wu = self.config.wind_enu_mps
        fdm["atmosphere/wind-north-fps"] = wn / FT
        fdm["atmosphere/wind-east-fps"] = we / FT
        fdm["atmosphere/wind-down-fps"] = -wu / FT
        if not fdm.run_ic():
            raise RuntimeError("JSBSim initial conditions failed")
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

    # -- commands ---------------------------------------------------------------------------
    def set_targets(self, roll: float, pitch: float, throttle: float) -> None:
        self.roll_cmd = float(roll)
        self.pitch_cmd = float(pitch)
        self.throttle_cmd = min(max(float(throttle), 0.0), 1.0)

    # -- physics ----------------------------------------------------------------------------
    def step(self) -> None:
        """Advance one physics step: attitude loop, then JSBSim."""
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

    @property
    def t(self) -> float:
        return float(self._fdm["simulation/sim-time-sec"])

    def truth(self) -> VehicleTruth:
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

    def attitude_state(self) -> tuple[float, float, float, float, float, float]:
        """True (roll, pitch, yaw, p, q, r) as the autopilot's AHRS would report them."""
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
        """True altitude above sea level [m]."""
        return float(self._fdm["position/h-sl-meters"])

    def static_pressure_pa(self) -> float:
        return float(self._fdm["atmosphere/P-psf"]) * PSF_TO_PA
