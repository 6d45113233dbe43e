"""A whole non-informed coverage mission, small zone, every vehicle in lockstep SITL."""

import json
import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from albatross.config import dump_toml
from albatross.nodes import node_ids
from albatross.scenario import Zone, default_scenario
from sitl.missions.mission import CoverageTracker, run_coverage


def small_scenario():
    s = default_scenario()
    return msgspec.structs.replace(
        s, zone=Zone(x_min=-300, x_max=300, y_min=100, y_max=700, split_y=400),
        fleet=msgspec.structs.replace(s.fleet, relays=[f"r{i}" for i in range(1, 7)]))


@pytest.mark.sitl
def test_coverage_mission_flies_the_plan_and_repositions_relays():
    s = small_scenario()
    seen = {}

    def keep(world, plan):
        seen["world"], seen["plan"] = world, plan

    r = run_coverage(s, "parallel", seed=1, on_finish=keep)
    world, plan = seen["world"], seen["plan"]
    assert math.isfinite(r.coverage_time_s)  # every fixed-wing finished its plan
    assert r.coverage_time_s >= plan.metrics.bound_s
    assert r.final_coverage_pct >= 85.0
    assert r.loc_rmse_m <= 10.0
    assert r.in_range_pct >= 90.0
    # The relays were told to move, and did: each within 10 m of its second position.
    assert r.reposition_s is not None and r.reposition_s < r.coverage_time_s
    ids = node_ids(s)
    for name, xyz in zip(plan.relays[1].ids, plan.relays[1].xyz(), strict=True):
        tr = world.agents[ids[name]].member.shim.truth()
        assert math.dist((tr.x, tr.y), xyz[:2]) < 10.0, name


def test_coverage_tracker_sweeps_a_rectangle():
    cov = CoverageTracker((0, 100, 0, 100), width=20, length=40, resolution=1.0)
    cov.add(0.0, 50, 50, 0.0, 0.0)  # heading north: 20 m across (x) and 40 m along (y)
    assert cov.fraction == pytest.approx(20 * 40 / 100**2, rel=0.05)
    cov.add(1.0, 50, 50, math.pi / 2, math.radians(30))  # banked: not imaging
    assert cov.fraction == pytest.approx(0.08, rel=0.05)


@pytest.mark.sitl
def test_experiment_cli_writes_table_and_json(tmp_path):
    scen = tmp_path / "small.toml"
    scen.write_text(dump_toml(small_scenario()))
    out = tmp_path / "exp"
    res = subprocess.run([sys.executable, "-m", "albatross.cli", "experiment", "coverage",
                          "--pattern", "parallel", "--runs", "1", "--jobs", "1",
                          "--scenario", str(scen), "--out", str(out), "--json"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    for k in ("coverage_time_s", "in_range_pct", "gt5_relays_pct"):
        assert np.isfinite(summary[k])
    assert "parallel" in summary["patterns"]
    for name in ("coverage.csv", "coverage.md", "coverage.png"):
        assert (out / name).stat().st_size > 0
    assert "paper" in (out / "coverage.md").read_text()


@pytest.mark.sitl
def test_experiment_cli_flies_the_given_vehicle_config(tmp_path):
    # A vehicle whose course loop may not bank as far as the scenario plans its turns is
    # refused: proof that --vehicle reaches the missions (it would fly the shipped one).
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[1] / "companion" / "vehicles" / "aerosonde.toml"
    text = shipped.read_text()
    assert "bank_limit_deg = 50.0" in text
    stiff = tmp_path / "stiff.toml"
    stiff.write_text(text.replace("bank_limit_deg = 50.0", "bank_limit_deg = 35.0"))
    scen = tmp_path / "small.toml"
    scen.write_text(dump_toml(small_scenario()))
    res = subprocess.run([sys.executable, "-m", "albatross.cli", "experiment", "coverage",
                          "--pattern", "parallel", "--runs", "1", "--jobs", "1",
                          "--scenario", str(scen), "--vehicle", str(stiff),
                          "--out", str(tmp_path / "exp")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode != 0
    assert "cannot fly" in res.stderr and "35" in res.stderr, res.stderr[-2000:]


def test_pattern_too_small_for_the_zone_is_a_clear_error():
    from groundstation.planner import make_plan

    with pytest.raises(ValueError, match="footprint length"):
        make_plan(small_scenario(), "creeping")
