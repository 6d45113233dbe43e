"""Who flies the fixed-wings: the ground station's orders to take control, and the releases.

A vehicle's companion takes control of its autopilot only when told: the station sends a
``Command ENGAGE`` to each fixed-wing given a plan when the operator starts a search, and
to one vehicle when the operator asks to engage it again (``albatross vehicle NAME
engage``); never of its own accord, not even after a release. The operator's other orders
(arm on the ground, takeoff, return, land) go out the same way. Each order carries an id
(``params[0]``) and is sent ``copies`` times, ``period_s`` apart, over the lossy mesh; the
vehicle acts on an id once, so a copy that arrives after the pilot has taken the vehicle
back does not take it again (a vehicle ignores an order without an id).

A vehicle whose companion lets go (the pilot's or the autopilot's mode change, a disarm, its
offboard switch refused or unanswered), or refuses to take control (on the ground, taking
off, landing; not ready in time), sends one ``Command RELEASED`` with the reason and the
autopilot's mode (a lost autopilot link releases nothing: the autopilot's own timeouts
act); :class:`VehicleControl` records it (:class:`~groundstation.local_wire.Release`),
drops that vehicle's copies still to send, and tells the operators.

Pure logic: messages and times come in as arguments.
"""

from __future__ import annotations

import logging
import secrets
from collections import deque
from collections.abc import Iterable, Mapping

from companion import wire
from groundstation import local_wire as op

__all__ = ["VehicleControl", "ORDER_OF_COMMAND"]

log = logging.getLogger(__name__)

#: The ``wire.CommandCode`` of each operator command (:data:`local_wire.VEHICLE_COMMANDS`).
ORDER_OF_COMMAND: dict[str, wire.CommandCode] = {
    "engage": wire.CommandCode.ENGAGE,
    "arm": wire.CommandCode.ARM,
    "takeoff": wire.CommandCode.TAKEOFF,
    "return": wire.CommandCode.RETURN,
    "land": wire.CommandCode.LAND,
}
#: Releases and answers kept for the operators.
MEMORY = 64


class VehicleControl:
    """The station's orders to vehicles (:meth:`order`, sent by :meth:`due`) and the
    vehicles' releases (:meth:`on_released`, :attr:`releases`).

    Parameters
    ----------
    names : mapping
        Vehicle name by node id.
    copies : int
        Copies of each order sent.
    period_s : float
        Station seconds between two copies.
    first_id : int or None
        The first order's id (None: random, so that a restarted station's orders are not
        taken for copies of the last one's).
    """

    def __init__(self, names: Mapping[int, str], copies: int = 3, period_s: float = 2.0,
                 first_id: int | None = None) -> None:
        self.names = names
        self.copies = copies
        self.period_s = period_s
        self._next_id = first_id if first_id is not None else 1 + secrets.randbits(30)
        #: (target, code, order id, copies left, next due time), in the order given
        self._out: list[list] = []
        #: the latest releases heard, and how many were heard in all
        self.releases: deque[op.Release] = deque(maxlen=MEMORY)
        self.released = 0
        self.answers: deque[op.CommandAnswer] = deque(maxlen=MEMORY)

    def order(self, targets: Iterable[int], code: wire.CommandCode, t: float) -> int:
        """Send ``code`` to each of ``targets`` from station time ``t`` on; the order's id.
        A newer order of the same code to a vehicle replaces the copies of an older one."""
        oid = self._next_id
        self._next_id = self._next_id % wire.MAX_CUSTOM_MODE + 1
        targets = list(targets)
        self._out = [o for o in self._out if not (o[1] == code and o[0] in targets)]
        self._out += [[fid, code, oid, self.copies, t] for fid in targets]
        if targets:
            log.info("%s to %s (order %d)", code.name, ", ".join(
                self.names.get(f, str(f)) for f in targets), oid)
        return oid

    def due(self, t: float) -> list[dict]:
        """The ``wire.Command`` fields of the copies due at station time ``t``."""
        out = []
        for o in self._out:
            fid, code, oid, left, when = o
            if left > 0 and t + 1e-9 >= when:
                out.append({"target": fid, "code": int(code), "params": [float(oid)]})
                o[3], o[4] = left - 1, t + self.period_s
        self._out = [o for o in self._out if o[3] > 0]
        return out

    def pending(self, fid: int) -> list[wire.CommandCode]:
        """The codes of the orders to ``fid`` with copies still to send."""
        return [o[1] for o in self._out if o[0] == fid]

    def on_released(self, msg: wire.Command, t: float) -> op.Release:
        """A vehicle's ``Command RELEASED``, heard at station time ``t``: recorded, and its
        ENGAGE copies still to send dropped (the pilot has it now)."""
        reason, custom_mode = int(msg.params[0]), int(msg.params[1])
        name = self.names.get(msg.sender, str(msg.sender))
        rel = op.Release(name, msg.sender, max(t, 0.0), msg.t,
                         wire.ReleaseReason(reason).name.lower(), custom_mode)
        self.releases.append(rel)
        self.released += 1
        self._out = [o for o in self._out
                     if not (o[0] == msg.sender and o[1] == wire.CommandCode.ENGAGE)]
        log.warning("%s released control at t=%.1f s: %s (autopilot mode %d); not engaged "
                    "again until the operator asks", name, t, rel.reason, custom_mode)
        return rel

    def answer(self, request_id: str, ok: bool, message: str) -> op.CommandAnswer:
        a = op.CommandAnswer(request_id, ok, message)
        self.answers.append(a)
        return a

    def answered(self, request_id: str) -> op.CommandAnswer | None:
        return next((a for a in self.answers if a.request_id == request_id), None)

    def status(self, t: float) -> op.ControlStatus:
        return op.ControlStatus(op.OPERATOR_VERSION, max(t, 0.0), list(self.releases),
                                list(self.answers))
