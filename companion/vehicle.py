"""Vehicle configuration of the companion (TOML, validated on load).

The shipped ``companion/vehicles/aerosonde.toml`` holds the gains and limits of the
SITL Aerosonde and the speed curve fitted by ``albatross calibrate throttle``, and its nose
camera (``[camera]``, :class:`companion.camera_model.CameraSpec`: the ideal pinhole of
``companion/data/camera.toml``, no lens calibration: the SITL renders the pinhole itself).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import msgspec

from albatross.config import Check, ConfigError, check_range, dump_toml, load_toml
from companion.autopilots import AUTOPILOT_SETTINGS
from companion.camera_model import CameraSpec
from companion.control import SpeedCurve
from companion.gcs_watch import FailsafeConfig

__all__ = [
    "DEFAULT_VEHICLE_CONFIG",
    "LateralGains",
    "LongitudinalGains",
    "PathGains",
    "SpeedConfig",
    "EstimatorConfig",
    "LinkConfig",
    "VehicleConfig",
    "load_vehicle_config",
    "save_vehicle_config",
]

DEFAULT_VEHICLE_CONFIG = Path(__file__).with_name("vehicles") / "aerosonde.toml"
G = 9.80665


#: Bounds of the gains: non-negative, and far above any that flies (the shipped ones are < 3).
Gain = Annotated[float, Check(0.0, 100.0)]


class LateralGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    kp: Gain = 1.6
    ki: Gain = 0.02
    bank_limit_deg: Annotated[float, Check(5.0, 60.0)] = 40.0


class LongitudinalGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    kp: Gain = 0.035
    ki: Gain = 0.006
    kd: Gain = 0.03
    pitch_limit_deg: Annotated[float, Check(2.0, 30.0)] = 15.0
    theta_trim_deg: Annotated[float, Check(-20.0, 20.0)] = 3.0


class PathGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    #: χ∞, approach angle far from the line
    chi_inf_deg: Annotated[float, Check(1.0, 90.0)] = 60.0
    k_path: Annotated[float, Check(1e-6, 10.0)] = 0.025  #: k_path [1/m]
    k_orbit: Annotated[float, Check(1e-3, 100.0)] = 2.0  #: k_orbit
    #: bank for the planned fillet radius R = V²/(g tan φ), at most lateral.bank_limit_deg
    turn_bank_deg: Annotated[float, Check(5.0, 60.0)] = 30.0
    #: switch to (and out of) a fillet this long before its half-plane, at the mission's
    #: speed: the time the aircraft needs to roll into the turn
    turn_lead_s: Annotated[float, Check(0.0, 2.0)] = 0.0


class SpeedConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    cruise_mps: Annotated[float, Check(1.0, 200.0)] = 25.0
    min_mps: Annotated[float, Check(1.0, 200.0)] = 18.0
    max_mps: Annotated[float, Check(1.0, 200.0)] = 35.0
    #: V(P) = Σ c_i P^i, fitted by `albatross calibrate throttle`.
    curve: Annotated[list[float], Check(-1e6, 1e6, min_len=2, max_len=10)] = msgspec.field(
        default_factory=lambda: [0.0, 38.0])
    p_min: Annotated[float, Check(0.0, 1.0)] = 0.3
    p_max: Annotated[float, Check(0.0, 1.0)] = 1.0
    #: Extra propeller command per unit of load factor above 1 in turns.
    k_turn: Annotated[float, Check(0.0, 10.0)] = 0.05


class EstimatorConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    jerk_psd: Annotated[float, Check(1e-9, 1e3)] = 0.5
    #: the shipped aerosonde.toml value (docs/localization.md)
    accel_sigma: Annotated[float, Check(1e-6, 100.0)] = 0.6
    accel_lowpass_tau_s: Annotated[float, Check(0.0, 10.0)] = 0.1
    baro_crossover_rad_s: Annotated[float, Check(1e-4, 100.0)] = 0.8


class LinkConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    #: the autopilot's MAVLink system id (1-255; 0 is the broadcast address)
    target_system: Annotated[int, Check(1, 255)] = 1
    #: 1.5 s: the companion reports a lost autopilot on the mesh within 2 s, and a loaded
    #: machine's pause of a second does not take control from it (docs/safety.md)
    loss_timeout_s: Annotated[float, Check(0.1, 60.0)] = 1.5
    heartbeat_hz: Annotated[float, Check(0.1, 50.0)] = 1.0
    #: "auto" (from the autopilot's HEARTBEAT), "ardupilot" or "px4": the autopilot
    #: profile (companion/autopilots.py, docs/autopilots.md).
    autopilot: str = "auto"


class VehicleConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    name: str = "aerosonde"
    lateral: LateralGains = LateralGains()
    longitudinal: LongitudinalGains = LongitudinalGains()
    path: PathGains = PathGains()
    speed: SpeedConfig = SpeedConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    link: LinkConfig = LinkConfig()
    #: the companion's own failsafes (ground-station loss: companion/gcs_watch.py)
    failsafe: FailsafeConfig = FailsafeConfig()
    #: the nose camera: the pinhole the flight code projects with, the lens calibration
    camera: CameraSpec = CameraSpec()

    def speed_curve(self) -> SpeedCurve:
        s = self.speed
        return SpeedCurve(tuple(s.curve), s.p_min, s.p_max)

    def turn_radius(self, speed: float | None = None) -> float:
        """Fillet radius R = V² / (g tan φ_turn) at ``speed`` (cruise by default)."""
        v = self.speed.cruise_mps if speed is None else speed
        return v * v / (G * math.tan(math.radians(self.path.turn_bank_deg)))

    def check_planned_bank(self, bank_deg: float, source: str) -> None:
        """Refuse plans whose turns need more bank than the course loop may command."""
        if bank_deg > self.lateral.bank_limit_deg:
            raise ConfigError(
                f"{source}: `fixed_wing.bank_limit_deg` = {bank_deg:g} plans turns the "
                f"companion cannot fly: its `lateral.bank_limit_deg` is "
                f"{self.lateral.bank_limit_deg:g}")

    def turn_lead(self, speed: float, radius: float) -> float:
        """Distance [m] before a fillet's half-planes at which to switch: ``turn_lead_s`` at
        ``speed``, at most R/2."""
        return min(self.path.turn_lead_s * speed, 0.5 * radius)

    def validate(self, source: str) -> VehicleConfig:
        """The rules that tie keys together (each key's own bounds are its field's
        ``Check``, which :func:`albatross.config.load_toml` applies); returns self."""
        check_range(source, "path.turn_bank_deg", self.path.turn_bank_deg, 5,
                    self.lateral.bank_limit_deg, "at most lateral.bank_limit_deg")
        check_range(source, "speed.max_mps", self.speed.max_mps, self.speed.min_mps, 200,
                    "at least speed.min_mps")
        check_range(source, "speed.cruise_mps", self.speed.cruise_mps, self.speed.min_mps,
                    self.speed.max_mps, "between speed.min_mps and speed.max_mps")
        check_range(source, "speed.p_min", self.speed.p_min, 0, self.speed.p_max,
                    "at most speed.p_max")
        self.failsafe.validate(source)
        if self.link.autopilot not in AUTOPILOT_SETTINGS:
            raise ConfigError(f"{source}: `link.autopilot` = {self.link.autopilot!r} is none "
                              f"of {', '.join(repr(a) for a in AUTOPILOT_SETTINGS)}")
        if len(self.speed.curve) < 2:
            raise ConfigError(f"{source}: `speed.curve` needs at least two coefficients")
        self.camera.validate(source)
        return self


def load_vehicle_config(path: str | Path | None = None) -> VehicleConfig:
    p = DEFAULT_VEHICLE_CONFIG if path is None else Path(path)
    return load_toml(p, VehicleConfig).validate(str(p))


def save_vehicle_config(config: VehicleConfig, path: str | Path) -> None:
    # TOML has no null: a camera without a lens calibration is written without its keys.
    cam = {k: v for k, v in msgspec.to_builtins(config.camera).items() if v is not None}
    body = {**msgspec.to_builtins(config), "camera": cam}
    Path(path).write_text(
        "# Albatross companion vehicle config. `speed.curve` is written by\n"
        "# `albatross calibrate throttle`.\n" + dump_toml(body)
    )
