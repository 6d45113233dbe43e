"""A ground station and the companion on one autopilot link: neither takes it from the other.

The companion computer's usual set-up: one serial line to the autopilot, and MAVProxy on the
companion computer as the router (``--master`` the autopilot, ``--out`` the companion and the
ground station's radio). Everything the autopilot sends reaches both, the ground station's
COMMAND_ACKs and PARAM_VALUEs included. Here ``albatross sitl --realtime --airborne`` (the
ArduPlane personality) is the autopilot, stock MAVProxy the router and the pilot's ground
station (its commands typed on stdin), and the real
:class:`~companion.process.CompanionProcess` (``--engage``) flies behind MAVProxy's output.

MAVProxy runs with ``--streamrate -1``: its default REQUEST_DATA_STREAM (4 Hz) would set
every SR group of the channel it shares with the companion, ATTITUDE with them, and the
companion would be flying at 4 Hz (docs/autopilots.md, "Links").

Asserted: MAVProxy detects the vehicle, reads the whole parameter list and one parameter,
gets the answer to its own command (one the companion uses too: SET_MESSAGE_INTERVAL, here
for a message the autopilot lacks, FAILED) and takes over with a mode change; the autopilot
hears its heartbeats as the ground station's and the companion's as its onboard computer's;
the companion, engaged, saw the ground station's COMMAND_ACKs and took none for its own (its
streams stay granted), and let go at the pilot's mode change.
"""

from __future__ import annotations

import contextlib
import queue
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from sitl_procs import ENV, EXE, free_udp_ports, stop

from companion.link import RATE_REASKS, ReleaseCause
from companion.mavio import mavlink2 as M
from companion.process import CompanionOptions, CompanionProcess

pytestmark = pytest.mark.sitl

WALL_S = 30.0  #: wall seconds any one wait may take


class Lines:
    """A process's output lines, read in a thread; ``seen(text)`` without blocking."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.out: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._pump, args=(proc,), daemon=True)
        self._thread.start()

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.out.append(line)
            self._q.put(line)

    def seen(self, text: str) -> str | None:
        while True:
            try:
                line = self._q.get_nowait()
            except queue.Empty:
                return None
            if text in line:
                return line

    def join(self) -> None:
        self._thread.join(timeout=10)


class SharedLink:
    """The set-up of both tests: ``albatross sitl --realtime --airborne`` (ArduPlane), stock
    MAVProxy as its router and ground station (``say`` types a command on its stdin), and
    the real companion (``--engage``) behind MAVProxy's output; every process stopped on
    leaving the ``with`` block, whatever happened."""

    def __init__(self, tmp_path: Path) -> None:
        p_sitl, p_comp, p_fix = free_udp_ports(3)
        self.sitl = subprocess.Popen(EXE + [
            "sitl", "--realtime", "--airborne", "--personality", "ardupilot", "--seed", "3",
            "--duration", "300", "--mavlink", f"udpin:127.0.0.1:{p_sitl}",
            "--fix-feed", f"127.0.0.1:{p_fix}"], env=ENV, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.sitl_lines = Lines(self.sitl)
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        mp_cmd = [sys.executable, exe] if exe else [sys.executable, "-m", "MAVProxy.mavproxy"]
        self.mavproxy = subprocess.Popen(
            mp_cmd + [f"--master=udpout:127.0.0.1:{p_sitl}",
                      f"--out=udpout:127.0.0.1:{p_comp}",
                      "--streamrate=-1", "--no-state", f"--state-basedir={tmp_path}"],
            cwd=tmp_path, env=dict(ENV, HOME=str(tmp_path)), stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.mp = Lines(self.mavproxy)
        self.proc = CompanionProcess(CompanionOptions(
            mavlink=f"udpin:127.0.0.1:{p_comp}", engage=True, system_id=1,
            fixes=("127.0.0.1", p_fix)))

    def __enter__(self) -> SharedLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.shutdown()
        stop(self.sitl)
        self.sitl_lines.join()
        if self.mavproxy.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self.say("exit")
        stop(self.mavproxy)

    def say(self, line: str) -> None:
        assert self.mavproxy.stdin is not None
        self.mavproxy.stdin.write(line + "\n")
        self.mavproxy.stdin.flush()

    def build(self, on_messages: Callable[[list[Any]], None]) -> Any:
        """Build the companion, hand every batch it polls to ``on_messages``; its link."""
        self.proc.build()
        link, ep = self.proc.link, self.proc.endpoint
        assert link is not None and ep is not None
        poll = ep.poll

        def recording_poll() -> list[Any]:
            msgs = poll()
            on_messages(msgs)
            return msgs

        ep.poll = recording_poll  # type: ignore[method-assign]
        return link

    def engage(self, link: Any) -> None:
        deadline = time.monotonic() + WALL_S
        while link.control.name != "ENGAGED" and time.monotonic() < deadline:
            self.proc.step()
        assert link.control.name == "ENGAGED", (link.control, link.release_reason)

    def fly(self, seconds: float) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            self.proc.step()

    def fly_until(self, text: str, what: str) -> str:
        """Step the companion until MAVProxy prints ``text``."""
        deadline = time.monotonic() + WALL_S
        while time.monotonic() < deadline:
            self.proc.step()
            line = self.mp.seen(text)
            if line is not None:
                return line
            if self.sitl.poll() is not None or self.mavproxy.poll() is not None:
                break
        raise AssertionError(f"{what}: MAVProxy never printed {text!r}:\n"
                             + "".join(self.mp.out[-30:]) + "\nsitl:\n"
                             + "".join(self.sitl_lines.out))


def test_a_ground_station_sharing_the_link_keeps_its_heartbeats_params_and_commands(
        tmp_path: Path) -> None:
    acks_for_others: list[Any] = []

    def record_acks(msgs: list[Any]) -> None:
        acks_for_others.extend(m for m in msgs if m.get_type() == "COMMAND_ACK"
                               and m.target_system not in (0, 1))

    with SharedLink(tmp_path) as s:
        link = s.build(record_acks)
        s.fly_until("Detected vehicle 1:1", "vehicle detected")
        s.fly_until("Received ", "the parameter list")  # "Received N parameters"
        s.engage(link)
        s.say("param fetch SYSID_MYGCS")
        assert "255" in s.fly_until("SYSID_MYGCS = ", "a parameter read")
        # The companion's own command id, for a message this autopilot does not have.
        s.say("long SET_MESSAGE_INTERVAL 9999 1000000")
        s.fly_until("SET_MESSAGE_INTERVAL: FAILED", "the ground station's command")
        s.fly(2.0)  # the companion flies on, engaged
        assert link.control.name == "ENGAGED"
        s.say("mode FBWA")  # the pilot takes over
        s.fly_until("Mode FBWA", "the pilot's mode change")
        t_mode = time.monotonic()
        while link.control.name == "ENGAGED" and time.monotonic() - t_mode < 5.0:
            s.proc.step()
        streams = {name: st.state for name, st in link.streams.items()}
        results = list(link.commands.log)
    sitl_out = s.sitl_lines.out
    # The pilot's take-over released the companion; nothing else did.
    assert link.control.name == "RELEASED" and link.release_cause is ReleaseCause.MODE_CHANGE
    assert link.release_reason == "mode FBWA"
    # The ground station's answers reached the companion -- and were not taken for its own.
    assert any(a.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
               and a.result == M.MAV_RESULT_FAILED for a in acks_for_others), acks_for_others
    assert all(a.target_system == 255 for a in acks_for_others)
    assert not [r for _, c, r in results if c == M.MAV_CMD_SET_MESSAGE_INTERVAL
                and r == M.MAV_RESULT_FAILED], results
    assert streams and set(streams.values()) == {"seen"}, streams
    # The autopilot heard the ground station and the companion for what each is.
    last = "".join(sitl_out[-3:])
    assert "ground station 255:230" in last and "onboard computer 1:191" in last, last
    gcs_beats = int(last.split("ground station 255:230 x")[1].split(",")[0].split()[0])
    assert gcs_beats >= 5, last
    print(f"\nshared link: MAVProxy and the companion; {len(acks_for_others)} COMMAND_ACKs "
          f"for the ground station seen by the companion, none taken; streams {streams}; "
          f"{last.strip()}")


def test_a_router_that_sets_the_stream_rates_down_does_not_slow_the_control_loop(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # MAVProxy as router, the companion flying engaged at 25 Hz; then the ground station sets
    # the stream rate (`set streamrate 4`, what MAVProxy does by default on connecting): its
    # REQUEST_DATA_STREAM sets every SR group of the shared channel, ATTITUDE with them. The
    # companion sees its control stream fall to 4 Hz and asks for 25 Hz again.
    attitudes: list[float] = []

    def rate(since: float, until: float) -> float:
        return sum(since < t <= until for t in attitudes) / (until - since)

    with SharedLink(tmp_path) as s:
        link = s.build(lambda msgs: attitudes.extend(
            time.monotonic() for m in msgs if m.get_type() == "ATTITUDE"))
        s.engage(link)
        s.fly(3.0)
        t_before = time.monotonic()
        with caplog.at_level("WARNING", logger="companion.link"):
            s.say("set streamrate 4")
            s.fly(24.0)
        engaged = link.control.name
    mp = s.mp

    # ATTITUDEs per wall second since the router's request.
    per_s = [sum(t_before + k < t <= t_before + k + 1 for t in attitudes) for k in range(24)]
    before = rate(t_before - 3.0, t_before)
    reasks = [r.getMessage() for r in caplog.records if "ATTITUDE arrives at" in r.getMessage()]
    gave_up = [r.getMessage() for r in caplog.records if "not asking again" in r.getMessage()]
    print(f"\nrouter sets 4 Hz: ATTITUDE {before:.1f} Hz before; per second after: {per_s}; "
          f"{len(reasks)} re-asks, gave up: {bool(gave_up)}")
    # The router did set it down, and the companion saw it within its window and asked again.
    assert before > 20.0 and min(per_s[1:5]) <= 6, (before, per_s, "".join(mp.out[-20:]))
    assert 1 <= len(reasks) <= RATE_REASKS, reasks
    first = next(k for k in range(1, 24) if per_s[k] >= 20)  # 25 Hz again after a re-ask
    assert first <= 5 + 3, per_s
    # MAVProxy sets the rates again and again: the companion asks a bounded number of
    # times, says so, and flies on (engaged) at the rate it gets -- no tug of war for ever.
    if len(reasks) == RATE_REASKS:
        assert len(gave_up) <= 1
    assert engaged == "ENGAGED"
