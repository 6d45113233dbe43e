"""Mission plans: a strategy turned into per-vehicle waypoints per half, relays and metrics.

Two ways in, one :class:`Plan` out:

* :func:`make_plan` for a coverage pattern (``parallel | creeping | spiral``, every
  fixed-wing);
* :func:`plan_from_scans` for ``informed``: from the base radar's revolutions as the ground
  station received them (:class:`groundstation.radarmap.RadarReturns`): radar map →
  candidates → clusters → MinMax mTSP per half → routes with a pass over each candidate,
  for ``fleet.informed_fixed_wings`` fixed-wings. Simulating the radar is the harness's job
  (``sitl.world.radar``), and so is scoring a plan against the vessels' truth
  (``sitl.missions.plan_truth``): the planner never sees either.

Each plan holds:

* each fixed-wing's waypoints for half 0 (near) and half 1 (far), flyable with fillets of the
  minimum turn radius R; half h's list starts with the transit into it;
* the two relay configurations, the repositioning command between them, and its trigger;
* metrics: geometric coverage of the zone by the swept footprint, path lengths, the estimated
  time of the longest vehicle at cruise speed, and the coverage lower bound
  A / (W · V · n) (SPEC §9: 4 km² / (100 m · 25 m/s · 3) = 533 s);
* informed only, :class:`InformedPlan`: the map, the candidates and how the routes visit them.

Time estimates are flown length / V: no wind, constant airspeed, turns at R (SPEC §4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from albatross.scenario import Scenario
from groundstation.candidate_prior import target_probabilities
from groundstation.candidates import (
    ZONE_MARGIN_M,
    Candidate,
    cluster_candidates,
    expanding_square,
    extract_candidates,
)
from groundstation.coverage import flyability_violations, path_length, swept_coverage
from groundstation.latency import solve_latency
from groundstation.mtsp import solve_minmax_mtsp
from groundstation.patterns import (
    PATTERNS,
    Pose,
    TrackPlan,
    connect,
    end_pose,
    half_patterns,
    relay_wait_loop,
)
from groundstation.radarmap import RadarMap, RadarReturns
from groundstation.relays import (
    MeshCheck,
    RelayConfiguration,
    RepositionCommand,
    RepositionTrigger,
    mesh_check,
    relay_configurations,
    reposition_command,
)

__all__ = ["PATTERNS", "STRATEGIES", "VehiclePlan", "PlanMetrics", "Plan", "Visit",
           "InformedPlan", "make_plan", "start_poses", "relay_setup", "coverage_bound_s",
           "pattern_vehicles", "radar_map_from_scans", "informed_routes", "informed_plan",
           "plan_from_scans", "scan_leg_paths", "scan_leg_points", "replan_informed",
           "replan_pattern", "in_search_area", "OBJECTIVES"]

STRATEGIES = PATTERNS + ("informed",)
#: How the informed routes order their visits: ``makespan``, the paper's MinMax mTSP (the
#: shortest longest route), or ``expected``, the least expected time until the target is
#: seen (Σ p_i t_i over the candidates' probabilities, :mod:`groundstation.latency`).
OBJECTIVES = ("makespan", "expected")

#: Under the ``expected`` objective, the first round's plan leaves the near half's clusters
#: whose probability of holding the target is below this to the next round: a pass over a
#: near-half cluster the radar ranks as unlikely delays the whole far half (it starts when
#: the last fixed-wing is done with the near one), and a round that misses the target is
#: followed by another over every candidate not identified (:mod:`groundstation.rounds`).
#: Chosen on the plans of layouts 100-199 (0, 0.02, 0.05, 0.10: ``bench/ranking_bound.py
#: --defer``), then flown on layouts 0-99 (docs/results.md).
FIRST_ROUND_DEFER_P = 0.10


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
class Visit:
    """One pass of an informed route over a radar candidate (cluster)."""

    half: int
    centre: np.ndarray  #: the candidate (cluster centre) at the map time
    vel: np.ndarray  #: its fitted velocity (zero where not significant)
    extent: float  #: radius of the candidate cluster [m]
    leg_start: np.ndarray  #: first waypoint of the transit to the pass
    spiral: np.ndarray  #: the pass (square spiral) waypoints, (n, 2)
    #: the cluster's principal axis the pass is flown along (None: a single candidate),
    #: kept so that a re-plan (:func:`replan_informed`) flies the pass as planned
    axis: np.ndarray | None = None
    #: the probability that the pass finds the target (its candidates'; None: not ranked,
    #: a re-plan then takes every such visit as equally likely)
    p_target: float | None = None

    def at(self, t: float, t_map: float) -> np.ndarray:
        """Where the candidate is predicted at time ``t``."""
        return self.centre + self.vel * (t - t_map)


@dataclass(frozen=True)
class InformedPlan:
    """What an informed plan was made from and how its routes visit it (``Plan.informed``).

    Only what the ground station knows: the vessels' truth, and how the candidates match
    it, are the harness's (``sitl.missions.plan_truth``).
    """

    t_map: float  #: the radar map's time: the routes are flown from then on
    radar_map: RadarMap
    candidates: tuple[Candidate, ...]
    clusters: tuple[list[int], ...]  #: indices into ``candidates``, one pass each
    centres: np.ndarray  #: (m, 2) the clusters' centres at ``t_map``
    spirals: tuple[np.ndarray, ...]  #: every pass, in planning order
    #: per pass, (cluster centre, where it is predicted on arrival)
    aims: tuple[tuple[np.ndarray, np.ndarray], ...]
    #: per fixed-wing, the leg [start, end] flown while the radar scanned (none: it circled)
    scan_legs: tuple[np.ndarray, ...]
    visits: tuple[tuple[Visit, ...], ...]  #: per fixed-wing, its passes in flight order
    #: per candidate, the probability that it is the target
    #: (:func:`groundstation.candidate_prior.target_probabilities`; empty: not ranked)
    p_target: tuple[float, ...] = ()
    #: the routes' objective (:data:`OBJECTIVES`)
    objective: str = "makespan"
    #: the clusters (indices into ``clusters``) left to the next round: no pass visits them
    deferred: tuple[int, ...] = ()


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
    #: informed strategy only: the radar map, candidates, clusters and visits
    informed: InformedPlan | None = None


def coverage_bound_s(scenario: Scenario, n_vehicles: int) -> float:
    """Lower bound on the coverage time: A / (W · V · n) [s]."""
    return scenario.zone.area / (scenario.camera.footprint_width * scenario.fixed_wing.speed_mps
                                 * n_vehicles)


def start_poses(scenario: Scenario, n: int) -> list[Pose]:
    """Take-off poses: the runway centre, heading north (towards the zone)."""
    return [Pose.make(scenario.runway.x, scenario.runway.y, 0.0, 1.0) for _ in range(n)]


def relay_setup(scenario: Scenario, relays: Sequence[str] | None = None
                ) -> tuple[list[RelayConfiguration], RepositionCommand, list[MeshCheck]]:
    """The two relay configurations, the move between them and their mesh checks
    (``relays``: of these relays only, the fleet's others lost; default: all of them)."""
    s = scenario
    halves = [s.zone.half(0), s.zone.half(1)]
    ids = list(s.fleet.relays) if relays is None else list(relays)
    cfgs = relay_configurations(halves, s.fleet.base_station, ids,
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
            informed: InformedPlan | None = None, extra: dict | None = None) -> Plan:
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
    return Plan(strategy, s, vehicles, cfgs, cmd, trigger, metrics, informed)


def make_plan(scenario: Scenario, strategy: str) -> Plan:
    """The plan of the coverage pattern ``strategy`` (``parallel | creeping | spiral``) for
    ``scenario``, flown by every fixed-wing.

    The informed strategy plans from the radar's revolutions (:func:`plan_from_scans`).
    """
    if strategy == "informed":
        raise ValueError("the informed plan is made from the radar's revolutions "
                         "(groundstation.planner.plan_from_scans), not by make_plan")
    if strategy not in PATTERNS:
        raise ValueError(f"unknown strategy {strategy!r}; choose one of {STRATEGIES}")
    return _finish(scenario, strategy, pattern_vehicles(scenario, strategy))


# ------------------------------------------------------------------------- informed

def radar_map_from_scans(scenario: Scenario, scans: Sequence[RadarReturns],
                         cell: float = 10.0) -> RadarMap:
    """Fold radar revolutions into a :class:`RadarMap` over the zone plus 100 m."""
    z, r = scenario.zone, scenario.radar
    m = RadarMap((z.x_min - 100, z.x_max + 100, z.y_min - 100, z.y_max + 100), cell,
                 (r.x, r.y), r.range_m)
    for sc in scans:
        m.add(sc)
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


def in_search_area(s: Scenario, xy: np.ndarray) -> np.ndarray:
    """``xy`` held within the zone grown by :data:`~groundstation.candidates.ZONE_MARGIN_M`,
    where candidates are taken from: a candidate's velocity, fitted over a map's 30 s and
    carried forward over a long route (a lone fixed-wing's, after a loss, or a late round's)
    would otherwise aim a pass far outside the zone, beyond the relays' mesh, where nothing
    was ever looked for."""
    x0, x1, y0, y1 = s.zone.bounds()
    m = ZONE_MARGIN_M
    return np.clip(np.asarray(xy, float), [x0 - m, y0 - m], [x1 + m, y1 + m])


@dataclass(frozen=True)
class _Clusters:
    """The candidates grouped for the routes: one pass per cluster."""

    groups: list[list[int]]
    centres: np.ndarray  #: (m, 2)
    vel: np.ndarray  #: (m, 2) mean significant velocity
    extent: np.ndarray  #: (m,) radius around the centre
    axes: list[np.ndarray | None]  #: principal axis of a cluster of two or more
    #: the half each cluster is routed in (None: by its centre, north of ``split_y`` or
    #: not); a re-plan keeps the halves its visits had
    halves: np.ndarray | None = None
    #: (m,) the probability that each cluster holds the target (its candidates' sum)
    p: np.ndarray | None = None

    @classmethod
    def of(cls, cands: list[Candidate], link: float,
           p_target: np.ndarray | None = None) -> _Clusters:
        cxy = np.array([[c.x, c.y] for c in cands]).reshape(-1, 2)
        # a velocity is used only where it is significant (|v̂| > 2σ_v)
        cvel = np.array([[c.vx, c.vy] if np.hypot(c.vx, c.vy) > 2 * c.sigma_v else [0.0, 0.0]
                         for c in cands]).reshape(-1, 2)
        groups = cluster_candidates(cxy, link, max_diameter=link)
        return cls(
            groups,
            np.array([cxy[g].mean(axis=0) for g in groups]).reshape(-1, 2),
            np.array([cvel[g].mean(axis=0) for g in groups]).reshape(-1, 2),
            np.array([np.hypot(*(cxy[g] - cxy[g].mean(axis=0)).T).max() for g in groups]),
            [np.linalg.svd(cxy[g] - cxy[g].mean(axis=0))[2][0] if len(g) > 1 else None
             for g in groups],
            p=(np.array([float(np.sum(p_target[g])) for g in groups])
               if p_target is not None and len(p_target) else None))


def _route_starts(s: Scenario, n: int, flown: Sequence[np.ndarray] | None,
                  starts: Sequence[Pose] | None) -> tuple[list[Pose], list[np.ndarray]]:
    """The informed fixed-wings' take-off poses and the scan legs they flew (see
    :func:`informed_routes`), checked against their number ``n``."""
    if starts is not None and (flown is not None or len(starts) != n):
        raise ValueError(f"starts: {len(starts)} poses for {n} informed fixed-wings"
                         + (", and flown given too" if flown is not None else ""))
    poses = list(starts) if starts is not None else start_poses(s, n)
    legs = list(flown) if flown is not None else []
    if legs and len(legs) != n:
        raise ValueError(f"flown: {len(legs)} paths for {n} informed fixed-wings")
    return poses, legs


class _Router:
    """The informed routes, built half by half: where each fixed-wing is (``poses``), how
    far it has flown (``elapsed``), its waypoints per half and its visits."""

    def __init__(self, s: Scenario, t_map: float, clusters: _Clusters, rings: int,
                 legs: list[np.ndarray], starts: list[Pose],
                 objective: str = "makespan", defer_below: float = 0.0) -> None:
        if objective not in OBJECTIVES:
            raise ValueError(f"objective: {objective!r}, not one of {OBJECTIVES}")
        self.s, self.t_map, self.c, self.rings, self.legs = s, t_map, clusters, rings, legs
        self.objective, self.defer_below = objective, defer_below
        self.deferred: list[int] = []  #: the near half's clusters left out (``defer_below``)
        n = len(starts)
        self.poses = [end_pose(leg) for leg in legs] or list(starts)
        self.elapsed = np.zeros(n)  # flown length so far, per vehicle
        self.halves_wp: list[list[np.ndarray]] = [[] for _ in range(n)]
        self.visits: list[list[Visit]] = [[] for _ in range(n)]  # per vehicle, in order
        self.spirals: list[np.ndarray] = []
        self.aims: list[tuple[np.ndarray, np.ndarray]] = []

    def wait_for_relays(self) -> None:
        """The relays reach the second half's configuration when the last fixed-wing is
        done with the first; one done sooner waits for them where it is."""
        rad = self.s.fixed_wing.min_turn_radius
        mid = np.array(self.s.zone.half_centre(0))
        elapsed = self.elapsed
        for k in range(len(self.poses)):
            # (the longest so far, with the laps of the vehicles before k)
            loop, flown_m = relay_wait_loop(self.poses[k], float(elapsed.max() - elapsed[k]),
                                            rad, mid)
            if len(loop):
                self.halves_wp[k][0] = np.vstack([self.halves_wp[k][0], loop])
                elapsed[k] += flown_m

    def _in_half(self, h: int) -> np.ndarray:
        c = self.c
        return (np.flatnonzero(c.halves == h) if c.halves is not None
                else np.flatnonzero((c.centres[:, 1] <= self.s.zone.split_y) == (h == 0)))

    def route_half(self, h: int, rng: np.random.Generator) -> None:
        """The order of half ``h``'s clusters, from where the vehicles are, with each
        cluster's pass as its service length: the MinMax mTSP (``makespan``) or the least
        expected length until the target is seen (``expected``: the clusters' probabilities
        as weights, and in the first half the second half's probability on its makespan,
        since the second half starts when the last vehicle is done with the first); then
        each vehicle's passes in order. The first half's clusters of probability below
        ``defer_below`` are left out (:attr:`deferred`), unless that leaves nothing to
        visit."""
        s, c = self.s, self.c
        rad, w = s.fixed_wing.min_turn_radius, s.camera.footprint_width
        in_half = self._in_half(h)
        if h == 0 and self.defer_below > 0 and c.p is not None:
            low = c.p[in_half] < self.defer_below
            if low.all() and not len(self._in_half(1)):
                low[:] = False
            self.deferred = [int(i) for i in in_half[low]]
            in_half = in_half[~low]
        svc = np.array([path_length(expanding_square(c.centres[i], np.array([0.0, 1.0]), w,
                                                     rad, self.rings, c.extent[i]), rad)
                        for i in in_half])
        starts = np.array([p.xy for p in self.poses])
        if self.objective == "expected":
            p = c.p if c.p is not None else np.ones(len(c.centres))
            later = float(p[self._in_half(1)].sum()) if h == 0 else 0.0
            routes = solve_latency(c.centres[in_half], starts, p[in_half], rng, service=svc,
                                   offsets=self.elapsed.copy(), tail_weight=later).routes
        else:
            routes = solve_minmax_mtsp(c.centres[in_half], starts, rng, service=svc,
                                       offsets=self.elapsed.copy()).routes
        for k, route in enumerate(routes):
            wps: list[np.ndarray] = []
            pose = self.poses[k]
            for local in route:
                leg, pose = self._visit(k, h, int(in_half[local]), pose)
                wps.append(leg)
            if h == 0 and self.legs:
                wps.insert(0, self.legs[k][1:])
            self.halves_wp[k].append(np.vstack(wps) if wps else np.zeros((0, 2)))
            self.poses[k] = pose

    def fill_wait(self) -> None:
        """The clusters left out of the first half (:attr:`deferred`) that a fixed-wing
        can visit in the time it would wait for the relays anyway (the first half ends
        when the longest of it does): the likeliest first, each by the vehicle whose
        pass there is shortest among those it fits; it delays nothing."""
        p = self.c.p
        for i in sorted(self.deferred, key=lambda j: -float(p[j]) if p is not None else 0.0):
            longest = float(self.elapsed.max())
            passes = [self._pass(k, i, pose) for k, pose in enumerate(self.poses)]
            fits = [(ps[3], k) for k, ps in enumerate(passes) if self.elapsed[k] + ps[3] <= longest]
            if not fits:
                continue
            _, k = min(fits)
            leg, pose = self._visit(k, 0, i, self.poses[k], passes[k])
            self.halves_wp[k][0] = np.vstack([self.halves_wp[k][0], leg])
            self.poses[k] = pose
            self.deferred.remove(i)

    def _pass(self, k: int, i: int, pose: Pose
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Vehicle ``k``'s pass over cluster ``i`` from ``pose`` (:meth:`_visit`): where it
        is aimed, the leg, its spiral and the length flown."""
        s, c = self.s, self.c
        rad, speed = s.fixed_wing.min_turn_radius, s.fixed_wing.speed_mps
        eta = self.t_map + (self.elapsed[k] + float(np.hypot(*(c.centres[i] - pose.xy)))) / speed
        aim = in_search_area(s, c.centres[i] + c.vel[i] * (eta - self.t_map))
        leg, sp = _best_visit(s, pose, aim, c.extent[i], self.rings, c.axes[i])
        return aim, leg, sp, path_length(np.vstack([pose.xy, leg]), rad)

    def _visit(self, k: int, h: int, i: int, pose: Pose,
               made: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
               ) -> tuple[np.ndarray, Pose]:
        """Vehicle ``k``'s pass over cluster ``i`` from ``pose``, aimed where the candidate
        is predicted on arrival, c + v̂ (t_arrival − t_map), held in the search's area
        (:func:`in_search_area`); the leg and the pose after. ``made``: that pass's
        :meth:`_pass`, computed already."""
        c = self.c
        aim, leg, sp, flown = made if made is not None else self._pass(k, i, pose)
        self.aims.append((c.centres[i], aim))
        axis = c.axes[i]
        self.visits[k].append(Visit(h, c.centres[i].copy(), c.vel[i].copy(), float(c.extent[i]),
                                    leg[0].copy(), sp,
                                    axis.copy() if axis is not None else None,
                                    float(c.p[i]) if c.p is not None else None))
        self.elapsed[k] += flown
        self.spirals.append(sp)
        return leg, end_pose(sp)


def informed_routes(s: Scenario, scans: Sequence[RadarReturns], t_map: float,
                    rng: np.random.Generator, spiral_rings: int = 0,
                    link_dist: float | None = None, flown: Sequence[np.ndarray] | None = None,
                    starts: Sequence[Pose] | None = None, objective: str = "makespan",
                    defer_below: float = 0.0) -> tuple[list[VehiclePlan], InformedPlan]:
    """The informed routes from radar revolutions already received (the ground station's
    view: no truth).

    Radar map → candidates (at ``t_map``) → clusters (single linkage within ``link_dist``,
    default 1.5 footprint widths) → the visits' order per half (restarts drawn from
    ``rng``) → per cluster a pass, a square spiral of ``spiral_rings`` turns, aimed where
    the candidate is predicted on arrival. A fixed-wing done with the first half before the
    others waits there for the relays (:func:`groundstation.patterns.relay_wait_loop`).
    Each candidate's probability of being the target is computed from its returns
    (:func:`groundstation.candidate_prior.target_probabilities`) and kept on the plan;
    ``objective`` (:data:`OBJECTIVES`) orders the visits by the MinMax mTSP (``makespan``,
    the paper's, the default) or by the least expected time until the target is seen under
    those probabilities (``expected``). ``defer_below`` (> 0: a first round's plan, with
    a next round to come; :data:`FIRST_ROUND_DEFER_P`): the first half's clusters less
    likely than that are left out of these routes (:attr:`InformedPlan.deferred`).

    ``flown``: per fixed-wing, the waypoints it flew from its take-off pose (t = 0) until
    ``t_map`` while the radar scanned (:func:`scan_leg_paths`); its routes start where that
    ends, heading along its last segment, and each plan's first half begins with it. None:
    the fixed-wings circled the runway and the routes start there. ``starts`` (not with
    ``flown``): the fixed-wings' poses instead, for a search started while they are already
    out (the routes start there; the ground station's latest States of them)."""
    link = 1.5 * s.camera.footprint_width if link_dist is None else link_dist
    rmap = radar_map_from_scans(s, scans)
    cands = extract_candidates(rmap, s.zone.bounds(), s.coast_polygon, t_now=t_map,
                               radar_xy=(s.radar.x, s.radar.y),
                               range_sigma_m=s.radar.range_sigma_m)
    p_target = target_probabilities(cands, s)
    clusters = _Clusters.of(cands, link, p_target)
    ids = s.fleet.fixed_wings[: s.fleet.informed_fixed_wings]
    poses, legs = _route_starts(s, len(ids), flown, starts)
    router = _Router(s, t_map, clusters, spiral_rings, legs, poses, objective, defer_below)
    router.route_half(0, rng)
    router.fill_wait()
    router.wait_for_relays()
    router.route_half(1, rng)
    vehicles = [VehiclePlan(i, st, hw)
                for i, st, hw in zip(ids, poses, router.halves_wp, strict=True)]
    info = InformedPlan(t_map, rmap, tuple(cands), tuple(clusters.groups), clusters.centres,
                        tuple(router.spirals), tuple(router.aims), tuple(legs),
                        tuple(tuple(v) for v in router.visits),
                        tuple(float(x) for x in p_target), objective, tuple(router.deferred))
    return vehicles, info


def informed_plan(scenario: Scenario, scans: Sequence[RadarReturns], t_map: float,
                  rng: np.random.Generator | None = None, spiral_rings: int = 0,
                  link_dist: float | None = None, flown: Sequence[np.ndarray] | None = None,
                  starts: Sequence[Pose] | None = None, objective: str = "makespan",
                  defer_below: float = 0.0) -> Plan:
    """The informed :class:`Plan` of :func:`informed_routes`, whatever the map holds (with
    no candidate the routes are empty; :func:`plan_from_scans` refuses that).

    ``spiral_rings`` is the number of turns of the square spiral flown at each candidate
    (0, the default: one pass straight over it, enough while the radar's candidates lie
    within half a footprint width of the vessels, as they do in 98 % of the default
    scenario's seeds). ``rng`` (default: from ``scenario.seed``) draws the solver's
    restarts; ``objective``, ``defer_below``: see :func:`informed_routes`.
    """
    rng = rng if rng is not None else np.random.default_rng(scenario.seed)
    vehicles, info = informed_routes(scenario, scans, t_map, rng, spiral_rings, link_dist,
                                     flown=flown, starts=starts, objective=objective,
                                     defer_below=defer_below)
    extra = {"candidates": len(info.candidates), "spirals": len(info.clusters),
             "radar_map_s": t_map}
    if objective != "makespan":
        extra["objective"] = objective
    if info.deferred:
        extra["deferred"] = len(info.deferred)
    return _finish(scenario, "informed", vehicles, info, extra)


def plan_from_scans(scenario: Scenario, scans: Sequence[RadarReturns], t_map: float,
                    rng: np.random.Generator | None = None, spiral_rings: int = 0,
                    flown: Sequence[np.ndarray] | None = None,
                    starts: Sequence[Pose] | None = None, objective: str = "makespan",
                    defer_below: float = 0.0) -> Plan:
    """The informed plan from the radar revolutions the ground station has received;
    ``flown``: the scan legs flown meanwhile, or ``starts``: where the fixed-wings are;
    ``objective``: ``makespan`` or ``expected``, ``defer_below`` (:func:`informed_routes`).
    ValueError without a revolution, or when the map holds no candidate (nothing to
    visit)."""
    if not scans:
        raise ValueError("no radar scan received yet: the informed plan needs the radar map")
    plan = informed_plan(scenario, scans, t_map, rng, spiral_rings, flown=flown, starts=starts,
                         objective=objective, defer_below=defer_below)
    assert plan.informed is not None
    if not plan.informed.centres.size:
        raise ValueError("the radar map has no candidate vessel: nothing to visit")
    return plan


# ------------------------------------------------------------------------- re-planning

def replan_informed(scenario: Scenario, old: InformedPlan, visits: Sequence[Visit],
                    t: float, ids: Sequence[str], poses: Sequence[Pose],
                    rng: np.random.Generator, spiral_rings: int = 0,
                    relays_moved: bool = False, relay_wait_s: float = 0.0,
                    objective: str = "makespan") -> Plan:
    """The informed plan of the ``visits`` still to fly (of plan ``old``) for the fixed-wings
    ``ids`` from where they are at ``t`` (``poses``): a vehicle lost, or back, changes who
    flies what, not what is flown.

    Each visit keeps its half and its pass's axis, and is aimed where its candidate is
    predicted on the new arrival (from ``old.t_map`` along its fitted velocity, held in
    the search's area: :func:`in_search_area`). The MinMax
    mTSP of :func:`informed_routes` shares them out half by half; a fixed-wing done with
    the first half waits there for the relays unless they have moved already
    (``relays_moved``). Each first half lasts ``relay_wait_s`` at least (the relays' transit
    still to come: their move starts when the fixed-wings are almost done with it, or has
    started), laps of :func:`groundstation.patterns.relay_wait_loop` added at its end: a
    fixed-wing given a short first half would otherwise reach the far half long before the
    relays, out of the mesh's reach. The plan's :class:`InformedPlan` has ``t`` for its map
    time (its visits' centres are at ``t``) and no scan legs.

    ``objective`` (:data:`OBJECTIVES`): ``expected`` orders the visits by the least
    expected time until the target is seen, with the visits' probabilities
    (:attr:`Visit.p_target`) renormalised over those given: the target was not seen at the
    visits flown or taken out (a visit without one, or all of them zero: equally likely).
    """
    s = scenario
    if len(ids) != len(poses) or not ids:
        raise ValueError(f"replan_informed: {len(poses)} poses for {len(ids)} fixed-wings")
    vs = list(visits)
    centres = np.array([in_search_area(s, v.at(t, old.t_map)) for v in vs]).reshape(-1, 2)
    p = np.array([v.p_target if v.p_target is not None else np.nan for v in vs], float)
    if np.isnan(p).any() or p.sum() <= 0:
        p = np.ones(len(vs))
    clusters = _Clusters([[i] for i in range(len(vs))], centres,
                         np.array([v.vel for v in vs]).reshape(-1, 2),
                         np.array([v.extent for v in vs]),
                         [v.axis for v in vs], np.array([v.half for v in vs], int),
                         p / p.sum() if len(vs) else p)
    router = _Router(s, t, clusters, spiral_rings, [], list(poses), objective)
    router.route_half(0, rng)
    if not relays_moved:
        router.wait_for_relays()
    rad = s.fixed_wing.min_turn_radius
    lap = 10.0 * rad - 4 * (2 - np.pi / 2) * rad  # (relay_wait_loop's 2.5 R square)
    mid = np.array(s.zone.half_centre(0))
    for k in range(len(ids)):
        short = relay_wait_s * s.fixed_wing.speed_mps - router.elapsed[k]
        if short > 0:  # (laps rounded up: the relays are there when it is)
            loop, flown_m = relay_wait_loop(router.poses[k], short + 0.5 * lap, rad, mid)
            if len(loop):
                h0 = router.halves_wp[k][0]
                router.halves_wp[k][0] = np.vstack([h0, loop]) if len(h0) else loop
                router.elapsed[k] += flown_m
    router.route_half(1, rng)
    vehicles = [VehiclePlan(i, st, hw) for i, st, hw in zip(ids, poses, router.halves_wp,
                                                             strict=True)]
    info = InformedPlan(t, old.radar_map, old.candidates, tuple(clusters.groups), centres,
                        tuple(router.spirals), tuple(router.aims), (),
                        tuple(tuple(v) for v in router.visits), old.p_target, objective)
    extra = {"candidates": len(old.candidates), "spirals": len(vs), "replanned_t": t}
    return _finish(s, "informed", vehicles, info, extra)


def _left_m(pose: Pose, halves: Sequence[np.ndarray], radius: float) -> float:
    """Flown length from ``pose`` through ``halves``' waypoints."""
    w = np.vstack([pose.xy[None, :], *[x for x in halves if len(x)]])
    return path_length(w, radius) if len(w) > 1 else 0.0


def replan_pattern(scenario: Scenario, strategy: str, ids: Sequence[str],
                   poses: Sequence[Pose], own: Sequence[Sequence[np.ndarray]],
                   adopted: Sequence[Sequence[np.ndarray]]) -> Plan:
    """A coverage pattern's plan for the fixed-wings ``ids`` (at ``poses``) that fly on what
    is left of their own lanes, ``own[k][h]`` per half, and the lanes ``adopted`` of a
    vehicle lost: ``adopted[h]`` is a list of waypoint runs, each given to the fixed-wing
    with the least left to fly in half ``h`` (after its own lanes of that half, joined by
    :func:`groundstation.patterns.connect`), so the halves stay in order for the relays."""
    s = scenario
    rad = s.fixed_wing.min_turn_radius
    halves = [[np.asarray(own[k][h], float).reshape(-1, 2) for h in (0, 1)]
              for k in range(len(ids))]
    for h in (0, 1):
        for run in adopted[h]:
            run = np.asarray(run, float).reshape(-1, 2)
            if len(run) < 2:
                continue

            k = min(range(len(ids)), key=lambda k, h=h: _left_m(poses[k], halves[k][:h + 1],
                                                               rad))
            prev = np.vstack([poses[k].xy[None, :], *[x for x in halves[k][:h + 1] if len(x)]])
            d = run[1] - run[0]
            entry = Pose(run[0].copy(), d / max(float(np.linalg.norm(d)), 1e-9))
            try:
                join = connect(end_pose(prev) if len(prev) > 1 else poses[k], entry, rad)
            except ValueError:
                join = np.zeros((0, 2))
            halves[k][h] = np.vstack([halves[k][h], join.reshape(-1, 2), run])
    vehicles = [VehiclePlan(i, p, hw) for i, p, hw in zip(ids, poses, halves, strict=True)]
    return _finish(s, strategy, vehicles)
