import logging
import os
import select
import sys
import time
import tty

import pytest
from pymavlink import mavutil

from companion.mavio import (
    COMPANION_COMPONENT_ID,
    DEFAULT_BAUD,
    MavEndpoint,
    SerialTransport,
    TlogWriter,
    addressed_to,
    mavlink2,
    memory_pipe,
    open_transport,
    parse_connection,
)


def _pair():
    a, b = memory_pipe()
    return MavEndpoint(a, 1, 1, name="a"), MavEndpoint(b, 1, COMPANION_COMPONENT_ID, name="b")


def test_roundtrip_is_real_mavlink2():
    ea, eb = _pair()
    ea.send(mavlink2.MAVLink_attitude_message(40, 0.1, -0.2, 1.0, 0.01, 0.02, 0.03))
    raw = eb.transport._inbox[0]
    assert raw[0] == 0xFD  # MAVLink 2 start-of-frame
    (m,) = eb.poll()
    assert m.get_type() == "ATTITUDE" and m.time_boot_ms == 40
    assert abs(m.pitch + 0.2) < 1e-6 and m.get_srcSystem() == 1


def test_malformed_bytes_are_counted_and_dropped(caplog):
    ea, eb = _pair()
    caplog.set_level(logging.DEBUG)
    ea.transport.write(b"\xfd\x09garbage-not-mavlink\x00\x01\x02" * 20)
    good = mavlink2.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3)
    frame = bytearray(good.pack(ea.mav))
    frame[-1] ^= 0xFF  # corrupt the CRC
    ea.transport.write(bytes(frame))
    for k in range(5):
        ea.send(mavlink2.MAVLink_attitude_message(100 + k, 0, 0, 0, 0, 0, 0))
    msgs = eb.poll()
    assert eb.rx_errors > 0
    assert [m.time_boot_ms for m in msgs][-4:] == [101, 102, 103, 104]
    assert all(m.get_type() == "ATTITUDE" for m in msgs)


def test_tlog_is_readable_by_mavutil(tmp_path):
    path = tmp_path / "x.tlog"
    a, b = memory_pipe()
    t = [0.0]
    ep = MavEndpoint(a, 1, 1, tlog=TlogWriter(path, epoch_us=1_700_000_000_000_000),
                     time_source=lambda: t[0])
    for k in range(10):
        t[0] = k * 0.04
        ep.send(mavlink2.MAVLink_attitude_message(k * 40, 0.1, 0.2, 0.3, 0, 0, 0))
    ep.close()
    log = mavutil.mavlink_connection(str(path))
    got = []
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        got.append((m.time_boot_ms, round(m._timestamp - 1_700_000_000, 3)))
    assert got == [(k * 40, round(k * 0.04, 3)) for k in range(10)]


# == connection strings ============================================================================
@pytest.mark.parametrize("text, baud, want", [
    ("serial:/dev/ttyAMA0:921600", None, ("serial", "/dev/ttyAMA0", 921600)),
    ("serial:/dev/ttyAMA0", None, ("serial", "/dev/ttyAMA0", DEFAULT_BAUD)),
    ("serial:/dev/ttyACM0", 57600, ("serial", "/dev/ttyACM0", 57600)),
    ("/dev/ttyACM0:921600", None, ("serial", "/dev/ttyACM0", 921600)),
    ("/dev/ttyUSB0", 115200, ("serial", "/dev/ttyUSB0", 115200)),
    ("/dev/ttyUSB0:115200", 115200, ("serial", "/dev/ttyUSB0", 115200)),  # the same twice: fine
    ("udpin:0.0.0.0:14550", None, ("udpin", "0.0.0.0", 14550)),
    ("udpout:127.0.0.1:14551", 57600, ("udpout", "127.0.0.1", 14551)),  # --baud: serial only
    ("udp:127.0.0.1:14550", None, ("udp", "127.0.0.1", 14550)),
    ("tcp:localhost:5760", None, ("tcp", "localhost", 5760)),
    ("tcpin:0.0.0.0:5760", None, ("tcpin", "0.0.0.0", 5760)),
])
def test_connection_strings(text, baud, want):
    spec = parse_connection(text, baud)
    got = (spec.kind, spec.device, spec.baud) if spec.kind == "serial" else (
        spec.kind, spec.host, spec.port)
    assert got == want


def test_a_device_path_with_colons_is_a_device_when_it_exists(tmp_path):
    dev = tmp_path / "usb-0:1.2:1"  # /dev/serial/by-path names look like this
    dev.touch()
    spec = parse_connection(f"serial:{dev}")
    assert spec.device == str(dev) and spec.baud == DEFAULT_BAUD


@pytest.mark.parametrize("text, baud, words", [
    ("/dev/ttyACM0:921600", 57600, ["baud 921600 in the string", "--baud 57600", "disagree"]),
    ("serial:/dev/ttyAMA0:92160", None, ["bad baud 92160", "921600"]),
    ("serial:/dev/ttyAMA0", 12345, ["bad baud 12345", "(--baud)"]),
    ("serial:/dev/null:fast", None, ["bad baud `fast`", "not a number"]),
    ("serial:", None, ["no serial device"]),
    ("serial:ttyAMA0", None, ["`ttyAMA0` is not a path"]),
    ("udpin:127.0.0.1:99999", None, ["bad port 99999", "1..65535"]),
    ("udpout:127.0.0.1:x", None, ["bad port `x`", "not a number"]),
    ("tcp:5760", None, ["expected tcp:HOST:PORT"]),
    ("udpbcast:1.2.3.4:5", None, ["unknown scheme `udpbcast`", "serial:DEVICE[:BAUD]"]),
    ("ttyACM0", None, ["no scheme"]),
    ("", None, ["empty"]),
])
def test_a_bad_string_is_an_error_naming_it_and_the_problem(text, baud, words):
    with pytest.raises(ValueError) as e:
        open_transport(text, baud)
    msg = str(e.value)
    assert f"`{text}`" in msg
    for w in words:
        assert w in msg, msg


def test_a_missing_device_is_named_before_anything_opens():
    with pytest.raises(ValueError) as e:
        open_transport("serial:/dev/ttyNOSUCH0:921600")
    assert "`serial:/dev/ttyNOSUCH0:921600`" in str(e.value)
    assert "no such device /dev/ttyNOSUCH0" in str(e.value)


def test_without_pyserial_a_serial_link_says_so(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "serial", None)  # `import serial` raises ImportError
    with pytest.raises(ValueError) as e:
        open_transport(f"serial:{tmp_path}:921600")
    assert "pyserial is not installed" in str(e.value)


# == the serial transport, over pseudo-terminals ===================================================
def _pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)  # until the transport opens it, no echo or line discipline either
    return master, slave, os.ttyname(slave)


def _read(fd: int, n: int, timeout: float = 2.0) -> bytes:
    got = b""
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            got += os.read(fd, 4096)
    return got


def test_serial_is_raw_non_blocking_and_exclusive():
    master, slave, name = _pty()
    try:
        t = open_transport(f"serial:{name}:921600")
        assert isinstance(t, SerialTransport) and t.baud == 921600
        assert t.recv() == b"" and t.wait(0.01) is False  # nothing there: no blocking
        raw = bytes(range(256))  # CR, LF, XON/XOFF, ^C ... all passed as they are
        t.write(raw)
        assert _read(master, 256) == raw
        os.write(master, raw)
        assert t.wait(1.0)
        got = b""
        deadline = time.monotonic() + 2.0
        while len(got) < 256 and time.monotonic() < deadline:
            got += t.recv()
        assert got == raw
        # A second opener (a forgotten MAVProxy) is refused, not given half the bytes.
        with pytest.raises(ValueError) as e:
            open_transport(name)
        assert "lock" in str(e.value) and "in use by another program" in str(e.value)
        # And not by the advisory lock alone, which pymavlink and ModemManager do not ask
        # for: the tty is in exclusive mode (TIOCGEXCL, Linux: _IOR('T', 0x40, int)).
        import fcntl
        import struct

        excl = fcntl.ioctl(t.fd, 0x80045440, struct.pack("i", 0))
        assert struct.unpack("i", excl)[0] == 1
        t.close()
    finally:
        os.close(master)
        os.close(slave)


def test_a_frame_written_is_a_frame_read_across_the_serial_link():
    master, slave, name = _pty()
    try:
        ep = MavEndpoint(open_transport(name, 921600), 1, 191)
        ep.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data = _read(master, 21)
        peer = mavlink2.MAVLink(None)
        (hb,) = peer.parse_buffer(data)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 191
        assert ep.tx_bytes == len(data)
        ep.close()
    finally:
        os.close(master)
        os.close(slave)


def test_a_device_that_goes_away_is_reopened_and_the_process_goes_on(tmp_path, caplog):
    """A USB autopilot rebooting: its /dev/serial/by-id link goes, then comes back on a new
    tty. The transport logs, keeps answering (nothing, never raising) and reopens."""
    link = tmp_path / "usb-ArduPilot-if00"
    m1, s1, n1 = _pty()
    link.symlink_to(n1)
    t = open_transport(f"serial:{link}:921600")
    assert isinstance(t, SerialTransport)
    t.REOPEN_S = 0.1
    caplog.set_level(logging.WARNING, logger="companion.mavio")
    os.close(m1)
    os.close(s1)
    link.unlink()
    deadline = time.monotonic() + 2.0
    while t.is_open and time.monotonic() < deadline:
        t.recv()
        t.write(b"lost")
    assert not t.is_open
    assert any("serial device lost" in r.getMessage() for r in caplog.records)
    for _ in range(3):  # gone: no data, no exception, the wait still paces the loop
        assert t.recv() == b"" and t.wait(0.05) is False
        t.write(b"dropped")
    m2, s2, n2 = _pty()
    try:
        link.symlink_to(n2)
        deadline = time.monotonic() + 3.0
        while not t.is_open and time.monotonic() < deadline:
            t.wait(0.05)
        assert t.is_open and t.reopens == 1
        assert any("reopened" in r.getMessage() for r in caplog.records)
        t.write(b"back")
        assert _read(m2, 4) == b"back"
        t.close()
    finally:
        os.close(m2)
        os.close(s2)


# == addressing ====================================================================================
def test_addressed_to_reads_the_target_fields_and_broadcast():
    ack = mavlink2.MAVLink_command_ack_message
    assert addressed_to(ack(176, 0, 0, 0, 1, 191), 1, 191)
    assert addressed_to(ack(176, 0, 0, 0, 0, 0), 1, 191)  # broadcast
    assert addressed_to(ack(176, 0, 0, 0, 1, 0), 1, 191)  # every component of system 1
    assert not addressed_to(ack(176, 0, 0, 0, 255, 190), 1, 191)  # a ground station's
    assert not addressed_to(ack(176, 0, 0, 0, 1, 250), 1, 191)  # another component of ours
    assert not addressed_to(ack(176, 0, 0, 0, 2, 0), 1, 191)  # another vehicle's
    assert addressed_to(mavlink2.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0), 1, 191)
    assert COMPANION_COMPONENT_ID == mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER == 191
