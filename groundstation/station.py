"""The ground station on the mesh (node 0): supervision, planning, plans out, target in.

:class:`GroundStation` is the logic of the ``albatross groundstation`` process, free of
I/O and clocks (time comes in as arguments; the bus is behind a
:class:`companion.mesh.MeshNode`). It keeps the search the operator asked for (its
:class:`~groundstation.local_wire.Phase`, the plan and its id), plans, and hands each
mesh message to the object whose job it is:

=====================  ===============================================================
``vehicles``           every vehicle's latest ``State`` (its heartbeat over the mesh), as
                       the operator sees it (:class:`groundstation.fleet_view.VehicleViews`)
``radar``              the base radar's latest ``radar.duration_s`` of revolutions (the
                       radar keeps turning; :class:`groundstation.radarmap.RadarBuffer`)
``delivery``           each fixed-wing's two halves as ``wire.Plan`` messages, again every
                       ``resend_s`` until the vehicle acknowledges that plan (``Command
                       PLAN_RECEIVED``; :class:`groundstation.plan_delivery.PlanDelivery`)
``relay_orders``       the relay repositioning, each order repeated ``order_repeats`` times
                       (:class:`groundstation.relay_supervisor.RelayOrders`)
``retasker``           informed, with ``retask``: visits of candidates the cameras have
                       told apart taken out of the routes (:class:`groundstation.retask.
                       Retasker`)
``watch``              the target within the current search and the ``TARGET_CONFIRMED``
                       broadcasts (:class:`groundstation.confirm.TargetWatch`)
``inbox``              every ``Detection`` copy acknowledged, once a second (the vehicles
                       resend what is not; a resent copy is used once;
                       :class:`companion.delivery.DetectionInbox`)
``flights``            who has flown the current plan: the ``flown`` phase
                       (:class:`groundstation.fleet_view.FlightTracker`)
``loss``               each vehicle's last word and which are lost: silent for
                       ``lost_s`` (:class:`groundstation.vehicle_loss.LossWatch`); a
                       fixed-wing lost or back re-plans the search (:meth:`GroundStation.
                       replan`), a relay lost re-places the others where the mesh no longer
                       covers the half
``progress``           where each fixed-wing is along its route, for the re-plans
                       (:class:`groundstation.replan.RouteProgress`)
``control``            with ``engage``: a ``Command ENGAGE`` to each fixed-wing given a plan
                       when a search starts, the operator's orders to one vehicle
                       (:meth:`GroundStation.vehicle_command`: engage again, arm, takeoff,
                       return, land), and the vehicles' ``Command RELEASED`` recorded and
                       logged; never an engage of its own accord
                       (:class:`groundstation.control.VehicleControl`)
=====================  ===============================================================

On an operator's :class:`~groundstation.local_wire.SearchRequest` the station plans
(:func:`groundstation.planner.make_plan` for the patterns,
:func:`groundstation.planner.plan_from_scans` for ``informed``: from the latest map, the
routes starting where the fixed-wings are, their latest ``State``). An informed search
asked for before the radar's first map waits for it (``planning``) while the fixed-wings
fly their scan legs, and counts what they see. Before the operator's first request nothing
is confirmed: a fleet loitering is not searching.
"""

from __future__ import annotations

import logging
from collections import deque

import msgspec
import numpy as np

from albatross.nodes import node_ids
from albatross.scenario import Scenario
from companion import wire
from companion.delivery import DetectionInbox
from companion.mesh import MeshNode
from groundstation import local_wire as op
from groundstation import planner
from groundstation import rounds as rounds_mod
from groundstation.confirm import Confirmation, TargetConfirmer, TargetWatch
from groundstation.control import ORDER_OF_COMMAND, VehicleControl
from groundstation.fleet_view import FlightState, FlightTracker, VehicleViews
from groundstation.local_wire import Phase
from groundstation.patterns import Pose
from groundstation.plan_delivery import (
    PLAN_MAX_WAYPOINTS,
    PendingPlan,
    PlanDelivery,
    asks_for_relays,
    flies,
    plan_halves,
    plan_messages,
)
from groundstation.planner import Visit
from groundstation.radarmap import RadarBuffer, RadarReturns
from groundstation.relay_supervisor import RelayOrders, RelaySupervisor
from groundstation.relays import RelayConfiguration, cover_for_lost, reposition_command
from groundstation.replan import RouteProgress, left_of
from groundstation.retask import FlownRoute, Identified, Retasker, cleared_visit
from groundstation.vehicle_loss import LossWatch

# plan_messages, flies, asks_for_relays and plan_halves live in groundstation.plan_delivery;
# the station's module names them too, for the harnesses that read its plans.
__all__ = ["GroundStation", "PLAN_MAX_WAYPOINTS", "plan_messages", "plan_halves", "flies",
           "asks_for_relays"]

log = logging.getLogger(__name__)

#: Detections the station keeps a record of (an hour of three cameras at 2 Hz is 21 600).
RECEIVED_MEMORY = 100_000
#: With ``heartbeat`` (the station process; the in-process searches), a ``State`` of role
#: BASE this often [s]: the heartbeat by which its vehicles' companions know it is alive
#: (companion/gcs_watch.py). The in-process coverage missions send none: more messages on
#: their seeded radio would move the paper's figures, and they have no station to lose.
HEARTBEAT_S = 1.0
#: What a relay's transit may take beyond its distance at the scenario's speed [s] (its climb
#: to speed and its settling at the place), for the loss watch's excuse.
TRANSIT_SLACK_S = 10.0
#: An informed round after the first (re-tasking on) leaves out the candidates of vessels
#: the cameras identified as other types this recently [s]: older, the candidate's fitted
#: velocity, carried back to the sighting, no longer places it within the 60 m a match
#: needs, and a match to the wrong vessel could take the target's visit out.
IDENTIFIED_FOR_S = 120.0
#: A State stamped this far past the station's clock is refused [s] (clocks of one fleet
#: agree to well under a second; a forged far-future one froze the station's view).
MAX_AHEAD_S = 30.0
#: anytime: the fewest revolutions planned from (a candidate needs returns from 4,
#: groundstation.candidates), and the revolutions between two plans while the map firms up
ANYTIME_REVOLUTIONS = 4
#: anytime: a later map whose candidates are each within this of the plan's (and as many)
#: changes nothing [m] (a vessel at 3 m/s drifts 30 m in ANYTIME_REVOLUTIONS revolutions)
ANYTIME_SAME_M = 60.0


class GroundStation:
    """The ground station's logic on mesh node ``node`` (see the module docstring).

    Parameters
    ----------
    scenario : the mission's scenario.
    node : the station's mesh node (0): its handlers are registered here.
    seed : seeds the informed plan's mTSP restarts (with 17).
    resend_s : a plan not acknowledged is sent again this often.
    order_repeats, order_every_s : each relay order is sent this many times, this far apart.
    retask : informed: take out of the routes the visits of candidates the cameras have
        identified as other vessels (:mod:`groundstation.retask`).
    flown_grace_s : without ``rounds``: once every fixed-wing has flown its plan with no
        target confirmed, how long to wait for late detections (resent copies) before the
        phase says ``flown``.
    rounds : a search goes on until the target is confirmed or ``mission.limit_s`` after
        its request: once every fixed-wing has flown its plan, the station plans and sends
        the next round itself (:mod:`groundstation.rounds`); at the limit the phase says
        ``flown``. Off: one round, then ``flown`` after ``flown_grace_s`` (a coverage
        mission flown to its end).
    sweep : a pattern's next round (:data:`groundstation.rounds.SWEEPS`).
    objective : informed: the routes' objective, ``makespan`` (the paper's MinMax: all
        visits flown soonest) or ``expected`` (the least expected time to the target, the
        candidates ranked by the radar; :func:`groundstation.planner.informed_routes`).
    anytime : informed: plan from the first revolutions whose map holds a candidate
        (:data:`ANYTIME_REVOLUTIONS` at least) instead of waiting for ``radar.duration_s``
        of them, and plan again each :data:`ANYTIME_REVOLUTIONS` revolutions after, up to
        the full map, when its candidates have changed, the fixed-wings flying meanwhile.
    shared_clock : the station's time and the vehicles' frame times are one clock (SITL:
        the world's): a confirmation is then not earlier than the detection that makes it.
    spiral_rings : informed: turns of the square spiral flown around each radar candidate
        (0: one pass straight over it; :func:`groundstation.planner.plan_from_scans`).
    engage : send each fixed-wing given a search's plan a ``Command ENGAGE`` (the station
        process does: a real vehicle's companion takes control only when told). Off, the
        station sends none (the in-process missions engage their vehicles at t = 0). A
        vehicle back after a loss is sent its plan, never an ENGAGE: its pilot or the
        operator decides whether it flies it (``albatross vehicle NAME engage``).
    lost_s : the silence after which a vehicle is lost (None: the scenario's
        ``mission.vehicle_lost_s``).
    heartbeat : send the heartbeat every :data:`HEARTBEAT_S` (None: with ``engage``).
    """

    def __init__(self, scenario: Scenario, node: MeshNode, seed: int = 0,
                 resend_s: float = 3.0, order_repeats: int = 3, order_every_s: float = 5.0,
                 retask: bool = False, flown_grace_s: float = 60.0,
                 shared_clock: bool = True, spiral_rings: int = 0,
                 engage: bool = False, lost_s: float | None = None, rounds: bool = True,
                 sweep: str = "reverse", objective: str = "makespan",
                 anytime: bool = False, heartbeat: bool | None = None) -> None:
        s = scenario
        if objective not in planner.OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; one of {planner.OBJECTIVES}")
        self.objective, self.anytime = objective, anytime
        #: anytime: the revolutions the plan out was made from (0: none yet)
        self._anytime_revs = 0
        self._anytime_tried = 0  #: anytime: the revolutions of the last try
        rounds_mod.sweep_shift(sweep, 1)  # (ValueError naming the sweeps)
        self.rounds, self.sweep = rounds, sweep
        self.round = 0  #: the current search's round (1: its first plan; 0: none yet)
        self.round_starts: list[float] = []  #: station time each round's plan was sent
        self._search_t0 = 0.0  #: station time of the current search's request
        self._round_retry_t = -np.inf  #: a round that could not be planned, tried again then
        #: rounds: an informed search whose map held nothing to visit plans again then
        self._map_retry_t = -np.inf
        self._no_plan_why = ""  #: why the last try of that found nothing to plan
        self.scenario, self.node, self.seed = scenario, node, seed
        self.flown_grace_s, self.shared_clock = flown_grace_s, shared_clock
        if spiral_rings < 0:
            raise ValueError(f"spiral_rings {spiral_rings} must be 0 or more")
        self.spiral_rings = spiral_rings
        self.ids = node_ids(s)
        self.names = {v: k for k, v in self.ids.items()}
        self.phase = Phase.IDLE
        self.message = ""
        self.request_id = ""
        self.strategy = ""
        self.plan: planner.Plan | None = None
        self.plan_id = 0  #: the id of the last plan sent (scan legs and re-tasked routes too)
        #: every detection received (a resent copy once): (station time, message), the
        #: latest RECEIVED_MEMORY (the station process runs for as long as the fleet does)
        self.received: deque[tuple[float, wire.Detection]] = deque(maxlen=RECEIVED_MEMORY)
        self.vehicles = VehicleViews(self.names)
        self.radar = RadarBuffer(s.radar.duration_s, s.radar.scan_period_s)
        self.delivery = PlanDelivery(resend_s)
        _, reposition, _ = planner.relay_setup(s)
        self.relay_orders = RelayOrders(reposition, self.ids, order_repeats, order_every_s)
        self.retasker = Retasker(s, self.ids, retask, self._send_reroute)
        #: the visits re-tasking took out of the current plan's routes: (station time,
        #: fixed-wing, the visit), for the mission report's map
        self.skipped: list[tuple[float, str, Visit]] = []
        self.watch = TargetWatch(s.vessels.target_type, shared_clock)
        self.inbox = DetectionInbox()
        self.flights = FlightTracker(self.names)
        self.engage = engage
        self.heartbeat = engage if heartbeat is None else heartbeat
        self._next_heartbeat = 0.0
        self.control = VehicleControl(self.names)
        self.loss = LossWatch(self.names, s.mission.vehicle_lost_s if lost_s is None
                              else lost_s)
        self.progress = RouteProgress()
        #: the fixed-wings the current search's plan was made for (a re-plan shares its
        #: work among those not lost)
        self._search_fws: list[str] = []
        #: a pattern's lanes each lost fixed-wing had left (given back when it is heard)
        self._lost_share: dict[int, list[np.ndarray]] = {}
        #: the route each of them flew when lost, and its plan id
        self._lost_routes: dict[int, tuple[int, FlownRoute]] = {}
        self._adopted: set[int] = set()  #: lost fixed-wings whose lanes others fly now
        self.replans = 0  #: plans re-made for a vehicle lost or back
        #: per fixed-wing, the plan id it was sent again after it lost its plan
        self._resent: dict[int, int] = {}
        #: each fixed-wing's mode in its State before the latest
        self._prev_mode: dict[int, int] = {}
        #: relays lost whose positions the others have taken over (the current half's)
        self._relays_gone: set[int] = set()
        #: the fixed-wings told to engage for the current search request
        self._engaged: set[int] = set()
        self._t = 0.0
        self._clocked = False  #: whether _t is the station's clock yet (set_time, tick)
        #: an informed request waiting for the radar map (tick() plans it then)
        self._deferred: op.SearchRequest | None = None
        #: informed: the scan legs flown while the radar scans (None: none out)
        self._legs: list[np.ndarray] | None = None
        node.on(wire.State, self._on_state)
        node.on(wire.Detection, self._on_detection)
        node.on(wire.Command, self._on_command)

    # -- what the parts know ----------------------------------------------------------------
    @property
    def views(self) -> dict[int, op.VehicleView]:
        return self.vehicles.views

    @property
    def scans(self) -> list[RadarReturns]:
        """The radar revolutions kept for the next map."""
        return self.radar.scans

    @scans.setter
    def scans(self, scans: list[RadarReturns]) -> None:
        self.radar.scans = list(scans)

    @property
    def radar_scans(self) -> int:
        """Revolutions received."""
        return self.radar.received

    @property
    def radar_window(self) -> int:
        """Revolutions in one radar map."""
        return self.radar.window

    @property
    def pending(self) -> dict[int, PendingPlan]:
        """Each fixed-wing's current plan, by node id."""
        return self.delivery.pending

    @property
    def supervisor(self) -> RelaySupervisor | None:
        """The relay repositioning of the current plan (None before the first plan)."""
        return self.relay_orders.supervisor

    @property
    def confirmer(self) -> TargetConfirmer:
        """The current search's confirmer (its detections, the target's type)."""
        return self.watch.confirmer

    @property
    def confirmation(self) -> Confirmation | None:
        return self.watch.confirmation

    @property
    def visits_skipped(self) -> int:
        """Visits taken out of the current plan's routes (re-tasking)."""
        return self.retasker.skipped

    # -- mesh in ----------------------------------------------------------------------------
    def _forged(self, msg: wire.State | wire.Detection) -> bool:
        """A State or Detection the station refuses on its own (its node has already
        dropped those of ids outside the fleet, where it knows the roster): a State dated
        more than ``MAX_AHEAD_S`` past the station's clock (it would hide every later true
        one: an older State is ignored). Counted and logged (rate-limited) with the mesh
        node's drops."""
        # Only where the vehicles' stamps are the station's clock (SITL); on hardware each
        # companion's clock starts at its own epoch (vehicles.clocks_at holds the offsets).
        if (type(msg) is wire.State and self.shared_clock and self._clocked
                and msg.t > self._t + MAX_AHEAD_S):
            who = self.names.get(msg.sender, msg.sender)
            self.node.drops.drop("State dated ahead", f"{who} at t={msg.t:.1f} s, the "
                                 f"station's {self._t:.1f} s")
            return True
        return False

    def _on_state(self, msg: wire.State) -> None:
        if self._forged(msg):
            return
        if not self.vehicles.on_state(msg, self._t):
            return
        # (its progress first: a vehicle back is judged by where it says it is)
        self.progress.on_state(msg)
        self._heard(msg.sender, msg)
        prev = self._prev_mode.get(msg.sender)
        self._prev_mode[msg.sender] = msg.mode
        if self._plan_dropped(msg, prev):
            return  # (not done with it: sent the rest of its route again)
        p = self.delivery.pending.get(msg.sender)
        self.flights.on_state(msg, p is not None and p.acked, self._t,
                              at_end=self._at_route_end(msg),
                              flown=self.progress.flown(msg.sender))
        self._lift_retask_route(msg.sender)
        self.retasker.on_state(msg, confirmed=self.confirmation is not None)

    def _at_route_end(self, msg: wire.State) -> bool:
        """Whether ``msg``'s position is within 3 R of its sender's route's end (True with no
        route known): a LOITER elsewhere is a pilot's hold or a lost plan, not a plan flown,
        and starts no next round."""
        route = self.progress.routes.get(msg.sender)
        if route is None or not len(route.waypoints):
            return True
        x, y = route.waypoints[-1][:2]
        far = 3.0 * self.scenario.fixed_wing.min_turn_radius
        return float(np.hypot(msg.x - x, msg.y - y)) <= far

    def _plan_dropped(self, msg: wire.State, prev: int | None) -> bool:
        """A fixed-wing seen flying its plan says it loiters far from its route's end, right
        after flying it (``prev``, its State before, said SEARCH or TRANSIT): its companion has
        lost the plan it acknowledged (restarted before the station found it silent for
        ``lost_s``). It is sent the rest of its route under a new id, once per plan (True);
        otherwise False. A vehicle a pilot took back says RELEASED first, and then LOITER
        while an operator's ENGAGE waits for the autopilot: that plan is not lost. Nor is
        the plan of one whose State says it flew it to its end (it loiters over the base,
        the station lost on the way). One whose State names the plan short of its end left
        it (``failsafe.gcs_loss_action`` ``return``): it is sent the rest from where it
        says it left off."""
        fid = msg.sender
        p = self.delivery.pending.get(fid)
        route = self.progress.routes.get(fid)
        if (msg.mode != wire.Mode.LOITER or prev not in (wire.Mode.SEARCH, wire.Mode.TRANSIT)
                or p is None or not p.acked or p.transit or route is None
                or (msg.plan_id == p.plan_id and self.progress.flown(fid))
                or self.flights.states.get(fid) is not FlightState.FLYING
                or self._resent.get(fid) == p.plan_id or not self._replannable()
                or self.plan is None):
            return False
        if self._at_route_end(msg):
            return False  # at its route's end: done with it
        left = self.progress.left(fid)
        if sum(len(h) for h in left) < 2:
            return False
        name = self.names[fid]
        why = (f"it left its plan {p.plan_id} at waypoint {msg.wp}" if msg.plan_id == p.plan_id
               else f"its plan {p.plan_id} is lost (a restarted companion)")
        log.warning("%s loiters %.0f m from its route's end: %s; the rest is sent again", name,
                    np.hypot(msg.x - route.waypoints[-1][0], msg.y - route.waypoints[-1][1]),
                    why)
        new = planner.replan_pattern(self.scenario, self.plan.strategy, [name],
                                     self._poses([name]), [left], [[], []])
        self._send_replan(new, self._t, f"{name} lost its plan", only=fid)
        if fid in self.delivery.pending:
            self._resent[fid] = self.delivery.pending[fid].plan_id
            self.flights.states[fid] = FlightState.SENT
        return True

    def _heard(self, fid: int, state: wire.State | None = None) -> None:
        """``fid`` has said something (``state``: its State): a lost vehicle is back."""
        if self.loss.heard(fid, self._t):
            self._on_back(fid, self._t, state)

    def _on_detection(self, msg: wire.Detection) -> None:
        if self._forged(msg):
            return
        self._heard(msg.sender)
        if not self.inbox.receive(msg):
            return  # a resent copy of one received before (acknowledged again)
        self.received.append((self._t, msg))
        self.retasker.on_detection(msg, confirmed=self.confirmation is not None)
        c = self.watch.add(msg, self._t)
        if c is not None:
            self.phase = Phase.CONFIRMED
            self.message = f"target confirmed at ({c.x:.0f}, {c.y:.0f}) after {c.hits} hits"
            log.info(self.message)

    def _on_command(self, msg: wire.Command) -> None:
        self._heard(msg.sender)
        if msg.code == wire.CommandCode.RELEASED:
            if msg.target == 0:
                self.control.on_released(msg, self._t)
            return
        if msg.code != wire.CommandCode.PLAN_RECEIVED:
            self.relay_orders.on_command(msg, self._t)
            return
        p = self.delivery.on_ack(msg)
        if p is None:
            return
        log.info("%s flies plan %d%s", self.names.get(msg.sender, str(msg.sender)),
                 p.plan_id, " (its scan leg)" if p.transit else "")
        if not p.transit and self.phase == Phase.SENDING and self.delivery.all_acked():
            self.phase = Phase.SEARCHING

    def on_radar(self, scan: op.RadarScanMsg) -> None:
        """Take one revolution of the base radar (its local link)."""
        self.radar.add(RadarReturns.from_message(scan))

    # -- operator in ------------------------------------------------------------------------
    def start_search(self, req: op.SearchRequest, t: float) -> None:
        """Plan ``req.strategy`` now and start sending it."""
        # the informed request deferred until the radar map, back from tick()
        resumed = self._deferred is not None and req.request_id == self.request_id
        if req.request_id == self.request_id and not (
                resumed and t + 1e-6 >= self.scenario.radar.duration_s):
            return  # a repeat of the request being served (or waiting for the radar)
        self._defer(None)
        if req.request_id != self.request_id:
            self._engaged = set()  # a new search: its fixed-wings are told to engage
            self._search_t0, self.round, self._round_retry_t = t, 0, -np.inf
            self._map_retry_t = -np.inf
            self.round_starts = []
            self._anytime_revs = self._anytime_tried = 0
        self.request_id, self.strategy = req.request_id, req.strategy
        try:
            plan = self._make_plan(req, t, resumed)
        except ValueError as exc:
            if resumed and self.rounds:
                self._wait_for_candidates(req, t, exc)
                return
            self._legs = None
            self._fail(f"no plan: {exc}")
            return
        if plan is not None:
            self._map_retry_t = -np.inf
            self._send_plan(plan, t, resumed)

    def _wait_for_candidates(self, req: op.SearchRequest, t: float, exc: ValueError) -> None:
        """With ``rounds``: an informed search whose radar map holds nothing to visit (or
        that has no map) is not given up but planned again from the newest map one
        ``radar.duration_s`` later, from where the fixed-wings are (they loiter where their
        scan legs end meanwhile), until ``mission.limit_s`` after its request."""
        s = self.scenario
        self._legs = None  # (the next try starts from the fixed-wings' poses)
        self._no_plan_why = str(exc)
        if self._waited_out(t):
            return
        self._defer(req)
        self.radar.keep_all = False  # (the next try plans from the newest map)
        self._map_retry_t = t + s.radar.duration_s
        self.phase = Phase.PLANNING
        self.message = (f"no plan yet ({exc}); trying again with the radar map at "
                        f"t={self._map_retry_t:.0f} s")
        log.warning(self.message)

    def _waited_out(self, t: float) -> bool:
        """Whether the search waiting for a map with a candidate has reached
        ``mission.limit_s`` (then it ends: the phase says ``flown``)."""
        limit = self.scenario.mission.limit_s
        if t - self._search_t0 < limit:
            return False
        self._defer(None)
        self._map_retry_t = -np.inf
        self.phase = Phase.FLOWN
        self.message = (f"mission limit reached: {limit:.0f} s with no informed plan "
                        f"({self._no_plan_why})")
        log.info(self.message)
        return True

    def _engage_search(self, t: float) -> None:
        """With ``engage``: tell the fixed-wings given this search's plans (or its scan
        legs) to take control, each once per search request (a route that follows the scan
        legs, or a re-tasked one, does not engage a vehicle its pilot has taken back)."""
        if not self.engage:
            return
        new = sorted(set(self.delivery.pending) - self._engaged)
        if new:
            self._engaged |= set(new)
            self.control.order(new, wire.CommandCode.ENGAGE, t)

    def vehicle_command(self, req: op.VehicleCommand, t: float) -> op.CommandAnswer:
        """An operator's order to one vehicle (engage, arm, takeoff, return, land), sent to
        it over the mesh from ``t`` on; the answer (a repeat of the request: the first
        answer, not sent again)."""
        old = self.control.answered(req.request_id)
        if old is not None:
            return old
        fid = self.ids.get(req.vehicle)
        code = ORDER_OF_COMMAND.get(req.command)
        if fid is None or fid == 0:
            return self.control.answer(req.request_id, False, f"no vehicle {req.vehicle!r} "
                                       f"in the scenario")
        if code is None:
            return self.control.answer(req.request_id, False, f"unknown command "
                                       f"{req.command!r}; one of {op.VEHICLE_COMMANDS}")
        oid = self.control.order([fid], code, t)
        return self.control.answer(req.request_id, True, f"{req.command} sent to "
                                   f"{req.vehicle} at t={t:.1f} s (order {oid})")

    def _make_plan(self, req: op.SearchRequest, t: float, resumed: bool
                   ) -> planner.Plan | None:
        """The plan of ``req`` (None: an informed one waits for the radar map, and its scan
        legs are sent); ValueError if none can be made."""
        s = self.scenario
        if req.strategy not in planner.STRATEGIES:
            raise ValueError(f"unknown strategy {req.strategy!r}; one of {planner.STRATEGIES}")
        if req.strategy != "informed":
            return planner.make_plan(s, req.strategy)
        if t + 1e-6 < s.radar.duration_s:
            self._wait_for_map(req, t)
            return None
        # The latest map's worth of revolutions, up to the end of the last one. A search
        # resumed after the radar's first map flies on from its scan legs; one asked for
        # later, or tried again on a later map (:meth:`_wait_for_candidates`), from where
        # the fixed-wings are.
        first = resumed and not np.isfinite(self._map_retry_t)
        scans, t_map = self.radar.first_map() if first else self.radar.latest_map()
        rng = np.random.default_rng([self.seed, 17])
        return planner.plan_from_scans(s, scans, t_map, rng, self.spiral_rings,
                                       objective=self.objective,
                                       flown=self._legs if first else None,
                                       starts=None if first else self._poses_now(),
                                       defer_below=self._first_round_defer())

    def _first_round_defer(self) -> float:
        """The probability below which a first round's informed plan leaves the near half's
        clusters to the next round (:data:`groundstation.planner.FIRST_ROUND_DEFER_P`):
        under the ``expected`` objective with rounds on; 0 (none left) otherwise."""
        return (planner.FIRST_ROUND_DEFER_P
                if self.rounds and self.objective == "expected" and self.round <= 1 else 0.0)

    def _wait_for_map(self, req: op.SearchRequest, t: float) -> None:
        """Plan ``req`` once the radar has scanned long enough (tick does it); the
        fixed-wings fly their scan legs meanwhile."""
        s = self.scenario
        self._defer(req)
        self.phase = Phase.PLANNING
        self.message = (f"waiting for the radar map ({t:.0f} of "
                        f"{s.radar.duration_s:.0f} s scanned)")
        self._new_search(t)  # the old plan's routes are not re-tasked any more
        if s.fleet.scan_legs and s.radar.duration_s - t >= 1.0:
            self._send_scan_legs(t)

    def _send_plan(self, plan: planner.Plan, t: float, resumed: bool,
                   new_round: bool = True) -> None:
        """Start sending ``plan``, made at ``t`` (``resumed``: the deferred informed one,
        whose search began at its request, or a next round of the search; not
        ``new_round``: an anytime plan made again from a firmer map, the same round)."""
        s = self.scenario
        msgs = plan_messages(plan, self.ids, self.plan_id + 1, s.fixed_wing.altitude_m,
                             s.fixed_wing.speed_mps)
        too_long = [self.names[f] for f, m in msgs.items()
                    if any(len(h["waypoints"]) > PLAN_MAX_WAYPOINTS for h in m)]
        if too_long:
            self._fail(f"no plan: a half of {', '.join(too_long)} has more than "
                       f"{PLAN_MAX_WAYPOINTS} waypoints, more than one wire.Plan holds")
            return
        if not resumed:
            self._new_search(t)
        self.plan = plan
        self.plan_id += 1  # (the id msgs carry)
        self._legs = None
        # The relays move once every fixed-wing that flies a first half has asked: the
        # informed plan flies two of the three (the third loiters and never asks).
        self.relay_orders.new_plan([fid for fid, m in msgs.items() if asks_for_relays(m)], t)
        # A vehicle given fewer than two waypoints would not fly them (nor acknowledge
        # them, nor say SEARCH): it is not sent a plan, nor waited for.
        self.delivery.replace({fid: m for fid, m in msgs.items() if flies(m)})
        self._engage_search(t)
        self.flights.start(self.delivery.pending)
        self.retasker.new_plan(plan, msgs)
        self.progress.new_plan(plan, self.ids, msgs)
        self._search_fws = [vp.id for vp in plan.vehicles]
        self._lost_share, self._lost_routes, self._adopted = {}, {}, set()
        self.skipped = []
        self.phase = Phase.SENDING
        if new_round:
            self.round += 1
            self.round_starts.append(t)
        n = sum(len(h["waypoints"]) for m in msgs.values() for h in m)
        self.message = (f"plan {self.plan_id} ({plan.strategy}"
                        f"{f', round {self.round}' if self.round > 1 else ''}): "
                        f"{len(msgs)} fixed-wings, {n} waypoints, "
                        f"est. {plan.metrics.est_time_s:.0f} s")
        log.info(self.message)
        gone = [self.names[self.ids[n]] for n in self._search_fws
                if self.loss.is_lost(self.ids[n])]
        if gone:  # planned for a fixed-wing lost meanwhile (on its scan leg)
            if plan.strategy != "informed":
                for n in gone:
                    self._keep_share(self.ids[n])
            self.replan(t, f"{', '.join(gone)} lost")

    def _fail(self, message: str) -> None:
        self.phase, self.message = Phase.FAILED, message
        log.warning(self.message)

    def _defer(self, req: op.SearchRequest | None) -> None:
        """Keep ``req`` for the radar map (None: none waits); while one waits, the radar's
        revolutions are all kept, so that later ones cannot shift its map."""
        self._deferred = req
        self.radar.keep_all = req is not None

    def _new_search(self, t: float) -> None:
        """A new search counts only the detections from its start, at station time ``t``:
        those of frames taken from then on, by each vehicle's clock as its States tell it
        (copies of earlier frames still arrive: resent, or late). A vehicle never heard
        has every frame counted."""
        self.watch.new_search(self.vehicles.clocks_at(t))
        self.plan = None
        self.retasker.clear()
        self.progress.clear()
        self.flights.clear()
        self._search_fws, self._adopted = [], set()
        self._lost_share, self._lost_routes = {}, {}

    def _poses_now(self) -> list[Pose] | None:
        """The informed fixed-wings' poses from their latest States (the runway's for one
        not heard, or flying slower than 1 m/s); None if none is heard."""
        s = self.scenario
        ids = [self.ids[f] for f in s.fleet.fixed_wings[: s.fleet.informed_fixed_wings]]
        return self.vehicles.poses(ids, planner.start_poses(s, len(ids)))

    def _send_scan_legs(self, t: float) -> None:
        """The informed fixed-wings' scan legs (:func:`groundstation.planner.scan_leg_paths`),
        from the runway for the time left until the radar map: each a ``transit`` plan (its
        State then says TRANSIT; it asks for no relays), and the routes will start where
        the legs end."""
        s = self.scenario
        names = s.fleet.fixed_wings[:s.fleet.informed_fixed_wings]
        t_leg = s.radar.duration_s - t
        self._legs = legs = planner.scan_leg_paths(s, planner.start_poses(s, len(names)), t_leg)
        self.plan_id += 1
        z, v = s.fixed_wing.altitude_m, s.fixed_wing.speed_mps
        out = {}
        for name, leg in zip(names, legs, strict=True):
            pts = planner.scan_leg_points(leg, t_leg, v)
            fid = self.ids[name]
            out[fid] = plan_halves(fid, self.plan_id, v,
                                   [(float(x), float(y), float(z)) for x, y in pts], [],
                                   transit=True)
        self.delivery.replace(out)
        self._engage_search(t)
        self.message += f"; {len(legs)} fixed-wings fly their scan legs (plan {self.plan_id})"
        log.info(self.message)

    def _send_reroute(self, fid: int, route: FlownRoute, ident: Identified, j: int) -> None:
        """Send fixed-wing ``fid`` its route re-tasked on ``ident`` (visit ``j`` out) as a new
        plan, until acknowledged as the first was."""
        s = self.scenario
        self.plan_id += 1
        alt, speed = s.fixed_wing.altitude_m, s.fixed_wing.speed_mps
        pts = [(float(x), float(y), alt) for x, y in route.waypoints]
        h0 = route.half0_len
        self.delivery.send(fid, plan_halves(fid, self.plan_id, speed, pts[:h0], pts[h0:],
                                            relay_after=min(route.relay_after, h0)))
        self.progress.rerouted(fid, route, self.plan_id)
        if self.plan is not None and self.plan.informed is not None:
            self.skipped.append((self._t, self.names[fid],
                                 self.plan.informed.visits[route.k][j]))
        self.message = (f"re-tasking {self.names[fid]}: visit {j} taken out (a "
                        f"{'ABCDEFG'[ident.vessel]} at ({ident.x:.0f}, {ident.y:.0f})), "
                        f"plan {self.plan_id}")
        log.info(self.message)

    # -- vehicle loss -----------------------------------------------------------------------
    def _replannable(self) -> bool:
        """A search is being flown that a re-plan can change: planned, not confirmed, not
        failed nor flown to its end."""
        return (self.plan is not None and self.confirmation is None
                and self.phase in (Phase.SENDING, Phase.SEARCHING))

    def _on_lost(self, fid: int, t: float) -> None:
        """``fid`` has been silent for ``lost_s``: no plan for it any more; a fixed-wing's
        share of the search goes to the others, a relay's place to the other relays."""
        name = self.names[fid]
        if name in self.scenario.fleet.relays:
            self._relay_lost(fid, t)
            return
        # The relays' move waits no more for its request: the others would otherwise fly
        # into the far half before the relays, out of the mesh's reach.
        self.relay_orders.stop_waiting_for(fid, t)
        if name in self._search_fws and self._replannable():
            if self.plan is not None and self.plan.strategy != "informed":
                self._keep_share(fid)
            self.replan(t, f"{name} lost")
        elif self.phase == Phase.PLANNING and fid in self.delivery.pending:
            # its scan leg: not resent; the plan made at the radar map shares its work out
            self.delivery.pending.pop(fid)

    def _on_back(self, fid: int, t: float, state: wire.State | None = None) -> None:
        """A lost ``fid`` is heard again (``state``: the State it was heard by, if one): a
        fixed-wing of the search whose route no one took over flies on with it
        (:meth:`_flies_on`); otherwise it gets a plan (informed: the visits left, shared out
        again with it; a pattern: the lanes it had left)."""
        name = self.names[fid]
        if name in self.scenario.fleet.relays:
            self._relay_back(fid)
            return
        if name not in self._search_fws or not self._replannable():
            return
        plan = self.plan
        assert plan is not None
        if self._flies_on(fid, t, state):
            return
        if plan.strategy == "informed":
            self.replan(t, f"{name} back")
            return
        share = self._lost_share.pop(fid, None)
        kept = self._lost_routes.pop(fid, None)
        self._adopted.discard(fid)
        if share is not None and kept is not None and state is not None and (
                state.plan_id == kept[0]):
            # it flew on unheard: what it says it flew of that route is not given back
            route = kept[1]
            route.heading_to = max(route.heading_to, min(state.wp, len(route.waypoints)))
            share = left_of(route)
        if share is None or not sum(len(h) for h in share):
            return
        poses = self._poses([name])
        new = planner.replan_pattern(self.scenario, plan.strategy, [name], poses,
                                     [share], [[], []])
        self._send_replan(new, t, f"{name} back", only=fid)

    def _keep_share(self, fid: int) -> None:
        """A pattern's fixed-wing ``fid`` is lost: the lanes it had left go to the others
        (:meth:`replan`), and its route is kept, to give it back, when it is heard again,
        what it has not flown of it by its State (it may have flown on unheard)."""
        self._lost_share[fid] = self.progress.left(fid)
        route = self.progress.routes.get(fid)
        if route is not None:
            self._lost_routes[fid] = (self.progress.plan_ids[fid], route)

    def _lift_retask_route(self, fid: int) -> None:
        """The re-tasking's copy of ``fid``'s route takes the progress its States reported
        (what it flew unheard: a visit taken out is then not rejoined from before it)."""
        r, pr = self.retasker.routes.get(fid), self.progress.routes.get(fid)
        if (r is not None and pr is not None and len(r.waypoints) == len(pr.waypoints)
                and np.array_equal(r.waypoints, pr.waypoints)):
            r.heading_to = max(r.heading_to, min(pr.heading_to, len(r.waypoints) - 1))

    def _flies_on(self, fid: int, t: float, state: wire.State | None) -> bool:
        """``fid``, back, flies on with its plan (True) if nothing of its route went to
        another while it was lost (none was left to fly it) and it still names that plan
        (a State naming another, or none, is of a companion that lost it: re-planned).
        Re-planned from where the station last heard it, it would fly the same visit, out
        of reach, again. The relays that moved for the far half without its request (it was
        the last one left to ask) come back while it still flies the near half, and the
        move waits for its request again."""
        p = self.delivery.pending.get(fid)
        route = self.progress.routes.get(fid)
        if p is None or route is None:
            return False
        if state is not None and p.acked and state.plan_id != p.plan_id:
            return False
        self._lost_share.pop(fid, None)
        self._lost_routes.pop(fid, None)
        self._adopted.discard(fid)
        trigger = route.relay_after or max(route.half0_len - 1, 1)
        near = route.half0_len > 0 and self.progress.passed(fid) < trigger
        sup = self.supervisor
        if near and sup is not None and sup.issued_at is not None:
            self._relays_back()
            self.relay_orders.new_plan([fid], t)
        elif near:
            self.relay_orders.wait_for(fid)
        self.message = f"{self.names[fid]} back: it flies on with its plan"
        log.info(self.message)
        return True

    def _poses(self, names: list[str]) -> list[Pose]:
        """The fixed-wings' poses from their latest States (the runway's if not heard)."""
        ids = [self.ids[n] for n in names]
        homes = planner.start_poses(self.scenario, len(ids))
        return self.vehicles.poses(ids, homes) or homes

    def replan(self, t: float, why: str) -> None:
        """Share what the current plan has left to fly among the search's fixed-wings that
        are not lost, from where they are (their latest States), and send it.

        Informed: every visit not flown yet (:meth:`groundstation.replan.RouteProgress.
        unvisited`), the ones re-tasking took out left out, by
        :func:`groundstation.planner.replan_informed`. A pattern: each lost fixed-wing's
        lanes left go to the one with the least left in that half
        (:func:`groundstation.planner.replan_pattern`)."""
        plan = self.plan
        if plan is None:
            return
        s = self.scenario
        active = [n for n in self._search_fws if not self.loss.is_lost(self.ids[n])]
        if not active:
            # (the plans out stay as they are: one heard again flies on with its own)
            self.message = (f"re-plan ({why}): no fixed-wing of the search is left to fly it; "
                            "waiting for one to be heard again")
            log.warning(self.message)
            return
        poses = self._poses(active)
        sup = self.supervisor
        moved = sup is not None and sup.issued_at is not None
        try:
            if plan.strategy == "informed":
                assert plan.informed is not None
                rv = self.retasker.visits
                visits = (rv.visits if rv is not None
                          else [list(v) for v in plan.informed.visits])
                left = self.progress.unvisited(visits, rv.removed if rv is not None else set())
                rng = np.random.default_rng([self.seed, 17, self.replans + 1])
                transit = self.relay_orders.command.transit_s
                if moved and any(v.half == 0 for v in left):
                    # near-half visits left (a lost one's) with the relays gone to the far
                    # half: they come back for them (_send_replan), and move again on asking
                    moved = False
                wait = (max(sup.issued_at + transit - t, 0.0)
                        if moved and sup is not None and sup.issued_at is not None
                        else transit)
                new = planner.replan_informed(s, plan.informed, left, t, active, poses, rng,
                                              self.spiral_rings, relays_moved=moved,
                                              relay_wait_s=wait, objective=self.objective)
            else:
                own = [self.progress.left(self.ids[n], rewind=False) for n in active]
                adopted: list[list[np.ndarray]] = [[], []]
                taken = [f for f in self._lost_share
                         if self.loss.is_lost(f) and f not in self._adopted]
                for fid in taken:  # (an adopter lost later has them in its own lanes)
                    for h in (0, 1):
                        adopted[h].append(self._lost_share[fid][h])
                new = planner.replan_pattern(s, plan.strategy, active, poses, own, adopted)
                self._adopted |= set(taken)
        except ValueError as exc:
            self.message = f"re-plan ({why}) failed: {exc}; the plans flown stay as they are"
            log.warning(self.message)
            return
        self._send_replan(new, t, why)

    def _send_replan(self, new: planner.Plan, t: float, why: str,
                     only: int | None = None) -> None:
        """Send the re-made plan ``new`` (``only``: to that fixed-wing, the others' plans
        unchanged), keeping the search's start, its detections and the relays' move."""
        s = self.scenario
        msgs = plan_messages(new, self.ids, self.plan_id + 1, s.fixed_wing.altitude_m,
                             s.fixed_wing.speed_mps)
        if any(len(h["waypoints"]) > PLAN_MAX_WAYPOINTS for m in msgs.values() for h in m):
            self.message = (f"re-plan ({why}) failed: a half has more than "
                            f"{PLAN_MAX_WAYPOINTS} waypoints; the plans flown stay as they are")
            log.warning(self.message)
            return
        self.plan_id += 1
        self.replans += 1
        flying = {fid: m for fid, m in msgs.items() if flies(m)}
        if only is not None:
            for fid, m in flying.items():
                self.delivery.send(fid, m)
            self.progress.add(new, self.ids, flying)
        else:
            self.plan = new
            # The relays move once every fixed-wing left that flies a first half has asked
            # (a lost one never will). Moved already, they stay, unless the new plan flies
            # the near half again (a lost one's share of it): then they come back first,
            # as for a next round, and move again when asked; a fixed-wing in the near half
            # with the relays in the far one is out of the mesh, without ranges to fix on
            # (with fw1 killed 60 s into a search, fw2 was out of the mesh for minutes).
            asking = [fid for fid, m in msgs.items() if asks_for_relays(m)]
            if asking and set(asking) == set(flying):  # (none left in the far half)
                self._relays_back()
            self.relay_orders.new_plan(asking, t)
            self.delivery.replace(flying)
            self.flights.start(self.delivery.pending)
            skipped = self.retasker.skipped
            self.retasker.new_plan(new, msgs)
            self.retasker.skipped = skipped
            self.progress.new_plan(new, self.ids, msgs)
        self.phase = Phase.SENDING if flying else self.phase
        n = sum(len(h["waypoints"]) for m in flying.values() for h in m)
        who = ", ".join(self.names[f] for f in flying) or "none"
        self.message = (f"re-plan {self.plan_id} ({why}): {who} fly {n} waypoints, "
                        f"est. {new.metrics.est_time_s:.0f} s")
        log.warning(self.message)

    def _relay_lost(self, fid: int, t: float) -> None:
        """A relay lost: the mesh floods around it where others reach; where the half the
        fixed-wings fly is no longer covered without it, the relays left fill its place
        (:func:`groundstation.relays.cover_for_lost`: the one whose own place the mesh
        misses least moves there), and the move to the far half is re-made for the relays
        left, its places filled the same way."""
        s = self.scenario
        sup = self.supervisor
        half = 1 if sup is not None and sup.issued_at is not None else 0
        self._relays_gone.add(fid)
        cfgs, _, _ = planner.relay_setup(s)
        fill = self._relay_config
        cur, before, after = fill(half)
        if half == 0:  # the move to the far half, for the relays left
            far, _, _ = fill(1)
            self.relay_orders.set_command(reposition_command(cur, far, s.relays.speed_mps))
        name = self.names[fid]
        if after <= before + 1e-9:
            self.message = (f"relay {name} lost: half {half} {100 * before:.1f} % covered "
                            "by the mesh without it; no relay moves")
            log.warning(self.message)
            return
        here = {r: p for r, p in zip(cfgs[half].ids, cfgs[half].positions, strict=True)}
        moved = [(r, p) for r, p in zip(cur.ids, cur.positions, strict=True)
                 if np.hypot(p[0] - here[r][0], p[1] - here[r][1]) > 1e-6]
        self.relay_orders.order_config([(self.ids[r], half, *p) for r, p in moved])
        self.message = (f"relay {name} lost: half {half} {100 * before:.1f} % covered "
                        f"without it, {100 * after:.1f} % once "
                        f"{', '.join(r for r, _ in moved)} re-placed")
        log.warning(self.message)

    def _relay_back(self, fid: int) -> None:
        """A relay declared lost is heard again: it is back in service, and the relays go
        to the places of the configuration without the gap (the half the fixed-wings fly;
        the move to the far half re-made likewise). Before, it stayed a spare for good: a
        relay unheard for a while in transit, declared lost, took its place out of the mesh
        and moved others, who went unheard in turn."""
        if fid not in self._relays_gone:
            return
        self._relays_gone.discard(fid)
        s = self.scenario
        sup = self.supervisor
        half = 1 if sup is not None and sup.issued_at is not None else 0
        cur, _, _ = self._relay_config(half)
        if half == 0:
            far, _, _ = self._relay_config(1)
            self.relay_orders.set_command(reposition_command(cur, far, s.relays.speed_mps))
        self.relay_orders.order_config([(self.ids[r], half, *p)
                                        for r, p in zip(cur.ids, cur.positions, strict=True)])
        self.message = (f"relay {self.names[fid]} back in service: the relays go to half "
                        f"{half}'s places")
        log.warning(self.message)

    def _excuse_transit(self, order: dict, t: float) -> None:
        """A relay ordered at ``t`` to ``order``'s place is not declared lost for its
        transit (from where its latest State put it, at the scenario's relay speed, plus
        :data:`TRANSIT_SLACK_S`; the whole move's time if it was never heard), nor is a
        fixed-wing of the search: the relays move to the far half before the fixed-wings
        have flown the near one, so that they are there when the fixed-wings come, and one
        flying the near half's far lanes is out of the mesh until it follows them (parallel
        lines on layout 0: 40 s unheard, declared lost, its lanes handed over while it
        flew them)."""
        fid = int(order["target"])
        seen = self.vehicles.heard.get(fid)
        speed = self.scenario.relays.speed_mps
        transit = (float(np.hypot(order["x"] - seen[0].x, order["y"] - seen[0].y)) / speed
                   if seen is not None else self.relay_orders.command.transit_s)
        for v in (fid, *(self.ids[n] for n in self._search_fws)):
            self.loss.excuse(v, t + transit + TRANSIT_SLACK_S)

    def _relay_config(self, h: int) -> tuple[RelayConfiguration, float, float]:
        """Half ``h``'s relay configuration for the relays not lost, a lost one's place
        filled by another where that covers more (:func:`groundstation.relays.
        cover_for_lost`), and the linked fractions before and after."""
        s = self.scenario
        cfgs, _, _ = planner.relay_setup(s)
        gone = {self.names[f] for f in self._relays_gone}
        return cover_for_lost(cfgs[h], gone, s.fleet.base_station, s.zone.half(h),
                              s.radio.range_m, s.fixed_wing.altitude_m)

    # -- rounds -----------------------------------------------------------------------------
    def _next_round(self, t: float) -> None:
        """Every fixed-wing has flown the current plan with no target confirmed: plan the
        search's next round from where they are and send it (:mod:`groundstation.rounds`):
        informed, from the newest radar map, less the candidates the cameras have told
        apart (:meth:`_without_identified`); a pattern, its next sweep. The relays that
        moved for the far half are sent back first. One that cannot be planned is tried
        again a radar map later (the map may hold a candidate by then)."""
        plan = self.plan
        assert plan is not None
        s = self.scenario
        nxt = self.round + 1
        active = [n for n in self._search_fws if not self.loss.is_lost(self.ids[n])]
        try:
            if not active:
                raise ValueError("no fixed-wing of the search is left to fly it")
            if plan.strategy == "informed":
                scans, t_map = self.radar.latest_map()
                rng = np.random.default_rng([self.seed, 17, 1000 + nxt])
                new = planner.plan_from_scans(s, scans, t_map, rng, self.spiral_rings,
                                              starts=self._poses_now(),
                                              objective=self.objective)
                new = self._without_identified(new, t, rng)
            else:
                new = rounds_mod.next_sweep(s, plan.strategy, self._search_fws,
                                            self._poses(self._search_fws),
                                            rounds_mod.sweep_shift(self.sweep, nxt))
        except ValueError as exc:
            self._round_retry_t = t + s.radar.duration_s
            self.message = (f"round {nxt}: no plan ({exc}); trying again at "
                            f"t={self._round_retry_t:.0f} s")
            log.warning(self.message)
            return
        self._relays_back()
        log.info("round %d of the search: plan %d flown with no target confirmed",
                 nxt, self.plan_id)
        self._send_plan(new, t, resumed=True)

    def _without_identified(self, plan: planner.Plan, t: float,
                            rng: np.random.Generator) -> planner.Plan:
        """A next informed round's ``plan`` without the visits of candidates that vessels
        the cameras identified as other types in the last :data:`IDENTIFIED_FOR_S` explain
        (:func:`groundstation.retask.cleared_visit`), re-planned over the rest from the same
        poses (their probabilities renormalised); ``plan`` as it is with re-tasking off, or
        where none is explained, or all are."""
        info = plan.informed
        if not self.retasker.enabled or info is None:
            return plan
        done: set[tuple[int, int]] = set()
        for ident in self.retasker.others.identified:
            if t - ident.t <= IDENTIFIED_FOR_S:
                kj = cleared_visit(info.visits, ident, info.t_map, done)
                if kj is not None:
                    done.add(kj)
        left = [v for k, r in enumerate(info.visits) for j, v in enumerate(r)
                if (k, j) not in done]
        if not done or not left:
            return plan
        log.info("round %d: %d of its %d candidates identified as other vessels, left out",
                 self.round + 1, len(done), len(done) + len(left))
        return planner.replan_informed(self.scenario, info, left, info.t_map,
                                       [vp.id for vp in plan.vehicles],
                                       [vp.start for vp in plan.vehicles], rng,
                                       self.spiral_rings, objective=self.objective)

    def _anytime_step(self, t: float) -> None:
        """Anytime (informed, waiting for the map): plan from the revolutions so far once
        they hold a candidate, then again each :data:`ANYTIME_REVOLUTIONS` revolutions up
        to the full map (``radar.duration_s``) where its candidates differ, from where the
        fixed-wings are; at the full map the search waits no more."""
        s = self.scenario
        revs, t_map = self.radar.first_map()
        n, full = len(revs), t + 1e-6 >= s.radar.duration_s
        if n < ANYTIME_REVOLUTIONS or n == self._anytime_tried:
            if full and self.plan is not None:
                self._defer(None)  # (the plan out is the full map's, or as good)
            return
        if self.plan is not None and not full and n - self._anytime_revs < ANYTIME_REVOLUTIONS:
            return
        self._anytime_tried = n
        rng = np.random.default_rng([self.seed, 17])
        try:
            plan = planner.plan_from_scans(s, revs, t_map, rng, self.spiral_rings,
                                           starts=self._poses_now(), objective=self.objective,
                                           defer_below=self._first_round_defer())
        except ValueError:
            if full and self.plan is not None:  # (the plan out stays)
                self._defer(None)
            return  # no candidate yet (at the full map, with none out: planned as without)
        old = self.plan
        first = old is None
        if first or not _same_candidates(old.informed, plan.informed):  # type: ignore[union-attr]
            self._send_plan(plan, t, resumed=True, new_round=first)
            if not first:
                self.message += f" (anytime: a firmer map of {n} revolutions)"
                log.info(self.message)
        self._anytime_revs = n
        if full:
            self._defer(None)

    def _relays_back(self) -> None:
        """The relays moved for the far half are ordered back to the near half's places (for
        the relays not lost), and the next plan brings a new supervisor for the move."""
        sup = self.supervisor
        if sup is None or sup.issued_at is None:
            return
        back, _, _ = self._relay_config(0)
        far, _, _ = self._relay_config(1)
        there = {r: p for r, p in zip(far.ids, far.positions, strict=True)}
        self.relay_orders.restart(
            [(self.ids[r], 0, *p) for r, p in zip(back.ids, back.positions, strict=True)
             if np.hypot(p[0] - there[r][0], p[1] - there[r][1]) > 1e-6])
        log.info("relays ordered back to the near half's places")

    def _check_rounds(self, t: float) -> None:
        """With ``rounds``: the next round once the plan is flown, the end at the limit."""
        if self.confirmation is not None or self.plan is None:
            return
        if self.phase in (Phase.SENDING, Phase.SEARCHING, Phase.PLANNING) and (
                t - self._search_t0 >= self.scenario.mission.limit_s):
            self.phase = Phase.FLOWN
            self.message = (f"mission limit reached: {self.scenario.mission.limit_s:.0f} s "
                            f"searched in {self.round} round(s), no target confirmed "
                            f"({len(self.confirmer.detections)} detections)")
            log.info(self.message)
            return
        if (self.phase == Phase.SEARCHING and self.flights.flown_t is not None
                and t >= self._round_retry_t):
            self._next_round(t)

    # -- periodic ---------------------------------------------------------------------------
    def set_time(self, t: float) -> None:
        """The station's time for what the next poll of the mesh delivers."""
        self._t = t
        self._clocked = True

    def tick(self, t: float) -> None:
        """Resend what is not acknowledged yet; called often, with the station's time."""
        self._t = t
        self._clocked = True
        for fid in self.loss.due(t):
            self._on_lost(fid, t)
        if (self.anytime and self._deferred is not None and self.confirmation is None
                and not np.isfinite(self._map_retry_t)):
            self._anytime_step(t)
        if (self._deferred is not None and t + 1e-6 >= self.scenario.radar.duration_s
                and t + 1e-6 >= self._map_retry_t):
            if self.confirmation is not None:  # confirmed from the scan legs: no routes
                self._defer(None)
                self._legs = None
                self.delivery.drop_transits()
            elif not (np.isfinite(self._map_retry_t) and self._waited_out(t)):
                self.start_search(self._deferred, t)
        for fields in self.delivery.due(t):
            self.node.send(self.node.make(wire.Plan, t=t, **fields))
        for fields in self.relay_orders.due(t):
            self.node.send(self.node.make(wire.RelayReposition, t=t, **fields))
            self._excuse_transit(fields, t)
        for fields in self.control.due(t):
            self.node.send(self.node.make(wire.Command, t=t, **fields))
        for target, seqs in self.inbox.acks(t):
            self.node.send(self.node.make(wire.DetectionAck, t=t, target=target, seqs=seqs))
        if self.heartbeat and t >= self._next_heartbeat:
            self._next_heartbeat = t + HEARTBEAT_S
            bx, by, bz = self.scenario.fleet.base_station
            self.node.send(self.node.make(wire.State, t=max(t, 0.0), role=int(wire.Role.BASE),
                                          x=bx, y=by, z=bz))
        flown_t = self.flights.flown_t
        if self.rounds:
            self._check_rounds(t)
        elif (flown_t is not None and self.confirmation is None
                and self.phase == Phase.SEARCHING and t - flown_t >= self.flown_grace_s):
            self.phase = Phase.FLOWN
            self.message = (f"plan {self.plan_id} flown: every fixed-wing has finished its "
                            f"route, and no target is confirmed ({len(self.confirmer.detections)}"
                            " detections); they loiter at their routes' ends")
            log.info(self.message)
        c = self.watch.due(t)
        if c is not None:
            self.node.send(self.node.make(wire.Command, t=t, target=wire.BROADCAST,
                                          code=int(wire.CommandCode.TARGET_CONFIRMED),
                                          params=[c.x, c.y]))

    def status(self, t: float) -> op.StationStatus:
        c = self.confirmation
        tgt = self.confirmer.target
        sup = self.supervisor
        views = [msgspec.structs.replace(v, lost=self.loss.is_lost(v.node_id),
                                         silent_s=self.loss.silent_s(v.node_id, t))
                 for v in sorted(self.views.values(), key=lambda v: v.node_id)]
        return op.StationStatus(
            op.OPERATOR_VERSION, max(t, 0.0), views,
            self.request_id, self.strategy, self.phase, self.message,
            sorted(self.names[f] for f, p in self.pending.items() if p.acked),
            len(self.confirmer.detections),
            sum(1 for d in self.confirmer.detections if d.vessel == tgt),
            c is not None, c.x if c else 0.0, c.y if c else 0.0, c.t if c else 0.0,
            sup.issued_at if sup is not None and sup.issued_at is not None else -1.0,
            self.radar.received, sorted(self.names[f] for f in self.pending),
            c.seen_t if c else 0.0,
            sorted(self.names[f] for f in self.loss.lost), self.replans,
            # Its own node's drops: wire.drops counts every decoder of this process (an
            # in-process mission's companions, a test's earlier fuzz run).
            dropped=dict(self.node.drops.counts))


def _same_candidates(a: planner.InformedPlan | None, b: planner.InformedPlan | None) -> bool:
    """Whether maps ``a`` and ``b`` hold as many candidate passes, each of ``b``'s within
    :data:`ANYTIME_SAME_M` of one of ``a``'s (an anytime plan is not made again for them)."""
    if a is None or b is None or len(a.centres) != len(b.centres):
        return False
    if not len(b.centres):
        return True
    d = np.hypot(*(b.centres[:, None, :] - a.centres[None, :, :]).transpose(2, 0, 1))
    return bool((d.min(axis=1) <= ANYTIME_SAME_M).all())
