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
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_procs import fleet_down, stop, stop_fleet_up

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
    assert f._child(c).args == SLEEPER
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
        time.sleep(0.05)
    helper = int(child.read_text())
    f.kill(c)
    assert P.alive(helper)
    f.at(0.0)
    f.at(1.0)
    for _ in range(100):
        if not P.alive(helper):
            break
        time.sleep(0.05)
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
    # a vehicle the station has lost shows as LOST, with how long it has been silent
    (run / "groundstation.json").write_text(json.dumps({"t": 50.0, "vehicles": [
        {"name": "fw1", "t": 20.0, "mode": 3, "x": 1.0, "y": 2.0, "z": 100.0, "heard": 9,
         "lost": True, "silent_s": 30.0}]}))
    FleetFile(str(run), "lockstep", 1.0, "x.toml", 0.0, 2**22 + 12345, {},
              [{"name": "fw1"}], [down]).write(run / "fleet.json")
    v = status_dict(run)["vehicles"]["fw1"]
    assert v["lost"] and v["silent_s"] == 30.0 and v["age_s"] == 30.0
    human = subprocess.run([sys.executable, "-m", "albatross.cli", "fleet", "status", "--run",
                            str(run)], capture_output=True, text=True, timeout=60,
                           env=dict(os.environ, COLUMNS="200"))
    assert "LOST (silent 30 s" in human.stdout, human.stdout
    # a fleet file from before the supervisor (no state fields) still reads
    d = json.loads((run / "fleet.json").read_text())
    for k in ("state", "restarts", "exit_code", "reason"):
        del d["procs"][0][k]
    (run / "fleet.json").write_text(json.dumps(d))
    assert status_dict(run)["procs"]["fw1.companion"]["state"] == "up"


# -- the whole fleet: a fixed-wing companion killed in a search -------------------------------
#: The station's silence before a loss here: the tiny fleet's mesh (four relays in a line)
#: leaves no live fixed-wing unheard that long, and the default 45 s (sized on the default
#: scenario's flooded mesh) would make the test's outage, and the test, longer.
LOST_S = 20.0
def _loss_scenario():
    """The tiny fleet of tests/test_fleet.py with two informed fixed-wings and a zone
    400-1200 m out (four relays), at a seed whose target lies at its far end (4, 1152): 750 m
    beyond the detector's 400 m from where a search begins, so that it is seen only well
    after a loss ~10 s into the routes is declared. A 30 s radar map: the search, asked
    once every vehicle is heard (~15 s), starts with both fixed-wings on their scan legs,
    both engaged, and the routes come at 30 s."""
    import msgspec
    from test_fleet import tiny_scenario

    R = msgspec.structs.replace
    s = tiny_scenario()
    return R(s, name="loss", seed=4, radar=R(s.radar, duration_s=30.0),
             mission=R(s.mission, vehicle_lost_s=LOST_S),
             zone=R(s.zone, y_min=400.0, y_max=1200.0, split_y=800.0),
             fleet=R(s.fleet, relays=["r1", "r2", "r3", "r4"], fixed_wings=["fw1", "fw2"],
                     informed_fixed_wings=2))


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "albatross.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def _station_lines(run: Path) -> list[tuple[float, str]]:
    """The ground station's ``groundstation: t=T s ...`` lines, by their time."""
    out = []
    for line in (run / "logs" / "groundstation.log").read_text().splitlines():
        m = re.match(r"groundstation: t=\s*([0-9.]+) s (.*)", line)
        if m:
            out.append((float(m.group(1)), m.group(2)))
    return out


@pytest.mark.sitl
def test_a_killed_companion_is_lost_replanned_restarted_and_the_target_confirmed(tmp_path):
    # In the fleet with `kill -9`: the station says "lost",
    # re-plans, the supervisor restarts the companion, it is heard again and gets its plan
    # back, and the target is confirmed. The restart waits 30 s wall so that the outage
    # (frozen for the shim's 5 s lockstep grace, then flown on without the companion) is
    # longer than the station's LOST_S of silence on any machine that runs the fleet at 1x
    # real time or more.
    from albatross.config import dump_toml

    scen = tmp_path / "loss.toml"
    scen.write_text(dump_toml(_loss_scenario()))
    run = tmp_path / "run"
    out = open(tmp_path / "up.out", "w")
    t_wall = time.monotonic()
    up = subprocess.Popen([sys.executable, "-m", "albatross.cli", "fleet", "up", "--scenario",
                           str(scen), "--run", str(run), "--lockstep", "--camera", "--quiet",
                           "--restart-delay", "30"], stdout=out, stderr=subprocess.STDOUT,
                          start_new_session=True)
    search = None
    try:
        deadline = time.monotonic() + 120
        status: dict = {}
        while time.monotonic() < deadline:
            time.sleep(1.0)
            if (run / "fleet.json").exists():
                r = _cli("fleet", "status", "--run", str(run), "--json")
                status = json.loads(r.stdout) if r.returncode == 0 else {}
                if status and all(v is not None for v in status["vehicles"].values()):
                    break
        assert status and all(v is not None for v in status["vehicles"].values()), status
        sout = open(tmp_path / "search.out", "w")
        search = subprocess.Popen([sys.executable, "-m", "albatross.cli", "search",
                                   "--strategy", "informed", "--run", str(run),
                                   "--timeout", "300", "--wall-timeout", "400", "--json"],
                                  stdout=sout,
                                  stderr=subprocess.STDOUT)
        # Once the routes are acknowledged: kill the companion of a fixed-wing that flies one
        # (which of the two loitering fixed-wings the planner gives the visits to depends on
        # where each is when the search starts; often one gets them all).
        gs: dict = {}
        while search.poll() is None and time.monotonic() < deadline + 200:
            time.sleep(0.3)
            gs = json.loads((run / "groundstation.json").read_text())
            if gs.get("phase") == "searching" and gs.get("plan_acked"):
                break
        assert gs.get("phase") == "searching", gs
        fw = sorted(gs["plan_acked"])[0]
        os.kill(status["procs"][f"{fw}.companion"]["pid"], signal.SIGKILL)
        t_kill, w_kill = gs["t"], time.monotonic()
        search.wait(timeout=400)
        res = json.loads((tmp_path / "search.out").read_text().strip().splitlines()[-1])
        assert search.returncode == 0 and res["confirmed"], (tmp_path / "search.out").read_text()
        world = json.loads((run / "world.json").read_text())
        (tx, ty), = world["target_truth"]
        assert abs(res["x"] - tx) < 60 and abs(res["y"] - ty) < 60, (res, world["target_truth"])
        # The restart may come after the confirmation: the fleet stays up until the station
        # hears the vehicle again.
        for _ in range(120):
            if f"vehicle {fw} back" in (run / "logs" / "groundstation.log").read_text():
                break
            time.sleep(1.0)
        lines = _station_lines(run)
        glog = (run / "logs" / "groundstation.log").read_text()
        assert f"vehicle {fw} back" in glog, glog
        assert f"vehicle {fw} lost" in glog, glog
        lost_t = next(t for t, m in lines if "re-plan" in m and f"{fw} lost" in m)
        assert t_kill < lost_t < res["t"], (t_kill, lines)
        sup = (run / "logs" / "supervisor.log").read_text()
        assert f"{fw}.companion" in sup and "killed by SIGKILL" in sup and "restarted" in sup, sup
        st = json.loads(_cli("fleet", "status", "--run", str(run), "--json").stdout)
        c = st["procs"][f"{fw}.companion"]
        assert c["alive"] and c["restarts"] == 1 and c["exit_code"] == -signal.SIGKILL, c
        # the world went on while it was down: simulated time passed the loss
        t_restart = float(next(ln for ln in sup.splitlines() if "restarted" in ln)
                          .split("t=")[1].split(" s")[0])
        assert t_restart > t_kill, sup
        # its shim flew on without it after the lockstep grace, and took it back restarted
        slog = (run / "logs" / f"{fw}.sitl.log").read_text()
        assert "running on without it" in slog and "lockstep resumed" in slog, slog[-2000:]
        # The restarted companion finds its autopilot again (the lockstep resumes), the
        # station hears it again, and it takes no control by itself: nobody ordered an
        # ENGAGE after its restart. Heard again before the confirmation, it is re-planned for
        # (informed: the visits left shared out again, which may leave it none).
        clog = (run / "logs" / f"{fw}.companion.log").read_text().split(
            "=== fleet up: restarted")
        assert len(clog) == 2 and "phase airborne" in clog[1], clog[-1][-2000:]
        assert "phase engaged" not in clog[1] and "engage from" not in clog[1], clog[1]
        # "vehicle fw2 back (heard again after X s lost)": back at the loss's time + X
        back_t = lost_t + float(re.search(rf"vehicle {fw} back \(heard again after ([0-9.]+)",
                                          glog).group(1))
        if back_t < res["t"]:  # back within the search: the visits left shared out again
            assert any(f"({fw} back)" in m for _, m in lines), lines
        print(f"fleet loss: {fw} killed at t={t_kill:.1f} s, re-plan (lost) at {lost_t:.1f} s, "
              f"restart at {t_restart:.1f} s ({time.monotonic() - w_kill:.0f} s wall to the "
              f"end), back at {back_t:.1f} s, confirmed at "
              f"{res['t']:.1f} s, {abs(res['x'] - tx):.0f}/{abs(res['y'] - ty):.0f} m off; "
              f"{time.monotonic() - t_wall:.0f} s wall in all")
        fleet_down(run, up)
    finally:
        if search is not None:
            stop(search)
        stop_fleet_up(up)
