"""Local ENU tangent plane around a geodetic origin (WGS-84), for the SITL's truth.

Over the few kilometres of a mission the flat-earth mapping with the meridian and
prime-vertical radii of curvature at the origin is accurate to centimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LocalFrame"]

_A = 6378137.0
_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class LocalFrame:
    lat0_deg: float
    lon0_deg: float

    @property
    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat0_deg))
        w = 1.0 - _E2 * s * s
        m = _A * (1.0 - _E2) / w**1.5  # meridian
        n = _A / math.sqrt(w)  # prime vertical
        return m, n * math.cos(math.radians(self.lat0_deg))

    def to_enu(self, lat_rad: float, lon_rad: float) -> tuple[float, float]:
        m, ncos = self._radii
        east = (lon_rad - math.radians(self.lon0_deg)) * ncos
        north = (lat_rad - math.radians(self.lat0_deg)) * m
        return east, north

    def to_geodetic_deg(self, east: float, north: float) -> tuple[float, float]:
        m, ncos = self._radii
        return self.lat0_deg + math.degrees(north / m), self.lon0_deg + math.degrees(east / ncos)
