import logging

from pymavlink import mavutil

from companion.mavio import MavEndpoint, TlogWriter, mavlink2, memory_pipe


def _pair():
    a, b = memory_pipe()
    return MavEndpoint(a, 1, 1, name="a"), MavEndpoint(b, 190, 191, name="b")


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
