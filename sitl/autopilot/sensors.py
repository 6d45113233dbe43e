"""Noise models for the simulated inertial sensors and barometer (pure, seeded).

Each sensor is white noise on top of a bias that follows a random walk, the usual
first-order model of MEMS inertial sensors (e.g. Farrell, *Aided Navigation*, ch. 4).
Default figures are those of a hobby-grade IMU (MPU-class) and a MS5611 barometer.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

__all__ = ["ImuNoise", "BaroNoise", "ImuModel", "BaroModel", "pressure_at_altitude",
           "altitude_at_pressure"]


class ImuNoise(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    accel_sigma: float = 0.05  #: white noise per sample [m/s²]
    accel_bias_sigma: float = 0.05  #: initial bias [m/s²]
    accel_bias_walk: float = 0.001  #: bias random walk [m/s² /√s]
    gyro_sigma: float = 0.003  #: [rad/s]
    gyro_bias_sigma: float = 0.002  #: [rad/s]
    gyro_bias_walk: float = 0.0001  #: [rad/s /√s]


class BaroNoise(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    sigma_pa: float = 3.0  #: white noise (≈ 0.25 m) [Pa]
    bias_sigma_pa: float = 2.0  #: residual after the ground calibration [Pa]
    bias_walk_pa: float = 0.05  #: [Pa /√s]


class ImuModel:
    """Accelerometer and gyro: ``measured = true + bias + white``."""

    def __init__(self, noise: ImuNoise, rng: np.random.Generator) -> None:
        self.noise = noise
        self._rng = rng
        self.accel_bias = rng.normal(0.0, noise.accel_bias_sigma, 3)
        self.gyro_bias = rng.normal(0.0, noise.gyro_bias_sigma, 3)

    def measure(
        self, specific_force: np.ndarray, rates: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        n, rng = self.noise, self._rng
        sq = math.sqrt(dt)
        self.accel_bias += rng.normal(0.0, n.accel_bias_walk * sq, 3)
        self.gyro_bias += rng.normal(0.0, n.gyro_bias_walk * sq, 3)
        acc = specific_force + self.accel_bias + rng.normal(0.0, n.accel_sigma, 3)
        gyro = rates + self.gyro_bias + rng.normal(0.0, n.gyro_sigma, 3)
        return acc, gyro


class BaroModel:
    """Static pressure with bias and noise; the shim reports pressure and altitude."""

    def __init__(self, noise: BaroNoise, rng: np.random.Generator) -> None:
        self.noise = noise
        self._rng = rng
        self.bias_pa = float(rng.normal(0.0, noise.bias_sigma_pa))

    def measure(self, pressure_pa: float, dt: float) -> float:
        n = self.noise
        self.bias_pa += float(self._rng.normal(0.0, n.bias_walk_pa * math.sqrt(dt)))
        return pressure_pa + self.bias_pa + float(self._rng.normal(0.0, n.sigma_pa))


# International Standard Atmosphere, troposphere.
_P0, _T0, _L, _G, _R = 101325.0, 288.15, 0.0065, 9.80665, 287.05287


def pressure_at_altitude(h: float) -> float:
    """ISA static pressure [Pa] at geopotential altitude ``h`` [m]."""
    return _P0 * (1.0 - _L * h / _T0) ** (_G / (_R * _L))


def altitude_at_pressure(p: float) -> float:
    """Inverse of :func:`pressure_at_altitude` (the barometric altitude formula)."""
    return _T0 / _L * (1.0 - (p / _P0) ** (_R * _L / _G))
