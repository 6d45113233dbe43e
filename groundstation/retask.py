"""Re-tasking an informed search on what the cameras have already told apart.

The informed routes visit every radar candidate, because the radar cannot tell the target
from the other vessels. The nose cameras see 350 m across, though, and often identify a
candidate's vessel as another type well before the route comes to it: on the default
scenario's layouts a quarter of the other vessels are in the camera's footprint 30 s or more
before their visit (``bench/search_bound.py``). Such a visit is wasted flight.

* :class:`OtherVessels` clusters every detection the ground station receives, whatever its
  type, and reports a vessel once it has been seen in ``min_frames`` distinct frames, all of
  one other type (``min_share``), with no detection of the target's type anywhere near it.
* :func:`cleared_visit` finds the route's visit of the candidate that vessel explains: the
  candidate, carried on along its fitted velocity to the time of the sighting, lies within
  ``match_m`` of it, and it is a single vessel (a candidate cluster wider than ``max_extent_m``
  may hide another one beside it).
* :func:`skip_visit` takes that visit out of a fixed-wing's waypoints: from where the vehicle
  is, on along its route up to the visit's transit, then the shortest flyable connection to
  the next visit's pass. The half's later passes are reached sooner than planned, so they
  move back along their candidates' velocities by the time saved. Only a visit followed by
  another one of the same half is skipped, and the last one of the first half does not
  move: the wait for the relays starts from its end and must stay as planned.
* :class:`Retasker` is the ground station's part: it follows each fixed-wing along its
  route (:class:`FlownRoute`, from its States) and, for each vessel told apart, takes the
  visit out of that vehicle's route and hands the rest to the station to send.

Pure logic: detections, poses and times come in as arguments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from albatross.scenario import Scenario
from companion import wire
from companion.detector_config import CLASS_NAMES
from groundstation.candidate_prior import identified
from groundstation.coverage import path_length
from groundstation.patterns import Pose, connect, end_pose, relay_wait_loop
from groundstation.planner import Plan, Visit

__all__ = ["Identified", "OtherVessels", "cleared_visit", "skip_visit", "new_index",
           "RouteVisits", "FlownRoute", "Retasker"]


@dataclass(frozen=True)
class Identified:
    """A vessel the cameras have identified as another type than the target."""

    x: float
    y: float
    t: float  #: frame time of the deciding detection
    vessel: int  #: its type (0..6 = A..G)
    frames: int


@dataclass
class _Cluster:
    x: float
    y: float
    w: float = 0.0
    #: its detections per type
    types: dict[int, int] = field(default_factory=dict)
    #: distinct frames (sender, frame t to the ms)
    frames: set[tuple[int, float]] = field(default_factory=set)
    level: int = 0  #: detections taken within the detector's bank envelope
    last_t: float = -math.inf  #: frame time of the detection added last
    reported: bool = False

    def add(self, msg: wire.Detection) -> None:
        """One detection more: its place in the confidence-weighted centre, and counts and
        sets, not the detections (a vessel in view for long costs each detection the same)."""
        conf = max(msg.confidence, 1e-9)  # a zero-confidence detection still places it
        w = self.w + conf
        self.x = (self.x * self.w + msg.x * conf) / w
        self.y = (self.y * self.w + msg.y * conf) / w
        self.w = w
        self.types[msg.vessel] = self.types.get(msg.vessel, 0) + 1
        self.frames.add((msg.sender, round(msg.t, 3)))
        self.level += not msg.banked
        self.last_t = msg.t


class OtherVessels:
    """Clusters detections of every type; reports the vessels told apart from the target.

    Parameters
    ----------
    target : int
        The target's type index (0..6).
    radius_m : float
        Detections within this distance of a cluster's centre join it.
    min_frames : int
        Distinct frames (sender, frame time) a cluster needs.
    min_share : float
        Share of the cluster's detections that must be of its most common type.
    exclusion_m : float
        No detection of the target's type may lie this near the cluster (over the
        ``max_age_s`` before it): a target beside another vessel is not explained away.
    max_age_s : float
        A cluster not hit for this long is forgotten (the vessels move).
    """

    def __init__(self, target: int, radius_m: float = 40.0, min_frames: int = 3,
                 min_share: float = 0.9, exclusion_m: float = 100.0,
                 max_age_s: float = 30.0) -> None:
        self.target = target
        self.radius = radius_m
        self.min_frames = min_frames
        self.min_share = min_share
        self.exclusion = exclusion_m
        self.max_age = max_age_s
        self.clusters: list[_Cluster] = []
        self._targets: list[tuple[float, float, float]] = []  # t, x, y of target-type calls
        self.identified: list[Identified] = []

    def add(self, msg: wire.Detection) -> Identified | None:
        """Take one detection; the vessel it identifies, the first time it does, else None."""
        t = msg.t
        if msg.vessel == self.target:
            self._targets.append((t, msg.x, msg.y))
        self._targets = [p for p in self._targets if t - p[0] <= self.max_age]
        self.clusters = [c for c in self.clusters if t - c.last_t <= self.max_age]
        best = min(self.clusters, key=lambda c: math.hypot(c.x - msg.x, c.y - msg.y),
                   default=None)
        if best is None or math.hypot(best.x - msg.x, best.y - msg.y) > self.radius:
            best = _Cluster(msg.x, msg.y)
            self.clusters.append(best)
        best.add(msg)
        if best.reported:
            return None
        # the most common type, the lowest index among equals
        letter = max(sorted(best.types), key=best.types.__getitem__)
        frames = best.frames
        if (letter == self.target or len(frames) < self.min_frames
                or best.types[letter] < self.min_share * sum(best.types.values())
                or best.level == 0
                or any(math.hypot(x - best.x, y - best.y) <= self.exclusion
                       for _, x, y in self._targets)):
            return None
        best.reported = True
        ident = Identified(best.x, best.y, t, letter, len(frames))
        self.identified.append(ident)
        return ident


def cleared_visit(visits: Sequence[Sequence[Visit]], ident: Identified, t_map: float,
                  done: set[tuple[int, int]] | frozenset = frozenset(), match_m: float = 60.0,
                  max_extent_m: float = 30.0) -> tuple[int, int] | None:
    """(vehicle index, visit index) of the visit, not in ``done``, whose candidate the vessel
    ``ident`` explains (the nearest within ``match_m`` at the sighting's time), or None."""
    best, best_d = None, match_m
    p = np.array([ident.x, ident.y])
    for k, route in enumerate(visits):
        for j, v in enumerate(route):
            if (k, j) in done or v.extent > max_extent_m:
                continue
            d = float(np.linalg.norm(v.at(ident.t, t_map) - p))
            if d <= best_d:
                best, best_d = (k, j), d
    return best


def _locate(w: np.ndarray, xy: np.ndarray, start: int, tol: float = 1.5) -> int | None:
    """First index ≥ ``start`` of the waypoint within ``tol`` of ``xy``."""
    d = np.hypot(*(w[start:, :2] - xy).T)
    hit = np.flatnonzero(d <= tol)
    return int(start + hit[0]) if len(hit) else None


def _heading(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.asarray(b, float)[:2] - np.asarray(a, float)[:2]
    return d / np.linalg.norm(d)


def _pose_at(w: np.ndarray, i: int) -> Pose:
    """Waypoint ``i`` of ``w``, heading along its next segment."""
    return Pose(w[i].copy(), _heading(w[i], w[i + 1]))


def skip_visit(waypoints: np.ndarray, heading_to: int, pos: np.ndarray, heading: np.ndarray,
               route: list[Visit], j: int, radius: float, speed: float,
               wait_toward: np.ndarray | None = None
               ) -> tuple[np.ndarray, dict[int, int], dict[int, np.ndarray]] | None:
    """The route ``waypoints`` (n, 2) without visit ``j`` of ``route``, flown from ``pos``.

    ``route`` holds the visits not identified yet, in order, and visit ``j``. A visit
    identified before but left in ``waypoints`` (its pass was being flown, or no connection
    was flyable) is not in it, so it goes out with the next one: its vessel is known.
    ``heading_to`` is the index of the waypoint the vehicle flies towards, ``heading`` its
    unit heading, ``speed`` its cruise speed.

    The later visits of the half are reached sooner than planned, so their passes were
    aimed where the candidates would be later: each is moved back along its candidate's
    velocity by the time saved and joined to the next by :func:`connect`. The last visit
    of the first half stays where it was (the wait for the relays starts from its end),
    and so does all that follows it. In the first half the time saved is then flown as
    whole laps of a square after that last pass
    (:func:`groundstation.patterns.relay_wait_loop`, on the side of ``wait_toward``): the
    relays move when every fixed-wing is almost done with the first half, so a vehicle done
    sooner than planned would enter the second half before them, out of the mesh's reach,
    and what its camera saw there would be lost.

    Returns the new waypoints (starting at ``pos``); for each old index that is kept, or
    moved with its pass, its new index; and the moved passes, by their position in
    ``route`` (the caller keeps them: a later skip finds the passes where they are now).
    None when the visit cannot be skipped (the vehicle is already on its pass, it is the
    last of its half or of the route, or no flyable connection exists).
    """
    w = np.asarray(waypoints, float)[:, :2]
    half = route[j].half
    if j + 1 >= len(route) or route[j + 1].half != half:
        return None
    found = _passes_from(w, route, j)
    if found is None:
        return None
    s_j, later = found
    t_j = _transit_start(w, route, j, s_j)
    if heading_to > s_j:
        return None  # flying the pass already
    p = np.asarray(pos, float)[:2]
    kept, a = _rejoin(w, heading_to, t_j, p, np.asarray(heading, float), radius)
    moved = later[:-1] if half == 0 else later  # the first half's last pass stays
    # where the route goes on unchanged: the first half's last pass, or after the half
    rest = later[len(moved)][1] if len(moved) < len(later) else later[-1][2] + 1
    s_next = later[0][1]
    try:
        corners = connect(a, _pose_at(w, s_next), radius)
        old_len = path_length(np.vstack([p, w[heading_to:s_next + 1]]), radius)
        new_len = path_length(np.vstack([p, *(w[i] for i in kept), *corners, w[s_next]]),
                              radius)
        saved = max(old_len - new_len, 0.0) / speed
        body, placed = _moved_passes(w, a, moved, saved, radius)
        if not moved:
            body = list(corners)
        elif len(moved) < len(later):
            body += list(connect(end_pose(np.array(body)), _pose_at(w, rest), radius))
    except ValueError:
        return None
    laps = np.zeros((0, 2))
    e_last = later[-1][2]
    if half == 0:
        end = end_pose(w[:e_last + 1])
        toward = wait_toward if wait_toward is not None else end.xy - end.heading
        laps, _ = relay_wait_loop(end, saved * speed, radius, np.asarray(toward, float))
    return _assemble(w, p, kept, body, placed, moved, rest, e_last, laps, half, j)


#: A pass of the route: (its visit, index of its first waypoint, of its last).
_Pass = tuple[Visit, int, int]


def _passes_from(w: np.ndarray, route: list[Visit], j: int
                 ) -> tuple[int, list[_Pass]] | None:
    """Where visit ``j``'s pass starts in ``w``, and the passes of its half after it (None
    if one is not found where it should be)."""
    half = route[j].half
    s_j = _locate(w, route[j].spiral[0], 0)
    if s_j is None:
        return None
    later = []
    start = s_j + 1
    for v in route[j + 1:]:
        if v.half != half:
            break
        a = _locate(w, v.spiral[0], start)
        b = _locate(w, v.spiral[-1], a) if a is not None else None
        if a is None or b is None:
            return None
        later.append((v, a, b))
        start = b + 1
    return s_j, later


def _transit_start(w: np.ndarray, route: list[Visit], j: int, s_j: int) -> int:
    """Index in ``w`` of the first waypoint of visit ``j``'s transit (its pass at ``s_j``):
    after the previous pass of its half, where that is still in the list (an earlier skip
    may have rebuilt the transit); the first visit of a half has its own transit, as
    planned."""
    half = route[j].half
    prev = route[j - 1] if j > 0 and route[j - 1].half == half else None
    e_prev = _locate(w, prev.spiral[-1], 0) if prev is not None else None
    if e_prev is not None and e_prev < s_j:
        return e_prev + 1
    t0 = _locate(w, route[j].leg_start, 0) if prev is None else None
    return t0 if t0 is not None and t0 <= s_j else 0


def _rejoin(w: np.ndarray, heading_to: int, t_j: int, p: np.ndarray, heading: np.ndarray,
            radius: float) -> tuple[list[int], Pose]:
    """The waypoints kept before the new connection and the pose it starts from: on along
    the route up to the visit's transit (``t_j``), or straight from the vehicle at ``p``
    when it flies that transit already. A waypoint the vehicle is turning at already (near,
    and over 60° off its nose) is not flown back to."""
    if not 0 < heading_to < t_j:
        return [], Pose(p.copy(), heading)
    kept = list(range(heading_to, t_j))
    d = w[kept[0]] - p
    dist = float(np.hypot(*d))
    if len(kept) > 1 and dist < 2 * radius and d @ heading < 0.5 * dist:
        kept = kept[1:]
    return kept, Pose(w[t_j - 1].copy(), _heading(w[t_j - 2], w[t_j - 1]) if t_j >= 2
                      else heading)


def _moved_passes(w: np.ndarray, a: Pose, moved: list[_Pass], saved: float, radius: float
                  ) -> tuple[list[np.ndarray], list[tuple[int, int]]]:
    """The passes ``moved`` back along their candidates' velocities by ``saved`` seconds,
    joined from pose ``a`` and to each other; and, per pass, (its old start index, its
    start's index in the body)."""
    body: list[np.ndarray] = []
    placed: list[tuple[int, int]] = []
    for n, (v, a_i, b_i) in enumerate(moved):
        passes = w[a_i:b_i + 1] - v.vel * saved
        hd = _heading(passes[0], passes[1])
        start_pose = a if n == 0 else end_pose(np.array(body))
        body += list(connect(start_pose, Pose(passes[0].copy(), hd), radius))
        placed.append((a_i, len(body)))
        body += list(passes)
    return body, placed


def _assemble(w: np.ndarray, p: np.ndarray, kept: list[int], body: list[np.ndarray],
              placed: list[tuple[int, int]], moved: list[_Pass], rest: int, e_last: int,
              laps: np.ndarray, half: int, j: int
              ) -> tuple[np.ndarray, dict[int, int], dict[int, np.ndarray]]:
    """:func:`skip_visit`'s result: the vehicle's position (unless on the first waypoint
    already), the waypoints kept, the new connection and moved passes, the rest of the route
    (with the wait laps after the first half's last pass, ``e_last``); the old → new index
    map and the moved passes by their position in the route."""
    first = w[kept[0]] if kept else (body[0] if body else w[rest])
    lead = [p] if np.hypot(*(first - p)) >= 1.0 else []  # no waypoint twice
    head = lead + [w[i] for i in kept] + body
    tail = [w[rest:e_last + 1], laps, w[e_last + 1:]] if half == 0 else [w[rest:]]
    new = np.vstack(head + [t for t in tail if len(t)])
    index = {i: len(lead) + n for n, i in enumerate(kept)}
    at = len(lead) + len(kept)
    for (a_i, n), (_, _, b_i) in zip(placed, moved, strict=True):
        index.update({a_i + m: at + n + m for m in range(b_i - a_i + 1)})
    off = len(head) - rest
    index.update({i: i + off + (len(laps) if half == 0 and i > e_last else 0)
                  for i in range(rest, len(w))})
    shifted = {j + 1 + m: new[at + n: at + n + b_i - a_i + 1].copy()
               for m, ((_, a_i, b_i), (_, n)) in enumerate(zip(moved, placed, strict=True))}
    return new, index, shifted


def new_index(index: dict[int, int], i: int, heading_to: int) -> int:
    """Where old waypoint ``i`` went in :func:`skip_visit`'s route: its new index if kept or
    moved; 0 if the vehicle had passed it; taken out: the start of the new connection."""
    if i in index:
        return index[i]
    if i < heading_to:
        return 0
    return max([n for o, n in index.items() if o < i], default=-1) + 1


class RouteVisits:
    """Each fixed-wing's visits as its route holds them now: those taken out are left out
    and moved passes are where they were moved to (what :func:`skip_visit` needs next);
    and which visits identified vessels have been matched to, taken out or not."""

    def __init__(self, visits: Sequence[Sequence[Visit]], t_map: float) -> None:
        self.visits = [list(r) for r in visits]  #: per vehicle, all planned, passes updated
        self.t_map = t_map
        self.removed: set[tuple[int, int]] = set()
        self.done: set[tuple[int, int]] = set()  #: matched: a skip was tried

    def match(self, ident: Identified) -> tuple[int, int] | None:
        """:func:`cleared_visit` among the visits not matched yet."""
        return cleared_visit(self.visits, ident, self.t_map, self.done)

    def skip(self, k: int, j: int, waypoints: np.ndarray, heading_to: int, pos: np.ndarray,
             heading: np.ndarray, radius: float, speed: float,
             wait_toward: np.ndarray | None = None
             ) -> tuple[np.ndarray, dict[int, int]] | None:
        """:func:`skip_visit` of vehicle ``k``'s visit ``j`` (an index into its planned
        visits), which then counts as matched; on success it counts as removed and the
        moved passes are kept. Its vessel is another than the target: the visit's
        probability of finding it becomes 0, the others' are renormalised (what a re-plan
        by expected time weighs them with)."""
        self.done.add((k, j))
        flat = [(a, b) for a, r in enumerate(self.visits) for b in range(len(r))]
        ps = [self.visits[a][b].p_target for a, b in flat]
        if ps and None not in ps:
            q = identified(np.array(ps, float), flat.index((k, j)))
            for (a, b), x in zip(flat, q, strict=True):
                self.visits[a][b] = replace(self.visits[a][b], p_target=float(x))
        kept = [jj for jj in range(len(self.visits[k])) if (k, jj) not in self.removed]
        if j not in kept:
            return None
        got = skip_visit(waypoints, heading_to, pos, heading,
                         [self.visits[k][jj] for jj in kept], kept.index(j), radius, speed,
                         wait_toward)
        if got is None:
            return None
        new, index, shifted = got
        for m, spiral in shifted.items():
            jj = kept[m]
            self.visits[k][jj] = replace(self.visits[k][jj], spiral=spiral)
        self.removed.add((k, j))
        return new, index


@dataclass
class FlownRoute:
    """What the ground station knows of a fixed-wing's informed route, for re-tasking it."""

    k: int  #: the vehicle's index in the plan (its visits)
    waypoints: np.ndarray  #: (n, 2), as the companion assembles the two halves
    half0_len: int
    relay_after: int
    heading_to: int = 1  #: from its States: the waypoint it flies towards (switched at bisectors)
    pos: np.ndarray | None = None  #: its latest State's position and velocity estimate
    vel: np.ndarray | None = None

    def follow(self, x: float, y: float, vx: float, vy: float) -> None:
        """Take a State: advance past the waypoints the vehicle at (x, y) has passed: the
        half-plane through each along the bisector of its corner (a fillet rounds a sharp
        corner without reaching the line square to the leg in)."""
        self.pos, self.vel = np.array([x, y]), np.array([vx, vy])
        w = self.waypoints
        while self.heading_to < len(w) - 1:
            a, b, c = w[self.heading_to - 1], w[self.heading_to], w[self.heading_to + 1]
            n = (b - a) / np.linalg.norm(b - a) + (c - b) / np.linalg.norm(c - b)
            if float(n @ n) < 1e-12:
                n = b - a  # a U-turn on the spot: square to the leg in
            if float((self.pos - b) @ n) < 0:
                break
            self.heading_to += 1


#: ``reroute(vehicle id, its new route, the vessel told apart, the visit taken out)``: the
#: station sends the vehicle its new route (:class:`Retasker`).
Reroute = Callable[[int, FlownRoute, Identified, int], None]


class Retasker:
    """The ground station's re-tasking of an informed search's routes.

    Every detection received goes to :class:`OtherVessels` (from the start, before a plan
    too: what the cameras tell apart during the radar scan counts). Once a plan is flown,
    each vessel told apart takes its visit out of the route of the fixed-wing that would
    fly it (:meth:`RouteVisits.skip`, from where the vehicle is as its States tell), and
    ``reroute`` sends that vehicle the rest. A vessel identified before its vehicle is heard
    flying its route waits (``early``) for the vehicle's first State in SEARCH.

    Parameters
    ----------
    scenario : the mission's scenario (the target's type, turn radius, speed, zone).
    ids : node id per vehicle name.
    enabled : re-task at all (``groundstation --retask``); off, nothing is identified.
    reroute : sends a vehicle its new route (see :data:`Reroute`).
    """

    def __init__(self, scenario: Scenario, ids: Mapping[str, int], enabled: bool,
                 reroute: Reroute) -> None:
        self.scenario = scenario
        self.ids = ids
        self.enabled = enabled
        self.reroute = reroute
        self.others = OtherVessels(CLASS_NAMES.index(scenario.vessels.target_type))
        self.routes: dict[int, FlownRoute] = {}  #: per fixed-wing id, its route flown
        self.visits: RouteVisits | None = None
        self.early: list[Identified] = []  # identified, for a vehicle not heard in SEARCH yet
        self.skipped = 0  #: visits taken out of the current plan's routes
        self._vehicles: list[int] = []  # the plan's fixed-wing ids, in its order

    def clear(self) -> None:
        """A new search: the old plan's routes are not re-tasked any more."""
        self.routes, self.visits = {}, None

    def new_plan(self, plan: Plan, msgs: Mapping[int, list[dict]]) -> None:
        """Follow the routes of ``plan`` as sent (``msgs``: per fixed-wing id, its two
        ``wire.Plan`` field sets): only an informed plan's, and only when enabled."""
        self.routes, self.visits = {}, None
        self.skipped = 0
        if plan.strategy != "informed" or not self.enabled or plan.informed is None:
            return
        self._vehicles = [self.ids[vp.id] for vp in plan.vehicles]
        for k, fid in enumerate(self._vehicles):
            h0, h1 = msgs[fid]
            pts = [w[:2] for w in h0["waypoints"] + h1["waypoints"]]
            if len(pts) >= 2:
                self.routes[fid] = FlownRoute(k, np.array(pts, float), len(h0["waypoints"]),
                                              h0.get("relay_after", 0))
        t_map = float(plan.informed.t_map)
        self.visits = RouteVisits(plan.informed.visits, t_map)
        # Vessels identified while the radar scanned (the scan legs, or the loiter):
        # taken out as soon as a vehicle is heard flying its route.
        t_scan = t_map - self.scenario.radar.duration_s
        self.early = [i for i in self.others.identified if i.t >= t_scan]

    def on_state(self, msg: wire.State, confirmed: bool) -> None:
        """Follow a fixed-wing flying its route; the vessels told apart before it was heard
        come out now (not once the target is ``confirmed``)."""
        route = self.routes.get(msg.sender)
        if route is None or msg.mode != wire.Mode.SEARCH:
            return
        route.follow(msg.x, msg.y, msg.vx, msg.vy)
        if self.early and not confirmed:
            # the ones for a vehicle not heard in SEARCH yet wait for it
            self.early = [i for i in self.early if not self.skip(i)]

    def on_detection(self, msg: wire.Detection, confirmed: bool) -> None:
        """Take a detection (a copy received once); a vessel it tells apart comes out of the
        routes, at once or once its vehicle is heard (not once the target is ``confirmed``)."""
        ident = self.others.add(msg) if self.enabled else None
        if ident is not None and not confirmed and not self.skip(ident):
            self.early.append(ident)

    def skip(self, ident: Identified) -> bool:
        """Take the visit of the candidate ``ident`` explains out of its vehicle's route and
        send that vehicle the rest (``reroute``). False: that vehicle has not been heard
        flying its route yet (nothing done); True otherwise (done, or nothing to do)."""
        rv = self.visits
        kj = rv.match(ident) if rv is not None else None
        if rv is None or kj is None:
            return True
        k, j = kj
        fid = self._vehicles[k]
        route = self.routes.get(fid)
        if route is None:
            return True
        speed = float(np.hypot(*route.vel)) if route.vel is not None else 0.0
        if route.pos is None or route.vel is None or speed < 1.0:
            return False
        s = self.scenario
        heading_to = route.heading_to
        got = rv.skip(k, j, route.waypoints, heading_to, route.pos, route.vel / speed,
                      s.fixed_wing.min_turn_radius, s.fixed_wing.speed_mps,
                      np.array(s.zone.half_centre(0)))
        if got is None:
            return True
        wps, index = got
        old_h0 = route.half0_len
        h0 = new_index(index, old_h0, heading_to) if old_h0 >= heading_to else 0
        # relay_after 0 reads "not given" to the companion: a point passed is due at once (1)
        ra = (max(new_index(index, route.relay_after, heading_to), 1) if route.relay_after
              else 0)
        self.routes[fid] = FlownRoute(k, wps, h0, ra, 1, route.pos, route.vel)
        self.skipped += 1
        self.reroute(fid, self.routes[fid], ident, j)
        return True
