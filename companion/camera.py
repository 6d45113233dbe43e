"""Camera interface of the companion: a frame source, how one is chosen, and the OpenCV
hardware backend.

The flight code sees only :class:`FrameSource`: ``read()`` returns ``(t, image)`` (time in
seconds on the caller's clock, BGR uint8 (H, W, 3)) or None when no frame is available.

``albatross companion --camera SOURCE`` names one (:func:`camera_factory`): a device index,
a video file, an RTSP/HTTP URL or a GStreamer pipeline opens :class:`VideoCaptureSource`; a
bare name is a camera registered in the entry-point group ``albatross.cameras``
(:mod:`companion.registry`): a :class:`CameraFactory` called with the :class:`CameraContext`
of the process. The SITL registers ``sim`` there (the fleet's rendered camera,
``sitl/vision/scene_camera.py``), so this package never imports the simulator.

:class:`VideoCaptureSource` delivers frames in the ideal pinhole of the vehicle config's
``[camera]`` (:class:`companion.camera_model.CameraSpec`): rectified with the lens's measured
calibration when one is given (:class:`Rectifier`), scaled to the pinhole's size when the
device delivers another, stamped with the companion's clock.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from companion import registry
from companion.camera_model import CameraSpec

if TYPE_CHECKING:
    from companion.bus import Bus

__all__ = ["FrameSource", "CameraContext", "CameraFactory", "camera_factory",
           "VideoCaptureSource", "CameraUnavailable", "Rectifier", "looks_like_pipeline",
           "opencv_has_gstreamer"]

log = logging.getLogger(__name__)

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
    camera : CameraSpec
        The vehicle config's ``[camera]``: the pinhole a hardware camera's frames are
        delivered in, and its lens calibration (a simulated camera renders its own pinhole).
    """

    clock: Callable[[], float]
    vehicle: str | None = None
    bus: Bus | None = None
    bus_wrappers: tuple[str, ...] = ()
    camera: CameraSpec = CameraSpec()


class CameraFactory(Protocol):
    """Builds a :class:`FrameSource` for a process; ValueError if it cannot run there."""

    def __call__(self, ctx: CameraContext) -> FrameSource: ...


def _video_capture(source: int | str, ctx: CameraContext) -> FrameSource:
    return VideoCaptureSource(source, clock=ctx.clock, camera=ctx.camera)


def camera_factory(spec: str, option: str = "--camera") -> CameraFactory:
    """How to open the camera ``spec``, decided before anything is opened.

    A device index (``0``) or anything that is not a bare name (a URL, a path, a GStreamer
    pipeline) is OpenCV's (:class:`VideoCaptureSource`); a bare name (letters, digits, ``-``,
    ``_``) is a registered camera, or an existing file of that name. Any other bare name is a
    ValueError naming ``option`` and the registered cameras: a typo must not become a file
    OpenCV fails on.
    """
    if spec.isdigit():
        return partial(_video_capture, int(spec))
    if _NAME.match(spec):
        if spec in registry.registered(registry.CAMERAS) or not Path(spec).exists():
            return registry.load(registry.CAMERAS, spec, option)
    return partial(_video_capture, spec)


class CameraUnavailable(ValueError):
    """A camera source cannot be opened here (no such device or file, a stream that does not
    answer, a GStreamer pipeline without GStreamer in OpenCV); the message says which and
    why."""


def looks_like_pipeline(spec: str) -> bool:
    """Whether ``spec`` is a GStreamer pipeline (elements joined by ``!``), not a URL or a
    file: ``v4l2src device=/dev/video0 ! videoconvert ! appsink``."""
    return "!" in spec and "://" not in spec.split("!", 1)[0]


def opencv_has_gstreamer() -> bool:
    """Whether this OpenCV build can open GStreamer pipelines (the wheels on PyPI cannot;
    a distribution's python3-opencv or a Jetson's JetPack build can)."""
    import cv2

    return bool(cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER))


class Rectifier:
    """Maps a real camera's frames onto the ideal pinhole of a :class:`CameraSpec`.

    With a calibration (``spec.matrix``, ``spec.distortion``) every frame is undistorted and
    reprojected into the pinhole in one ``cv2.remap``, whose maps
    (``cv2.initUndistortRectifyMap``) are built once, for the first frame's size (again only
    if the device changes it). Where the pinhole samples the lens at under 3/4 of its
    resolution the frame is first reduced with ``cv2.INTER_AREA`` (a remap alone would alias).
    Without one a frame of another size is only resized. The pinhole's principal point is
    its image centre, in :mod:`companion.camera_model`'s convention (pixel centres at
    half-integers), which is OpenCV's shifted by half a pixel.
    """

    def __init__(self, spec: CameraSpec, name: str = "camera") -> None:
        self.spec = spec
        self.name = name
        self._size: tuple[int, int] | None = None
        self._pre: tuple[int, int] | None = None
        self._maps: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def out_size(self) -> tuple[int, int]:
        """(width, height) of the frames it delivers."""
        return self.spec.width, self.spec.height

    def __call__(self, img: np.ndarray) -> np.ndarray:
        import cv2

        h, w = img.shape[:2]
        if (w, h) != self._size:
            self._build(w, h)
        if self._pre is not None:
            img = cv2.resize(img, self._pre, interpolation=cv2.INTER_AREA)
        if self._maps is not None:
            return cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT)
        if (w, h) == self.out_size:
            return img
        shrink = w > self.spec.width
        return cv2.resize(img, self.out_size,
                          interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)

    def _build(self, w: int, h: int) -> None:
        import cv2

        if self._size is not None:
            log.warning("%s: frames now %dx%d (were %dx%d): rectification rebuilt", self.name,
                        w, h, *self._size)
        self._size = (w, h)
        self._pre, self._maps = None, None
        W, H = self.out_size
        if not self.spec.calibrated:
            if abs(w / h - W / H) > 0.01 * W / H:
                log.warning("%s: frames of %dx%d stretched to the pinhole's %dx%d: their shapes "
                            "differ; give the lens calibration ([camera] matrix) instead",
                            self.name, w, h, W, H)
            return
        K = self.spec.camera_matrix()
        if not (0.0 <= K[0, 2] < w and 0.0 <= K[1, 2] < h):
            raise CameraUnavailable(
                f"{self.name}: its calibration's principal point ({K[0, 2]:g}, {K[1, 2]:g}) "
                f"lies outside its {w}x{h} frames: the [camera] matrix was measured at "
                "another resolution")
        pin = self.spec.pinhole
        s = pin.fx / K[0, 0]  # pinhole pixels per lens pixel at the centre
        if s < 0.75:
            self._pre = (max(1, round(w * s)), max(1, round(h * s)))
            sx, sy = self._pre[0] / w, self._pre[1] / h
            K = np.array([[K[0, 0] * sx, 0.0, (K[0, 2] + 0.5) * sx - 0.5],
                          [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0.0, 0.0, 1.0]])
        ideal = np.array([[pin.fx, 0.0, pin.cx - 0.5], [0.0, pin.fx, pin.cy - 0.5],
                          [0.0, 0.0, 1.0]])
        self._maps = cv2.initUndistortRectifyMap(K, self.spec.dist_coeffs(), None, ideal,
                                                 (W, H), cv2.CV_16SC2)


class VideoCaptureSource:
    """Hardware backend: an OpenCV ``VideoCapture`` of a device, a video file, an RTSP/HTTP
    stream or a GStreamer pipeline, its frames delivered in the vehicle's ideal pinhole.

    Parameters
    ----------
    source : int or str
        A device index, a file, a URL (``rtsp://...``: OpenCV's FFmpeg backend) or a
        GStreamer pipeline (elements joined by ``!``, ending in ``appsink``: OpenCV's
        GStreamer backend, which must be built in; the PyPI wheels have none).
    clock : callable
        Returns the current time [s] (the companion's, its autopilot's): stamps each frame
        and paces a file.
    camera : CameraSpec
        The pinhole frames are delivered in, and the lens calibration to rectify them with
        (:class:`Rectifier`). Without a calibration a device is asked for the pinhole's
        size; with one it keeps the size it was calibrated at.

    Notes
    -----
    A *live* source (device, stream, pipeline) is read by a thread of its own that keeps
    only the latest frame: OpenCV queues a few frames, and read at 2 Hz from a 30 fps camera
    that queue would hand the detector frames seconds old, projected with the pose of now.
    :meth:`read` returns each grabbed frame once (None until a newer one arrives), stamped
    when it was grabbed. A *file* plays at its own pace on the clock: the first
    :meth:`read` starts it, each later one returns the frame due at that time (frames in
    between are skipped, none is read early: a 30 fps file is not read faster than the
    clock), or None when the next frame is not yet due; at its end, None (logged once).
    """

    def __init__(self, source: int | str, clock: Callable[[], float],
                 camera: CameraSpec | None = None) -> None:
        import cv2

        self.source = source
        self.name = f"camera {source!r}"
        self.camera = camera if camera is not None else CameraSpec()
        self._clock = clock
        self._rectify = Rectifier(self.camera, self.name)
        self.live = not (isinstance(source, str) and _is_file(source))
        if isinstance(source, str) and looks_like_pipeline(source):
            if not opencv_has_gstreamer():
                raise CameraUnavailable(
                    f"{self.name} is a GStreamer pipeline, but this OpenCV "
                    f"({cv2.__version__}) was built without GStreamer (the PyPI wheels are): "
                    "install an OpenCV built with it (a distribution's python3-opencv, a "
                    "Jetson's JetPack), or give a device index, a file or an rtsp:// URL")
            self._cap = cv2.VideoCapture(source, cv2.CAP_GSTREAMER)
        elif isinstance(source, str) and not self.live and not Path(source).is_file():
            raise CameraUnavailable(f"{self.name}: no such file")
        else:
            self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise CameraUnavailable(f"{self.name} could not be opened (OpenCV "
                                    f"{cv2.__version__}: no such device, or a stream that does "
                                    "not answer)")
        if self.live and not self.camera.calibrated:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.camera.width)
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.camera.height)
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        #: frames per second of a file (None: unknown, one frame per read)
        self.fps: float | None = fps if not self.live and math.isfinite(fps) and fps > 0 else None
        self._t0: float | None = None
        self._next = 0  # index of the next frame of a file
        self._ended = False
        self._grabber = _Grabber(self._cap, clock, self.name) if self.live else None
        self._seen = 0
        if self._grabber is not None:
            self._grabber.start()

    @property
    def ended(self) -> bool:
        """Whether a file has been played to its end."""
        return self._ended

    def read(self) -> tuple[float, np.ndarray] | None:
        """The next frame ``(t, BGR image in the pinhole)``, or None if none is new or due."""
        got = self._read_live() if self._grabber is not None else self._read_file()
        if got is None:
            return None
        return got[0], self._rectify(got[1])

    def _read_live(self) -> tuple[float, np.ndarray] | None:
        assert self._grabber is not None
        seq, t, img = self._grabber.latest()
        if img is None or seq == self._seen:
            return None
        self._seen = seq
        return t, img

    def _read_file(self) -> tuple[float, np.ndarray] | None:
        if self._ended:
            return None
        now = self._clock()
        if self._t0 is None:
            self._t0 = now
        due = self._next
        if self.fps is not None:
            # The frame whose time has come (1 µs of slack for a clock stepped in frame
            # periods, which lands on a frame's time up to rounding).
            due = math.floor((now - self._t0) * self.fps + 1e-6)
            if due < self._next:
                return None
        while self._next < due and self._cap.grab():
            self._next += 1
        ok, img = self._cap.read() if self._next == due else (False, None)
        if not ok or img is None:
            self._ended = True
            log.info("%s: end of the file after %d frames", self.name, self._next)
            return None
        self._next += 1
        return now, img

    def close(self, timeout: float = 2.0) -> None:
        """Stop reading and release the device.

        A live source's capture belongs to its grabber thread, which releases it once its
        current ``read()`` returns: a stalled stream can block there far longer than
        ``timeout`` [s], and releasing under it could crash the process. ``close`` waits at
        most ``timeout`` for that (logged if the thread is still reading); a file, read on
        the caller's thread, is released at once.
        """
        if self._grabber is not None:
            self._grabber.stop(timeout)
        else:
            self._cap.release()


def _is_file(spec: str) -> bool:
    """A file path, not a device node, URL or pipeline (``/dev/video0`` is a live device)."""
    return not (looks_like_pipeline(spec) or "://" in spec or spec.startswith("/dev/"))


class _Grabber(threading.Thread):
    """Reads a live capture as fast as it delivers, keeping only the latest frame; it owns
    the capture and releases it when it stops (never while a ``read()`` is under way)."""

    def __init__(self, cap: Any, clock: Callable[[], float], name: str) -> None:
        super().__init__(name=f"grab {name}", daemon=True)
        self._cap = cap
        self._clock = clock
        self._label = name
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self._latest: tuple[int, float, np.ndarray | None] = (0, 0.0, None)

    def latest(self) -> tuple[int, float, np.ndarray | None]:
        with self._lock:
            return self._latest

    def run(self) -> None:
        try:
            self._grab()
        finally:
            self._cap.release()

    def _grab(self) -> None:
        failing = False
        while not self._halt.is_set():
            ok, img = self._cap.read()
            if not ok or img is None:
                if not failing:
                    log.warning("%s: no frame (device gone or stream stalled); retrying",
                                self._label)
                failing = True
                self._halt.wait(0.1)
                continue
            if failing:
                log.warning("%s: frames again", self._label)
            failing = False
            t = self._clock()
            with self._lock:
                self._latest = (self._latest[0] + 1, t, img)

    def stop(self, timeout: float = 2.0) -> bool:
        """Ask the thread to stop and wait up to ``timeout`` [s]; whether it has stopped."""
        self._halt.set()
        self.join(timeout=timeout)
        if self.is_alive():
            log.warning("%s: still in a read %g s after close (a stalled stream); the capture "
                        "is released when that read returns", self._label, timeout)
            return False
        return True
