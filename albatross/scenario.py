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
from typing import Annotated

import msgspec
import numpy as np

from albatross.config import MAX_SEED, Check, ConfigError, check_range, decode_toml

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

#: Every coordinate of the local frame lies within this of the base [m]: the relay mesh,
#: radar and radio reach kilometres, not hundreds of them.
MAX_COORD_M = 100_000.0
#: Longest a search may take to sweep its zone once (zone area / (fixed-wings x speed x
#: footprint width)) [s]: beyond it the mission would fly, and the SITL run, for hours.
MAX_SWEEP_S = 6 * 3600.0
#: Most vehicles of a role: node ids are 1-20 for anchors, 21-100 for relays, 101- for
#: fixed-wings (:mod:`albatross.nodes`), and a fleet is two processes per vehicle.
MAX_ANCHORS, MAX_RELAYS, MAX_FIXED_WINGS = 20, 80, 20
#: A vehicle id names processes, log files and mesh keys: a letter, then letters, digits, _-.
VEHICLE_ID = r"[A-Za-z][A-Za-z0-9_-]{0,31}"

# Declared bounds (albatross.config.Check): a key added to a section is validated by giving
# it one of these, or its own ``Annotated[float, Check(lo, hi, why=...)]``.
Coord = Annotated[float, Check(-MAX_COORD_M, MAX_COORD_M, why="within 100 km of the base")]
Height = Annotated[float, Check(-100.0, 10_000.0)]
VehicleId = Annotated[str, Check(pattern=VEHICLE_ID, why="a vehicle id (a letter, then up to "
                                 "31 letters, digits, _ or -)")]


def _r(lo: float, hi: float, why: str = "") -> Check:
    return Check(lo, hi, why=why)


class _S(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    pass


class Zone(_S):
    """Axis-aligned search zone [m] and the split into two halves at ``y = split_y``."""

    x_min: Coord = -1000.0
    x_max: Coord = 1000.0
    y_min: Coord = 100.0
    y_max: Coord = 2100.0
    #: the halves are y ∈ [y_min, split_y] (first, near the base) and [split_y, y_max]
    split_y: Coord = 1100.0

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

    x: Coord = 0.0
    y: Coord = 0.0
    size_m: Annotated[float, _r(1.0, 1000.0)] = 50.0


class Coast(_S):
    """Land polygon (vertices ``[x, y]``, any orientation). Vessels never enter it."""

    polygon: Annotated[list[tuple[Coord, Coord]], Check(max_len=10_000)] = msgspec.field(
        default_factory=list)


class Radar(_S):
    """Scanning radar on a USV docked at the base (SPEC §7)."""

    x: Coord = 0.0
    y: Coord = -20.0
    height_m: Annotated[float, _r(0.0, 1000.0)] = 6.0
    range_m: Annotated[float, _r(100.0, 50_000.0)] = 3500.0
    #: one antenna revolution [s]
    scan_period_s: Annotated[float, _r(0.1, 60.0)] = 2.5
    #: scanning time before the map is handed to the planner [s]
    duration_s: Annotated[float, _r(0.1, 3600.0)] = 30.0
    range_sigma_m: Annotated[float, _r(0.0, 500.0)] = 7.5
    bearing_sigma_deg: Annotated[float, _r(0.0, 10.0)] = 0.4
    #: per-scan detection probability of a vessel of ``reference_length_m``; smaller hulls
    #: are seen less often, P_d(L) = 1 - (1 - p_detect)^(L / L_ref), capped at 0.98
    p_detect: Annotated[float, _r(0.0, 1.0)] = 0.85
    reference_length_m: Annotated[float, _r(0.1, 500.0)] = 10.0
    #: mean number of false alarms per scan over the whole radar disc
    false_alarms_per_scan: Annotated[float, _r(0.0, 1e5)] = 30.0
    #: mean number of land-clutter returns per km² of land in range, per scan
    clutter_per_km2: Annotated[float, _r(0.0, 1e6)] = 400.0


class FixedWing(_S):
    speed_mps: Annotated[float, _r(5.0, 100.0)] = 25.0
    altitude_m: Annotated[float, _r(10.0, 3000.0)] = 100.0
    #: bank angle limit φ_max [deg]; the minimum turn radius is V² / (g tan φ_max)
    bank_limit_deg: Annotated[float, _r(5.0, 60.0)] = 35.0
    #: how far the planned lanes of parallel and creeping lines run past the point where the
    #: footprint reaches the zone's edge [m]: the aircraft banks into each turn before the
    #: lane's end, and a banked camera does not sweep the edge (0: lanes end there)
    lane_overrun_m: Annotated[float, _r(0.0, 500.0)] = 0.0

    @property
    def min_turn_radius(self) -> float:
        return self.speed_mps**2 / (GRAVITY * math.tan(math.radians(self.bank_limit_deg)))


class Camera(_S):
    """Camera ground footprint at ``height_m``: across-track width × along-track length [m]."""

    footprint_width: Annotated[float, _r(1.0, 5000.0)] = 100.0
    footprint_length: Annotated[float, _r(1.0, 5000.0)] = 250.0
    height_m: Annotated[float, _r(1.0, 3000.0)] = 100.0


class RelayParams(_S):
    altitude_m: Annotated[float, _r(1.0, 1000.0)] = 40.0
    #: design distance between neighbouring relays [m] (paper: 300 m); at most radio.range_m
    spacing_m: Annotated[float, _r(10.0, 100_000.0)] = 300.0
    #: horizontal cruise speed when repositioning [m/s]
    speed_mps: Annotated[float, _r(0.5, 50.0)] = 10.0


class Radio(_S):
    #: d_max: beyond it nothing arrives (SPEC §5)
    range_m: Annotated[float, _r(10.0, 100_000.0)] = 500.0


class VesselSpec(_S):
    target_type: Annotated[str, Check(choices=tuple(TYPE_LETTERS))] = "E"
    n_others: Annotated[int, _r(0, 100)] = 8
    speed_min_mps: Annotated[float, _r(0.0, 20.0)] = 0.0
    speed_max_mps: Annotated[float, _r(0.0, 20.0)] = 3.0
    #: vessels keep this far from land [m] (no vessel hugs the shore)
    coast_clearance_m: Annotated[float, _r(0.0, 5000.0)] = 100.0
    #: and this far inside the zone boundary [m]
    zone_margin_m: Annotated[float, _r(0.0, MAX_COORD_M)] = 30.0
    #: minimum distance between two vessels [m]
    min_separation_m: Annotated[float, _r(0.0, 1000.0)] = 30.0
    #: a vessel keeps to the search zone, turning back at its edge (the zone is the area the
    #: target is searched in, as MBZIRC's arena; false: they sail out of it, most targets
    #: within the hour)
    keep_in_zone: bool = True


class Anchor(_S):
    id: VehicleId
    x: Coord
    y: Coord
    z: Height = 2.0


class Fleet(_S):
    fixed_wings: Annotated[list[VehicleId], Check(min_len=1, max_len=MAX_FIXED_WINGS)] = \
        msgspec.field(default_factory=lambda: ["fw1", "fw2", "fw3"])
    relays: Annotated[list[VehicleId], Check(max_len=MAX_RELAYS)] = msgspec.field(
        default_factory=lambda: [f"r{i}" for i in range(1, 17)])
    anchors: Annotated[list[Anchor], Check(max_len=MAX_ANCHORS)] = msgspec.field(
        default_factory=list)
    base_station: tuple[Coord, Coord, Height] = (0.0, 0.0, 2.0)
    #: number of fixed-wings used by the informed (radar) strategy (the paper: 2)
    informed_fixed_wings: Annotated[int, _r(1, MAX_FIXED_WINGS)] = 2
    #: informed: while the radar scans, fly straight legs out from the runway (towards the
    #: centres of equal strips of the first half) instead of circling it; the routes start
    #: where the legs end (docs/missions.md)
    scan_legs: bool = True


class Mission(_S):
    #: the search's time limit [s] (MBZIRC's hour): a search ends at the target's
    #: confirmation or here; plans flown without one are followed by the station's next round
    limit_s: Annotated[float, _r(1.0, 86_400.0)] = 3600.0
    #: the ground station's silence before a vehicle is lost (groundstation.vehicle_loss)
    vehicle_lost_s: Annotated[float, _r(1.0, 3600.0)] = 45.0


class Scenario(_S):
    name: str = "default"
    seed: Annotated[int, _r(0, MAX_SEED)] = 0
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

    def vessel_bounds(self) -> tuple[float, float, float, float] | None:
        """The box the vessels keep to (``vessels.keep_in_zone``: the zone's; they keep off
        the coast then too, :func:`sitl.world.vessels.turn_back`), or None."""
        return self.zone.bounds() if self.vessels.keep_in_zone else None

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


def _duration(seconds: float) -> str:
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.0f} days"


def sweep_time(s: Scenario) -> float:
    """Time [s] the whole fleet of fixed-wings takes to sweep the zone once with its camera
    footprint: zone area / (fixed-wings x speed x footprint width), turns not counted."""
    rate = len(s.fleet.fixed_wings) * s.fixed_wing.speed_mps * s.camera.footprint_width
    return s.zone.area / rate


def min_relays(s: Scenario) -> int:
    """Fewest relays the lattice over the larger zone half can have
    (:func:`groundstation.relays.lattice`: nodes ``relays.spacing_m`` apart, every point of
    the half within ``radio.range_m`` of one), spine not counted: a necessary bound, so a
    zone no fleet of ``fleet.relays`` can cover is refused before the lattice search (which
    grows with the count) runs for minutes."""
    dz = abs(s.fixed_wing.altitude_m - s.relays.altitude_m)
    reach = math.sqrt(max(s.radio.range_m**2 - dz**2, 0.0))
    if reach <= 0.0:
        return 10**9
    z, pitch = s.zone, s.relays.spacing_m

    def per_axis(length: float) -> int:
        return 1 + max(0, math.ceil((length - 2 * reach) / pitch - 1e-9))

    width = z.x_max - z.x_min
    return max(per_axis(width) * per_axis(z.split_y - z.y_min),
               per_axis(width) * per_axis(z.y_max - z.split_y))


def _validate(s: Scenario, source: str) -> Scenario:
    """The rules that tie keys together; each key's own bounds are its field's ``Check``,
    checked by :func:`albatross.config.convert` before this runs."""
    z = s.zone
    if not z.x_min < z.x_max:
        raise ConfigError(f"{source}: zone.x_max: must be above zone.x_min = {z.x_min:g}, "
                          f"got {z.x_max:g}")
    if not z.y_min < z.y_max:
        raise ConfigError(f"{source}: zone.y_max: must be above zone.y_min = {z.y_min:g}, "
                          f"got {z.y_max:g}")
    check_range(source, "zone.split_y", z.split_y, z.y_min + 1.0, z.y_max - 1.0,
                "inside the zone")
    if len(s.coast.polygon) and len(s.coast.polygon) < 3:
        raise ConfigError(f"{source}: coast.polygon: needs at least 3 vertices, got "
                          f"{len(s.coast.polygon)}")
    r = s.radar
    check_range(source, "radar.duration_s", r.duration_s, r.scan_period_s, 3600.0,
                "at least one radar.scan_period_s")
    check_range(source, "relays.spacing_m", s.relays.spacing_m, 10.0, s.radio.range_m,
                "neighbouring relays must hear each other: at most radio.range_m")
    v = s.vessels
    check_range(source, "vessels.speed_max_mps", v.speed_max_mps, v.speed_min_mps, 20.0,
                "at least vessels.speed_min_mps")
    check_range(source, "vessels.zone_margin_m", v.zone_margin_m, 0.0,
                min(z.x_max - z.x_min, z.y_max - z.y_min) / 4, "a quarter of the zone")
    f = s.fleet
    ids = list(f.fixed_wings) + list(f.relays) + [a.id for a in f.anchors]
    dup = sorted({i for i in ids if ids.count(i) > 1} | ({"base"} & set(ids)))
    if dup:
        raise ConfigError(f"{source}: fleet: repeats vehicle ids {dup} (`base` is the "
                          "ground station's)")
    check_range(source, "fleet.informed_fixed_wings", f.informed_fixed_wings, 1,
                len(f.fixed_wings), "at most the fleet's fixed-wings")
    sweep = sweep_time(s)
    if sweep > MAX_SWEEP_S:
        raise ConfigError(
            f"{source}: zone: {z.area / 1e6:g} km² takes ≈ {_duration(sweep)} to sweep once "
            f"with {len(f.fixed_wings)} fixed-wings at {s.fixed_wing.speed_mps:g} m/s and a "
            f"{s.camera.footprint_width:g} m footprint; the limit is "
            f"{_duration(MAX_SWEEP_S)}: make the zone smaller or the fleet larger")
    need = min_relays(s)
    # No relays at all: a planning-only fleet (relay_setup says so if a mission needs them).
    if f.relays and need > len(f.relays):
        raise ConfigError(
            f"{source}: fleet.relays: the relay lattice over a half of the "
            f"{(z.x_max - z.x_min) / 1e3:g} km x {(z.y_max - z.y_min) / 1e3:g} km zone needs "
            f"at least {need} relays (relays.spacing_m = {s.relays.spacing_m:g}, "
            f"radio.range_m = {s.radio.range_m:g}); the fleet lists {len(f.relays)}")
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
    # Only the points within the polygon's bounding box can be inside: one vessel's step
    # tested against the coast (each second of a simulated hour) is most often far from it.
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    near = ((pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0])
            & (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1]))
    if not near.all():
        inside[near] = point_in_polygon(pts[near], poly) if near.any() else False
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
