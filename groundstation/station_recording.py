"""The ground station's recording (Rerun ``.rrd``) and live scene: a mission as the station
sees it.

The fleet's station process writes it (``albatross groundstation --record PATH``, which
``albatross fleet up`` passes as ``RUN/mission.rrd``) and serves it live (``--view``). Of
the fleet's two central processes the station sees the most: the radar map and candidates
of its plan, every vehicle's own estimate from its ``State``, the relays where they say
they are, every detection that reached the base, the confirmation and its phase. The world
process sees the truth (positions, vessels) and the radio's links, and none of the above;
the camera frames stay on each companion and are in neither (the in-process mission,
:mod:`sitl.missions.recording`, records them, and the truth).

The helpers here (:func:`log_static`, :func:`log_plan`, :func:`radar_rgb`,
:func:`plan_layers`) draw what both recordings share. Rerun is imported only when a
recording is written: a ground station on its own computer needs it only for that.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from albatross.roles import Role
from albatross.scenario import Scenario
from groundstation.live_view import MAX_TRACK, LiveScene, static_layers

__all__ = ["StationRecorder", "open_recording", "log_static", "log_plan", "radar_rgb",
           "plan_layers", "probabilities", "TIMELINE"]

TIMELINE = "mission_time"  #: the recordings' timeline: seconds of the mission's own time
GOLD, GREY = (255, 200, 0), (130, 130, 130)
FW_COLOURS = [(230, 0, 126), (0, 119, 255), (255, 136, 0), (0, 176, 80), (155, 48, 255)]


def open_recording(path: Path, name: str, epoch_s: float, cameras: bool = True) -> Any:
    """A Rerun recording stream writing to ``path``, with the default layout: the map in
    3-D (x east, y north, z up), the cameras, the time series and the station's log."""
    import rerun as rr
    import rerun.blueprint as rrb

    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("albatross", recording_id=f"{name}-{epoch_s:.0f}")
    side = [rrb.TimeSeriesView(origin="series", name="series"),
            rrb.TextLogView(origin="station", name="station")]
    if cameras:
        side.insert(0, rrb.Spatial2DView(origin="camera", name="cameras"))
    blueprint = rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(origin="world", name="map"), rrb.Vertical(*side),
                       column_shares=[3, 2]),
        collapse_panels=True)
    rec.save(str(path), default_blueprint=blueprint)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def log_static(rec: Any, s: Scenario) -> None:
    """Zone (and its halves), coast, runway, anchors and base, once."""
    import rerun as rr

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
    b = list(s.fleet.base_station) + [0.0] * 3
    rec.log("world/base", rr.Points3D([b[:3]], labels=["base"], radii=[10]), static=True)


def probabilities(info: Any) -> list[float]:
    """Each candidate's probability of being the target (``InformedPlan.p_target``; even
    shares for a plan made without the ranking)."""
    n = len(info.candidates)
    if len(info.p_target) == n:
        return [float(q) for q in info.p_target]
    return [1.0 / n] * n if n else []


def radar_rgb(prob: np.ndarray) -> np.ndarray:
    """P(vessel) per cell as an RGB image, north row first: darker is likelier (the map
    PNG's grey scale)."""
    g = np.clip(255.0 * (1.0 - np.asarray(prob, float)), 0, 255).astype(np.uint8)[::-1]
    return np.ascontiguousarray(np.repeat(g[..., None], 3, axis=2))


def log_plan(rec: Any, plan: Any) -> None:
    """An informed plan's radar map, as a textured quad at sea level (an image layer under
    the map), and its candidates labelled and sized by their probability."""
    import rerun as rr

    info = plan.informed if plan is not None else None
    if info is None:
        return
    rmap = info.radar_map
    x0, x1, y0, y1 = rmap.bounds
    # radar_rgb's row 0 is the north edge: v = 0 there
    rec.log("world/radar_map", rr.Mesh3D(
        vertex_positions=[[x0, y0, -1], [x1, y0, -1], [x1, y1, -1], [x0, y1, -1]],
        triangle_indices=[[0, 1, 2], [0, 2, 3]],
        vertex_texcoords=[[0, 1], [1, 1], [1, 0], [0, 0]],
        albedo_texture=radar_rgb(rmap.probability)))
    if info.candidates:
        p = probabilities(info)
        rec.log("world/candidates", rr.Points3D(
            [[c.x, c.y, 0.0] for c in info.candidates], radii=[10 + 40 * q for q in p],
            colors=[(0, 188, 212)], labels=[f"{100 * q:.0f} %" for q in p]))


def plan_layers(live: LiveScene, plan: Any) -> dict[str, Any]:
    """The live scene's candidates of ``plan`` (and its radar map set on ``live``)."""
    import cv2

    info = plan.informed if plan is not None else None
    if info is None:
        return {"candidates": []}
    ok, png = cv2.imencode(".png", radar_rgb(info.radar_map.probability)[..., ::-1])
    if ok:
        live.set_radar(png.tobytes(), info.radar_map.bounds)
    return {"candidates": [{"x": c.x, "y": c.y, "p": q}
                           for c, q in zip(info.candidates, probabilities(info), strict=True)]}


def log_detections(rec: Any, dets: list, target: int) -> None:
    import rerun as rr

    rec.log("world/detections", rr.Points3D(
        [[m.x, m.y, 0.0] for m in dets],
        colors=[GOLD if m.vessel == target else GREY for m in dets],
        radii=[6 if m.vessel == target else 3 for m in dets]))


class StationRecorder:
    """Records what ``station`` knows to ``rrd`` and/or keeps ``live`` up to date, once a
    second of the station's time (:meth:`sample`, after each tick); :meth:`close` at the
    end. Reads the station only."""

    def __init__(self, scenario: Scenario, rrd: str | Path | None = None,
                 live: LiveScene | None = None, name: str = "station") -> None:
        self.scenario = scenario
        self.rrd = Path(rrd) if rrd is not None else None
        self.live = live
        self.name = name
        self.rec: Any = None
        self.epoch_s: float | None = None
        self._last_t = -math.inf
        self._last_track_t = -math.inf
        self._plan: Any = None
        self._said = ""
        self._n_det = -1
        self._tracks: dict[str, list[list[float]]] = {}
        if live is not None:
            live.set_static(static_layers(scenario))

    def sample(self, station: Any, t: float, force: bool = False) -> None:
        if not force and t - self._last_t < 1.0 - 1e-9:
            return
        self._last_t = t
        if self.epoch_s is None:  # the wall clock at the station's time 0
            self.epoch_s = time.time() - t
            if self.rrd is not None:
                self.rec = open_recording(self.rrd, self.name, self.epoch_s, cameras=False)
                log_static(self.rec, self.scenario)
        st = station.status(t)
        fws = [v for v in st.vehicles if v.role == Role.FIXED_WING]
        relays = [v for v in st.vehicles if v.role == Role.RELAY]
        for v in fws:
            tr = self._tracks.setdefault(v.name, [])
            tr.append([round(v.x, 1), round(v.y, 1)])
            del tr[:-MAX_TRACK]
        links = self._links(relays)
        dets = list(station.confirmer.detections)
        target = station.confirmer.target
        plan_changed = station.plan is not self._plan
        self._plan = station.plan
        said = f"{st.phase}: {st.message}" if st.message else str(st.phase)
        tracks = force or t - self._last_track_t >= 10.0 - 1e-9
        if tracks:
            self._last_track_t = t
        if self.rec is not None:
            self._log(t, st, fws, relays, links, dets, target, plan_changed, said, tracks)
        if self.live is not None:
            layers: dict[str, Any] = {
                "t": t, "phase": str(st.phase), "message": st.message,
                "vehicles": [{"name": v.name, "truth": [], "est": list(self._tracks[v.name]),
                              "lost": v.lost} for v in fws],
                "relays": [{"name": v.name, "x": v.x, "y": v.y} for v in relays],
                "links": [[a[0], a[1], b[0], b[1]] for a, b in links],
                "confirmed": ({"x": st.target_x, "y": st.target_y, "t": st.confirmed_t}
                              if st.confirmed else None),
                "series": {"detections": st.detections, "target_detections": st.target_hits}}
            if len(dets) != self._n_det:
                layers["detections"] = [[round(m.x, 1), round(m.y, 1), int(m.vessel == target)]
                                        for m in dets]
            if plan_changed:
                layers.update(plan_layers(self.live, station.plan))
            self.live.update(**layers)
        self._said = said
        self._n_det = len(dets)

    def _links(self, relays: list) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Links between the base and the relays where they say they are, within the
        relays' planned spacing (the plan's map draws the same): the station knows no
        radio range."""
        reach = self.scenario.relays.spacing_m * 1.05
        pts = [tuple(self.scenario.fleet.base_station[:2])] + [(v.x, v.y) for v in relays]
        out = []
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                if math.dist(pts[i], pts[j]) <= reach:
                    out.append((pts[i], pts[j]))
        return out

    def _log(self, t, st, fws, relays, links, dets, target, plan_changed, said,
             tracks) -> None:  # type: ignore[no-untyped-def]
        import rerun as rr

        rec = self.rec
        assert self.epoch_s is not None
        rec.set_time(TIMELINE, duration=t)
        rec.set_time("wall_time", timestamp=self.epoch_s + t)
        if relays:
            rec.log("world/relays", rr.Points3D([[v.x, v.y, v.z] for v in relays],
                                                labels=[v.name for v in relays],
                                                colors=[(214, 39, 40)], radii=[8]))
        rec.log("world/links", rr.LineStrips3D([[[*a, 0.0], [*b, 0.0]] for a, b in links],
                                               colors=[(214, 39, 40, 90)], radii=[1.0]))
        for k, v in enumerate(fws):
            col = FW_COLOURS[k % len(FW_COLOURS)]
            base = f"world/vehicles/{v.name}/estimate"
            rec.log(base, rr.Points3D([[v.x, v.y, v.z]], labels=[v.name], colors=[col],
                                      radii=[12]))
            if tracks:
                tr = np.asarray(self._tracks[v.name], float)
                rec.log(f"{base}/track", rr.LineStrips3D([np.c_[tr, np.full(len(tr), v.z)]],
                                                         colors=[col], radii=[1.5]))
            rec.log(f"series/position_std_m/{v.name}", rr.Scalars(v.pos_std))
            rec.log(f"series/states_heard/{v.name}", rr.Scalars(v.heard))
        rec.log("series/detections_acknowledged", rr.Scalars(st.detections))
        rec.log("series/target_detections", rr.Scalars(st.target_hits))
        if len(dets) != self._n_det and dets:
            log_detections(rec, dets, target)
        if plan_changed:
            log_plan(rec, self._plan)
        if said != self._said:
            rec.log("station/phase", rr.TextLog(said))
        if st.confirmed:
            rec.log("world/confirmed", rr.Points3D(
                [[st.target_x, st.target_y, 0.0]], colors=[(0, 160, 0)], radii=[25],
                labels=[f"confirmed at t = {st.confirmed_t:.1f} s"]))

    def close(self, station: Any = None, t: float | None = None) -> None:
        """A last sample (with ``station`` and ``t``), then the file is complete."""
        if station is not None and t is not None:
            self.sample(station, t, force=True)
        if self.live is not None:
            self.live.update(ended=True)
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None
