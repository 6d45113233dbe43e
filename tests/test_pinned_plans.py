"""Plans and the ground station's traffic pinned bit for bit.

``tests/data/pinned_plans.json`` was written at commit eefa490, before the ground station
was split by responsibility and the radar simulation moved out of the planner: the parallel
plan, the radar simulation of layout 50, and the scripted mesh traffic of
``tests/station_script.py`` (every message the station sends, each status change). The
informed plan of layout 50 of the default scenario was pinned again once ``albatross plan``
made it as the missions fly it (``informed_seed50_made_at``: the mission's own sea, base
radar and ground station, :mod:`sitl.world.sea`). A refactor that changes a plan, a
message or its timing fails here. Wire version 2 (a State's plan progress) re-pinned the
station's traffic with every event checked equal to the old one but for the version and the
State's two new fields (left at 0 in the station's own States); only the digests moved.

The radar simulation, the informed plan and the station's traffic go through NumPy's
float64 sin, cos and exp, which differ in the last bit between the SIMD paths NumPy
dispatches to (AVX512_SKX has its own), and a plan's discrete choices follow those bits. So
they are pinned per platform: ``pinned_plans.json`` on AVX512_SKX, ``pinned_plans_avx2.json``
on AVX2 (taken at d6e0ca4; all three the same on AVX2 at 338a5aa, where wire version 2
re-pinned the traffic, and at 208f549). On any other platform these three skip,
saying why; the parallel plan holds everywhere. ``python tests/test_pinned_plans.py FILE``
writes this platform's pins.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from numeric_platform import numpy_platform

from albatross.scenario import default_scenario, place_vessels
from sitl.missions.plan_truth import plan_for_layout
from sitl.world.radar import simulate_radar

HERE = Path(__file__).parent
PINNED = json.loads((HERE / "data" / "pinned_plans.json").read_text())
PER_PLATFORM = {p["platform"]: p for p in (
    json.loads((HERE / "data" / name).read_text())
    for name in ("pinned_plans.json", "pinned_plans_avx2.json"))}


def _pins() -> dict:
    """This platform's pins of the radar, the informed plan and the station's traffic."""
    pins = PER_PLATFORM.get(numpy_platform())
    if pins is None:
        pytest.skip(f"pinned on {', '.join(PER_PLATFORM)}; this is {numpy_platform()}")
    return pins


def _arr(a) -> list:
    return np.asarray(a, float).tolist()


def _vehicles(plan) -> list:
    return [{"id": vp.id, "start": _arr(vp.start.xy), "heading": _arr(vp.start.heading),
             "halves": [_arr(h) for h in vp.halves], "trigger_index": vp.trigger_index}
            for vp in plan.vehicles]


def _metrics(plan, truth) -> tuple[dict, dict]:
    """The plan's metrics with the truth's figures, as the planner reported them together
    before the truth moved to the harness."""
    m = plan.metrics
    extra = {**m.extra, **truth.as_dict()}
    as_dict = {**m.as_dict(), **truth.as_dict()}
    raw = {"coverage_pct": m.coverage_pct, "longest_path_m": m.longest_path_m,
           "est_time_s": m.est_time_s, "trigger_time_s": m.trigger_time_s,
           "path_m": m.path_m, "half0_time_s": m.half0_time_s, "extra": extra}
    return as_dict, raw


def _informed(s, seed):
    """The informed plan of layout ``seed`` (the plan a mission of that seed flies) and its
    truth."""
    rng = np.random.default_rng(seed)
    return plan_for_layout(s, "informed", place_vessels(s, rng), seed)


def _info(plan) -> dict:
    i = plan.informed
    return {"t_map": i.t_map, "centres": _arr(i.centres),
            "clusters": [list(map(int, g)) for g in i.clusters],
            "aims": [[_arr(c), _arr(a)] for c, a in i.aims],
            "spirals": [_arr(x) for x in i.spirals],
            "scan_legs": [_arr(x) for x in i.scan_legs],
            "candidates": [[c.x, c.y, c.vx, c.vy, c.sigma_v] for c in i.candidates],
            "visits": [[[v.half, _arr(v.centre), _arr(v.vel), v.extent, _arr(v.leg_start),
                         _arr(v.spiral)] for v in r] for r in i.visits],
            "map_logodds_sha256": hashlib.sha256(
                np.ascontiguousarray(i.radar_map.logodds).tobytes()).hexdigest()}


def _scans_sha256() -> str:
    s = default_scenario()
    rng = np.random.default_rng(50)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    h = hashlib.sha256()
    for sc in scans:
        for a in (sc.t, sc.xy, sc.sigma_m):
            h.update(np.ascontiguousarray(a, float).tobytes())
    return h.hexdigest()


def _informed_pins() -> dict:
    """The informed plan of layout 50 as ``pinned_plans.json`` holds it."""
    plan, truth = _informed(default_scenario(), 50)
    as_dict, raw = _metrics(plan, truth)
    match = truth.match
    info = _info(plan) | {
        "vessels_at_map": [[v.letter, v.x, v.y, v.heading, v.speed, v.target]
                           for v in truth.vessels],
        "match": {"false_candidates": int(match.false_candidates),
                  "found": [bool(x) for x in match.found], "error_m": _arr(match.error_m)}}
    return json.loads(json.dumps({"strategy": plan.strategy, "vehicles": _vehicles(plan),
                                  "metrics": as_dict, "metrics_raw": raw, "informed": info}))


def _station(seed: int) -> dict:
    sys.path.insert(0, str(HERE))
    try:
        from station_script import drive
    finally:
        sys.path.remove(str(HERE))
    return json.loads(json.dumps(drive(seed)))


def test_the_radar_simulation_is_pinned():
    assert _scans_sha256() == _pins()["informed_scans_sha256"]


def test_the_informed_plan_of_layout_50_is_pinned():
    want = _pins()["informed_seed50"]
    plan, truth = _informed(default_scenario(), 50)
    at_map, match = truth.vessels, truth.match
    assert plan.strategy == want["strategy"]
    assert _vehicles(plan) == want["vehicles"]
    got = _info(plan)
    for key, value in got.items():
        assert value == want["informed"][key], key
    assert [[v.letter, v.x, v.y, v.heading, v.speed, v.target] for v in at_map] == \
        want["informed"]["vessels_at_map"]
    assert {"false_candidates": int(match.false_candidates),
            "found": [bool(x) for x in match.found], "error_m": _arr(match.error_m)} == \
        want["informed"]["match"]
    as_dict, raw = _metrics(plan, truth)
    assert as_dict == want["metrics"] and raw == want["metrics_raw"]


def test_the_parallel_plan_is_pinned():
    want = PINNED["parallel_seed3"]
    s = default_scenario()
    rng = np.random.default_rng(3)
    plan, truth = plan_for_layout(s, "parallel", place_vessels(s, rng), 3)
    assert _vehicles(plan) == want["vehicles"]
    as_dict, raw = _metrics(plan, truth)
    assert as_dict == want["metrics"] and raw == want["metrics_raw"]


@pytest.mark.parametrize("seed", ["1", "2"])
def test_the_station_traffic_is_pinned(seed):
    want = _pins()["station"][seed]
    got = _station(int(seed))
    for n, (a, b) in enumerate(zip(got["events"], want["events"], strict=False)):
        assert a == b, f"event {n} differs"
    assert len(got["events"]) == len(want["events"])
    assert got["plan"] == want["plan"] and got["end_t"] == want["end_t"]
    assert got["digest"] == want["digest"]


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.write_text(json.dumps({
        "platform": numpy_platform(), "made_at": sys.argv[2] if len(sys.argv) > 2 else "",
        "informed_scans_sha256": _scans_sha256(), "informed_seed50": _informed_pins(),
        "station": {k: _station(int(k)) for k in ("1", "2")}}, separators=(",", ":")) + "\n")
