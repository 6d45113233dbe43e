"""Missions per hour: the experiments' local processes against the Dask engine, same missions.

Peer: the ``local`` engine (a ``ProcessPoolExecutor`` of ``--jobs`` processes, what
``albatross experiment`` has always used) against ``--engine dask`` on this machine (a
``LocalCluster`` of ``--jobs`` single-threaded workers, started and closed inside the timed
run, as the command does). Both fly the same short coverage missions (one fixed-wing over a
200 m × 600 m zone, a few seconds each) through ``coverage_experiment``, each into a fresh
results store, so every mission is flown and stored as in an experiment; the rounds
alternate the engines so that the load of the machine falls on both alike. The rows must be
the same bar their wall time (the missions are deterministic), or the bench fails.

Prints missions per hour per engine and round, the ratio dask / local of the summed rates
and the engine's overhead (1 − ratio; the target is ≤ 10 %), the same ratio from each run's
first row to its last (the engine's start-up left out), the CPU seconds per mission of each
(every process of the run: a measure the machine's load hardly moves), then a JSON line with
``local_missions_per_h``, ``dask_missions_per_h``, ``ratio``, ``overhead_pct``,
``steady_ratio`` and ``cpu_ratio``.

    .venv/bin/python bench/experiment_scale.py [--missions N] [--jobs J] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

from msgspec.structs import replace as R

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.config import dump_toml  # noqa: E402
from albatross.scenario import Anchor, default_scenario  # noqa: E402
from sitl.missions.experiments import coverage_experiment  # noqa: E402
from sitl.missions.store import STORE_NAME  # noqa: E402


def small_scenario(path: Path) -> Path:
    """One fixed-wing, two relays and two anchors over a 200 m × 600 m zone."""
    s = default_scenario()
    s = R(s, name="scale-bench",
          zone=R(s.zone, x_min=-100.0, x_max=100.0, y_min=100.0, y_max=700.0, split_y=400.0),
          coast=R(s.coast, polygon=[]), vessels=R(s.vessels, n_others=2),
          radar=R(s.radar, duration_s=10.0),
          fleet=R(s.fleet, fixed_wings=["fw1"], relays=["r1", "r2"], informed_fixed_wings=1,
                  anchors=[Anchor("a1", -25.0, -25.0, 2.0), Anchor("a2", 25.0, 25.0, 2.0)]),
          mission=R(s.mission, limit_s=600.0))
    path.write_text(dump_toml(s))
    return path


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (the pool's
    processes, the cluster's nannies and, through them, its workers)."""
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))


def fly(engine: str, missions: int, jobs: int, scenario: Path,
        work: Path) -> tuple[float, float, float, list]:
    """Wall seconds to fly and store ``missions`` seeds on ``engine`` (from the call to its
    return: the engine's start and close included), the seconds from its first row to its
    last (the steady state, start-up left out), the CPU seconds it took (all its
    processes: what the load of the machine does not change), and the rows."""
    store = work / f"{engine}-{time.monotonic_ns()}" / STORE_NAME
    ends: list[float] = []
    c0, t0 = _cpu_s(), time.perf_counter()
    rows = coverage_experiment(["parallel"], missions, str(scenario), jobs=jobs,
                               store_path=store, engine=engine,
                               on_done=lambda r: ends.append(time.perf_counter()))
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    if len(rows) != missions:
        raise SystemExit(f"{engine}: {missions - len(rows)} missions failed")
    return wall, ends[-1] - ends[0], cpu, rows


def same(r: dict) -> dict:
    """A row bar its wall time: what two engines flying the same mission must agree on."""
    return {**r, "wall_time_s": 0.0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=12,
                    help="missions per engine and round (default 12)")
    ap.add_argument("--jobs", type=int, default=2, help="processes / workers (default 2)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds, engines alternated")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        scenario = small_scenario(work / "small.toml")
        walls: dict[str, float] = {"local": 0.0, "dask": 0.0}
        steady: dict[str, float] = {"local": 0.0, "dask": 0.0}
        cpus: dict[str, float] = {"local": 0.0, "dask": 0.0}
        rows: dict[str, list] = {}
        for k in range(a.rounds):
            for engine in ("local", "dask") if k % 2 == 0 else ("dask", "local"):
                wall, between, cpu, rows[engine] = fly(engine, a.missions, a.jobs, scenario,
                                                       work)
                walls[engine] += wall
                steady[engine] += between
                cpus[engine] += cpu
                print(f"round {k + 1} {engine:>5}: {a.missions} missions in {wall:6.1f} s = "
                      f"{a.missions * 3600.0 / wall:6.0f} missions/h, {cpu:6.1f} CPU s",
                      flush=True)
    if [same(r) for r in rows["local"]] != [same(r) for r in rows["dask"]]:
        raise SystemExit("the engines flew different rows")
    n = a.missions * a.rounds
    rate = {e: n * 3600.0 / w for e, w in walls.items()}
    ratio = rate["dask"] / rate["local"]
    # Steady state: the missions after each run's first, over the time from its first row to
    # its last (what a long experiment sees once the engine is up).
    steady_ratio = steady["local"] / steady["dask"] if steady["dask"] > 0 else float("nan")
    print(f"local {rate['local']:.0f} missions/h, dask {rate['dask']:.0f} missions/h "
          f"({a.jobs} workers, {n} missions each): ratio {ratio:.3f}, "
          f"engine overhead {100.0 * (1.0 - ratio):.1f} % (target <= 10 %); "
          f"first row to last: ratio {steady_ratio:.3f}")
    # CPU per mission: on a loaded machine the wall times of two rounds of one engine differ
    # by more than the engines do, the CPU they take hardly.
    cpu_ratio = cpus["dask"] / cpus["local"]
    print(f"CPU per mission: local {cpus['local'] / n:.2f} s, dask {cpus['dask'] / n:.2f} s: "
          f"dask / local {cpu_ratio:.3f}")
    print(json.dumps({"local_missions_per_h": rate["local"], "dask_missions_per_h": rate["dask"],
                      "ratio": ratio, "overhead_pct": 100.0 * (1.0 - ratio),
                      "steady_ratio": steady_ratio, "cpu_ratio": cpu_ratio,
                      "missions": n, "jobs": a.jobs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
