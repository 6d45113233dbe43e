"""SITL backend of the companion's camera interface: renders the world from the vehicle's truth.

:class:`SimCamera` satisfies ``companion.camera.FrameSource``. It renders with
:func:`sitl.renderer.render_frame` from two callables into the world: the vehicle's true pose
``(t, position_enu, roll, pitch, yaw)`` and the current vessel list.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from companion.camera_model import CameraConfig
from sitl.renderer import RENDER_CAMERA, RenderResult, SceneStyle, render_frame
from sitl.vessels import Vessel

__all__ = ["SimCamera"]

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
    """

    def __init__(self, truth_pose: Callable[[], Pose], vessels: Callable[[], list[Vessel]],
                 style: SceneStyle, rng: np.random.Generator,
                 camera: CameraConfig = RENDER_CAMERA) -> None:
        self._pose = truth_pose
        self._vessels = vessels
        self.style = style
        self._rng = rng
        self.camera = camera
        #: Annotations of the last frame (ground truth, for logging and tests).
        self.last: RenderResult | None = None

    def read(self) -> tuple[float, np.ndarray] | None:
        """Render the current view."""
        t, pos, roll, pitch, yaw = self._pose()
        self.last = render_frame(np.asarray(pos, float), roll, pitch, yaw, self._vessels(),
                                 self.style, self._rng, self.camera, time_s=t)
        return t, self.last.image
