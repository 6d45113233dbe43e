"""SITL backend of the companion's camera interface: renders the world from the vehicle's truth.

:class:`SimCamera` satisfies ``companion.camera.FrameSource``. It renders with
:func:`sitl.vision.renderer.render_frame` from two callables into the world: the vehicle's true pose
``(t, position_enu, roll, pitch, yaw)`` and the current vessel list.

Rendering a frame costs ~0.15 s of CPU, far more than a mission step, so whole-mission runs
skip the frames that would show sea and sky only: with ``skip_empty`` (the mission world sets
it) a frame is rendered only when some vessel lies in front of the camera, inside the image
(with a margin), at least ``min_px`` pixels long there and, with ``max_range_m``, within that
slant range; otherwise :meth:`SimCamera.read` returns None, which the vision pipeline treats
as "no frame". The detector's false alarms on empty sea are thus not simulated.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from companion.camera_model import CameraConfig, world_to_pixel
from companion.detector_config import MAX_RANGE_M
from sitl.vision.renderer import RENDER_CAMERA, RenderResult, SceneStyle, render_frame
from sitl.world.vessels import VESSEL_TYPES, Vessel

__all__ = ["SimCamera", "vessel_in_view", "SKIP_BEYOND_M"]

#: Missions render a frame only with a vessel within this slant range: 50 m past the range
#: the vision pipeline reports detections within (the projected box lands a little off).
SKIP_BEYOND_M = MAX_RANGE_M + 50.0

Pose = tuple[float, np.ndarray, float, float, float]


class SimCamera:
    """Rendered nose camera.

    Parameters
    ----------
    truth_pose : callable
        ``() -> (t, position_enu (3,), roll, pitch, yaw)``, the vehicle's ground truth.
    vessels : callable
        ``() -> list[Vessel]`` in the world now.
    style : SceneStyle
        Scene look.
    rng : numpy.random.Generator
        Randomness of the renders (sensor noise, wave phases).
    camera : CameraConfig
        Render resolution/intrinsics (default 640×360 half-HD).
    skip_empty : bool
        Render only frames with a vessel in view (see the module notes).
    min_px : float
        Smallest apparent vessel length [px] that counts as "in view".
    """

    def __init__(self, truth_pose: Callable[[], Pose], vessels: Callable[[], list[Vessel]],
                 style: SceneStyle, rng: np.random.Generator,
                 camera: CameraConfig = RENDER_CAMERA, skip_empty: bool = False,
                 min_px: float = 3.0, max_range_m: float | None = None) -> None:
        self._pose = truth_pose
        self._vessels = vessels
        self.style = style
        self._rng = rng
        self.camera = camera
        self.skip_empty = skip_empty
        self.min_px = min_px
        self.max_range_m = max_range_m
        #: Annotations of the last frame (ground truth, for logging and tests).
        self.last: RenderResult | None = None
        self.rendered = 0
        self.skipped = 0

    def read(self) -> tuple[float, np.ndarray] | None:
        """Render the current view (None: skipped, nothing in view)."""
        t, pos, roll, pitch, yaw = self._pose()
        pos = np.asarray(pos, float)
        vessels = self._vessels()
        if self.skip_empty and not vessel_in_view(pos, roll, pitch, yaw, vessels, self.camera,
                                                  self.min_px, max_range_m=self.max_range_m):
            self.skipped += 1
            return None
        self.rendered += 1
        self.last = render_frame(pos, roll, pitch, yaw, vessels, self.style, self._rng,
                                 self.camera, time_s=t)
        return t, self.last.image


def vessel_in_view(pos: np.ndarray, roll: float, pitch: float, yaw: float,
                   vessels: list[Vessel], camera: CameraConfig, min_px: float = 3.0,
                   margin_px: float = 20.0, max_range_m: float | None = None) -> bool:
    """Whether any vessel's centre projects into the image (± ``margin_px``) in front of the
    camera with an apparent length of at least ``min_px`` pixels (and within
    ``max_range_m`` slant range, if given)."""
    if not vessels:
        return False
    xyz = np.array([[v.x, v.y, 0.0] for v in vessels])
    uv, z = world_to_pixel(xyz, pos, roll, pitch, yaw, camera)
    rng = np.linalg.norm(xyz - pos, axis=1)
    length = np.array([VESSEL_TYPES[v.letter].length_m * v.appearance.scale for v in vessels])
    ok = ((z > 1.0) & (uv[:, 0] > -margin_px) & (uv[:, 0] < camera.width + margin_px)
          & (uv[:, 1] > -margin_px) & (uv[:, 1] < camera.height + margin_px)
          & (camera.fx * length / np.maximum(rng, 1.0) >= min_px))
    if max_range_m is not None:
        ok &= rng <= max_range_m
    return bool(ok.any())
