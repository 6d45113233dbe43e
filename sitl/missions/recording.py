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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from albatross.roles import Role
from groundstation.live_view import MAX_TRACK, LiveScene, static_layers

__all__ = ["MissionRecorder", "TIMELINE"]

TIMELINE = "mission_time"  #: the recording's timeline: seconds of the mission's own time
_GOLD, _GREY = (255, 200, 0), (130, 130, 130)
_FW_COLOURS = [(230, 0, 126), (0, 119, 255), (255, 136, 0), (0, 176, 80), (155, 48, 255)]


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
        import rerun as rr
        import rerun.blueprint as rrb

        assert self.rrd is not None
        self.rrd.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream("albatross", recording_id=f"{self.name}-{self.epoch_s:.0f}")
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="map"),
                rrb.Vertical(rrb.Spatial2DView(origin="camera", name="cameras"),
                             rrb.TimeSeriesView(origin="series", name="series"),
                             rrb.TextLogView(origin="station", name="station")),
                column_shares=[3, 2]),
            collapse_panels=True)
        rec.save(str(self.rrd), default_blueprint=blueprint)
        self.rec = rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        z = s.zone
        rect = [[z.x_min, z.y_min, 0], [z.x_max, z.y_min, 0], [z.x_max, z.y_max, 0],
                [z.x_min, z.y_max, 0], [z.x_min, z.y_min, 0]]
        rec.log("world/zone", rr.LineStrips3D([rect, [[z.x_min, z.split_y, 0],
                                                      [z.x_max, z.split_y, 0]]],
                                              colors=[(0, 0, 0)]), static=True)
        coast = np.asarray(s.coast_polygon, float).reshape(-1, 2)
        if len(coast):
            ring = np.vstack([coast, coast[:1]])
            rec.log("world/coast", rr.LineStrips3D([np.c_[ring, np.zeros(len(ring))]],
                                                   colors=[(138, 122, 85)]), static=True)
        rw = s.runway
        rec.log("world/runway", rr.Boxes3D(centers=[[rw.x, rw.y, 0]],
                                           half_sizes=[[rw.size_m / 2, rw.size_m / 2, 0.5]],
                                           colors=[(100, 100, 100)]), static=True)
        if s.fleet.anchors:
            rec.log("world/anchors", rr.Points3D([[a.x, a.y, a.z] for a in s.fleet.anchors],
                                                 labels=[a.id for a in s.fleet.anchors],
                                                 colors=[(0, 0, 0)], radii=[6]), static=True)
        b = s.fleet.base_station
        rec.log("world/base", rr.Points3D([[b[0], b[1], b[2] if len(b) > 2 else 0]],
                                          labels=["base"], radii=[10]), static=True)

    def _time(self, t: float) -> None:
        self.rec.set_time(TIMELINE, duration=t)
        self.rec.set_time("wall_time", timestamp=self.epoch_s + t)

    # -- each simulated second ------------------------------------------------------------------
    def _sample(self, t: float, force: bool = False) -> None:
        if not force and t - self._last_t < 1.0 - 1e-9:
            return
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
            col = _FW_COLOURS[k % len(_FW_COLOURS)]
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
            rec.log("world/detections", rr.Points3D(
                [[m.x, m.y, 0.0] for _, m in dets],
                colors=[_GOLD if m.vessel == target else _GREY for _, m in dets],
                radii=[6 if m.vessel == target else 3 for _, m in dets]))
        if plan_changed:
            self._log_plan(station.plan)
        if phase != self._phase:
            rec.log("station/phase", rr.TextLog(f"{phase[0]}: {phase[1]}" if phase[1]
                                                else phase[0]))
        if conf is not None:
            rec.log("world/confirmed", rr.Points3D(
                [[conf.x, conf.y, 0.0]], colors=[(0, 160, 0)], radii=[25],
                labels=[f"confirmed at t = {conf.t:.1f} s"]))

    def _log_plan(self, plan: Any) -> None:
        import rerun as rr

        info = plan.informed if plan is not None else None
        if info is None:
            return
        rmap = info.radar_map
        x0, x1, y0, y1 = rmap.bounds
        img = _radar_rgb(rmap.probability)
        # The map's row j is y = ys[j] (south first), a texture's row 0 its top: the quad's
        # texture coordinates put v = 0 at the north edge.
        self.rec.log("world/radar_map", rr.Mesh3D(
            vertex_positions=[[x0, y0, -1], [x1, y0, -1], [x1, y1, -1], [x0, y1, -1]],
            triangle_indices=[[0, 1, 2], [0, 2, 3]],
            vertex_texcoords=[[0, 1], [1, 1], [1, 0], [0, 0]],
            albedo_texture=img))
        if info.candidates:
            p = _probabilities(info)
            self.rec.log("world/candidates", rr.Points3D(
                [[c.x, c.y, 0.0] for c in info.candidates],
                radii=[10 + 40 * q for q in p], colors=[(0, 188, 212)],
                labels=[f"{100 * q:.0f} %" for q in p]))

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
        info = station.plan.informed if station.plan is not None else None
        if plan_changed:
            layers["candidates"] = [] if info is None else [
                {"x": c.x, "y": c.y, "p": q} for c, q in zip(
                    info.candidates, _probabilities(info), strict=True)]
            if info is not None:
                ok, png = cv2.imencode(".png", _radar_rgb(info.radar_map.probability)[..., ::-1])
                if ok:
                    live.set_radar(png.tobytes(), info.radar_map.bounds)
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


def _probabilities(info: Any) -> list[float]:
    n = len(info.candidates)
    if len(info.p_target) == n:
        return [float(q) for q in info.p_target]
    return [1.0 / n] * n if n else []


def _radar_rgb(prob: np.ndarray) -> np.ndarray:
    """P(vessel) per cell as an RGB image, north row first: darker is likelier (the map
    PNG's grey scale)."""
    g = np.clip(255.0 * (1.0 - np.asarray(prob, float)), 0, 255).astype(np.uint8)[::-1]
    return np.ascontiguousarray(np.repeat(g[..., None], 3, axis=2))
