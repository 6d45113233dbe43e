"""What the tests running ``albatross`` commands as processes share: the command and its
environment, free UDP ports, and a stop that never leaves a process behind."""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading

__all__ = ["EXE", "ENV", "free_udp_ports", "stop"]

EXE = [sys.executable, "-m", "albatross.cli"]
ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct free UDP ports on 127.0.0.1 (all bound at once, so none repeats)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def stop(proc: subprocess.Popen) -> None:
    """Terminate ``proc`` if it still runs; kill it after 10 s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def fleet_down(run: str | os.PathLike, up: subprocess.Popen, timeout: float = 30.0) -> None:
    """``albatross fleet down --run RUN``, which must succeed, and ``fleet up`` ending."""
    d = subprocess.run([sys.executable, "-m", "albatross.cli", "fleet", "down", "--run",
                        str(run)], capture_output=True, text=True, timeout=60)
    assert d.returncode == 0, d.stderr
    up.wait(timeout=timeout)


def stop_fleet_up(up: subprocess.Popen, timeout: float = 30.0) -> None:
    """Stop ``albatross fleet up`` (started with ``start_new_session``) and every process
    of its group if it still runs, as a failed test leaves it: SIGTERM to the group."""
    if up.poll() is None:
        os.killpg(up.pid, signal.SIGTERM)
        up.wait(timeout=timeout)


def stdout_lines(proc: subprocess.Popen) -> queue.Queue[str | None]:
    """A queue of ``proc``'s stdout lines, read by a daemon thread, then None at its end: a
    test waits on it with a timeout instead of blocking on a process that hangs."""
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    return lines
