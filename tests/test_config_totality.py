"""Every broken config file is one line naming the file and the key, and exit status 2.

A table of edits to the shipped scenario, vehicle config and scene style (and the scenario's
fleet), each run through the real command line in-process: NaN and infinity (valid TOML
floats), out-of-range values, wrong types, unknown keys, sizes that would run for hours.
The loaders are checked too, for the message's exact shape.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Annotated

import msgspec
import pytest

from albatross import cli
from albatross.config import MAX_SEED, Check, ConfigError, check_values, decode_toml
from albatross.scenario import default_scenario_path, load_scenario
from companion.vehicle import DEFAULT_VEHICLE_CONFIG, load_vehicle_config
from sitl.vision.renderer import STYLE_DIR, load_style

SCENARIO = default_scenario_path().read_text()
VEHICLE = DEFAULT_VEHICLE_CONFIG.read_text()
STYLE = (STYLE_DIR / "choppy.toml").read_text()


@dataclass(frozen=True)
class Case:
    kind: str  #: scenario | vehicle | style | fleet
    old: str  #: text of the shipped file to replace ("" : prepend ``new``)
    new: str
    key: str  #: the dotted key the message must name
    says: str = ""  #: and a phrase it must hold (the reason)
    top: str = ""  #: a line put at the top, where TOML keys are the top level's

    def text(self) -> str:
        base = {"scenario": SCENARIO, "fleet": SCENARIO, "vehicle": VEHICLE,
                "style": STYLE}[self.kind]
        if not self.old:
            return self.new + "\n" + base
        assert base.count(self.old) >= 1, self.old
        return self.top + "\n" + base.replace(self.old, self.new, 1)


S, F, V, ST = "scenario", "fleet", "vehicle", "style"
CASES = [
    # -- scenario: the cases
    Case(S, "[radar]\nx = 0.0", "[radar]\nx = nan", "radar.x", "finite"),
    Case(S, "y = -20.0\nheight_m", "y = -inf\nheight_m", "radar.y", "finite"),
    Case(S, "seed = 0", "seed = -1", "seed", f"[0, {MAX_SEED}]"),
    Case(S, "seed = 0", f"seed = {MAX_SEED + 1}", "seed"),
    Case(S, "x_min = -1000.0", "x_min = -100000.0\n# 200 km", "zone", "to sweep once"),
    Case(S, "y_max = 2100.0", "y_max = 12100.0", "fleet.relays", "needs at least"),
    # -- scenario: NaN / inf anywhere
    Case(S, "x_max = 1000.0", "x_max = inf", "zone.x_max", "finite"),
    Case(S, "split_y = 1100.0", "split_y = nan", "zone.split_y", "finite"),
    Case(S, "[runway]\nx = 0.0", "[runway]\nx = nan", "runway.x", "finite"),
    Case(S, "size_m = 50.0", "size_m = inf", "runway.size_m", "finite"),
    Case(S, "[-900.0, -300.0]", "[-900.0, nan]", "coast.polygon[1][1]", "finite"),
    Case(S, "range_m = 3500.0", "range_m = -inf", "radar.range_m", "finite"),
    Case(S, "p_detect = 0.85", "p_detect = nan", "radar.p_detect", "finite"),
    Case(S, "speed_mps = 25.0", "speed_mps = nan", "fixed_wing.speed_mps", "finite"),
    Case(S, "footprint_width = 100.0", "footprint_width = inf", "camera.footprint_width"),
    Case(S, "spacing_m = 300.0", "spacing_m = nan", "relays.spacing_m", "finite"),
    Case(S, "[radio]\nrange_m = 500.0", "[radio]\nrange_m = inf", "radio.range_m"),
    Case(S, "speed_max_mps = 3.0", "speed_max_mps = nan", "vessels.speed_max_mps"),
    Case(S, "limit_s = 3600.0", "limit_s = inf", "mission.limit_s"),
    # -- scenario: out of range, with physical sense
    Case(S, "x_max = 1000.0", "x_max = -2000.0", "zone.x_max", "above zone.x_min"),
    Case(S, "split_y = 1100.0", "split_y = 5000.0", "zone.split_y", "inside the zone"),
    Case(S, "[radar]\nx = 0.0", "[radar]\nx = 1e9", "radar.x", "100 km"),
    Case(S, "duration_s = 30.0", "duration_s = 1.0", "radar.duration_s", "scan_period"),
    Case(S, "p_detect = 0.85", "p_detect = 1.5", "radar.p_detect", "[0, 1]"),
    Case(S, "speed_mps = 25.0", "speed_mps = 0.0", "fixed_wing.speed_mps", "[5, 100]"),
    Case(S, "bank_limit_deg = 40.0", "bank_limit_deg = 89.0", "fixed_wing.bank_limit_deg"),
    Case(S, "spacing_m = 300.0", "spacing_m = 900.0", "relays.spacing_m", "radio.range_m"),
    Case(S, "n_others = 8", "n_others = 100000", "vessels.n_others", "[0, 100]"),
    Case(S, "n_others = 8", "n_others = -1", "vessels.n_others"),
    Case(S, "speed_min_mps = 0.0\nspeed_max_mps = 3.0",
         "speed_min_mps = 2.0\nspeed_max_mps = 1.0", "vessels.speed_max_mps",
         "at least vessels.speed_min_mps"),
    Case(S, "limit_s = 3600.0", "limit_s = 1e7", "mission.limit_s"),
    Case(S, 'target_type = "E"', 'target_type = "Z"', "vessels.target_type", "one of"),
    # -- scenario: wrong types and unknown keys
    Case(S, "speed_mps = 25.0", "speed_mps = '25'", "fixed_wing.speed_mps", "a string"),
    Case(S, "n_others = 8", "n_others = 8.5", "vessels.n_others", "an integer"),
    Case(S, "n_others = 8", "n_others = true", "vessels.n_others", "a boolean"),
    Case(S, "seed = 0", "seed = 1.5", "seed", "an integer"),
    Case(S, "[runway]\nx = 0.0\ny = 0.0\nsize_m = 50.0", "", "runway", "a table",
         top="runway = [0.0, 0.0]"),
    Case(S, "[mission]\nlimit_s = 3600.0", "", "mission", "a table", top="mission = 5"),
    Case(S, "x_min = -1000.0", "x_min = [-1000.0]", "zone.x_min", "an array"),
    Case(S, "[mission]", "[mission]\ntime_limit = 60", "mission.time_limit", "unknown key"),
    Case(S, "", "colour = 'red'", "colour", "unknown key"),
    Case(S, "[-900.0, -300.0]", "[-900.0]", "coast.polygon[1]", "length 2"),
    Case(S, "", "name = 'x' x", "not valid TOML"),
    # -- fleet (the scenario's [fleet], and what `fleet up` starts)
    Case(F, "x = -25.0, y = -25.0", "x = inf, y = -25.0", "fleet.anchors[0].x", "finite"),
    Case(F, "z = 2.0 },\n  { id = \"a2\"", "z = nan },\n  { id = \"a2\"",
         "fleet.anchors[0].z", "finite"),
    Case(F, "base_station = [0.0, 0.0, 2.0]", "base_station = [nan, 0.0, 2.0]",
         "fleet.base_station[0]", "finite"),
    Case(F, "base_station = [0.0, 0.0, 2.0]", "base_station = [0.0, 0.0]",
         "fleet.base_station", "length 3"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = []', "fleet.fixed_wings",
         "at least 1"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = ["fw 1"]',
         "fleet.fixed_wings[0]", "vehicle id"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = ["../fw1"]',
         "fleet.fixed_wings[0]", "vehicle id"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = ["fw1", "fw1"]', "fleet",
         "repeats"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = ["fw1", "base"]', "fleet",
         "repeats"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = "fw1"', "fleet.fixed_wings",
         "an array"),
    Case(F, 'fixed_wings = ["fw1", "fw2", "fw3"]', 'fixed_wings = [1, 2]',
         "fleet.fixed_wings[0]", "a string"),
    Case(F, "informed_fixed_wings = 2", "informed_fixed_wings = 5", "fleet.informed_fixed_wings",
         "at most the fleet's fixed-wings"),
    Case(F, "informed_fixed_wings = 2", "informed_fixed_wings = 0",
         "fleet.informed_fixed_wings"),
    Case(F, '"r15", "r16"]', '"r15", "r16", ' + ", ".join(f'"x{i}"' for i in range(80)) + "]",
         "fleet.relays", "at most 80"),
    Case(F, "{ id = \"a1\",", "{ ident = \"a1\",", "fleet.anchors[0].ident", "unknown key"),
    Case(F, "{ id = \"a1\", x = -25.0,", "{ x = -25.0,", "fleet.anchors[0].id",
         "missing required key"),
    Case(F, "scan_legs = true", "scan_legs = 1", "fleet.scan_legs", "a boolean"),
    # -- vehicle config
    Case(V, "kp = 1.6", "kp = nan", "lateral.kp", "finite"),
    Case(V, "ki = 0.006", "ki = inf", "longitudinal.ki", "finite"),
    Case(V, "k_path = 0.025", "k_path = -inf", "path.k_path", "finite"),
    Case(V, "cruise_mps = 25.0", "cruise_mps = nan", "speed.cruise_mps", "finite"),
    Case(V, "-5.779011127304892,", "nan,", "speed.curve[0]", "finite"),
    Case(V, "accel_sigma = 0.6", "accel_sigma = inf", "estimator.accel_sigma", "finite"),
    Case(V, "heartbeat_hz = 1.0", "heartbeat_hz = nan", "link.heartbeat_hz", "finite"),
    Case(V, "hfov_deg = 70.0", "hfov_deg = nan", "camera.hfov_deg", "finite"),
    Case(V, "bank_limit_deg = 50.0", "bank_limit_deg = 80.0", "lateral.bank_limit_deg"),
    Case(V, "kp = 1.6", "kp = -1.0", "lateral.kp", "[0, 100]"),
    Case(V, "turn_bank_deg = 30.0", "turn_bank_deg = 55.0", "path.turn_bank_deg",
         "lateral.bank_limit_deg"),
    Case(V, "cruise_mps = 25.0", "cruise_mps = 50.0", "speed.cruise_mps", "speed.max_mps"),
    Case(V, "max_mps = 35.0", "max_mps = 10.0", "speed.max_mps", "speed.min_mps"),
    Case(V, "p_min = 0.5", "p_min = 2.0", "speed.p_min"),
    Case(V, "target_system = 1", "target_system = 0", "link.target_system", "[1, 255]"),
    Case(V, "target_system = 1", "target_system = 1000", "link.target_system"),
    Case(V, "loss_timeout_s =", "loss_timeout_s = 0.0\n#", "link.loss_timeout_s"),
    Case(V, "width = 640", "width = 8", "camera.width"),
    Case(V, "width = 640", "width = 640.0", "camera.width", "an integer"),
    Case(V, "kp = 1.6", "kp = 'fast'", "lateral.kp", "a string"),
    Case(V, "[lateral]", "[lateral]\ngain = 1.0", "lateral.gain", "unknown key"),
    Case(V, "[lateral]\nkp = 1.6\nki = 0.02\nbank_limit_deg = 50.0", "", "lateral", "a table",
         top="lateral = 3"),
    Case(V, "curve = [", "curve = [1.0]\nx = [", "speed.x", "unknown key"),
    # -- scene style
    Case(ST, "haze = 0.4", "haze = nan", "haze", "finite"),
    Case(ST, "exposure = 1.0", "exposure = inf", "exposure", "finite"),
    Case(ST, "sea_color = [25, 70, 95]", "sea_color = [25, nan, 95]", "sea_color[1]", "finite"),
    Case(ST, "sea_color = [25, 70, 95]", "sea_color = [25, 700, 95]", "sea_color[1]",
         "[0, 255]"),
    Case(ST, "sea_color = [25, 70, 95]", "sea_color = [25, 70]", "sea_color", "length 3"),
    Case(ST, "cloud_cover = 0.45", "cloud_cover = 1.5", "cloud_cover", "[0, 1]"),
    Case(ST, "wave_length_m = 12.0", "wave_length_m = 0.0", "wave_length_m"),
    Case(ST, "blur_px = 0.8", "blur_px = 'soft'", "blur_px", "a string"),
    Case(ST, "haze = 0.4", "hase = 0.4", "hase", "unknown key"),
    Case(ST, "haze = 0.4", "", "haze", "missing required key"),
]

#: How each kind of file reaches the command line: the commands an operator runs with it.
COMMANDS = {
    "scenario": [["mission", "--no-live", "--scenario"], ["experiment", "coverage", "--scenario"],
                 ["experiment", "search", "--scenario"], ["plan", "--scenario"],
                 ["companion", "--scenario"]],
    "fleet": [["fleet", "up", "--quiet", "--scenario"], ["mission", "--no-live", "--scenario"]],
    "vehicle": [["companion", "--vehicle-config"], ["fly", "--inprocess", "--vehicle-config"],
                ["experiment", "coverage", "--vehicle"]],
    "style": [["dataset", "--n", "1", "--out", "data", "--styles"]],
}


def _one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and "Traceback" not in err, (argv, err)
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.kind}-{c.key}-{c.new[:24]}")
def test_a_broken_file_is_one_line_naming_file_and_key(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the commands' default output folders
    f = tmp_path / {"style": "style.toml", "vehicle": "vehicle.toml"}.get(case.kind,
                                                                          "scenario.toml")
    f.write_text(case.text())
    # Each case through one of the commands that read its kind, in turn (all of them are
    # covered across the table).
    cmds = COMMANDS[case.kind]
    cmd = cmds[CASES.index(case) % len(cmds)]
    out = ["--out", str(tmp_path / "out")] if cmd[0] in ("mission", "experiment") else []
    if cmd[0] == "fleet":
        out = ["--run", str(tmp_path / "run")]
    if cmd[0] == "plan":
        out = ["--out", str(tmp_path / "plan.png")]
    line = _one_line_exit_2(cmd + [str(f)] + out, capsys)
    assert line.startswith("albatross: error: ") and str(f) in line, line
    assert case.key in line and (case.says in line), line


def test_the_loaders_say_file_key_and_reason_in_that_order(tmp_path):
    f = tmp_path / "scenario.toml"
    f.write_text(SCENARIO.replace("[radar]\nx = 0.0", "[radar]\nx = nan"))
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    assert str(e.value) == f"{f}: radar.x: must be a finite number, got nan"
    v = tmp_path / "v.toml"
    v.write_text(VEHICLE.replace("kp = 1.6", "kp = inf"))
    with pytest.raises(ConfigError, match=re.escape(f"{v}: lateral.kp: must be a finite")):
        load_vehicle_config(v)
    s = tmp_path / "s.toml"
    s.write_text(STYLE.replace("haze = 0.4", "haze = -1.0"))
    with pytest.raises(ConfigError, match=re.escape(f"{s}: haze: must be in [0, 20], got -1")):
        load_style(s)


def test_a_200_km_zone_is_refused_at_once_with_the_estimated_duration(tmp_path):
    f = tmp_path / "scenario.toml"
    f.write_text(SCENARIO.replace("x_min = -1000.0", "x_min = -100000.0")
                 .replace("x_max = 1000.0", "x_max = 100000.0")
                 .replace("y_max = 2100.0", "y_max = 200100.0"))
    with pytest.raises(ConfigError, match=r"zone.y_max: must be in .*\(within 100 km of the"):
        load_scenario(f)
    f.write_text(SCENARIO.replace("x_min = -1000.0", "x_min = -50000.0")
                 .replace("x_max = 1000.0", "x_max = 50000.0")
                 .replace("y_max = 2100.0", "y_max = 99900.0"))
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    msg = str(e.value)
    assert "zone: 9980 km² takes ≈ 15 days to sweep once" in msg and "limit is 6.0 h" in msg, msg


def test_valid_files_load_as_before():
    s = load_scenario(default_scenario_path())
    assert s.fleet.base_station == (0.0, 0.0, 2.0) and len(s.fleet.anchors) == 4
    assert load_vehicle_config().speed.curve[1] == pytest.approx(50.767382605000705)
    for p in sorted(STYLE_DIR.glob("**/*.toml")):
        load_style(p)


class Section(msgspec.Struct, forbid_unknown_fields=True):
    lost_s: Annotated[float, Check(1.0, 600.0, why="a few missed heartbeats")] = 10.0
    unmeasured: float = float("nan")  # a default NaN is the code's: allowed


class Top(msgspec.Struct, forbid_unknown_fields=True):
    station: Section = msgspec.field(default_factory=Section)


def test_a_key_added_with_a_check_is_validated_and_a_default_nan_is_the_codes():
    assert decode_toml("", Top).station.lost_s == 10.0
    check_values(Top(), "code")
    with pytest.raises(ConfigError, match=r"^x.toml: station.lost_s: must be in \[1, 600\], got "
                       r"0 \(a few missed heartbeats\)$"):
        decode_toml("[station]\nlost_s = 0.0", Top, "x.toml")
    with pytest.raises(ConfigError, match="station.unmeasured: must be a finite number"):
        decode_toml("[station]\nunmeasured = nan", Top, "x.toml")


@pytest.mark.parametrize("argv", [["mission", "--seed", "-1"], ["fleet", "up", "--seed", "-3"],
                                  ["experiment", "search", "--seed", "x"],
                                  ["world", "--seed", str(MAX_SEED + 1)]])
def test_a_negative_or_huge_seed_is_a_usage_error_naming_the_option(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "argument --seed" in err and "Traceback" not in err, err


def test_fleet_up_refuses_a_fleet_too_large_to_start_and_a_seed_its_shims_overflow(
        tmp_path, capsys):
    from sitl.fleet.manifest import MAX_FLEET_VEHICLES

    f = tmp_path / "scenario.toml"
    more = ", ".join(f'"x{i}"' for i in range(60))
    f.write_text(SCENARIO.replace('"r15", "r16"]', f'"r15", "r16", {more}]'))
    load_scenario(f)  # a valid scenario (in-process missions fly it) ...
    line = _one_line_exit_2(["fleet", "up", "--quiet", "--scenario", str(f), "--run",
                             str(tmp_path / "run")], capsys)
    # ... but not one `fleet up` starts two processes a vehicle of
    assert f"{f}: fleet: 83 vehicles would start 168 processes" in line, line
    assert f"at most {MAX_FLEET_VEHICLES} vehicles" in line, line
    line = _one_line_exit_2(["fleet", "up", "--quiet", "--seed", str(MAX_SEED // 10),
                             "--run", str(tmp_path / "run")], capsys)
    assert "the built-in scenario: seed: must be at most" in line, line


def test_the_detector_names_a_broken_style(tmp_path, capsys):
    pytest.importorskip("torch")
    f = tmp_path / "style.toml"
    f.write_text(STYLE.replace("haze = 0.4", "haze = nan"))
    line = _one_line_exit_2(["detector", "eval", "--n", "1", "--style", str(f),
                             "--png", str(tmp_path / "c.png")], capsys)
    assert line == f"albatross: error: {f}: haze: must be a finite number, got nan", line
