"""The companion program in its relay role, as a process on a real Zenoh mesh."""

import os
import socket
import subprocess
import sys
import time

import pytest

from companion import wire
from companion.bus import ZenohBus, send, subscribe_messages, zenoh_loopback_config
from companion.ranging import format_line

EXE = [sys.executable, "-m", "albatross.cli"]
ENV = dict(os.environ, PYTHONUNBUFFERED="1")
R1 = 21  # mesh id of relay r1 in the default scenario


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.sitl
def test_relay_process_shares_ranges_announces_itself_and_forwards():
    p_mav, p_rng = free_port(), free_port()
    z_relay, z_test = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_STREAM)
    shim = subprocess.Popen(EXE + ["sitl", "--vehicle", "r1", "--kind", "multirotor",
                                   "--lockstep", "--mavlink", f"udpin:127.0.0.1:{p_mav}",
                                   "--start", "100,300,0", "--altitude", "40"],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    comp = subprocess.Popen(EXE + ["companion", "--vehicle", "r1", "--position", "100,300,40",
                                   "--mavlink", f"udpout:127.0.0.1:{p_mav}",
                                   "--bus", "zenoh:" + zenoh_loopback_config(z_relay),
                                   "--ranging", f"udp://127.0.0.1:{p_rng}",
                                   "--epoch", str(time.time())],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    bus = ZenohBus(zenoh_loopback_config(z_test, [z_relay]), node_id=101)
    got: list[wire.Message] = []
    subscribe_messages(bus, got.append)
    radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + 40
        seq = 0
        ms = 0
        while time.monotonic() < deadline:
            ms += 200
            radio.sendto(format_line(ms, 101, 123.4), ("127.0.0.1", p_rng))
            if ms % 1000 == 0:  # our own 1 Hz state, for the relay to forward
                send(bus, wire.State(sender=101, seq=seq, t=1.0 + seq,
                                     role=wire.Role.FIXED_WING))
                seq += 1
            bus.poll()
            kinds = {(type(m).__name__, m.sender, m.hops) for m in got}
            if {("State", R1, 0), ("RangeSet", R1, 0), ("PositionEstimate", R1, 0),
                    ("State", 101, 1)} <= kinds:
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"missing mesh traffic; heard {sorted(kinds)}")
        state = next(m for m in got if isinstance(m, wire.State) and m.sender == R1)
        assert state.role == wire.Role.RELAY and (state.x, state.y) == (100.0, 300.0)
        rs = next(m for m in got if isinstance(m, wire.RangeSet) and m.sender == R1)
        assert rs.peers == [101] and rs.ranges[0] == pytest.approx(123.4)
        est = next(m for m in got if isinstance(m, wire.PositionEstimate) and m.sender == R1)
        assert est.agent == R1 and est.tier == 3  # no range to a Tier 1 anchor
        assert comp.poll() is None
    finally:
        radio.close()
        bus.close()
        for p in (comp, shim):
            p.terminate()
            p.wait(timeout=10)


def test_unknown_vehicle_is_a_clear_error():
    res = subprocess.run(EXE + ["companion", "--vehicle", "zz9"], env=ENV,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "zz9" in res.stderr and "fleet" in res.stderr
