"""Vehicle configuration of the companion (TOML, validated on load).

The shipped ``companion/vehicles/aerosonde.toml`` holds the gains and limits of the
SITL Aerosonde and the speed curve fitted by ``albatross calibrate throttle``, and its nose
camera (``[camera]``, :class:`companion.camera_model.CameraSpec`: the ideal pinhole of
``companion/data/camera.toml``, no lens calibration: the SITL renders the pinhole itself).
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

from albatross.config import ConfigError, check_range, dump_toml, load_toml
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


class LateralGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    kp: float = 1.6
    ki: float = 0.02
    bank_limit_deg: float = 40.0


class LongitudinalGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    kp: float = 0.035
    ki: float = 0.006
    kd: float = 0.03
    pitch_limit_deg: float = 15.0
    theta_trim_deg: float = 3.0


class PathGains(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    chi_inf_deg: float = 60.0  #: χ∞, approach angle far from the line
    k_path: float = 0.025  #: k_path [1/m]
    k_orbit: float = 2.0  #: k_orbit
    turn_bank_deg: float = 30.0  #: bank for the planned fillet radius R = V²/(g tan φ)
    #: switch to (and out of) a fillet this long before its half-plane, at the mission's
    #: speed: the time the aircraft needs to roll into the turn
    turn_lead_s: float = 0.0


class SpeedConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    cruise_mps: float = 25.0
    min_mps: float = 18.0
    max_mps: float = 35.0
    #: V(P) = Σ c_i P^i, fitted by `albatross calibrate throttle`.
    curve: list[float] = msgspec.field(default_factory=lambda: [0.0, 38.0])
    p_min: float = 0.3
    p_max: float = 1.0
    #: Extra propeller command per unit of load factor above 1 in turns.
    k_turn: float = 0.05


class EstimatorConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    jerk_psd: float = 0.5
    accel_sigma: float = 0.6  #: the shipped aerosonde.toml value (docs/localization.md)
    accel_lowpass_tau_s: float = 0.1
    baro_crossover_rad_s: float = 0.8


class LinkConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    target_system: int = 1
    #: 1 s: the companion reports a lost autopilot on the mesh within 2 s (docs/safety.md)
    loss_timeout_s: float = 1.0
    heartbeat_hz: float = 1.0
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
        check_range(source, "lateral.bank_limit_deg", self.lateral.bank_limit_deg, 5, 60)
        check_range(source, "longitudinal.pitch_limit_deg",
                    self.longitudinal.pitch_limit_deg, 2, 30)
        check_range(source, "path.turn_bank_deg", self.path.turn_bank_deg, 5,
                    self.lateral.bank_limit_deg)
        check_range(source, "path.chi_inf_deg", self.path.chi_inf_deg, 1, 90)
        check_range(source, "path.turn_lead_s", self.path.turn_lead_s, 0, 2)
        check_range(source, "speed.cruise_mps", self.speed.cruise_mps, self.speed.min_mps,
                    self.speed.max_mps)
        check_range(source, "speed.p_min", self.speed.p_min, 0, self.speed.p_max)
        check_range(source, "speed.p_max", self.speed.p_max, self.speed.p_min, 1)
        check_range(source, "link.loss_timeout_s", self.link.loss_timeout_s, 0.1, 60)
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
