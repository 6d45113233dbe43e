"""Waypoint path manager with fillet transitions (Beard & McLain ch. 11, Algorithm 6).

Between waypoints the vehicle follows straight lines; at waypoint w_i it turns on the
circle of radius R tangent to both lines (the *fillet*). With unit directions
q_{i−1} = (w_i − w_{i−1})/‖·‖ and q_i = (w_{i+1} − w_i)/‖·‖ and the angle
ϱ = acos(−q_{i−1}ᵀ q_i) between the segments:

* the turn starts at half-plane H1: z₁ = w_i − (R / tan(ϱ/2)) q_{i−1}, normal q_{i−1};
* its centre is c = w_i − (R / sin(ϱ/2)) (q_{i−1} − q_i)/‖q_{i−1} − q_i‖,
  direction λ = sign(q_{i−1,n} q_{i,e} − q_{i−1,e} q_{i,n});
* it ends at half-plane H2: z₂ = w_i + (R / tan(ϱ/2)) q_i, normal q_i.

An aircraft needs time to roll into (and out of) the bank of a turn. Switching exactly at
H1 and H2 it lags the fillet, swings outside it and corrects back: with fillets flown at
45° bank the Aerosonde overshot by 18 m and flew 2.5 % further than the plan. ``lead``
moves both half-planes back along their normals by a distance, so the segment switches
that much earlier (Beard & McLain switch at the half-planes, ``lead = 0``).

Pure geometry and a two-state machine; positions are ENU (x east, y north, z up).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Line", "Orbit", "Fillet", "fillet_geometry", "FilletPathManager"]


@dataclass(frozen=True)
class Line:
    r: tuple[float, float, float]  #: a point on the line (w_{i−1})
    q: tuple[float, float, float]  #: unit direction q_{i−1}
    index: int  #: index of the segment w_{i−1} → w_i


@dataclass(frozen=True)
class Orbit:
    c: tuple[float, float, float]
    rho: float
    lam: int  #: +1 clockwise (right turn), −1 counter-clockwise
    index: int  #: index of the waypoint w_i being turned around


@dataclass(frozen=True)
class Fillet:
    """The turn at one waypoint: H1 point, centre, direction, H2 point, directions in/out."""

    z1: np.ndarray
    c: np.ndarray
    lam: int
    z2: np.ndarray
    q_in: np.ndarray
    q_out: np.ndarray
    straight: bool  #: segments (almost) collinear: no turn, pass through w_i


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise ValueError("two consecutive waypoints coincide")
    return v / n


def fillet_geometry(w_prev: Sequence[float], w: Sequence[float], w_next: Sequence[float],
                    radius: float) -> Fillet:
    """Fillet at waypoint ``w`` between segments w_prev→w and w→w_next (Algorithm 6)."""
    a, b, n = (np.asarray(v, float) for v in (w_prev, w, w_next))
    q_in, q_out = _unit(b - a), _unit(n - b)
    # Turn geometry is horizontal; altitude is carried by the waypoints.
    qi2, qo2 = q_in[:2], q_out[:2]
    cosang = float(np.clip(-qi2 @ qo2 / max(np.linalg.norm(qi2) * np.linalg.norm(qo2), 1e-12),
                           -1.0, 1.0))
    varrho = math.acos(cosang)
    if varrho > math.pi - math.radians(1.0):
        return Fillet(b, b, 1, b, q_in, q_out, True)
    z1 = b - (radius / math.tan(varrho / 2.0)) * q_in
    d = q_in - q_out
    c = b - (radius / math.sin(varrho / 2.0)) * d / np.linalg.norm(d)
    c[2] = b[2]
    lam = 1 if (q_in[1] * q_out[0] - q_in[0] * q_out[1]) >= 0 else -1
    z2 = b + (radius / math.tan(varrho / 2.0)) * q_out
    return Fillet(z1, c, lam, z2, q_in, q_out, False)


class FilletPathManager:
    """Fly a waypoint list with fillets; ``closed`` repeats it as a circuit.

    Call :meth:`update` with the current position each step; it returns the path
    segment (:class:`Line` or :class:`Orbit`) to follow. An open path ends on the line
    through the last two waypoints, with :attr:`finished` set once past the last one.
    """

    def __init__(self, waypoints: Sequence[Sequence[float]], radius: float,
                 closed: bool = False, lead: float = 0.0) -> None:
        w = np.asarray(waypoints, float)
        if w.ndim != 2 or w.shape[1] != 3:
            raise ValueError("waypoints must be a sequence of (x, y, z) points")
        if len(w) < 2:
            raise ValueError("a path needs at least two waypoints")
        if radius <= 0:
            raise ValueError(f"fillet radius must be positive, got {radius}")
        if not 0.0 <= lead < radius:
            raise ValueError(f"turn lead must be in [0, R = {radius:g}) m, got {lead}")
        self.waypoints = w
        self.radius = float(radius)
        self.closed = closed
        self.lead = float(lead)  #: [m] switch this far before H1 and H2
        self.i = 1  # index of the waypoint we are heading to
        self.state = "line"
        self.finished = False
        self.laps = 0
        self._passed = 0
        self._fillets: dict[int, Fillet] = {}

    @property
    def n(self) -> int:
        return len(self.waypoints)

    def _w(self, k: int) -> np.ndarray:
        return self.waypoints[k % self.n] if self.closed else self.waypoints[k]

    def fillet(self, i: int) -> Fillet | None:
        """The fillet at waypoint ``i`` (None at the ends of an open path)."""
        if not self.closed and (i <= 0 or i >= self.n - 1):
            return None
        key = i % self.n if self.closed else i
        if key not in self._fillets:
            self._fillets[key] = fillet_geometry(self._w(i - 1), self._w(i), self._w(i + 1),
                                                 self.radius)
        return self._fillets[key]

    def segment_id(self) -> tuple[str, int]:
        """(state, index) of the current segment; line index k is segment w_{k−1} → w_k."""
        k = self.i % self.n if self.closed else self.i
        return self.state, k

    def update(self, x: float, y: float) -> Line | Orbit:
        # One position passes at most every waypoint once; more means the fillets of a
        # closed path overlap (each one's H2 lies past the next one's H1) and would be
        # switched through forever.
        self._passed = 0
        return self._update(x, y)

    def _update(self, x: float, y: float) -> Line | Orbit:
        p = np.array([x, y])
        f = self.fillet(self.i)
        if self.state == "line":
            a = self._w(self.i - 1)
            q_in = _unit(self._w(self.i) - a)
            if f is None:  # last segment of an open path
                if (p - self._w(self.i)[:2]) @ q_in[:2] >= 0:
                    self.finished = True
                return Line(tuple(a), tuple(q_in), self.i)
            if (p - f.z1[:2]) @ f.q_in[:2] >= -self.lead:
                if f.straight:
                    self._advance()
                    return self._update(x, y)
                self.state = "orbit"
            else:
                return Line(tuple(a), tuple(f.q_in), self.i)
        assert f is not None
        if (p - f.z2[:2]) @ f.q_out[:2] >= -self.lead:
            self._advance()
            return self._update(x, y)
        return Orbit(tuple(f.c), self.radius, f.lam, self.i)

    def _advance(self) -> None:
        self._passed += 1
        if self._passed > self.n:
            raise ValueError(
                f"fillets of R = {self.radius:g} m (turn lead {self.lead:g} m) overlap on "
                f"this {self.n}-waypoint path: its segments are too short to fly")
        self.state = "line"
        self.i += 1
        if self.closed and self.i % self.n == 1:
            self.laps += 1
