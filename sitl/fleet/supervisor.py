"""`fleet up` watches its processes: a crashed companion is started again, within bounds.

What a systemd unit does on a vehicle (``deploy/systemd/albatross-companion.service``:
``Restart=on-failure``, ``RestartPreventExitStatus=2``, ``StartLimitBurst``), the SITL
launcher does for its children, so that a companion killed in the fleet comes back the way
it would on hardware and the station's loss handling is exercised end to end:

* **Which exits restart.** A companion that dies of a signal other than the clean ones
  (SIGKILL, SIGSEGV, SIGABRT: a crash, ``kill -9``, the OOM killer) or exits non-zero is
  started again with its own command line, appending to its own log. Exit 0 and the signals
  systemd counts as clean (SIGTERM, SIGINT, SIGHUP, SIGPIPE: someone stopped it) are left
  alone, and so is **exit 2**, the project's usage or configuration error: restarting cannot
  mend a bad option or file, and a restart loop would only hide the line that says so.
* **Which processes.** Companions only. A restarted shim would start its physics again at
  the runway, airborne, with a new clock; a restarted world would restart the fleet's
  clock under every shim; a restarted station forgets its search. Each of those is left
  down, ``fleet status`` says why, and the fleet goes on as far as it can (the world stops
  waiting for a silent shim, :class:`~sitl.fleet.lockstep.LockstepMaster`).
* **Bounds.** At most ``max_restarts`` restarts of one process within ``window_s`` wall
  seconds, each after a delay that doubles from ``first_delay_s`` (1, 2, 4 s: a process
  that dies at once is not spun), like ``StartLimitIntervalSec``/``StartLimitBurst``. Past
  that the process stays down, with the reason in ``fleet status``.

A dead companion holds nobody's clock: its shim waits ``--lockstep-grace`` wall seconds for
the acknowledgement, then flies on without it (:func:`sitl.autopilot.runner.run_shim`), so
the world's ticks go on; the restarted companion acknowledges again and the lockstep
resumes. It takes no control by itself: like any companion started with ``--await-plan`` it
flies nothing until the ground station gives it a plan and orders it to engage.

:class:`Supervisor` is the policy over :class:`subprocess.Popen` children, with the clock
and the spawner passed in (the tests drive it with short-lived commands and a fake clock).
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from sitl.fleet import processes as P
from sitl.fleet.manifest import ProcSpec

__all__ = ["RestartPolicy", "Supervisor", "CONFIG_ERROR_EXIT", "describe_exit"]

#: The exit status of a usage or configuration error (``albatross.cli.main``): never restarted.
CONFIG_ERROR_EXIT = 2
#: Signals after which systemd's ``Restart=on-failure`` does not restart: someone stopped it.
CLEAN_SIGNALS = frozenset({signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGPIPE})


@dataclass(frozen=True)
class RestartPolicy:
    """Which processes are restarted, how often and after how long (module docstring)."""

    kinds: frozenset[str] = frozenset({"companion"})
    max_restarts: int = 3
    window_s: float = 60.0
    first_delay_s: float = 1.0
    max_delay_s: float = 8.0

    def delay(self, recent: int) -> float:
        """The wait before the next restart, ``recent`` restarts already in the window."""
        return min(self.first_delay_s * 2.0 ** recent, self.max_delay_s)


def describe_exit(code: int) -> str:
    """A Popen return code as a person reads it: ``exit 2``, ``killed by SIGKILL``."""
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


def _failed(code: int) -> bool:
    """Whether ``Restart=on-failure`` would restart after ``code``."""
    if code == 0:
        return False
    if code < 0:
        return -code not in CLEAN_SIGNALS
    return True


@dataclass
class _Watch:
    spec: ProcSpec
    proc: subprocess.Popen | None
    restarts_at: list[float] = field(default_factory=list)  #: wall times, within the window
    due: float | None = None  #: when the pending restart is due


class Supervisor:
    """Watch ``procs`` (each spec with its running child) and restart as ``policy`` says.

    Parameters
    ----------
    procs : iterable of (ProcSpec, Popen)
        The fleet's processes; each spec's ``state``, ``restarts``, ``exit_code`` and
        ``reason`` are kept up to date (what ``fleet status`` shows), and its ``pid`` and
        ``start_ticks`` follow a restart.
    spawn : callable
        Starts a spec again (``fleet up``: :func:`sitl.fleet.processes.spawn` of its argv,
        appending to its log) and returns the child.
    clock : callable
        Wall seconds (monotonic).
    on_event : callable
        Hears one line per exit, restart and give-up (the launcher prints and logs it).
    """

    def __init__(self, procs: Iterable[tuple[ProcSpec, subprocess.Popen]],
                 spawn: Callable[[ProcSpec], subprocess.Popen],
                 clock: Callable[[], float],
                 policy: RestartPolicy | None = None,
                 on_event: Callable[[str], None] = lambda _: None) -> None:
        self.policy = policy or RestartPolicy()
        self.spawn = spawn
        self.clock = clock
        self.on_event = on_event
        self._w = [_Watch(s, p) for s, p in procs]
        #: every child ever started (the launcher reaps them all at the end)
        self.children: list[subprocess.Popen] = [w.proc for w in self._w if w.proc is not None]

    def poll(self) -> bool:
        """Reap exits, start what is due; True if a spec changed (rewrite ``fleet.json``)."""
        changed = False
        now = self.clock()
        for w in self._w:
            if w.proc is not None:
                code = w.proc.poll()
                if code is not None:
                    w.proc = None
                    self._exited(w, code, now)
                    changed = True
            if w.due is not None and now + 1e-9 >= w.due:
                self._restart(w, now)
                changed = True
        return changed

    def _exited(self, w: _Watch, code: int, now: float) -> None:
        s, pol = w.spec, self.policy
        s.exit_code = code
        what = f"{s.name} (pid {s.pid}) {describe_exit(code)}"
        w.restarts_at = [t for t in w.restarts_at if now - t < pol.window_s]
        if code == CONFIG_ERROR_EXIT:
            self._down(s, f"{describe_exit(code)}: a usage or configuration error, not "
                       f"restarted (see {s.log})", what)
        elif not _failed(code):
            self._down(s, f"{describe_exit(code)}: stopped, not restarted", what)
        elif s.kind not in pol.kinds:
            self._down(s, f"{describe_exit(code)}: a {s.kind} is not restarted (it would "
                       "start its state again)", what)
        elif len(w.restarts_at) >= pol.max_restarts:
            self._down(s, f"{describe_exit(code)}: {len(w.restarts_at)} restarts within "
                       f"{pol.window_s:.0f} s, left down", what)
        else:
            delay = pol.delay(len(w.restarts_at))
            w.due = now + delay
            s.state = "restarting"
            s.reason = f"{describe_exit(code)}: restart {len(w.restarts_at) + 1} of " \
                       f"{pol.max_restarts} in {delay:.0f} s"
            self.on_event(f"{what}; restart {len(w.restarts_at) + 1} of {pol.max_restarts} "
                          f"within {pol.window_s:.0f} s, in {delay:.1f} s")

    def _down(self, s: ProcSpec, reason: str, what: str) -> None:
        s.state, s.reason = "down", reason
        self.on_event(f"{what}; {reason.partition(': ')[2]}")

    def _restart(self, w: _Watch, now: float) -> None:
        s = w.spec
        w.due = None
        if s.pid is not None:
            P.kill_group(s.pid)  # what the dead leader started in its group goes with it
        try:
            proc = self.spawn(s)
        except OSError as exc:  # its program gone, no memory left: down, not the launcher
            self._down(s, f"restart failed: {exc}", f"{s.name} could not be started again")
            return
        self.children.append(proc)
        w.proc = proc
        w.restarts_at.append(now)
        s.restarts += 1
        s.pid, s.start_ticks = proc.pid, P.start_ticks(proc.pid)
        s.state = "up"
        s.reason = f"restarted {s.restarts}x, last after {describe_exit(s.exit_code or 0)}"
        self.on_event(f"{s.name} restarted (pid {proc.pid}, restart {s.restarts})")

    def down(self) -> list[str]:
        """The names of the processes left down."""
        return [w.spec.name for w in self._w if w.spec.state == "down"]
