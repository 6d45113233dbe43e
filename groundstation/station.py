"""The ground station on the mesh (node 0): supervision, planning, plans out, target in.

:class:`GroundStation` is the logic of the ``albatross groundstation`` process, free of
I/O and clocks (time comes in as arguments; the bus is behind a
:class:`companion.mesh.MeshNode`):

* tracks every vehicle's ``State`` (its heartbeat over the mesh) as a
  :class:`groundstation.local_wire.VehicleView`;
* keeps the base radar's latest ``radar.duration_s`` of revolutions for the informed plan
  (the radar keeps turning): a search asked for after that plans from the latest map, its
  routes starting where the fixed-wings are (their latest ``State``);
* on an operator's :class:`~groundstation.local_wire.SearchRequest` builds the plan
  (:func:`groundstation.planner.make_plan` for the patterns,
  :func:`groundstation.planner.plan_from_scans` for ``informed``) and sends each fixed-wing
  its two halves as ``wire.Plan`` messages, again every ``resend_s`` until the vehicle
  acknowledges that plan (``Command PLAN_RECEIVED``);
* runs the relay repositioning (:class:`groundstation.relay_supervisor.RelaySupervisor`),
  repeating each order ``order_repeats`` times (the radio may lose one);
* acknowledges every ``Detection`` copy received, once a second
  (:class:`companion.delivery.DetectionInbox`: the vehicles resend what is not
  acknowledged, and a resent copy is used once);
* once a search is asked for, feeds every new detection to
  :class:`groundstation.confirm.TargetConfirmer` (an informed search's from its scan legs,
  flown while the radar scans) and, once the target is confirmed, broadcasts ``Command
  TARGET_CONFIRMED`` (before the operator's first request nothing is confirmed: a fleet
  loitering is not searching).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from albatross.nodes import node_ids
from albatross.scenario import Scenario
from companion import wire
from companion.delivery import DetectionInbox
from companion.mesh import MeshNode
from groundstation import local_wire as op
from groundstation.relay_supervisor import RelayOrder, RelaySupervisor

__all__ = ["GroundStation", "plan_messages"]

log = logging.getLogger(__name__)

#: Waypoints one ``wire.Plan`` holds (its ``waypoints`` field's max_length).
PLAN_MAX_WAYPOINTS = 1024
#: Detections the station keeps a record of (an hour of three cameras at 2 Hz is 21 600).
RECEIVED_MEMORY = 100_000


def plan_halves(target: int, plan_id: int, speed: float, half0: list, half1: list,
                relay_after: int = 0, transit: bool = False) -> list[dict]:
    """The field sets of the two ``wire.Plan`` messages of one vehicle's plan."""
    extra = {"transit": True} if transit else {}
    return [{"target": target, "plan_id": plan_id, "half": 0, "speed": speed,
             "waypoints": half0, "relay_after": relay_after, **extra},
            {"target": target, "plan_id": plan_id, "half": 1, "speed": speed,
             "waypoints": half1, **extra}]


def plan_messages(plan, ids: dict[str, int], plan_id: int, altitude: float,
                  speed: float) -> dict[int, list[dict]]:
    """Per fixed-wing id, the field sets of its two ``wire.Plan`` halves.

    Half 0 carries ``relay_after``: the waypoints of the mission (half 0 + half 1, as the
    companion assembles it) up to and including ``halves[0][trigger_index]``, the plan's
    "almost done with half 0" point, past which the vehicle asks for the relay move (the
    in-process missions use the same point, :func:`sitl.missions.mission.plan_missions`).
    """
    out: dict[int, list[dict]] = {}
    for vp in plan.vehicles:
        halves: list[list] = [[], []]
        prev = None
        relay_after = 0
        for h, pts in enumerate(vp.halves[:2]):
            wps = halves[h]
            for k, (x, y) in enumerate(np.asarray(pts).reshape(-1, 2)):
                if prev is None or math.hypot(x - prev[0], y - prev[1]) >= 1.0:
                    prev = (float(x), float(y))
                    wps.append((float(x), float(y), float(altitude)))
                if h == 0 and k == vp.trigger_index:
                    relay_after = len(wps)
        out[ids[vp.id]] = plan_halves(ids[vp.id], plan_id, speed, *halves,
                                      relay_after=relay_after)
    return out


def flies(halves: list[dict]) -> bool:
    """Whether the fixed-wing given these plan halves flies them: two waypoints at least
    (:class:`companion.plan_follower.PlanAssembler` ignores a plan of fewer)."""
    return sum(len(h["waypoints"]) for h in halves) >= 2


def asks_for_relays(halves: list[dict]) -> bool:
    """Whether the fixed-wing given these plan halves will ask for the relay move: it flies
    them (:func:`flies`) and has a first half to be almost done with (one with an empty
    half 0 is past it from the start)."""
    return len(halves[0]["waypoints"]) > 0 and flies(halves)


@dataclass
class _Pending:
    msgs: list[dict]
    sent_t: float = -math.inf
    acked: bool = False

    @property
    def plan_id(self) -> int:
        return self.msgs[0]["plan_id"]

    @property
    def transit(self) -> bool:
        return bool(self.msgs[0].get("transit", False))


@dataclass
class _Route:
    """What the station knows of a fixed-wing's informed route, for re-tasking it."""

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


@dataclass
class GroundStation:
    scenario: Scenario
    node: MeshNode
    seed: int = 0
    resend_s: float = 3.0
    order_repeats: int = 3
    order_every_s: float = 5.0
    views: dict[int, op.VehicleView] = field(default_factory=dict)
    scans: list = field(default_factory=list)
    phase: str = "idle"
    message: str = ""
    request_id: str = ""
    strategy: str = ""
    #: informed: take out of the routes the visits of candidates the cameras have
    #: identified as other vessels (groundstation.retask)
    retask: bool = False
    #: once every fixed-wing has flown its plan with no target confirmed, how long to wait
    #: for late detections (resent copies) before the phase says "flown" (as the
    #: in-process missions' grace_s)
    flown_grace_s: float = 60.0
    #: the station's time and the vehicles' frame times are one clock (SITL: the world's;
    #: the station's time is the last tick it heard, so a frame can be a little later): a
    #: confirmation is then not earlier than the detection that makes it
    shared_clock: bool = True

    def __post_init__(self) -> None:
        from groundstation.confirm import TargetConfirmer
        from groundstation.planner import relay_setup

        s = self.scenario
        self.ids = node_ids(s)
        self.names = {v: k for k, v in self.ids.items()}
        self.fixed_wings = [self.ids[f] for f in s.fleet.fixed_wings]
        _, self._reposition, _ = relay_setup(s)
        #: the relay repositioning of the current plan (None before the first plan)
        self.supervisor: RelaySupervisor | None = None
        self.confirmer = TargetConfirmer(s.vessels.target_type)
        self.confirmation = None
        self.inbox = DetectionInbox()
        #: every detection received (a resent copy once), with the station's time at its
        #: arrival: the mission report's record (the latest RECEIVED_MEMORY)
        self.received: deque[tuple[float, wire.Detection]] = deque(maxlen=RECEIVED_MEMORY)
        self.pending: dict[int, _Pending] = {}
        self.plan_id = 0
        self.plan = None
        #: relay orders, each sent order_repeats times (no acknowledgement):
        #: [field set, copies sent, last t]
        self._repeats: list[list] = []
        self._t = 0.0
        self._confirm_sent = 0
        self._confirm_last = -math.inf
        self._deferred: op.SearchRequest | None = None
        #: informed re-tasking (groundstation.retask): routes per fixed-wing id, the
        #: detections' other vessels, the visits taken out (or found impossible to)
        from companion.detector_config import CLASS_NAMES
        from groundstation.retask import OtherVessels

        self._routes: dict[int, _Route] = {}
        #: every detection, from the start: vessels told apart (before a plan too)
        self._others = OtherVessels(CLASS_NAMES.index(s.vessels.target_type))
        self._route_visits = None
        self._early: list = []  # identified during the radar scan, for the plan to come
        #: informed: the scan legs flown while the radar scans (None: none out)
        self._legs: list[np.ndarray] | None = None
        self._searching = False  # a search was asked for: detections count
        #: per vehicle, the search's start by its own clock (a vehicle's times need not be
        #: the station's): its frames from then on count
        self._search_from: dict[int, float] = {}
        self.visits_skipped = 0
        #: the current plan's flying fixed-wings: "sent", then "flying" (a State saying
        #: SEARCH once it has acknowledged the plan), then "done" (LOITER after that)
        self._flight: dict[int, str] = {}
        self._flown_t: float | None = None  # when the last of them was done
        #: revolutions in one radar map (radar.duration_s)
        self.radar_window = max(1, math.ceil(s.radar.duration_s / s.radar.scan_period_s - 1e-9))
        self.radar_scans = 0  #: revolutions received
        #: per vehicle, its latest State and the station's time at its arrival
        self._heard: dict[int, tuple[wire.State, float]] = {}
        self.node.on(wire.State, self._on_state)
        self.node.on(wire.Detection, self._on_detection)
        self.node.on(wire.Command, self._on_command)

    # -- mesh in ----------------------------------------------------------------------------
    def _on_state(self, msg: wire.State) -> None:
        old = self.views.get(msg.sender)
        if old is not None and msg.t < old.t:
            return
        name = self.names.get(msg.sender, str(msg.sender))
        self.views[msg.sender] = op.VehicleView(
            name, msg.sender, msg.role, msg.mode, msg.t, msg.x, msg.y, msg.z, msg.pos_std,
            (old.heard if old else 0) + 1)
        self._heard[msg.sender] = (msg, self._t)
        self._follow_flight(msg)
        route = self._routes.get(msg.sender)
        if route is not None and msg.mode == wire.Mode.SEARCH:
            route.follow(msg.x, msg.y, msg.vx, msg.vy)
            if self._early and self.confirmation is None:
                # the ones for a vehicle not heard in SEARCH yet wait for it
                self._early = [i for i in self._early if not self._retask(i)]

    def _follow_flight(self, msg: wire.State) -> None:
        """Note a flying fixed-wing's progress through its plan from its State."""
        state = self._flight.get(msg.sender)
        p = self.pending.get(msg.sender)
        if state == "sent" and msg.mode == wire.Mode.SEARCH and p is not None and p.acked:
            self._flight[msg.sender] = "flying"
        elif state == "flying" and msg.mode == wire.Mode.LOITER:
            self._flight[msg.sender] = "done"
            log.info("%s has flown its plan", self.names.get(msg.sender, str(msg.sender)))
            if all(v == "done" for v in self._flight.values()):
                self._flown_t = self._t

    def _on_detection(self, msg: wire.Detection) -> None:
        if not self.inbox.receive(msg):
            return  # a resent copy of one received before (acknowledged again)
        self.received.append((self._t, msg))
        ident = self._others.add(msg) if self.retask else None
        if ident is not None and self.confirmation is None and not self._retask(ident):
            self._early.append(ident)
        if not self._searching or msg.t < self._search_from.get(msg.sender, -math.inf):
            # No search asked for yet (the fixed-wings loiter): a new search counts only the
            # detections from its start (its scan legs'), and none confirms before. A frame
            # from before the search (a resent copy, or one late) is the last search's.
            return
        c = self.confirmer.add(msg, max(self._t, msg.t) if self.shared_clock else self._t)
        if c is not None and self.confirmation is None:
            self.confirmation = c
            self.phase = "confirmed"
            self.message = f"target confirmed at ({c.x:.0f}, {c.y:.0f}) after {c.hits} hits"
            log.info(self.message)

    def _on_command(self, msg: wire.Command) -> None:
        if msg.code == wire.CommandCode.PLAN_RECEIVED:
            p = self.pending.get(msg.sender)
            if p is None or not msg.params or msg.params[0] != p.plan_id:
                log.debug("plan acknowledgement %s from %d: not the plan sent to it",
                          msg.params, msg.sender)
            elif not p.acked:
                p.acked = True
                log.info("%s flies plan %d%s", self.names.get(msg.sender, str(msg.sender)),
                         p.plan_id, " (its scan leg)" if p.transit else "")
                if (not p.transit and self.phase == "sending"
                        and all(q.acked for q in self.pending.values())):
                    self.phase = "searching"
            return
        if self.supervisor is None:
            return  # no plan yet: nothing to reposition for
        self._order_relays(self.supervisor.on_command(msg, self._t))

    def on_radar(self, scan: op.RadarScanMsg) -> None:
        from sitl.world.radar import RadarScan

        n = len(scan.t)
        xy = np.column_stack([scan.x, scan.y]) if n else np.zeros((0, 2))
        self.scans.append(RadarScan(scan.t0, np.asarray(scan.t, float), np.zeros(n),
                                    np.zeros(n), xy, np.asarray(scan.sigma, float),
                                    np.zeros(n, np.int64)))
        if self._deferred is None:  # (a search waiting for the first map keeps it whole)
            del self.scans[:-(self.radar_window + 2)]
        self.radar_scans += 1

    def _poses_now(self) -> list | None:
        """The informed fixed-wings' poses from their latest States (the runway's for one
        not heard, or flying slower than 1 m/s); None if none is heard."""
        from groundstation.patterns import Pose
        from groundstation.planner import start_poses

        s = self.scenario
        ids = [self.ids[f] for f in s.fleet.fixed_wings[: s.fleet.informed_fixed_wings]]
        if not any(i in self._heard for i in ids):
            return None
        out = []
        for i, home in zip(ids, start_poses(s, len(ids)), strict=True):
            m = self._heard[i][0] if i in self._heard else None
            fast = m is not None and math.hypot(m.vx, m.vy) >= 1.0
            out.append(Pose.make(m.x, m.y, m.vx, m.vy) if fast else home)
        return out

    # -- operator in ------------------------------------------------------------------------
    def start_search(self, req: op.SearchRequest, t: float) -> None:
        """Plan ``req.strategy`` now and start sending it."""
        from groundstation.planner import STRATEGIES, make_plan, plan_from_scans

        s = self.scenario
        #: the informed request deferred until the radar map, back from tick()
        resumed = self._deferred is not None and req.request_id == self.request_id
        if req.request_id == self.request_id and not (
                resumed and t + 1e-6 >= s.radar.duration_s):
            return  # a repeat of the request being served (or waiting for the radar)
        self._deferred = None
        self.request_id, self.strategy = req.request_id, req.strategy
        rng = np.random.default_rng([self.seed, 17])
        try:
            if req.strategy not in STRATEGIES:
                raise ValueError(f"unknown strategy {req.strategy!r}; one of {STRATEGIES}")
            if req.strategy == "informed":
                if t + 1e-6 < s.radar.duration_s:
                    # Plan once the radar has scanned long enough (tick does it); the
                    # fixed-wings fly their scan legs meanwhile.
                    self._deferred = req
                    self.phase = "planning"
                    self.message = (f"waiting for the radar map ({t:.0f} of "
                                    f"{s.radar.duration_s:.0f} s scanned)")
                    self._new_search(t)  # the old plan's routes are not re-tasked any more
                    if s.fleet.scan_legs and s.radar.duration_s - t >= 1.0:
                        self._send_scan_legs(t)
                    return
                # The latest map's worth of revolutions, up to the end of the last one. A
                # search resumed after the radar's first map flies on from its scan legs;
                # one asked for later, from where the fixed-wings are.
                period = s.radar.scan_period_s
                # (resumed: the first map's, the revolutions begun before radar.duration_s)
                scans = ([sc for sc in self.scans if sc.t0 < s.radar.duration_s - 1e-9]
                         if resumed else self.scans)[-self.radar_window:]
                if not resumed and len(scans) < self.radar_window:
                    wait = period * (self.radar_window - len(scans))
                    raise ValueError(
                        f"the radar map is incomplete: {len(scans)} of {self.radar_window} "
                        f"revolutions received; ask again in {wait:.0f} s")
                t_map = scans[-1].t0 + period if scans else 0.0
                plan = plan_from_scans(s, scans, t_map, rng,
                                       flown=self._legs if resumed else None,
                                       starts=None if resumed else self._poses_now())
            else:
                plan = make_plan(s, req.strategy, rng, vessels=[])
        except ValueError as exc:
            self._legs = None
            self.phase, self.message = "failed", f"no plan: {exc}"
            log.warning(self.message)
            return
        msgs = plan_messages(plan, self.ids, self.plan_id + 1, s.fixed_wing.altitude_m,
                             s.fixed_wing.speed_mps)
        too_long = [self.names[f] for f, m in msgs.items()
                    if any(len(h["waypoints"]) > PLAN_MAX_WAYPOINTS for h in m)]
        if too_long:
            self.phase = "failed"
            self.message = (f"no plan: a half of {', '.join(too_long)} has more than "
                            f"{PLAN_MAX_WAYPOINTS} waypoints, more than one wire.Plan holds")
            log.warning(self.message)
            return
        if not resumed:  # (a deferred one counts from the request, its scan legs')
            self._new_search(t)
        self.plan = plan
        self.plan_id += 1  # (the id msgs carry)
        self._legs = None
        if self.supervisor is None or self.supervisor.issued_at is None:
            # The relays move once every fixed-wing that flies a first half has asked: the
            # informed plan flies two of the three (the third loiters and never asks).
            asking = [fid for fid, m in msgs.items() if asks_for_relays(m)]
            self.supervisor = RelaySupervisor(self._reposition, asking, self.ids)
            if not asking:  # no first half to fly (an informed map with nothing near)
                self._order_relays(self.supervisor.issue(t))
        # A vehicle given fewer than two waypoints would not fly them (nor acknowledge
        # them, nor say SEARCH): it is not sent a plan, nor waited for.
        self.pending = {fid: _Pending(m) for fid, m in msgs.items() if flies(m)}
        self._flight = {fid: "sent" for fid in self.pending}
        self._flown_t = None
        self._setup_retask(plan, msgs)
        self.phase = "sending"
        n = sum(len(h["waypoints"]) for m in msgs.values() for h in m)
        self.message = (f"plan {self.plan_id} ({req.strategy}): {len(msgs)} fixed-wings, "
                        f"{n} waypoints, est. {plan.metrics.est_time_s:.0f} s")
        log.info(self.message)

    def _new_search(self, t: float) -> None:
        """A new search counts only the detections from its start, at station time ``t``:
        those of frames taken from then on, by each vehicle's clock as its States tell it
        (copies of earlier frames still arrive: resent, or late). A vehicle never heard
        has every frame counted."""
        from groundstation.confirm import TargetConfirmer

        self._searching = True
        # (a vehicle's clock minus the station's, as its latest State showed on arrival)
        self._search_from = {i: t + m.t - t_arr for i, (m, t_arr) in self._heard.items()}
        self.confirmer = TargetConfirmer(self.scenario.vessels.target_type)
        self.confirmation = None
        self._confirm_sent = 0
        self.plan = None
        self._routes, self._route_visits = {}, None
        self._flight, self._flown_t = {}, None

    def _send_scan_legs(self, t: float) -> None:
        """The informed fixed-wings' scan legs, as the in-process missions fly them
        (:func:`groundstation.planner.scan_leg_paths`), from the runway for the time left until
        the radar map: each a ``transit`` plan (its State then says TRANSIT; it asks for no
        relays), and the routes will start where the legs end."""
        from groundstation.planner import scan_leg_paths, scan_leg_points, start_poses

        s = self.scenario
        names = s.fleet.fixed_wings[:s.fleet.informed_fixed_wings]
        t_leg = s.radar.duration_s - t
        self._legs = legs = scan_leg_paths(s, start_poses(s, len(names)), t_leg)
        self.plan_id += 1
        z, v = s.fixed_wing.altitude_m, s.fixed_wing.speed_mps
        self.pending = {}
        for name, leg in zip(names, legs, strict=True):
            wps = [(float(x), float(y), float(z)) for x, y in scan_leg_points(leg, t_leg, v)]
            fid = self.ids[name]
            self.pending[fid] = _Pending(plan_halves(fid, self.plan_id, v, wps, [],
                                                     transit=True))
        self.message += f"; {len(legs)} fixed-wings fly their scan legs (plan {self.plan_id})"
        log.info(self.message)

    def _order_relays(self, orders: list[RelayOrder]) -> None:
        self._repeats.extend([{"target": o.target, "config": o.config, "x": o.x, "y": o.y,
                               "z": o.z}, 0, -math.inf] for o in orders)

    # -- re-tasking (informed) ----------------------------------------------------------------
    def _setup_retask(self, plan, msgs: dict[int, list[dict]]) -> None:
        from groundstation.retask import RouteVisits

        self._routes, self._route_visits = {}, None
        self.visits_skipped = 0
        if plan.strategy != "informed" or not self.retask:
            return
        for k, vp in enumerate(plan.vehicles):
            fid = self.ids[vp.id]
            h0, h1 = msgs[fid]
            pts = [w[:2] for w in h0["waypoints"] + h1["waypoints"]]
            if len(pts) >= 2:
                self._routes[fid] = _Route(k, np.array(pts, float), len(h0["waypoints"]),
                                           h0.get("relay_after", 0))
        self._route_visits = RouteVisits(plan.informed["visits"], float(plan.informed["t_map"]))
        # Vessels identified while the radar scanned (the scan legs, or the loiter):
        # taken out as soon as a vehicle is heard flying its route.
        t_scan = float(plan.informed["t_map"]) - self.scenario.radar.duration_s
        self._early = [i for i in self._others.identified if i.t >= t_scan]

    def _retask(self, ident) -> bool:
        """Take the visit of the candidate ``ident`` explains out of its vehicle's route and
        send that vehicle the rest as a new plan. False: that vehicle has not been heard
        flying its route yet (nothing done)."""
        from groundstation.retask import new_index

        rv = self._route_visits
        if rv is None:
            return True
        kj = rv.match(ident)
        if kj is None:
            return True
        k, j = kj
        fid = self.ids[self.plan.vehicles[k].id]
        route = self._routes.get(fid)
        if route is None:
            return True
        speed = float(np.hypot(*route.vel)) if route.vel is not None else 0.0
        if route.pos is None or speed < 1.0:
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
        self._routes[fid] = _Route(k, wps, h0, ra, 1, route.pos, route.vel)
        self.plan_id += 1
        alt, speed = s.fixed_wing.altitude_m, s.fixed_wing.speed_mps
        pts = [(float(x), float(y), alt) for x, y in wps]
        halves = plan_halves(fid, self.plan_id, speed, pts[:h0], pts[h0:],
                             relay_after=min(ra, h0))
        self.pending[fid] = _Pending(halves)  # sent until acknowledged, as the first was
        self.visits_skipped += 1
        self.message = (f"re-tasking {self.names[fid]}: visit {j} taken out (a "
                        f"{'ABCDEFG'[ident.vessel]} at ({ident.x:.0f}, {ident.y:.0f})), "
                        f"plan {self.plan_id}")
        log.info(self.message)
        return True

    # -- periodic ---------------------------------------------------------------------------
    def set_time(self, t: float) -> None:
        """The station's time for what the next poll of the mesh delivers."""
        self._t = t

    def tick(self, t: float) -> None:
        """Resend what is not acknowledged yet; called often, with the station's time."""
        self._t = t
        if self._deferred is not None and t + 1e-6 >= self.scenario.radar.duration_s:
            if self.confirmation is None:
                self.start_search(self._deferred, t)
            else:  # confirmed from the scan legs: no routes to fly
                self._deferred, self._legs = None, None
                self.pending = {f: p for f, p in self.pending.items() if not p.transit}
        for p in self.pending.values():
            if p.acked or t - p.sent_t < self.resend_s:
                continue
            for fields in p.msgs:
                self.node.send(self.node.make(wire.Plan, t=t, **fields))
            p.sent_t = t
        for r in self._repeats:
            if t - r[2] >= self.order_every_s:
                self.node.send(self.node.make(wire.RelayReposition, t=t, **r[0]))
                r[1], r[2] = r[1] + 1, t
        self._repeats = [r for r in self._repeats if r[1] < self.order_repeats]
        for target, seqs in self.inbox.acks(t):
            self.node.send(self.node.make(wire.DetectionAck, t=t, target=target, seqs=seqs))
        if (self._flown_t is not None and self.confirmation is None
                and self.phase == "searching" and t - self._flown_t >= self.flown_grace_s):
            self.phase = "flown"
            self.message = (f"plan {self.plan_id} flown: every fixed-wing has finished its "
                            f"route, and no target is confirmed ({len(self.confirmer.detections)}"
                            " detections); they loiter at their routes' ends")
            log.info(self.message)
        c = self.confirmation
        if c is not None and self._confirm_sent < 3 and t - self._confirm_last >= 2.0:
            self.node.send(self.node.make(wire.Command, t=t, target=wire.BROADCAST,
                                          code=int(wire.CommandCode.TARGET_CONFIRMED),
                                          params=[c.x, c.y]))
            self._confirm_sent += 1
            self._confirm_last = t

    def status(self, t: float) -> op.StationStatus:
        c = self.confirmation
        tgt = self.confirmer.target
        return op.StationStatus(
            op.OPERATOR_VERSION, max(t, 0.0), sorted(self.views.values(), key=lambda v: v.node_id),
            self.request_id, self.strategy, self.phase, self.message,
            sorted(self.names[f] for f, p in self.pending.items() if p.acked),
            len(self.confirmer.detections),
            sum(1 for d in self.confirmer.detections if d.vessel == tgt),
            c is not None, c.x if c else 0.0, c.y if c else 0.0, c.t if c else 0.0,
            (self.supervisor.issued_at
             if self.supervisor is not None and self.supervisor.issued_at is not None
             else -1.0),
            self.radar_scans, sorted(self.names[f] for f in self.pending),
            c.seen_t if c else 0.0)

