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

import cv2
import msgspec
import numpy as np

from albatross.config import ConfigError, check_range, load_toml
from companion.camera_model import (
    DEFAULT_CAMERA,
    CameraConfig,
    rotation_camera_to_world,
    world_to_pixel,
)
from sitl.world.vessels import TYPE_LETTERS, Vessel, vessel_faces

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

#: The HD nose camera sampled at half resolution (640×360): what frames are rendered at.
RENDER_CAMERA: CameraConfig = DEFAULT_CAMERA.scaled(0.5)


class SceneStyle(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Named look of a scene (a TOML file in ``sitl/vision/styles``).

    Required keys: ``sea_color``, ``sky_color`` (sRGB 0-255 at the zenith), ``sun_elevation_deg``,
    ``sun_azimuth_deg`` (clockwise from north), ``wave_amplitude`` [m], ``cloud_cover`` (0-1),
    ``haze`` (extinction per km), ``noise_level`` (σ of sensor noise, 0-255 units),
    ``exposure`` (gain, 1 = nominal). The others have defaults.
    """

    sea_color: tuple[float, float, float]
    sky_color: tuple[float, float, float]
    sun_elevation_deg: float
    sun_azimuth_deg: float
    wave_amplitude: float
    cloud_cover: float
    haze: float
    noise_level: float
    exposure: float
    name: str = ""
    horizon_color: tuple[float, float, float] | None = None
    sun_color: tuple[float, float, float] = (255.0, 248.0, 235.0)
    cloud_color: tuple[float, float, float] = (235.0, 235.0, 238.0)
    wave_length_m: float = 8.0
    glint: float = 1.0
    blur_px: float = 0.6
    ambient: float = 0.45


def _check_style(s: SceneStyle, src: str) -> None:
    for key in ("sea_color", "sky_color", "sun_color", "cloud_color", "horizon_color"):
        c = getattr(s, key)
        if c is not None and not all(0.0 <= x <= 255.0 for x in c):
            raise ConfigError(f"{src}: `{key}` = {list(c)} is out of range [0, 255]")
    check_range(src, "sun_elevation_deg", s.sun_elevation_deg, -10.0, 90.0)
    check_range(src, "sun_azimuth_deg", s.sun_azimuth_deg, -360.0, 360.0)
    check_range(src, "wave_amplitude", s.wave_amplitude, 0.0, 5.0)
    check_range(src, "cloud_cover", s.cloud_cover, 0.0, 1.0)
    check_range(src, "haze", s.haze, 0.0, 20.0)
    check_range(src, "noise_level", s.noise_level, 0.0, 50.0)
    check_range(src, "exposure", s.exposure, 0.05, 10.0)
    check_range(src, "wave_length_m", s.wave_length_m, 0.5, 200.0)
    check_range(src, "glint", s.glint, 0.0, 10.0)
    check_range(src, "blur_px", s.blur_px, 0.0, 10.0)
    check_range(src, "ambient", s.ambient, 0.0, 1.0)


def load_style(path: str | Path) -> SceneStyle:
    """Load and validate a style file; its ``name`` defaults to the file stem."""
    path = Path(path)
    s = load_toml(path, SceneStyle)
    _check_style(s, str(path))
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
    order and amount whatever is in view.
    """
    W, H = camera.width, camera.height
    pos = np.asarray(position_enu, float)
    rot = rotation_camera_to_world(roll, pitch, yaw, camera)
    dirs = _pixel_dirs(W, H, camera.fx, camera.cx, camera.cy)
    rays = np.empty(dirs.shape, np.float32)
    for i in range(3):  # rot @ dirs, in float64
        r = dirs[0] * rot[i, 0]
        r += dirs[1] * rot[i, 1]
        r += dirs[2] * rot[i, 2]
        rays[i] = r
    rx, ry, rz = rays
    sun = _sun_dir(style).astype(np.float32)
    zen = np.asarray(style.sky_color, np.float32)
    horizon = (np.asarray(style.horizon_color, np.float32) if style.horizon_color is not None
               else 0.55 * zen + 0.45 * np.float32(235.0))
    # Colours in BGR (OpenCV order), as the weights of _mix multiply them.
    hz_bgr = horizon[::-1]
    dz_bgr = (zen - horizon)[::-1]
    sunc_bgr = np.asarray(style.sun_color, np.float32)[::-1]
    tex = _noise_texture()
    ntex = tex.shape[0]
    down = rz < -1e-4
    sea_i = np.flatnonzero(down)
    sky_i = np.flatnonzero(~down)
    planes = np.empty((3, H * W), np.float32)  # B, G, R

    # --- sky and clouds -------------------------------------------------------------------
    sx, sy, sz = rx[sky_i], ry[sky_i], rz[sky_i]
    g, s_sun = _sky_terms(sx, sy, sz, sun)
    up = sz > 0.0
    if style.cloud_cover > 0.0 and up.any():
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
             [hz_bgr, dz_bgr, sunc_bgr, np.asarray(style.cloud_color, np.float32)[::-1]],
             planes, sky_i)
        cloud_shade = 1.0 - 0.5 * style.cloud_cover
    else:
        _mix([np.ones_like(g), g, s_sun], [hz_bgr, dz_bgr, sunc_bgr], planes, sky_i)
        cloud_shade = 1.0

    # --- sea ------------------------------------------------------------------------------
    # The wave draws come first, in the order and number they always had.
    wind = rng.uniform(0, 2 * math.pi)
    waves = []
    for i in range(6):
        lam_u = rng.uniform(0.85, 1.15)
        ang_n = rng.normal(0, 0.6)
        a_u = rng.uniform(0.6, 1.0)
        ph = rng.uniform(0, 2 * math.pi)
        waves.append((i, lam_u, ang_n, a_u, ph))
    amp = style.wave_amplitude
    foam_off = rng.uniform(0, ntex, 2) if amp > 0.5 else None
    if sea_i.size:
        _shade_sea(rx[sea_i], ry[sea_i], rz[sea_i], pos, camera, style, sun, horizon, waves,
                   wind, time_s, cloud_shade, foam_off, tex, planes, sea_i)
    img = cv2.merge(list(planes)).reshape(H, W, 3)

    # --- vessels --------------------------------------------------------------------------
    annotations: list[Annotation] = []
    ids = np.full((H, W), -1, np.int16)
    order = sorted(range(len(vessels)),
                   key=lambda i: -math.hypot(vessels[i].x - pos[0], vessels[i].y - pos[1]))
    boxes: dict[int, tuple[float, float, float, float, int]] = {}
    for idx in order:
        v = vessels[idx]
        centre = np.array([v.x, v.y, 0.0])
        rng_m = float(np.linalg.norm(centre - pos))
        uvc, zc = world_to_pixel(centre, pos, roll, pitch, yaw, camera)
        if zc[0] < 1.0 or rng_m > 8000:
            continue
        if not (-0.5 * W < uvc[0, 0] < 1.5 * W and -0.5 * H < uvc[0, 1] < 1.5 * H):
            continue
        faces = vessel_faces(v)
        allv = np.concatenate([f for f, _ in faces])
        uv_all, z_all = world_to_pixel(allv, pos, roll, pitch, yaw, camera)
        if (z_all < 0.5).any():
            continue
        x0, y0 = uv_all.min(0)
        x1, y1 = uv_all.max(0)
        if x1 < 0 or y1 < 0 or x0 > W or y0 > H:
            continue
        fogv = 1.0 - math.exp(-style.haze * rng_m / 1000.0)
        _draw_wake(img, v, pos, roll, pitch, yaw, camera, fogv, hz_bgr)
        # The vessel's pixel mask only over its box (every face lies inside it; never empty).
        bx0, by0 = max(math.floor(x0) - 2, 0), max(math.floor(y0) - 2, 0)
        bx1, by1 = min(math.ceil(x1) + 3, W), min(math.ceil(y1) + 3, H)
        mask = np.zeros((by1 - by0, bx1 - bx0), np.uint8)
        moff = np.array([bx0 * 16, by0 * 16], np.int32)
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
            lam = max(0.0, float(np.dot(nrm_f, sun)))
            shade = style.ambient * (0.8 + 0.2 * nrm_f[2]) + (1 - style.ambient) * lam
            c = np.asarray(col, np.float32) * shade * cloud_shade ** 0.5
            c = c * (1 - fogv) + horizon * fogv
            uvf, _ = world_to_pixel(verts, pos, roll, pitch, yaw, camera)
            drawn.append((float(np.linalg.norm(ctr - pos)), uvf, c[::-1]))
        drawn.sort(key=lambda d: -d[0])
        for _, uvf, c in drawn:
            pts = np.round(uvf * 16).astype(np.int32).reshape(-1, 1, 2)
            cv2.fillPoly(img, [pts], [float(x) for x in c], cv2.LINE_AA, shift=4)
            cv2.fillPoly(mask, [pts - moff], 1, cv2.LINE_8, shift=4)
        ids[by0:by1, bx0:bx1][mask > 0] = idx
        area = int(mask.sum())
        boxes[idx] = (max(0.0, x0), max(0.0, y0), min(float(W), x1), min(float(H), y1), area)
    counts = np.bincount((ids[ids >= 0]).ravel(), minlength=len(vessels)) if boxes else []
    for idx, (x0, y0, x1, y1, area) in boxes.items():
        if x1 - x0 < 2.0 or y1 - y0 < 2.0 or area == 0:
            continue
        if counts[idx] < 0.3 * area:
            continue
        annotations.append(Annotation(vessels[idx].letter, idx, x0, y0, x1, y1))
    annotations.sort(key=lambda a: a.index)

    # --- sensor ---------------------------------------------------------------------------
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
    return RenderResult(img.astype(np.uint8), annotations)


def _shade_sea(rx: np.ndarray, ry: np.ndarray, rz: np.ndarray, pos: np.ndarray,
               camera: CameraConfig, style: SceneStyle, sun: np.ndarray, horizon: np.ndarray,
               waves: list[tuple[int, float, float, float, float]], wind: float, time_s: float,
               cloud_shade: float, foam_off: np.ndarray | None, tex: np.ndarray,
               planes: np.ndarray, at: np.ndarray) -> None:
    """Shade the sea seen along the n downward rays (rx, ry, rz) into the BGR float32
    ``planes`` (3, H·W) at the flat pixel indices ``at``."""
    ntex = tex.shape[0]
    t = np.divide(-float(pos[2]), rz, dtype=np.float64).astype(np.float32)  # range to the sea
    dx = rx * t  # ground point relative to the camera
    dy = ry * t
    # Pixel footprint on the sea (m): distance × angular pixel size / grazing sine.
    foot = t / camera.fx / np.maximum(-rz, 0.02)
    nx = np.zeros_like(t)
    ny = np.zeros_like(t)
    amp = style.wave_amplitude
    lam0 = style.wave_length_m
    ph_arg = np.empty_like(t)
    att = np.empty_like(t)
    for i, lam_u, ang_n, a_u, ph in waves:
        lam = lam0 * (0.45 + 0.9 * (i / 5.0) ** 1.2) * lam_u
        k = 2 * math.pi / lam
        ang = wind + ang_n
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
    g, s_sun = _sky_terms(ux, uy, uz, sun)
    sun_k = max(0.0, math.sin(math.radians(style.sun_elevation_deg)))
    body = nz * 0.25
    body += 0.55 + 0.45 * sun_k
    body -= 0.25
    body *= 1 - fres
    fres *= cloud_shade  # from here on: the reflected sky's weight
    sunw = s_sun * fres
    # Sun glint: Blinn-Phong on the half vector between sun and reflected-view.
    if style.glint > 0 and style.sun_elevation_deg > -2:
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
    weights = [body, fres, g * fres, sunw]
    colors = [np.asarray(style.sea_color, np.float32)[::-1], horizon[::-1],
              (np.asarray(style.sky_color, np.float32) - horizon)[::-1],
              np.asarray(style.sun_color, np.float32)[::-1]]
    # Whitecaps when the sea is rough.
    if foam_off is not None:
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
    # Haze: extinction per km; the sky far from zenith is already horizon-coloured. (Clamping
    # the exponent at -80 changes nothing: 1 - e^-80 is 1 in float32.)
    if style.haze > 0:
        fog = np.minimum(t, 20000.0)
        fog *= -style.haze
        fog /= 1000.0
        np.maximum(fog, -80.0, out=fog)
        np.exp(fog, out=fog)  # 1 - fog
        for w in weights:
            w *= fog
        weights[1] += 1 - fog
    _mix(weights, colors, planes, at)


def _draw_wake(img: np.ndarray, v: Vessel, pos: np.ndarray, roll: float, pitch: float,
               yaw: float, camera: CameraConfig, fogv: float, hz_bgr: np.ndarray) -> None:
    """A V-shaped foam wake behind a moving vessel, and a foam ring at the waterline."""
    from sitl.world.vessels import VESSEL_TYPES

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
