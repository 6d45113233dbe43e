"""Nose-camera renderer (numpy + OpenCV, CPU only) with exact bounding-box annotations.

A frame is drawn per pixel from the camera rays (those of :func:`companion.camera_model.pixel_rays`,
rotated from a grid built once per camera); sky and sea pixels are shaded apart, in float32:

* sky: a gradient from the horizon colour to ``sky_color`` with the sun's disc and halo, and
  clouds from a tileable noise texture projected on a cloud layer (``cloud_cover`` sets how much
  of it is cloud);
* sea: ray-plane intersection with z = 0; a sum of directional waves gives the surface normal
  (filtered by the pixel footprint so the far sea does not alias); the colour blends
  ``sea_color`` with the reflected sky by Schlick's Fresnel term, plus a Blinn-Phong sun glint;
* haze: exponential fog towards the horizon colour, ``haze`` per kilometre;
* vessels: the faces of :func:`sitl.world.vessels.vessel_faces`, back-face culled, Lambert-shaded by
  the sun, drawn far to near with anti-aliased ``cv2.fillPoly``, each with a foam wake;
* sensor: exposure, Gaussian blur, shot-and-read noise, 8-bit quantisation.

Each visible vessel gives an :class:`Annotation` whose box is the extent of its projected mesh
clipped to the image; a vessel mostly hidden (< 30 % of its pixels visible) or under 2 px is not
annotated. Randomness only from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path
from typing import Annotated, NamedTuple

import cv2
import msgspec
import numpy as np

from albatross.config import Check, load_toml
from companion.camera_model import (
    DEFAULT_CAMERA,
    CameraConfig,
    rotation_camera_to_world,
    world_to_pixel,
)
from sitl.world.vessels import TYPE_LETTERS, VESSEL_TYPES, Vessel, vessel_faces

__all__ = [
    "SceneStyle",
    "Annotation",
    "RenderResult",
    "STYLE_DIR",
    "HELDOUT_STYLE_DIR",
    "load_style",
    "shipped_styles",
    "heldout_styles",
    "perturb_style",
    "render_frame",
    "RENDER_CAMERA",
]

STYLE_DIR = Path(__file__).with_name("styles")
HELDOUT_STYLE_DIR = STYLE_DIR / "heldout"

RGB = tuple[float, float, float]
#: An sRGB colour of a style file, each channel 0-255.
RGB255 = Annotated[RGB, Check(0.0, 255.0)]

#: The HD nose camera sampled at half resolution (640×360): what frames are rendered at.
RENDER_CAMERA: CameraConfig = DEFAULT_CAMERA.scaled(0.5)


class SceneStyle(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Named look of a scene (a TOML file in ``sitl/vision/styles``).

    Required keys: ``sea_color``, ``sky_color`` (sRGB 0-255 at the zenith), ``sun_elevation_deg``,
    ``sun_azimuth_deg`` (clockwise from north), ``wave_amplitude`` [m], ``cloud_cover`` (0-1),
    ``haze`` (extinction per km), ``noise_level`` (σ of sensor noise, 0-255 units),
    ``exposure`` (gain, 1 = nominal). The others have defaults.
    """

    sea_color: RGB255
    sky_color: RGB255
    sun_elevation_deg: Annotated[float, Check(-10.0, 90.0)]
    sun_azimuth_deg: Annotated[float, Check(-360.0, 360.0)]
    wave_amplitude: Annotated[float, Check(0.0, 5.0)]
    cloud_cover: Annotated[float, Check(0.0, 1.0)]
    haze: Annotated[float, Check(0.0, 20.0)]
    noise_level: Annotated[float, Check(0.0, 50.0)]
    exposure: Annotated[float, Check(0.05, 10.0)]
    name: str = ""
    horizon_color: RGB255 | None = None
    sun_color: RGB255 = (255.0, 248.0, 235.0)
    cloud_color: RGB255 = (235.0, 235.0, 238.0)
    wave_length_m: Annotated[float, Check(0.5, 200.0)] = 8.0
    glint: Annotated[float, Check(0.0, 10.0)] = 1.0
    blur_px: Annotated[float, Check(0.0, 10.0)] = 0.6
    ambient: Annotated[float, Check(0.0, 1.0)] = 0.45


def load_style(path: str | Path) -> SceneStyle:
    """Load and validate a style file; its ``name`` defaults to the file stem."""
    path = Path(path)
    s = load_toml(path, SceneStyle)  # every key's bounds: its field's Check
    if not s.name:
        s = msgspec.structs.replace(s, name=path.stem)
    return s


def shipped_styles() -> list[SceneStyle]:
    """The training styles shipped in ``sitl/vision/styles/*.toml`` (the held-out one excluded)."""
    return [load_style(p) for p in sorted(STYLE_DIR.glob("*.toml"))]


def heldout_styles() -> list[SceneStyle]:
    """Styles in ``sitl/vision/styles/heldout/``: never used for training."""
    return [load_style(p) for p in sorted(HELDOUT_STYLE_DIR.glob("*.toml"))]


def perturb_style(style: SceneStyle, rng: np.random.Generator) -> SceneStyle:
    """Per-frame variation around a style (weather within a day): ±8 sRGB colour shifts, sun
    azimuth ±40°, elevation ±5°, wave amplitude, haze and exposure ×U(0.75, 1.3), ±0.12 cloud."""

    def col(c: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if c is None:
            return None
        return tuple(float(x) for x in np.clip(np.asarray(c) + rng.normal(0, 8, 3), 0, 255))

    def mul(x: float, lo: float = 0.75, hi: float = 1.3) -> float:
        return float(x * rng.uniform(lo, hi))

    return msgspec.structs.replace(
        style,
        sea_color=col(style.sea_color),
        sky_color=col(style.sky_color),
        horizon_color=col(style.horizon_color),
        sun_azimuth_deg=float(style.sun_azimuth_deg + rng.uniform(-40, 40)),
        sun_elevation_deg=float(np.clip(style.sun_elevation_deg + rng.uniform(-5, 5), -5, 90)),
        wave_amplitude=mul(style.wave_amplitude),
        haze=mul(style.haze),
        exposure=mul(style.exposure, 0.85, 1.15),
        cloud_cover=float(np.clip(style.cloud_cover + rng.uniform(-0.12, 0.12), 0, 1)),
        noise_level=mul(style.noise_level),
        blur_px=mul(style.blur_px, 0.6, 1.4),
    )


class Annotation(msgspec.Struct, frozen=True):
    """Box of one vessel in pixels: (x0, y0) top-left, (x1, y1) bottom-right, plus its index in
    the vessel list and type letter."""

    letter: str
    index: int
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def class_id(self) -> int:
        """0..6 for A..G."""
        return TYPE_LETTERS.index(self.letter)


class RenderResult(msgspec.Struct):
    """A rendered frame (H, W, 3) uint8 **BGR** (OpenCV order) and its annotations."""

    image: np.ndarray
    annotations: list[Annotation]


@lru_cache(maxsize=4)
def _noise_texture(seed: int = 7, size: int = 256) -> np.ndarray:
    """Tileable fractal noise in [0, 1] (fixed: the texture is part of the renderer, not of the
    frame's randomness; a frame picks a random offset into it)."""
    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for octave in (4, 8, 16, 32, 64):
        g = rng.random((octave, octave)).astype(np.float32)
        g = np.tile(g, (3, 3))
        up = cv2.resize(g, (size * 3, size * 3), interpolation=cv2.INTER_CUBIC)
        acc += amp * up[size:2 * size, size:2 * size]
        total += amp
        amp *= 0.55
    acc /= total
    acc = (acc - acc.min()) / (acc.max() - acc.min())
    return acc


def _sun_dir(style: SceneStyle) -> np.ndarray:
    el, az = math.radians(style.sun_elevation_deg), math.radians(style.sun_azimuth_deg)
    return np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@lru_cache(maxsize=8)
def _pixel_dirs(width: int, height: int, fx: float, cx: float, cy: float) -> np.ndarray:
    """Unit directions through the pixel centres in the camera frame, (3, H·W) float64.

    Rotated to the world they are :func:`pixel_rays` (a rotation keeps their length), so the grid
    is built once per camera instead of once per frame."""
    uu, vv = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = np.stack([((uu - cx) / fx).ravel(), ((vv - cy) / fx).ravel(), np.ones(uu.size)])
    d /= np.linalg.norm(d, axis=0)
    d.flags.writeable = False
    return d


def _sample_wrap(tex: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``tex`` (wrapping) at the 1-D float32 coordinates ``mx``, ``my``.

    ``cv2.remap`` wants 2-D maps under 32767 a side, so the points go in as rows of 1024."""
    n = mx.size
    cols = 1024
    rows = max(1, -(-n // cols))
    m = np.zeros((2, rows * cols), np.float32)
    m[0, :n] = mx
    m[1, :n] = my
    out = cv2.remap(tex, m[0].reshape(rows, cols), m[1].reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    return out.ravel()[:n]


def _sky_terms(x: np.ndarray, y: np.ndarray, z: np.ndarray,
               sun: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-ray factors of the sky radiance for unit rays (x, y, z): the sky is
    ``horizon + (zenith - horizon) · g + sun_color · s`` with (g, s) returned."""
    g = np.power(np.clip(z, 0.0, 1.0), 0.45)
    cosang = x * sun[0]
    cosang += y * sun[1]
    cosang += z * sun[2]
    np.clip(cosang, -1.0, 1.0, out=cosang)
    s = np.power(np.clip(cosang, 0.0, 1.0), 16)
    s *= 0.25
    np.add(s, 2.0, out=s, where=cosang > 0.9997)  # the sun's disc
    return g, s


def _mix(weights: list[np.ndarray], colors: list[np.ndarray], out: np.ndarray,
         at: np.ndarray) -> None:
    """Write Σ_k weights[k] (n,) × colors[k] (3,) into the planes ``out`` (3, H·W) at the n
    flat pixel indices ``at`` (plain loops: BLAS threads stall on a busy CPU)."""
    acc = np.empty_like(weights[0])
    tmp = np.empty_like(acc)
    for ch in range(3):
        np.multiply(weights[0], colors[0][ch], out=acc)
        for w, col in zip(weights[1:], colors[1:], strict=True):
            np.multiply(w, col[ch], out=tmp)
            acc += tmp
        out[ch][at] = acc


class _Palette(NamedTuple):
    """The scene's light, from its style: the sun's direction (float32, world frame), the horizon
    colour (RGB) and the sky's colours in BGR, the order of the image planes they are mixed
    into."""

    sun: np.ndarray
    horizon: np.ndarray
    horizon_bgr: np.ndarray
    zenith_minus_horizon_bgr: np.ndarray
    sun_bgr: np.ndarray

    @classmethod
    def of(cls, style: SceneStyle) -> _Palette:
        zen = np.asarray(style.sky_color, np.float32)
        horizon = (np.asarray(style.horizon_color, np.float32) if style.horizon_color is not None
                   else 0.55 * zen + 0.45 * np.float32(235.0))
        return cls(_sun_dir(style).astype(np.float32), horizon, horizon[::-1],
                   (zen - horizon)[::-1], np.asarray(style.sun_color, np.float32)[::-1])


class _SeaState(NamedTuple):
    """The frame's random sea: wind direction, six wave components ``(i, λ jitter, direction
    jitter, amplitude jitter, phase)`` and the whitecap texture offset (None on a calm sea)."""

    wind: float
    waves: list[tuple[int, float, float, float, float]]
    foam_off: np.ndarray | None


def render_frame(
    position_enu: np.ndarray,
    roll: float,
    pitch: float,
    yaw: float,
    vessels: list[Vessel],
    style: SceneStyle,
    rng: np.random.Generator,
    camera: CameraConfig = RENDER_CAMERA,
    time_s: float = 0.0,
) -> RenderResult:
    """Render what the nose camera sees.

    Parameters
    ----------
    position_enu : (3,) array
        Camera position, ENU metres (z = height above the sea).
    roll, pitch, yaw : float
        Vehicle attitude [rad], aviation convention (see :mod:`companion.camera_model`).
    vessels : list of Vessel
        Vessels in the world.
    style : SceneStyle
        Scene look (use :func:`perturb_style` for per-frame variation).
    rng : numpy.random.Generator
        Source of all randomness in the frame (wave phases, cloud offset, noise).
    camera : CameraConfig
        Camera at the render resolution (default: the HD camera at half resolution, 640×360).
    time_s : float
        Scene time, moves the waves.

    Notes
    -----
    Sky and sea pixels are shaded apart, each only where it is seen, in float32, and every
    colour is a weighted sum of a few style colours. The generator is drawn from in a fixed
    order and amount whatever is in view: the cloud offset (when clouds are seen), the sea
    state, the sensor noise. The shipped detector was trained on these frames, so the steps
    below keep the exact arithmetic (and order) they had (``tests/test_renderer.py`` pins
    frames bit for bit).
    """
    W, H = camera.width, camera.height
    pos = np.asarray(position_enu, float)
    rx, ry, rz = _camera_rays(roll, pitch, yaw, camera)
    light = _Palette.of(style)
    tex = _noise_texture()
    down = rz < -1e-4
    sea_i = np.flatnonzero(down)
    sky_i = np.flatnonzero(~down)
    planes = np.empty((3, H * W), np.float32)  # B, G, R
    cloud_shade = _shade_sky(rx[sky_i], ry[sky_i], rz[sky_i], pos, style, light, tex, rng,
                             planes, sky_i)
    sea = _draw_sea_state(style, tex.shape[0], rng)
    if sea_i.size:
        _shade_sea(rx[sea_i], ry[sea_i], rz[sea_i], pos, camera, style, light, sea, time_s,
                   cloud_shade, tex, planes, sea_i)
    img = cv2.merge(list(planes)).reshape(H, W, 3)
    annotations = _draw_vessels(img, vessels, pos, roll, pitch, yaw, camera, style, light,
                                cloud_shade)
    return RenderResult(_apply_sensor(img, style, rng), annotations)


def _camera_rays(roll: float, pitch: float, yaw: float, camera: CameraConfig) -> np.ndarray:
    """Unit world-frame rays through every pixel, (3, H·W) float32 (x, y, z planes)."""
    rot = rotation_camera_to_world(roll, pitch, yaw, camera)
    dirs = _pixel_dirs(camera.width, camera.height, camera.fx, camera.cx, camera.cy)
    rays = np.empty(dirs.shape, np.float32)
    for i in range(3):  # rot @ dirs, in float64
        r = dirs[0] * rot[i, 0]
        r += dirs[1] * rot[i, 1]
        r += dirs[2] * rot[i, 2]
        rays[i] = r
    return rays


def _shade_sky(sx: np.ndarray, sy: np.ndarray, sz: np.ndarray, pos: np.ndarray,
               style: SceneStyle, light: _Palette, tex: np.ndarray, rng: np.random.Generator,
               planes: np.ndarray, at: np.ndarray) -> float:
    """Shade the sky and clouds seen along the upward rays (sx, sy, sz) into ``planes`` at the
    flat pixel indices ``at``; return the clouds' dimming of the sunlight (1 without clouds).

    Clouds come from the noise texture projected on a layer 1500 m up; the texture offset is
    drawn from ``rng`` only when clouds are on and some ray rises."""
    ntex = tex.shape[0]
    g, s_sun = _sky_terms(sx, sy, sz, light.sun)
    up = sz > 0.0
    if not (style.cloud_cover > 0.0 and up.any()):
        _mix([np.ones_like(g), g, s_sun],
             [light.horizon_bgr, light.zenith_minus_horizon_bgr, light.sun_bgr], planes, at)
        return 1.0
    hcl = 1500.0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(up, hcl / np.maximum(sz, 1e-3), 0.0)
    off = rng.uniform(0, ntex, 2)
    scale = ntex / 3000.0
    mx = ((sx * s + pos[0]) * scale + off[0]) % ntex
    my = ((sy * s + pos[1]) * scale + off[1]) % ntex
    n = _sample_wrap(tex, mx.astype(np.float32), my.astype(np.float32))
    thr = 1.0 - style.cloud_cover
    dens = _smoothstep(thr - 0.08, thr + 0.25, n)
    dens *= _smoothstep(0.0, 0.08, sz)  # clouds thin out into the horizon haze
    clear = 1 - dens
    _mix([clear, g * clear, s_sun * clear, (0.75 + 0.25 * n) * dens],
         [light.horizon_bgr, light.zenith_minus_horizon_bgr, light.sun_bgr,
          np.asarray(style.cloud_color, np.float32)[::-1]],
         planes, at)
    return 1.0 - 0.5 * style.cloud_cover


def _draw_sea_state(style: SceneStyle, ntex: int, rng: np.random.Generator) -> _SeaState:
    """Draw the sea's randomness, in the order and number it always had (whether or not any
    sea is in view, so the sensor noise that follows sees the same generator state)."""
    wind = rng.uniform(0, 2 * math.pi)
    waves = []
    for i in range(6):
        lam_u = rng.uniform(0.85, 1.15)
        ang_n = rng.normal(0, 0.6)
        a_u = rng.uniform(0.6, 1.0)
        ph = rng.uniform(0, 2 * math.pi)
        waves.append((i, lam_u, ang_n, a_u, ph))
    foam_off = rng.uniform(0, ntex, 2) if style.wave_amplitude > 0.5 else None
    return _SeaState(wind, waves, foam_off)


def _shade_sea(rx: np.ndarray, ry: np.ndarray, rz: np.ndarray, pos: np.ndarray,
               camera: CameraConfig, style: SceneStyle, light: _Palette, sea: _SeaState,
               time_s: float, cloud_shade: float, tex: np.ndarray, planes: np.ndarray,
               at: np.ndarray) -> None:
    """Shade the sea seen along the n downward rays (rx, ry, rz) into the BGR float32
    ``planes`` (3, H·W) at the flat pixel indices ``at``.

    Each term is a weight per ray on a style colour (sea body, reflected horizon and sky, sun,
    foam), mixed once at the end."""
    t = np.divide(-float(pos[2]), rz, dtype=np.float64).astype(np.float32)  # range to the sea
    dx = rx * t  # ground point relative to the camera
    dy = ry * t
    # Pixel footprint on the sea (m): distance × angular pixel size / grazing sine.
    foot = t / camera.fx / np.maximum(-rz, 0.02)
    nx, ny, nz = _wave_normals(dx, dy, foot, pos, style, sea, time_s)
    weights = _sea_reflection(rx, ry, rz, nx, ny, nz, style, light, cloud_shade)
    if style.glint > 0 and style.sun_elevation_deg > -2:
        _add_glint(weights[3], rx, ry, rz, nx, ny, nz, style, light.sun, cloud_shade)
    colors = [np.asarray(style.sea_color, np.float32)[::-1], light.horizon_bgr,
              light.zenith_minus_horizon_bgr, light.sun_bgr]
    if sea.foam_off is not None:
        _add_whitecaps(weights, colors, dx, dy, foot, pos, style.wave_amplitude, sea.foam_off,
                       tex)
    if style.haze > 0:
        _add_haze(weights, t, style.haze)
    _mix(weights, colors, planes, at)


def _wave_normals(dx: np.ndarray, dy: np.ndarray, foot: np.ndarray, pos: np.ndarray,
                  style: SceneStyle, sea: _SeaState, time_s: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals of the sum of the six directional waves at the sea points (dx, dy) relative
    to the camera, each wave filtered by the pixel footprint ``foot`` so the far sea does not
    alias."""
    nx = np.zeros_like(dx)
    ny = np.zeros_like(dx)
    amp = style.wave_amplitude
    lam0 = style.wave_length_m
    ph_arg = np.empty_like(dx)
    att = np.empty_like(dx)
    for i, lam_u, ang_n, a_u, ph in sea.waves:
        lam = lam0 * (0.45 + 0.9 * (i / 5.0) ** 1.2) * lam_u
        k = 2 * math.pi / lam
        ang = sea.wind + ang_n
        kx, ky = k * math.cos(ang), k * math.sin(ang)
        a = amp * (lam / lam0) * 0.5 * a_u
        omega = math.sqrt(9.81 * k)
        # Footprint filtering against aliasing; below e^-50 a wave adds nothing visible, and
        # the clamp keeps exp off its slow underflow path.
        np.multiply(foot, k, out=att)
        np.square(att, out=att)
        att *= -0.5
        np.maximum(att, -50.0, out=att)
        np.exp(att, out=att)
        # Phase: the constant part (camera position, time, phase) reduced in float64.
        const = (kx * pos[0] + ky * pos[1] - omega * time_s + ph) % (2 * math.pi)
        np.multiply(dx, kx, out=ph_arg)
        ph_arg += dy * ky
        ph_arg += const
        c = np.cos(ph_arg, out=ph_arg)
        c *= a * k
        c *= att
        nx -= (kx / k) * c
        ny -= (ky / k) * c
    nrm = np.sqrt(nx * nx + ny * ny + 1.0)
    nx /= nrm
    ny /= nrm
    nz = 1.0 / nrm
    return nx, ny, nz


def _sea_reflection(rx: np.ndarray, ry: np.ndarray, rz: np.ndarray, nx: np.ndarray,
                    ny: np.ndarray, nz: np.ndarray, style: SceneStyle, light: _Palette,
                    cloud_shade: float) -> list[np.ndarray]:
    """Weights of the sea body and of the sky reflected about the wave normal (Schlick's
    Fresnel term), on ``[sea, horizon, zenith - horizon, sun]`` colours."""
    # Reflect the view ray about the wave normal.
    dn = rx * nx
    dn += ry * ny
    dn += rz * nz
    dn2 = 2 * dn
    ux = rx - dn2 * nx
    uy = ry - dn2 * ny
    uz = np.abs(rz - dn2 * nz)
    cos_i = np.clip(-dn, 0.0, 1.0)
    fres = np.power(1 - cos_i, 5)
    fres *= 0.98
    fres += 0.02
    g, s_sun = _sky_terms(ux, uy, uz, light.sun)
    sun_k = max(0.0, math.sin(math.radians(style.sun_elevation_deg)))
    body = nz * 0.25
    body += 0.55 + 0.45 * sun_k
    body -= 0.25
    body *= 1 - fres
    fres *= cloud_shade  # from here on: the reflected sky's weight
    sunw = s_sun * fres
    return [body, fres, g * fres, sunw]


def _add_glint(sunw: np.ndarray, rx: np.ndarray, ry: np.ndarray, rz: np.ndarray,
               nx: np.ndarray, ny: np.ndarray, nz: np.ndarray, style: SceneStyle,
               sun: np.ndarray, cloud_shade: float) -> None:
    """Add the sun glint to the sun's weight ``sunw``: Blinn-Phong on the half vector between
    the sun and the reversed view ray."""
    hx, hy, hz = sun[0] - rx, sun[1] - ry, sun[2] - rz
    hn = np.sqrt(hx * hx + hy * hy + hz * hz)
    q = hx * nx
    q += hy * ny
    q += hz * nz
    q /= hn
    # q**400 < 2e-39 for q <= 0.8: only the pixels above that are raised (the slow part).
    lit = np.flatnonzero(q > 0.8)
    if lit.size:
        spec = np.power(np.minimum(q[lit], 1.0), 400)
        sunw[lit] += (style.glint * 900.0 * cloud_shade / 255.0) * spec


def _add_whitecaps(weights: list[np.ndarray], colors: list[np.ndarray], dx: np.ndarray,
                   dy: np.ndarray, foot: np.ndarray, pos: np.ndarray, amp: float,
                   foam_off: np.ndarray, tex: np.ndarray) -> None:
    """Whitecaps on a rough sea: the brightest texels of the noise texture (a 6 m texel), more
    of them the higher the waves, faded out where a pixel covers more than ~0.5 m."""
    ntex = tex.shape[0]
    ox = (pos[0] / 6.0 + foam_off[0]) % ntex
    oy = (pos[1] / 6.0 + foam_off[1]) % ntex
    wm = _sample_wrap(tex, (dx / 6.0 + ox) % ntex, (dy / 6.0 + oy) % ntex)
    foam = _smoothstep(0.93 - 0.05 * min(amp, 2.0), 1.0, wm)
    foam *= np.exp(np.maximum(foot / -0.5, -50.0))
    keep = 1 - foam
    for w in weights:
        w *= keep
    weights.append(foam * 230.0)
    colors.append(np.ones(3, np.float32))


def _add_haze(weights: list[np.ndarray], t: np.ndarray, haze: float) -> None:
    """Haze: extinction ``haze`` per km along the range ``t`` towards the horizon colour (the
    weight of index 1); the sky far from zenith is already horizon-coloured. (Clamping the
    exponent at -80 changes nothing: 1 - e^-80 is 1 in float32.)"""
    fog = np.minimum(t, 20000.0)
    fog *= -haze
    fog /= 1000.0
    np.maximum(fog, -80.0, out=fog)
    np.exp(fog, out=fog)  # 1 - fog
    for w in weights:
        w *= fog
    weights[1] += 1 - fog


def _draw_vessels(img: np.ndarray, vessels: list[Vessel], pos: np.ndarray, roll: float,
                  pitch: float, yaw: float, camera: CameraConfig, style: SceneStyle,
                  light: _Palette, cloud_shade: float) -> list[Annotation]:
    """Draw the vessels in view far to near (each with its wake) into ``img`` and annotate the
    ones seen enough (see the module docstring), in the order of ``vessels``."""
    W, H = camera.width, camera.height
    ids = np.full((H, W), -1, np.int16)  # which vessel each pixel shows, -1: none
    order = sorted(range(len(vessels)),
                   key=lambda i: -math.hypot(vessels[i].x - pos[0], vessels[i].y - pos[1]))
    boxes: dict[int, tuple[float, float, float, float, int]] = {}
    for idx in order:
        v = vessels[idx]
        seen = _vessel_in_view(v, pos, roll, pitch, yaw, camera)
        if seen is None:
            continue
        faces, rng_m, (x0, y0, x1, y1) = seen
        fogv = 1.0 - math.exp(-style.haze * rng_m / 1000.0)
        _draw_wake(img, v, pos, roll, pitch, yaw, camera, fogv, light.horizon_bgr)
        # The vessel's pixel mask only over its box (every face lies inside it; never empty).
        bx0, by0 = max(math.floor(x0) - 2, 0), max(math.floor(y0) - 2, 0)
        bx1, by1 = min(math.ceil(x1) + 3, W), min(math.ceil(y1) + 3, H)
        mask = np.zeros((by1 - by0, bx1 - bx0), np.uint8)
        moff = np.array([bx0 * 16, by0 * 16], np.int32)
        drawn = _lit_faces(faces, pos, roll, pitch, yaw, camera, style, light, cloud_shade, fogv)
        for uvf, c in drawn:
            pts = np.round(uvf * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(img, [pts], [float(x) for x in c], cv2.LINE_AA, shift=4)
            cv2.fillPoly(mask, [pts - moff], 1, cv2.LINE_8, shift=4)
        ids[by0:by1, bx0:bx1][mask > 0] = idx
        area = int(mask.sum())
        boxes[idx] = (max(0.0, x0), max(0.0, y0), min(float(W), x1), min(float(H), y1), area)
    counts = np.bincount((ids[ids >= 0]).ravel(), minlength=len(vessels)) if boxes else []
    annotations: list[Annotation] = []
    for idx, (x0, y0, x1, y1, area) in boxes.items():
        if x1 - x0 < 2.0 or y1 - y0 < 2.0 or area == 0:
            continue
        if counts[idx] < 0.3 * area:
            continue  # mostly hidden behind nearer vessels
        annotations.append(Annotation(vessels[idx].letter, idx, x0, y0, x1, y1))
    annotations.sort(key=lambda a: a.index)
    return annotations


def _vessel_in_view(v: Vessel, pos: np.ndarray, roll: float, pitch: float, yaw: float,
                    camera: CameraConfig
                    ) -> tuple[list, float, tuple[float, float, float, float]] | None:
    """The vessel's faces, its range [m] and its projected extent (x0, y0, x1, y1) [px], or None
    when it is behind the camera, beyond 8 km, far off the image or partly behind the lens."""
    W, H = camera.width, camera.height
    centre = np.array([v.x, v.y, 0.0])
    rng_m = float(np.linalg.norm(centre - pos))
    uvc, zc = world_to_pixel(centre, pos, roll, pitch, yaw, camera)
    if zc[0] < 1.0 or rng_m > 8000:
        return None
    if not (-0.5 * W < uvc[0, 0] < 1.5 * W and -0.5 * H < uvc[0, 1] < 1.5 * H):
        return None
    faces = vessel_faces(v)
    allv = np.concatenate([f for f, _ in faces])
    uv_all, z_all = world_to_pixel(allv, pos, roll, pitch, yaw, camera)
    if (z_all < 0.5).any():
        return None
    x0, y0 = uv_all.min(0)
    x1, y1 = uv_all.max(0)
    if x1 < 0 or y1 < 0 or x0 > W or y0 > H:
        return None
    return faces, rng_m, (x0, y0, x1, y1)


def _lit_faces(faces: list, pos: np.ndarray, roll: float, pitch: float, yaw: float,
               camera: CameraConfig, style: SceneStyle, light: _Palette, cloud_shade: float,
               fogv: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The front faces of a vessel as (projected vertices [px], BGR colour), far to near: each
    Lambert-shaded by the sun over an ambient term, dimmed by the clouds and fogged by ``fogv``
    towards the horizon colour."""
    drawn = []
    for verts, col in faces:
        e1, e2 = verts[1] - verts[0], verts[2] - verts[0]
        nrm_f = np.cross(e1, e2)
        ln = np.linalg.norm(nrm_f)
        if ln < 1e-9:
            continue
        nrm_f /= ln
        ctr = verts.mean(0)
        if np.dot(nrm_f, ctr - pos) >= 0:
            continue  # back face
        lam = max(0.0, float(np.dot(nrm_f, light.sun)))
        shade = style.ambient * (0.8 + 0.2 * nrm_f[2]) + (1 - style.ambient) * lam
        c = np.asarray(col, np.float32) * shade * cloud_shade ** 0.5
        c = c * (1 - fogv) + light.horizon * fogv
        uvf, _ = world_to_pixel(verts, pos, roll, pitch, yaw, camera)
        drawn.append((float(np.linalg.norm(ctr - pos)), uvf, c[::-1]))
    drawn.sort(key=lambda d: -d[0])
    return [(uvf, c) for _, uvf, c in drawn]


def _apply_sensor(img: np.ndarray, style: SceneStyle, rng: np.random.Generator) -> np.ndarray:
    """The camera's sensor on the float32 scene: exposure, optical blur, shot-and-read noise
    (σ growing with the square root of the signal) and 8-bit quantisation."""
    img *= np.float32(style.exposure)
    if style.blur_px > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_px)
    if style.noise_level > 0:
        sig = np.clip(img, 1, 255)
        sig /= 128.0
        np.sqrt(sig, out=sig)
        sig *= style.noise_level
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        noise *= sig
        img += noise
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8)


def _draw_wake(img: np.ndarray, v: Vessel, pos: np.ndarray, roll: float, pitch: float,
               yaw: float, camera: CameraConfig, fogv: float, hz_bgr: np.ndarray) -> None:
    """A V-shaped foam wake behind a moving vessel, and a foam ring at the waterline."""
    t = VESSEL_TYPES[v.letter]
    L = t.length_m * v.appearance.scale
    B = t.beam_m * v.appearance.scale
    ch, sh = math.cos(v.heading), math.sin(v.heading)
    fwd = np.array([sh, ch, 0.0])
    port = np.array([-ch, sh, 0.0])
    c = np.array([v.x, v.y, 0.0])
    wl = L * (0.3 + 0.5 * v.speed)
    polys = []
    if v.speed > 0.2:
        # Two fading segments of a V-shaped wake, opening at ~20°.
        for k, alpha in ((0, 0.3), (1, 0.14)):
            a0, a1 = L * 0.3 - k * wl, L * 0.3 - (k + 1) * wl
            w0, w1 = B * 0.55 + k * wl * 0.18, B * 0.55 + (k + 1) * wl * 0.18
            polys.append((np.array([c + fwd * a0 + port * w0, c + fwd * a1 + port * w1,
                                    c + fwd * a1 - port * w1, c + fwd * a0 - port * w0]), alpha))
    polys.append((np.array([c + fwd * L * 0.55, c + fwd * L * 0.1 + port * B * 0.65,
                            c - fwd * L * 0.55 + port * B * 0.6,
                            c - fwd * L * 0.55 - port * B * 0.6,
                            c + fwd * L * 0.1 - port * B * 0.65]), 0.4))
    foam = np.float32(235.0) * (1 - fogv) + hz_bgr * fogv
    for poly, alpha in polys:
        uv, z = world_to_pixel(poly, pos, roll, pitch, yaw, camera)
        if (z < 0.5).any():
            continue
        x0, y0 = np.floor(uv.min(0)).astype(int) - 1
        x1, y1 = np.ceil(uv.max(0)).astype(int) + 2
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, img.shape[1]), min(y1, img.shape[0])
        if x1 <= x0 or y1 <= y0:
            continue
        m = np.zeros((y1 - y0, x1 - x0), np.float32)
        pts = np.round((uv - [x0, y0]) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(m, [pts], 1.0, cv2.LINE_AA, shift=4)
        m = cv2.GaussianBlur(m, (0, 0), 0.8)[..., None] * alpha
        sub = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = sub * (1 - m) + foam * m
