"""Mission plans: a strategy turned into per-vehicle waypoints per half, relays and metrics.

``make_plan(scenario, strategy)`` builds, for ``strategy`` in ``parallel | creeping | spiral``
(non-informed, all fixed-wings) or ``informed`` (radar map + MinMax mTSP, ``informed_fixed_wings``
of them):

* each fixed-wing's waypoints for half 0 (near) and half 1 (far), flyable with fillets of the
  minimum turn radius R; half h's list starts with the transit into it;
* the two relay configurations, the repositioning command between them, and its trigger;
* metrics: geometric coverage of the zone by the swept footprint, path lengths, the estimated
  time of the longest vehicle at cruise speed, and the coverage lower bound
  A / (W · V · n) (SPEC §9: 4 km² / (100 m · 25 m/s · 3) = 533 s).

Time estimates are flown length / V: no wind, constant airspeed, turns at R (SPEC §4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from albatross.scenario import Scenario, VesselPlacement, place_vessels
from companion.detector_config import Footprint, load_footprint
from groundstation.candidates import (
    cluster_candidates,
    expanding_square,
    extract_candidates,
    match_candidates,
)
from groundstation.coverage import (
    first_seen_s,
    flyability_violations,
    path_length,
    swept_coverage,
)
from groundstation.mtsp import solve_minmax_mtsp
from groundstation.patterns import PATTERNS, Pose, TrackPlan, connect, end_pose, half_patterns
from groundstation.radarmap import RadarMap
from groundstation.relays import (
    MeshCheck,
    RelayConfiguration,
    RepositionCommand,
    RepositionTrigger,
    mesh_check,
    relay_configurations,
    reposition_command,
)
from groundstation.retask import Visit
from sitl.world.radar import RadarScan, simulate_radar

__all__ = ["STRATEGIES", "VehiclePlan", "PlanMetrics", "Plan", "make_plan", "start_poses",
           "relay_setup", "coverage_bound_s", "informed_vehicles", "radar_map_from_scans",
           "informed_from_scans", "plan_from_scans",
           "target_seen_s", "pattern_vehicles"]

STRATEGIES = PATTERNS + ("informed",)


@dataclass
class VehiclePlan:
    """One fixed-wing's plan: ``halves[h]`` is its (n, 2) waypoint list for half h."""

    id: str
    start: Pose
    halves: list[np.ndarray]
    #: index into ``halves[0]`` from which the vehicle reports "almost done" with half 0
    trigger_index: int = 0

    @property
    def waypoints(self) -> np.ndarray:
        """The whole path: start, half 0, half 1."""
        return np.vstack([self.start.xy[None, :]] + [h for h in self.halves if len(h)])

    def length(self, radius: float) -> float:
        return path_length(self.waypoints, radius)

    def half_length(self, h: int, radius: float) -> float:
        """Flown length up to the end of half ``h`` (from the start)."""
        parts = [self.start.xy[None, :]] + [x for x in self.halves[: h + 1] if len(x)]
        return path_length(np.vstack(parts), radius)


@dataclass
class PlanMetrics:
    coverage_pct: float
    longest_path_m: float
    est_time_s: float
    path_m: dict[str, float]
    half0_time_s: dict[str, float]
    bound_s: float
    trigger_time_s: float
    relay_transit_s: float
    mesh: list[MeshCheck]
    flyable: bool
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "coverage_pct": round(self.coverage_pct, 3),
            "longest_path_m": round(self.longest_path_m, 1),
            "est_time_s": round(self.est_time_s, 1),
            "bound_s": round(self.bound_s, 1),
            "path_m": {k: round(v, 1) for k, v in self.path_m.items()},
            "half0_time_s": {k: round(v, 1) for k, v in self.half0_time_s.items()},
            "reposition_trigger_s": round(self.trigger_time_s, 1),
            "relay_transit_s": round(self.relay_transit_s, 1),
            "mesh": [{"half": h, "linked_pct": round(100 * m.linked_fraction, 3),
                      "max_first_hop_m": round(m.max_first_hop, 1),
                      "max_mesh_hop_m": round(m.max_mesh_hop, 1), "max_hops": m.max_hops}
                     for h, m in enumerate(self.mesh)],
            "flyable": self.flyable,
            **self.extra,
        }


@dataclass
class Plan:
    strategy: str
    scenario: Scenario
    vehicles: list[VehiclePlan]
    relays: list[RelayConfiguration]
    reposition: RepositionCommand
    trigger: RepositionTrigger
    metrics: PlanMetrics
    #: informed strategy only: the radar map, candidates, clusters, true vessels
    informed: dict = field(default_factory=dict)


def coverage_bound_s(scenario: Scenario, n_vehicles: int) -> float:
    """Lower bound on the coverage time: A / (W · V · n) [s]."""
    return scenario.zone.area / (scenario.camera.footprint_width * scenario.fixed_wing.speed_mps
                                 * n_vehicles)


def start_poses(scenario: Scenario, n: int) -> list[Pose]:
    """Take-off poses: the runway centre, heading north (towards the zone)."""
    return [Pose.make(scenario.runway.x, scenario.runway.y, 0.0, 1.0) for _ in range(n)]


def relay_setup(scenario: Scenario) -> tuple[list[RelayConfiguration], RepositionCommand,
                                             list[MeshCheck]]:
    """The two relay configurations, the move between them and their mesh checks."""
    s = scenario
    halves = [s.zone.half(0), s.zone.half(1)]
    cfgs = relay_configurations(halves, s.fleet.base_station, s.fleet.relays,
                                s.relays.spacing_m, s.radio.range_m, s.relays.altitude_m,
                                s.fixed_wing.altitude_m)
    cmd = reposition_command(cfgs[0], cfgs[1], s.relays.speed_mps)
    checks = [mesh_check(c.xyz(), s.fleet.base_station, halves[c.half], s.radio.range_m,
                         s.fixed_wing.altitude_m) for c in cfgs]
    return cfgs, cmd, checks


def _with_transit(entry: Pose, track: TrackPlan, radius: float) -> np.ndarray:
    c = connect(entry, track.entry, radius)
    return np.vstack([c, track.waypoints]) if len(c) else track.waypoints


def pattern_vehicles(s: Scenario, pattern: str) -> list[VehiclePlan]:
    ids = s.fleet.fixed_wings
    rad = s.fixed_wing.min_turn_radius
    w, ln = s.camera.footprint_width, s.camera.footprint_length
    starts = start_poses(s, len(ids))
    entries = starts
    halves_wp: list[list[np.ndarray]] = [[] for _ in ids]
    for h in (0, 1):
        tracks = half_patterns(pattern, s.zone.half(h), entries, w, ln, rad,
                               s.fixed_wing.lane_overrun_m)
        nxt = []
        for i, (e, t) in enumerate(zip(entries, tracks, strict=True)):
            halves_wp[i].append(_with_transit(e, t, rad))
            nxt.append(t.exit)
        entries = nxt
    return [VehiclePlan(i, st, hw) for i, st, hw in zip(ids, starts, halves_wp, strict=True)]


def _finish(s: Scenario, strategy: str, vehicles: list[VehiclePlan],
            informed: dict | None = None, extra: dict | None = None) -> Plan:
    rad = s.fixed_wing.min_turn_radius
    v = s.fixed_wing.speed_mps
    cfgs, cmd, checks = relay_setup(s)
    trigger = RepositionTrigger(cmd.transit_s)
    paths = {p.id: p.length(rad) for p in vehicles}
    half0 = {p.id: p.half_length(0, rad) / v for p in vehicles}
    for p in vehicles:
        # first waypoint of half 0 from which the remaining half-0 time is ≤ the lead time
        wp = np.vstack([p.start.xy[None, :], p.halves[0]])
        cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
        remaining = (cum[-1] - cum) / v
        idx = int(np.argmax(remaining <= trigger.lead_time_s))
        p.trigger_index = max(idx - 1, 0)
    _, frac = swept_coverage([p.waypoints for p in vehicles], rad, s.camera.footprint_width,
                             s.camera.footprint_length, s.zone.bounds())
    longest = max(paths.values())
    flyable = all(not flyability_violations(p.waypoints, rad) for p in vehicles)
    metrics = PlanMetrics(
        coverage_pct=100.0 * frac,
        longest_path_m=longest,
        est_time_s=longest / v,
        path_m=paths,
        half0_time_s=half0,
        bound_s=coverage_bound_s(s, len(vehicles)),
        trigger_time_s=max(max(half0.values()) - trigger.lead_time_s, 0.0),
        relay_transit_s=cmd.transit_s,
        mesh=checks,
        flyable=flyable,
        extra=extra or {},
    )
    return Plan(strategy, s, vehicles, cfgs, cmd, trigger, metrics, informed or {})


def make_plan(scenario: Scenario, strategy: str, rng: np.random.Generator | None = None,
              vessels: list[VesselPlacement] | None = None, spiral_rings: int = 0) -> Plan:
    """Build the plan of ``strategy`` for ``scenario``.

    ``rng`` and ``vessels`` matter only to ``informed``: the radar scans the vessels (placed
    from ``rng`` when not given) and the mTSP restarts draw from ``rng``; ``spiral_rings`` is
    the number of turns of the square spiral flown at each candidate (0, the default: one pass
    straight over it, enough while the radar's candidates lie within half a footprint width
    of the vessels, as they do in 98 % of the default scenario's seeds). For the patterns
    the vessels only serve the report of when the target is first imaged.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {STRATEGIES}")
    rng = rng if rng is not None else np.random.default_rng(scenario.seed)
    vessels = vessels if vessels is not None else place_vessels(scenario, rng)
    target = next((v for v in vessels if v.target), None)
    if strategy in PATTERNS:
        vehicles = pattern_vehicles(scenario, strategy)
        seen = target_seen_s(scenario, vehicles, target, 0.0, 0.0)
        cam = target_seen_s(scenario, vehicles, target, 0.0, 0.0, _camera())
        return _finish(scenario, strategy, vehicles, {"vessels": vessels},
                       {"target_seen_s": seen, "target_seen_camera_s": cam})
    vehicles, info, extra = informed_vehicles(scenario, rng, vessels, spiral_rings)
    final = info["vessels_at_map"]
    tgt = next((v for v in final if v.target), None)
    t_map = info["t_map"]
    t_fly = 0.0 if info["scan_legs"] else t_map   # the paths start at t = 0 with scan legs
    extra["target_seen_s"] = target_seen_s(scenario, vehicles, tgt, t_fly, t_map)
    extra["target_seen_camera_s"] = target_seen_s(scenario, vehicles, tgt, t_fly, t_map,
                                                  _camera())
    return _finish(scenario, strategy, vehicles, info, extra)


@cache
def _camera() -> Footprint:
    """The shipped measured footprint, read once per process (every plan reports with it)."""
    return load_footprint()


def target_seen_s(s: Scenario, vehicles: list[VehiclePlan], target: VesselPlacement | None,
                 t_start: float, t_target: float, camera: Footprint | None = None
                 ) -> float | None:
    """When a footprint first covers the (moving) target, from the start of the search.

    The planning footprint of the scenario (centred on the vehicle), or with ``camera`` a
    measured camera + detector footprint (``width_m`` × ``length_m``, from ``near_m`` ahead):
    with ours that predicts when the flown mission first detects the target (see
    docs/missions.md).
    """
    if target is None:
        return None
    vel = target.speed * np.array([np.sin(target.heading), np.cos(target.heading)])
    if camera is None:
        w, ln, ahead = s.camera.footprint_width, s.camera.footprint_length, 0.0
    else:
        w, ln, ahead = camera.width_m, camera.length_m, camera.near_m + camera.length_m / 2
    t = first_seen_s([p.waypoints for p in vehicles], s.fixed_wing.min_turn_radius, w, ln,
                     s.fixed_wing.speed_mps, np.array([target.x, target.y]), vel,
                     t_start=t_start, t_target=t_target, ahead=ahead)
    return None if not np.isfinite(t) else t


# ------------------------------------------------------------------------- informed

def radar_map_from_scans(scenario: Scenario, scans: list[RadarScan],
                         cell: float = 10.0) -> RadarMap:
    """Fold radar revolutions into a :class:`RadarMap` over the zone plus 100 m."""
    z, r = scenario.zone, scenario.radar
    m = RadarMap((z.x_min - 100, z.x_max + 100, z.y_min - 100, z.y_max + 100), cell,
                 (r.x, r.y), r.range_m)
    for sc in scans:
        m.update(sc.t, sc.xy, sc.sigma_m)
    return m


def _best_visit(s: Scenario, pose: Pose, aim: np.ndarray, half_extent: float,
                rings: int, axis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Transit + spiral to visit ``aim``: the arrival heading (direct ± 0-90°, or either way
    along a cluster's principal ``axis``) and the turn side minimising the flown length, with
    a 1 km penalty per spiral corner outside the zone (grown by 50 m)."""
    rad = s.fixed_wing.min_turn_radius
    w = s.camera.footprint_width
    z = s.zone
    d = aim - pose.xy
    base = d / np.linalg.norm(d) if np.linalg.norm(d) > 1.0 else pose.heading
    best, best_cost = None, np.inf
    if axis is not None:
        headings = [axis, -axis]
    else:
        headings = []
        for off in np.radians([0, 30, -30, 60, -60, 90, -90]):
            c_, s_ = np.cos(off), np.sin(off)
            headings.append(np.array([c_ * base[0] - s_ * base[1], s_ * base[0] + c_ * base[1]]))
    options = []
    for hd in headings:
        for turn in (1, -1):
            sp = expanding_square(aim, hd, w, rad, rings, half_extent, turn)
            outside = ((sp[:, 0] < z.x_min - 50) | (sp[:, 0] > z.x_max + 50)
                       | (sp[:, 1] < z.y_min - 50) | (sp[:, 1] > z.y_max + 50)).sum()
            # lower bound: straight to the spiral start, then the spiral
            bound = (float(np.hypot(*(sp[0] - pose.xy))) + path_length(sp, rad)
                     + 1000.0 * outside)
            options.append((bound, outside, hd, sp))
    options.sort(key=lambda o: o[0])
    for bound, outside, hd, sp in options:
        if bound >= best_cost:
            break
        try:
            c = connect(pose, Pose(sp[0], hd), rad)
        except ValueError:
            continue
        leg = np.vstack([c, sp]) if len(c) else sp
        cost = path_length(np.vstack([pose.xy, leg]), rad) + 1000.0 * outside
        if cost < best_cost:
            best, best_cost = (leg, sp), cost
    if best is None:
        raise ValueError(f"no flyable visit of the candidate at {aim}")
    return best


def scan_leg_paths(s: Scenario, starts: list[Pose], t_map: float) -> list[np.ndarray]:
    """What the informed fixed-wings fly while the radar scans: fixed-wing k of n straight
    from its start towards the centre of the k-th of n equal strips (west to east) of the
    first half, for the length flown by ``t_map`` at cruise speed or up to that centre if
    it is nearer (there it circles until the routes come). Returns per vehicle the
    (2, 2) array [start, end]."""
    ell = s.fixed_wing.speed_mps * t_map
    x0, x1, y0, y1 = s.zone.half(0)
    n = len(starts)
    out = []
    for k, st in enumerate(starts):
        aim = np.array([x0 + (k + 0.5) * (x1 - x0) / n, (y0 + y1) / 2])
        d = aim - st.xy
        dist = float(np.linalg.norm(d))
        end = st.xy + d * min(1.0, ell / dist) if dist > 1.0 else st.xy + ell * st.heading
        out.append(np.stack([st.xy, end]))
    return out


def scan_leg_points(leg: np.ndarray, t_leg: float, speed: float) -> np.ndarray:
    """The waypoints flown for one scan leg (``[start, end]`` of :func:`scan_leg_paths` for
    ``t_leg`` seconds): a leg as long as that goes on straight for 10 s more, so that the
    routes find the fixed-wing on its line; a shorter one ends at its aim, where the
    fixed-wing circles until the routes come."""
    a, b = np.asarray(leg[0], float), np.asarray(leg[-1], float)
    d = float(np.linalg.norm(b - a))
    if d > 1.0 and d >= speed * t_leg - 1.0:
        return np.vstack([a, b, b + (b - a) * (10.0 * speed / d)])
    return np.vstack([a, b])


def relay_wait_loop(pose: Pose, wait_m: float, radius: float, toward: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """Where a fixed-wing done with the first half early waits for the relays: whole laps
    (as many as fit ``wait_m`` metres of flight best) of a 2.5 R × 2.5 R square on the side
    of ``toward``, reaching R ahead of ``pose`` and 1.5 R behind it. Each lap ends on
    ``pose`` along its heading, so the first leg and the route after the laps are flown as
    planned without the loop. Returns the waypoints (empty when no lap fits) and their
    flown length."""
    side, ahead = 2.5 * radius, radius
    lap = 4 * side - 4 * (2 - math.pi / 2) * radius   # four fillets of 90°
    laps = int(round(wait_m / lap))
    if laps <= 0:
        return np.zeros((0, 2)), 0.0
    h = pose.heading
    n = np.array([-h[1], h[0]])
    if float((toward - pose.xy) @ n) < 0:
        n = -n
    p = pose.xy
    a, b = p + ahead * h, p - (side - ahead) * h
    square = np.stack([a, a + side * n, b + side * n, b, p])
    return np.vstack([square] * laps), laps * lap


def informed_vehicles(s: Scenario, rng: np.random.Generator,
                      vessels: list[VesselPlacement], spiral_rings: int = 0,
                      link_dist: float | None = None
                      ) -> tuple[list[VehiclePlan], dict, dict]:
    """Radar map → candidates → clusters → MinMax mTSP per half → routes with spirals.

    The radar scans for ``radar.duration_s`` (the fixed-wings take off meanwhile); routes start
    at the map time. Each spiral is aimed where the candidate is predicted to be on arrival,
    c + v̂ (t_arrival − t_map), with v̂ the candidate's fitted velocity.
    """
    scans, final = simulate_radar(s, vessels, rng)
    t_map = len(scans) * s.radar.scan_period_s
    flown = scan_leg_paths(s, start_poses(s, s.fleet.informed_fixed_wings), t_map) \
        if s.fleet.scan_legs else None
    vehicles, info, extra = informed_from_scans(s, rng, scans, t_map, spiral_rings, link_dist,
                                                truth=final, flown=flown)
    info["vessels"] = vessels
    return vehicles, info, extra


def informed_from_scans(s: Scenario, rng: np.random.Generator, scans: list[RadarScan],
                        t_map: float, spiral_rings: int = 0, link_dist: float | None = None,
                        truth: list[VesselPlacement] | None = None,
                        flown: list[np.ndarray] | None = None,
                        starts: list[Pose] | None = None
                        ) -> tuple[list[VehiclePlan], dict, dict]:
    """The informed routes from radar revolutions already received (the ground station's
    view: no truth needed); ``truth`` (the vessels at ``t_map``) only adds the evaluation
    of the candidates to ``extra``.

    ``flown``: per fixed-wing, the waypoints it flew from its take-off pose (t = 0) until
    ``t_map`` while the radar scanned (:func:`scan_leg_paths`); its routes start where that
    ends, heading along its last segment, and each plan's first half begins with it. None:
    the fixed-wings circled the runway and the routes start there. ``starts`` (not with
    ``flown``): the fixed-wings' poses instead, for a search started while they are already
    out (the routes start there; the ground station's latest States of them)."""
    rad = s.fixed_wing.min_turn_radius
    w = s.camera.footprint_width
    speed = s.fixed_wing.speed_mps
    link = 1.5 * w if link_dist is None else link_dist
    final = truth if truth is not None else []
    rmap = radar_map_from_scans(s, scans)
    cands = extract_candidates(rmap, s.zone.bounds(), s.coast_polygon, t_now=t_map)
    match = match_candidates(cands, np.array([[v.x, v.y] for v in final]).reshape(-1, 2))
    cxy = np.array([[c.x, c.y] for c in cands]).reshape(-1, 2)
    # a velocity is used only where it is significant (|v̂| > 2σ_v)
    cvel = np.array([[c.vx, c.vy] if np.hypot(c.vx, c.vy) > 2 * c.sigma_v else [0.0, 0.0]
                     for c in cands]).reshape(-1, 2)
    groups = cluster_candidates(cxy, link)
    centres = np.array([cxy[g].mean(axis=0) for g in groups]).reshape(-1, 2)
    vel = np.array([cvel[g].mean(axis=0) for g in groups]).reshape(-1, 2)
    extent = np.array([np.hypot(*(cxy[g] - cxy[g].mean(axis=0)).T).max() for g in groups])
    axes = [np.linalg.svd(cxy[g] - cxy[g].mean(axis=0))[2][0] if len(g) > 1 else None
            for g in groups]
    ids = s.fleet.fixed_wings[: s.fleet.informed_fixed_wings]
    if starts is not None and (flown is not None or len(starts) != len(ids)):
        raise ValueError(f"starts: {len(starts)} poses for {len(ids)} informed fixed-wings"
                         + (", and flown given too" if flown is not None else ""))
    starts = list(starts) if starts is not None else start_poses(s, len(ids))
    legs = list(flown) if flown is not None else []
    if legs and len(legs) != len(ids):
        raise ValueError(f"flown: {len(legs)} paths for {len(ids)} informed fixed-wings")
    poses = [end_pose(leg) for leg in legs] or list(starts)
    elapsed = np.zeros(len(ids))               # flown length so far, per vehicle
    halves_wp: list[list[np.ndarray]] = [[] for _ in ids]
    visits: list[list[Visit]] = [[] for _ in ids]  # per vehicle, in flight order
    spirals: list[np.ndarray] = []
    aims: list[tuple[np.ndarray, np.ndarray]] = []
    for h in (0, 1):
        if h == 1:
            # The relays reach the second half's configuration when the last fixed-wing
            # is done with the first; one done sooner waits for them where it is.
            mid = np.array(s.zone.half_centre(0))
            for k in range(len(ids)):
                loop, flown_m = relay_wait_loop(poses[k], float(elapsed.max() - elapsed[k]),
                                                rad, mid)
                if len(loop):
                    halves_wp[k][0] = np.vstack([halves_wp[k][0], loop])
                    elapsed[k] += flown_m
        in_half = np.flatnonzero((centres[:, 1] <= s.zone.split_y) == (h == 0))
        svc = np.array([path_length(expanding_square(centres[i], np.array([0.0, 1.0]), w, rad,
                                                     spiral_rings, extent[i]), rad)
                        for i in in_half])
        sol = solve_minmax_mtsp(centres[in_half], np.array([p.xy for p in poses]), rng,
                                service=svc, offsets=elapsed.copy())
        for k, route in enumerate(sol.routes):
            wps: list[np.ndarray] = []
            pose = poses[k]
            for local in route:
                i = int(in_half[local])
                eta = t_map + (elapsed[k] + float(np.hypot(*(centres[i] - pose.xy)))) / speed
                aim = centres[i] + vel[i] * (eta - t_map)
                leg, sp = _best_visit(s, pose, aim, extent[i], spiral_rings, axes[i])
                aims.append((centres[i], aim))
                visits[k].append(Visit(h, centres[i].copy(), vel[i].copy(), float(extent[i]),
                                       leg[0].copy(), sp))
                elapsed[k] += path_length(np.vstack([pose.xy, leg]), rad)
                wps.append(leg)
                spirals.append(sp)
                pose = end_pose(sp)
            if h == 0 and legs:
                wps.insert(0, legs[k][1:])
            halves_wp[k].append(np.vstack(wps) if wps else np.zeros((0, 2)))
            poses[k] = pose
    vehicles = [VehiclePlan(i, st, hw) for i, st, hw in zip(ids, starts, halves_wp, strict=True)]
    info = {"map": rmap, "candidates": cands, "clusters": groups, "centres": centres,
            "spirals": spirals, "aims": aims, "vessels": final, "vessels_at_map": final,
            "t_map": t_map, "match": match, "scan_legs": legs, "visits": visits}
    extra: dict = {"candidates": len(cands)}
    if truth is not None:
        extra.update({"false_candidates": match.false_candidates,
                      "vessels_found": int(match.found.sum()), "vessels": len(final),
                      "candidate_error_m_max": round(float(match.error_m.max()), 1)
                      if len(final) else None})
    extra.update({"spirals": len(groups), "radar_map_s": t_map})
    return vehicles, info, extra


def plan_from_scans(scenario: Scenario, scans: list[RadarScan], t_map: float,
                    rng: np.random.Generator | None = None, spiral_rings: int = 0,
                    flown: list[np.ndarray] | None = None,
                    starts: list[Pose] | None = None) -> Plan:
    """The informed plan from the radar revolutions the ground station has received;
    ``flown``: the scan legs flown meanwhile, or ``starts``: where the fixed-wings are
    (:func:`informed_from_scans`)."""
    rng = rng if rng is not None else np.random.default_rng(scenario.seed)
    if not scans:
        raise ValueError("no radar scan received yet: the informed plan needs the radar map")
    vehicles, info, extra = informed_from_scans(scenario, rng, scans, t_map, spiral_rings,
                                                flown=flown, starts=starts)
    if not info["centres"].size:
        raise ValueError("the radar map has no candidate vessel: nothing to visit")
    return _finish(scenario, "informed", vehicles, info, extra)
