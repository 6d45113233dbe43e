"""A whole short flight with the autopilot and the companion joined by a serial line.

``albatross sitl --lockstep --mavlink serial:/dev/pts/N:921600`` runs as its own process, on
the ground (ArduPlane personality, the airframe's parameter file); the real
:class:`~companion.process.CompanionProcess`, stepped by the test with the real
:class:`~groundstation.station.GroundStation` on a memory mesh, opens its own pseudo-terminal
as ``serial:/dev/pts/M:921600``. Between the two pseudo-terminals the test's
:class:`NullModem` copies bytes both ways at the byte rate of a 921600 baud 8N1 line (92160
bytes/s): what a UART cable between the companion computer and the autopilot's TELEM2
carries. MAVLink goes over nothing else; the SITL's truth fixes (noisy truth at 1 Hz, a
stand-in for the mesh's localisation of a single vehicle) still come by UDP, as in every
single-vehicle SITL flight.

The flight: on the runway with a position (the companion's external navigation), the
operator's TAKEOFF and ARM, the climb, the search start (ENGAGE), a few legs of the pattern
flown by the companion, the operator's RETURN (released, the autopilot's RTL) back near
home. Asserted: the phases in order, engaged once and released by the return, the
cross-track error on the legs, no failsafe, no malformed byte over the line, the shim
taking the companion for an onboard computer of its own system (never a ground station);
measured and printed: the line's bytes per second each way, against its capacity.
"""

from __future__ import annotations

import math
import os
import select
import subprocess
import threading
import time
import tty
import uuid
from pathlib import Path

import numpy as np
import pytest
from sitl_procs import ENV, EXE, free_udp_ports, stop
from test_autopilot_flight import _cross_track, small_scenario

from companion.bus import open_bus
from companion.mesh import MeshNode, MeshRouter
from companion.phases import Phase
from companion.process import TAKEOFF_ALTITUDE_M, CompanionOptions, CompanionProcess
from groundstation import local_wire as op
from groundstation.station import GroundStation

pytestmark = pytest.mark.sitl

BAUD = 921600
#: 8N1: a start bit, 8 data bits, a stop bit per byte.
BYTE_RATE = BAUD / 10
SEED = 11
#: Simulated seconds flown engaged before the return.
ENGAGED_S = 45.0
#: Wall seconds any one phase may take on a loaded machine.
WALL_S = 60.0
HOME_NEAR_M = 150.0


class NullModem:
    """Two pseudo-terminals joined like a null-modem cable: what one side's program writes
    to its slave comes out of the other's, at most ``byte_rate`` bytes per second each way
    (the line's own pace: a byte waits for the ones before it)."""

    CHUNK = 64  #: bytes put on the line at once (0.7 ms at 921600 baud)

    def __init__(self, byte_rate: float = BYTE_RATE) -> None:
        self.byte_rate = byte_rate
        self.ends = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo or line discipline before the program opens it
            os.set_blocking(master, False)
            self.ends.append((master, slave, os.ttyname(slave)))
        #: bytes carried: [0] from end 0 to end 1, [1] from end 1 to end 0
        self.carried = [0, 0]
        self.most_queued = [0, 0]
        self._queue = [bytearray(), bytearray()]
        self._free_at = [0.0, 0.0]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def name(self, end: int) -> str:
        return self.ends[end][2]

    def _run(self) -> None:
        masters = [self.ends[0][0], self.ends[1][0]]
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = 0.05
            for d in (0, 1):
                if self._queue[d]:
                    timeout = min(timeout, max(self._free_at[d] - now, 0.0))
            try:
                ready, _, _ = select.select(masters, [], [], timeout)
            except (OSError, ValueError):
                return
            for d, fd in enumerate(masters):
                if fd in ready:
                    try:
                        self._queue[d] += os.read(fd, 65536)
                    except (BlockingIOError, OSError):
                        pass
                    self.most_queued[d] = max(self.most_queued[d], len(self._queue[d]))
            now = time.monotonic()
            for d in (0, 1):
                q = self._queue[d]
                while q and now >= self._free_at[d]:
                    try:
                        n = os.write(masters[1 - d], bytes(q[:self.CHUNK]))
                    except (BlockingIOError, OSError):
                        break  # the reader is behind: the bytes wait on the line
                    del q[:n]
                    self.carried[d] += n
                    self._free_at[d] = max(self._free_at[d], now) + n / self.byte_rate

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for master, slave, _ in self.ends:
            for fd in (master, slave):
                try:
                    os.close(fd)
                except OSError:
                    pass


class SerialFlight:
    """The SITL process on end 0 of the null modem, the companion on end 1, the station."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.line = NullModem()
        (pf,) = free_udp_ports(1)
        self.truth_path = tmp_path / "truth.csv"
        cmd = EXE + ["sitl", "--lockstep", "--personality", "ardupilot", "--seed", str(SEED),
                     "--start", "0,0,0", "--duration", "900", "--truth-log",
                     str(self.truth_path), "--mavlink", f"serial:{self.line.name(0)}:{BAUD}",
                     "--fix-feed", f"127.0.0.1:{pf}", "--fix-sigma", "1.0",
                     "--lockstep-grace", "20"]
        self.sitl = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.sitl_out: list[str] = []

        def pump() -> None:
            assert self.sitl.stdout is not None
            for line in self.sitl.stdout:
                self.sitl_out.append(line)

        self._pump = threading.Thread(target=pump, daemon=True)
        self._pump.start()
        deadline = time.monotonic() + 60
        while not any(line.startswith("sitl ") for line in self.sitl_out):
            if self.sitl.poll() is not None or time.monotonic() > deadline:
                raise AssertionError("sitl did not start:\n" + "".join(self.sitl_out[-40:]))
            time.sleep(0.05)
        self.scenario = small_scenario()
        bus = f"memory://serial-link-{uuid.uuid4().hex}"
        self.node = MeshNode(open_bus(bus, 0), MeshRouter(0, relay=False))
        self.gs = GroundStation(self.scenario, self.node, engage=True)
        self.proc = CompanionProcess(CompanionOptions(
            vehicle="fw1", bus=bus, mavlink=f"serial:{self.line.name(1)}:{BAUD}",
            await_plan=True, sim_time=True, system_id=1, fixes=("127.0.0.1", pf)),
            self.scenario)
        self.proc.build()
        self.said: list[tuple[float, str]] = []
        self.proc._say = lambda text: self.said.append((self.t, text))  # type: ignore
        #: (time, control state, phase) whenever one changed
        self.states: list[tuple[float, str, str]] = []
        self.marks: dict[str, tuple[float, float, list[int]]] = {}

    @property
    def t(self) -> float:
        c = self.proc.companion
        return float(c.t) if c is not None else 0.0

    def mark(self, name: str) -> None:
        """Remember the simulated and wall time and the bytes carried so far."""
        self.marks[name] = (self.t, time.monotonic(), list(self.line.carried))

    def step(self) -> None:
        t = self.t
        self.gs.set_time(t)
        self.node.poll()
        self.gs.tick(t)
        self.proc.step()
        assert self.proc.link is not None and self.proc.phases is not None
        s = (self.t, self.proc.link.control.name, str(self.proc.phases.phase))
        if not self.states or self.states[-1][1:] != s[1:]:
            self.states.append(s)
        if self.sitl.poll() is not None:
            raise AssertionError("sitl exited:\n" + "".join(self.sitl_out[-40:]))

    def run_until(self, done, sim_s: float, what: str) -> None:
        t0, w0 = self.t, time.monotonic()
        link = self.proc.link
        while not done():
            if self.t - t0 > sim_s or time.monotonic() - w0 > WALL_S:
                raise AssertionError(
                    f"{what}: not within {sim_s:.0f} s (t={self.t:.1f}, "
                    f"{time.monotonic() - w0:.0f} s wall; control {link.control.name}, mode "
                    f"{link.mode_name}, armed {link.armed}, in_air {link.in_air}, alt "
                    f"{link.relative_alt}; said {self.said[-4:]})")
            self.step()

    def order(self, command: str) -> None:
        rid = f"{command}-{len(self.marks)}-{self.t:.2f}"
        ans = self.gs.vehicle_command(op.VehicleCommand(op.OPERATOR_VERSION, rid, "fw1",
                                                        command), self.t)
        assert ans.ok, ans

    def distance_home(self) -> float:
        assert self.proc.companion is not None
        x, y = (float(v) for v in self.proc.companion.kf.position)
        return math.hypot(x, y)

    def close(self) -> str:
        """Stop everything; the SITL's last lines."""
        try:
            self.proc.shutdown()
        finally:
            stop(self.sitl)  # SIGTERM: it closes the truth log and says whom it heard
            self._pump.join(timeout=10)
            self.line.close()
        return "".join(self.sitl_out[-5:])

    def truth(self) -> dict[str, np.ndarray]:
        import csv

        with open(self.truth_path) as f:
            rows = list(csv.DictReader(f))
        return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.mark.timeout(180)
def test_a_whole_flight_over_a_921600_baud_serial_line(tmp_path: Path) -> None:
    wall0 = time.monotonic()
    f = SerialFlight(tmp_path)
    try:
        link, phases, comp = f.proc.link, f.proc.phases, f.proc.companion
        assert link is not None and phases is not None and comp is not None
        f.run_until(lambda: (link.profile is not None and link.in_air is False
                             and link.relative_alt is not None), 60.0,
                    "on the runway with a position")
        f.mark("runway")
        # (a frame cut by the open's flush of what was already on the line may count once)
        rx_errors0 = f.proc.endpoint.rx_errors
        f.order("takeoff")
        f.run_until(lambda: link.mode_name == "TAKEOFF", 10.0, "takeoff mode")
        f.order("arm")
        f.run_until(lambda: link.armed, 10.0, "armed")
        f.run_until(lambda: (link.relative_alt or 0.0) >= TAKEOFF_ALTITUDE_M - 5.0, 120.0,
                    "climb")
        t_climbed = f.t
        f.run_until(lambda: f.t >= t_climbed + 3.0, 4.0, "the takeoff's end")
        f.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "search-1", "parallel"), f.t)
        f.run_until(lambda: link.control.name == "ENGAGED", 30.0, "engaged by the search")
        t_engaged = f.t
        f.mark("engaged")
        plan = comp.mission
        assert plan is not None and len(plan.waypoints) >= 6
        t_end = f.t + ENGAGED_S
        f.run_until(lambda: f.t >= t_end, ENGAGED_S + 1.0, "the pattern")
        assert link.control.name == "ENGAGED" and phases.phase == Phase.ENGAGED
        f.mark("return")
        t_plan_end = f.t
        f.order("return")
        f.run_until(lambda: link.mode_name == "RTL", 10.0, "return mode")
        f.run_until(lambda: f.distance_home() < HOME_NEAR_M, 150.0, "back near home")
        f.mark("home")
        rx_errors = f.proc.endpoint.rx_errors - rx_errors0
        comp_rx, comp_tx = f.proc.endpoint.rx_bytes, f.proc.endpoint.tx_bytes
    finally:
        sitl_said = f.close()
    wall = time.monotonic() - wall0

    # The phases in order; engaged once, released by the operator's return.
    hist = [str(h) for h in phases.history]
    it = iter(hist)
    assert all(w in it for w in ["on_ground", "takeoff", "airborne", "engaged", "return"]), hist
    engaged = [(t, c) for t, c, _ in f.states if c == "ENGAGED"]
    assert engaged and engaged[0][0] == t_engaged
    controls = [c for _, c, _ in f.states]
    assert controls.count("ENGAGED") == 1 and controls[-1] == "RELEASED", f.states
    assert link.release_cause is not None and link.release_cause.value == "operator"
    # The pattern, flown by the companion: a few legs, on the line.
    windows = [(t_engaged, t_plan_end)]
    xt = _cross_track(f, plan, windows, t_plan_end)  # type: ignore[arg-type]
    legs = max(r.index for r in comp.history if r.segment == "line" and r.t <= t_plan_end)
    assert legs >= 3, legs
    assert len(xt) > 200, len(xt)
    xt_rms = float(np.sqrt(np.mean(xt**2)))
    xt_max = float(np.max(xt))
    assert xt_rms <= 5.0, xt_rms
    tr = f.truth()
    assert not tr["failsafe"].any()  # the GUIDED timeout never ran out over the line
    assert tr["z"].max() >= TAKEOFF_ALTITUDE_M - 5.0
    # Not a byte lost or mangled in flight; the shim took the companion for its onboard computer.
    assert rx_errors == 0
    assert "onboard computer 1:191" in sitl_said and "ground station" not in sitl_said, \
        sitl_said

    # The line's load, each way, per simulated second (what a real flight at real time puts
    # on the cable) and per wall second of this faster-than-real-time run.
    (t0, w0, c0), (t1, w1, c1) = f.marks["engaged"], f.marks["return"]
    sim_s, wall_s = t1 - t0, w1 - w0
    up = (c1[0] - c0[0]) / sim_s  # autopilot -> companion
    down = (c1[1] - c0[1]) / sim_s  # companion -> autopilot
    up_w, down_w = (c1[0] - c0[0]) / wall_s, (c1[1] - c0[1]) / wall_s
    assert max(up_w, down_w) <= BYTE_RATE * 1.05  # the modem's own pace, as a check
    assert max(up, down) < 0.25 * BYTE_RATE, (up, down)
    total_sim = f.marks["home"][0] - f.marks["runway"][0]
    print(f"\nserial link {BAUD} baud 8N1 ({BYTE_RATE:.0f} B/s each way), engaged "
          f"t={t0:.1f}..{t1:.1f} s: autopilot->companion {up:.0f} B/s "
          f"({100 * up / BYTE_RATE:.1f} % of the line), companion->autopilot {down:.0f} B/s "
          f"({100 * down / BYTE_RATE:.1f} %) per simulated second; {up_w:.0f} / {down_w:.0f} "
          f"B/s per wall second at {sim_s / wall_s:.1f}x real time; most queued on the line "
          f"{max(f.line.most_queued)} B; companion endpoint rx {comp_rx} B, tx {comp_tx} B, "
          f"rx errors in flight {rx_errors} ({rx_errors0} at the open)")
    print(f"flight: phases {' > '.join(dict.fromkeys(hist))}; {legs} legs of "
          f"{len(plan.waypoints) - 1} in {ENGAGED_S:.0f} s engaged, cross-track RMS "
          f"{xt_rms:.2f} m (max {xt_max:.1f} m, {len(xt)} steps); {total_sim:.0f} s simulated "
          f"from the runway to home; {wall:.1f} s wall in all; sitl: {sitl_said.strip()}")
