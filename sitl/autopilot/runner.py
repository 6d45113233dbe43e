"""Runners: how shims and companions are driven in time.

* :class:`InProcessFleet` -- shims and companions in one process, joined by in-memory
  MAVLink byte pipes (real MAVLink 2 encode/decode), one :class:`SimClock` for all:
  bit-for-bit repeatable from the seeds.
* :func:`run_shim` -- one shim over real transports, ``lockstep`` (physics advances only
  once the companion has answered the current step) or ``realtime`` (paced to the wall
  clock), routing between its channels as the autopilot does (:mod:`sitl.autopilot.routing`).

The companion is a component of the vehicle: the autopilot's system id, component 191
(MAV_COMP_ID_ONBOARD_COMPUTER), as ``albatross companion`` speaks.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from albatross.clock import Clock, SimClock, WallClock
from companion.mavio import COMPANION_COMPONENT_ID, MavEndpoint, TlogWriter, memory_pipe
from sitl.autopilot.routing import Router
from sitl.autopilot.shim import AutopilotShim

__all__ = ["CompanionLike", "FleetMember", "InProcessFleet", "run_stepped", "run_shim"]

log = logging.getLogger(__name__)


class CompanionLike(Protocol):
    t: float

    def process(self, msgs: Sequence[Any]) -> None: ...


@dataclass
class FleetMember:
    shim: AutopilotShim
    shim_ep: MavEndpoint
    companion_ep: MavEndpoint
    companion: CompanionLike | None = None
    #: While True the companion's output is discarded (simulates a silent companion).
    mute_companion: bool = False
    #: While True the shim's output is discarded (simulates a silent autopilot).
    mute_shim: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class InProcessFleet:
    """Shims and companions stepped together on one simulated clock."""

    def __init__(self, clock: SimClock | None = None) -> None:
        self.clock = clock or SimClock()
        self.members: list[FleetMember] = []

    def add(self, shim: AutopilotShim, companion_system_id: int | None = None,
            tlog: TlogWriter | None = None) -> FleetMember:
        """A shim and its companion's endpoint (``companion_system_id`` None: the
        autopilot's own, as a real companion has it)."""
        a, b = memory_pipe()
        sysid = shim.config.system_id if companion_system_id is None else companion_system_id
        shim_ep = MavEndpoint(a, shim.config.system_id, 1, name=f"{shim.config.vehicle_id}/shim")
        comp_ep = MavEndpoint(b, sysid, COMPANION_COMPONENT_ID, tlog=tlog,
                              time_source=self.clock.now,
                              name=f"{shim.config.vehicle_id}/companion")
        m = FleetMember(shim, shim_ep, comp_ep)
        self.members.append(m)
        return m

    def step(self) -> None:
        """Advance every vehicle that is due: sensors out, companion answers, physics.

        Vehicles may run at different rates (fixed-wings at 25 Hz, hovering relays
        slower); each is stepped when its own time is the earliest of the fleet, and the
        clock then reads the time every vehicle has reached.
        """
        t_due = min(m.shim.t for m in self.members)
        for m in self.members:
            if m.shim.t > t_due + 1e-9:
                continue
            for msg in m.shim.outgoing(m.shim_ep.rx_errors):
                if not m.mute_shim:
                    m.shim_ep.send(msg)
            msgs = m.companion_ep.poll()
            if m.companion is not None:
                m.companion.process(msgs)
                if m.mute_companion:
                    m.shim_ep.transport.recv()  # the companion's words are lost
            for msg in m.shim_ep.poll():
                for reply in m.shim.handle(msg):
                    if not m.mute_shim:
                        m.shim_ep.send(reply)
            m.shim.advance()
        self.clock.set(min(m.shim.t for m in self.members))

    def run(self, duration: float, until: Callable[[], bool] | None = None,
            on_step: Callable[[float], None] | None = None) -> None:
        run_stepped(self.step, self.clock, duration, until, on_step)


def run_stepped(step: Callable[[], None], clock: Clock, duration: float,
                until: Callable[[], bool] | None = None,
                on_step: Callable[[float], None] | None = None) -> None:
    """Call ``step`` until ``clock`` reaches ``duration`` or ``until()`` holds."""
    while clock.now() < duration - 1e-9:
        step()
        if on_step is not None:
            on_step(clock.now())
        if until is not None and until():
            break


def run_shim(
    shim: AutopilotShim,
    endpoints: Sequence[MavEndpoint],
    mode: Literal["lockstep", "realtime"] = "realtime",
    duration: float = float("inf"),
    lockstep_grace_s: float = 1.0,
    resend_s: float = 0.25,
    clock: Clock | None = None,
    on_step: Callable[[AutopilotShim], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    speedup: float = 1.0,
    router: Router | None = None,
) -> None:
    """Drive one shim over real transports until ``duration`` of simulated time.

    Endpoint i is the shim's MAVLink channel i (its own stream rates, as a serial port
    of a real autopilot); endpoint 0 is the companion's.

    Lockstep: after sending step k's messages the shim waits only if an ATTITUDE went out
    on channel 0 in that step (the step's streams and drops decide), until the companion
    (on any endpoint) acknowledges it: NAMED_VALUE_INT "LOCKSTEP" or a target stamped
    with that ATTITUDE's ``time_boot_ms``. It resends the step's ATTITUDE/IMU/HEARTBEAT
    every ``resend_s`` wall seconds (lost datagrams, late start). Once the companion has
    been heard on endpoint 0, ``lockstep_grace_s`` wall seconds without an acknowledgement
    let the shim run on without it (a companion that died, or one that heartbeats but does
    not step), so the autopilot's own timeouts (GUIDED, offboard loss) still happen; an
    acknowledgement of any recent ATTITUDE brings the lockstep back.

    Realtime: paced to the wall clock, ``speedup`` simulated seconds per wall second
    (stock ground stations run against it in wall time at 1).

    What one channel receives that is for another (a ground station's heartbeat, the
    companion's broadcasts, a command for the companion's component) goes out on that
    other channel as the personality routes (:class:`~sitl.autopilot.routing.Router`;
    ``router`` None: a new one for the shim).
    """
    if speedup <= 0:
        raise ValueError(f"speedup must be positive, not {speedup}")
    if router is None:
        router = Router(shim.pers.name if shim.is_plane else "ardupilot",
                        shim.config.system_id,
                        forwarding=lambda c: bool(shim.params.get(f"MAV_{c}_FORWARD", 0)))
    wall = clock or WallClock()
    heard = False
    free_running = False
    acks_seen = shim.ack_count
    while shim.t < duration - 1e-9:
        if should_stop is not None and should_stop():
            break
        rx_errors = sum(ep.rx_errors for ep in endpoints)
        step_msgs = [shim.outgoing(rx_errors, i) for i in range(len(endpoints))]
        for ep, msgs in zip(endpoints, step_msgs, strict=True):
            ep.send_batch(msgs)
        if mode == "lockstep":
            t_wait = wall.now()
            t_last_send = t_wait
            while True:
                if should_stop is not None and should_stop():
                    return
                if _service(shim, endpoints, router) and not heard:
                    log.info("%s: companion connected", shim.config.vehicle_id)
                    heard = True
                if shim.ack_count != acks_seen:  # the companion acknowledges: it keeps up
                    acks_seen = shim.ack_count
                    t_wait = wall.now()
                    if free_running:
                        log.warning("%s: companion back, lockstep resumed",
                                    shim.config.vehicle_id)
                        free_running = False
                if not shim.awaiting_ack or free_running:
                    break
                now = wall.now()
                if heard and now - t_wait > lockstep_grace_s:
                    log.warning("%s: no acknowledgement from the companion for %.1f s wall, "
                                "running on without it", shim.config.vehicle_id, now - t_wait)
                    free_running = True
                    break
                if now - t_last_send > resend_s:
                    for ep, msgs in zip(endpoints, step_msgs, strict=True):
                        ep.send_batch([m for m in msgs if m.get_type() in _RESENT])
                    t_last_send = now
                endpoints[0].transport.wait(0.02)
        else:
            _service(shim, endpoints, router)
            wall.sleep_until((shim.t + shim.period) / speedup)
        shim.advance()
        if on_step is not None:
            on_step(shim)


_RESENT = ("ATTITUDE", "HIGHRES_IMU", "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "HEARTBEAT")


def _service(shim: AutopilotShim, endpoints: Sequence[MavEndpoint], router: Router) -> bool:
    """Handle what arrived on every endpoint, routing it on as the autopilot would; True
    if the companion's (the first) spoke."""
    got = False
    n = len(endpoints)
    for i, ep in enumerate(endpoints):
        for msg in ep.poll():
            got = got or i == 0
            local, out = router.route(msg, i, n)
            for j in out:
                endpoints[j].forward(msg)
            if local:
                for reply in shim.handle(msg, i):
                    ep.send(reply)
    return got
