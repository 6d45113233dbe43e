"""Mesh duties every companion runs, whatever its role (paper §II-B and §II-C).

An anchor, a relay and a fixed-wing run the same :class:`MeshAgent`, configured by
role:

* every agent, once per ``period_s``: reads its own RF ranges, shares them as a
  ``RangeSet``, and sends its ``State`` (the ground station's heartbeat);
* anchors (Tier 1) also announce their known position as a ``PositionEstimate``;
* relays forward what they hear (:class:`companion.mesh.MeshRouter`) and, hovering
  where they were sent, announce that position with the anchor tier the range graph
  gives them (Tier 2/3, :func:`companion.localization.anchor_tiers`) and that tier's
  larger uncertainty; in transit between configurations, a relay announces the
  straight-line prediction of its move as a Tier 3 reference of ``TRANSIT_STD_M``;
* fixed-wings localize themselves by SMACOF on every range that reached them and hand
  the result to their Kalman filter: a :class:`MeshAgent` is a
  :class:`companion.fixes.FixSource`.

Nothing here knows whether the bus underneath is Zenoh over a real radio or the SITL's
simulated channel. Time comes in as an argument.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from albatross.clock import Clock
from companion import wire
from companion.delivery import DetectionOutbox
from companion.estimator import PositionFix
from companion.localization import TIER_STD_M, Reference, RelativeLocalizer, anchor_tiers
from companion.mesh import MeshNode
from companion.ranging import RangeBook, RangeSource

__all__ = ["OwnState", "AgentStats", "MeshAgent"]

if TYPE_CHECKING:
    from companion.vision import Detection

log = logging.getLogger(__name__)

#: ``wire.Detection.vessel`` is the index of the type's letter here.
VESSEL_LETTERS = "ABCDEFG"
#: standard deviation [m] of a moving relay's announced (predicted) position
TRANSIT_STD_M = 10.0
#: No fix when this agent's own ranges to references leave its position more uncertain
#: than this [m] (e.g. only the 50 m anchor square, 900 m away: ~150 m across the bearing).
MAX_OWN_STD_M = 60.0
#: A relay announcing itself this close to where it was last ordered has arrived there.
ARRIVED_M = 15.0


def _own_reference_std(xy: np.ndarray, ranged: list[tuple[tuple[float, float], float, float]]
                       ) -> float:
    """Largest position std [m] that this agent's own ranges to references, alone, allow
    at ``xy``: ``ranged`` holds (reference xy, its std, the range's std) per ranged
    reference; the Fisher information of ranges to known points, :math:`\\sum u u^T / s^2`.
    A joint solve may look sure of a fix that only other agents' stale ranges pin down;
    beyond the mesh an aircraft has nothing else."""
    J = np.zeros((2, 2))
    for (rx, ry), ref_std, range_std in ranged:
        u = np.array([xy[0] - rx, xy[1] - ry])
        n = float(np.hypot(*u))
        if n < 1e-6:
            continue
        u /= n
        J += np.outer(u, u) / (range_std**2 + ref_std**2)
    w = np.linalg.eigvalsh(J)
    return math.inf if w[0] <= 1e-12 else 1.0 / math.sqrt(w[0])


@dataclass(frozen=True)
class OwnState:
    """What an agent knows of itself right now (from its own estimator)."""

    x: float
    y: float
    z: float
    vx: float = 0.0
    vy: float = 0.0
    pos_std: float = 5.0
    mode: int = wire.Mode.SEARCH
    armed: bool = True
    #: a fixed-wing's plan and the waypoint of it it flies towards (``wire.State``)
    plan_id: int = 0
    wp: int = 0


@dataclass
class AgentStats:
    ticks: int = 0
    fixes: int = 0
    rejected_fixes: int = 0
    #: solves dropped because its own ranges to references leave it unobservable
    unobservable_fixes: int = 0
    filter_resets: int = 0  #: fixes that restarted the filter after a run of rejections
    #: references the ranges contradicted (left out of a solve), summed over solves
    dropped_refs: int = 0
    #: Per tick: how many distinct relays were heard directly (hops = 0) in the last period.
    relays_heard: list[int] = field(default_factory=list)


class MeshAgent:
    """Ranges, states and localization of one agent on the mesh.

    Parameters
    ----------
    node : MeshNode
        This agent's mesh node (its router decides whether it forwards).
    role : wire.Role
        ANCHOR, RELAY or FIXED_WING.
    ranging : RangeSource
        This agent's own ranging radio.
    own_state : callable
        ``own_state() -> OwnState``: the agent's own estimate (or known position).
    tier1 : mapping id -> (x, y)
        Configured Tier 1 anchor positions (every agent knows them from the scenario).
    relay_ids : set of int
        Agents that are relays (candidate Tier 2/3 references).
    period_s : float
        Ranging, state and localization period.
    gate_sigma : float
        A fix further than this many standard deviations from the filter's own
        prediction is rejected (a wrong local minimum, a bad geometry)...
    max_rejected : int
        ...unless it is the ``max_rejected``-th in a row of fixes that move as the
        filter says the vehicle flies (the velocity between successive ones within
        ``max(velocity_tol_mps, half its speed)`` of the filter's) and are either
        confident (standard deviation ≤ ``reset_std_m``) or come after ``stale_s`` or
        more of dead reckoning: then the filter is the suspect (a velocity error, or
        drift through a gap in the fixes, locks every later fix out) and the fix
        restarts it (``PositionFix.reset``), its velocity from the run of fixes.
        After ``stale_s`` the filter's velocity is as suspect as its position: a run
        of fixes that move as each other (at no more than ``max_speed_mps``) will do.
    hover_ref_age_s : float
        A hovering relay's announced position stays a reference this long after it was
        last heard (one announced in transit: 1.5 periods). An aircraft at the edge of the
        mesh still ranges to relays it no longer hears; a relay in transit, or ordered
        to move since, is never a stale reference.
    on_reposition : callable, optional
        Relays: ``on_reposition(x, y, z) -> transit_s`` moves the relay when the ground
        station sends it a ``RelayReposition``; in transit it announces
        its predicted position (Tier 3).
    clock : Clock, optional
        The mesh's shared time base. Without it the ``t`` given to :meth:`tick` is
        used (in-process runs, where every agent's autopilot time is the same). With
        it (separate processes or vehicles, e.g. an :class:`~albatross.clock.EpochClock`)
        every message and every fix is stamped with ``clock.now()``.
    """

    def __init__(
        self,
        node: MeshNode,
        role: wire.Role,
        ranging: RangeSource,
        own_state: Callable[[], OwnState],
        tier1: Mapping[int, tuple[float, float]],
        relay_ids: set[int] | frozenset[int] = frozenset(),
        period_s: float = 1.0,
        gate_sigma: float = 6.0,
        max_rejected: int = 5,
        velocity_tol_mps: float = 10.0,
        reset_std_m: float = 5.0,
        stale_s: float = 10.0,
        max_speed_mps: float = 40.0,
        hover_ref_age_s: float = 60.0,
        clock: Clock | None = None,
        on_reposition: Callable[[float, float, float], float] | None = None,
    ) -> None:
        self.clock = clock
        self.on_reposition = on_reposition
        self.node = node
        self.id = node.node_id
        self.role = role
        self.ranging = ranging
        self.own_state = own_state
        self.tier1 = {int(k): (float(v[0]), float(v[1])) for k, v in tier1.items()}
        self.relay_ids = set(relay_ids)
        self.period_s = period_s
        self.gate_sigma = gate_sigma
        self.max_rejected = max_rejected
        self.velocity_tol_mps = velocity_tol_mps
        self.reset_std_m = reset_std_m
        self.stale_s = stale_s
        self.max_speed_mps = max_speed_mps
        self.hover_ref_age_s = hover_ref_age_s
        self._last_accepted_t = -math.inf
        #: consecutive rejected fixes, with the filter's velocity at each
        self._rejected: list[tuple[PositionFix, float, float]] = []
        self.book = RangeBook(max_age_s=2.5 * period_s)
        self.localizer = RelativeLocalizer()
        self.estimates: dict[int, wire.PositionEstimate] = {}
        self.tier = 1 if role == wire.Role.ANCHOR else 0
        self.stats = AgentStats()
        self._heard: dict[int, float] = {}
        self._next_tick = 0.0
        self._last_ranges_t = -math.inf
        self._fix: PositionFix | None = None
        self._transit_until = -math.inf
        self._last_t = 0.0
        node.on(wire.RangeSet, self.book.add_range_set)
        node.on(wire.RelayReposition, self._on_reposition)
        #: relay id -> (time, x, y) of the latest reposition order heard for it
        self._reposition_seen: dict[int, tuple[float, float, float]] = {}
        node.on(wire.PositionEstimate, self._on_estimate)
        node.on(None, self._on_any)
        #: detections sent and not yet acknowledged by the ground station (resent)
        self.outbox = DetectionOutbox()
        node.on(wire.DetectionAck, self._on_detection_ack)

    # -- receiving --------------------------------------------------------------------------
    def _on_estimate(self, msg: wire.PositionEstimate) -> None:
        old = self.estimates.get(msg.agent)
        if old is None or msg.t >= old.t:
            self.estimates[msg.agent] = msg

    def _on_reposition(self, msg: wire.RelayReposition) -> None:
        self._reposition_seen[msg.target] = (msg.t, msg.x, msg.y)
        if msg.target != self.id or self.on_reposition is None:
            return
        transit = self.on_reposition(msg.x, msg.y, msg.z)
        self._transit_until = self._last_t + transit
        log.info("agent %d: repositioning to (%.0f, %.0f), %.0f s", self.id, msg.x, msg.y,
                 transit)

    def send_command(self, t: float, target: int, code: wire.CommandCode,
                     params: list[float] | None = None) -> None:
        self.node.send(self.node.make(wire.Command, t=t, target=target, code=int(code),
                                      params=params or []))

    def send_detection(self, det: Detection, std_m: float = 0.0) -> None:
        """Report a vessel seen by this vehicle's camera to the ground station, again
        until it acknowledges it (:class:`~companion.delivery.DetectionOutbox`)."""
        msg = self.node.make(
            wire.Detection, t=det.t, vessel=VESSEL_LETTERS.index(det.vessel_type),
            confidence=min(max(det.confidence, 0.0), 1.0), x=det.x, y=det.y, std=std_m,
            banked=det.banked)
        self.node.send(msg)
        self.outbox.sent(msg, self.clock.now() if self.clock is not None else self._last_t)

    def _on_detection_ack(self, msg: wire.DetectionAck) -> None:
        if msg.target != self.id:
            return
        before = self.outbox.stats.recovered
        self.outbox.ack(msg.seqs)
        if self.outbox.stats.recovered > before:
            st = self.outbox.stats
            log.info("agent %d: %d detection(s) acknowledged on a resent copy "
                     "(%d of %d so far; %d waiting)", self.id, st.recovered - before,
                     st.recovered, st.sent, len(self.outbox))

    @property
    def in_transit(self) -> bool:
        return self._last_t < self._transit_until

    def _on_any(self, msg: wire.Message) -> None:
        if msg.hops == 0 and msg.sender in self.relay_ids:
            self._heard[msg.sender] = msg.t

    # -- the periodic work ------------------------------------------------------------------
    def tick(self, t: float) -> None:
        """Process the mesh; at each period, range, share, announce and localize."""
        if self.clock is not None:
            t = self.clock.now()
        self._last_t = t
        self.node.poll()
        for copy in self.outbox.resend(t, self.node.next_seq):
            self.node.send(copy)
        self.book.add_many(self.ranging.read(t))
        if t + 1e-9 < self._next_tick:
            return
        self._next_tick = t + self.period_s
        self.stats.ticks += 1
        me = self.own_state()
        self.book.set_altitude(self.id, me.z, t)
        ranges = self.book.own_range_set(self.id, self.node.next_seq(), t, me.z,
                                         since=self._last_ranges_t + 1e-9)
        self._last_ranges_t = t
        if ranges.peers:
            self.node.send(ranges)
        self._send_state(t, me)
        recent = sum(1 for tt in self._heard.values() if t - tt <= self.period_s + 1e-6)
        self.stats.relays_heard.append(recent)
        if self.role == wire.Role.ANCHOR:
            self._announce(t, me.x, me.y, me.z, np.eye(2) * TIER_STD_M[1] ** 2, tier=1)
        elif self.role == wire.Role.RELAY:
            if self.in_transit:
                # Its position is a straight-line prediction: a Tier 3 reference with
                # TRANSIT_STD_M (the fixed-wings' fixes would otherwise lose every relay
                # of the configuration being left until the next one is in place).
                std = max(TRANSIT_STD_M, me.pos_std)
                self._announce(t, me.x, me.y, me.z, np.eye(2) * std**2, tier=3)
            else:
                self._announce_relay(t, me)
        else:
            self._localize(t, me)

    def _send_state(self, t: float, me: OwnState) -> None:
        self.node.send(self.node.make(
            wire.State, t=t, role=int(self.role), mode=int(me.mode), armed=me.armed,
            x=me.x, y=me.y, z=me.z, vx=me.vx, vy=me.vy, vz=0.0, pos_std=me.pos_std,
            plan_id=me.plan_id, wp=me.wp))

    def send_state_now(self) -> None:
        """Send this agent's ``State`` at once, between periods: a change the ground
        station must hear within a budget shorter than a period plus a detection time (the
        autopilot link lost) does not wait for the next tick. The periodic States go on as
        scheduled."""
        t = self.clock.now() if self.clock is not None else self._last_t
        self._send_state(t, self.own_state())

    def _announce(self, t: float, x: float, y: float, z: float, cov: np.ndarray,
                  tier: int) -> None:
        self.node.send(self.node.make(
            wire.PositionEstimate, t=t, agent=self.id, tier=tier, x=x, y=y, z=z,
            cov_xx=float(cov[0, 0]), cov_xy=float(cov[0, 1]), cov_yy=float(cov[1, 1])))

    def _announce_relay(self, t: float, me: OwnState) -> None:
        """A hovering relay is a Tier 2 (ranges to two Tier 1 anchors) or Tier 3 anchor."""
        ids = sorted(self.book.agents() | set(self.tier1) | {self.id})
        D, _ = self.book.matrix(ids, t)
        tiers = anchor_tiers(ids, D, list(self.tier1), [self.id])
        self.tier = tiers.get(self.id, 3)
        std = max(TIER_STD_M[self.tier], me.pos_std)
        self._announce(t, me.x, me.y, me.z, np.eye(2) * std**2, tier=self.tier)

    def _references(self, t: float) -> dict[int, Reference]:
        """Tier 1 anchors and the hovering relays' announced positions.

        The agent's own prediction is deliberately not a reference (only the warm
        start): a fix pulled towards the filter's prediction would feed the filter its
        own belief back as a measurement.
        """
        refs = {a: Reference(xy, TIER_STD_M[1], 1) for a, xy in self.tier1.items()}
        for a, est in self.estimates.items():
            if a == self.id or a in refs or est.tier < 2:
                continue
            order = self._reposition_seen.get(a)
            if order is not None and order[0] > est.t:
                continue  # ordered to move since it announced itself: no reference
            age = t - est.t
            hovering = order is None or math.hypot(est.x - order[1],
                                                   est.y - order[2]) <= ARRIVED_M
            # A relay in transit is no longer where it announced itself a period ago; a
            # hovering one not heard for a while (this aircraft is beyond the relay mesh)
            # is still where it was put.
            if age > (self.hover_ref_age_s if hovering else 1.5 * self.period_s):
                continue
            std = math.sqrt(max(est.cov_xx, est.cov_yy, 1e-4))
            refs[a] = Reference((est.x, est.y), max(std, TIER_STD_M[est.tier]), est.tier)
        return refs

    def _localize(self, t: float, me: OwnState) -> None:
        refs = self._references(t)
        known = self.book.agents() | set(refs) | {self.id}
        ids = sorted(known)
        D, S = self.book.matrix(ids, t)
        k = ids.index(self.id)
        if np.isfinite(D[k]).sum() - 1 < 3:
            return  # fewer than three ranges: no fix
        for a, est in self.estimates.items():
            if a in known:
                self.book.set_altitude(a, est.z, est.t)
        for a in self.tier1:
            if a in known and a not in self.book.altitudes:
                self.book.set_altitude(a, 0.0, t)
        z = self.book.altitude_vector(ids, default=me.z)
        res = self.localizer.solve(ids, D, refs, S=S, z=z, warm={self.id: (me.x, me.y)})
        self.stats.dropped_refs += len(res.dropped_refs)
        if not res.observed[k]:
            return
        xy = res.positions[k]
        cov = res.cov[k]
        if not np.all(np.isfinite(cov)) or cov[0, 0] > 1e4 or cov[1, 1] > 1e4:
            return
        if _own_reference_std(xy, [(refs[b].xy, refs[b].std, S[k, j])
                                   for j, b in enumerate(ids)
                                   if b in refs and b not in res.dropped_refs
                                   and np.isfinite(D[k, j])]) > MAX_OWN_STD_M:
            self.stats.unobservable_fixes += 1
            return
        c = ((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1])))
        fix = self._gate(PositionFix(t, float(xy[0]), float(xy[1]), c), me)
        if fix is not None:
            self._fix = fix

    def _gate(self, fix: PositionFix, me: OwnState) -> PositionFix | None:
        """The innovation gate and the reset rule: the fix to hand the filter (possibly
        marked ``reset``), or None when it is rejected."""
        t, cov = fix.t, np.asarray(fix.cov, float)
        d = np.array([fix.x - me.x, fix.y - me.y])
        s = cov + np.eye(2) * me.pos_std**2
        if float(d @ np.linalg.solve(s, d)) > self.gate_sigma**2:
            self.stats.rejected_fixes += 1
            stale = t - self._last_accepted_t >= self.stale_s
            if max(cov[0, 0], cov[1, 1]) > self.reset_std_m**2 and not stale:
                self._rejected = []  # a vague fix against a fresh filter: no evidence
                return None
            self._rejected.append((fix, me.vx, me.vy))
            if not self._rejected_agree(stale):
                self._rejected = self._rejected[-1:]
            if len(self._rejected) < self.max_rejected:
                return None
            first = self._rejected[0][0]
            span = fix.t - first.t
            fix = PositionFix(fix.t, fix.x, fix.y, fix.cov, reset=True,
                              vx=(fix.x - first.x) / span, vy=(fix.y - first.y) / span)
            self.stats.filter_resets += 1
        self._rejected = []
        self._last_accepted_t = t
        self.stats.fixes += 1
        return fix

    def _rejected_agree(self, stale: bool) -> bool:
        """Whether the last two rejected fixes moved as the vehicle flies: as the filter
        says, or, once ``stale`` (the filter's velocity is then as suspect as its
        position), as the two rejected fixes before them did, at a speed it can fly."""
        if len(self._rejected) < 2:
            return True
        (a, _, _), (b, vx, vy) = self._rejected[-2], self._rejected[-1]
        dt = b.t - a.t
        if dt <= 0:
            return False
        ux, uy = (b.x - a.x) / dt, (b.y - a.y) / dt

        def close(wx: float, wy: float) -> bool:
            return math.hypot(ux - wx, uy - wy) <= max(self.velocity_tol_mps,
                                                       0.5 * math.hypot(wx, wy))

        if close(vx, vy):
            return True
        if not stale or math.hypot(ux, uy) > self.max_speed_mps:
            return False
        if len(self._rejected) < 3:
            return True  # the run starts here; the next pair is judged against this one
        p = self._rejected[-3][0]
        dtp = a.t - p.t
        return dtp > 0 and close((a.x - p.x) / dtp, (a.y - p.y) / dtp)

    # -- FixSource --------------------------------------------------------------------------
    def poll(self, t: float) -> PositionFix | None:
        """Tick, then hand over the newest position fix once (the estimator's source)."""
        self.tick(t)
        fix, self._fix = self._fix, None
        return fix
