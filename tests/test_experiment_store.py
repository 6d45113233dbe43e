"""The experiments' results store and engines: a row per mission written as it ends, a
re-run that flies nothing already done, a killed worker's mission retried, and a mission
that keeps failing recorded as failed with its error, never silently missing."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from msgspec.structs import replace as R

from albatross.config import dump_toml
from sitl.missions.engine import run_tasks
from sitl.missions.experiments import coverage_experiment
from sitl.missions.store import STORE_NAME, Key, ResultStore, code_commit, inputs_digest

sys.path.insert(0, str(Path(__file__).parent))
from test_fleet import tiny_scenario  # noqa: E402

KEY = Key("search", "informed", 0, "paper", 2.0, "", "default")


def _scenario_file(tmp_path: Path) -> Path:
    """One fixed-wing covering a 200 m × 600 m zone: a mission of a few seconds."""
    s = tiny_scenario()
    s = R(s, zone=R(s.zone, x_min=-100.0, x_max=100.0))
    path = tmp_path / "tiny.toml"
    path.write_text(dump_toml(s))
    return path


def test_the_store_keeps_one_row_per_mission_and_a_done_row_beats_a_failed_one(tmp_path):
    path = tmp_path / STORE_NAME
    with ResultStore(path) as st:
        st.put(KEY, "abc", None, status="failed", tries=3, error="boom")
        assert st.done_keys("search") == set()
        (rec,) = st.latest("search").values()
        assert (rec.status, rec.tries, rec.error, rec.row) == ("failed", 3, "boom", None)
        st.put(KEY, "abc", {"seed": 0, "t": float("inf")}, tries=1)
        st.put(KEY, "abc", None, status="failed", tries=3, error="later")  # kept out
        assert [r.status for r in st.records()] == ["done"]
        assert st.latest("search")[KEY].row == {"seed": 0, "t": float("inf")}
        # another commit's row lies beside; this commit's view sees only its own
        st.put(KEY, "def", {"seed": 0, "t": 1.0})
        assert len(st.records("search")) == 2 and st.done_keys("search", "xyz") == set()
        assert st.latest("search")[KEY].commit == "def"
        assert st.done_keys("coverage") == set()
        with pytest.raises(ValueError, match="a done mission has a row"):
            st.put(KEY, "abc", None)
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_the_store_refuses_another_version_and_a_file_that_is_not_one(tmp_path):
    path = tmp_path / STORE_NAME
    ResultStore(path).close()
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()
    with pytest.raises(ValueError, match="version 99.*another --out"):
        ResultStore(path)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"not a database at all, just some bytes" * 100)
    with pytest.raises(ValueError, match="junk.sqlite: not a results store"):
        ResultStore(junk)


def test_a_killed_writer_leaves_every_committed_row_and_no_half_of_one(tmp_path):
    """A transaction per row: the process killed with a row half written (its INSERT done,
    not committed) leaves the rows before it, whole, and nothing of that one."""
    path = tmp_path / STORE_NAME
    code = f"""
import os, sqlite3
from sitl.missions.store import Key, ResultStore
st = ResultStore({str(path)!r})
for seed in range(3):
    st.put(Key("search", "informed", seed, "paper", 2.0, "", "default"), "c", {{"seed": seed}})
db = sqlite3.connect({str(path)!r}, isolation_level=None)
db.execute("BEGIN")
db.execute("INSERT INTO missions VALUES ('search', 'parallel', 9, 'paper', 2.0, '', 'default',"
           " 'c', 'done', 1, NULL, '{{}}', 0.0)")
os.kill(os.getpid(), 9)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == -9, p.stderr
    with ResultStore(path) as st:
        assert sorted(r.row["seed"] for r in st.records()) == [0, 1, 2]
        assert {k.method for k in st.done_keys("search")} == {"informed"}


def test_inputs_and_commit_name_what_flew_a_mission(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("x = 1\n")
    b.write_text("x = 2\n")
    assert inputs_digest(None) == inputs_digest(None, None) == "default"
    assert inputs_digest(str(a)) != inputs_digest(str(b))
    assert inputs_digest(str(a), None) != inputs_digest(None, str(a))
    assert code_commit(str(tmp_path)) == "unknown"  # not a git checkout
    assert code_commit() not in ("", "unknown")  # this one is


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_mission_that_keeps_failing_locally_ends_failed_after_its_tries(jobs):
    """Raising (``dict(5)``) or killing its process (``os._exit``, the pool's only) three
    times: a failure with its error; the other missions are not held up."""
    out = list(run_tasks(dict, [[("a", 1)], 5], jobs=jobs))
    assert sorted((o.index, o.row, o.tries) for o in out) == [(0, {"a": 1}, 1), (1, None, 3)]
    assert "TypeError" in next(o.error for o in out if o.row is None)
    if jobs > 1:
        (o,) = run_tasks(os._exit, [3], jobs=2)
        assert (o.row, o.tries) == (None, 3) and "worker process died" in o.error


@pytest.fixture(scope="module")
def cluster():
    """A local two-worker Dask cluster (each worker a process under its nanny, which starts
    it again when it dies), bounded to three tries as the experiments' engine bounds it."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 2}):
        c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None, silence_logs=50)
    yield c
    c.close()


def _busy_worker_pid(address: str) -> int:
    from distributed import Client

    with Client(address, timeout=30) as client:
        for _ in range(600):
            busy = [w for w, ks in client.processing().items() if ks]
            if busy:
                return client.run(os.getpid, workers=busy[:1])[busy[0]]
            time.sleep(0.05)
    raise AssertionError("no worker got a mission")


@pytest.mark.sitl
def test_a_worker_killed_mid_run_loses_nothing_and_a_rerun_flies_nothing(tmp_path, cluster):
    """Six short coverage missions through the command, on a two-worker cluster: one worker
    is killed (SIGKILL) once the first row is stored; its mission is flown again on the
    restarted worker, all six rows end in the store, and the same command again flies none.
    The row is the one the local engine flies (bar the wall time)."""
    scen = _scenario_file(tmp_path)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "albatross.cli", "experiment", "coverage", "--pattern",
           "parallel", "--runs", "6", "--scenario", str(scen), "--out", str(out), "--engine",
           "dask", "--address", cluster.scheduler_address, "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = out / STORE_NAME
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if store.is_file():
                with ResultStore(store) as st:
                    if st.records():
                        break
            time.sleep(0.2)
        else:
            raise AssertionError(f"no row stored: {proc.communicate()[1][-3000:]}")
        os.kill(_busy_worker_pid(cluster.scheduler_address), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr[-3000:]
    assert json.loads(stdout.strip().splitlines()[-1])["failed"] == []
    with ResultStore(store) as st:
        recs = st.records("coverage")
    assert sorted(r.key.seed for r in recs) == list(range(6))
    assert {r.status for r in recs} == {"done"}
    # the worker's describe (a commit landing meanwhile in this tree gives a restarted worker
    # the newer one)
    assert all(r.commit not in ("", "unknown") for r in recs)
    assert max(r.tries for r in recs) == 2  # the killed worker's mission, flown again
    assert (out / "coverage.csv").read_text().count("\n") == 7

    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr[-3000:]
    with ResultStore(store) as st:
        assert st.records("coverage") == recs  # nothing flown, nothing rewritten

    (local,) = coverage_experiment(["parallel"], 1, str(scen), jobs=1, seed0=3)
    (flown,) = [r.row for r in recs if r.key.seed == 3]
    assert {**local, "wall_time_s": 0} == {**flown, "wall_time_s": 0}


def test_a_mission_whose_worker_always_dies_is_a_failed_row(tmp_path, cluster):
    """On the cluster: a mission that kills its worker every time ends as KilledWorker after
    three tries, and one that raises (its vehicle file unreadable) as its error, both rows
    of the store; the mission beside them is flown."""
    (o,) = run_tasks(os._exit, [3], engine="dask", address=cluster.scheduler_address)
    assert (o.row, o.tries) == (None, 3) and "worker died" in o.error

    scen = _scenario_file(tmp_path)
    bad = tmp_path / "bad_vehicle.toml"
    bad.write_text("this is = not [toml\n")
    failed: list[dict] = []
    store = tmp_path / STORE_NAME
    rows = coverage_experiment(["parallel"], 1, str(scen), vehicle_path=str(bad),
                               store_path=store, engine="dask",
                               address=cluster.scheduler_address, failed=failed)
    assert rows == [] and len(failed) == 1
    assert failed[0]["tries"] == 3 and "bad_vehicle.toml" in failed[0]["error"]
    with ResultStore(store) as st:
        (rec,) = st.records("coverage")
    assert rec.status == "failed" and rec.key.seed == 0
