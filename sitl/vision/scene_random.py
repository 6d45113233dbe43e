"""Continuous scene randomisation for the detector's training frames.

The shipped detector learnt five fixed scene styles, each jittered a little per frame
(:func:`sitl.vision.renderer.perturb_style`); light between or beyond them (a bright turquoise
sea under a high sun) it never saw, and there it called white boats the target. Here every
frame draws its whole scene instead, each parameter uniformly from a closed range of
:class:`SceneRanges` (``sitl/vision/scene_ranges.toml``): sun elevation and azimuth, the sea,
sky, horizon, sun and cloud colours (in HSV, so that a range is a family of plausible colours,
not three unrelated channels), cloud cover, haze, waves, glint, ambient light, sensor noise,
blur and exposure.

The held-out styles (``sitl/vision/styles/heldout/``) measure the detector in light no training
saw, so the ranges must leave them out, and :func:`load_scene_ranges` refuses ranges that do
not: each held-out style must lie outside at least :data:`MIN_KEYS_OUTSIDE` ranges, each by
more than :data:`MARGIN` of that range's width. Every draw lies inside every range, so it
differs from each held-out style in at least two parameters by at least that margin: no
training frame is a held-out scene or near one, by construction rather than by luck.

Randomness only from the ``numpy.random.Generator`` passed in: a frame's scene depends on its
seed alone.
"""

from __future__ import annotations

import colorsys
import math
from functools import lru_cache
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np

from albatross.config import Check, ConfigError, load_toml
from sitl.vision.renderer import SceneStyle, heldout_styles

__all__ = [
    "SceneRanges",
    "SCENE_RANGES_FILE",
    "MARGIN",
    "MIN_KEYS_OUTSIDE",
    "RANDOM_SCENE_NAME",
    "load_scene_ranges",
    "default_scene_ranges",
    "random_style",
    "scene_features",
    "outside_keys",
    "check_heldout_excluded",
]

SCENE_RANGES_FILE = Path(__file__).with_name("scene_ranges.toml")
#: How far outside a range a held-out style must lie, as a share of the range's width.
MARGIN = 0.05
#: In how many parameters a held-out style must lie outside the ranges.
MIN_KEYS_OUTSIDE = 2
#: The ``name`` of a drawn style (what a dataset's ``meta.jsonl`` records as its style).
RANDOM_SCENE_NAME = "random"
#: Below this saturation a colour is grey and its hue says nothing: such a hue is never
#: counted as outside a hue range (nor held against a style inside one).
GREY_SATURATION = 0.05


#: A range ``[lo, hi]`` of angles (hue, azimuth), of shares (saturation, value, cloud cover) and of
#: other quantities, each end within the bounds a style's key of that kind has.
AngleRange = Annotated[tuple[float, float], Check(0.0, 360.0)]
UnitRange = Annotated[tuple[float, float], Check(0.0, 1.0)]


class SceneRanges(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Closed ranges ``[lo, hi]`` a random scene's parameters are drawn from, uniformly.

    Colours are HSV: hue in degrees, saturation and value 0-1 (value 1 = 255 in sRGB). The
    horizon's hue is drawn from ``horizon_warm_hue_deg`` with chance ``p_warm_horizon``, else
    from ``horizon_hue_deg``; the sun's colour has value 1. The others are
    :class:`~sitl.vision.renderer.SceneStyle`'s keys of the same name.
    """

    sun_elevation_deg: Annotated[tuple[float, float], Check(-10.0, 90.0)]
    sun_azimuth_deg: AngleRange
    sea_hue_deg: AngleRange
    sea_saturation: UnitRange
    sea_value: UnitRange
    sky_hue_deg: AngleRange
    sky_saturation: UnitRange
    sky_value: UnitRange
    horizon_hue_deg: AngleRange
    horizon_warm_hue_deg: AngleRange
    p_warm_horizon: Annotated[float, Check(0.0, 1.0)]
    horizon_saturation: UnitRange
    horizon_value: UnitRange
    sun_hue_deg: AngleRange
    sun_saturation: UnitRange
    cloud_hue_deg: AngleRange
    cloud_saturation: UnitRange
    cloud_value: UnitRange
    cloud_cover: UnitRange
    haze: Annotated[tuple[float, float], Check(0.0, 20.0)]
    wave_amplitude: Annotated[tuple[float, float], Check(0.0, 5.0)]
    wave_length_m: Annotated[tuple[float, float], Check(0.5, 200.0)]
    glint: Annotated[tuple[float, float], Check(0.0, 10.0)]
    ambient: UnitRange
    noise_level: Annotated[tuple[float, float], Check(0.0, 50.0)]
    blur_px: Annotated[tuple[float, float], Check(0.0, 10.0)]
    exposure: Annotated[tuple[float, float], Check(0.05, 10.0)]

    def intervals(self) -> dict[str, list[tuple[float, float]]]:
        """Each drawn parameter's ranges (the horizon's hue has two: bluish and warm)."""
        out: dict[str, list[tuple[float, float]]] = {}
        for f in msgspec.structs.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                out[f.name] = [v]
        out["horizon_hue_deg"] = [self.horizon_hue_deg, self.horizon_warm_hue_deg]
        del out["horizon_warm_hue_deg"]
        return out


def _validate(r: SceneRanges, source: str) -> SceneRanges:
    for key, ivs in r.intervals().items():
        for lo, hi in ivs:
            if lo > hi:
                raise ConfigError(f"{source}: {key}: a range is [lo, hi] with lo <= hi, got "
                                  f"[{lo:g}, {hi:g}]")
    check_heldout_excluded(r, source)
    return r


def load_scene_ranges(path: str | Path = SCENE_RANGES_FILE) -> SceneRanges:
    """Load and validate a ranges file: every key's bounds, ``lo <= hi``, and that the
    held-out styles lie outside (:func:`check_heldout_excluded`); errors name file and key."""
    return _validate(load_toml(path, SceneRanges), str(path))


@lru_cache(maxsize=1)
def default_scene_ranges() -> SceneRanges:
    """The shipped ranges, ``sitl/vision/scene_ranges.toml``."""
    return load_scene_ranges(SCENE_RANGES_FILE)


def _hsv_rgb(h_deg: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb((h_deg % 360.0) / 360.0, s, v)
    return (255.0 * r, 255.0 * g, 255.0 * b)


def random_style(rng: np.random.Generator, ranges: SceneRanges | None = None) -> SceneStyle:
    """Draw one scene, every parameter uniform in its range (see the module docstring).

    The draws come in a fixed order from ``rng``, so the same generator state gives the same
    scene."""
    r = ranges or default_scene_ranges()

    def u(iv: tuple[float, float]) -> float:
        return float(rng.uniform(iv[0], iv[1]))

    sea = _hsv_rgb(u(r.sea_hue_deg), u(r.sea_saturation), u(r.sea_value))
    sky = _hsv_rgb(u(r.sky_hue_deg), u(r.sky_saturation), u(r.sky_value))
    warm = rng.random() < r.p_warm_horizon
    horizon = _hsv_rgb(u(r.horizon_warm_hue_deg if warm else r.horizon_hue_deg),
                       u(r.horizon_saturation), u(r.horizon_value))
    sun = _hsv_rgb(u(r.sun_hue_deg), u(r.sun_saturation), 1.0)
    cloud = _hsv_rgb(u(r.cloud_hue_deg), u(r.cloud_saturation), u(r.cloud_value))
    return SceneStyle(
        sea_color=sea, sky_color=sky, horizon_color=horizon, sun_color=sun, cloud_color=cloud,
        sun_elevation_deg=u(r.sun_elevation_deg), sun_azimuth_deg=u(r.sun_azimuth_deg),
        wave_amplitude=u(r.wave_amplitude), wave_length_m=u(r.wave_length_m),
        cloud_cover=u(r.cloud_cover), haze=u(r.haze), glint=u(r.glint), ambient=u(r.ambient),
        noise_level=u(r.noise_level), blur_px=u(r.blur_px), exposure=u(r.exposure),
        name=RANDOM_SCENE_NAME)


def _hsv(c: tuple[float, float, float]) -> tuple[float, float, float]:
    h, s, v = colorsys.rgb_to_hsv(*(x / 255.0 for x in c))
    return 360.0 * h, s, v


def scene_features(style: SceneStyle) -> dict[str, float]:
    """A style's values in the terms of :class:`SceneRanges` (its colours as HSV; a missing
    horizon colour as the renderer makes it from the sky's). A grey colour's hue is NaN."""
    horizon = style.horizon_color
    if horizon is None:  # the renderer's default (renderer._Palette.of)
        horizon = tuple(0.55 * c + 0.45 * 235.0 for c in style.sky_color)
    out: dict[str, float] = {}
    for part, c in (("sea", style.sea_color), ("sky", style.sky_color), ("horizon", horizon),
                    ("sun", style.sun_color), ("cloud", style.cloud_color)):
        h, s, v = _hsv(c)
        out[f"{part}_hue_deg"] = h if s >= GREY_SATURATION else math.nan
        out[f"{part}_saturation"] = s
        if part != "sun":
            out[f"{part}_value"] = v
    for key in ("sun_elevation_deg", "cloud_cover", "haze", "wave_amplitude",
                "wave_length_m", "glint", "ambient", "noise_level", "blur_px", "exposure"):
        out[key] = float(getattr(style, key))
    out["sun_azimuth_deg"] = float(style.sun_azimuth_deg) % 360.0
    return out


def outside_keys(style: SceneStyle, ranges: SceneRanges, margin: float = 0.0
                 ) -> dict[str, float]:
    """The parameters in which ``style`` lies outside ``ranges`` by more than ``margin`` × the
    range's width, each with how far (in widths; the nearest range where a key has two).
    ``margin=0`` gives every parameter outside at all; none means the style is inside."""
    feats = scene_features(style)
    out: dict[str, float] = {}
    for key, ivs in ranges.intervals().items():
        x = feats[key]
        if math.isnan(x):
            continue  # a grey colour's hue
        dist = math.inf
        for lo, hi in ivs:
            width = max(hi - lo, 1e-12)
            dist = min(dist, max(lo - x, x - hi, 0.0) / width)
        if dist > margin:
            out[key] = dist
    return out


def check_heldout_excluded(ranges: SceneRanges, source: str = "<scene ranges>") -> None:
    """Refuse ranges that hold a held-out style: each must lie outside at least
    :data:`MIN_KEYS_OUTSIDE` ranges by more than :data:`MARGIN` of their width."""
    for style in heldout_styles():
        out = outside_keys(style, ranges, MARGIN)
        if len(out) < MIN_KEYS_OUTSIDE:
            raise ConfigError(
                f"{source}: the ranges come within {MARGIN:.0%} of held-out style "
                f"{style.name!r} in all but {len(out)} parameter(s) ({', '.join(out) or 'none'}); "
                f"it must lie outside at least {MIN_KEYS_OUTSIDE}, so that no training frame "
                f"is near it")
