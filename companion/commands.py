"""COMMAND_LONG with its COMMAND_ACK checked.

A command is sent, then re-sent (``confirmation`` counting up, as the MAVLink command
protocol asks) while no COMMAND_ACK for it arrives within ``timeout_s`` on the link's clock,
``tries`` times in all. The result -- the ACK's, or :data:`TIMEOUT` -- goes to the
caller's callback; a refused or timed-out command is logged once, naming the command, its
parameters and the result, so a pilot reading the log sees why the companion did not do
what it was told.

A COMMAND_ACK names only the command id, not which request it answers: two commands of the
same id (SET_MESSAGE_INTERVAL for several streams) are therefore sent one after the other,
each when the previous one is answered.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from albatross.clock import Clock
from companion.mavio import MavEndpoint, mavlink2

__all__ = ["TIMEOUT", "CommandSender", "command_name", "result_name"]

log = logging.getLogger(__name__)
M = mavlink2

#: The result handed to callbacks when no ACK came after every try.
TIMEOUT = -1
#: How long an IN_PROGRESS answer extends the wait for the final one [s].
IN_PROGRESS_WAIT_S = 10.0


def command_name(command: int) -> str:
    """``DO_SET_MODE`` for 176 (MAV_CMD_ dropped); the number for unknown ids."""
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"MAV_CMD({command})"


def result_name(result: int) -> str:
    if result == TIMEOUT:
        return "TIMEOUT (no COMMAND_ACK)"
    entry = M.enums["MAV_RESULT"].get(result)
    return (entry.name.removeprefix("MAV_RESULT_") if entry is not None
            else f"MAV_RESULT({result})")


def _fmt_params(params: Sequence[float]) -> str:
    shown = list(params)
    while shown and (shown[-1] == 0.0):
        shown.pop()
    return ", ".join("nan" if math.isnan(p) else f"{p:g}" for p in shown)


@dataclass
class _Pending:
    command: int
    params: tuple[float, ...]
    on_result: Callable[[int], None] | None
    quiet: tuple[int, ...]  #: results not worth a log line for this caller
    max_tries: int = 1
    tries: int = 0
    deadline: float = -math.inf
    in_progress: bool = False
    sent_at: list[float] = field(default_factory=list)


class CommandSender:
    """COMMAND_LONG out, COMMAND_ACK in, bounded retries (see the module docstring)."""

    def __init__(self, endpoint: MavEndpoint, clock: Clock, target_system: int,
                 target_component: int = 1, timeout_s: float = 1.0, tries: int = 3,
                 name: str = "companion") -> None:
        if timeout_s <= 0 or tries < 1:
            raise ValueError("a command needs a positive timeout and at least one try")
        self.endpoint = endpoint
        self.clock = clock
        self.target_system = target_system
        self.target_component = target_component
        self.timeout_s = timeout_s
        self.tries = tries
        self.name = name
        #: Every finished command: (time, command, result).
        self.log: list[tuple[float, int, int]] = []
        self._active: dict[int, _Pending] = {}
        self._queued: dict[int, deque[_Pending]] = {}

    # -- sending -----------------------------------------------------------------------
    def send(self, command: int, params: Sequence[float] = (), *,
             on_result: Callable[[int], None] | None = None,
             quiet: Sequence[int] = (), tries: int | None = None) -> None:
        """Send ``command`` now, or when the previous one of the same id is answered.

        ``on_result(result)`` is called once with the ACK's MAV_RESULT or :data:`TIMEOUT`.
        ``quiet``: results the caller handles itself (a stream request it falls back from)
        and that need no refusal line in the log. ``tries``: this command's tries instead
        of the sender's (1: never re-sent, for a command whose re-send could undo what
        someone else did meanwhile)."""
        p = tuple(float(x) for x in params)
        if len(p) > 7:
            raise ValueError(f"{command_name(command)}: a COMMAND_LONG has 7 parameters")
        p = p + (0.0,) * (7 - len(p))
        if tries is not None and tries < 1:
            raise ValueError(f"{command_name(command)}: at least one try")
        pending = _Pending(command, p, on_result, tuple(quiet),
                           max_tries=self.tries if tries is None else tries)
        if command in self._active:
            self._queued.setdefault(command, deque()).append(pending)
            return
        self._start(pending)

    def busy(self, command: int) -> bool:
        """Whether a ``command`` is waiting for its ACK or queued behind one."""
        return command in self._active or bool(self._queued.get(command))

    def cancel(self, command: int) -> None:
        """Forget every ``command`` not yet answered: none of them is re-sent (a late ACK
        is then ignored). Callbacks are not called."""
        self._active.pop(command, None)
        self._queued.pop(command, None)

    def _start(self, pending: _Pending) -> None:
        self._active[pending.command] = pending
        self._transmit(pending)

    def _transmit(self, pending: _Pending) -> None:
        now = self.clock.now()
        self.endpoint.send(M.MAVLink_command_long_message(
            self.target_system, self.target_component, pending.command,
            min(pending.tries, 255), *pending.params))
        pending.tries += 1
        pending.sent_at.append(now)
        pending.deadline = now + self.timeout_s

    # -- receiving -----------------------------------------------------------------------
    def handle(self, msg: Any) -> bool:
        """Take a COMMAND_ACK if it answers one of ours; True if it did."""
        if (msg.get_type() != "COMMAND_ACK" or msg.get_srcSystem() != self.target_system
                or msg.get_srcComponent() != self.target_component):
            return False
        # An ACK addressed to another client sharing the link (a GCS, MAVSDK; another
        # component of our own system) is not ours. Both autopilots fill both fields with
        # the requester's ids; 0 is an old sender's "anyone".
        mav = self.endpoint.mav
        if (getattr(msg, "target_system", 0) not in (0, mav.srcSystem)
                or getattr(msg, "target_component", 0) not in (0, mav.srcComponent)):
            return False
        pending = self._active.get(msg.command)
        if pending is None:
            return False
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            pending.in_progress = True
            pending.deadline = self.clock.now() + IN_PROGRESS_WAIT_S
            return True
        self._finish(pending, int(msg.result))
        return True

    def service(self) -> None:
        """Re-send what timed out; give up after ``tries``."""
        now = self.clock.now()
        for pending in list(self._active.values()):
            if now < pending.deadline:
                continue
            if pending.in_progress or pending.tries >= pending.max_tries:
                self._finish(pending, TIMEOUT)
            else:
                self._transmit(pending)

    def _finish(self, pending: _Pending, result: int) -> None:
        now = self.clock.now()
        self._active.pop(pending.command, None)
        self.log.append((now, pending.command, result))
        if result != M.MAV_RESULT_ACCEPTED and result not in pending.quiet:
            log.warning("%s: %s(%s) refused: %s (after %d %s)", self.name,
                        command_name(pending.command), _fmt_params(pending.params),
                        result_name(result), pending.tries,
                        "try" if pending.tries == 1 else "tries")
        queue = self._queued.get(pending.command)
        if queue:
            self._start(queue.popleft())
        if pending.on_result is not None:
            pending.on_result(result)
