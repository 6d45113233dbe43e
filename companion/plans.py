"""A fixed-wing's side of the ground station's plans (pure logic, no I/O, no clock).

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
every ``repeat_s`` up to ``max_requests`` times. The mission starts on the line out of its
first waypoint, so a half 0 of one waypoint asks at once (the in-process missions, which
start at the vehicle's pose, ask once past that waypoint); an empty half 0 (all the
vehicle's work lies in half 1) never asks, and the ground station does not wait for it;
nor does a ``transit`` plan (the informed search's scan leg, flown while the radar scans).
"""

from __future__ import annotations

import logging
import math

from companion import wire
from companion.flight import Mission

__all__ = ["PlanAssembler", "RelayTrigger"]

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
