"""The companion's two uncoupled loops and the speed curve (paper §II-A, Fig. 2).

* Lateral: course error → roll command (Beard & McLain eq. 6.12; the orbit's roll
  feed-forward φ_ff comes from the path follower, §10.2):
  φ_c = φ_ff + k_pχ (χ_c − χ) + k_iχ ∫(χ_c − χ),  |φ_c| ≤ φ_max.
* Longitudinal: altitude error → pitch command (eq. 6.26, altitude from pitch):
  θ_c = θ_0 + k_ph (h_c − h) + k_ih ∫(h_c − h) − k_dh ḣ,  |θ_c| ≤ θ_max,
  plus the load-factor feed-forward θ_0 (n − 1) with n = 1/cos φ for level turns.
* Speed: the propeller command P that gives airspeed V in level flight, from the curve
  V(P) fitted to SITL trials (:class:`SpeedCurve`), plus a load-factor term for turns.

All of it is pure: inputs in, commands out, time step passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

__all__ = ["PID", "wrap_pi", "SpeedCurve", "LateralController", "LongitudinalController"]


def wrap_pi(a: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class PID:
    """PID with output saturation and conditional-integration anti-windup.

    u = k_p e + k_i ∫e dt − k_d ẏ, the derivative taken on the measurement rate ``y_dot``
    (supplied by the caller) so set-point steps do not kick the output.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    limit: float = math.inf
    integral: float = 0.0

    def update(self, error: float, dt: float, y_dot: float = 0.0, bias: float = 0.0) -> float:
        u_unsat = bias + self.kp * error + self.ki * self.integral - self.kd * y_dot
        u = min(max(u_unsat, -self.limit), self.limit)
        # Integrate only while not pushing further into saturation.
        if u == u_unsat or (u_unsat > u and error < 0) or (u_unsat < u and error > 0):
            self.integral += error * dt
        return u

    def reset(self) -> None:
        self.integral = 0.0


@dataclass(frozen=True)
class SpeedCurve:
    """Level-flight airspeed as a polynomial of the propeller command, V(P) = Σ c_i P^i.

    Fitted from SITL trials by ``albatross calibrate throttle``; inverted numerically
    on its monotonic range.
    """

    coefficients: tuple[float, ...]  # c_0, c_1, … (increasing powers)
    p_min: float
    p_max: float

    def speed(self, p: float) -> float:
        return float(np.polynomial.polynomial.polyval(p, self.coefficients))

    @cached_property
    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        ps = np.linspace(self.p_min, self.p_max, 201)
        return ps, np.polynomial.polynomial.polyval(ps, self.coefficients)

    def command_for(self, speed: float) -> float:
        """Propeller command that gives ``speed`` (clamped to the fitted range)."""
        ps, vs = self._table
        return float(np.interp(speed, vs, ps))

    @classmethod
    def fit(cls, p: Sequence[float], v: Sequence[float], degree: int = 2) -> SpeedCurve:
        p_arr, v_arr = np.asarray(p, float), np.asarray(v, float)
        if p_arr.size < degree + 1:
            raise ValueError(f"need at least {degree + 1} trials to fit a degree-{degree} curve")
        coef = np.polynomial.polynomial.polyfit(p_arr, v_arr, degree)
        vs = np.polynomial.polynomial.polyval(np.linspace(p_arr.min(), p_arr.max(), 201), coef)
        if np.any(np.diff(vs) <= 0):
            raise ValueError("fitted speed curve is not monotonic over the trial range")
        return cls(tuple(float(c) for c in coef), float(p_arr.min()), float(p_arr.max()))


@dataclass
class LateralController:
    """Course hold through roll (paper §II-A; Beard & McLain eq. 6.12)."""

    kp: float = 1.6
    ki: float = 0.02
    bank_limit: float = math.radians(40.0)
    _pid: PID = field(init=False)

    def __post_init__(self) -> None:
        self._pid = PID(self.kp, self.ki, 0.0, self.bank_limit)

    def update(self, chi_c: float, chi: float, dt: float, phi_ff: float = 0.0) -> float:
        return self._pid.update(wrap_pi(chi_c - chi), dt, bias=phi_ff)

    def reset(self) -> None:
        self._pid.reset()


@dataclass
class LongitudinalController:
    """Altitude hold through pitch (paper §II-A; Beard & McLain eq. 6.26)."""

    kp: float = 0.035
    ki: float = 0.006
    kd: float = 0.03
    pitch_limit: float = math.radians(15.0)
    theta_trim: float = math.radians(3.0)
    _pid: PID = field(init=False)

    def __post_init__(self) -> None:
        self._pid = PID(self.kp, self.ki, self.kd, self.pitch_limit)

    def update(self, h_c: float, h: float, h_dot: float, dt: float, roll: float = 0.0) -> float:
        n = 1.0 / max(math.cos(roll), 0.3)
        return self._pid.update(h_c - h, dt, y_dot=h_dot, bias=self.theta_trim * n)

    def reset(self) -> None:
        self._pid.reset()
