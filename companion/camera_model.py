"""Pinhole model of the nose camera: intrinsics, extrinsics from attitude, world <-> pixel.

Conventions
-----------
World
    Local ENU metres: x east, y north, z up; the sea surface is z = 0.
Attitude
    Aviation Euler angles (z-y-x, body FRD relative to NED): yaw ψ = heading clockwise from
    north, pitch θ nose-up positive, roll φ right-wing-down positive, all radians.
    ``R_nb = Rz(ψ) · Ry(θ) · Rx(φ)`` maps body FRD to NED.
Camera
    OpenCV optical frame: x right, y down in the image, z along the optical axis. The camera looks
    forward, tilted ``tilt_deg`` (20°) down from the body x axis. Pixel (u, v) has its origin at
    the top-left corner of the top-left pixel; the centre of pixel (i, j) is (i + 0.5, j + 0.5).

A point p projects as ``[u, v, 1]ᵀ ∝ K · R_cb · R_bn · M_ne · (p − c)`` with c the camera (vehicle)
position and ``M_ne`` the ENU->NED axis swap.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np

from albatross.config import ConfigError, check_range, load_toml

__all__ = [
    "CameraConfig",
    "CameraSpec",
    "DEFAULT_CAMERA",
    "CAMERA_FILE",
    "load_camera_config",
    "rotation_body_to_ned",
    "rotation_camera_to_world",
    "world_to_pixel",
    "pixel_to_ground",
    "pixel_rays",
]

CAMERA_FILE = Path(__file__).with_name("data") / "camera.toml"

# ENU <-> NED axis swap (its own inverse).
_M_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


class CameraConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Intrinsics and mounting of the nose camera.

    ``hfov_deg`` sets the focal length ``fx = fy = (width / 2) / tan(hfov / 2)``; the principal
    point is the image centre. ``tilt_deg`` is the downward tilt of the optical axis from the body
    x axis. ``scaled(s)`` gives the same camera at another resolution.
    """

    width: int = 1280
    height: int = 720
    hfov_deg: float = 70.0
    tilt_deg: float = 20.0

    @property
    def fx(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def cx(self) -> float:
        """Principal point, x [px]."""
        return self.width / 2

    @property
    def cy(self) -> float:
        """Principal point, y [px]."""
        return self.height / 2

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual symbol
        """3×3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fx, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, s: float) -> CameraConfig:
        """The same camera sampled at ``s`` times the resolution."""
        return msgspec.structs.replace(
            self, width=int(round(self.width * s)), height=int(round(self.height * s))
        )

    @property
    def R_bc(self) -> np.ndarray:  # noqa: N802
        """Camera axes expressed in body FRD (columns: x right, y down, optical axis)."""
        t = math.radians(self.tilt_deg)
        s, c = math.sin(t), math.cos(t)
        return np.array([[0.0, -s, c], [1.0, 0.0, 0.0], [0.0, c, s]])


def load_camera_config(path: str | Path = CAMERA_FILE) -> CameraConfig:
    """Load and validate a camera TOML file (keys as :class:`CameraConfig`)."""
    cfg = load_toml(path, CameraConfig)
    src = str(path)
    check_range(src, "width", cfg.width, 16, 16384)
    check_range(src, "height", cfg.height, 16, 16384)
    check_range(src, "hfov_deg", cfg.hfov_deg, 1.0, 170.0)
    check_range(src, "tilt_deg", cfg.tilt_deg, -90.0, 90.0)
    return cfg


DEFAULT_CAMERA: CameraConfig = load_camera_config()


class CameraSpec(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """The camera of a vehicle (its config's ``[camera]`` section): the ideal pinhole the
    flight code projects with and, for a real lens, its measured calibration.

    ``width``, ``height``, ``hfov_deg`` and ``tilt_deg`` are :class:`CameraConfig`'s (defaults:
    ``companion/data/camera.toml``); frames reach the detector in that pinhole, at that size.
    ``matrix = [fx, fy, cx, cy]`` and ``distortion = [k1, k2, p1, p2, k3]`` (``k3`` may be left
    out) are an OpenCV calibration of the real camera, in the pixels of the frames the device
    delivers and OpenCV's pixel convention (pixel centres at integers): when given, every frame
    is rectified to the ideal pinhole before the detector sees it
    (:class:`companion.camera.VideoCaptureSource`). A simulated camera renders the pinhole
    itself and ignores them.
    """

    width: int = DEFAULT_CAMERA.width
    height: int = DEFAULT_CAMERA.height
    hfov_deg: float = DEFAULT_CAMERA.hfov_deg
    tilt_deg: float = DEFAULT_CAMERA.tilt_deg
    matrix: tuple[float, float, float, float] | None = None
    distortion: tuple[float, ...] | None = None

    @property
    def pinhole(self) -> CameraConfig:
        """The ideal pinhole (what :mod:`companion.vision` projects boxes with)."""
        return CameraConfig(self.width, self.height, self.hfov_deg, self.tilt_deg)

    @property
    def calibrated(self) -> bool:
        """Whether frames are rectified (a measured matrix is given)."""
        return self.matrix is not None

    def camera_matrix(self) -> np.ndarray:
        """The measured 3×3 matrix of the real camera (ValueError if none is given)."""
        if self.matrix is None:
            raise ValueError("no measured camera matrix")
        fx, fy, cx, cy = self.matrix
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """The distortion coefficients (zeros when only a matrix is given)."""
        return np.array(self.distortion if self.distortion is not None else (0.0,) * 5, float)

    def validate(self, source: str, section: str = "camera") -> CameraSpec:
        """Check the values (ConfigError naming ``source`` and the key); returns self."""
        check_range(source, f"{section}.width", self.width, 16, 16384)
        check_range(source, f"{section}.height", self.height, 16, 16384)
        check_range(source, f"{section}.hfov_deg", self.hfov_deg, 1.0, 170.0)
        check_range(source, f"{section}.tilt_deg", self.tilt_deg, -90.0, 90.0)
        if self.distortion is not None:
            if self.matrix is None:
                raise ConfigError(f"{source}: `{section}.distortion` needs `{section}.matrix`: "
                                  "distortion coefficients mean something only with the "
                                  "camera matrix they were measured with")
            if len(self.distortion) not in (4, 5):
                raise ConfigError(f"{source}: `{section}.distortion` = {list(self.distortion)} "
                                  "must be [k1, k2, p1, p2] or [k1, k2, p1, p2, k3]")
            for i, k in enumerate(self.distortion):
                if not math.isfinite(k) or abs(k) > 100.0:
                    raise ConfigError(f"{source}: `{section}.distortion[{i}]` = {k} is not a "
                                      "lens's coefficient (finite, |k| <= 100)")
        if self.matrix is not None:
            fx, fy, cx, cy = self.matrix
            for key, v in (("fx", fx), ("fy", fy)):
                if not (math.isfinite(v) and v > 0.0):
                    raise ConfigError(f"{source}: `{section}.matrix` {key} = {v} must be a "
                                      "positive focal length [px]")
            for key, v in (("cx", cx), ("cy", cy)):
                if not (math.isfinite(v) and v >= 0.0):
                    raise ConfigError(f"{source}: `{section}.matrix` {key} = {v} must be a "
                                      "pixel coordinate (>= 0)")
            if not 0.5 < fx / fy < 2.0:
                raise ConfigError(f"{source}: `{section}.matrix` fx/fy = {fx / fy:.3g}: not "
                                  "one camera's focal lengths (give [fx, fy, cx, cy])")
        return self


def rotation_body_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R_nb = Rz(ψ) Ry(θ) Rx(φ)``: body FRD vector -> NED."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rotation_camera_to_world(
    roll: float, pitch: float, yaw: float, camera: CameraConfig = DEFAULT_CAMERA
) -> np.ndarray:
    """``R_wc``: camera optical-frame vector -> ENU world vector."""
    return _M_NE @ rotation_body_to_ned(roll, pitch, yaw) @ camera.R_bc


def world_to_pixel(
    points_enu: np.ndarray,
    position_enu: np.ndarray,
    roll: float,
    pitch: float,
    yaw: float,
    camera: CameraConfig = DEFAULT_CAMERA,
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into the image.

    Parameters
    ----------
    points_enu : (n, 3) or (3,) array
        Points in ENU metres.
    position_enu : (3,) array
        Camera (vehicle) position in ENU metres.
    roll, pitch, yaw : float
        Vehicle attitude [rad] (see module conventions).
    camera : CameraConfig
        Intrinsics and tilt.

    Returns
    -------
    uv : (n, 2) array
        Pixel coordinates; meaningless where ``depth <= 0``.
    depth : (n,) array
        Distance along the optical axis [m]; ``<= 0`` means behind the camera.
    """
    p = np.atleast_2d(np.asarray(points_enu, float))
    d = p - np.asarray(position_enu, float)[None, :]
    pc = d @ rotation_camera_to_world(roll, pitch, yaw, camera)  # = (R_wcᵀ dᵀ)ᵀ
    z = pc[:, 2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    u = camera.fx * pc[:, 0] / zs + camera.cx
    v = camera.fx * pc[:, 1] / zs + camera.cy
    return np.column_stack([u, v]), z


def pixel_rays(
    u: np.ndarray, v: np.ndarray, roll: float, pitch: float, yaw: float,
    camera: CameraConfig = DEFAULT_CAMERA,
) -> np.ndarray:
    """Unit ray directions in ENU through pixels (u, v); shape ``u.shape + (3,)``."""
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    dc = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fx, np.ones_like(u)], -1)
    dw = dc @ rotation_camera_to_world(roll, pitch, yaw, camera).T
    return dw / np.linalg.norm(dw, axis=-1, keepdims=True)


def pixel_to_ground(
    u: np.ndarray | float,
    v: np.ndarray | float,
    position_enu: np.ndarray,
    roll: float,
    pitch: float,
    yaw: float,
    ground_z: float = 0.0,
    camera: CameraConfig = DEFAULT_CAMERA,
) -> np.ndarray:
    """Intersect the rays through pixels (u, v) with the plane z = ``ground_z``.

    Returns
    -------
    (..., 3) array
        ENU points on the plane; NaN where the ray does not hit it in front of the camera
        (at or above the horizon).
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    r = pixel_rays(u, v, roll, pitch, yaw, camera)
    pos = np.asarray(position_enu, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z - pos[2]) / r[..., 2]
    t = np.where((t > 0) & np.isfinite(t), t, np.nan)
    return pos + r * t[..., None]
