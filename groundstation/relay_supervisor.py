"""Mission supervision at the ground station (pure logic, fed by mesh messages).

:class:`RelaySupervisor` implements the repositioning of SPEC §5/§7: each fixed-wing
signals (``Command REQUEST_RELAY_CONFIG``) when it has almost finished the first half;
once every fixed-wing has, the relays are told to take up the second configuration.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from companion import wire
from groundstation.relays import RepositionCommand

__all__ = ["RelayOrder", "RelaySupervisor"]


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
