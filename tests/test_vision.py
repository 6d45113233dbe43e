import math

import numpy as np

from companion.camera import FrameSource
from companion.camera_model import DEFAULT_CAMERA, world_to_pixel
from companion.detector import Box, Detector
from companion.vision import CENTRE_HEIGHT_FRACTION, CLASS_HEIGHTS_M, Detection, VisionPipeline
from sitl.vision.renderer import RENDER_CAMERA, shipped_styles
from sitl.vision.sim_camera import SimCamera
from sitl.world.vessels import VESSEL_TYPES, Vessel, sample_appearance

POS = np.array([100.0, -50.0, 100.0])


def test_heights_match_vessel_data():
    assert CLASS_HEIGHTS_M == {k: t.height_m for k, t in VESSEL_TYPES.items()}


class _Fixed:
    def __init__(self):
        self.reads = 0

    def read(self):
        self.reads += 1
        return 1.0 * self.reads, np.zeros((360, 640, 3), np.uint8)


def _box_at(dist_m: float, yaw: float) -> tuple[Box, np.ndarray]:
    """A box of type E centred where the level camera sees the centre of an E ``dist_m``
    ahead (0.35·height above the sea), and the sea point below that centre."""
    h = CENTRE_HEIGHT_FRACTION * CLASS_HEIGHTS_M["E"]
    ground = POS[:2] + dist_m * np.array([math.sin(yaw), math.cos(yaw)])
    uv, _ = world_to_pixel(np.r_[ground, h], POS, 0.0, 0.0, yaw, RENDER_CAMERA)
    u, v = uv[0]
    return Box(4, 0.9, u - 5, v - 3, u + 5, v + 3), ground


def test_rate_limit_and_projection_of_a_box():
    yaw = math.radians(30.0)
    box, ground = _box_at(300.0, yaw)
    out: list[Detection] = []
    src = _Fixed()
    assert isinstance(src, FrameSource)
    pipe = VisionPipeline(src, lambda img: [box, Box(1, 0.1, 0, 0, 2, 2)], out.append,
                          rate_hz=2.0, camera=DEFAULT_CAMERA)
    for now in (0.0, 0.1, 0.3, 0.5, 0.9, 1.0):
        pipe.step(now, POS, 0.0, 0.0, yaw)
    assert src.reads == 3 and len(out) == 3  # runs at 0, 0.5, 1.0; the 0.1 box dropped
    d = out[0]
    assert d.vessel_type == "E" and math.hypot(d.x - ground[0], d.y - ground[1]) < 0.01


def test_detection_in_flight_lands_within_15_m():
    """SITL camera renders the target; the shipped detector finds it; the pipeline projects it
    to within 15 m of the vessel at 100 m height (own estimate = truth here)."""
    rng = np.random.default_rng(5)
    yaw = math.radians(200.0)
    errs = []
    for dist, off in ((180.0, -0.2), (260.0, 0.15), (330.0, 0.0)):
        ang = yaw + off
        v = Vessel("E", POS[0] + dist * math.sin(ang), POS[1] + dist * math.cos(ang), 1.0, 1.5,
                   sample_appearance("E", rng))
        cam = SimCamera(lambda: (0.0, POS, 0.0, 0.0, yaw), lambda v=v: [v], shipped_styles()[0],
                        rng)
        got: list[Detection] = []
        VisionPipeline(cam, Detector().detect, got.append, types=["E"]).step(0.0, POS, 0.0,
                                                                              0.0, yaw)
        assert len(got) == 1
        errs.append(math.hypot(got[0].x - v.x, got[0].y - v.y))
    assert max(errs) < 15.0, errs


def test_detections_from_steeply_banked_frames_are_marked():
    """Beyond MAX_ROLL_DEG of bank the detector calls other vessels the target more often
    (bench/detector_envelope.py): such frames are still read, their detections marked."""
    from companion.detector_config import MAX_ROLL_DEG

    src = _Fixed()
    box = Box(4, 0.9, 300, 300, 310, 306)
    out: list[Detection] = []
    pipe = VisionPipeline(src, lambda img: [box], out.append, rate_hz=2.0,
                          camera=DEFAULT_CAMERA, max_range_m=None)
    steep, level = math.radians(MAX_ROLL_DEG + 5.0), math.radians(MAX_ROLL_DEG - 5.0)
    for now, roll in ((0.0, -steep), (0.5, steep), (1.0, level)):
        pipe.step(now, POS, roll, 0.0, 0.0)
    assert src.reads == 3 and [d.banked for d in out] == [True, True, False]
    free: list[Detection] = []
    VisionPipeline(_Fixed(), lambda img: [box], free.append, max_range_m=None,
                   max_roll_deg=None).step(0.0, POS, steep, 0.0, 0.0)
    assert len(free) == 1 and not free[0].banked


def test_by_default_detections_beyond_the_envelope_range_are_dropped():
    """The fleet's companions and the in-process world both rely on this default."""
    from companion.detector_config import MAX_RANGE_M

    got: list[Detection] = []
    (near, _), (far, _) = _box_at(MAX_RANGE_M - 60.0, 0.3), _box_at(MAX_RANGE_M + 40.0, 0.3)
    VisionPipeline(_Fixed(), lambda img: [near, far], got.append,
                   camera=DEFAULT_CAMERA).step(0.0, POS, 0.0, 0.0, 0.3)
    assert len(got) == 1 and got[0].range_m < MAX_RANGE_M


def test_the_banked_mark_reaches_the_ground_station():
    from companion import wire
    from companion.agent import MeshAgent, OwnState
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter

    hub = MemoryHub()
    base = MeshNode(hub.connect(0), MeshRouter(0, relay=False))
    fw = MeshAgent(MeshNode(hub.connect(11), MeshRouter(11, relay=False)),
                   wire.Role.FIXED_WING, None, lambda: OwnState(0.0, 0.0, 100.0), {})
    got: list[wire.Detection] = []
    base.on(wire.Detection, got.append)
    for banked in (True, False):
        fw.send_detection(Detection("E", 0.8, 10.0, 20.0, 1.0, (0, 0, 1, 1), 300.0, banked))
    hub.poll_all()
    assert [m.banked for m in got] == [True, False]
