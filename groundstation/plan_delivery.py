"""Plans out to the fixed-wings: the ``wire.Plan`` messages of a plan, sent until acknowledged.

A vehicle's plan travels as two ``wire.Plan`` messages, one per half of the zone
(:func:`plan_messages`); the companion assembles them (:class:`companion.plan_follower.
PlanAssembler`) and acknowledges the plan with ``Command PLAN_RECEIVED [plan_id]``.
:class:`PlanDelivery` keeps each fixed-wing's current plan and sends it again every
``resend_s`` until that acknowledgement comes: the radio may lose either half.

Pure logic: the station sends what :meth:`PlanDelivery.due` returns.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from companion import wire
from groundstation.planner import Plan

__all__ = ["PLAN_MAX_WAYPOINTS", "plan_halves", "plan_messages", "flies", "asks_for_relays",
           "PendingPlan", "PlanDelivery"]

log = logging.getLogger(__name__)

#: Waypoints one ``wire.Plan`` holds (its ``waypoints`` field's max_length).
PLAN_MAX_WAYPOINTS = 1024


def plan_halves(target: int, plan_id: int, speed: float, half0: list, half1: list,
                relay_after: int = 0, transit: bool = False) -> list[dict]:
    """The field sets of the two ``wire.Plan`` messages of one vehicle's plan."""
    extra = {"transit": True} if transit else {}
    return [{"target": target, "plan_id": plan_id, "half": 0, "speed": speed,
             "waypoints": half0, "relay_after": relay_after, **extra},
            {"target": target, "plan_id": plan_id, "half": 1, "speed": speed,
             "waypoints": half1, **extra}]


def plan_messages(plan: Plan, ids: Mapping[str, int], plan_id: int, altitude: float,
                  speed: float) -> dict[int, list[dict]]:
    """Per fixed-wing id, the field sets of its two ``wire.Plan`` halves.

    Half 0 carries ``relay_after``: the waypoints of the mission (half 0 + half 1, as the
    companion assembles it) up to and including ``halves[0][trigger_index]``, the plan's
    "almost done with half 0" point, past which the vehicle asks for the relay move.
    Waypoints closer than 1 m to the one before are dropped (the companion's fillets need
    a segment).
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
class PendingPlan:
    """One fixed-wing's current plan: its ``wire.Plan`` field sets, when last sent, and
    whether the vehicle has acknowledged it."""

    msgs: list[dict]
    sent_t: float = -math.inf
    acked: bool = False

    @property
    def plan_id(self) -> int:
        return self.msgs[0]["plan_id"]

    @property
    def transit(self) -> bool:
        """A leg flown while the search is planned (an informed search's scan leg)."""
        return bool(self.msgs[0].get("transit", False))


class PlanDelivery:
    """Each fixed-wing's current plan (:attr:`pending`, by node id), sent again every
    ``resend_s`` until acknowledged."""

    def __init__(self, resend_s: float = 3.0) -> None:
        self.resend_s = resend_s
        self.pending: dict[int, PendingPlan] = {}

    def replace(self, msgs: Mapping[int, list[dict]]) -> None:
        """Send these plans (field sets per fixed-wing id) instead of all before."""
        self.pending = {fid: PendingPlan(m) for fid, m in msgs.items()}

    def send(self, fid: int, msgs: list[dict]) -> None:
        """Send fixed-wing ``fid`` this plan instead of its last."""
        self.pending[fid] = PendingPlan(msgs)

    def drop_transits(self) -> None:
        """Stop sending the scan legs (the search they were flown for is over)."""
        self.pending = {f: p for f, p in self.pending.items() if not p.transit}

    def on_ack(self, msg: wire.Command) -> PendingPlan | None:
        """Take a ``PLAN_RECEIVED``; the plan it acknowledges if not acknowledged before."""
        p = self.pending.get(msg.sender)
        if p is None or not msg.params or msg.params[0] != p.plan_id:
            log.debug("plan acknowledgement %s from %d: not the plan sent to it",
                      msg.params, msg.sender)
            return None
        if p.acked:
            return None
        p.acked = True
        return p

    def all_acked(self) -> bool:
        return all(p.acked for p in self.pending.values())

    def due(self, t: float) -> list[dict]:
        """The ``wire.Plan`` field sets to send at ``t``: each plan not acknowledged, once
        per ``resend_s``."""
        out: list[dict] = []
        for p in self.pending.values():
            if p.acked or t - p.sent_t < self.resend_s:
                continue
            out.extend(p.msgs)
            p.sent_t = t
        return out
