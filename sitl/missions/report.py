"""Mission report folder of a simulated search: map PNG, JSON summary, world log, tlogs.

``write_search_report(out, world, station, result)`` writes, beside the tlogs the
world already wrote to ``out/tlogs``:

* ``map.png`` — zone, coast, radar map (informed), relays (both configurations), planned
  routes, flown truth tracks, every detection at the ground station (the target's type
  highlighted), the confirmed position and the true vessels at the end;
* ``summary.json`` — the :class:`sitl.missions.mission.SearchResult`, the confirmation, each
  fixed-wing's distance flown and link figures;
* ``world.json`` — the world log (:meth:`sitl.world.mesh_world.MeshWorld.report`);
* ``detections.csv`` — every detection that reached the ground station.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.delivery import DetectionOutbox
from groundstation.station import GroundStation
from sitl.world.mesh_world import MeshWorld

#: A detection reaching the base this long after its frame came on a resent copy: the first
#: resend goes out then, and a first copy crosses the mesh in a couple of seconds.
LATE_S = DetectionOutbox.ack_timeout_s

__all__ = ["write_search_report", "summary_lines"]

_LETTERS = "ABCDEFG"


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


def _draw_flight(ax: Any, world: MeshWorld, station: GroundStation) -> None:
    """On the plan's map: the flown truth tracks, every detection at the station (the
    target's type highlighted), the confirmation, the visits re-tasking took out and the
    vessels' truth at the end."""
    confirmer = station.confirmer
    target_idx = confirmer.target
    for k, a in enumerate(world.fixed_wings):
        tr = np.asarray([(x, y) for _, x, y, _, _ in a.track])
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], "-", color="k", lw=0.9, alpha=0.8, zorder=9,
                    label="flown (truth)" if k == 0 else None)
            ax.plot(tr[-1, 0], tr[-1, 1], ">", color="k", ms=6, zorder=9)
    dets = [m for _, m in world.detections]
    other = np.array([[m.x, m.y] for m in dets if m.vessel != target_idx]).reshape(-1, 2)
    tgt = np.array([[m.x, m.y] for m in dets if m.vessel == target_idx]).reshape(-1, 2)
    if len(other):
        ax.plot(other[:, 0], other[:, 1], ".", color="tab:gray", ms=4, zorder=10,
                label="detections, other types")
    if len(tgt):
        ax.plot(tgt[:, 0], tgt[:, 1], "o", mfc="gold", mec="k", ms=5, zorder=11,
                label=f"detections, type {_LETTERS[target_idx]}")
    c = confirmer.confirmed
    if c is not None:
        ax.plot(c.x, c.y, "P", color="tab:green", ms=14, mec="k", zorder=12,
                label=f"confirmed at t = {c.t:.0f} s")
    for n, (t, _, visit) in enumerate(station.skipped):
        p = visit.spiral.mean(axis=0)
        ax.plot(p[0], p[1], "X", color="tab:purple", ms=11, mec="k", zorder=12,
                label="visits taken out (vessel identified)" if n == 0 else None)
        ax.annotate(f"{t:.0f} s", p, textcoords="offset points", xytext=(6, -10),
                    fontsize=7, color="tab:purple", zorder=12)
    for v in world.vessels:
        ax.plot(v.x, v.y, "s", mfc="none", mec="tab:red", ms=7, zorder=8)
    ax.plot([], [], "s", mfc="none", mec="tab:red", label="vessels at the end (truth)")


def write_search_report(out: Path, world: MeshWorld, station: GroundStation,
                        result: Any) -> list[Path]:
    """The report of a mission flown with ``station`` (its plan, confirmation and
    re-tasking); without a search plan (an informed search confirmed from its scan legs,
    before the radar map) the map shows the zone, the relays and what was flown."""
    from groundstation.plan_plot import plot_plan

    out.mkdir(parents=True, exist_ok=True)
    plan, confirmer = station.plan, station.confirmer

    found = "found" if result.found else "not found"
    title = (f"{result.strategy} search, seed {result.seed}: target {found}"
             + (f" at t = {result.time_to_detect_s:.0f} s, error {result.position_error_m:.0f} m"
                if result.found else ""))
    png = plot_plan(plan, out / "map.png", title=title, scenario=station.scenario,
                    overlay=lambda ax: _draw_flight(ax, world, station))

    per_fw = {}
    for a in world.fixed_wings:
        m = world.metrics(a)
        per_fw[a.name] = {
            "distance_flown_m": a.distance_flown_m(),
            "in_range_pct": m.in_range_pct, "delivered_pct": m.delivered_pct,
            "gt5_relays_pct": m.gt5_relays_pct, "loc_rmse_m": m.loc_rmse_m,
            "loc_max_m": m.loc_max_m,
        }
    c = confirmer.confirmed
    summary = {
        "result": result.as_dict(),
        "confirmation": None if c is None else {
            "t": c.t, "x": c.x, "y": c.y, "hits": c.hits, "senders": list(c.senders),
            "first_detection_t": c.first_detection_t, "seen_t": c.seen_t},
        "fixed_wings": per_fw,
        "plan": plan.metrics.as_dict() if plan is not None else None,
        "station": {"phase": str(station.phase), "message": station.message},
    }
    js = out / "summary.json"
    js.write_text(json.dumps(_json_safe(summary), indent=2))
    wj = out / "world.json"
    world.write_report(wj)
    dc = out / "detections.csv"
    with open(dc, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_base", "t_frame", "sender", "type", "confidence", "x", "y", "std",
                    "banked"])
        for t, m in world.detections:
            w.writerow([f"{t:.2f}", f"{m.t:.2f}", m.sender, _LETTERS[m.vessel],
                        f"{m.confidence:.3f}", f"{m.x:.1f}", f"{m.y:.1f}", f"{m.std:.1f}",
                        int(m.banked)])
    return [png, js, wj, dc]


def summary_lines(result: Any, world: MeshWorld) -> list[str]:
    """The operator's end-of-mission summary."""
    r = result
    lines = []
    if r.found:
        lines.append(f"target found at t = {r.time_to_detect_s:.1f} s "
                     f"({r.time_to_detect_s / 60:.2f} min from the start of the search), "
                     f"position error {r.position_error_m:.1f} m (from where the target was "
                     f"at t = {r.seen_s:.1f} s, when its detections were taken)")
    elif r.false_confirmation:
        lines.append(f"FALSE confirmation: {r.position_error_m:.0f} m from where the target "
                     f"was at t = {r.seen_s:.1f} s")
    else:
        lines.append(f"target not found in {r.sim_time_s:.0f} s")
    for a in world.fixed_wings:
        d = a.distance_flown_m()
        m = world.metrics(a)
        lines.append(f"{a.name}: flew {d / 1000:.2f} km, in range {m.in_range_pct:.0f} %, "
                     f"states delivered {m.delivered_pct:.0f} %, >5 relays "
                     f"{m.gt5_relays_pct:.0f} %, localization RMSE {m.loc_rmse_m:.1f} m")
    lines.append(f"detections at the ground station: {r.detections} "
                 f"({r.target_detections} of the target's type); frames rendered "
                 f"{r.frames_rendered}, skipped (nothing in range) {r.frames_skipped}")
    late = sum(1 for t, m in world.detections if t - m.t >= LATE_S)
    if r.detections_recovered or late:
        lines.append(f"resent detections: {late} reached the ground station only on a resent "
                     f"copy ({LATE_S:g} s or more after their frame); {r.detections_recovered} "
                     "acknowledged on a resent copy")
    if r.visits_skipped:
        lines.append(f"re-tasking: {r.visits_skipped} visit(s) taken out of the routes, their "
                     "candidates identified as other vessels")
    lines.append(f"simulated {r.sim_time_s:.0f} s in {r.wall_time_s:.0f} s "
                 f"({r.sim_time_s / max(r.wall_time_s, 1e-9):.1f}x real time)")
    return lines
