"""A fixed-wing's side of the ground station's plans (pure logic, no I/O, no clock).

:class:`PlanFollower` is what every fixed-wing runs, the companion process on hardware or
in the SITL fleet and the in-process missions alike: plans in from the mesh, acknowledged,
flown, the relay move asked for, and a loiter over the last waypoint once a plan is flown.
It is built from the two pieces below.

The ground station sends each fixed-wing its search as ``wire.Plan`` messages: one per
half (``half`` 0 and 1) under one ``plan_id``, repeated until the vehicle acknowledges it
(``Command PLAN_RECEIVED``, for every copy received: the radio may drop any copy, and any
acknowledgement). :class:`PlanAssembler` collects the
halves and returns the whole :class:`~companion.flight.Mission` once both have
arrived; a newer ``plan_id`` replaces an older one, repeats are ignored.

:class:`RelayTrigger` says when to ask the ground station for the second relay
configuration (``Command REQUEST_RELAY_CONFIG``): once the vehicle has passed half 0's
``relay_after`` waypoints (the plan's point from which half 0 ends within the relays'
transit time; a plan without it: from the second-to-last waypoint of half 0), then again
every ``repeat_s`` up to ``max_requests`` times (:class:`PlanFollower` flies the mission
from where the vehicle is, and shifts these indices by the waypoint it puts first). A half 0
of one waypoint asks at once; an empty half 0 (all the vehicle's work lies in half 1)
never asks, and the ground station does not wait for it;
nor does a ``transit`` plan (the informed search's scan leg, flown while the radar scans).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace
from enum import Enum
from typing import Protocol

from companion import wire
from companion.agent import OwnState
from companion.estimator import HorizontalKF
from companion.flight import Mission, hold_mission
from companion.gcs_watch import GcsLossAction

__all__ = ["FlightProgress", "PlanAssembler", "PlanFollower", "RelayTrigger",
           "SECOND_RELAY_CONFIG"]

#: The relay configuration a fixed-wing asks for when it has almost finished the first
#: half (``Command REQUEST_RELAY_CONFIG`` carries it; the ground station's supervisor
#: ignores a request for another one): the second half's, 1.
SECOND_RELAY_CONFIG = 1

log = logging.getLogger(__name__)


class PlanAssembler:
    """Halves of the plans addressed to ``node_id`` -> whole missions, and when to ask for
    the relays on the current one (``trigger``, reset with each new mission)."""

    def __init__(self, node_id: int, radius: float | None = None,
                 trigger: RelayTrigger | None = None) -> None:
        self.node_id = node_id
        self.radius = radius
        self.current: int | None = None  #: plan id being flown
        #: the current plan is a transit (``wire.Plan.transit``: a scan leg), not a search
        self.transit = False
        self.trigger = trigger if trigger is not None else RelayTrigger()
        self._parts: dict[int, dict[int, wire.Plan]] = {}

    @property
    def half0_len(self) -> int:
        """Waypoints of half 0 in the current mission."""
        return self.trigger.half0_len

    @property
    def relay_after(self) -> int:
        """Half 0's ``relay_after`` of the current plan (0: not given), capped at the
        mission's last waypoint index so that it can be reached."""
        return self.trigger.relay_after

    def add(self, msg: wire.Plan) -> Mission | None:
        """Take one ``Plan``; the new mission once a plan is complete, else None."""
        if msg.target != self.node_id:
            return None
        if self.current is not None and msg.plan_id <= self.current:
            return None  # a repeat, or an older plan
        parts = self._parts.setdefault(msg.plan_id, {})
        parts[msg.half] = msg
        if len(parts) < 2:
            return None
        h0, h1 = parts[0], parts[1]
        pts = [tuple(w) for w in h0.waypoints] + [tuple(w) for w in h1.waypoints]
        if len(pts) < 2:
            log.warning("plan %d has fewer than two waypoints: ignored", msg.plan_id)
            self._parts.pop(msg.plan_id, None)
            return None
        self.current = msg.plan_id
        self.transit = h0.transit
        n0 = 0 if h0.transit else len(h0.waypoints)  # a transit asks for no relays
        self.trigger.reset(n0, min(h0.relay_after, n0, len(pts) - 1))
        self._parts = {k: v for k, v in self._parts.items() if k > msg.plan_id}
        return Mission.from_points(pts, speed=h0.speed, radius=self.radius)

    def ack_for(self, msg: wire.Plan) -> int | None:
        """After :meth:`add`: the plan id to acknowledge for this copy (``Command
        PLAN_RECEIVED``), or None. Every copy of the plan flown is acknowledged, repeats
        included: the ground station resends until one acknowledgement arrives."""
        if msg.target == self.node_id and msg.plan_id == self.current:
            return msg.plan_id
        return None


class RelayTrigger:
    """When to send ``REQUEST_RELAY_CONFIG`` (see the module docstring)."""

    def __init__(self, repeat_s: float = 10.0, max_requests: int = 6) -> None:
        self.repeat_s = repeat_s
        self.max_requests = max_requests
        self.half0_len = 0
        self.relay_after = 0
        self.sent = 0
        self._last = -math.inf

    def reset(self, half0_len: int, relay_after: int = 0) -> None:
        """A new mission: ``half0_len`` waypoints in half 0, the request due from waypoint
        index ``relay_after`` on (0: from the second-to-last waypoint of half 0)."""
        self.half0_len = half0_len
        self.relay_after = relay_after
        self.sent = 0
        self._last = -math.inf

    @property
    def after(self) -> int:
        """The waypoint index from which the request is due."""
        return self.relay_after if self.relay_after > 0 else self.half0_len - 1

    def due(self, t: float, waypoint_index: int) -> bool:
        """Whether to send a request now, heading to waypoint ``waypoint_index``."""
        if self.half0_len == 0 or self.sent >= self.max_requests:
            return False
        if waypoint_index < self.after or t - self._last < self.repeat_s:
            return False
        self.sent += 1
        self._last = t
        return True


class _Flying(Protocol):
    """What :class:`PlanFollower` drives: :class:`companion.flight.FixedWingCompanion`."""

    t: float
    mission: Mission | None
    path: object | None
    kf: HorizontalKF

    @property
    def pos_std(self) -> float: ...

    @property
    def altitude(self) -> float: ...

    @property
    def finished(self) -> bool: ...

    def set_mission(self, mission: Mission) -> None: ...

    def hold_at_last_waypoint(self, radius: float) -> None: ...


class FlightProgress(Enum):
    """Where a fixed-wing is with the ground station's plans (its ``State`` mode says it)."""

    AWAITING = "awaiting"  #: no plan yet: circling its start
    TRANSIT = "transit"  #: flying a transit plan (an informed search's scan leg)
    SEARCH = "search"  #: flying a search plan
    DONE = "done"  #: the current plan flown: loitering over its last waypoint


class PlanFollower:
    """A fixed-wing's duties toward the ground station's plans.

    ``on_plan`` takes each ``wire.Plan`` heard on the mesh (register it with
    ``node.on(wire.Plan, follower.on_plan)``): a complete new plan becomes the companion's
    mission, and every copy of the plan flown is acknowledged (``Command PLAN_RECEIVED``,
    :meth:`PlanAssembler.ack_for`). :meth:`step`, after each step of the companion, asks
    for the relay move when the plan's trigger point is passed
    (:class:`RelayTrigger`) and, once the plan is flown, loiters over its last waypoint
    (:meth:`~companion.flight.FixedWingCompanion.hold_at_last_waypoint`).
    ``send_command(code, params)`` sends a ``wire.Command`` to the ground station;
    ``on_event(text)`` hears what happened, for a log line.
    """

    def __init__(self, node_id: int, companion: _Flying,
                 send_command: Callable[[wire.CommandCode, list[float]], None],
                 radius: float | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.companion = companion
        self.send_command = send_command
        self.radius = radius
        self.on_event = on_event
        self.plans = PlanAssembler(node_id, radius)
        self.done = False  #: the current plan flown (loitering at its end)
        #: loiter over the base, not the plan's last waypoint, once the plan is flown (the
        #: ground station lost: :meth:`finish_then_base`)
        self.base_at_end: tuple[float, float, float] | None = None
        #: flying to, or loitering over, the base after the station was lost
        self.at_base = False
        #: companion time the current plan began, and when it was done (None: not yet)
        self.started_t: float | None = None
        self.done_t: float | None = None
        #: the current plan's waypoint flown towards, as its State tells it (``wire.State``
        #: ``wp``: the plan's count once flown to its end, frozen where it was left)
        self.wp = 0
        self._lead = 0  # waypoints put before the plan's own (:meth:`_from_here`)
        self._count = 0  # the plan's own waypoints

    @property
    def progress(self) -> FlightProgress:
        if self.plans.current is None:
            return FlightProgress.AWAITING
        if self.done:
            return FlightProgress.DONE
        return FlightProgress.TRANSIT if self.plans.transit else FlightProgress.SEARCH

    @property
    def mode(self) -> wire.Mode:
        """The mode its ``State`` reports. A vehicle given its mission otherwise (``albatross
        companion --mission``, a test flight) says SEARCH while it flies it."""
        p = self.progress
        if p is FlightProgress.AWAITING:
            return wire.Mode.SEARCH if self.companion.mission is not None else wire.Mode.LOITER
        return {FlightProgress.DONE: wire.Mode.LOITER, FlightProgress.TRANSIT: wire.Mode.TRANSIT,
                FlightProgress.SEARCH: wire.Mode.SEARCH}[p]

    def own_state(self) -> OwnState:
        """The fixed-wing's State for the mesh: its own estimate, and :attr:`mode`."""
        c = self.companion
        (x, y), (vx, vy) = c.kf.position, c.kf.velocity
        return OwnState(float(x), float(y), c.altitude, float(vx), float(vy),
                        pos_std=c.pos_std, mode=self.mode, plan_id=self.plans.current or 0,
                        wp=self.wp)

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    def on_plan(self, msg: wire.Plan) -> None:
        new = self.plans.add(msg)
        if new is not None:
            flown = self._from_here(new)
            self.companion.set_mission(flown)
            self._lead = len(flown.waypoints) - len(new.waypoints)
            self._count, self.wp = len(new.waypoints), 0
            self.done, self.started_t, self.done_t = False, self.companion.t, None
            self.base_at_end, self.at_base = None, False  # the station is back: its plan
            self._event(f"flying plan {self.plans.current} ({len(new.waypoints)} waypoints"
                        f"{', a transit' if self.plans.transit else ''})")
        ack = self.plans.ack_for(msg)
        if ack is not None:
            self.send_command(wire.CommandCode.PLAN_RECEIVED, [float(ack)])

    def _from_here(self, mission: Mission) -> Mission:
        """``mission`` flown from where the vehicle is, when its first waypoint lies ahead:
        the vehicle's own estimate (at the first waypoint's altitude) goes first, the start
        of the line to that waypoint, as the plan was made (a pattern's paths begin at the
        runway, its first waypoint the end of the climb-out). Without it the path manager
        would join the line out of the first waypoint straight away and cut off the first
        leg (seconds early, part of the zone unswept). A vehicle already past the first
        waypoint along the first leg (an informed route handed over past the end of its
        scan leg, a re-tasked route starting where the vehicle was) joins that leg as it
        is: sent back to the first waypoint it would have to reverse its course. The relay
        trigger counts a waypoint put first."""
        x, y = (float(v) for v in self.companion.kf.position)
        w = mission.waypoints
        ahead = (w[0][0] - x, w[0][1] - y)
        if math.hypot(*ahead) < 1.0 or len(w) < 2:
            return mission
        leg = (w[1][0] - w[0][0], w[1][1] - w[0][1])
        if ahead[0] * leg[0] + ahead[1] * leg[1] <= 0.0:
            return mission  # already past the first waypoint along the first leg
        t = self.plans.trigger
        t.reset(t.half0_len + 1 if t.half0_len else 0,
                t.relay_after + 1 if t.relay_after else 0)
        return replace(mission, waypoints=((x, y, w[0][2]), *w))

    def flying_a_plan(self) -> bool:
        """Whether a plan from the station is being flown (not yet done)."""
        return self.plans.current is not None and not self.done

    def finish_then_base(self, base: tuple[float, float, float]) -> None:
        """The ground station is lost (``finish``): fly the plan to its end, then loiter
        over ``base`` (x, y, altitude); with no plan being flown, go there now."""
        if not self.flying_a_plan():
            self.go_to_base(base)
            return
        self.base_at_end = base
        self._event(f"plan {self.plans.current}: finishing it, then loitering over the base")

    def ground_station_lost(self, action: GcsLossAction,
                            base: tuple[float, float, float]) -> None:
        """The ground station is lost (:mod:`companion.gcs_watch`): carry out ``action``
        (``finish``: :meth:`finish_then_base`; ``return``: :meth:`go_to_base`;
        ``continue``: nothing) with ``base`` (x, y, altitude)."""
        if action is GcsLossAction.FINISH:
            self.finish_then_base(base)
        elif action is GcsLossAction.RETURN:
            self.go_to_base(base)

    def go_to_base(self, base: tuple[float, float, float]) -> None:
        """Loiter over ``base`` (x, y, altitude) now, whatever was flown (``return``, or a
        ``finish`` with no plan left): a square round it (:func:`hold_mission`) at the
        mission's speed, flown from where the vehicle is."""
        c = self.companion
        speed = c.mission.speed if c.mission is not None else 25.0
        c.set_mission(hold_mission(*base, speed, self.radius or 0.0))
        self.done, self.done_t = True, c.t
        self.base_at_end, self.at_base = None, True
        self._event(f"loitering over the base ({base[0]:.0f}, {base[1]:.0f}) at "
                    f"t={c.t:.1f} s")

    def step(self) -> None:
        """After a step of the companion: the relay request when due, the loiter at the end."""
        c = self.companion
        if self.plans.current is None or self.done or c.path is None:
            return
        i = c.path.i  # type: ignore[attr-defined]
        self.wp = max(self.wp, min(i - self._lead, self._count - 1))
        if self.plans.trigger.due(c.t, i):
            self.send_command(wire.CommandCode.REQUEST_RELAY_CONFIG,
                              [float(SECOND_RELAY_CONFIG)])
        if c.finished:
            self.wp = self._count
            self._event(f"plan {self.plans.current} done at t={c.t:.1f} s, loitering")
            if self.base_at_end is not None:
                self.go_to_base(self.base_at_end)
                return
            c.hold_at_last_waypoint(self.radius if self.radius is not None else 0.0)
            self.done, self.done_t = True, c.t
