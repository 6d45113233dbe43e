"""A mission's Rerun recording: what it holds, that it moves no figure of the mission, and the
tlogs' wall-clock epoch."""

from __future__ import annotations

import collections
import math
import struct
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
from test_search import small_search_scenario

from groundstation.station_recording import StationRecorder
from sitl.missions.mission import run_search
from sitl.missions.recording import TIMELINE, MissionRecorder


def _entities(path) -> tuple[collections.Counter, set[str]]:
    import rerun.chunk as rc

    rows: collections.Counter = collections.Counter()
    timelines: set[str] = set()
    for ch in rc.RrdReader(str(path)).stream():
        rows[str(ch.entity_path)] += ch.num_rows
        timelines |= set(ch.timeline_names)
    return rows, timelines


@pytest.mark.sitl
def test_recording_holds_the_layers_and_moves_no_mission_figure(tmp_path):
    """An informed search on a small scenario (the fixed-wings circle the runway until the
    radar map, so the plan has a map and candidates), flown twice: with the recorder (the
    .rrd and the live scene) and without. Every figure of the result but the wall time is
    the same, and the recording holds each layer on the mission's timeline."""
    s = small_search_scenario()
    s = msgspec.structs.replace(s, fleet=msgspec.structs.replace(s.fleet, scan_legs=False))
    from groundstation.live_view import LiveScene

    scene, station_scene = LiveScene(), LiveScene()
    rec = MissionRecorder(tmp_path / "mission.rrd", scene, frame_every=5)
    # the fleet's station process records the same way, from the station alone
    srec = StationRecorder(s, tmp_path / "station.rrd", station_scene)
    hooks = rec.hooks()

    def on_progress(t, world, conf):  # type: ignore[no-untyped-def]
        hooks["on_progress"](t, world, conf)
        srec.sample(world.station, t)

    def on_finish(world, station):  # type: ignore[no-untyped-def]
        hooks["on_finish"](world, station)
        srec.close(station, world.clock.now())

    t0 = time.time()
    with_rec = run_search(s, "informed", seed=4, retask=True, tlog_dir=str(tmp_path / "tlogs"),
                          on_start=hooks["on_start"], on_progress=on_progress,
                          on_finish=on_finish)
    without = run_search(s, "informed", seed=4, retask=True)
    a, b = with_rec.as_dict(), without.as_dict()
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    assert with_rec.found and math.isfinite(with_rec.release_s)

    # the viewer's own loader takes it
    rerun = Path(sys.executable).parent / "rerun"
    v = subprocess.run([str(rerun), "rrd", "verify", str(tmp_path / "mission.rrd")],
                       capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    rows, timelines = _entities(tmp_path / "mission.rrd")
    assert {TIMELINE, "wall_time"} <= timelines
    for path in ["/world/zone", "/world/coast", "/world/runway", "/world/radar_map",
                 "/world/candidates", "/world/relays", "/world/links", "/world/detections",
                 "/world/confirmed", "/station/phase", "/series/detections_acknowledged",
                 "/series/target_detections"]:
        assert rows[path] > 0, path
    for fw in ("fw1", "fw2"):
        for path in [f"/world/vehicles/{fw}/truth", f"/world/vehicles/{fw}/estimate",
                     f"/world/vehicles/{fw}/truth/track",
                     f"/world/vehicles/{fw}/estimate/track",
                     f"/series/localization_error_m/{fw}", f"/series/relays_in_range/{fw}",
                     f"/series/path_to_base/{fw}"]:
            assert rows[path] > 0, path
    frames = {p for p in rows if p.startswith("/camera/") and not p.endswith("/boxes")}
    assert frames and all(rows[p + "/boxes"] == rows[p] for p in frames)
    # one in frame_every of the frames the detector ran on
    kept = sum(rows[p] for p in frames)
    assert with_rec.frames_rendered / 5 <= kept <= with_rec.frames_rendered / 5 + len(frames)
    # about once a simulated second (the positions), on the mission's own time
    assert with_rec.sim_time_s - 2 <= rows["/world/vehicles/fw1/truth"] \
        <= with_rec.sim_time_s + 2

    live = scene.snapshot()
    assert live["ended"] and live["phase"] == "confirmed" and live["confirmed"] is not None
    assert live["candidates"] and live["radar"] is not None
    assert [v["name"] for v in live["vehicles"]] == ["fw1", "fw2"]

    # as the station saw it: its estimates, plan, detections and phase; no truth, no frames
    rows, _ = _entities(tmp_path / "station.rrd")
    for path in ["/world/zone", "/world/radar_map", "/world/candidates", "/world/relays",
                 "/world/links", "/world/detections", "/world/confirmed", "/station/phase",
                 "/world/vehicles/fw1/estimate", "/world/vehicles/fw1/estimate/track",
                 "/series/position_std_m/fw1", "/series/detections_acknowledged"]:
        assert rows[path] > 0, path
    assert not any("/truth" in p or p.startswith("/camera") for p in rows)
    seen = station_scene.snapshot()
    assert seen["ended"] and seen["confirmed"] == live["confirmed"]
    assert seen["candidates"] == live["candidates"]
    assert [v["name"] for v in seen["vehicles"]] == ["fw1", "fw2"]

    # the tlogs: the stamps of one mission share a wall-clock epoch taken at its start
    stamps = []
    for tl in sorted((tmp_path / "tlogs").glob("*.tlog")):
        raw = tl.read_bytes()
        stamps.append(struct.unpack(">Q", raw[:8])[0] / 1e6)
    assert stamps and all(t0 - 60 <= st <= t0 + 600 for st in stamps)
    assert rec.epoch_s > 1.7e9


def test_recorder_without_a_world_writes_nothing(tmp_path):
    """No recording file is made before a mission starts (the hooks make it)."""
    rec = MissionRecorder(tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists() and rec.rec is None


@pytest.mark.sitl
def test_experiment_search_record_writes_each_recording_and_moves_no_row(tmp_path):
    """``albatross experiment search --record DIR`` (``search_experiment``'s
    ``record_dir``): the mission writes ``DIR/METHOD-SEED.rrd``, one the viewer's loader
    takes, and its row is the row of the same job flown without it, but the wall time."""
    from albatross.config import dump_toml
    from companion.detector_config import DEFAULT_RATE_HZ
    from sitl.missions.experiments import run_search_job, search_experiment

    s = small_search_scenario()
    s = msgspec.structs.replace(s, fleet=msgspec.structs.replace(s.fleet, scan_legs=False))
    scen = tmp_path / "small.toml"
    scen.write_text(dump_toml(s))
    flown: list[dict] = []  # the rows as the worker gave them, before the store
    search_experiment(1, tmp_path / "exp" / "search.csv", str(scen), jobs=1, seed0=4,
                      methods=["informed-retask"], on_done=flown.append,
                      record_dir=tmp_path / "rrd")
    plain = run_search_job((str(scen), "informed-retask", 4, "paper", DEFAULT_RATE_HZ, ""))
    (a,) = flown
    assert a.get("status") != "failed", a
    a, b = dict(a), dict(plain)
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b
    assert [p.name for p in (tmp_path / "rrd").iterdir()] == ["informed-retask-4.rrd"]
    rrd = tmp_path / "rrd" / "informed-retask-4.rrd"
    rerun = Path(sys.executable).parent / "rerun"
    v = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    rows, timelines = _entities(rrd)
    assert TIMELINE in timelines and rows["/world/vehicles/fw1/truth"] > 0
    assert rows["/world/confirmed"] > 0


def test_recording_path_names_method_seed_and_fault():
    """One file per mission of an experiment, its fault in the name in characters any
    file system and shell take."""
    from sitl.missions.experiments import recording_path

    assert recording_path("d", "parallel", 7) == Path("d/parallel-7.rrd")
    assert recording_path("d", "informed", 3, "kill:fw1@60,kill:fw2@90") \
        == Path("d/informed-3-kill_fw1@60_kill_fw2@90.rrd")
