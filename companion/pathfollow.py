"""Straight-line and orbit following (Beard & McLain, *Small Unmanned Aircraft*, ch. 10).

Positions are local ENU metres (x east, y north); courses χ are measured clockwise from
north, as the autopilot reports heading. In the book's NED notation p_n = y, p_e = x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control import wrap_pi

__all__ = ["GuidanceCommand", "follow_straight_line", "follow_orbit", "cross_track_error"]

G = 9.80665


@dataclass(frozen=True)
class GuidanceCommand:
    chi_c: float  #: commanded course [rad]
    h_c: float  #: commanded altitude [m]
    phi_ff: float = 0.0  #: roll feed-forward [rad] (orbits)
    error: float = 0.0  #: signed cross-track (line) or radial (orbit) error [m]


def _unwrap_near(angle: float, chi: float) -> float:
    """Return ``angle`` plus a multiple of 2π so that it lies within π of ``chi``."""
    return chi + wrap_pi(angle - chi)


def cross_track_error(r: tuple[float, float], q: tuple[float, float], x: float, y: float) -> float:
    """Signed distance from the line through r with direction q; positive right of it."""
    chi_q = math.atan2(q[0], q[1])
    return -math.sin(chi_q) * (y - r[1]) + math.cos(chi_q) * (x - r[0])


def follow_straight_line(
    r: tuple[float, float, float],
    q: tuple[float, float, float],
    x: float,
    y: float,
    chi: float,
    chi_inf: float,
    k_path: float,
) -> GuidanceCommand:
    """Vector-field line following, Beard & McLain eq. 10.8 and Algorithm 3.

    χ_c = χ_q − χ∞ (2/π) atan(k_path e_py), with χ_q = atan2(q_e, q_n) unwrapped near χ
    and e_py = −sin χ_q (p_n − r_n) + cos χ_q (p_e − r_e). ``r`` and ``q`` are
    (x, y, z) ENU; the commanded altitude follows the line's slope (eq. 10.5).
    """
    chi_q = _unwrap_near(math.atan2(q[0], q[1]), chi)
    e_py = -math.sin(chi_q) * (y - r[1]) + math.cos(chi_q) * (x - r[0])
    chi_c = chi_q - chi_inf * (2.0 / math.pi) * math.atan(k_path * e_py)
    qh = math.hypot(q[0], q[1])
    # Along-track distance of the projection of p onto the line, for the altitude ramp.
    s = ((x - r[0]) * q[0] + (y - r[1]) * q[1]) / max(qh, 1e-9)
    h_c = r[2] + s * (q[2] / max(qh, 1e-9))
    return GuidanceCommand(chi_c, h_c, 0.0, e_py)


def follow_orbit(
    c: tuple[float, float, float],
    rho: float,
    lam: int,
    x: float,
    y: float,
    chi: float,
    k_orbit: float,
    speed: float,
) -> GuidanceCommand:
    """Orbit following, Beard & McLain eq. 10.13 and Algorithm 4.

    χ_c = φ + λ (π/2 + atan(k_orbit (d − ρ)/ρ)), φ = atan2(p_e − c_e, p_n − c_n)
    unwrapped near χ; λ = +1 clockwise (right turn), −1 counter-clockwise. The roll
    feed-forward of a coordinated turn of radius ρ, φ_ff = λ atan(V²/(g ρ)), is returned
    for the lateral loop.
    """
    d = math.hypot(x - c[0], y - c[1])
    varphi = _unwrap_near(math.atan2(x - c[0], y - c[1]), chi)
    chi_c = varphi + lam * (math.pi / 2.0 + math.atan(k_orbit * (d - rho) / rho))
    phi_ff = lam * math.atan(speed * speed / (G * rho))
    return GuidanceCommand(chi_c, c[2], phi_ff, d - rho)
