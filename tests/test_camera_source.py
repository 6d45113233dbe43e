"""Hardware camera sources: a video file of rendered frames played through the OpenCV source
gives the detections of the simulated camera; a real lens is rectified to the vehicle's
ideal pinhole; the vehicle config's ``[camera]`` is validated and reaches the pipeline."""

import logging
import math

import cv2
import numpy as np
import pytest

from albatross.config import ConfigError
from companion.camera import (
    CameraContext,
    CameraUnavailable,
    Rectifier,
    VideoCaptureSource,
    camera_factory,
    looks_like_pipeline,
    opencv_has_gstreamer,
)
from companion.camera_model import (
    DEFAULT_CAMERA,
    CameraSpec,
    load_camera_config,
    pixel_to_ground,
    rotation_camera_to_world,
    world_to_pixel,
)
from companion.detector_config import TRAINED_FRAME_WIDTH
from companion.detector_runtime import open_detector
from companion.vehicle import DEFAULT_VEHICLE_CONFIG, load_vehicle_config
from companion.vision import Detection, VisionPipeline

RATE_HZ = 2.0
N_FRAMES = 8
#: The render camera (640 × 360, the frames the SITL's `sim` camera gives) as a vehicle's
#: [camera]: a file of such frames is already in the pinhole, nothing is rescaled.
RENDER_SPEC = CameraSpec(width=640, height=360)
#: Lossless and read back bit for bit by this OpenCV's FFmpeg (checked first in the test);
#: 'png ' and 'HFYU' were too, MJPG and mp4v are not.
FOURCC, SUFFIX = "FFV1", ".mkv"


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class _Recording:
    """A frame source that passes another's frames on and keeps a copy of each."""

    def __init__(self, source) -> None:
        self.source = source
        self.frames: list[np.ndarray] = []

    def read(self):
        got = self.source.read()
        if got is not None:
            self.frames.append(got[1].copy())
        return got


def _flight():
    """A level flight north at 25 m/s, 100 m up, towards three vessels 150-420 m ahead:
    (the pose at time t, the vessels, the simulated camera on that truth)."""
    from sitl.vision.renderer import shipped_styles
    from sitl.vision.sim_camera import SimCamera
    from sitl.world.vessels import Vessel, sample_appearance

    rng = np.random.default_rng(2026)
    vessels = [Vessel(letter, x, y, h, 2.0, sample_appearance(letter, rng))
               for letter, x, y, h in (("E", -30.0, 260.0, 1.0), ("B", 60.0, 190.0, 2.5),
                                       ("F", -90.0, 420.0, 0.3))]

    def pose(t: float):
        return np.array([0.0, 25.0 * t, 100.0]), 0.02 * math.sin(t), math.radians(2.0), 0.0

    clock = _Clock()

    def truth():
        pos, roll, pitch, yaw = pose(clock.t)
        return clock.t, pos, roll, pitch, yaw

    cam = SimCamera(truth, lambda: vessels, shipped_styles()[1], np.random.default_rng(7))
    return pose, clock, cam


def _fly(source, pose, clock, detect, camera, times) -> list[Detection]:
    out: list[Detection] = []
    pipe = VisionPipeline(source, detect, out.append, rate_hz=RATE_HZ, camera=camera)
    for t in times:
        clock.t = t
        pos, roll, pitch, yaw = pose(t)
        pipe.step(t, pos, roll, pitch, yaw)
    return out


def _write_video(path, frames, fps):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*FOURCC), fps,
                             (w, h))
    assert writer.isOpened(), f"this OpenCV cannot write {FOURCC}"
    for f in frames:
        writer.write(f)
    writer.release()


def _decode_all(path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            return out
        out.append(img)


def test_a_video_of_rendered_frames_gives_the_simulated_cameras_detections(tmp_path, caplog):
    detector = open_detector()  # the companion's (ONNX Runtime here)
    times = [k / RATE_HZ for k in range(N_FRAMES)]
    pose, clock, cam = _flight()
    rec = _Recording(cam)
    # The simulated source, as the SITL's: 640 × 360 renders, the pipeline's camera the HD
    # pinhole scaled to them.
    sim = _fly(rec, pose, clock, detector.detect, DEFAULT_CAMERA, times)
    assert len(rec.frames) == N_FRAMES and cam.rendered == N_FRAMES
    # (measured: 18 detections of the three, 173-392 m away)
    assert {d.vessel_type for d in sim} == {"E", "B", "F"} and len(sim) >= N_FRAMES
    assert min(d.range_m for d in sim) < 250 < max(d.range_m for d in sim)

    path = tmp_path / f"flight{SUFFIX}"
    _write_video(path, rec.frames, RATE_HZ)
    back = _decode_all(path)
    assert len(back) == N_FRAMES and all(np.array_equal(a, b) for a, b in zip(
        back, rec.frames, strict=True)), "the video is not lossless"

    # The same frames through the OpenCV source (opened as `--camera PATH` opens it), at the
    # file's pace on the clock, in the vehicle's pinhole (the render camera here).
    clock2 = _Clock()
    src = camera_factory(str(path))(CameraContext(clock=clock2, camera=RENDER_SPEC))
    assert isinstance(src, VideoCaptureSource) and not src.live and src.fps == RATE_HZ
    with caplog.at_level(logging.INFO, logger="companion.camera"):
        played = _fly(src, pose, clock2, detector.detect, RENDER_SPEC.pinhole,
                      times + [N_FRAMES / RATE_HZ, (N_FRAMES + 1) / RATE_HZ])
    assert played == sim  # type, confidence, world position, frame time, box, range
    assert src.ended and src.read() is None
    ends = [r for r in caplog.records if "end of the file" in r.getMessage()]
    assert len(ends) == 1  # logged once, though read twice more
    src.close()


def test_a_file_plays_at_its_pace_on_the_clock(tmp_path):
    frames = [np.full((36, 64, 3), 10 * k, np.uint8) for k in range(10)]
    path = tmp_path / f"count{SUFFIX}"
    _write_video(path, frames, 10.0)  # 10 fps: frame k at k/10 s after the first read
    clock = _Clock()
    clock.t = 100.0
    src = VideoCaptureSource(str(path), clock, camera=CameraSpec(width=64, height=36))

    def level(got):
        return None if got is None else int(got[1][0, 0, 0]) // 10

    assert level(src.read()) == 0
    assert src.read() is None  # no frame read ahead of the clock
    clock.t = 100.05
    assert src.read() is None
    clock.t = 100.1
    t, img = src.read()
    assert (t, level((t, img))) == (100.1, 1)  # stamped with the clock
    clock.t = 100.54
    assert level(src.read()) == 5  # frames 2-4 skipped: never read faster than the clock
    clock.t = 101.5
    assert level(src.read()) is None and src.ended  # past the end


def test_a_frame_of_another_size_is_scaled_to_the_pinhole(tmp_path):
    img = np.zeros((720, 1280, 3), np.uint8)
    cv2.circle(img, (1000, 200), 40, (255, 255, 255), -1)
    out = Rectifier(CameraSpec(width=640, height=360))(img)
    assert out.shape == (360, 640, 3)
    ys, xs = np.nonzero(out[..., 0] > 127)
    assert abs(xs.mean() - 500) < 0.6 and abs(ys.mean() - 100) < 0.6


def _dots(shape, points, radius):
    """White anti-aliased discs centred on ``points`` (OpenCV pixel coordinates)."""
    img = np.zeros(shape, np.uint8)
    for u, v in points:
        cv2.circle(img, (round(u * 16), round(v * 16)), round(radius * 16), (255, 255, 255),
                   -1, cv2.LINE_AA, shift=4)
    return img


def _centroids(img):
    g = img[..., 0].astype(float)
    n, lab = cv2.connectedComponents((g > 20).astype(np.uint8))
    out = []
    for i in range(1, n):
        ys, xs = np.nonzero(lab == i)
        w = g[ys, xs]
        out.append((float((xs * w).sum() / w.sum()), float((ys * w).sum() / w.sum())))
    return np.array(out)


@pytest.mark.parametrize("lens_scale", [1.0, 2.0])  # 2.0: the frame is reduced first
def test_a_distorted_lens_is_rectified_onto_the_ideal_pinhole(lens_scale):
    spec_pin = CameraSpec(width=640, height=360)
    pin = spec_pin.pinhole
    # A real lens: another focal length, its centre off the image's, barrel distortion.
    s = lens_scale
    fx, fy = 1.08 * pin.fx * s, 1.07 * pin.fx * s
    w, h = round(720 * s), round(400 * s)
    cx, cy = w / 2 + 9.0 * s, h / 2 - 6.0 * s
    dist = (-0.28, 0.09, 0.0012, -0.0008, -0.01)
    spec = CameraSpec(width=640, height=360, matrix=(fx, fy, cx, cy), distortion=dist)
    spec.validate("test")
    # Points on the sea seen from 100 m (a grid in the pinhole's image), where the pinhole
    # puts them, and where the real lens images them (cv2.projectPoints with its model).
    pos, roll, pitch, yaw = np.array([0.0, 0.0, 100.0]), 0.05, 0.03, 0.4
    uu, vv = np.meshgrid(np.linspace(40, 600, 9), np.linspace(60, 330, 6))
    ground = pixel_to_ground(uu.ravel(), vv.ravel(), pos, roll, pitch, yaw, camera=pin)
    want, _ = world_to_pixel(ground, pos, roll, pitch, yaw, pin)
    pc = (ground - pos) @ rotation_camera_to_world(roll, pitch, yaw, pin)
    lens_uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), spec.camera_matrix(),
                                   spec.dist_coeffs())
    raw = _dots((h, w, 3), lens_uv.reshape(-1, 2), 3.0 * s)
    # Uncorrected, the dots are far from the pinhole's points (distortion and focal length).
    out = Rectifier(spec)(raw)
    assert out.shape == (360, 640, 3)
    got = _centroids(out) + 0.5  # OpenCV's pixel centres are integers, the camera model's +0.5
    assert len(got) == len(want)
    err = np.array([np.min(np.hypot(*(got - p).T)) for p in want])
    assert err.max() < 1.0, err.max()  # measured 0.093 px at 1x, 0.068 px at 2x
    naive = _centroids(cv2.resize(raw, (640, 360))) + 0.5
    assert max(np.min(np.hypot(*(naive - p).T)) for p in want) > 10.0


def test_a_calibration_of_another_resolution_is_refused():
    spec = CameraSpec(width=640, height=360, matrix=(900.0, 900.0, 960.0, 540.0))
    with pytest.raises(CameraUnavailable, match="principal point"):
        Rectifier(spec)(np.zeros((480, 640, 3), np.uint8))


def test_pipelines_and_missing_sources_are_clear_errors(tmp_path):
    pipe = "v4l2src device=/dev/video0 ! videoconvert ! appsink"
    assert looks_like_pipeline(pipe) and not looks_like_pipeline("rtsp://10.0.0.2/cam")
    assert not looks_like_pipeline("/data/flight.mkv")
    if not opencv_has_gstreamer():
        with pytest.raises(CameraUnavailable, match="built without GStreamer"):
            VideoCaptureSource(pipe, lambda: 0.0)
    with pytest.raises(CameraUnavailable, match="no such file"):
        VideoCaptureSource(str(tmp_path / "none.mkv"), lambda: 0.0)


def test_the_shipped_vehicle_camera_is_the_package_camera_at_the_detectors_size():
    # The SITL's figures rest on it: the fleet's companions project with the vehicle config's
    # pinhole, the in-process world with the package default; and a hardware camera's frames
    # reach the detector at the size it was trained on.
    cam = load_vehicle_config().camera
    assert DEFAULT_CAMERA == load_camera_config()
    assert cam.pinhole.width == TRAINED_FRAME_WIDTH
    assert cam.pinhole == DEFAULT_CAMERA.scaled(TRAINED_FRAME_WIDTH / DEFAULT_CAMERA.width)
    assert cam.matrix is None and cam.distortion is None and not cam.calibrated
    assert "[camera]" in DEFAULT_VEHICLE_CONFIG.read_text()


def test_the_camera_section_is_validated_naming_file_and_key(tmp_path):
    base = DEFAULT_VEHICLE_CONFIG.read_text().split("[camera]")[0]
    cases = {
        "width = 8": "camera.width",
        "distortion = [-0.2, 0.05, 0.0, 0.0, 0.0]": "camera.distortion",
        "matrix = [800, 800, 320]": "camera.matrix",
        "matrix = [800.0, -5.0, 320.0, 180.0]": "camera.matrix",
        "matrix = [800.0, 800.0, 320.0, 180.0]\ndistortion = [0.1, 0.2]": "camera.distortion",
        "focal = 3": "camera.focal: unknown key",
    }
    for body, key in cases.items():
        f = tmp_path / "v.toml"
        f.write_text(base + "[camera]\n" + body + "\n")
        with pytest.raises(ConfigError) as e:
            load_vehicle_config(f)
        assert str(f) in str(e.value) and (f"`{key}" in str(e.value) or key in str(e.value)), (
            str(e.value))
    f.write_text(base + "[camera]\nwidth = 640\nheight = 360\n"
                 "matrix = [800, 801, 320, 180]\ndistortion = [-0.2, 0.05, 0.001, 0.0]\n")
    cam = load_vehicle_config(f).camera
    assert cam.calibrated and cam.matrix == (800.0, 801.0, 320.0, 180.0)
    assert cam.dist_coeffs().tolist() == [-0.2, 0.05, 0.001, 0.0]


def test_the_process_gives_the_vehicle_camera_to_the_source_and_the_pipeline(tmp_path):
    from companion.process import CompanionOptions, CompanionProcess

    video = tmp_path / f"v{SUFFIX}"
    _write_video(video, [np.zeros((360, 640, 3), np.uint8)] * 2, 2.0)
    cfg = DEFAULT_VEHICLE_CONFIG
    proc = CompanionProcess(CompanionOptions(camera=str(video), bus="memory://cam-test",
                                             vehicle_config=cfg, detector_backend="onnxruntime"))
    proc.vehicle = load_vehicle_config(cfg)
    assert proc.camera is not None
    vision = proc._build_vision(proc.camera)
    try:
        assert isinstance(proc.camera_source, VideoCaptureSource)
        assert proc.camera_source.camera == proc.vehicle.camera == RENDER_SPEC
        assert vision.camera == RENDER_SPEC.pinhole
    finally:
        proc.camera_source.close()


def test_a_live_source_keeps_only_its_latest_frame():
    # OpenCV queues a live camera's frames; read at 2 Hz, a 30 fps queue would hand over
    # frames seconds old. The grabber drains it and keeps the newest, stamped when grabbed.
    import threading
    import time

    from companion.camera import _Grabber

    class _Cap:
        def __init__(self) -> None:
            self.k = 0
            self.done = threading.Event()

        def read(self):
            if self.k >= 40:
                self.done.set()
                time.sleep(0.005)
                return False, None
            self.k += 1
            return True, np.full((4, 4, 3), self.k, np.uint8)

        def release(self):
            self.released = True

    cap, clock = _Cap(), _Clock()
    clock.t = 7.0
    g = _Grabber(cap, clock, "camera 0")
    g.start()
    assert cap.done.wait(5.0)
    seq, t, img = g.latest()
    g.stop()
    assert not g.is_alive() and (seq, t, int(img[0, 0, 0])) == (40, 7.0, 40)
    assert cap.released  # by the grabber, which owns the capture


class _RaisingSource:
    name = "camera 'lens.mkv'"

    def __init__(self) -> None:
        self.reads = 0

    def read(self):
        self.reads += 1
        raise CameraUnavailable(f"{self.name}: its calibration's principal point (960, 540) "
                                "lies outside its 640x480 frames")


def _no_detector(img):
    raise AssertionError("the detector ran on a frame the camera refused")


def _steps(pipe, n):
    pos = np.array([0.0, 0.0, 100.0])
    return [pipe.step(k / RATE_HZ, pos, 0.0, 0.0, 0.0) for k in range(n)]


def test_a_camera_that_fails_in_flight_stops_vision_not_the_flight(caplog):
    # A ValueError from read() (here the first frame refusing the calibration) must not
    # escape into the flight loop: logged once, then no more reads, no detections.
    src = _RaisingSource()
    pipe = VisionPipeline(src, _no_detector, lambda d: None, rate_hz=RATE_HZ)
    with caplog.at_level(logging.ERROR, logger="companion.vision"):
        assert _steps(pipe, 4) == [[]] * 4
    assert src.reads == 1
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and pipe.failed is not None
    assert src.name in errors[0].getMessage() and "principal point" in errors[0].getMessage()
    assert errors[0].getMessage().count(src.name) == 1  # the reason names it already


def test_a_detector_that_fails_stops_vision(caplog):
    frames = []

    class _Src:
        def read(self):
            frames.append(1)
            return 0.0, np.zeros((36, 64, 3), np.uint8)

    def bad(img):
        raise OSError("model file unreadable")

    pipe = VisionPipeline(_Src(), bad, lambda d: None, rate_hz=RATE_HZ,
                          camera=CameraSpec(width=64, height=36).pinhole)
    with caplog.at_level(logging.ERROR, logger="companion.vision"):
        assert _steps(pipe, 3) == [[]] * 3
    assert len(frames) == 1 and "model file unreadable" in pipe.failed
    assert "the detector" in pipe.failed and "_Src" in pipe.failed
    assert len([r for r in caplog.records if r.levelno == logging.ERROR]) == 1


def test_a_file_whose_calibration_its_frames_refuse_stops_vision(tmp_path, caplog):
    path = tmp_path / f"small{SUFFIX}"
    _write_video(path, [np.zeros((36, 64, 3), np.uint8)] * 4, RATE_HZ)
    # A matrix measured at 1920 × 1080: its principal point lies outside the 64 × 36 frames.
    spec = CameraSpec(width=64, height=36, matrix=(900.0, 900.0, 960.0, 540.0))
    src = VideoCaptureSource(str(path), _Clock(), camera=spec)  # opening does not decode
    pipe = VisionPipeline(src, _no_detector, lambda d: None, rate_hz=RATE_HZ,
                          camera=spec.pinhole)
    with caplog.at_level(logging.ERROR, logger="companion.vision"):
        assert _steps(pipe, 3) == [[]] * 3
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "principal point" in errors[0].getMessage()
    assert src.name in errors[0].getMessage() and pipe.failed is not None
    assert src._next == 1  # the one frame that was refused, nothing read after it
    src.close()
    assert not src._cap.isOpened()  # a file has no grabber: close releases it


def test_close_does_not_release_a_capture_under_a_stalled_read(monkeypatch, caplog):
    # A stalled RTSP/GStreamer read can block for long; releasing the capture meanwhile
    # could crash the process. close() returns within its timeout, and the grabber releases
    # the capture only once the read has returned.
    import threading
    import time

    class _StalledCap:
        def __init__(self) -> None:
            self.go = threading.Event()
            self.reading = threading.Event()
            self.in_read = False
            self.released_by: list[tuple[str, bool]] = []  # (thread, while reading)

        def isOpened(self):
            return True

        def set(self, prop, value):
            return True

        def get(self, prop):
            return 0.0

        def read(self):
            self.in_read = True
            self.reading.set()
            self.go.wait(10.0)
            self.in_read = False
            return True, np.zeros((4, 4, 3), np.uint8)

        def release(self):
            self.released_by.append((threading.current_thread().name, self.in_read))

    cap = _StalledCap()
    monkeypatch.setattr(cv2, "VideoCapture", lambda *a, **k: cap)
    src = VideoCaptureSource("rtsp://10.0.0.2/cam", _Clock())
    assert src.live and cap.reading.wait(5.0)
    t0 = time.monotonic()
    with caplog.at_level(logging.WARNING, logger="companion.camera"):
        src.close(timeout=0.2)
    assert time.monotonic() - t0 < 1.5
    assert cap.released_by == []  # not released under the read
    assert any("still in a read" in r.getMessage() for r in caplog.records)
    cap.go.set()  # the stream answers at last
    src._grabber.join(5.0)
    assert not src._grabber.is_alive()
    assert cap.released_by == [(src._grabber.name, False)]  # once, by the grabber, after it
