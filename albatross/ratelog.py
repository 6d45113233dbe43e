"""Rate-limited rejection lines and per-reason drop counters for receive loops.

A receiver must log what it drops (an operator has to see that something is wrong), but a
flood of bad messages must not turn into a flood of log lines: that would cost the loop
more than the messages themselves, and bury the one line that matters. :class:`DropLog`
counts every drop by reason and writes at most one line per ``every_s`` seconds per
reason, saying how many were dropped since its last line.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

__all__ = ["DropLog", "MAX_REASONS"]

#: Distinct reasons kept per counter: a reason string derived from received data could
#: otherwise grow the table without bound; the rest count under ``"other"``.
MAX_REASONS = 64


class DropLog:
    """Per-reason counters of dropped inputs, with one rate-limited log line per reason.

    Parameters
    ----------
    logger : logging.Logger
        Where the lines go (the receiver's own module logger).
    what : str
        What is dropped, for the line (``"mesh message"``, ``"radio frame"``).
    every_s : float
        At most one line per reason this often (wall clock: the log is read by people).
    clock : callable, optional
        Monotonic seconds (a test hook).
    """

    def __init__(self, logger: logging.Logger, what: str, every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.logger = logger
        self.what = what
        self.every_s = every_s
        self._clock = clock
        #: reason -> inputs dropped for it since the start
        self.counts: dict[str, int] = {}
        self._last_line: dict[str, float] = {}
        self._since_line: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def drop(self, reason: str, detail: object = "", where: str = "") -> None:
        """Count one input dropped for ``reason`` (a short fixed phrase) and log it if
        this reason's last line is older than ``every_s``; ``detail`` (the error, the key)
        is formatted only when a line is written; ``where`` (a key, a peer) follows
        ``what`` in it."""
        counts = self.counts
        if reason not in counts and len(counts) >= MAX_REASONS:
            reason = "other"
        counts[reason] = counts.get(reason, 0) + 1
        self._since_line[reason] = self._since_line.get(reason, 0) + 1
        now = self._clock()
        last = self._last_line.get(reason)
        if last is not None and now - last < self.every_s:
            return
        n = self._since_line[reason]
        self._last_line[reason] = now
        self._since_line[reason] = 0
        if self.logger.isEnabledFor(logging.WARNING):
            more = f" ({n} since the last line, {counts[reason]} in all)" if n > 1 else ""
            text = str(detail)
            if not text.startswith(reason):
                text = f"{reason}: {text}" if text else reason
            self.logger.warning("dropped %s%s: %s%s", self.what, f" on {where}" if where else "",
                                text, more)

    def summary(self) -> str:
        """``reason=count`` pairs, most frequent first ('' when nothing was dropped)."""
        return ", ".join(f"{k}={v}" for k, v in
                         sorted(self.counts.items(), key=lambda kv: (-kv[1], kv[0])))
