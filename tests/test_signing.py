"""MAVLink 2 signing (companion/signing.py) between the companion and the SITL autopilot.

The shim with a key refuses an unsigned and a replayed command (state unchanged, no
acknowledgement) and obeys the same command signed; a forged far-future packet under a
genuine stream's ids does not lock that stream out (pymavlink's own check would: it stores the
timestamp before it checks the signature); a restarted companion whose clock came back behind
is accepted at once thanks to its stored timestamp; SETUP_SIGNING sets, changes and removes the
key as ArduPilot's storage does; key files fail with a line naming them; and one short lockstep
flight of `albatross sitl` and `albatross companion` with --signing-key flies signed end to end.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import subprocess
import time
from pathlib import Path

import pytest

from albatross.clock import SimClock
from companion.mavio import MavEndpoint, mavlink2, memory_pipe
from companion.signing import (
    BOOT_MARGIN_TICKS,
    SAVE_EVERY_S,
    TICKS_PER_S,
    Signing,
    SigningError,
    clock_ticks,
    key_from_passphrase,
    load_key,
    load_timestamp,
    timestamp_path,
    write_key,
)
from sitl.autopilot.runner import InProcessFleet
from sitl.autopilot.shim import COMPANION_STREAMS, AutopilotShim, ShimConfig, TelemetryConfig

M = mavlink2
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
GUIDED, LOITER = 15, 12


class Spy:
    """A transport wrapper keeping every frame written (to replay one)."""

    def __init__(self, inner):
        self.inner, self.frames = inner, []

    def write(self, data):
        self.frames.append(bytes(data))
        self.inner.write(data)

    def recv(self):
        return self.inner.recv()

    def wait(self, timeout):
        return self.inner.wait(timeout)

    def close(self):
        self.inner.close()


class Companion:
    """A scripted companion: records what the shim sends, sends commands."""

    def __init__(self, ep):
        self.ep, self.t, self.msgs = ep, 0.0, []

    def process(self, msgs):
        self.msgs.extend(msgs)

    def mode(self, number):
        self.ep.send(M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number,
            0, 0, 0, 0, 0))

    def acks(self):
        return [(m.command, m.result) for m in self.msgs if m.get_type() == "COMMAND_ACK"]

    def texts(self):
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]


def _vehicle(shim_signing, companion_signing, start="airborne", usb=False):
    """A shim and a scripted companion over a memory pipe, each end with its own signing."""
    fleet = InProcessFleet(SimClock())
    shim = AutopilotShim(ShimConfig(kind="fixedwing", start=start,
                                    telemetry=TelemetryConfig(stream_hz=COMPANION_STREAMS)))
    member = fleet.add(shim)
    a, b = memory_pipe()
    spy = Spy(b)
    shim.signing = shim_signing
    member.shim_ep = MavEndpoint(a, 1, 1, signing=shim_signing, name="shim", secure=usb)
    member.companion_ep = MavEndpoint(spy, 1, 191, signing=companion_signing,
                                      time_source=fleet.clock.now, name="companion")
    comp = Companion(member.companion_ep)
    member.companion = comp
    for _ in range(3):
        fleet.step()
    return fleet, shim, member, comp, spy


def _steps(fleet, n=3):
    for _ in range(n):
        fleet.step()


# -- (a) unsigned refused, signed obeyed ----------------------------------------------------------
def test_a_shim_with_a_key_refuses_an_unsigned_mode_change_and_obeys_it_signed():
    fleet, shim, member, comp, _ = _vehicle(Signing(KEY, name="shim"), None)
    before = shim.mode_name
    assert before != "GUIDED"
    comp.mode(GUIDED)  # unsigned: the companion has no key
    _steps(fleet)
    assert shim.mode_name == before
    assert (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED) not in comp.acks()
    assert not comp.acks()  # nothing answered at all
    assert shim.signing.counts["unsigned"] >= 1
    assert member.shim_ep.rx_refused >= 1 and member.shim_ep.rx_errors == 0
    # The shim's own frames are signed (the unkeyed companion still reads them).
    assert any(m._header.incompat_flags & 1 for m in comp.msgs)

    # The same command signed with the key is obeyed.
    member.companion_ep.signing = None
    signed = Signing(KEY, name="companion")
    signed.attach(member.companion_ep.mav)
    member.companion_ep.signing = signed
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "GUIDED"
    assert (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED) in comp.acks()


def test_a_a_command_signed_with_another_key_is_refused_but_radio_status_passes():
    fleet, shim, member, comp, _ = _vehicle(Signing(KEY, name="shim"),
                                            Signing(OTHER_KEY, name="companion"))
    comp.mode(GUIDED)
    # RADIO_STATUS is a telemetry radio's own, unsigned or not: ArduPilot accepts it.
    member.companion_ep.send(M.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0))
    _steps(fleet)
    assert shim.mode_name != "GUIDED" and not comp.acks()
    assert shim.signing.counts["bad_signature"] >= 1
    assert shim.signing.counts["exempt"] >= 1


def test_a_the_usb_channel_accepts_unsigned_as_ardupilot_channel_0():
    fleet, shim, member, comp, _ = _vehicle(Signing(KEY, name="shim"), None, usb=True)
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "GUIDED"


# -- (b) a replayed signed packet -------------------------------------------------------------
def test_b_a_replayed_signed_command_is_refused():
    fleet, shim, member, comp, spy = _vehicle(Signing(KEY, name="shim"),
                                              Signing(KEY, name="companion"))
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "GUIDED"
    guided_frame = spy.frames[-1]
    comp.mode(LOITER)
    _steps(fleet)
    assert shim.mode_name == "LOITER"
    n_acks = len(comp.acks())
    spy.inner.write(guided_frame)  # the same bytes again, as an eavesdropper would
    _steps(fleet)
    assert shim.mode_name == "LOITER"
    assert len(comp.acks()) == n_acks
    assert shim.signing.counts["replayed"] == 1


# -- (c) a forged far-future packet ------------------------------------------------------------
def _forged(target_ts: int) -> bytes:
    """A COMMAND_LONG under the companion's ids (link 0, 1/191) signed with a wrong key and a
    timestamp a day ahead."""
    forger = M.MAVLink(None, srcSystem=1, srcComponent=191)
    forger.signing.secret_key = OTHER_KEY
    forger.signing.sign_outgoing = True
    forger.signing.link_id = 0
    forger.signing.timestamp = target_ts
    return bytes(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER,
        0, 0, 0, 0, 0).pack(forger))


def test_c_a_forged_far_future_packet_does_not_lock_out_the_genuine_stream():
    fleet, shim, member, comp, spy = _vehicle(Signing(KEY, name="shim"),
                                              Signing(KEY, name="companion"))
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "GUIDED"
    spy.inner.write(_forged(clock_ticks() + 86400 * TICKS_PER_S))
    _steps(fleet)
    assert shim.mode_name == "GUIDED"  # the forgery itself is refused
    assert shim.signing.counts["bad_signature"] == 1
    comp.mode(LOITER)  # the genuine companion, next packet: still accepted
    _steps(fleet)
    assert shim.mode_name == "LOITER"
    assert (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED) in comp.acks()[-1:]


def test_c_pymavlink_alone_is_locked_out_by_that_packet():
    """Why the receive check is ours: pymavlink's stores the stream's timestamp before it
    checks the signature (if a release fixes it, this test says so and skips)."""
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    rx.signing.secret_key = KEY
    tx = M.MAVLink(None, srcSystem=1, srcComponent=191)
    tx.signing.secret_key, tx.signing.sign_outgoing = KEY, True
    tx.signing.timestamp = rx.signing.timestamp = clock_ticks()
    hb = M.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)
    assert rx.parse_char(hb.pack(tx)).get_type() == "HEARTBEAT"
    rx.parse_char(_forged(clock_ticks() + 86400 * TICKS_PER_S))
    if rx.parse_char(hb.pack(tx)).get_type() == "HEARTBEAT":
        pytest.skip("this pymavlink checks the signature first")
    # ... while the same MAVLink object with our check attached is not.
    rx2 = M.MAVLink(None)
    rx2.robust_parsing = True
    Signing(KEY).attach(rx2)
    assert rx2.parse_char(hb.pack(tx)).get_type() == "HEARTBEAT"
    rx2.parse_char(_forged(clock_ticks() + 86400 * TICKS_PER_S))
    assert rx2.parse_char(hb.pack(tx)).get_type() == "HEARTBEAT"


# -- (d) timestamps persisted across a restart --------------------------------------------------
class FakeClock:
    def __init__(self, t):
        self.t = t

    def __call__(self):
        return self.t


def test_d_a_restarted_companion_whose_clock_came_back_is_accepted_at_once(tmp_path: Path):
    key_file = tmp_path / "mavlink.key"
    write_key(key_file, KEY)
    wall = FakeClock(time.time())
    first = Signing.from_key_file(key_file, "companion", clock=wall)
    fleet, shim, member, comp, _ = _vehicle(Signing(KEY, name="shim"), first)
    # Timestamps run ahead of the clock (e.g. adopted from the autopilot's) ...
    member.companion_ep.mav.signing.timestamp += 30 * TICKS_PER_S
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "GUIDED"
    member.companion_ep.close()  # the companion stops: timestamp stored at exit
    stored = load_timestamp(timestamp_path(key_file))
    assert stored is not None and stored >= clock_ticks(wall.t) + 30 * TICKS_PER_S

    # ... and it restarts on a computer without a real-time clock: the clock is an hour back.
    wall.t -= 3600
    second = Signing.from_key_file(key_file, "companion", clock=wall)
    assert second.timestamp == stored + BOOT_MARGIN_TICKS
    a, b = memory_pipe()
    member.shim_ep.transport, member.companion_ep = a, MavEndpoint(
        b, 1, 191, signing=second, name="companion")
    comp.ep = member.companion_ep
    comp.mode(LOITER)
    _steps(fleet)
    assert shim.mode_name == "LOITER"  # its very first command accepted
    assert shim.signing.counts["replayed"] == 0

    # Without the stored timestamp the same restart is refused as a replay.
    third = Signing(KEY, name="companion", clock=wall)
    a, b = memory_pipe()
    member.shim_ep.transport, member.companion_ep = a, MavEndpoint(
        b, 1, 191, signing=third, name="companion")
    comp.ep = member.companion_ep
    comp.mode(GUIDED)
    _steps(fleet)
    assert shim.mode_name == "LOITER"
    assert shim.signing.counts["replayed"] >= 1


def test_d_the_timestamp_is_stored_at_start_every_30_s_and_at_exit(tmp_path: Path):
    key_file = tmp_path / "k"
    write_key(key_file)
    mono = FakeClock(0.0)
    wall = FakeClock(time.time())
    s = Signing.from_key_file(key_file, clock=wall, monotonic=mono)
    mav = M.MAVLink(None)
    s.attach(mav)
    ts_file = timestamp_path(key_file)
    t0 = load_timestamp(ts_file)
    assert t0 == s.timestamp  # stored at start
    assert oct(ts_file.stat().st_mode & 0o777) == "0o600"
    mav.signing.timestamp += 500
    mono.t = SAVE_EVERY_S - 1
    s.tick()
    assert load_timestamp(ts_file) == t0
    mono.t = SAVE_EVERY_S + 1
    s.tick()
    assert load_timestamp(ts_file) >= t0 + 500
    mav.signing.timestamp += 7
    s.close()
    assert load_timestamp(ts_file) == mav.signing.timestamp


def test_d_an_idle_link_is_raised_to_the_clock(tmp_path: Path):
    mono, wall = FakeClock(0.0), FakeClock(time.time())
    s = Signing(KEY, clock=wall, monotonic=mono)
    mav = M.MAVLink(None)
    s.attach(mav)
    start = mav.signing.timestamp
    wall.t += 120
    mono.t = 11
    s.tick()
    assert mav.signing.timestamp >= start + 119 * TICKS_PER_S


def test_d_a_corrupt_timestamp_file_warns_and_starts_from_the_clock(tmp_path: Path, caplog):
    key_file = tmp_path / "k"
    write_key(key_file, KEY)
    timestamp_path(key_file).write_text("{not json")
    with caplog.at_level(logging.WARNING):
        s = Signing.from_key_file(key_file)
    assert "unreadable" in caplog.text and str(timestamp_path(key_file)) in caplog.text
    assert abs(s.timestamp - clock_ticks()) < 10 * TICKS_PER_S
    doc = json.loads(timestamp_path(key_file).read_text())  # rewritten, valid
    assert doc["version"] == 1 and doc["timestamp"] == s.timestamp


# -- SETUP_SIGNING ---------------------------------------------------------------------------
def _setup(ep, key, ts):
    ep.send(M.MAVLink_setup_signing_message(1, 1, list(key), ts))


def test_setup_signing_sets_stores_and_removes_the_key(tmp_path: Path):
    storage = tmp_path / "fw1.key"
    write_key(storage, bytes(32))  # an autopilot whose storage says `signing off`
    shim_sig = Signing.from_key_file(storage, "fw1", storage=True)
    assert not shim_sig.enabled
    fleet, shim, member, comp, _ = _vehicle(shim_sig, None, start="ground")
    assert not shim.armed
    ts = clock_ticks()
    _setup(member.companion_ep, KEY, ts)  # unsigned: no key yet, anyone may
    _steps(fleet)
    assert shim_sig.enabled and load_key(storage) == KEY
    assert load_timestamp(timestamp_path(storage)) >= ts
    comp.mode(LOITER)  # unsigned now refused
    _steps(fleet)
    assert shim.mode_name != "LOITER" and not comp.acks()

    # The companion takes the key; a new key must come signed with the old one.
    sig = Signing(KEY, name="companion")
    sig.attach(member.companion_ep.mav)
    member.companion_ep.signing = sig
    comp.mode(LOITER)
    _steps(fleet)
    assert shim.mode_name == "LOITER"
    # A restart of the shim boots from its storage, signing on.
    again = Signing.from_key_file(storage, "fw1", storage=True)
    assert again.enabled and again.key == KEY
    # All-zero key and timestamp, signed: signing off, stored so.
    _setup(member.companion_ep, bytes(32), 0)
    _steps(fleet)
    assert not shim_sig.enabled
    assert not Signing.from_key_file(storage, "fw1", storage=True).enabled


def test_setup_signing_is_refused_while_armed():
    fleet, shim, member, comp, _ = _vehicle(Signing(name="fw1"), None, start="airborne")
    assert shim.armed
    _setup(member.companion_ep, KEY, clock_ticks())
    _steps(fleet, 5)
    assert not shim.signing.enabled
    assert any("Won't setup signing when armed" in t for t in comp.texts())


# -- key files -------------------------------------------------------------------------------
def test_key_files_hex_raw_and_their_errors(tmp_path: Path, caplog):
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex().upper() + "\n")
    os.chmod(hexed, 0o600)
    assert load_key(hexed) == KEY
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    os.chmod(raw, 0o600)
    assert load_key(raw) == KEY
    cases = {
        "missing": (None, "no such file"),
        "short": (b"abcd\n", "5 bytes"),
        "nothex": (b"z" * 64, "not hex digits"),
        "zero": (b"0" * 64, "all-zero"),
    }
    for name, (content, why) in cases.items():
        p = tmp_path / name
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(SigningError) as err:
            load_key(p)
        assert str(p) in str(err.value) and why in str(err.value), name
    loose = tmp_path / "loose.key"
    loose.write_text(KEY.hex())
    os.chmod(loose, 0o644)
    with caplog.at_level(logging.WARNING):
        assert load_key(loose) == KEY
    assert "chmod 600" in caplog.text and str(loose) in caplog.text


def test_write_key_is_private_and_fresh(tmp_path: Path):
    a, b = write_key(tmp_path / "a"), write_key(tmp_path / "b")
    assert a != b and len(a) == 32
    assert (tmp_path / "a").stat().st_mode & 0o777 == 0o600
    assert load_key(tmp_path / "a") == a


def test_passphrase_key_is_mavproxys():
    sig = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    assert key_from_passphrase("albatross") == sig.SigningModule.passphrase_to_key(
        None, "albatross")
    assert key_from_passphrase("x") == hashlib.sha256(b"x").digest()


def test_cli_bad_key_file_is_one_line_exit_2(tmp_path: Path):
    from sitl_procs import ENV, EXE

    bad = tmp_path / "bad.key"
    bad.write_text("1234\n")
    res = subprocess.run(EXE + ["sitl", "--signing-key", str(bad), "--duration", "0"],
                         env=ENV, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert str(bad) in res.stderr and "64 hex digits" in res.stderr


# -- (e) a signed lockstep flight, two processes over UDP ------------------------------------
@pytest.mark.sitl
def test_e_signed_lockstep_flight_end_to_end_and_an_unsigned_companion_refused(tmp_path: Path):
    from sitl_procs import ENV, EXE, free_udp_ports, stop

    from companion.signing import vehicle_keys

    shim_key, comp_key = vehicle_keys(tmp_path / "keys", "fw1")
    port, fix_port = free_udp_ports(2)
    duration = 20.0
    shim = subprocess.Popen(
        EXE + ["sitl", "--lockstep", "--airborne", "--mavlink", f"udpin:127.0.0.1:{port}",
               "--signing-key", str(shim_key), "--duration", str(duration),
               "--fix-feed", f"127.0.0.1:{fix_port}", "--start", "0,0,90"],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    comp = subprocess.Popen(
        EXE + ["companion", "--engage", "--mavlink", f"udpout:127.0.0.1:{port}",
               "--signing-key", str(comp_key), "--fixes", f"127.0.0.1:{fix_port}",
               "--start", "0,0,90", "--log", str(tmp_path / "c.csv")],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = shim.communicate(timeout=240)
    finally:
        stop(shim)
        stop(comp)
    c_out, c_err = comp.communicate(timeout=30)
    assert shim.returncode == 0, err[-2000:]
    assert ", signed" in out
    # Lockstep reached the end: every step was acknowledged by signed packets.
    last = out.strip().splitlines()[-1]
    assert f"stopped at t={duration:.2f} s" in last, out[-2000:]
    assert "signing on:" in last and " 0 refused" in last, last
    assert "MAVLink signing on:" in c_out and " 0 refused" in c_out, c_out[-2000:]
    rows = (tmp_path / "c.csv").read_text().splitlines()
    assert len(rows) > 100  # it flew (engaged, a log row per step)
    for f in (timestamp_path(shim_key), timestamp_path(comp_key)):
        assert load_timestamp(f) is not None  # both ends stored their timestamps

    # The same shim key, a companion without it: nothing it says is obeyed, lockstep never
    # starts, the shim says why.
    (port,) = free_udp_ports(1)
    shim = subprocess.Popen(
        EXE + ["sitl", "--lockstep", "--airborne", "--mavlink", f"udpin:127.0.0.1:{port}",
               "--signing-key", str(shim_key), "--duration", "5"],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    comp = subprocess.Popen(
        EXE + ["companion", "--engage", "--mavlink", f"udpout:127.0.0.1:{port}"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(15)
        assert shim.poll() is None  # still waiting at its first step
    finally:
        stop(comp)
        stop(shim)
    out, err = shim.communicate(timeout=30)
    assert "stopped at t=0.00 s" in out, out[-1000:]
    assert "unsigned" in err and "refused" in err


# -- preflight -------------------------------------------------------------------------------
def test_preflight_judges_the_link_from_the_heartbeat_and_what_was_refused():
    from companion.signing import judge_link

    tx = M.MAVLink(None, 1, 1)
    unsigned = M.MAVLink(None).parse_char(
        M.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(tx))
    tx.signing.secret_key, tx.signing.sign_outgoing = KEY, True
    signed = M.MAVLink(None).parse_char(M.MAVLink_heartbeat_message(1, 3, 0, 0, 0, 3).pack(tx))
    assert judge_link(None, unsigned)[0]
    ok, detail, fix = judge_link(None, signed)
    assert not ok and "--signing-key" in fix
    s = Signing(KEY)
    assert judge_link(s, signed)[0]
    s.counts["unsigned"] = 3
    ok, detail, fix = judge_link(s, None)
    assert not ok and "no key" in detail and "signing setup" in fix
    s.counts["unsigned"], s.counts["bad_signature"] = 0, 2
    assert "another key" in judge_link(s, None)[1]


@pytest.mark.sitl
def test_preflight_with_and_without_the_key(tmp_path: Path):
    from sitl_procs import ENV, EXE, free_udp_ports, stop

    from companion.signing import vehicle_keys

    shim_key, comp_key = vehicle_keys(tmp_path, "fw1")
    p_with, p_without = free_udp_ports(2)
    shim = subprocess.Popen(
        EXE + ["sitl", "--realtime", "--duration", "120", "--signing-key", str(shim_key),
               "--mavlink", f"udpout:127.0.0.1:{p_with}",
               "--mavlink", f"udpout:127.0.0.1:{p_without}"],
        env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        runs = [subprocess.Popen(EXE + ["preflight", "--mavlink", f"udpin:127.0.0.1:{port}",
                                        "--timeout", "8", *extra],
                                 env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True)
                for port, extra in ((p_with, ["--signing-key", str(comp_key)]),
                                    (p_without, []))]
        (with_key, _), (without, _) = (r.communicate(timeout=120) for r in runs)
    finally:
        stop(shim)
    row = next(line for line in with_key.splitlines() if "MAVLink signing" in line)
    assert "GO" in row.upper() and "verified with the key" in with_key, with_key
    assert runs[0].returncode == 0, with_key
    assert runs[1].returncode == 1, without
    assert "the autopilot signs" in without


# -- the fleet -------------------------------------------------------------------------------
def test_fleet_signs_by_default_with_one_key_per_vehicle_in_two_files(tmp_path: Path):
    from albatross.cli import build_parser
    from albatross.scenario import default_scenario
    from companion.signing import vehicle_keys
    from sitl.fleet.manifest import layout, vehicles

    assert build_parser().parse_args(["fleet", "up"]).signing
    assert not build_parser().parse_args(["fleet", "up", "--no-signing"]).signing
    s = default_scenario()
    vs = vehicles(s)
    ports = {"world_udp": 1, "world_zenoh": 2, "station_zenoh": 3}
    ports.update({f"{v.name}.{k}": 10 + i for i, v in enumerate(vs)
                  for k in ("mavlink", "ranging")})
    keys = {v.name: vehicle_keys(tmp_path / "keys", v.name) for v in vs}
    assert (tmp_path / "keys").stat().st_mode & 0o777 == 0o700
    assert len({load_key(k[0]) for k in keys.values()}) == len(vs)  # one key per vehicle
    procs = {p.name: p for p in layout(s, tmp_path / "s.toml", tmp_path, "lockstep", 1.0,
                                       ports, mavlink_keys=keys)}
    for v in vs:
        shim, comp = procs[f"{v.name}.sitl"].argv, procs[f"{v.name}.companion"].argv
        a = Path(shim[shim.index("--signing-key") + 1])
        c = Path(comp[comp.index("--signing-key") + 1])
        assert a != c and load_key(a) == load_key(c)
    unsigned = layout(s, tmp_path / "s.toml", tmp_path, "lockstep", 1.0, ports)
    assert not any("--signing-key" in p.argv for p in unsigned)


# -- (f) MAVProxy with the same key ------------------------------------------------------------
@pytest.mark.sitl
def test_f_mavproxy_with_the_passphrase_key_talks_to_a_signed_shim(tmp_path: Path):
    """Stock MAVProxy as a ground station: parameters read only once it has the key
    (`signing key PASSPHRASE`, the passphrase whose SHA-256 is the shim's key), and a
    `long` command acknowledged then."""
    import shutil
    import sys

    from sitl_procs import ENV, EXE, free_udp_ports, stop
    from test_link_sharing import Lines

    storage = tmp_path / "fw1.key"
    write_key(storage, key_from_passphrase("albatross-test"))
    (port,) = free_udp_ports(1)
    sitl = subprocess.Popen(EXE + [
        "sitl", "--realtime", "--airborne", "--duration", "300", "--signing-key", str(storage),
        "--mavlink", f"udpin:127.0.0.1:{port}"], env=ENV, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    mp_cmd = [sys.executable, exe] if exe else [sys.executable, "-m", "MAVProxy.mavproxy"]
    mp = subprocess.Popen(mp_cmd + [f"--master=udpout:127.0.0.1:{port}", "--streamrate=-1",
                                    "--no-state", f"--state-basedir={tmp_path}"],
                          cwd=tmp_path, env=dict(ENV, HOME=str(tmp_path)),
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    lines = Lines(mp)

    def say(text: str) -> None:
        assert mp.stdin is not None
        mp.stdin.write(text + "\n")
        mp.stdin.flush()

    def wait_for(text: str, seconds: float = 30.0) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if lines.seen(text) is not None:
                return True
            time.sleep(0.1)
        return False

    try:
        # MAVProxy hears the vehicle (its telemetry is readable, signed or not) ...
        assert wait_for("Detected vehicle 1:1"), "".join(lines.out[-30:])
        # ... but its unsigned requests are refused: no acknowledgement.
        say("long SET_MESSAGE_INTERVAL 9999 1000000")
        assert not wait_for("SET_MESSAGE_INTERVAL: ", 4.0)
        say("signing key albatross-test")
        assert wait_for("Setup signing key")
        say("long SET_MESSAGE_INTERVAL 9999 1000000")
        assert wait_for("SET_MESSAGE_INTERVAL: FAILED"), "".join(lines.out[-30:])
    finally:
        if mp.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                say("exit")
        stop(mp)
        stop(sitl)
        lines.join()
    _, err = sitl.communicate(timeout=30)
    assert "refused" in err and "unsigned" in err


def test_fly_signing_gives_both_processes_one_key(tmp_path: Path):
    from albatross.cli import build_parser
    from companion.flight import rectangle_mission
    from sitl.cli.fly import _fly_commands

    args = build_parser().parse_args(["fly", "--out", str(tmp_path), "--signing"])
    shim, comp = _fly_commands(args, rectangle_mission(), 10.0)
    a = Path(shim[shim.index("--signing-key") + 1])
    c = Path(comp[comp.index("--signing-key") + 1])
    assert a.parent == c.parent == tmp_path / "keys" and load_key(a) == load_key(c)
    args = build_parser().parse_args(["fly", "--out", str(tmp_path)])
    assert not any("--signing-key" in cmd for cmd in _fly_commands(args, rectangle_mission(), 1.0))


def test_seeded_fuzz_of_the_receive_check_never_raises_and_accepts_only_forward_stamps():
    """Frames with valid CRCs and random trailers (signature, link id, timestamp), and
    genuinely signed ones in a random timestamp order from a few streams: the endpoint never
    raises, accepts no forged trailer, and accepts a genuine frame exactly when its timestamp
    is past its stream's last accepted one (and not over 60 s behind for a new stream)."""
    import random

    rng = random.Random(27)
    a, b = memory_pipe()
    rx_sig = Signing(KEY, name="rx")
    rx = MavEndpoint(b, 1, 1, signing=rx_sig, name="rx")
    base = rx.mav.signing.timestamp
    last: dict[tuple[int, int, int], int] = {}
    expected = 0
    for _ in range(3000):
        link, comp = rng.choice((0, 1, 2)), rng.choice((191, 190))
        tx = M.MAVLink(None, srcSystem=1, srcComponent=comp)
        tx.signing.secret_key = KEY if rng.random() < 0.7 else os.urandom(32)
        tx.signing.sign_outgoing = True
        tx.signing.link_id = link
        tx.signing.timestamp = base + rng.randint(-70 * TICKS_PER_S, 200)
        frame = bytearray(M.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(tx))
        if rng.random() < 0.1:  # a random trailer on a valid frame
            frame[-13:] = os.urandom(13)
        genuine = tx.signing.secret_key == KEY and bytes(frame) == bytes(
            M.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(_copy_of(tx, frame)))
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (frame[-13], 1, comp)
        if genuine:
            prev = last.get(stream)
            local = rx.mav.signing.timestamp
            ok = ts > prev if prev is not None else ts + 60 * TICKS_PER_S >= local
            if ok:
                last[stream] = ts
                expected += 1
        a.write(bytes(frame))
        rx.poll()
    assert rx_sig.counts["accepted"] == expected
    assert rx.rx_errors == 0


def _copy_of(tx, frame):
    """A MAVLink object that would sign ``frame``'s header with the key at its stamp."""
    c = M.MAVLink(None, srcSystem=tx.srcSystem, srcComponent=tx.srcComponent)
    c.seq = frame[4]
    c.signing.secret_key, c.signing.sign_outgoing = KEY, True
    c.signing.link_id = frame[-13]
    c.signing.timestamp = int.from_bytes(frame[-12:-6], "little")
    return c
