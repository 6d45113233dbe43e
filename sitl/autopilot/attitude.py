"""Inner attitude loop of the SITL autopilot shim (pure, no I/O).

The shim behaves like ArduPlane in GUIDED mode: it receives roll and pitch targets and
closes the attitude loop on the control surfaces. The loops are the successive-loop
inner loops of Beard & McLain, *Small Unmanned Aircraft*, ch. 6:

* roll (eq. 6.7):  δa = s·(k_pφ (φ_c − φ) − k_dφ p)
* pitch (eq. 6.22, plus an integrator that removes the trim offset):
  δe = −s·(k_pθ e_θ + k_iθ ∫e_θ − k_dθ q),  e_θ = θ_c − θ
* sideslip (eq. 6.15, rudder for coordination): δr = −s·k_β β

with the book's sign convention (positive δe pitches nose down, positive δa rolls right).
``s = q̄_ref / q̄`` schedules the gains with dynamic pressure so the loop bandwidth stays
roughly constant from 18 to 35 m/s, as ArduPlane scales its gains with airspeed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["AttitudeGains", "AttitudeController"]


@dataclass(frozen=True)
class AttitudeGains:
    kp_roll: float = 0.55
    kd_roll: float = 0.06
    kp_pitch: float = 1.4
    ki_pitch: float = 1.2
    kd_pitch: float = 0.22
    k_beta: float = 0.6
    surface_limit_rad: float = 0.45
    #: Dynamic pressure at which the gains above hold (25 m/s near sea level) [Pa].
    qbar_ref_pa: float = 383.0
    #: Bounds on the gain schedule factor q̄_ref / q̄.
    schedule_limits: tuple[float, float] = (0.25, 4.0)
    #: Integrator clamp [rad of elevator].
    pitch_integrator_limit: float = 0.3


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@dataclass
class AttitudeController:
    """Roll/pitch attitude hold on aileron, elevator and rudder."""

    gains: AttitudeGains = field(default_factory=AttitudeGains)
    _pitch_integral: float = 0.0

    def reset(self) -> None:
        self._pitch_integral = 0.0

    def update(
        self,
        roll_cmd: float,
        pitch_cmd: float,
        roll: float,
        pitch: float,
        p: float,
        q: float,
        beta: float,
        qbar_pa: float,
        dt: float,
    ) -> tuple[float, float, float]:
        """Return surface commands (δa, δe, δr) in radians for one step of length ``dt``."""
        g = self.gains
        lo, hi = g.schedule_limits
        s = _clip(g.qbar_ref_pa / max(qbar_pa, 1.0), lo, hi)
        lim = g.surface_limit_rad

        da = _clip(s * (g.kp_roll * (roll_cmd - roll) - g.kd_roll * p), -lim, lim)

        e_theta = pitch_cmd - pitch
        ilim = g.pitch_integrator_limit
        self._pitch_integral = _clip(self._pitch_integral + g.ki_pitch * e_theta * dt, -ilim, ilim)
        u = s * (g.kp_pitch * e_theta - g.kd_pitch * q) + self._pitch_integral
        de = _clip(-u, -lim, lim)

        dr = _clip(-s * g.k_beta * beta, -lim, lim)
        return da, de, dr
