"""Relay supervision at the ground station (pure logic, fed by mesh messages).

:class:`RelaySupervisor` implements the repositioning of SPEC §5/§7: each fixed-wing
signals (``Command REQUEST_RELAY_CONFIG``) when it has almost finished the first half;
once every fixed-wing has, the relays are told to take up the second configuration.
:class:`RelayOrders` keeps the current plan's supervisor and repeats each order it gives
(``wire.RelayReposition`` has no acknowledgement, and the radio may lose one).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from companion import wire
from groundstation.relays import RepositionCommand

__all__ = ["RelayOrder", "RelaySupervisor", "RelayOrders"]


@dataclass(frozen=True)
class RelayOrder:
    target: int  #: relay mesh id
    config: int
    x: float
    y: float
    z: float


@dataclass
class RelaySupervisor:
    command: RepositionCommand
    fixed_wings: Iterable[int]
    node_ids: Mapping[str, int]
    requested: set[int] = field(default_factory=set)
    issued_at: float | None = None

    def __post_init__(self) -> None:
        self.fixed_wings = frozenset(self.fixed_wings)

    def on_command(self, msg: wire.Command, t: float) -> list[RelayOrder]:
        """Take in a fixed-wing's request; the orders to send once all have asked."""
        if msg.code != wire.CommandCode.REQUEST_RELAY_CONFIG or self.issued_at is not None:
            return []
        if msg.params and int(msg.params[0]) != self.command.config_half:
            return []
        if msg.sender in self.fixed_wings:
            self.requested.add(msg.sender)
        if self.requested < self.fixed_wings:  # type: ignore[operator]
            return []
        return self.issue(t)

    def issue(self, t: float) -> list[RelayOrder]:
        """The orders of the second configuration, now (once; later calls: none)."""
        if self.issued_at is not None:
            return []
        self.issued_at = t
        return [RelayOrder(self.node_ids[m.id], self.command.config_half, m.x, m.y, m.z)
                for m in self.command.moves]


@dataclass
class _Repeat:
    fields: dict  #: the ``wire.RelayReposition`` field set
    copies: int = 0  #: sent so far
    last_t: float = -math.inf


class RelayOrders:
    """The relay repositioning of the current plan (:attr:`supervisor`; None before the
    first plan) and its orders, each sent ``repeats`` times ``every_s`` apart.

    A plan made before the relays have moved brings a new supervisor, waiting for the
    fixed-wings of that plan that fly a first half; once they have moved, later plans
    keep them where they are.
    """

    def __init__(self, command: RepositionCommand, node_ids: Mapping[str, int],
                 repeats: int = 3, every_s: float = 5.0) -> None:
        self.command = command
        self.node_ids = node_ids
        self.repeats = repeats
        self.every_s = every_s
        self.supervisor: RelaySupervisor | None = None
        self._repeats: list[_Repeat] = []

    def new_plan(self, asking: list[int], t: float) -> None:
        """A plan sent at ``t`` whose fixed-wings ``asking`` will ask for the move (with
        none, no one will: the relays move at once)."""
        if self.supervisor is not None and self.supervisor.issued_at is not None:
            return
        self.supervisor = RelaySupervisor(self.command, asking, self.node_ids)
        if not asking:  # no first half to fly (an informed map with nothing near)
            self._order(self.supervisor.issue(t))

    def on_command(self, msg: wire.Command, t: float) -> None:
        """Take a fixed-wing's command (a relay request, or any other: ignored)."""
        if self.supervisor is None:
            return  # no plan yet: nothing to reposition for
        self._order(self.supervisor.on_command(msg, t))

    def stop_waiting_for(self, fid: int, t: float) -> None:
        """Fixed-wing ``fid`` is lost: the move no longer waits for its request (at ``t``
        the relays move if every other has asked, or none is left to ask)."""
        sup = self.supervisor
        if sup is None or sup.issued_at is not None or fid not in sup.fixed_wings:
            return
        sup.fixed_wings = frozenset(sup.fixed_wings) - {fid}
        if sup.requested >= sup.fixed_wings:  # type: ignore[operator]
            self._order(sup.issue(t))

    def wait_for(self, fid: int) -> None:
        """Fixed-wing ``fid``, lost and back with its plan, is waited for again (the move has
        not gone yet)."""
        sup = self.supervisor
        if sup is not None and sup.issued_at is None:
            sup.fixed_wings = frozenset(sup.fixed_wings) | {fid}

    def order_config(self, orders: list[tuple[int, int, float, float, float]]) -> None:
        """Send these orders now, each ``(relay id, config, x, y, z)`` (relays re-placed
        after one is lost)."""
        self._order([RelayOrder(*o) for o in orders])

    def restart(self, orders: list[tuple[int, int, float, float, float]]) -> None:
        """A new round of the search: the relays that moved are sent back, each order
        ``(relay id, config, x, y, z)`` (orders of the round before are not repeated any
        more), and the next plan brings a new supervisor for the move to the far half."""
        self.supervisor = None
        self._repeats = []
        self.order_config(orders)

    def set_command(self, command: RepositionCommand) -> None:
        """The move to the far half is ``command`` from now on (the relays left after a
        loss), for the current plan's supervisor too if it has not moved them yet."""
        self.command = command
        if self.supervisor is not None and self.supervisor.issued_at is None:
            self.supervisor.command = command

    def due(self, t: float) -> list[dict]:
        """The ``wire.RelayReposition`` field sets to send at ``t``."""
        out = []
        for r in self._repeats:
            if t - r.last_t >= self.every_s:
                out.append(r.fields)
                r.copies, r.last_t = r.copies + 1, t
        self._repeats = [r for r in self._repeats if r.copies < self.repeats]
        return out

    def _order(self, orders: list[RelayOrder]) -> None:
        self._repeats.extend(_Repeat({"target": o.target, "config": o.config, "x": o.x,
                                      "y": o.y, "z": o.z}) for o in orders)
