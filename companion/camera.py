"""Camera interface of the companion: a frame source, and its OpenCV hardware backend.

The flight code sees only :class:`FrameSource`: ``read()`` returns ``(t, image)`` (time in
seconds on the caller's clock, BGR uint8 (H, W, 3)) or None when no frame is available. The SITL
backend, which renders from the simulated world, is ``sitl.vision.sim_camera.SimCamera``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["FrameSource", "VideoCaptureSource"]


@runtime_checkable
class FrameSource(Protocol):
    """Anything that yields camera frames."""

    def read(self) -> tuple[float, np.ndarray] | None:
        """The next frame ``(t, BGR image)``, or None if none is available now."""
        ...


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
