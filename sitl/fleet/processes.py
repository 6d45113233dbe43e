"""Starting and stopping the fleet's processes (thin OS adapter, Linux /proc).

Every child runs in its own session (``start_new_session``), so its process group is
its pid and :func:`stop_groups` reaches whatever it started itself. A pid is only
trusted together with its /proc start time (:func:`start_ticks`): a stale
``fleet.json`` whose pids have been reused by other programs kills nothing.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

__all__ = ["start_ticks", "cpu_seconds", "alive", "spawn", "stop_groups", "kill_group",
           "free_ports", "wait_port"]


def _stat_fields(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state first); [] if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return []
    return stat[stat.rfind(")") + 2:].split()


def start_ticks(pid: int) -> int | None:
    """The process's start time in clock ticks since boot, None if it does not exist."""
    fields = _stat_fields(pid)
    if fields and fields[0] == "Z":
        return None  # a zombie has exited
    try:
        return int(fields[19])
    except (IndexError, ValueError):
        return None


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds the process has used so far (0 if it is gone)."""
    fields = _stat_fields(pid)
    try:
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (IndexError, ValueError):
        return 0.0


def alive(pid: int | None, ticks: int | None = None) -> bool:
    """Whether ``pid`` runs (and, with ``ticks``, is still the process started then)."""
    if pid is None:
        return False
    now = start_ticks(pid)
    return now is not None and (ticks is None or now == ticks)


def spawn(argv: Sequence[str], log_path: Path, env: dict[str, str] | None = None,
          nice: int = 0) -> subprocess.Popen:
    """Start ``argv`` in a new session, stdout and stderr to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as f:
        pre = (lambda: os.nice(nice)) if nice else None
        return subprocess.Popen(list(argv), stdout=f, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                preexec_fn=pre)


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def stop_groups(procs: Iterable[tuple[int, int | None]], timeout_s: float = 10.0,
                reap: Iterable[subprocess.Popen] = ()) -> list[int]:
    """SIGTERM each live ``(pid, start_ticks)`` group, wait, SIGKILL what is left.

    Returns the pids that had to be killed. ``reap``: children of this process to
    wait for (so none stays a zombie).
    """
    live = [(p, t) for p, t in procs if alive(p, t)]
    for pid, _ in live:
        _signal_group(pid, signal.SIGTERM)
    children = list(reap)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for c in children:
            c.poll()
        if not any(alive(p, t) for p, t in live):
            break
        time.sleep(0.05)
    killed = [p for p, t in live if alive(p, t)]
    for pid in killed:
        _signal_group(pid, signal.SIGKILL)
    # Whatever the leaders started in their groups goes too.
    for pid, _ in live:
        if _group_alive(pid):
            _signal_group(pid, signal.SIGKILL)
    for c in children:
        try:
            c.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            pass
    return killed


def kill_group(pgid: int) -> None:
    """SIGKILL what is left of a process group whose leader has exited (and been reaped):
    the children a crashed process started must not outlive it into its restart."""
    if _group_alive(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``n`` distinct free ports on 127.0.0.1 (UDP or TCP)."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(int(s.getsockname()[1]))
    finally:
        for s in socks:
            s.close()
    return ports


def wait_port(port: int, timeout_s: float, is_alive: Callable[[], bool] = lambda: True) -> bool:
    """Wait until something accepts TCP connections on 127.0.0.1:``port``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and is_alive():
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False
