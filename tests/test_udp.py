"""Two processes over real UDP sockets: the shim, the companion, a plain MAVLink client."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from sitl_procs import ENV, EXE, free_udp_ports, stop

pytestmark = pytest.mark.sitl


def test_plain_mavutil_client_sees_heartbeat_and_attitude_and_errors_counted():
    p_comp, p_gcs = free_udp_ports(2)
    shim = subprocess.Popen(EXE + ["sitl", "--realtime", "--mavlink", f"udpin:127.0.0.1:{p_comp}",
                                   "--mavlink", f"udpout:127.0.0.1:{p_gcs}"], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_gcs}")
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None and hb.type == mavutil.mavlink.MAV_TYPE_FIXED_WING
        att = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=5)
        assert att is not None
        # Garbage on the companion port is counted (SYS_STATUS errors_comm), never fatal.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(20):
                s.sendto(b"\xfd\x20" + os.urandom(60), ("127.0.0.1", p_comp))
        deadline = time.monotonic() + 10
        errors = 0
        while time.monotonic() < deadline and errors == 0:
            st = gcs.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            errors = st.errors_comm if st is not None else 0
        assert errors > 0
        assert shim.poll() is None  # still running
        assert gcs.recv_match(type="ATTITUDE", blocking=True, timeout=5) is not None
    finally:
        gcs.close()
        stop(shim)


def test_companion_reports_link_loss_within_2s_when_autopilot_dies(tmp_path: Path):
    (port,) = free_udp_ports(1)
    shim = subprocess.Popen(EXE + ["sitl", "--lockstep", "--mavlink", f"udpin:127.0.0.1:{port}"],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    comp = subprocess.Popen(EXE + ["companion", "--mavlink", f"udpout:127.0.0.1:{port}",
                                   "--log", str(tmp_path / "c.csv")],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # Wait until the companion is flying (its log grows).
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if (tmp_path / "c.csv").exists() and (tmp_path / "c.csv").stat().st_size > 20000:
                break
            time.sleep(0.1)
        else:
            pytest.fail("companion never started flying")
        shim.kill()
        t_kill = time.monotonic()
        assert comp.stderr is not None
        line = ""
        while "link lost" not in line:
            line = comp.stderr.readline()
            assert line, "companion ended without reporting link loss"
        assert time.monotonic() - t_kill <= 2.5  # 2 s timeout + scheduling slack
        time.sleep(0.5)
        assert comp.poll() is None  # it did not crash; it keeps waiting for the autopilot
    finally:
        stop(comp)
        stop(shim)


def test_fly_two_processes_lockstep(tmp_path: Path):
    out = tmp_path / "run"
    res = subprocess.run(EXE + ["fly", "--out", str(out), "--json"], env=ENV,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    for key in ("cross_track_rms_m", "cross_track_max_m", "altitude_rms_m", "speed_rms_mps",
                "sim_time_s", "wall_time_s", "realtime_factor"):
        assert key in summary
    assert summary["mode"] == "lockstep-udp"
    assert summary["cross_track_rms_m"] <= 3.0 and summary["cross_track_max_m"] <= 10.0
    assert summary["altitude_rms_m"] <= 2.0 and summary["speed_rms_mps"] <= 1.0
    assert summary["realtime_factor"] > 3.0  # lockstep runs faster than real time
    for name in ("fw1.tlog", "fw1.shim.tlog", "fw1.truth.csv", "fw1.companion.csv",
                 "ground_track.png", "mission.toml"):
        assert (out / name).stat().st_size > 0, name
    dump = subprocess.run([str(Path(sys.executable).with_name("mavlogdump.py")), "--types",
                           "SET_ATTITUDE_TARGET", str(out / "fw1.tlog")],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0
    assert dump.stdout.count("SET_ATTITUDE_TARGET") > 1000
