"""RF ranging: the line protocol parser on fake byte streams, the range book and
the SITL ranging backend."""

import logging
import socket
import time

import numpy as np
import pytest

from companion import wire
from companion.ranging import (
    LineRangingSource,
    RangeBook,
    RangeMeasurement,
    RangeSource,
    format_line,
    nmea_checksum,
    open_ranging,
)
from sitl.radio.sim_ranging import SimRanging


class FakeStream:
    """Hands out pre-cut byte chunks, one per read, then b""."""

    def __init__(self, chunks):
        self.chunks = list(chunks)
        self.closed = False

    def read(self):
        return self.chunks.pop(0) if self.chunks else b""

    def close(self):
        self.closed = True


def test_checksum_and_format():
    assert nmea_checksum(b"RNG,1,2,3") == (ord("R") ^ ord("N") ^ ord("G") ^ ord(",") ^ ord("1")
                                           ^ ord(",") ^ ord("2") ^ ord(",") ^ ord("3"))
    line = format_line(1000, 4, 123.4567, 1.2)
    assert line.startswith(b"$RNG,1000,4,123.457,1.200*") and line.endswith(b"\r\n")


def test_parses_lines_split_across_reads():
    data = format_line(10, 2, 100.0) + format_line(11, 3, 250.5, 2.5) + format_line(20, 2, 101.0)
    chunks = [data[:7], data[7:40], data[40:]]
    src = LineRangingSource(FakeStream(chunks), local_id=1)
    assert isinstance(src, RangeSource)
    out = src.read(t=5.0)
    assert out == [
        RangeMeasurement(5.0, 1, 2, 100.0, 0.0),
        RangeMeasurement(5.0, 1, 3, 250.5, 2.5),
        RangeMeasurement(5.0, 1, 2, 101.0, 0.0),
    ]
    assert src.read(t=6.0) == []


def test_bad_lines_logged_and_dropped(caplog):
    good = format_line(50, 2, 10.0)
    body = b"RNG,51,2,10.0"
    bad = [
        b"$RNG,40,2,10.0*00\n",  # wrong checksum
        b"RNG,41,2,10.0\n",  # no $ / checksum
        b"$" + b"XYZ,1,2,3" + b"*%02X\n" % nmea_checksum(b"XYZ,1,2,3"),  # unknown sentence
        b"$RNG,42,2*%02X\n" % nmea_checksum(b"RNG,42,2"),  # too few fields
        b"$RNG,43,two,10*%02X\n" % nmea_checksum(b"RNG,43,two,10"),  # not a number
        b"$RNG,44,2,-5*%02X\n" % nmea_checksum(b"RNG,44,2,-5"),  # negative range
        b"$RNG,45,2,nan*%02X\n" % nmea_checksum(b"RNG,45,2,nan"),  # NaN range
        b"$RNG,46,2,99999*%02X\n" % nmea_checksum(b"RNG,46,2,99999"),  # beyond max range
        b"$RNG,47,1,10*%02X\n" % nmea_checksum(b"RNG,47,1,10"),  # range to itself
        b"$RNG,48,70000,10*%02X\n" % nmea_checksum(b"RNG,48,70000,10"),  # bad id
        b"$\xff\xfe,1*%02X\n" % nmea_checksum(b"\xff\xfe,1"),  # not ASCII
        b"$RNG,1,2,3*ZZ\n",  # checksum not hex
        b"x" * 300 + b"\n",  # too long
    ]
    src = LineRangingSource(FakeStream([good] + bad + [good, b"$RNG," + body]), local_id=1)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="companion.ranging"):
        out = src.read(1.0)
    assert [m.range_m for m in out] == [10.0]  # the repeated device time is dropped too
    assert src.n_bad == len(bad) + 1 == len(caplog.records)
    assert any("repeat" in r.getMessage() for r in caplog.records)
    # Garbage that never ends a line is discarded, then parsing recovers.
    src2 = LineRangingSource(FakeStream([b"\x00" * 400, format_line(1, 2, 7.0)]), local_id=1)
    assert [m.range_m for m in src2.read(0.0)] == [7.0] and src2.n_bad == 1


def test_udp_transport_loopback():
    src = open_ranging("udp://127.0.0.1:0", local_id=3)
    host, port = src.transport.address
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(format_line(1, 4, 321.0) + format_line(2, 5, 12.5), (host, port))
        out = []
        for _ in range(200):
            out += src.read(2.0)
            if len(out) == 2:
                break
            time.sleep(0.005)
    src.close()
    assert [(m.b, m.range_m) for m in out] == [(4, 321.0), (5, 12.5)]
    with pytest.raises(ValueError):
        open_ranging("tcp://x:1", 1)


def test_range_book_matrix_and_range_set():
    book = RangeBook(max_age_s=2.0)
    book.add(RangeMeasurement(10.0, 1, 2, 100.0))
    book.add(RangeMeasurement(9.0, 2, 1, 90.0))  # older: ignored
    book.add(RangeMeasurement(10.0, 1, 3, 500.0, 7.0))
    book.add(RangeMeasurement(5.0, 2, 3, 300.0))  # too old at t=10
    rs = wire.RangeSet(sender=4, seq=1, t=10.0, z=30.0, peers=[1, 2], ranges=[40.0, 60.0])
    book.add_range_set(rs)
    D, S = book.matrix([1, 2, 3, 4], t=10.0)
    assert D[0, 1] == D[1, 0] == 100.0 and np.isnan(D[1, 2])
    assert D[3, 0] == 40.0 and S[0, 1] == pytest.approx(1.0) and S[0, 2] == 7.0
    assert S[3, 0] == pytest.approx(0.4)
    assert book.altitude_vector([4, 1]).tolist() == [30.0, 0.0]
    mine = book.own_range_set(sender=1, seq=3, t=10.0, z=100.0, since=10.0)
    assert mine.peers == [2, 3, 4] and mine.ranges == [100.0, 500.0, 40.0]
    assert wire.decode_strict(wire.encode(mine)) == mine


def test_sim_ranging_pairs_rate_and_noise():
    pos = {1: np.array([0.0, 0, 0]), 2: np.array([1000.0, 0, 0]), 3: np.array([0.0, 1300.0, 0])}
    world = SimRanging(lambda: pos, np.random.default_rng(0))
    s1, s2, s3 = world.source(1), world.source(2), world.source(3)
    assert isinstance(s1, RangeSource)
    a = s1.read(0.5)  # tick at t = 0
    assert [(m.a, m.b) for m in a] == [(1, 2)]  # 1-3 is 1300 m: out of range
    assert s2.read(0.5)[0].range_m == a[0].range_m  # both ends share the measurement
    assert s3.read(0.5) == []
    assert s1.read(0.9) == []  # nothing until the next second
    b = s1.read(3.0)  # ticks at 1, 2, 3
    assert [m.t for m in b] == [1.0, 2.0, 3.0]
    # 1 % noise.
    world = SimRanging(lambda: pos, np.random.default_rng(1))
    src = world.source(1)
    r = np.array([m.range_m for m in src.read(1999.0)])
    assert len(r) == 2000
    assert r.mean() == pytest.approx(1000.0, abs=1.0)
    assert r.std() == pytest.approx(10.0, rel=0.1)
    # Outliers are long.
    world = SimRanging(lambda: pos, np.random.default_rng(2), outlier_prob=0.2)
    r = np.array([m.range_m for m in world.source(1).read(999.0)])
    frac = np.mean(r > 1050.0)
    assert 0.15 < frac < 0.25
