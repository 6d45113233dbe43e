"""A mission's recording (Rerun ``.rrd``) and its live scene, from the world and its station.

:class:`MissionRecorder` rides on :func:`sitl.missions.mission.run_search`'s hooks
(``on_start``, ``on_progress``, ``on_finish``: :meth:`MissionRecorder.hooks`) and reads
what the harness may read, the world's truth and bookkeeping and the station's state. It
draws no random number, steps nothing and changes no object the mission reads: the camera
frames are taken by wrapping the pipeline's frame source and detector in pass-throughs
(the same calls, in the same order, with the same results), so no mission figure moves.

Why Rerun: its ``.rrd`` holds the mission on its own timeline (``mission_time``, seconds
from the start; ``wall_time`` beside it, the tlogs' epoch plus that), and its viewer, shipped
in the ``rerun-sdk`` wheel from the package registry, opens it offline, natively
(``rerun runs/demo/mission.rrd``) or as its web viewer served from this machine
(``rerun --web-viewer runs/demo/mission.rrd``); one ``pip install`` gives the SDK and the
viewer. MCAP would need Foxglove's application to look at it, a separate install (its web
app is a web site).

What it holds (entity paths; the world in metres, x east, y north, z up):

* ``world/zone``, ``world/coast``, ``world/runway``, ``world/anchors``, ``world/base``
  (static);
* ``world/radar_map``, the radar map of the station's informed plan as a textured quad
  (an image layer at sea level), and ``world/candidates`` with their probability of
  being the target (``InformedPlan.p_target``: the label, and the radius);
* ``world/relays`` (truth, labelled) and ``world/links`` (pairs within the radio's
  ``d_max``, the mesh's geometric links);
* ``world/vehicles/NAME/{truth,estimate}``: each fixed-wing's position and, every 10 s,
  its track so far, its own estimate's beside the truth;
* ``world/detections`` (every one at the station, the target's type in gold) and
  ``world/confirmed``;
* ``camera/NAME`` one frame in ``frame_every`` (JPEG) with ``camera/NAME/boxes``, the
  detector's boxes, labelled by type and score, at the frame's time;
* ``series/...``: per fixed-wing relays within reach, a path to the base (1/0) and
  localization error; detections acknowledged (at the station) and of the target's type;
* ``station/phase``: the station's phase and message as a text log, when it changes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from albatross.roles import Role
from groundstation.live_view import MAX_TRACK, LiveScene, static_layers
from groundstation.station_recording import (
    FW_COLOURS,
    TIMELINE,
    log_detections,
    log_plan,
    log_static,
    open_recording,
    plan_layers,
)

__all__ = ["MissionRecorder", "TIMELINE"]


class MissionRecorder:
    """Records a mission to ``rrd`` (a path; ``None``: no file) and/or keeps ``live`` (a
    :class:`groundstation.live_view.LiveScene`) up to date, once a simulated second.

    ``frame_every``: one camera frame in that many is kept (a rendered frame is 640 × 360;
    all of them would make the file the mission's largest output by far).
    ``epoch_s``: the wall-clock epoch of the mission's start (the tlogs' own, when the
    world writes them), for the ``wall_time`` timeline.
    """

    def __init__(self, rrd: str | Path | None = None, live: LiveScene | None = None,
                 frame_every: int = 10, name: str = "mission") -> None:
        self.rrd = Path(rrd) if rrd is not None else None
        self.live = live
        self.frame_every = max(1, int(frame_every))
        self.name = name
        self.rec: Any = None
        self.epoch_s = 0.0
        self._last_t = -math.inf
        self._last_track_t = -math.inf
        self._plan: Any = None
        self._phase: tuple[str, str] | None = None
        self._n_det = -1
        self._frames = 0
        self._world: Any = None
        self._station: Any = None
        #: wall seconds spent recording (sampling, encoding, writing): the recording's cost
        self.busy_s = 0.0

    # -- the hooks ----------------------------------------------------------------------------
    def hooks(self) -> dict[str, Callable[..., None]]:
        """``on_start``, ``on_progress`` and ``on_finish`` for ``run_search``."""
        return {"on_start": self.on_start, "on_progress": self.on_progress,
                "on_finish": self.on_finish}

    def on_start(self, world: Any, station: Any) -> None:
        self._world, self._station = world, station
        self.epoch_s = getattr(world, "tlog_epoch_us", 0) / 1e6
        s = station.scenario
        if self.rrd is not None:
            self._open(s)
        if self.live is not None:
            self.live.set_static(static_layers(s))
        for a in world.fixed_wings:
            vision = getattr(a.companion, "vision", None)
            if vision is not None:
                self._tap(a.name, vision)
        self._sample(0.0, force=True)

    def on_progress(self, t: float, world: Any, confirmation: Any) -> None:
        self._sample(t)

    def on_finish(self, world: Any, station: Any) -> None:
        self._sample(world.clock.now(), force=True)
        if self.live is not None:
            self.live.update(ended=True)
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()  # closes the file sink: the .rrd is complete
            self.rec = None

    # -- the file -----------------------------------------------------------------------------
    def _open(self, s: Any) -> None:
        assert self.rrd is not None
        self.rec = open_recording(self.rrd, self.name, self.epoch_s)
        log_static(self.rec, s)

    def _time(self, t: float) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        self.rec.set_time("wall_time", timestamp=self.epoch_s + t)

    # -- each simulated second ------------------------------------------------------------------
    def _sample(self, t: float, force: bool = False) -> None:
        if not force and t - self._last_t < 1.0 - 1e-9:
            return
        t_wall = time.perf_counter()
        try:
            self._sample_now(t, force)
        finally:
            self.busy_s += time.perf_counter() - t_wall

    def _sample_now(self, t: float, force: bool) -> None:
        self._last_t = t
        world, station = self._world, self._station
        if world is None:
            return
        relays = [a for a in world.agents.values() if a.role == Role.RELAY]
        rxy = {a.name: a.member.shim.truth() for a in relays}
        fws = world.fixed_wings
        truth = {a.name: a.member.shim.truth() for a in fws}
        links = self._links(world, relays, rxy, fws, truth)
        conf = station.confirmation
        phase = (str(station.phase), station.message)
        dets = world.detections
        target = station.confirmer.target
        plan_changed = station.plan is not self._plan
        self._plan = station.plan
        tracks = (force or t - self._last_track_t >= 10.0 - 1e-9)
        if tracks:
            self._last_track_t = t
        if self.rec is not None:
            self._log(t, world, station, relays, rxy, fws, truth, links, conf, phase, dets,
                      target, plan_changed, tracks)
        if self.live is not None:
            self._live(t, world, station, relays, rxy, fws, links, conf, phase, dets, target,
                       plan_changed)
        self._phase = phase
        self._n_det = len(dets)

    @staticmethod
    def _links(world: Any, relays: list, rxy: dict, fws: list, truth: dict) -> list[list[float]]:
        """The mesh's geometric links: base, relays and fixed-wings within ``d_max``."""
        d_max = world.channel.d_max_m
        b = np.asarray(world._pos.get(0, (0, 0, 0)), float)  # the base's antenna
        nodes = [(float(b[0]), float(b[1]), float(b[2]))]
        nodes += [(p.x, p.y, p.z) for p in (rxy[a.name] for a in relays)]
        n_fixed = len(nodes)
        nodes += [(p.x, p.y, p.z) for p in (truth[a.name] for a in fws)]
        xyz = np.asarray(nodes, float)
        d = np.linalg.norm(xyz[:, None] - xyz[None], axis=2)
        out = []
        for i, j in zip(*np.nonzero(np.triu(d <= d_max, 1)), strict=True):
            if i >= n_fixed and j >= n_fixed:
                continue  # fixed-wings do not relay
            out.append([*xyz[i], *xyz[j]])
        return out

    def _log(self, t, world, station, relays, rxy, fws, truth, links, conf, phase, dets,
             target, plan_changed, tracks) -> None:  # type: ignore[no-untyped-def]
        import rerun as rr

        rec = self.rec
        self._time(t)
        if relays:
            rec.log("world/relays", rr.Points3D([[rxy[a.name].x, rxy[a.name].y, rxy[a.name].z]
                                                 for a in relays],
                                                labels=[a.name for a in relays],
                                                colors=[(214, 39, 40)], radii=[8]))
        rec.log("world/links", rr.LineStrips3D(
            [[ln[:3], ln[3:]] for ln in links], colors=[(214, 39, 40, 90)], radii=[1.0]))
        for k, a in enumerate(fws):
            col = FW_COLOURS[k % len(FW_COLOURS)]
            p = truth[a.name]
            ex, ey = a.companion.kf.position
            base = f"world/vehicles/{a.name}"
            rec.log(f"{base}/truth", rr.Points3D([[p.x, p.y, p.z]], labels=[a.name],
                                                 colors=[col], radii=[12]))
            rec.log(f"{base}/estimate", rr.Points3D([[float(ex), float(ey), p.z]],
                                                    colors=[(*col, 140)], radii=[8]))
            if tracks and a.track:
                tr = np.asarray(a.track, float)
                z = np.full(len(tr), p.z)
                rec.log(f"{base}/truth/track", rr.LineStrips3D(
                    [np.c_[tr[:, 1:3], z]], colors=[(0, 0, 0)], radii=[1.5]))
                rec.log(f"{base}/estimate/track", rr.LineStrips3D(
                    [np.c_[tr[:, 3:5], z]], colors=[col], radii=[1.5]))
            rec.log(f"series/relays_in_range/{a.name}",
                    rr.Scalars(a.relays_in_range[-1] if a.relays_in_range else 0))
            rec.log(f"series/path_to_base/{a.name}",
                    rr.Scalars(float(a.connected[-1]) if a.connected else 0.0))
            if a.err:
                rec.log(f"series/localization_error_m/{a.name}", rr.Scalars(a.err[-1][1]))
        rec.log("series/detections_acknowledged", rr.Scalars(len(dets)))
        rec.log("series/target_detections",
                rr.Scalars(sum(1 for _, m in dets if m.vessel == target)))
        if len(dets) != self._n_det and dets:
            log_detections(rec, [m for _, m in dets], target)
        if plan_changed:
            log_plan(rec, station.plan)
        if phase != self._phase:
            rec.log("station/phase", rr.TextLog(f"{phase[0]}: {phase[1]}" if phase[1]
                                                else phase[0]))
        if conf is not None:
            rec.log("world/confirmed", rr.Points3D(
                [[conf.x, conf.y, 0.0]], colors=[(0, 160, 0)], radii=[25],
                labels=[f"confirmed at t = {conf.t:.1f} s"]))

    # -- the live scene -------------------------------------------------------------------------
    def _live(self, t, world, station, relays, rxy, fws, links, conf, phase, dets, target,
              plan_changed) -> None:  # type: ignore[no-untyped-def]
        live = self.live
        assert live is not None
        step = max(1, math.ceil(max((len(a.track) for a in fws), default=0) / MAX_TRACK))
        vehicles = []
        for a in fws:
            tr = np.asarray(a.track[::step] + a.track[-1:], float).reshape(-1, 5).round(1)
            vehicles.append({"name": a.name, "truth": tr[:, 1:3].tolist(),
                             "est": tr[:, 3:5].tolist(),
                             "lost": bool(station.loss.is_lost(a.node_id))})
        layers: dict[str, Any] = {
            "t": t, "phase": phase[0], "message": phase[1], "vehicles": vehicles,
            "relays": [{"name": a.name, "x": rxy[a.name].x, "y": rxy[a.name].y}
                       for a in relays],
            "links": [[ln[0], ln[1], ln[3], ln[4]] for ln in links],
            "confirmed": (None if conf is None else {"x": conf.x, "y": conf.y, "t": conf.t}),
            "series": {"detections": len(dets),
                       "target_detections": sum(1 for _, m in dets if m.vessel == target)},
        }
        if len(dets) != self._n_det:
            layers["detections"] = [[round(m.x, 1), round(m.y, 1), int(m.vessel == target)]
                                    for _, m in dets]
        if plan_changed:
            layers.update(plan_layers(live, station.plan))
        live.update(**layers)

    # -- camera frames ------------------------------------------------------------------------
    def _tap(self, name: str, vision: Any) -> None:
        """Wrap ``vision``'s frame source and detector in pass-throughs that keep one frame
        in ``frame_every`` with its boxes."""
        source, detect = vision.source, vision.detect
        pending: list[tuple[float, np.ndarray]] = []
        count = [0]

        class _Source:
            def __getattr__(self, attr: str) -> Any:
                return getattr(source, attr)

            def read(self) -> Any:
                got = source.read()
                if got is not None:
                    count[0] += 1
                    if (count[0] - 1) % self_.frame_every == 0:
                        pending[:] = [got]
                return got

        self_ = self

        def tapped_detect(img: np.ndarray) -> Any:
            boxes = detect(img)
            if pending and pending[0][1] is img:
                self._frame(name, pending[0][0], img, boxes)
            pending.clear()
            return boxes

        vision.source = _Source()
        vision.detect = tapped_detect

    def _frame(self, name: str, t: float, img: np.ndarray, boxes: list) -> None:
        t_wall = time.perf_counter()
        try:
            self._frame_now(name, t, img, boxes)
        finally:
            self.busy_s += time.perf_counter() - t_wall

    def _frame_now(self, name: str, t: float, img: np.ndarray, boxes: list) -> None:
        self._frames += 1
        h, w = img.shape[:2]
        if self.rec is not None:
            import rerun as rr

            self._time(t)
            self.rec.log(f"camera/{name}", rr.Image(img, color_model="RGB")
                         .compress(jpeg_quality=80))
            self.rec.log(f"camera/{name}/boxes", rr.Boxes2D(
                array=[[b.x0, b.y0, b.x1, b.y1] for b in boxes] or np.zeros((0, 4)),
                array_format=rr.Box2DFormat.XYXY,
                labels=[f"{b.letter} {b.score:.2f}" for b in boxes]))
        if self.live is not None:
            ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]),
                                   [cv2.IMWRITE_JPEG_QUALITY, 80])
            if ok:
                self.live.set_frame(name, jpg.tobytes(), float(t), [
                    {"x0": b.x0 / w, "y0": b.y0 / h, "x1": b.x1 / w, "y1": b.y1 / h,
                     "label": f"{b.letter} {b.score:.2f}"} for b in boxes])
