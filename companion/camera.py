"""Camera interface of the companion: a frame source, how one is chosen, and the OpenCV
hardware backend.

The flight code sees only :class:`FrameSource`: ``read()`` returns ``(t, image)`` (time in
seconds on the caller's clock, BGR uint8 (H, W, 3)) or None when no frame is available.

``albatross companion --camera SOURCE`` names one (:func:`camera_factory`): a device index
or a URL/file opens :class:`VideoCaptureSource`; a bare name is a camera registered in the
entry-point group ``albatross.cameras`` (:mod:`companion.registry`): a
:class:`CameraFactory` called with the :class:`CameraContext` of the process. The SITL
registers ``sim`` there (the fleet's rendered camera, ``sitl/vision/scene_camera.py``), so
this package never imports the simulator.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from companion import registry

if TYPE_CHECKING:
    from companion.bus import Bus

__all__ = ["FrameSource", "CameraContext", "CameraFactory", "camera_factory",
           "VideoCaptureSource"]

#: What ``--camera`` reads as the name of a registered camera rather than a URL or a file.
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")


@runtime_checkable
class FrameSource(Protocol):
    """Anything that yields camera frames."""

    def read(self) -> tuple[float, np.ndarray] | None:
        """The next frame ``(t, BGR image)``, or None if none is available now."""
        ...


@dataclass(frozen=True)
class CameraContext:
    """What a camera is built from: the parts of the companion process it may need.

    Attributes
    ----------
    clock : callable
        The companion's time [s] (its autopilot's), to stamp frames with.
    vehicle : str or None
        The vehicle's name in the scenario's fleet (``--vehicle``), if given.
    bus : Bus or None
        The process's own bus session, before any bus wrapper (a simulator's camera reads
        its scene there, off the radio); None off the mesh.
    bus_wrappers : tuple of str
        The registered bus wrappers the mesh bus goes through (``("sim-radio",)`` in the
        SITL fleet): a camera that only works inside a simulator can check it is in one.
    """

    clock: Callable[[], float]
    vehicle: str | None = None
    bus: Bus | None = None
    bus_wrappers: tuple[str, ...] = ()


class CameraFactory(Protocol):
    """Builds a :class:`FrameSource` for a process; ValueError if it cannot run there."""

    def __call__(self, ctx: CameraContext) -> FrameSource: ...


def _video_capture(source: int | str, ctx: CameraContext) -> FrameSource:
    return VideoCaptureSource(source, clock=ctx.clock)


def camera_factory(spec: str, option: str = "--camera") -> CameraFactory:
    """How to open the camera ``spec``, decided before anything is opened.

    A device index (``0``) or anything that is not a bare name (a URL, a path, a GStreamer
    pipeline) is OpenCV's; a bare name (letters, digits, ``-``, ``_``) is a registered
    camera, or an existing file of that name. Any other bare name is a ValueError naming
    ``option`` and the registered cameras: a typo must not become a file OpenCV fails on.
    """
    if spec.isdigit():
        return partial(_video_capture, int(spec))
    if _NAME.match(spec):
        if spec in registry.registered(registry.CAMERAS) or not Path(spec).exists():
            return registry.load(registry.CAMERAS, spec, option)
    return partial(_video_capture, spec)


class VideoCaptureSource:
    """Hardware backend: an OpenCV ``VideoCapture`` (device index, file, RTSP/GStreamer URL).

    Parameters
    ----------
    source : int or str
        What ``cv2.VideoCapture`` opens.
    clock : callable
        Returns the current time [s]; stamps each frame (the flight stack's clock).
    width, height : int, optional
        Requested capture size.
    """

    def __init__(self, source: int | str, clock: Callable[[], float],
                 width: int | None = None, height: int | None = None) -> None:
        import cv2

        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise OSError(f"camera {source!r} could not be opened")
        if width:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._clock = clock

    def read(self) -> tuple[float, np.ndarray] | None:
        """Grab one frame; None when the capture yields nothing (end of file, dropped)."""
        ok, img = self._cap.read()
        if not ok or img is None:
            return None
        return self._clock(), img

    def close(self) -> None:
        """Release the device."""
        self._cap.release()
