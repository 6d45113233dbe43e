"""`albatross plan`: offline planning on a simulated layout, a summary, a PNG and optional JSON.

A simulation tool: it places the vessels, simulates the base radar over them (informed),
plans as the ground station would (:mod:`groundstation.planner`) and scores the plan against
the vessels' truth (:mod:`sitl.missions.plan_truth`).

The planner (scipy), the plot (matplotlib) and the progress bar are imported by :func:`run`:
``albatross --help`` imports every command module.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import msgspec
import numpy as np

from albatross.config import seed_arg
from albatross.scenario import (
    Scenario,
    VesselPlacement,
    default_scenario,
    load_scenario,
    place_vessels,
)
from companion.detector_config import load_footprint
from groundstation.cli.planning_args import add_objective_arg

__all__ = ["register", "run"]

_DESCRIPTION = """\
Plan a search offline on a scenario (no fleet needed) and report it.

Strategies: parallel, creeping, spiral (non-informed coverage by all fixed-wings, one track
each per half of the zone) or informed (simulated radar scan -> probabilistic map ->
candidates -> MinMax mTSP per half with one pass over each candidate, or a square spiral of
--spiral-rings turns, using fleet.informed_fixed_wings fixed-wings; while the radar scans
they fly straight legs out towards the first half, with fleet.scan_legs, and a fixed-wing
done with the first half early flies wait laps there until the relays have moved). Every
plan includes the two relay configurations and the repositioning trigger.

Prints the summary, writes a PNG (zone, coast, radar map when informed, relays, routes; for
informed also the radar map alone, beside it as NAME-radar.png) and,
with --json, ends stdout with one JSON line holding at least coverage_pct (geometric
swept-footprint check of the zone), longest_path_m and est_time_s (the longest vehicle at
cruise speed).
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plan", help="plan a search offline and write a PNG",
                              description=_DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--strategy", choices=["parallel", "creeping", "spiral", "informed"],
                   default="parallel", help="search strategy (default: parallel)")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario TOML (default: the packaged default scenario)")
    p.add_argument("--seed", type=seed_arg, default=None,
                   help="seed for vessel placement, radar and mTSP (default: scenario.seed)")
    p.add_argument("--out", type=Path, default=None,
                   help="PNG path (default: runs/plan-STRATEGY.png)")
    p.add_argument("--no-png", action="store_true", help="do not write the PNG")
    p.add_argument("--json", action="store_true",
                   help="end stdout with one JSON line of metrics")
    p.add_argument("--radar-trials", type=int, default=0, metavar="N",
                   help="informed only: also plan N seeded vessel placements and report how "
                        "often every vessel was within 50 m of a candidate, the false "
                        "candidates, and when the target (moving, unless --static-vessels) is "
                        "first imaged by the "
                        "informed plan and by parallel lines with all fixed-wings (by the "
                        "planning footprint and by the measured camera footprint)")
    p.add_argument("--spiral-rings", type=int, default=0, metavar="N",
                   help="informed only: turns of the square spiral around each candidate "
                        "(default 0: one pass straight over it)")
    add_objective_arg(p)
    p.add_argument("--static-vessels", action="store_true",
                   help="place the vessels with zero speed (a like-for-like check of the "
                        "patterns' geometric coverage against the radar plan)")
    p.set_defaults(func=run)


def _place(scenario: Scenario, rng: np.random.Generator, static: bool
           ) -> list[VesselPlacement]:
    vessels = place_vessels(scenario, rng)
    return [msgspec.structs.replace(v, speed=0.0) for v in vessels] if static else vessels


def _radar_trials(scenario: Scenario, n: int, seed0: int, static: bool = False,
                  rings: int = 0) -> dict:
    """Seeded informed plans: candidate quality, and when the target is first imaged by the
    informed plan (2 fixed-wings) and by parallel lines (3 fixed-wings) on the same vessels."""
    from rich.progress import Progress

    from groundstation.planner import pattern_vehicles
    from sitl.missions.plan_truth import plan_for_layout, target_seen_s

    parallel = pattern_vehicles(scenario, "parallel")  # (its routes only: no metrics needed)
    camera = load_footprint()
    all_found = 0
    false, errors, seen_inf, seen_par, cam_inf, cam_par = [], [], [], [], [], []
    with Progress(transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("radar trials", total=n)
        for k in range(n):
            rng = np.random.default_rng(seed0 + k)
            vessels = _place(scenario, rng, static)
            _, truth = plan_for_layout(scenario, "informed", vessels, seed0 + k, rings)
            m = truth.match
            assert m is not None
            all_found += m.all_found
            false.append(m.false_candidates)
            errors.extend(m.error_m.tolist())
            target = next(v for v in vessels if v.target)
            seen_inf.append(truth.target_seen_s)
            seen_par.append(target_seen_s(scenario, parallel, target, 0.0, 0.0))
            cam_inf.append(truth.target_seen_camera_s)
            cam_par.append(target_seen_s(scenario, parallel, target, 0.0, 0.0, camera))
            prog.advance(task)
    err = np.array(errors)

    def stats(xs: list) -> dict:
        got = np.array([x for x in xs if x is not None], float)
        return {"seen_pct": round(100.0 * len(got) / max(len(xs), 1), 1),
                "median_s": round(float(np.median(got)), 1) if got.size else None}

    def first_pct(xs: list, ys: list) -> float:
        wins = sum(1 for a, b in zip(xs, ys, strict=True) if a is not None and (b is None or a < b))
        return round(100.0 * wins / max(n, 1), 1)

    return {"radar_trials": n,
            "all_vessels_within_50m_pct": round(100.0 * all_found / max(n, 1), 2),
            "false_candidates_total": int(np.sum(false)),
            "false_candidates_mean": round(float(np.mean(false)), 3) if false else 0.0,
            "candidate_error_m_median": round(float(np.median(err)), 1) if err.size else None,
            "target_seen_informed": stats(seen_inf),
            "target_seen_parallel": stats(seen_par),
            "informed_first_pct": first_pct(seen_inf, seen_par),
            # the same plans seen by our camera + detector's measured footprint
            "camera_seen_informed": stats(cam_inf),
            "camera_seen_parallel": stats(cam_par),
            "camera_informed_first_pct": first_pct(cam_inf, cam_par)}


def run(args: argparse.Namespace) -> int:
    from groundstation.plan_plot import plot_plan, plot_radar_map
    from sitl.missions.plan_truth import plan_for_layout

    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    seed = scenario.seed if args.seed is None else args.seed
    rng = np.random.default_rng(seed)
    if args.spiral_rings < 0:
        raise ValueError("--spiral-rings must be 0 or more")
    plan, truth = plan_for_layout(scenario, args.strategy,
                                  _place(scenario, rng, args.static_vessels), seed,
                                  args.spiral_rings, objective=args.objective)
    m = plan.metrics
    d = {**m.as_dict(), **truth.as_dict()}
    d["strategy"] = args.strategy
    d["seed"] = seed
    d["fixed_wings"] = len(plan.vehicles)
    if args.radar_trials and args.strategy == "informed":
        d.update(_radar_trials(scenario, args.radar_trials, seed, args.static_vessels,
                               args.spiral_rings))
    png = None
    if not args.no_png:
        png = args.out or Path("runs") / f"plan-{args.strategy}.png"
        plot_plan(plan, png, vessels=truth.vessels)
        d["png"] = str(png)
        if plan.informed is not None:
            radar_png = png.with_name(png.stem + "-radar.png")
            plot_radar_map(plan.informed.radar_map, radar_png, scenario.coast_polygon,
                           scenario.zone.bounds(), plan.informed.candidates)
            d["radar_png"] = str(radar_png)

    v = scenario.fixed_wing
    print(f"plan: {args.strategy} on scenario '{scenario.name}' (seed {seed}), "
          f"{len(plan.vehicles)} fixed-wings at {v.speed_mps:g} m/s, R = "
          f"{v.min_turn_radius:.0f} m (bank {v.bank_limit_deg:g} deg), footprint "
          f"{scenario.camera.footprint_width:g} m x {scenario.camera.footprint_length:g} m")
    for p in plan.vehicles:
        print(f"  {p.id}: {m.path_m[p.id] / 1000:.2f} km ({m.path_m[p.id] / v.speed_mps:.0f} s),"
              f" half 0 done at {m.half0_time_s[p.id]:.0f} s, waypoints "
              f"{[len(h) for h in p.halves]}")
    print(f"  coverage of the zone (swept footprint, geometric): {m.coverage_pct:.2f} %")
    print(f"  longest path {m.longest_path_m:.0f} m -> est. time {m.est_time_s:.0f} s "
          f"({m.est_time_s / 60:.1f} min); bound A/(W V n) = {m.bound_s:.0f} s "
          f"for {len(plan.vehicles)} fixed-wings")
    for h, mc in enumerate(m.mesh):
        print(f"  relays, half {h}: {len(plan.relays[h].ids)} relays, points linked "
              f"{100 * mc.linked_fraction:.1f} %, worst first hop {mc.max_first_hop:.0f} m, "
              f"longest mesh hop {mc.max_mesh_hop:.0f} m, up to {mc.max_hops} hops")
    print(f"  reposition: {len(plan.reposition.moves)} relays move "
          f"({plan.reposition.transit_s:.0f} s transit), sent at ~{m.trigger_time_s:.0f} s "
          f"when every fixed-wing has <= {plan.trigger.lead_time_s:.0f} s of half 0 left")
    if args.strategy == "informed":
        print(f"  radar: {d['radar_map_s']:.0f} s of scans -> {d['candidates']} candidates "
              f"({d['false_candidates']} false), {d['vessels_found']}/{d['vessels']} vessels "
              f"within 50 m, {d['spirals']} spirals")
    ts = truth.target_seen_s
    print("  target first under a footprint at "
          + (f"{ts:.0f} s" if ts is not None else "never (it slipped through)"))
    if "radar_trials" in d:
        ti, tp = d["target_seen_informed"], d["target_seen_parallel"]
        print(f"  radar trials: every vessel within 50 m of a candidate in "
              f"{d['all_vessels_within_50m_pct']:.1f} % of {d['radar_trials']} seeds; "
              f"{d['false_candidates_total']} false candidates in all")
        print(f"  target imaged: informed (2 FW) in {ti['seen_pct']:.0f} % of seeds, median "
              f"{ti['median_s']} s; parallel (3 FW) in {tp['seen_pct']:.0f} %, median "
              f"{tp['median_s']} s; informed first in {d['informed_first_pct']:.0f} %")
        ci, cp = d["camera_seen_informed"], d["camera_seen_parallel"]
        print(f"  with the measured camera footprint: informed in {ci['seen_pct']:.0f} %, "
              f"median {ci['median_s']} s; parallel in {cp['seen_pct']:.0f} %, median "
              f"{cp['median_s']} s; informed first in {d['camera_informed_first_pct']:.0f} %")
    if png:
        print(f"  wrote {png}" + (f" and {d['radar_png']}" if "radar_png" in d else ""))
    if args.json:
        print(json.dumps(d))
    return 0
