"""Re-planning a search when a fixed-wing is lost, or comes back: who flies what is left.

A fixed-wing the station has lost (:mod:`groundstation.vehicle_loss`) flies none of its plan
that the station can count on, and a target on its route would wait until the search's
time limit. :class:`RouteProgress` follows every fixed-wing of the current plan along its
route from its States (as the re-tasking does: :class:`groundstation.retask.FlownRoute`),
and from the progress each State reports (``wire.State`` ``plan_id`` and ``wp``: what a
vehicle flew where the station heard nothing of it counts once it is heard), so that at a
loss the station knows what each has not flown yet:

* informed: the visits whose pass a vehicle has not finished (:meth:`RouteProgress.
  unvisited`; the ones re-tasking took out stay out), re-planned among the fixed-wings
  that remain, from their latest States (:func:`groundstation.planner.replan_informed`);
* a coverage pattern: the lanes a vehicle has not flown, from the start of the lane it was
  on, per half (:meth:`RouteProgress.left`), given to the remaining fixed-wing with the
  least left in that half, after its own (:func:`groundstation.planner.replan_pattern`).

A vehicle heard again takes part in the next re-plan: informed, the visits still to fly are
shared out among all again; a pattern, it gets back the lanes it had left when it was
lost, less what its State says it flew of them unheard (the one that took them over may
fly some twice: coverage, not time, is what a pattern is for).

Pure logic: States and times come in as arguments.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from companion import wire
from groundstation.planner import Plan, Visit
from groundstation.retask import FlownRoute, _locate

__all__ = ["RouteProgress", "left_of"]


class RouteProgress:
    """Where each fixed-wing of the current plan is along its route (by node id)."""

    def __init__(self) -> None:
        self.routes: dict[int, FlownRoute] = {}
        #: the plan's fixed-wing ids, in its order (vehicle k of its visits)
        self.order: list[int] = []
        #: per fixed-wing id, the id of the plan its followed route was sent under
        self.plan_ids: dict[int, int] = {}

    def new_plan(self, plan: Plan, ids: Mapping[str, int],
                 msgs: Mapping[int, list[dict]]) -> None:
        """Follow the routes of ``plan`` as sent (``msgs``: per fixed-wing id, its two
        ``wire.Plan`` field sets; a vehicle sent none is not followed)."""
        self.order = [ids[vp.id] for vp in plan.vehicles]
        self.routes, self.plan_ids = {}, {}
        for k, fid in enumerate(self.order):
            m = msgs.get(fid)
            if m is None:
                continue
            h0, h1 = m
            pts = [w[:2] for w in h0["waypoints"] + h1["waypoints"]]
            if len(pts) >= 2:
                self.routes[fid] = FlownRoute(k, np.array(pts, float), len(h0["waypoints"]),
                                              h0.get("relay_after", 0))
                self.plan_ids[fid] = h0["plan_id"]

    def add(self, plan: Plan, ids: Mapping[str, int], msgs: Mapping[int, list[dict]]) -> None:
        """Follow also the routes of ``plan`` sent to some fixed-wings only (``msgs``), the
        others' as they were."""
        for vp in plan.vehicles:
            fid = ids[vp.id]
            m = msgs.get(fid)
            if m is None:
                continue
            pts = [w[:2] for w in m[0]["waypoints"] + m[1]["waypoints"]]
            k = self.order.index(fid) if fid in self.order else len(self.order)
            if fid not in self.order:
                self.order.append(fid)
            self.routes[fid] = FlownRoute(k, np.array(pts, float), len(m[0]["waypoints"]),
                                          m[0].get("relay_after", 0))
            self.plan_ids[fid] = m[0]["plan_id"]

    def clear(self) -> None:
        self.routes, self.order, self.plan_ids = {}, [], {}

    def rerouted(self, fid: int, route: FlownRoute, plan_id: int) -> None:
        """Fixed-wing ``fid`` was sent ``route`` instead, as plan ``plan_id`` (re-tasking):
        follow that one."""
        old = self.routes.get(fid)
        self.plan_ids[fid] = plan_id
        self.routes[fid] = FlownRoute(route.k, route.waypoints.copy(), route.half0_len,
                                      route.relay_after, 1,
                                      old.pos if old is not None else None,
                                      old.vel if old is not None else None)

    def on_state(self, msg: wire.State) -> None:
        """Follow a fixed-wing flying its route (a State saying SEARCH), and take the
        progress it reports on that route's plan (its ``wp``, whatever its mode: a vehicle
        that flew its route's end unheard says so over the base)."""
        route = self.routes.get(msg.sender)
        if route is None:
            return
        if msg.mode == wire.Mode.SEARCH:
            route.follow(msg.x, msg.y, msg.vx, msg.vy)
        if msg.plan_id and msg.plan_id == self.plan_ids.get(msg.sender):
            route.heading_to = max(route.heading_to, min(msg.wp, len(route.waypoints)))

    def flown(self, fid: int) -> bool:
        """Whether ``fid`` has said it flew its route to the end."""
        r = self.routes.get(fid)
        return r is not None and r.heading_to >= len(r.waypoints)

    def passed(self, fid: int) -> int:
        """Index of the waypoint ``fid`` flies towards (1: not seen flying yet)."""
        r = self.routes.get(fid)
        return r.heading_to if r is not None else 1

    def unvisited(self, visits: Sequence[Sequence[Visit]],
                  removed: set[tuple[int, int]] | frozenset = frozenset()) -> list[Visit]:
        """The visits (``visits[k]``: vehicle k's, in flight order, as its route holds
        them now) whose pass its vehicle has not finished, leaving out ``removed`` ones
        (re-tasking identified their vessel). A pass being flown counts as not flown: the
        station cannot tell from a State whether the camera saw what it was for."""
        out = []
        for k, route in enumerate(visits):
            fid = self.order[k] if k < len(self.order) else None
            r = self.routes.get(fid) if fid is not None else None
            for j, v in enumerate(route):
                if (k, j) in removed:
                    continue
                if r is None:
                    out.append(v)  # sent nothing to fly it with: not flown
                    continue
                end = _locate(r.waypoints, v.spiral[-1], 0)
                if end is None or end >= r.heading_to:
                    out.append(v)
        return out

    def left(self, fid: int, rewind: bool = True) -> list[np.ndarray]:
        """Per half, the waypoints of ``fid``'s route not flown yet: from the one it flies
        towards, or (``rewind``, for a vehicle lost) from the start of the segment it flies,
        which is flown again from there (what it saw before its last State may not have
        reached the station)."""
        r = self.routes.get(fid)
        if r is None:
            return [np.zeros((0, 2)), np.zeros((0, 2))]
        return left_of(r, rewind)

    def pose_hint(self, fid: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``fid``'s latest position and velocity as its route follower saw them."""
        r = self.routes.get(fid)
        if r is None or r.pos is None or r.vel is None:
            return None
        return r.pos, r.vel


def left_of(r: FlownRoute, rewind: bool = True) -> list[np.ndarray]:
    """Per half, the waypoints of route ``r`` not flown yet (:meth:`RouteProgress.left`)."""
    w, h0 = r.waypoints, r.half0_len
    i = max(r.heading_to - 1, 0) if rewind else r.heading_to
    return [w[i:h0] if i < h0 else np.zeros((0, 2)), w[max(i, h0):]]
