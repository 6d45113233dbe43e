"""SITL camera of a companion process: frames rendered from the world process's scene.

In a multi-process fleet the world publishes, every tick, the scene on
``albatross/sim/scene`` (a local simulation key, never the radio): the vessels (type,
position, heading, speed) and the truth pose of every fixed-wing. :class:`SceneCamera`
is a :class:`companion.camera.FrameSource` for one fixed-wing: it keeps the latest scene
and renders its view with :class:`sitl.vision.sim_camera.SimCamera` (skipping frames with no
vessel in view, as the in-process world does). Vessel appearances are drawn from the
scenario seed in the scene, so every camera sees the same boats.

The companion never imports this module: it is registered as the camera ``sim`` (entry-point
group ``albatross.cameras`` in ``pyproject.toml``, :mod:`companion.registry`), and
``albatross companion --camera sim`` resolves it by name to :func:`open_scene_camera`; the
hardware path uses :class:`companion.camera.VideoCaptureSource`.
"""

from __future__ import annotations

import logging
import zlib
from typing import Annotated

import msgspec
import numpy as np

from companion.bus import Bus
from companion.camera import CameraContext

__all__ = ["SCENE_KEY", "SceneMsg", "encode_scene", "decode_scene", "SceneCamera",
           "open_scene_camera"]

log = logging.getLogger(__name__)

SCENE_KEY = "albatross/sim/scene"
SCENE_VERSION = 1
_F = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]


class SceneMsg(msgspec.Struct, frozen=True, array_like=True):
    version: int
    t: Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]
    seed: int
    letters: list[Annotated[str, msgspec.Meta(pattern="^[A-G]$")]]
    x: list[_F]
    y: list[_F]
    heading: list[_F]
    speed: list[_F]
    #: fixed-wing name -> (x, y, z, roll, pitch, yaw) truth
    poses: dict[str, tuple[_F, _F, _F, _F, _F, _F]]


def encode_scene(msg: SceneMsg) -> bytes:
    return msgspec.msgpack.encode(msg)


def decode_scene(data: bytes) -> SceneMsg | None:
    try:
        msg = msgspec.msgpack.decode(data, type=SceneMsg)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        log.warning("dropped scene message: %s", exc)
        return None
    n = len(msg.letters)
    if msg.version != SCENE_VERSION or not (
            len(msg.x) == len(msg.y) == len(msg.heading) == len(msg.speed) == n):
        log.warning("dropped scene message: version %d or unequal vessel lists", msg.version)
        return None
    return msg


class SceneCamera:
    """The nose camera of fixed-wing ``name``, fed by the world's scene messages. Frames
    with no vessel within ``sitl.vision.sim_camera.SKIP_BEYOND_M`` are not rendered, as in-process.

    Parameters
    ----------
    bus : Bus
        A bus reaching the world (the companion's Zenoh session, not the radio).
    name : str
        The fixed-wing's name in the scene's ``poses``.
    """

    def __init__(self, bus: Bus, name: str) -> None:
        self.bus = bus
        self.name = name
        self.scene: SceneMsg | None = None
        self._cam = None
        self._vessels: list = []
        self._letters: list[str] | None = None
        self._sub = bus.subscribe(SCENE_KEY, self._on_scene)

    def _on_scene(self, _key: str, data: bytes) -> None:
        msg = decode_scene(data)
        if msg is None or (self.scene is not None and msg.t < self.scene.t):
            return
        self.scene = msg
        if self._cam is None:
            self._build(msg)
        if msg.letters != self._letters:
            log.warning("scene vessel list changed; camera vessels rebuilt")
            self._build(msg)
        for v, x, y, h, s in zip(self._vessels, msg.x, msg.y, msg.heading, msg.speed,
                                 strict=True):
            v.x, v.y, v.heading, v.speed = x, y, h, s

    def _build(self, msg: SceneMsg) -> None:
        from sitl.vision.renderer import shipped_styles
        from sitl.vision.sim_camera import SKIP_BEYOND_M, SimCamera
        from sitl.world.vessels import Vessel, sample_appearance

        rng = np.random.default_rng([msg.seed, 29])
        self._vessels = [Vessel(L, x, y, h, s, sample_appearance(L, rng))
                         for L, x, y, h, s in zip(msg.letters, msg.x, msg.y, msg.heading,
                                                  msg.speed, strict=True)]
        self._letters = list(msg.letters)
        styles = shipped_styles()
        self._cam = SimCamera(self._pose, lambda: self._vessels, styles[msg.seed % len(styles)],
                              np.random.default_rng([msg.seed, 31, zlib.crc32(self.name.encode())]),
                              skip_empty=True, max_range_m=SKIP_BEYOND_M)

    def _pose(self) -> tuple[float, np.ndarray, float, float, float]:
        assert self.scene is not None
        x, y, z, roll, pitch, yaw = self.scene.poses[self.name]
        return self.scene.t, np.array([x, y, z]), roll, pitch, yaw

    def read(self) -> tuple[float, np.ndarray] | None:
        # The bus is polled by the companion's mesh loop (same Zenoh session).
        if self._cam is None or self.scene is None or self.name not in self.scene.poses:
            return None
        return self._cam.read()

    @property
    def rendered(self) -> int:
        return self._cam.rendered if self._cam is not None else 0


def open_scene_camera(ctx: CameraContext) -> SceneCamera:
    """The camera registered as ``sim``: :class:`SceneCamera` of the process's vehicle
    (``fw1`` if it has no name) on its own Zenoh session, the one that reaches the world.

    Only a SITL fleet's companion has a world to render from: one whose mesh goes through
    the simulated radio (``--sim-radio``); anywhere else it is a ValueError.
    """
    if ctx.bus is None:
        raise ValueError("--camera needs --bus: detections are sent over the mesh")
    if "sim-radio" not in ctx.bus_wrappers:
        raise ValueError("--camera sim is the SITL fleet's camera: it needs --sim-radio")
    return SceneCamera(ctx.bus, ctx.vehicle or "fw1")
