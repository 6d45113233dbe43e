"""What the ground station knows of the vehicles from their heartbeats (``wire.State``).

* :class:`VehicleViews`: each vehicle's latest State, as the operator sees it
  (:class:`groundstation.local_wire.VehicleView`), and when it arrived by the station's
  clock (a vehicle's clock need not be the station's);
* :class:`FlightTracker`: how far each fixed-wing of the current plan has got with it
  (:class:`FlightState`), and when the last of them was done.

Pure logic: messages and times come in as arguments.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from enum import Enum

from companion import wire
from groundstation import local_wire as op
from groundstation.patterns import Pose

__all__ = ["VehicleViews", "FlightState", "FlightTracker"]

log = logging.getLogger(__name__)


class VehicleViews:
    """Each vehicle's latest State (:attr:`views`, by node id) and its arrival time."""

    def __init__(self, names: Mapping[int, str]) -> None:
        self.names = names
        self.views: dict[int, op.VehicleView] = {}
        #: per vehicle, its latest State and the station's time at its arrival
        self.heard: dict[int, tuple[wire.State, float]] = {}

    def on_state(self, msg: wire.State, t: float) -> bool:
        """Take a State arriving at station time ``t``; False for one older than the latest
        (it arrived late: ignored)."""
        old = self.views.get(msg.sender)
        if old is not None and msg.t < old.t:
            return False
        name = self.names.get(msg.sender, str(msg.sender))
        self.views[msg.sender] = op.VehicleView(
            name, msg.sender, msg.role, msg.mode, msg.t, msg.x, msg.y, msg.z, msg.pos_std,
            (old.heard if old else 0) + 1)
        self.heard[msg.sender] = (msg, t)
        return True

    def clocks_at(self, t: float) -> dict[int, float]:
        """Station time ``t`` by each vehicle's clock, as its latest State showed on
        arrival (its clock minus the station's)."""
        return {i: t + m.t - t_arr for i, (m, t_arr) in self.heard.items()}

    def poses(self, ids: Sequence[int], homes: Sequence[Pose]) -> list[Pose] | None:
        """The poses of vehicles ``ids`` from their latest States (``homes`` for one not
        heard, or flying slower than 1 m/s); None if none of them is heard."""
        if not any(i in self.heard for i in ids):
            return None
        out = []
        for i, home in zip(ids, homes, strict=True):
            m = self.heard[i][0] if i in self.heard else None
            fast = m is not None and math.hypot(m.vx, m.vy) >= 1.0
            out.append(Pose.make(m.x, m.y, m.vx, m.vy) if fast and m is not None else home)
        return out


class FlightState(Enum):
    """A fixed-wing's progress through the station's current plan."""

    SENT = "sent"  #: sent, not yet seen flying it
    FLYING = "flying"  #: it acknowledged the plan, and a State says SEARCH
    DONE = "done"  #: a State says LOITER after that: at its route's end


class FlightTracker:
    """The current plan's flying fixed-wings (:attr:`states`, by node id) and when the last
    of them was done (:attr:`flown_t`, station time; None until then)."""

    def __init__(self, names: Mapping[int, str]) -> None:
        self.names = names
        self.states: dict[int, FlightState] = {}
        self.flown_t: float | None = None

    def start(self, fids: Iterable[int]) -> None:
        """A new plan, flown by ``fids``."""
        self.states = {fid: FlightState.SENT for fid in fids}
        self.flown_t = None

    def clear(self) -> None:
        self.states, self.flown_t = {}, None

    def on_state(self, msg: wire.State, acked: bool, t: float, at_end: bool = True,
                 flown: bool = False) -> None:
        """Note a fixed-wing's progress from its State at station time ``t``; ``acked``:
        it has acknowledged its plan (a State saying SEARCH may be of an older one);
        ``at_end``: it is at its route's end (a LOITER elsewhere, a pilot's hold, is not
        the plan flown); ``flown``: it has said it flew the plan to its end (wherever it
        loiters now: over the base, the station lost on the way; a State saying so while it
        flies counts for nothing, none flying says so)."""
        state = self.states.get(msg.sender)
        flown = flown and msg.mode not in (wire.Mode.SEARCH, wire.Mode.TRANSIT)
        if state is FlightState.SENT and acked and (msg.mode == wire.Mode.SEARCH or flown):
            self.states[msg.sender] = state = FlightState.FLYING
        if state is FlightState.FLYING and (flown or (msg.mode == wire.Mode.LOITER
                                                      and at_end)):
            self.states[msg.sender] = FlightState.DONE
            log.info("%s has flown its plan", self.names.get(msg.sender, str(msg.sender)))
            if all(v is FlightState.DONE for v in self.states.values()):
                self.flown_t = t
