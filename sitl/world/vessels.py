"""The seven vessel types A-G: dimensions, shape and colours, and their 3-D meshes.

The types are data (``sitl/world/data/vessel_types.toml``); this module validates that file,
builds a
jittered instance of a type (:func:`sample_appearance`) and turns an instance at a world pose into
coloured planar faces (:func:`vessel_faces`) that the camera renderer fills.

World frame: local ENU metres (x east, y north, z up, sea at z = 0). A vessel's heading is the
aviation/nautical convention: clockwise from north, radians.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np

from albatross.config import ConfigError, check_range, load_toml
from albatross.scenario import point_in_polygon

__all__ = [
    "VesselPart",
    "VesselType",
    "VesselAppearance",
    "Vessel",
    "TYPE_LETTERS",
    "TARGET_TYPE",
    "VESSEL_TYPES",
    "DATA_FILE",
    "load_vessel_types",
    "sample_appearance",
    "vessel_faces",
    "vessel_corners",
    "step_vessel",
    "turn_back",
]

DATA_FILE = Path(__file__).with_name("data") / "vessel_types.toml"
TYPE_LETTERS: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G")
TARGET_TYPE = "E"


class VesselPart(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """A box on deck: ``x0..x1`` fractions of the length from the stern, ``half_width`` a
    fraction of the beam, ``z0..z1`` metres above the waterline, sRGB colour."""

    x0: float
    x1: float
    half_width: float
    z0: float
    z1: float
    color: tuple[int, int, int]


class VesselType(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """One vessel type as described in the data file."""

    name: str
    length_m: float
    beam_m: float
    height_m: float
    freeboard_m: float
    bow_fraction: float
    hull_color: tuple[int, int, int]
    deck_color: tuple[int, int, int]
    size_jitter: float
    color_jitter: float
    speed_max_mps: float
    parts: list[VesselPart] = msgspec.field(default_factory=list)


def _validate(letter: str, t: VesselType, source: str) -> None:
    check_range(source, f"{letter}.length_m", t.length_m, 1.0, 400.0)
    check_range(source, f"{letter}.beam_m", t.beam_m, 0.5, t.length_m)
    check_range(source, f"{letter}.height_m", t.height_m, 0.2, 100.0)
    check_range(source, f"{letter}.freeboard_m", t.freeboard_m, 0.1, t.height_m)
    check_range(source, f"{letter}.bow_fraction", t.bow_fraction, 0.0, 0.8)
    check_range(source, f"{letter}.size_jitter", t.size_jitter, 0.0, 0.3)
    check_range(source, f"{letter}.color_jitter", t.color_jitter, 0.0, 60.0)
    check_range(source, f"{letter}.speed_max_mps", t.speed_max_mps, 0.0, 20.0)
    for i, p in enumerate(t.parts):
        key = f"{letter}.parts[{i}]"
        check_range(source, f"{key}.x0", p.x0, 0.0, 1.0)
        check_range(source, f"{key}.x1", p.x1, p.x0, 1.0)
        check_range(source, f"{key}.half_width", p.half_width, 0.0, 0.5)
        check_range(source, f"{key}.z1", p.z1, p.z0, t.height_m + 1e-9)
    for key, c in (("hull_color", t.hull_color), ("deck_color", t.deck_color)):
        if not all(0 <= v <= 255 for v in c):
            raise ConfigError(f"{source}: `{letter}.{key}` = {list(c)} is out of range [0, 255]")


def load_vessel_types(path: str | Path = DATA_FILE) -> dict[str, VesselType]:
    """Load and validate a vessel-type file; keys are the letters A-G.

    Raises
    ------
    ConfigError
        On a missing type, unknown key or out-of-range value, naming the key and the file.
    """
    table = load_toml(path, dict[str, VesselType])
    missing = [k for k in TYPE_LETTERS if k not in table]
    if missing:
        raise ConfigError(f"{path}: vessel types {missing} missing")
    for letter, t in table.items():
        if letter not in TYPE_LETTERS:
            raise ConfigError(f"{path}: `{letter}` is not a vessel type letter A-G")
        _validate(letter, t, str(path))
    return {k: table[k] for k in TYPE_LETTERS}


#: The shipped vessel types, letter -> :class:`VesselType`.
VESSEL_TYPES: dict[str, VesselType] = load_vessel_types()


class VesselAppearance(msgspec.Struct, frozen=True):
    """A jittered instance of a type: scale factor and per-surface colours (float sRGB)."""

    letter: str
    scale: float
    hull_color: tuple[float, float, float]
    deck_color: tuple[float, float, float]
    part_colors: tuple[tuple[float, float, float], ...]


class Vessel(msgspec.Struct):
    """A vessel in the world: type letter, ENU position [m], heading [rad, cw from north],
    speed [m/s] and its appearance."""

    letter: str
    x: float
    y: float
    heading: float
    speed: float
    appearance: VesselAppearance


def _jitter(c: tuple[int, int, int], s: float, rng: np.random.Generator) -> tuple[float, ...]:
    # Common brightness shift plus a small per-channel tint.
    v = np.asarray(c, float) + rng.normal(0.0, s) + rng.normal(0.0, s * 0.5, 3)
    return tuple(float(x) for x in np.clip(v, 0.0, 255.0))


def sample_appearance(
    letter: str, rng: np.random.Generator, types: dict[str, VesselType] | None = None
) -> VesselAppearance:
    """Draw one instance of type ``letter``: size within ±2σ, colours jittered."""
    t = (types or VESSEL_TYPES)[letter]
    scale = float(1.0 + np.clip(rng.normal(0.0, t.size_jitter), -2 * t.size_jitter,
                                2 * t.size_jitter))
    return VesselAppearance(
        letter=letter,
        scale=scale,
        hull_color=_jitter(t.hull_color, t.color_jitter, rng),  # type: ignore[arg-type]
        deck_color=_jitter(t.deck_color, t.color_jitter, rng),  # type: ignore[arg-type]
        part_colors=tuple(_jitter(p.color, t.color_jitter, rng) for p in t.parts),  # type: ignore[misc]
    )


def _hull_outline(t: VesselType, n_bow: int = 4) -> np.ndarray:
    """Deck outline (x, y) in the body frame, counter-clockwise seen from above, stern at x=0."""
    L, hb = t.length_m, t.beam_m / 2
    xb = L * (1.0 - t.bow_fraction)
    pts = [(0.0, -hb * 0.92), (xb, -hb)]
    for k in range(1, n_bow):
        s = k / n_bow
        pts.append((xb + s * (L - xb), -hb * math.sqrt(1 - s * s)))
    pts.append((L, 0.0))
    for k in range(n_bow - 1, 0, -1):
        s = k / n_bow
        pts.append((xb + s * (L - xb), hb * math.sqrt(1 - s * s)))
    pts += [(xb, hb), (0.0, hb * 0.92)]
    return np.asarray(pts)


def _box(x0: float, x1: float, hw: float, z0: float, z1: float) -> list[np.ndarray]:
    """Five visible faces (no bottom) of an axis-aligned box, vertices (4, 3), outward order."""
    c = np.array([[x0, -hw], [x1, -hw], [x1, hw], [x0, hw]])
    faces = [np.column_stack([c, np.full(4, z1)])]
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        faces.append(np.array([[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1],
                               [a[0], a[1], z1]]))
    return faces


def vessel_faces(
    vessel: Vessel, types: dict[str, VesselType] | None = None
) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """World-frame faces of a vessel: list of (vertices (k, 3) ENU, sRGB colour).

    Faces are planar polygons whose vertices run counter-clockwise seen from outside, so the
    outward normal is ``(v1 - v0) × (v2 - v0)``; the renderer uses it for back-face culling
    and shading.
    """
    t = (types or VESSEL_TYPES)[vessel.letter]
    app = vessel.appearance
    s = app.scale
    outline = _hull_outline(t) * s
    fb = t.freeboard_m * s
    # Centre the hull about its midship so that (x, y) is the vessel's centre.
    outline[:, 0] -= t.length_m * s / 2
    faces: list[tuple[np.ndarray, tuple[float, float, float]]] = []
    n = len(outline)
    deck = np.column_stack([outline, np.full(n, fb)])
    faces.append((deck, app.deck_color))
    for i in range(n):
        a, b = outline[i], outline[(i + 1) % n]
        # Hull sides flare slightly: waterline 6 % narrower than the deck edge.
        faces.append((np.array([[a[0] * 0.98, a[1] * 0.94, 0.0], [b[0] * 0.98, b[1] * 0.94, 0.0],
                                [b[0], b[1], fb], [a[0], a[1], fb]]), app.hull_color))
    for p, col in zip(t.parts, app.part_colors, strict=True):
        x0 = (p.x0 - 0.5) * t.length_m * s
        x1 = (p.x1 - 0.5) * t.length_m * s
        for f in _box(x0, x1, p.half_width * t.beam_m * s, p.z0 * s, p.z1 * s):
            faces.append((f, col))
    # Body (x fwd, y port, z up) -> ENU with heading ψ clockwise from north.
    ch, sh = math.cos(vessel.heading), math.sin(vessel.heading)
    fwd = np.array([sh, ch])
    port = np.array([-ch, sh])
    out = []
    for verts, col in faces:
        xy = verts[:, :1] * fwd + verts[:, 1:2] * port
        w = np.column_stack([xy[:, 0] + vessel.x, xy[:, 1] + vessel.y, verts[:, 2]])
        out.append((w, col))
    return out


def vessel_corners(vessel: Vessel, types: dict[str, VesselType] | None = None) -> np.ndarray:
    """All mesh vertices of a vessel in ENU, (n, 3): what its bounding box is taken over."""
    return np.concatenate([f for f, _ in vessel_faces(vessel, types)])


def _mirror(x, y, h, step, bounds: tuple[float, float, float, float]) -> np.ndarray:
    x0, x1, y0, y1 = bounds
    dx = step * np.sin(h)
    h = np.where(((x + dx < x0) & (dx < 0)) | ((x + dx > x1) & (dx > 0)), -h, h)
    dy = step * np.cos(h)
    return np.where(((y + dy < y0) & (dy < 0)) | ((y + dy > y1) & (dy > 0)), np.pi - h, h)


def turn_back(x, y, heading, step, bounds: tuple[float, float, float, float],
              land: np.ndarray | None = None):
    """``heading`` (radians clockwise from north; floats or arrays alike) mirrored off each
    edge of ``bounds`` (x_min, x_max, y_min, y_max) that a step of length ``step`` from
    (x, y) would cross outwards: a vessel that keeps to an area turns back at its edge. A
    vessel outside it heading in, or moving along an edge, keeps its heading. With ``land``
    (a polygon, (n, 2)), one whose step would end ashore turns about."""
    h = _mirror(x, y, np.asarray(heading, float), step, bounds)
    if land is not None and len(land) >= 3:
        ends = np.stack(np.broadcast_arrays(x + step * np.sin(h), y + step * np.cos(h)), -1)
        ashore = point_in_polygon(ends.reshape(-1, 2), land).reshape(np.shape(h))
        h = _mirror(x, y, np.where(ashore, h + np.pi, h), step, bounds)
    h = np.mod(h, 2 * math.pi)
    return float(h) if h.ndim == 0 else h


def step_vessel(vessel: Vessel, dt: float, rng: np.random.Generator,
                turn_sigma_rad_s: float = 0.02,
                bounds: tuple[float, float, float, float] | None = None,
                land: np.ndarray | None = None) -> None:
    """Advance a vessel by ``dt`` seconds: straight at its speed, heading doing a slow random
    walk (σ ``turn_sigma_rad_s`` per √s); with ``bounds``, turned back at their edge and
    about before ``land`` (:func:`turn_back`). The random draws do not depend on either."""
    vessel.heading = (vessel.heading + rng.normal(0.0, turn_sigma_rad_s * math.sqrt(dt))) % (
        2 * math.pi)
    if bounds is not None:
        vessel.heading = turn_back(vessel.x, vessel.y, vessel.heading, vessel.speed * dt,
                                   bounds, land)
    vessel.x += vessel.speed * math.sin(vessel.heading) * dt
    vessel.y += vessel.speed * math.cos(vessel.heading) * dt
