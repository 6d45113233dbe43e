"""The deployment kit (``deploy/``): what an operator installs on a companion computer and
loads into an autopilot is what the project checks and simulates.

* Every parameter of the parameter files exists in the autopilot personality's table
  (ArduPilot's file against ``ardupilot``, PX4's against ``px4``), with the file's
  MAV_PARAM_TYPE where the file gives one, at a value the parameter takes; the SITL boots
  exactly the files; MAVProxy's own parser reads the ArduPilot file.
* The systemd units pass ``systemd-analyze verify`` (where it is installed) with their
  ExecStart pointed at this venv's ``albatross`` and their EnvironmentFile at the examples,
  and the command line they build from the example environment is one ``albatross``
  accepts; they restart a crash within a start limit, never an exit 2.
* The example vehicle config and Zenoh configs load; docs/deploy.md explains every kit
  parameter.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavparm

from albatross.cli import build_parser
from companion.param_file import DEPLOY_DIR, INT_TYPES, KIT_FILES, load_kit, load_param_file
from companion.vehicle import load_vehicle_config
from sitl.autopilot.personality import AIRFRAME_PARAMS, personality

ROOT = DEPLOY_DIR.parent
SYSTEMD = DEPLOY_DIR / "systemd"
UNITS = {"albatross-companion.service": "companion.env.example",
         "albatross-groundstation.service": "groundstation.env.example"}
VENV_ALBATROSS = Path(sys.executable).parent / "albatross"
INSTALLED_ALBATROSS = "/opt/albatross/.venv/bin/albatross"


@pytest.mark.parametrize("autopilot", sorted(KIT_FILES))
def test_every_kit_parameter_is_in_the_personality_table_with_its_type(autopilot: str):
    kit = load_kit(autopilot)
    table = personality(autopilot).params
    assert kit.autopilot == autopilot and kit.params
    missing = [name for name in kit.params if name not in table]
    assert not missing, f"{kit.path.name}: not in the {autopilot} personality: {missing}"
    for p in kit.params.values():
        if p.ptype is not None:
            assert p.ptype == table[p.name].type, (p.name, p.ptype, table[p.name].type)


@pytest.mark.parametrize("autopilot", sorted(KIT_FILES))
def test_kit_values_are_values_the_parameters_take(autopilot: str):
    kit = load_kit(autopilot)
    for p in kit.params.values():
        spec = personality(autopilot).params[p.name]
        if spec.type in INT_TYPES:
            lo, hi = INT_TYPES[spec.type]
            assert p.value.is_integer() and lo <= p.value <= hi, p
        if spec.values:
            assert p.value in spec.values, (p.name, p.value, spec.values)
        if spec.lo is not None:
            assert p.value >= spec.lo, p
        if spec.hi is not None:
            assert p.value <= spec.hi, p


def test_the_sitl_boots_the_kit_files_themselves():
    for autopilot in KIT_FILES:
        assert AIRFRAME_PARAMS[autopilot] == load_kit(autopilot).values()


def test_mavproxy_reads_the_ardupilot_file_as_the_kit_does(tmp_path: Path):
    kit = load_kit("ardupilot")
    parsed = mavparm.MAVParmDict()
    assert parsed.load(str(kit.path))
    assert dict(parsed) == kit.values()


def test_the_qgroundcontrol_file_has_five_tab_fields_per_parameter_line():
    # QGroundControl splits a line on tabs and skips any that is not 5 fields; the first is
    # the vehicle's system id, which must match the vehicle's.
    lines = [ln for ln in load_kit("px4").path.read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    assert lines and all(len(ln.split("\t")) == 5 for ln in lines)
    assert {ln.split("\t")[0] for ln in lines} == {"1"}


def test_a_malformed_file_is_refused_naming_the_line(tmp_path: Path):
    from albatross.config import ConfigError

    bad = tmp_path / "bad.parm"
    bad.write_text("SERIAL2_BAUD 921\n#@ reboot\nSERIAL2_BAUD 57\n")
    with pytest.raises(ConfigError, match=r"bad.parm:3: SERIAL2_BAUD again"):
        load_param_file(bad)
    bad.write_text("#@ maybe\nX 1\n")
    with pytest.raises(ConfigError, match=r"bad.parm:1: unknown directive"):
        load_param_file(bad)
    q = tmp_path / "bad.params"
    q.write_text("1\t1\tMAV_1_MODE\t2.5\t6\n")
    with pytest.raises(ConfigError, match=r"bad.params:1: MAV_1_MODE is an integer type"):
        load_param_file(q)


def _env(path: Path) -> dict[str, str]:
    env = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            key, _, value = line.partition("=")
            env[key.strip()] = value.strip()
    return env


def _exec_start(unit: Path) -> str:
    (line,) = [ln for ln in unit.read_text().splitlines() if ln.startswith("ExecStart=")]
    return line.removeprefix("ExecStart=")


def _argv(command: str, env: dict[str, str]) -> list[str]:
    """systemd's expansion: ``${X}`` is one word, ``$X`` is split at spaces."""
    argv: list[str] = []
    for word in command.split():
        m = re.fullmatch(r"\$\{(\w+)\}|\$(\w+)", word)
        if m and m.group(1):
            argv.append(env[m.group(1)])
        elif m:
            argv.extend(env[m.group(2)].split())
        else:
            argv.append(word)
    return argv


@pytest.mark.parametrize("unit", sorted(UNITS))
def test_the_unit_builds_a_command_line_albatross_accepts(unit: str):
    env = _env(SYSTEMD / UNITS[unit])
    if "ALBATROSS_EPOCH" in env:
        assert env["ALBATROSS_EPOCH"] == ""  # to be set per campaign: the unit refuses empty
        env["ALBATROSS_EPOCH"] = "1700000000"
    argv = _argv(_exec_start(SYSTEMD / unit), env)
    assert argv[0] == INSTALLED_ALBATROSS
    args = build_parser(argv[1:]).parse_args(argv[1:])
    if unit == "albatross-companion.service":
        assert args.mavlink == "serial:/dev/ttyAMA0:921600" and args.await_plan
        assert args.vehicle == "fw1" and args.bus.startswith("zenoh:/etc/albatross/")
        assert args.camera == "0" and args.ranging.startswith("serial:///dev/")
    else:
        assert args.bus == "zenoh:/etc/albatross/zenoh-station.json5"


def _unit_sections(unit: Path) -> dict[str, dict[str, str]]:
    """[Section] -> key -> value (the last of a repeated key, as systemd takes these)."""
    out: dict[str, dict[str, str]] = {}
    sec = out.setdefault("", {})
    for line in unit.read_text().splitlines():
        if line.startswith("[") and line.endswith("]"):
            sec = out.setdefault(line[1:-1], {})
        elif "=" in line and not line.startswith("#"):
            key, _, value = line.partition("=")
            sec[key.strip()] = value.strip()
    return out


@pytest.mark.parametrize("unit", sorted(UNITS))
def test_the_unit_restarts_a_crash_within_bounds_but_not_a_configuration_error(unit: str):
    # What `fleet up`'s supervisor does in SITL (sitl/fleet/supervisor.py), here without
    # systemd-analyze: the start limit is a [Unit] key (systemd >= 230 ignores it in
    # [Service]), and exit 2 is the CLI's configuration error.
    from sitl.fleet.supervisor import CONFIG_ERROR_EXIT

    u = _unit_sections(SYSTEMD / unit)
    svc = u["Service"]
    assert svc["Restart"] == "on-failure" and float(svc["RestartSec"]) > 0
    assert svc["RestartPreventExitStatus"] == str(CONFIG_ERROR_EXIT)
    assert 0 < int(u["Unit"]["StartLimitBurst"]) <= 10
    assert float(u["Unit"]["StartLimitIntervalSec"]) > 0
    assert "StartLimitBurst" not in svc and "StartLimitIntervalSec" not in svc


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is not installed here")
@pytest.mark.parametrize("unit", sorted(UNITS))
def test_the_units_pass_systemd_analyze_verify(tmp_path: Path, unit: str):
    text = (SYSTEMD / unit).read_text()
    for key in ("Restart=on-failure", "RestartSec=", "RestartPreventExitStatus=2",
                "StandardOutput=journal", "User=", "After=network-online.target",
                "EnvironmentFile=/etc/albatross/"):
        assert key in text, key
    if unit == "albatross-companion.service":
        assert "SupplementaryGroups=dialout" in text
    # The paths of an install, here: verify checks that ExecStart is an executable, and a
    # path that does not exist on this machine would only say that.
    assert INSTALLED_ALBATROSS in text and VENV_ALBATROSS.exists()
    text = text.replace(INSTALLED_ALBATROSS, str(VENV_ALBATROSS))
    text = re.sub(r"EnvironmentFile=/etc/albatross/\S+",
                  f"EnvironmentFile={SYSTEMD / UNITS[unit]}", text)
    copy = tmp_path / unit
    copy.write_text(text)
    out = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert not re.search(r"[Uu]nknown|[Ii]nvalid|[Ff]ailed", out.stderr), out.stderr
    # And the unmodified unit fails only for the install path it names.
    copy.write_text((SYSTEMD / unit).read_text())
    out = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 or INSTALLED_ALBATROSS in out.stderr, out.stderr


def test_the_example_vehicle_config_loads_with_a_camera_calibration():
    cfg = load_vehicle_config(DEPLOY_DIR / "vehicle.example.toml")
    assert cfg.lateral.bank_limit_deg == 50.0
    assert cfg.link.autopilot == "auto"
    assert (cfg.camera.width, cfg.camera.height) == (640, 360) and cfg.camera.calibrated
    # The kit's roll limits let the example's course loop bank as far as it asks.
    assert AIRFRAME_PARAMS["ardupilot"]["ROLL_LIMIT_DEG"] >= cfg.lateral.bank_limit_deg
    assert AIRFRAME_PARAMS["px4"]["FW_R_LIM"] >= cfg.lateral.bank_limit_deg


@pytest.mark.parametrize("name", ["vehicle.json5", "station.json5"])
def test_the_zenoh_configs_load(name: str):
    import zenoh

    cfg = zenoh.Config.from_file(str(DEPLOY_DIR / "zenoh" / name))
    # The station is the router the vehicles are clients of (docs/deploy.md, "Authenticated bus").
    assert cfg.get_json("mode") == {"vehicle.json5": '"client"', "station.json5": '"router"'}[name]
    assert cfg.get_json("scouting/multicast/enabled") == "false"


def test_docs_deploy_explains_every_kit_parameter():
    text = (ROOT / "docs" / "deploy.md").read_text()
    for autopilot in KIT_FILES:
        for name in load_kit(autopilot).params:
            assert f"`{name}`" in text, name
