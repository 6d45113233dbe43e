"""`fleet up` supervises its processes (sitl/fleet/supervisor.py): a crashed companion is
started again with its own command line, within bounds; a configuration error (exit 2), a
clean stop and a process whose restart would lose its state are left down, and `fleet
status` says why.

The policy runs on real child processes (short Python commands) and a fake clock, so the
bounds and delays are checked without waiting them out.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.fleet import processes as P
from sitl.fleet.manifest import FleetFile, ProcSpec
from sitl.fleet.supervisor import RestartPolicy, Supervisor, describe_exit

SLEEPER = [sys.executable, "-c", "import time; time.sleep(60)"]


class _Fleet:
    """Specs started as children, a supervisor over them, and a clock the test moves."""

    def __init__(self, tmp: Path, *specs: tuple[str, str, list[str]],
                 policy: RestartPolicy | None = None) -> None:
        self.now = 0.0
        self.events: list[str] = []
        self.specs = [ProcSpec(name, kind, argv, str(tmp / f"{name}.log"))
                      for name, kind, argv in specs]
        procs = [self._spawn(s) for s in self.specs]
        self.sup = Supervisor(zip(self.specs, procs, strict=True), self._spawn,
                              lambda: self.now, policy, self.events.append)

    def _spawn(self, spec: ProcSpec) -> subprocess.Popen:
        proc = P.spawn(spec.argv, Path(spec.log))
        spec.pid, spec.start_ticks = proc.pid, P.start_ticks(proc.pid)
        return proc

    def at(self, t: float) -> bool:
        self.now = t
        return self.sup.poll()

    def kill(self, spec: ProcSpec, sig: int = signal.SIGKILL) -> None:
        os.kill(spec.pid, sig)
        self._child(spec).wait(timeout=10)

    def _child(self, spec: ProcSpec) -> subprocess.Popen:
        return next(c for c in self.sup.children if c.pid == spec.pid)

    def exited(self, spec: ProcSpec) -> None:
        self._child(spec).wait(timeout=10)

    def close(self) -> None:
        P.stop_groups([(s.pid, s.start_ticks) for s in self.specs if s.pid], timeout_s=2.0,
                      reap=self.sup.children)


@pytest.fixture
def fleet(tmp_path):
    made: list[_Fleet] = []

    def make(*specs, policy=None) -> _Fleet:
        f = _Fleet(tmp_path, *specs, policy=policy)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


def test_a_killed_companion_is_restarted_with_backoff_three_times_then_left_down(fleet):
    f = fleet(("fw1.companion", "companion", SLEEPER))
    (c,) = f.specs
    assert not f.at(0.0) and c.state == "up"
    pids = [c.pid]
    t = 0.0
    for k, delay in enumerate([1.0, 2.0, 4.0]):  # doubling from 1 s
        f.kill(c)
        assert f.at(t) and c.state == "restarting" and c.exit_code == -signal.SIGKILL
        assert f"restart {k + 1} of 3" in c.reason
        assert not f.at(t + delay - 0.1) and c.pid == pids[-1]  # not before its delay
        assert f.at(t + delay) and c.state == "up" and c.restarts == k + 1
        assert c.pid != pids[-1] and P.alive(c.pid, c.start_ticks)
        pids.append(c.pid)
        t += delay + 1.0
    # the same command line, the log appended to by each run
    assert open(f"/proc/{c.pid}/cmdline").read().split("\0")[:-1] == SLEEPER
    f.kill(c)  # a fourth death within 60 s: left down
    assert f.at(t) and c.state == "down" and "3 restarts within 60 s" in c.reason
    assert not f.at(t + 100.0) and c.state == "down" and not P.alive(c.pid, c.start_ticks)
    assert f.sup.down() == ["fw1.companion"]
    assert sum("killed by SIGKILL" in e for e in f.events) == 4, f.events
    assert "left down" in f.events[-1]


def test_restarts_older_than_the_window_no_longer_count(fleet):
    f = fleet(("fw1.companion", "companion", SLEEPER),
              policy=RestartPolicy(max_restarts=1, window_s=60.0))
    (c,) = f.specs
    f.kill(c)
    f.at(0.0)
    assert f.at(1.0) and c.restarts == 1
    f.kill(c)
    assert f.at(70.0) and c.state == "restarting"  # the first restart was 69 s ago
    assert f.at(71.0) and c.restarts == 2 and c.state == "up"


@pytest.mark.parametrize("how, expect", [
    ("exit 2", "a usage or configuration error, not restarted"),
    ("exit 0", "stopped, not restarted"),
    ("SIGTERM", "stopped, not restarted"),
])
def test_a_configuration_error_or_a_clean_stop_is_not_restarted(fleet, how, expect):
    argv = ([sys.executable, "-c", f"import sys; sys.exit({how[-1]})"] if how.startswith("exit")
            else SLEEPER)
    f = fleet(("fw1.companion", "companion", argv))
    (c,) = f.specs
    if how == "SIGTERM":
        f.kill(c, signal.SIGTERM)
    else:
        f.exited(c)
    assert f.at(0.0) and c.state == "down" and expect in c.reason, c.reason
    assert not f.at(30.0) and c.restarts == 0


@pytest.mark.parametrize("kind", ["world", "groundstation", "sitl"])
def test_a_process_whose_restart_would_lose_its_state_is_left_down(fleet, kind):
    f = fleet((kind, kind, SLEEPER), ("fw1.companion", "companion", SLEEPER))
    proc, comp = f.specs
    f.kill(proc)
    assert f.at(0.0) and proc.state == "down" and f"a {kind} is not restarted" in proc.reason
    assert not f.at(10.0) and proc.restarts == 0
    assert comp.state == "up" and P.alive(comp.pid, comp.start_ticks)  # the others go on


def test_what_the_dead_companion_started_goes_with_it(fleet, tmp_path):
    # A leader killed with -9 leaves its group's other members running: the restart must not
    # find the old one's helpers still holding its ports.
    child = tmp_path / "child.pid"
    argv = [sys.executable, "-c", "import subprocess, sys, time; "
            f"p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
            f"open({str(child)!r}, 'w').write(str(p.pid)); time.sleep(60)"]
    f = fleet(("fw1.companion", "companion", argv))
    (c,) = f.specs
    for _ in range(100):
        if child.exists() and child.read_text():
            break
        subprocess.run(["sleep", "0.05"])
    helper = int(child.read_text())
    f.kill(c)
    assert P.alive(helper)
    f.at(0.0)
    f.at(1.0)
    for _ in range(100):
        if not P.alive(helper):
            break
        subprocess.run(["sleep", "0.05"])
    assert not P.alive(helper)


def test_describe_exit():
    assert describe_exit(2) == "exit 2"
    assert describe_exit(-9) == "killed by SIGKILL"


def test_fleet_status_says_which_process_is_down_and_why(tmp_path):
    from sitl.cli.fleet import status_dict

    run = tmp_path / "run"
    run.mkdir()
    down = ProcSpec("fw1.companion", "companion", ["x"], "c.log", 2**22 + 12346, 1,
                    state="down", restarts=3, exit_code=-9,
                    reason="killed by SIGKILL: 3 restarts within 60 s, left down")
    FleetFile(str(run), "lockstep", 1.0, "x.toml", 0.0, 2**22 + 12345, {}, [],
              [down]).write(run / "fleet.json")
    p = status_dict(run)["procs"]["fw1.companion"]
    assert p == {"pid": 2**22 + 12346, "alive": False, "state": "down", "restarts": 3,
                 "exit_code": -9, "reason": down.reason}
    human = subprocess.run([sys.executable, "-m", "albatross.cli", "fleet", "status", "--run",
                            str(run)], capture_output=True, text=True, timeout=60,
                           env=dict(os.environ, COLUMNS="200"))
    assert human.returncode == 0 and "down" in human.stdout and "left down" in human.stdout
    # a fleet file from before the supervisor (no state fields) still reads
    d = json.loads((run / "fleet.json").read_text())
    for k in ("state", "restarts", "exit_code", "reason"):
        del d["procs"][0][k]
    (run / "fleet.json").write_text(json.dumps(d))
    assert status_dict(run)["procs"]["fw1.companion"]["state"] == "up"
