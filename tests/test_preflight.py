"""``albatross preflight`` against the SITL autopilot personalities, and its judgements.

The end-to-end cases run ``albatross sitl --personality X`` as a process, booted with the
deployment kit's parameter file (what the operator loads), with one parameter set wrong by
``--param``, and nowhere at all; ``albatross preflight`` is a process too, reading the
parameters back over UDP, asking for the streams as the companion asks and measuring them.
One more runs over a serial line at 921600 baud, paced as a UART is (two pseudo-terminals
joined like a null-modem cable: tests/test_serial_link.py), as TELEM2 is wired. The shims run
in real time (the rates are measured in wall seconds), all at once, and so do the
preflights: the file takes about as long as one preflight (~6 s) plus the shims' start.

The judgements are pure functions; their cases below need no link. The station check reads
the ground station's status by its key and fields without importing the station: a real
``StationStatus`` through a memory bus holds the two together.
"""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sitl_procs import ENV, EXE, free_udp_ports, stop
from test_serial_link import NullModem

from companion.autopilots import ARDUPLANE, PX4_FW
from companion.bus import MemoryHub
from companion.param_file import load_kit
from companion.preflight import (
    STATION_STATUS_KEY,
    STATION_STATUS_VERSION,
    Preflight,
    PreflightOptions,
    Report,
    Status,
    compare_params,
    judge_bank_limit,
    judge_station,
    judge_streams,
    judge_timesync,
    read_station_status,
)

#: Each case's own limit on the autopilot's HEARTBEAT [s]; the unreachable one waits it out.
TIMEOUT_S = 8.0
UNREACHABLE_TIMEOUT_S = 1.5


@dataclass
class Run:
    rc: int
    out: str
    wall_s: float


def _shim(personality: str, link: str, extra: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        EXE + ["sitl", "--personality", personality, "--realtime", "--duration", "120",
               "--mavlink", link, *extra],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_started(proc: subprocess.Popen, what: str) -> None:
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if lines.get(timeout=0.5).startswith("sitl "):
                return
        except queue.Empty:
            if proc.poll() is not None:
                break
    raise AssertionError(f"{what} did not start")


def _preflight(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(EXE + ["preflight", *args], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@pytest.fixture(scope="module")
def runs() -> dict[str, Run]:
    """Every end-to-end case, run at once: name -> (exit status, output, wall seconds)."""
    cases = {
        "ardupilot": ("ardupilot", []),
        "ardupilot_baud": ("ardupilot", ["--param", "SERIAL2_BAUD=57"]),
        "px4": ("px4", []),
        "px4_ev": ("px4", ["--param", "EKF2_EV_CTRL=0"]),
    }
    ports = free_udp_ports(len(cases) + 1)  # and one nobody sends to
    links = {name: f"udpout:127.0.0.1:{port}" for name, port in zip(cases, ports, strict=False)}
    listen = {name: f"udpin:127.0.0.1:{port}" for name, port in zip(cases, ports, strict=False)}
    line = NullModem()
    cases["serial"] = ("ardupilot", [])
    links["serial"] = f"serial:{line.name(0)}:921600"
    listen["serial"] = f"serial:{line.name(1)}"  # the baud from --baud below
    shims = {name: _shim(pers, links[name], extra) for name, (pers, extra) in cases.items()}
    out: dict[str, Run] = {}
    try:
        for name, proc in shims.items():
            _wait_started(proc, f"albatross sitl ({name})")
        procs = {name: (_preflight(["--mavlink", listen[name], "--baud", "921600",
                                    "--timeout", str(TIMEOUT_S)]), time.monotonic())
                 for name in cases}
        procs["unreachable"] = (_preflight(["--mavlink", f"udpin:127.0.0.1:{ports[-1]}",
                                            "--timeout", str(UNREACHABLE_TIMEOUT_S)]),
                                time.monotonic())

        def finish(name: str, proc: subprocess.Popen, t0: float) -> None:
            text, _ = proc.communicate(timeout=60)
            out[name] = Run(proc.returncode, text, time.monotonic() - t0)

        waits = [threading.Thread(target=finish, args=(name, proc, t0))
                 for name, (proc, t0) in procs.items()]
        for th in waits:
            th.start()
        for th in waits:
            th.join()
    finally:
        for proc in shims.values():
            stop(proc)
        line.close()
    return out


def _row(run: Run, check: str) -> str:
    """The table's line for ``check`` (its first line)."""
    for line in run.out.splitlines():
        cells = [c.strip() for c in line.strip("│ ").split("│")]
        if cells and cells[0] == check:
            return line
    raise AssertionError(f"no row {check!r} in:\n{run.out}")


@pytest.mark.sitl
@pytest.mark.parametrize("name", ["ardupilot", "px4", "serial"])
def test_the_kit_loaded_is_a_go(runs: dict[str, Run], name: str) -> None:
    run = runs[name]
    assert run.rc == 0, run.out
    assert "GO: every check asked for passed" in run.out
    label = "PX4 fixed-wing 1.15" if name == "px4" else "ArduPlane 4.5"
    assert label in _row(run, "autopilot link") and "GO" in _row(run, "autopilot link")
    n = len(load_kit("px4" if name == "px4" else "ardupilot").params)
    assert f"{n} of {n} as" in _row(run, "parameters")
    for check in ("streams", "time sync"):
        assert " GO " in _row(run, check), run.out
    assert "not asked (--camera)" in _row(run, "camera")
    assert "not asked (--bus)" in _row(run, "ground station")
    if name == "serial":
        assert "on serial:/dev/" in _row(run, "autopilot link") and ":921600" in run.out


@pytest.mark.sitl
@pytest.mark.parametrize(("name", "param", "read", "fix"), [
    ("ardupilot_baud", "SERIAL2_BAUD", "57, kit 921",
     "param set SERIAL2_BAUD 921; reboot the autopilot"),
    ("px4_ev", "EKF2_EV_CTRL", "0, kit 5", "param set EKF2_EV_CTRL 5"),
])
def test_one_wrong_parameter_is_named_with_its_fix(runs: dict[str, Run], name: str,
                                                   param: str, read: str, fix: str) -> None:
    run = runs[name]
    assert run.rc == 1, run.out
    row = _row(run, f"param {param}")
    assert "NO-GO" in row and read in row and fix in row
    assert f"NO-GO: param {param}, parameters" in run.out
    # Only that one: the rest of the kit reads back as loaded.
    assert sum(line.lstrip("│ ").startswith("param ") for line in run.out.splitlines()) == 1


@pytest.mark.sitl
def test_an_unreachable_autopilot_is_a_no_go_naming_the_link_within_the_timeout(
        runs: dict[str, Run]) -> None:
    run = runs["unreachable"]
    assert run.rc == 1
    row = _row(run, "autopilot link")
    assert "NO-GO" in row and "no autopilot HEARTBEAT on udpin:127.0.0.1:" in row
    assert "not run: no autopilot link" in _row(run, "parameters")
    assert "NO-GO: autopilot link" in run.out
    # The process's start (imports) on top of the wait; nothing waits longer.
    assert run.wall_s < UNREACHABLE_TIMEOUT_S + 8.0, run.wall_s


def test_a_malformed_connection_string_is_a_usage_error() -> None:
    out = subprocess.run(EXE + ["preflight", "--mavlink", "serial:"], env=ENV,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "no serial device" in out.stderr
    out = subprocess.run(EXE + ["preflight", "--mavlink", "udpin:127.0.0.1:14550", "--vehicle",
                                "deploy/vehicle.example.toml"],
                         env=ENV, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--vehicle-config" in out.stderr
    out = subprocess.run(EXE + ["preflight", "--mavlink", "udpin:127.0.0.1:14550", "--vehicle",
                                "fw99"], env=ENV, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "fw99: not in the scenario's fleet" in out.stderr


# -- the judgements -------------------------------------------------------------------------------
def test_parameters_compare_ints_exactly_floats_to_real32_and_optional_ones_may_be_absent():
    kit = load_kit("ardupilot")
    read = {p.name: (p.value, 2) for p in kit.params.values() if p.optional is None}
    read["ROLL_LIMIT_DEG"] = (50.0000004, 9)  # REAL32 rounding
    rows = compare_params(kit, read)
    assert [r.status for r in rows] == [Status.GO]
    assert "GUIDED_TIMEOUT absent (absent before ArduPlane 4.7" in rows[0].detail
    read["FS_LONG_ACTN"] = (1.0, 2)
    read["ROLL_LIMIT_DEG"] = (45.0, 9)
    del read["VISO_TYPE"]
    rows = {r.name: r for r in compare_params(kit, read)}
    assert rows["param FS_LONG_ACTN"].fix == "param set FS_LONG_ACTN 0"
    assert rows["param ROLL_LIMIT_DEG"].detail == "45, kit 50"
    assert "no answer" in rows["param VISO_TYPE"].detail
    assert rows["parameters"].status is Status.NO_GO and "3 differ" in rows["parameters"].detail


def test_streams_pass_at_their_rate_fall_back_when_refused_and_name_the_slow_one():
    req = {r.name: r.hz for r in ARDUPLANE.streams}
    states = {name: "seen" for name in req}
    rates = dict(req)
    assert [r.status for r in judge_streams(ARDUPLANE.streams, states, rates, "ardupilot")] \
        == [Status.GO]
    # No HIGHRES_IMU in this build: RAW_IMU and SCALED_IMU instead; no position yet.
    states["HIGHRES_IMU"] = "refused"
    rates.update({"HIGHRES_IMU": 0.0, "RAW_IMU": 25.0, "SCALED_IMU": 24.9,
                  "GLOBAL_POSITION_INT": 0.0})
    (row,) = judge_streams(ARDUPLANE.streams, states, rates, "ardupilot")
    assert row.status is Status.GO
    assert "HIGHRES_IMU refused (instead RAW_IMU 25.0/25 Hz, SCALED_IMU 24.9/25 Hz)" in row.detail
    rates["ATTITUDE"] = 4.0
    rows = judge_streams(PX4_FW.streams, states, rates, "px4")
    assert [r.name for r in rows] == ["stream ATTITUDE", "streams"]
    assert "4.0 Hz, the companion asks 25 Hz" in rows[0].detail and "MAV_1_MODE 2" in rows[0].fix


def test_timesync_and_bank_limit():
    assert judge_timesync(None, None).status is Status.NO_GO
    assert judge_timesync(0.004, 12.5).status is Status.GO
    assert judge_timesync(0.6, 12.5).status is Status.NO_GO
    assert judge_bank_limit(50.0, "ROLL_LIMIT_DEG", 50.0, "v.toml").status is Status.GO
    low = judge_bank_limit(50.0, "ROLL_LIMIT_DEG", 45.0, "v.toml")
    assert low.status is Status.NO_GO and low.fix == "param set ROLL_LIMIT_DEG 50"
    assert judge_bank_limit(50.0, "FW_R_LIM", None, "v.toml").status is Status.SKIPPED


def test_the_verdict_needs_a_check_that_ran_and_none_failed():
    assert not Report().go
    rep = Report([judge_timesync(0.004, 1.0), judge_bank_limit(50, "FW_R_LIM", None, "v")])
    assert rep.go and rep.exit_code == 0
    rep.results.append(judge_timesync(None, None))
    assert not rep.go and rep.exit_code == 1


def test_the_station_status_is_read_by_its_key_and_fields_over_the_bus(monkeypatch):
    """A real StationStatus, as the station publishes it, reaches a preflight on the mesh."""
    from groundstation import local_wire as op

    assert (STATION_STATUS_KEY, STATION_STATUS_VERSION) == (op.STATUS_KEY,
                                                            op.OPERATOR_VERSION)
    view = op.VehicleView("fw1", 101, 3, 0, 1.0, 0.0, 0.0, 100.0, 3.0, 4)
    payload = op.encode(op.StationStatus(op.OPERATOR_VERSION, 12.5, [view]))
    st = read_station_status(payload)
    assert st == {"t": 12.5, "phase": "idle", "vehicles": {101: "fw1"}}
    assert read_station_status(b"\x01\x02") is None
    assert judge_station(None, 5.0, 101, "fw1").status is Status.NO_GO
    assert "hears fw1" in judge_station(st, 5.0, 101, "fw1").detail

    hub = MemoryHub()
    station = hub.connect(0)

    def open_bus(spec: str, node: int):
        assert (spec, node) == ("memory://mesh", 101)
        bus = hub.connect(node)
        poll = bus.poll

        def poll_after_the_station_spoke() -> int:
            station.publish(op.STATUS_KEY, payload)  # twice a second, as the station does
            return poll()

        bus.poll = poll_after_the_station_spoke  # type: ignore[method-assign]
        return bus

    monkeypatch.setattr("companion.bus.open_bus", open_bus)
    pf = Preflight(PreflightOptions(mavlink="udpin:127.0.0.1:1", bus="memory://mesh",
                                    vehicle="fw1", timeout=2.0))
    pf._bus()
    rows = {r.name: r for r in pf.report.results}
    assert rows["mesh"].status is Status.GO
    station_row = rows["ground station"]
    assert station_row.status is Status.GO and "hears fw1" in station_row.detail


def test_the_camera_gives_a_frame_in_the_pinhole_and_a_wrong_size_is_named(tmp_path: Path):
    import cv2

    from companion.camera_model import CameraSpec

    video = tmp_path / "frames.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 180))
    for i in range(3):
        w.write(np.full((180, 320, 3), 60 * i, np.uint8))
    w.release()

    class Config:
        camera = CameraSpec(width=320, height=180)

    pf = Preflight(PreflightOptions(mavlink="udpin:127.0.0.1:1", camera=str(video)))
    pf.vehicle_config = Config()
    pf._camera()
    (row,) = pf.report.results
    assert row.status is Status.GO and "a 320×180 frame" in row.detail
    assert pf.frame is not None and pf.frame.shape == (180, 320, 3)
    pf = Preflight(PreflightOptions(mavlink="udpin:127.0.0.1:1",
                                    camera=str(tmp_path / "none.avi")))
    pf._camera()
    assert pf.report.results[0].status is Status.NO_GO

    # A lens calibration measured at another resolution is refused with the first frame:
    # a no-go row naming it, not an error that ends the preflight.
    class Calibrated:
        camera = CameraSpec(width=320, height=180, matrix=(1400.0, 1400.0, 959.5, 539.5))

    pf = Preflight(PreflightOptions(mavlink="udpin:127.0.0.1:1", camera=str(video)))
    pf.vehicle_config = Calibrated()
    pf._camera()
    (row,) = pf.report.results
    assert row.status is Status.NO_GO and "principal point" in row.detail, row
    assert "calibrate" in row.fix


def test_the_detector_loads_and_runs_on_the_frame():
    pf = Preflight(PreflightOptions(mavlink="udpin:127.0.0.1:1", camera="0"))
    pf.frame = np.zeros((360, 640, 3), np.uint8)
    pf._detector()
    (row,) = pf.report.results
    assert row.status is Status.GO, row
    assert "the camera's frame in" in row.detail and "0 boxes" in row.detail
