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

Pure logic: detections, poses and times come in as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from companion import wire
from groundstation.patterns import Pose, connect, end_pose

__all__ = ["Visit", "Identified", "OtherVessels", "cleared_visit", "skip_visit", "new_index",
           "RouteVisits"]


@dataclass
class Visit:
    """One pass of an informed route over a radar candidate (cluster)."""

    half: int
    centre: np.ndarray  #: the candidate (cluster centre) at the map time
    vel: np.ndarray  #: its fitted velocity (zero where not significant)
    extent: float  #: radius of the candidate cluster [m]
    leg_start: np.ndarray  #: first waypoint of the transit to the pass
    spiral: np.ndarray  #: the pass (square spiral) waypoints, (n, 2)

    def at(self, t: float, t_map: float) -> np.ndarray:
        """Where the candidate is predicted at time ``t``."""
        return self.centre + self.vel * (t - t_map)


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
    #: (frame t, sender, type, banked)
    hits: list[tuple[float, int, int, bool]] = field(default_factory=list)
    reported: bool = False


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
        self.clusters = [c for c in self.clusters if t - c.hits[-1][0] <= self.max_age]
        best = min(self.clusters, key=lambda c: math.hypot(c.x - msg.x, c.y - msg.y),
                   default=None)
        if best is None or math.hypot(best.x - msg.x, best.y - msg.y) > self.radius:
            best = _Cluster(msg.x, msg.y)
            self.clusters.append(best)
        conf = max(msg.confidence, 1e-9)  # a zero-confidence detection still places it
        w = best.w + conf
        best.x = (best.x * best.w + msg.x * conf) / w
        best.y = (best.y * best.w + msg.y * conf) / w
        best.w = w
        best.hits.append((t, msg.sender, msg.vessel, msg.banked))
        if best.reported:
            return None
        types = [h[2] for h in best.hits]
        letter = max(set(types), key=types.count)
        frames = {(h[1], round(h[0], 3)) for h in best.hits}
        if (letter == self.target or len(frames) < self.min_frames
                or types.count(letter) < self.min_share * len(types)
                or all(h[3] for h in best.hits)
                or any(math.hypot(x - best.x, y - best.y) <= self.exclusion
                       for _, x, y in self._targets)):
            return None
        best.reported = True
        ident = Identified(best.x, best.y, t, letter, len(frames))
        self.identified.append(ident)
        return ident


def cleared_visit(visits: list[list[Visit]], ident: Identified, t_map: float,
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
    whole laps of a square after that last pass (``groundstation.planner.relay_wait_loop``, on
    the side of ``wait_toward``): the relays move when every fixed-wing is almost done with
    the first half, so a vehicle done sooner than planned would enter the second half
    before them, out of the mesh's reach, and what its camera saw there would be lost.

    Returns the new waypoints (starting at ``pos``); for each old index that is kept, or
    moved with its pass, its new index; and the moved passes, by their position in
    ``route`` (the caller keeps them: a later skip finds the passes where they are now).
    None when the visit cannot be skipped (the vehicle is already on its pass, it is the
    last of its half or of the route, or no flyable connection exists).
    """
    from groundstation.coverage import path_length

    w = np.asarray(waypoints, float)[:, :2]
    half = route[j].half
    if j + 1 >= len(route) or route[j + 1].half != half:
        return None
    s_j = _locate(w, route[j].spiral[0], 0)
    if s_j is None:
        return None
    # passes of the half after visit j: (visit, start index, end index) in w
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
    # The visit's transit starts after the previous pass of its half, where that is still
    # in the list (an earlier skip may have rebuilt the transit); the first visit of a
    # half has its own transit, as planned.
    prev = route[j - 1] if j > 0 and route[j - 1].half == half else None
    e_prev = _locate(w, prev.spiral[-1], 0) if prev is not None else None
    if e_prev is not None and e_prev < s_j:
        t_j = e_prev + 1
    else:
        t0 = _locate(w, route[j].leg_start, 0) if prev is None else None
        t_j = t0 if t0 is not None and t0 <= s_j else 0
    if heading_to > s_j:
        return None  # flying the pass already
    p = np.asarray(pos, float)[:2]
    if 0 < heading_to < t_j:
        # On along the route up to the visit's transit, then across to the next pass; a
        # waypoint the vehicle is turning at already (near, and over 60° off its nose) is
        # not flown back to.
        kept = list(range(heading_to, t_j))
        d = w[kept[0]] - p
        dist = float(np.hypot(*d))
        if len(kept) > 1 and dist < 2 * radius and d @ np.asarray(heading) < 0.5 * dist:
            kept = kept[1:]
        a = Pose(w[t_j - 1].copy(), _heading(w[t_j - 2], w[t_j - 1]) if t_j >= 2
                 else np.asarray(heading, float))
    else:
        kept = []
        a = Pose(p.copy(), np.asarray(heading, float))
    moved = later[:-1] if half == 0 else later  # the first half's last pass stays
    s_next = later[0][1]
    # where the route goes on unchanged: the first half's last pass, or after the half
    rest = later[len(moved)][1] if len(moved) < len(later) else later[-1][2] + 1
    try:
        corners = connect(a, _pose_at(w, s_next), radius)
        old_len = path_length(np.vstack([p, w[heading_to:s_next + 1]]), radius)
        new_len = path_length(np.vstack([p, *(w[i] for i in kept), *corners, w[s_next]]),
                              radius)
        saved = max(old_len - new_len, 0.0) / speed
        body: list[np.ndarray] = []
        placed: list[tuple[int, int]] = []  # (old index of a moved pass start, its body index)
        for n, (v, a_i, b_i) in enumerate(moved):
            passes = w[a_i:b_i + 1] - v.vel * saved
            hd = _heading(passes[0], passes[1])
            start_pose = a if n == 0 else end_pose(np.array(body))
            body += list(connect(start_pose, Pose(passes[0].copy(), hd), radius))
            placed.append((a_i, len(body)))
            body += list(passes)
        if not moved:
            body = list(corners)
        elif len(moved) < len(later):
            body += list(connect(end_pose(np.array(body)), _pose_at(w, rest), radius))
    except ValueError:
        return None
    laps = np.zeros((0, 2))
    e_last = later[-1][2]
    if half == 0:
        from groundstation.planner import relay_wait_loop

        end = end_pose(w[:e_last + 1])
        toward = wait_toward if wait_toward is not None else end.xy - end.heading
        laps, _ = relay_wait_loop(end, saved * speed, radius, np.asarray(toward, float))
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

    def __init__(self, visits: list[list[Visit]], t_map: float) -> None:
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
        moved passes are kept."""
        self.done.add((k, j))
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
