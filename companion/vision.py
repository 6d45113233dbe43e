"""In-flight vision: run the detector on camera frames and publish world-frame detections.

:class:`VisionPipeline` is called from the companion's loop with the time and the vehicle's own
state estimate (position ENU, roll, pitch, yaw). At most ``rate_hz`` times a second it reads a
frame from a :class:`companion.camera.FrameSource`, runs the detector, projects every box above
the score threshold to the sea with :func:`companion.camera_model.pixel_to_ground`, and hands a
:class:`Detection` to the ``publish`` callable (the mesh/bus adapter).

Projection: the ray through the box centre is intersected with the horizontal plane at the
height where the centre of a vessel's silhouette lies, ``CENTRE_HEIGHT_FRACTION`` (0.35, measured
on renders from 60-150 m) of the detected type's height above the waterline. That removes the
bias of projecting to the waterline (about 10-20 m long at 300 m range); the remaining error
comes from the pose estimate.

A camera or detector that fails in flight (a ValueError or OSError: a calibration its first
frame refuses, a device gone) stops the pipeline, logged once; the flight goes on without
vision rather than the companion dying in the loop.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence

import msgspec
import numpy as np

from companion.camera import FrameSource
from companion.camera_model import DEFAULT_CAMERA, CameraConfig, pixel_to_ground
from companion.detector_config import DEFAULT_RATE_HZ, MAX_RANGE_M, MAX_ROLL_DEG
from companion.detector_decode import Box

__all__ = [
    "Detection",
    "VisionPipeline",
    "CLASS_HEIGHTS_M",
    "CENTRE_HEIGHT_FRACTION",
    "project_box",
]

log = logging.getLogger(__name__)

#: Nominal height above the waterline of each vessel type [m]
#: (as ``sitl/world/data/vessel_types.toml``;
#: a test keeps the two equal).
CLASS_HEIGHTS_M: dict[str, float] = {"A": 1.6, "B": 2.3, "C": 4.2, "D": 5.0, "E": 5.5,
                                     "F": 9.0, "G": 14.0}
CENTRE_HEIGHT_FRACTION = 0.35


class Detection(msgspec.Struct, frozen=True):
    """A vessel seen by this vehicle: type letter, detector confidence, estimated world
    position (ENU x, y [m]), frame time [s], the box it came from (pixels), the slant range
    [m] and whether the frame was taken banked beyond the detector's envelope."""

    vessel_type: str
    confidence: float
    x: float
    y: float
    t: float
    box: tuple[float, float, float, float]
    range_m: float
    banked: bool = False


def project_box(box: Box, position_enu: np.ndarray, roll: float, pitch: float, yaw: float,
                camera: CameraConfig, heights: Mapping[str, float] = CLASS_HEIGHTS_M
                ) -> np.ndarray | None:
    """World point (ENU, on z = 0 below the vessel centre) of a box, or None above the horizon.

    ``camera`` must be at the resolution of the frame the box came from.
    """
    u, v = box.centre
    zc = CENTRE_HEIGHT_FRACTION * heights.get(box.letter, 0.0)
    p = pixel_to_ground(u, v, position_enu, roll, pitch, yaw, ground_z=zc, camera=camera)
    if not np.isfinite(p).all():
        return None
    return np.array([p[0], p[1], 0.0])


class VisionPipeline:
    """Rate-limited detect-and-project loop.

    Parameters
    ----------
    source : FrameSource
        Camera.
    detect : callable
        ``image -> list[Box]`` (e.g. ``companion.detector_runtime.open_detector().detect``).
    publish : callable
        Receives each :class:`Detection`.
    rate_hz : float
        Maximum detector runs per second (frames in between are not read).
    camera : CameraConfig
        Camera intrinsics at its native resolution; rescaled to each frame's width.
    min_score : float
        Boxes below this confidence are dropped.
    types : sequence of str, optional
        Only these types are published (default: all).
    max_range_m : float, optional
        Detections projected further than this from the vehicle are dropped: far vessels
        are a few pixels tall, their type is a guess and their projection is off by tens of
        metres (the detector's measured footprint ends 375 m ahead at 100 m height). Default:
        the detector's envelope, ``MAX_RANGE_M``; None: no limit.
    max_roll_deg : float, optional
        Detections from a frame taken while the estimated bank exceeds this are marked
        ``banked``: the detector was not trained on such views and calls other vessels the
        target more often there, so the ground station does not confirm on them alone.
        Default: ``MAX_ROLL_DEG``; None: never marked.

    Attributes
    ----------
    failed : str or None
        Why the pipeline stopped: a ValueError or OSError from the source's ``read()`` or the
        detector (malformed input is logged, never a crash of the flight loop). Once set,
        :meth:`step` reads nothing more and returns [].
    """

    def __init__(self, source: FrameSource, detect: Callable[[np.ndarray], list[Box]],
                 publish: Callable[[Detection], None], rate_hz: float = DEFAULT_RATE_HZ,
                 camera: CameraConfig = DEFAULT_CAMERA, min_score: float = 0.3,
                 types: Sequence[str] | None = None, max_range_m: float | None = MAX_RANGE_M,
                 max_roll_deg: float | None = MAX_ROLL_DEG) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz = {rate_hz} must be positive")
        if max_range_m is not None and max_range_m <= 0:
            raise ValueError(f"max_range_m = {max_range_m} must be positive")
        if max_roll_deg is not None and not 0.0 < max_roll_deg <= 90.0:
            raise ValueError(f"max_roll_deg = {max_roll_deg} must be within (0, 90]")
        self.max_range_m = max_range_m
        self.max_roll = math.radians(max_roll_deg) if max_roll_deg is not None else math.inf
        self.source = source
        self.detect = detect
        self.publish = publish
        self.period = 1.0 / rate_hz
        self.camera = camera
        self.min_score = min_score
        self.types = set(types) if types else None
        self._last = -math.inf
        self.frames = 0
        self.failed: str | None = None

    def step(self, now: float, position_enu: np.ndarray, roll: float, pitch: float,
             yaw: float) -> list[Detection]:
        """Run once if a period has passed since the last run; return what was published.

        ``position_enu`` and the attitude are the vehicle's own estimate at ``now``.
        """
        if self.failed is not None or now - self._last < self.period - 1e-9:
            return []
        self._last = now
        try:
            got = self.source.read()
        except (ValueError, OSError) as e:
            return self._fail(e)
        if got is None:
            return []
        t, img = got
        self.frames += 1
        h, w = img.shape[:2]
        cam = self.camera if w == self.camera.width else self.camera.scaled(w / self.camera.width)
        pos = np.asarray(position_enu, float)
        banked = abs(roll) > self.max_roll
        try:
            boxes = self.detect(img)
        except (ValueError, OSError) as e:
            return self._fail(e, "the detector, on a frame of ")
        out = []
        for b in boxes:
            if b.score < self.min_score or (self.types and b.letter not in self.types):
                continue
            p = project_box(b, pos, roll, pitch, yaw, cam)
            if p is None:
                continue
            rng = float(np.linalg.norm(p - pos))
            if self.max_range_m is not None and rng > self.max_range_m:
                continue
            d = Detection(b.letter, float(b.score), float(p[0]), float(p[1]), float(t),
                          (b.x0, b.y0, b.x1, b.y1), rng, banked)
            self.publish(d)
            out.append(d)
        return out

    def _fail(self, e: Exception, what: str = "") -> list[Detection]:
        # The same error would come back on every step (a calibration for another
        # resolution, a device gone): say it once and stop; the flight itself goes on.
        name = str(getattr(self.source, "name", type(self.source).__name__))
        reason = str(e) or type(e).__name__
        if what or not reason.startswith(name):  # a CameraUnavailable names its camera
            reason = f"{what}{name}: {reason}"
        self.failed = reason
        log.error("vision stopped for the rest of the flight: %s", reason)
        return []
