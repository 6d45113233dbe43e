"""The mission scenario: zone, runway, anchors, coast, radar, vessels and fleet (SPEC §2).

One TOML file describes a whole mission world; the SITL, the companion-side world model and the
ground station all read it through :func:`load_scenario`. Every section is a ``msgspec.Struct``
with ``forbid_unknown_fields=True``, so a misspelt key or an out-of-range value is a
:class:`~albatross.config.ConfigError` naming the key.

Frame: local ENU metres, origin at the centre of the base runway, ``z`` = altitude above sea.
Headings follow the nautical convention (clockwise from north, radians), as in
``sitl.world.vessels``.

The default scenario (``albatross/scenarios/default.toml``) fixes the SPEC numbers:

* zone x ∈ [-1000, 1000], y ∈ [100, 2100] (4 km², near edge 100 m from the base), split at
  y = 1100 into the near half (searched first) and the far half;
* runway 50 m × 50 m centred at the origin, anchors a1..a4 at its corners;
* a coast (land polygon) along the west side, inside the 3.5 km radar range and partly outside
  the zone;
* fleet: fixed-wings fw1..fw3, relays r1..r16, base station at the origin;
* fixed-wing: 25 m/s, 100 m altitude, turns planned at 40° bank (minimum turn radius
  R = V² / (g tan φ) = 76 m, below the 100 m lane spacing, which a square spiral needs);
* camera footprint 100 m across × 250 m along track at 100 m height (the paper's);
* vessels: target E plus 8 others of types A-G, 0-3 m/s, placed from the seed;
* mission time limit 60 min.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np

from albatross.config import ConfigError, check_range, decode_toml

__all__ = [
    "GRAVITY",
    "Zone",
    "Runway",
    "Coast",
    "Radar",
    "FixedWing",
    "Camera",
    "RelayParams",
    "Radio",
    "VesselSpec",
    "Anchor",
    "Fleet",
    "Mission",
    "Scenario",
    "VesselPlacement",
    "load_scenario",
    "parse_scenario",
    "default_scenario",
    "default_scenario_path",
    "place_vessels",
    "point_in_polygon",
    "distance_to_polygon",
]

GRAVITY = 9.80665  # m/s²
TYPE_LETTERS = "ABCDEFG"


class _S(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    pass


class Zone(_S):
    """Axis-aligned search zone [m] and the split into two halves at ``y = split_y``."""

    x_min: float = -1000.0
    x_max: float = 1000.0
    y_min: float = 100.0
    y_max: float = 2100.0
    #: the halves are y ∈ [y_min, split_y] (first, near the base) and [split_y, y_max]
    split_y: float = 1100.0

    @property
    def area(self) -> float:
        return (self.x_max - self.x_min) * (self.y_max - self.y_min)

    def half(self, index: int) -> tuple[float, float, float, float]:
        """Bounds ``(x_min, x_max, y_min, y_max)`` of half 0 (near) or 1 (far)."""
        if index == 0:
            return (self.x_min, self.x_max, self.y_min, self.split_y)
        if index == 1:
            return (self.x_min, self.x_max, self.split_y, self.y_max)
        raise ValueError(f"half index must be 0 or 1, not {index}")

    def half_centre(self, index: int) -> tuple[float, float]:
        """Centre ``(x, y)`` of half 0 (near) or 1 (far)."""
        x0, x1, y0, y1 = self.half(index)
        return ((x0 + x1) / 2, (y0 + y1) / 2)

    def bounds(self) -> tuple[float, float, float, float]:
        return (self.x_min, self.x_max, self.y_min, self.y_max)


class Runway(_S):
    """Square runway / start gate centred at ``(x, y)``."""

    x: float = 0.0
    y: float = 0.0
    size_m: float = 50.0


class Coast(_S):
    """Land polygon (vertices ``[x, y]``, any orientation). Vessels never enter it."""

    polygon: list[tuple[float, float]] = msgspec.field(default_factory=list)


class Radar(_S):
    """Scanning radar on a USV docked at the base (SPEC §7)."""

    x: float = 0.0
    y: float = -20.0
    height_m: float = 6.0
    range_m: float = 3500.0
    #: one antenna revolution [s]
    scan_period_s: float = 2.5
    #: scanning time before the map is handed to the planner [s]
    duration_s: float = 30.0
    range_sigma_m: float = 7.5
    bearing_sigma_deg: float = 0.4
    #: per-scan detection probability of a vessel of ``reference_length_m``; smaller hulls
    #: are seen less often, P_d(L) = 1 - (1 - p_detect)^(L / L_ref), capped at 0.98
    p_detect: float = 0.85
    reference_length_m: float = 10.0
    #: mean number of false alarms per scan over the whole radar disc
    false_alarms_per_scan: float = 30.0
    #: mean number of land-clutter returns per km² of land in range, per scan
    clutter_per_km2: float = 400.0


class FixedWing(_S):
    speed_mps: float = 25.0
    altitude_m: float = 100.0
    #: bank angle limit φ_max [deg]; the minimum turn radius is V² / (g tan φ_max)
    bank_limit_deg: float = 35.0
    #: how far the planned lanes of parallel and creeping lines run past the point where the
    #: footprint reaches the zone's edge [m]: the aircraft banks into each turn before the
    #: lane's end, and a banked camera does not sweep the edge (0: lanes end there)
    lane_overrun_m: float = 0.0

    @property
    def min_turn_radius(self) -> float:
        return self.speed_mps**2 / (GRAVITY * math.tan(math.radians(self.bank_limit_deg)))


class Camera(_S):
    """Camera ground footprint at ``height_m``: across-track width × along-track length [m]."""

    footprint_width: float = 100.0
    footprint_length: float = 250.0
    height_m: float = 100.0


class RelayParams(_S):
    altitude_m: float = 40.0
    #: design distance between neighbouring relays [m] (paper: 300 m)
    spacing_m: float = 300.0
    #: horizontal cruise speed when repositioning [m/s]
    speed_mps: float = 10.0


class Radio(_S):
    #: d_max: beyond it nothing arrives (SPEC §5)
    range_m: float = 500.0


class VesselSpec(_S):
    target_type: str = "E"
    n_others: int = 8
    speed_min_mps: float = 0.0
    speed_max_mps: float = 3.0
    #: vessels keep this far from land [m] (no vessel hugs the shore)
    coast_clearance_m: float = 100.0
    #: and this far inside the zone boundary [m]
    zone_margin_m: float = 30.0
    #: minimum distance between two vessels [m]
    min_separation_m: float = 30.0


class Anchor(_S):
    id: str
    x: float
    y: float
    z: float = 2.0


class Fleet(_S):
    fixed_wings: list[str] = msgspec.field(default_factory=lambda: ["fw1", "fw2", "fw3"])
    relays: list[str] = msgspec.field(default_factory=lambda: [f"r{i}" for i in range(1, 17)])
    anchors: list[Anchor] = msgspec.field(default_factory=list)
    base_station: tuple[float, float, float] = (0.0, 0.0, 2.0)
    #: number of fixed-wings used by the informed (radar) strategy (the paper: 2)
    informed_fixed_wings: int = 2
    #: informed: while the radar scans, fly straight legs out from the runway (towards the
    #: centres of equal strips of the first half) instead of circling it; the routes start
    #: where the legs end (docs/missions.md)
    scan_legs: bool = True


class Mission(_S):
    time_limit_s: float = 3600.0


class Scenario(_S):
    name: str = "default"
    seed: int = 0
    zone: Zone = msgspec.field(default_factory=Zone)
    runway: Runway = msgspec.field(default_factory=Runway)
    coast: Coast = msgspec.field(default_factory=Coast)
    radar: Radar = msgspec.field(default_factory=Radar)
    fixed_wing: FixedWing = msgspec.field(default_factory=FixedWing)
    camera: Camera = msgspec.field(default_factory=Camera)
    relays: RelayParams = msgspec.field(default_factory=RelayParams)
    radio: Radio = msgspec.field(default_factory=Radio)
    vessels: VesselSpec = msgspec.field(default_factory=VesselSpec)
    fleet: Fleet = msgspec.field(default_factory=Fleet)
    mission: Mission = msgspec.field(default_factory=Mission)

    @property
    def coast_polygon(self) -> np.ndarray:
        """The land polygon as an ``(n, 2)`` array (empty ``(0, 2)`` if there is no coast)."""
        return np.asarray(self.coast.polygon, float).reshape(-1, 2)


class VesselPlacement(msgspec.Struct, frozen=True):
    """A vessel's initial state: type letter, ENU position [m], heading [rad, cw from north],
    speed [m/s]; ``target`` marks the one the mission looks for."""

    letter: str
    x: float
    y: float
    heading: float
    speed: float
    target: bool = False


def _validate(s: Scenario, source: str) -> Scenario:
    z = s.zone
    if not (z.x_min < z.x_max and z.y_min < z.y_max):
        raise ConfigError(f"{source}: `zone` needs x_min < x_max and y_min < y_max")
    check_range(source, "zone.split_y", z.split_y, z.y_min + 1.0, z.y_max - 1.0)
    check_range(source, "runway.size_m", s.runway.size_m, 1.0, 1000.0)
    poly = s.coast_polygon
    if len(s.coast.polygon) and len(poly) < 3:
        raise ConfigError(f"{source}: `coast.polygon` needs at least 3 vertices")
    r = s.radar
    check_range(source, "radar.range_m", r.range_m, 100.0, 50_000.0)
    check_range(source, "radar.scan_period_s", r.scan_period_s, 0.1, 60.0)
    check_range(source, "radar.duration_s", r.duration_s, r.scan_period_s, 3600.0)
    check_range(source, "radar.range_sigma_m", r.range_sigma_m, 0.0, 500.0)
    check_range(source, "radar.bearing_sigma_deg", r.bearing_sigma_deg, 0.0, 10.0)
    check_range(source, "radar.p_detect", r.p_detect, 0.0, 1.0)
    check_range(source, "radar.reference_length_m", r.reference_length_m, 0.1, 500.0)
    check_range(source, "radar.false_alarms_per_scan", r.false_alarms_per_scan, 0.0, 1e5)
    check_range(source, "radar.clutter_per_km2", r.clutter_per_km2, 0.0, 1e6)
    fw = s.fixed_wing
    check_range(source, "fixed_wing.speed_mps", fw.speed_mps, 5.0, 100.0)
    check_range(source, "fixed_wing.altitude_m", fw.altitude_m, 10.0, 3000.0)
    check_range(source, "fixed_wing.bank_limit_deg", fw.bank_limit_deg, 5.0, 60.0)
    check_range(source, "fixed_wing.lane_overrun_m", fw.lane_overrun_m, 0.0, 500.0)
    c = s.camera
    check_range(source, "camera.footprint_width", c.footprint_width, 1.0, 5000.0)
    check_range(source, "camera.footprint_length", c.footprint_length, 1.0, 5000.0)
    check_range(source, "camera.height_m", c.height_m, 1.0, 3000.0)
    check_range(source, "relays.altitude_m", s.relays.altitude_m, 1.0, 1000.0)
    check_range(source, "relays.spacing_m", s.relays.spacing_m, 10.0, s.radio.range_m)
    check_range(source, "relays.speed_mps", s.relays.speed_mps, 0.5, 50.0)
    check_range(source, "radio.range_m", s.radio.range_m, 10.0, 100_000.0)
    v = s.vessels
    if v.target_type not in TYPE_LETTERS:
        raise ConfigError(f"{source}: `vessels.target_type` = {v.target_type!r} is not one of "
                          f"{TYPE_LETTERS}")
    check_range(source, "vessels.n_others", v.n_others, 0, 100)
    check_range(source, "vessels.speed_min_mps", v.speed_min_mps, 0.0, 20.0)
    check_range(source, "vessels.speed_max_mps", v.speed_max_mps, v.speed_min_mps, 20.0)
    check_range(source, "vessels.coast_clearance_m", v.coast_clearance_m, 0.0, 5000.0)
    check_range(source, "vessels.zone_margin_m", v.zone_margin_m, 0.0,
                min(z.x_max - z.x_min, z.y_max - z.y_min) / 4)
    check_range(source, "vessels.min_separation_m", v.min_separation_m, 0.0, 1000.0)
    f = s.fleet
    if not f.fixed_wings:
        raise ConfigError(f"{source}: `fleet.fixed_wings` is empty")
    ids = list(f.fixed_wings) + list(f.relays) + [a.id for a in f.anchors]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"{source}: `fleet` repeats vehicle ids {dup}")
    check_range(source, "fleet.informed_fixed_wings", f.informed_fixed_wings, 1,
                len(f.fixed_wings))
    check_range(source, "mission.time_limit_s", s.mission.time_limit_s, 1.0, 86_400.0)
    return s


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Decode and validate scenario TOML text."""
    return _validate(decode_toml(text, Scenario, source), source)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate the scenario TOML file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: scenario file not found") from None
    return parse_scenario(text, str(path))


def default_scenario_path() -> Path:
    """Path of the scenario shipped in the package."""
    return Path(__file__).with_name("scenarios") / "default.toml"


def default_scenario() -> Scenario:
    """The default scenario shipped in the package (``albatross/scenarios/default.toml``)."""
    return load_scenario(default_scenario_path())


def point_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule: boolean mask of ``points`` (n, 2) inside ``polygon`` (m, 2)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    poly = np.asarray(polygon, float).reshape(-1, 2)
    inside = np.zeros(len(pts), bool)
    if len(poly) < 3:
        return inside
    x, y = pts[:, 0], pts[:, 1]
    xj, yj = poly[-1]
    for xi, yi in poly:
        crosses = (yi > y) != (yj > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = (xj - xi) * (y - yi) / (yj - yi) + xi
        inside ^= crosses & (x < x_cross)
        xj, yj = xi, yi
    return inside


def distance_to_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Signed distance [m] from ``points`` to the polygon boundary: negative inside."""
    pts = np.asarray(points, float).reshape(-1, 2)
    poly = np.asarray(polygon, float).reshape(-1, 2)
    if len(poly) < 3:
        return np.full(len(pts), np.inf)
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    ap = pts[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(axis=1)
    return np.where(point_in_polygon(pts, poly), -d, d)


def place_vessels(scenario: Scenario, rng: np.random.Generator,
                  max_tries: int = 100_000) -> list[VesselPlacement]:
    """Place the target and ``n_others`` vessels at random in the zone.

    Positions are uniform over the zone shrunk by ``zone_margin_m``, rejected when closer than
    ``coast_clearance_m`` to land (or on it) or than ``min_separation_m`` to another vessel.
    The target is first; the others draw their type uniformly from the letters A-G other than
    the target's. Headings are uniform on [0, 2π), speeds uniform on [speed_min, speed_max].
    """
    v, z = scenario.vessels, scenario.zone
    poly = scenario.coast_polygon
    letters = [v.target_type] + [
        str(c) for c in rng.choice([t for t in TYPE_LETTERS if t != v.target_type],
                                   size=v.n_others)
    ]
    placed: list[VesselPlacement] = []
    tries = 0
    m = v.zone_margin_m
    for i, letter in enumerate(letters):
        while True:
            tries += 1
            if tries > max_tries:
                raise ValueError("place_vessels: no free position left; relax "
                                 "`vessels.min_separation_m` or `vessels.coast_clearance_m`")
            x = float(rng.uniform(z.x_min + m, z.x_max - m))
            y = float(rng.uniform(z.y_min + m, z.y_max - m))
            if len(poly) and distance_to_polygon(np.array([[x, y]]), poly)[0] < \
                    v.coast_clearance_m:
                continue
            if any(math.hypot(x - p.x, y - p.y) < v.min_separation_m for p in placed):
                continue
            break
        placed.append(VesselPlacement(
            letter=letter, x=x, y=y,
            heading=float(rng.uniform(0.0, 2 * math.pi)),
            speed=float(rng.uniform(v.speed_min_mps, v.speed_max_mps)),
            target=(i == 0),
        ))
    return placed
