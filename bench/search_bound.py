"""How fast could an informed search be? An oracle estimate of the time to detect.

Peer: an oracle that the radar cannot be, told at the map time which vessel is the target.
Per seeded layout of the default scenario (the layouts ``albatross experiment search`` flies):

* the shipped informed plan's prediction (``plan_seen_camera_s``: when its route first brings
  the target into our measured camera footprint; the flown missions follow it within seconds,
  docs/missions.md);
* the oracle: the fixed-wings fly the shipped scan legs while the radar scans (cameras on,
  the measured footprint), then at the map time the nearer one sees the target as soon as it
  is within the footprint's farthest corner, flying straight at it at cruise speed while the
  target comes straight at it at its own speed, with no turn, no detector miss and no
  confirmation delay. With the flown CSV, also the earlier of that and the flown informed
  mission's first detection of the target: the real camera sometimes detects beyond the
  measured footprint (the rectangle where the detection probability is >= ``p_min``), most
  often right after take-off;
* the anytime oracle: the same, told at the earliest time an anytime start can plan
  (``ANYTIME_REVOLUTIONS`` revolutions, 10 s, :mod:`groundstation.station`), turning from
  where its scan leg has brought it then, straight at the target (where it was then);
* the anytime oracle in the relays' mesh (:func:`halves_oracle_s`): the same, but its
  detection counts when it reaches the ground station, i.e. when the aircraft that made it
  is within radio range of the base or of a relay, the relays in the paper's two
  configurations (staying in the first, or told the target and moving to the second at
  their speed); the halves are what the informed plans keep, and this says whether they
  are what keeps the median out of reach;
* parallel lines (3 fixed-wings): the plan's prediction, and, if the per-mission CSV of a
  flown experiment is given (default: docs/figures/search_informed_vs_parallel.csv), the
  flown medians, whose early take-off detections the prediction lacks.

The oracle is optimistic, not a proof for every conceivable plan: other scan legs would
change which targets are seen before the map (the legs image about 2 x 25 m/s x 30 s x 350 m
= 0.5 km² of the 4 km² zone whatever their direction).

It also counts the other vessels the informed plan's cameras see 30 s or more before the
plan first flies over them (the plan's own footprint, centred on the aircraft): room a
re-tasking ground station could use, where a visit serves that vessel alone.

Medians count a target never in view as slower than any found. Prints the medians and the
ratios informed / parallel, then a JSON line with ``oracle_median_s``,
``anytime_oracle_median_s``, ``anytime_oracle_mean_s`` (a target never seen counted at
``mission.limit_s``), ``mesh_oracle_median_s`` and ``mesh_oracle_ratio_to_parallel``,
``oracle_ratio_to_parallel`` (the lower of the two oracles, against the flown parallel median
where the CSV is there) and ``informed_plan_median_s``.

    .venv/bin/python bench/search_bound.py [--runs N] [--csv FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import msgspec
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.scenario import VesselPlacement, default_scenario, place_vessels  # noqa: E402
from companion.detector_config import Footprint, load_footprint  # noqa: E402
from groundstation.coverage import first_seen_s  # noqa: E402
from groundstation.planner import Plan  # noqa: E402
from groundstation.station import ANYTIME_REVOLUTIONS  # noqa: E402
from sitl.missions.experiments import median_iqr, read_search_rows  # noqa: E402
from sitl.missions.plan_truth import PlanTruth, plan_for_layout, target_seen_s  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CSV = ROOT / "docs" / "figures" / "search_informed_vs_parallel.csv"


def median_inf(v: list[float]) -> float:
    """Median with not-found (inf) counted as slower than any found (as the experiment)."""
    return median_iqr(np.array(v, float))[0]


def _informed(plan: Plan):
    assert plan.informed is not None, "an informed plan"
    return plan.informed


def _target(plan: Plan, at_map: list[VesselPlacement]):
    """(scenario, informed part, map time, the target, its place and velocity at the map)."""
    info = _informed(plan)
    tgt = next(v for v in at_map if v.target)
    vel = tgt.speed * np.array([math.sin(tgt.heading), math.cos(tgt.heading)])
    return plan.scenario, info, float(info.t_map), tgt, np.array([tgt.x, tgt.y]), vel


def _legs_seen(plan: Plan, camera: Footprint, xy: np.ndarray, vel: np.ndarray) -> float:
    """When the shipped scan legs bring the target into the footprint (inf: not by the map)."""
    s, info = plan.scenario, _informed(plan)
    return float(first_seen_s(list(info.scan_legs), s.fixed_wing.min_turn_radius,
                              camera.width_m, camera.length_m, s.fixed_wing.speed_mps, xy, vel,
                              t_start=0.0, t_target=float(info.t_map),
                              ahead=camera.near_m + camera.length_m / 2))


def oracle_s(plan: Plan, at_map: list[VesselPlacement], camera: Footprint,
             t_turn: float | None = None) -> float:
    """The oracle's time to see the target (see the module docstring); ``at_map``: the
    vessels at the map time; ``t_turn``: when the oracle is told (default: the map time;
    earlier, the anytime oracle, from where its straight scan leg is then)."""
    s, info, t_map, tgt, xy, vel = _target(plan, at_map)
    t_legs = _legs_seen(plan, camera, xy, vel)
    reach = math.hypot(camera.near_m + camera.length_m, camera.width_m / 2)
    if t_turn is not None and t_turn < t_map:
        if t_legs <= t_turn:
            return t_legs
        then = xy - vel * (t_map - t_turn)  # (the truth at the map, back along its heading)
        at = [leg[0] + (leg[-1] - leg[0]) * (t_turn / t_map) for leg in info.scan_legs]
        d = min(float(np.hypot(*(then - p))) for p in at)
        return t_turn + max(0.0, d - reach) / (s.fixed_wing.speed_mps + tgt.speed)
    if t_legs <= t_map:
        return t_legs
    d = min(float(np.hypot(*(xy - leg[-1]))) for leg in info.scan_legs)
    return t_map + max(0.0, d - reach) / (s.fixed_wing.speed_mps + tgt.speed)


def relay_nodes(plan: Plan, t: np.ndarray, t_move: float | None) -> np.ndarray:
    """(len(t), n, 3): the base station and the relays at times ``t``, in the first
    configuration until ``t_move`` (None: never moved), then each flying straight at the
    relays' speed to its place in the second (the paper's move, all at once)."""
    s = plan.scenario
    a, b = plan.relays[0].xyz(), plan.relays[1].xyz()
    base = np.asarray(s.fleet.base_station, float)[None, :]
    a, b = np.vstack([base, a]), np.vstack([base, b])
    if t_move is None:
        return np.broadcast_to(a, (len(t), *a.shape))
    d = np.linalg.norm(b - a, axis=1)
    flown = np.clip((t - t_move) * s.relays.speed_mps, 0.0, None)[:, None]  # (T, 1)
    frac = np.divide(np.minimum(flown, d[None, :]), d[None, :], out=np.ones((len(t), len(d))),
                     where=d[None, :] > 0)
    return a[None] + frac[..., None] * (b - a)[None]


def halves_oracle_s(plan: Plan, at_map: list[VesselPlacement], camera: Footprint,
                    t_turn: float, step_s: float = 0.5, grid_m: float = 20.0,
                    horizon_s: float = 400.0) -> float:
    """The anytime oracle kept to the paper's relay mesh: the time the target's detection
    can reach the ground station (the time the experiment counts). As :func:`oracle_s`
    told at ``t_turn`` (the fixed-wings fly straight at cruise speed from their scan legs,
    without turns, and see the target within the footprint's farthest corner), but a
    detection arrives only where the aircraft that made it is within radio range of the
    base station or of a relay (fixed-wings do not forward; the outbox resends until it
    is back in range, so it may image out of range and fly back). The relays are in the
    first configuration, and either stay or, told at ``t_turn``, move to the second at
    their speed (the earlier of the two). Optimistic: every relay within range counts,
    linked to the base or not; no confirmation delay. ``horizon_s`` after ``t_turn``
    without a delivery: inf."""
    s, info, t_map, _, xy, vel = _target(plan, at_map)
    legs = list(info.scan_legs)
    t_legs = _legs_seen(plan, camera, xy, vel)
    if t_legs <= t_turn:
        return t_legs  # (the scan legs fly in the first configuration's range)
    v = s.fixed_wing.speed_mps
    reach = math.hypot(camera.near_m + camera.length_m, camera.width_m / 2)
    frac = min(t_turn / t_map, 1.0)
    at = np.array([leg[0] + (leg[-1] - leg[0]) * frac for leg in legs])  # (k, 2)
    t = t_turn + np.arange(0.0, horizon_s + step_s / 2, step_s)  # (T,)
    track = xy[None, :] + vel[None, :] * (t - t_map)[:, None]  # (T, 2)
    # points within reach of the target's track: where it can be imaged from
    lo, hi = track.min(axis=0) - reach, track.max(axis=0) + reach
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + grid_m, grid_m),
                         np.arange(lo[1], hi[1] + grid_m, grid_m))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    seg, p0 = track[-1] - track[0], track[0]
    u = np.clip((pts - p0) @ seg / max(float(seg @ seg), 1e-9), 0.0, 1.0)
    near = np.hypot(*(pts - (p0 + u[:, None] * seg)).T) <= reach
    pts = pts[near]
    arrive = t_turn + np.min(np.hypot(*(pts[:, None, :] - at[None]).transpose(2, 0, 1)),
                             axis=1) / v  # (P,)
    sees = ((np.hypot(*(pts[None] - track[:, None]).transpose(2, 0, 1)) <= reach)
            & (t[:, None] >= arrive[None, :]))  # (T, P)
    k1 = np.where(sees.any(axis=0), sees.argmax(axis=0), -1)
    ok = k1 >= 0
    if not ok.any():
        return math.inf
    pts, t1 = pts[ok], t[k1[ok]]
    dz = s.fixed_wing.altitude_m
    best = math.inf
    for t_move in (None, t_turn):
        nodes = relay_nodes(plan, t, t_move)  # (T, n, 3)
        rh = np.sqrt(np.clip(s.radio.range_m ** 2 - (dz - nodes[..., 2]) ** 2, 0.0, None))
        gap = np.full((len(t), len(pts)), np.inf)
        for i in range(nodes.shape[1]):
            d = np.hypot(pts[None, :, 0] - nodes[:, i, 0:1], pts[None, :, 1] - nodes[:, i, 1:2])
            np.minimum(gap, d - rh[:, i:i + 1], out=gap)
        # delivered at the first t with t - (t1 + flight back into range) >= 0
        latest_start = np.maximum.accumulate(t[:, None] - np.maximum(gap, 0.0) / v, axis=0)
        done = latest_start >= t1[None, :]
        k2 = np.where(done.any(axis=0), done.argmax(axis=0), -1)
        if (k2 >= 0).any():
            best = min(best, float(t[k2[k2 >= 0]].min()))
    return best


def seen_early(plan: Plan, at_map: list[VesselPlacement], camera: Footprint,
               margin_s: float = 30.0) -> tuple[int, int]:
    """(vessels other than the target the cameras see >= ``margin_s`` before the plan flies
    over them, vessels the plan flies over)."""
    s, t_map = plan.scenario, _informed(plan).t_map
    early = over = 0
    for v in at_map:
        if v.target:
            continue
        t_over = target_seen_s(s, plan.vehicles, v, 0.0, t_map)
        t_cam = target_seen_s(s, plan.vehicles, v, 0.0, t_map, camera)
        if t_over is None:
            continue
        over += 1
        early += t_cam is not None and t_cam <= t_over - margin_s
    return early, over


def seen_s(truth: PlanTruth) -> float:
    """The plan's prediction of when our camera first sees the target (inf: never)."""
    t = truth.target_seen_camera_s
    return math.inf if t is None else float(t)


def read_flown(path: Path) -> tuple[dict[str, float], dict[int, float]]:
    """Medians of the flown times to detect per method, and the informed missions' first
    detection of the target per seed."""
    rows = read_search_rows(path)
    out = {}
    for m in ("informed", "parallel"):
        t = [r["time_to_detect_s"] if r["found"] else math.inf
             for r in rows if r["method"] == m]
        if t:
            out[m] = median_inf(t)
    first = {r["seed"]: r["first_detection_s"] for r in rows
             if r["method"] == "informed" and r["found"]}
    return out, first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="layouts (seeds 0..N-1)")
    ap.add_argument("--csv", type=Path, default=DEFAULT_CSV,
                    help="per-mission CSV of a flown search experiment (skipped if absent)")
    a = ap.parse_args()
    if a.runs < 1:
        ap.error("--runs must be at least 1")
    camera = load_footprint()
    base = default_scenario()
    if not base.fleet.scan_legs:
        sys.exit("the oracle flies the scan legs: the default scenario has them off")
    oracle, anytime, mesh, informed, parallel = [], [], [], [], []
    t_any = ANYTIME_REVOLUTIONS * base.radar.scan_period_s
    early = over = 0
    for seed in range(a.runs):
        s = msgspec.structs.replace(base, seed=seed)
        rng = np.random.default_rng(seed)
        vessels = place_vessels(s, rng)
        plan, truth = plan_for_layout(s, "informed", vessels, seed)
        at_map = list(truth.vessels)
        oracle.append(oracle_s(plan, at_map, camera))
        anytime.append(min(oracle[-1], oracle_s(plan, at_map, camera, t_any)))
        mesh.append(min(halves_oracle_s(plan, at_map, camera, t_any),
                        halves_oracle_s(plan, at_map, camera, _informed(plan).t_map)))
        informed.append(seen_s(truth))
        e, o = seen_early(plan, at_map, camera)
        early, over = early + e, over + o
        parallel.append(seen_s(plan_for_layout(s, "parallel", vessels, seed)[1]))
        if (seed + 1) % 10 == 0:
            print(f"  {seed + 1}/{a.runs} layouts", file=sys.stderr, flush=True)
    flown, first = read_flown(a.csv) if a.csv.exists() else ({}, {})
    med = {"oracle": median_inf(oracle), "anytime oracle": median_inf(anytime),
           "mesh oracle": median_inf(mesh),
           "informed plan": median_inf(informed),
           "parallel plan": median_inf(parallel)}
    if first:
        oracle = [min(t, first.get(k, math.inf)) for k, t in enumerate(oracle)]
        med["oracle or flown"] = median_inf(oracle)
    print(f"{a.runs} layouts; medians of the time to see the target [s]:")
    for k, v in med.items():
        print(f"  {k:16s} {v:7.1f}")
    for k, v in flown.items():
        print(f"  {k + ' flown':16s} {v:7.1f}   ({a.csv.name})")
    par_ref = flown.get("parallel", med["parallel plan"])
    for k in ("oracle", "anytime oracle", "mesh oracle", "oracle or flown", "informed plan"):
        if k in med:
            print(f"  {k} / parallel: {med[k] / par_ref:.2f}")
    share = float(np.mean(np.array(oracle) <= 0.5 * par_ref))
    print(f"  layouts the oracle sees within half the parallel median ({0.5 * par_ref:.1f} s):"
          f" {100 * share:.0f} % (a median ratio <= 0.5 needs 50 %)")
    mesh_share = float(np.mean(np.array(mesh) <= 0.9 * par_ref))
    print(f"  layouts the mesh oracle sees within 0.9 x the parallel median "
          f"({0.9 * par_ref:.1f} s): {100 * mesh_share:.0f} % (a median ratio <= 0.9 needs 50 %)")
    print(f"  other vessels seen >= 30 s before the informed plan flies over them: {early} of"
          f" {over} ({100 * early / max(over, 1):.0f} %, {early / a.runs:.1f} per layout)")
    best = median_inf(oracle)
    lim = base.mission.limit_s
    any_mean = float(np.mean(np.minimum(np.array(anytime, float), lim)))
    print(f"  anytime oracle mean (a target never seen at {lim:.0f} s): {any_mean:.1f} s")
    print(json.dumps({"runs": a.runs, "oracle_median_s": best,
                      "anytime_oracle_median_s": med["anytime oracle"],
                      "anytime_oracle_mean_s": any_mean,
                      "mesh_oracle_median_s": med["mesh oracle"],
                      "mesh_oracle_ratio_to_parallel": med["mesh oracle"] / par_ref,
                      "mesh_oracle_within_0.9_parallel_pct": 100 * mesh_share,
                      "informed_plan_median_s": med["informed plan"],
                      "parallel_plan_median_s": med["parallel plan"],
                      "parallel_flown_median_s": flown.get("parallel"),
                      "oracle_ratio_to_parallel": best / par_ref,
                      "oracle_within_half_parallel_pct": 100 * share,
                      "others_seen_early_pct": 100 * early / max(over, 1)}))


if __name__ == "__main__":
    main()
