"""A whole flight against each autopilot personality, with a stock client as the pilot
(takeoff, engage, the pilot's takeover, re-engage, return, land).

Nothing here is faked: ``albatross sitl --lockstep --personality X`` runs as its own process,
on the ground, with the Albatross airframe's parameter file (the companion's external
navigation is the autopilot's position source); the real
:class:`~companion.process.CompanionProcess` is stepped by the test, and the real
:class:`~groundstation.station.GroundStation` (``engage=True``) shares its memory mesh.
MAVSDK-Python, on its own shim endpoint (pymavlink's ``udpin`` answers only its last peer,
so each client has one), is the pilot. The flight, in order:

1. the operator's TAKEOFF and ARM (on the ground: the companion's estimate, sent as
   external navigation, is what the autopilot arms on); the launch and climb to the
   takeoff altitude are the autopilot's;
2. the operator's ARM in flight: the companion refuses it and sends no ARM;
3. the operator's search start: the station's ENGAGE, the companion takes control and flies
   the short pattern of a small zone north of the runway;
4. the pilot's mode change (MAVSDK ``action.hold()``: ArduPlane LOITER, PX4 AUTO.LOITER):
   the companion sends no attitude target after the HEARTBEAT that shows it, one
   ``Command RELEASED`` (mode change, the autopilot's mode) reaches the station, and the
   companion stays released, with no offboard switch, until the operator engages again;
5. the pilot's disarm in flight (MAVSDK ``action.disarm()``): refused by the autopilot;
6. the operator's engage: control taken again, the pattern flown on;
7. the operator's return, then land: the autopilot's own RTL and landing near the runway,
   and its own disarm after touchdown.

The lockstep runs faster than real time, and at real time while a MAVSDK call runs (its
timeouts are wall seconds); what is asserted is counted in simulated time and control steps,
so a loaded machine changes only the wall time (its waits are generous).
The companion's position fixes come from the shim's ``--fix-feed`` (noisy truth at 1 Hz):
with one vehicle there is no mesh ranging to localise it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import csv
import math
import queue
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.plugins.action import ActionError, ActionResult
from msgspec.structs import replace
from sitl_procs import ENV, EXE, free_udp_ports

from albatross.scenario import Anchor, Scenario, default_scenario
from companion import wire
from companion.bus import open_bus
from companion.mavio import mavlink2
from companion.mesh import MeshNode, MeshRouter
from companion.pathfollow import cross_track_error
from companion.phases import Phase
from companion.process import TAKEOFF_ALTITUDE_M, CompanionOptions, CompanionProcess
from groundstation import local_wire as op
from groundstation.station import GroundStation

pytestmark = pytest.mark.sitl

M = mavlink2
SYSID = 1
SEED = 11
#: Wall seconds any one phase may take on a loaded 2-core machine (it takes a few).
WALL_S = 120.0
#: Simulated seconds per wall second while the pilot's MAVSDK call runs.
PILOT_PACE = 1.0
#: Simulated seconds flown engaged before the pilot takes over, and after re-engaging.
ENGAGED_FIRST_S = 40.0
ENGAGED_AGAIN_S = 30.0
#: Simulated seconds the companion is watched staying released.
RELEASED_WATCH_S = 12.0
#: Companion estimate within this of home [m]: the return loiters round it (ArduPlane
#: WP_LOITER_RAD 60 m, PX4 NAV_LOITER_RAD 80 m), land.
HOME_NEAR_M = 100.0


@dataclass(frozen=True)
class Pers:
    """What differs between the personalities, as the test sees it."""

    name: str
    offboard: str  #: the companion's offboard mode
    takeoff_mode: str
    pilot_mode: str  #: MAVSDK hold()'s mode
    pilot_custom_mode: int
    return_mode: str
    disarm_refused: ActionResult  #: MAVSDK's result for a disarm in flight
    #: Touchdown at most this far from home [m]. ArduPlane lands on the runway along the
    #: take-off heading; PX4's AUTO.LAND spirals down round where it was ordered ("Landing at
    #: current position"; here within HOME_NEAR_M of home, NAV_LOITER_RAD 80 m), then
    #: flares and slides.
    touchdown_max_m: float


PERS = {
    "ardupilot": Pers("ardupilot", "GUIDED", "TAKEOFF", "LOITER", 12, "RTL",
                      ActionResult.FAILED, 120.0),
    "px4": Pers("px4", "OFFBOARD", "AUTO.TAKEOFF", "AUTO.LOITER", (4 << 16) | (3 << 24),
                "AUTO.RTL", ActionResult.COMMAND_DENIED, 100.0 + 2 * 80.0 + 150.0),
}


def small_scenario() -> Scenario:
    """One fixed-wing on the runway at the origin (heading north), a 300 m x 600 m zone
    just north of it: a parallel-lines pattern of about 2 km."""
    s = default_scenario()
    return replace(
        s, name="autopilot-flight",
        zone=replace(s.zone, x_min=-150.0, x_max=150.0, y_min=100.0, y_max=700.0,
                     split_y=400.0),
        coast=replace(s.coast, polygon=[]), vessels=replace(s.vessels, n_others=2),
        radar=replace(s.radar, duration_s=10.0),
        fleet=replace(s.fleet, fixed_wings=["fw1"], relays=["r1", "r2"],
                      informed_fixed_wings=1,
                      anchors=[Anchor("a1", -25.0, -25.0, 2.0), Anchor("a2", 25.0, 25.0, 2.0)]),
        mission=replace(s.mission, limit_s=900.0))


class Pilot:
    """MAVSDK-Python as the pilot's ground station, on its own asyncio loop in a thread: it
    runs in wall time beside the lockstep loop, which keeps stepping while it waits."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.sdk: Mavsdk | None = None
        self.system: System | None = None
        self.action: ActionAsync | None = None

    def submit(self, coro: Coroutine[Any, Any, Any]) -> concurrent.futures.Future:
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    async def connect(self) -> None:
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self.sdk.add_any_connection(f"udpout://127.0.0.1:{self.port}")
        self.system = await self.sdk.first_autopilot(timeout_s=60.0)
        assert self.system is not None, "MAVSDK found no autopilot"
        self.action = ActionAsync(self.system)

    async def hold(self) -> None:
        assert self.action is not None
        await self.action.hold()

    async def disarm(self) -> ActionResult | None:
        """The result of a disarm: None if it was accepted."""
        assert self.action is not None
        try:
            await self.action.disarm()
        except ActionError as exc:
            return exc.result
        return None

    def close(self) -> None:
        async def destroy() -> None:
            if self.sdk is not None:
                self.sdk.destroy()

        try:
            self.submit(destroy()).result(timeout=10)
        except Exception:  # noqa: BLE001 - closing after a failure must not hide it
            pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)


@dataclass
class Event:
    """One message through the companion's link, in the order it was handled or sent.

    ``kind`` "rx" (handled by the link) or "tx" (sent); ``mtype`` the message type;
    ``stamp`` an ATTITUDE's / SET_ATTITUDE_TARGET's / LOCKSTEP's time_boot_ms;
    ``mode`` an autopilot HEARTBEAT's custom_mode; ``command`` and ``params`` a
    COMMAND_LONG's; ``control`` the link's control state once the message was handled.
    """

    kind: str
    mtype: str
    t: float
    stamp: int | None = None
    mode: int | None = None
    command: int | None = None
    params: tuple[float, ...] = ()
    control: str = ""


@dataclass
class Flight:
    """The SITL process, the companion, the station and the pilot of one flight."""

    tmp_path: Path
    pers: Pers
    events: list[Event] = field(default_factory=list)
    #: (companion time, link control state, phase, mode name) whenever one changed
    states: list[tuple[float, str, str, str | None]] = field(default_factory=list)
    said: list[tuple[float, str]] = field(default_factory=list)
    marks: dict[str, tuple[float, int]] = field(default_factory=dict)
    #: companion times of the external navigation messages sent
    extnav_sent: list[float] = field(default_factory=list)

    def start(self) -> None:
        pc, pm, pf = free_udp_ports(3)
        self.truth_path = self.tmp_path / f"truth_{self.pers.name}.csv"
        cmd = EXE + ["sitl", "--lockstep", "--personality", self.pers.name,
                     "--seed", str(SEED), "--start", "0,0,0", "--duration", "1500",
                     "--system-id", str(SYSID), "--truth-log", str(self.truth_path),
                     "--mavlink", f"udpin:127.0.0.1:{pc}", "--mavlink", f"udpin:127.0.0.1:{pm}",
                     "--fix-feed", f"127.0.0.1:{pf}", "--fix-sigma", "1.0",
                     # a loaded machine may stall the test's loop for a while: the shim
                     # waits for it rather than fly on without the companion
                     "--lockstep-grace", "20"]
        self.sitl = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.sitl_out: list[str] = []
        lines: queue.Queue[str] = queue.Queue()

        def pump() -> None:
            assert self.sitl.stdout is not None
            for line in self.sitl.stdout:
                self.sitl_out.append(line)
                lines.put(line)

        threading.Thread(target=pump, daemon=True).start()
        deadline = time.monotonic() + 60
        while not any(line.startswith("sitl ") for line in self.sitl_out):
            if self.sitl.poll() is not None or time.monotonic() > deadline:
                raise AssertionError("sitl did not start:\n" + "".join(self.sitl_out[-40:]))
            time.sleep(0.05)

        self.scenario = small_scenario()
        bus = f"memory://autopilot-flight-{uuid.uuid4().hex}"
        self.node = MeshNode(open_bus(bus, 0), MeshRouter(0, relay=False))
        self.gs = GroundStation(self.scenario, self.node, engage=True)
        self.released_heard: list[wire.Command] = []
        self.node.on(wire.Command, self._gs_heard)
        self.proc = CompanionProcess(CompanionOptions(
            vehicle="fw1", bus=bus, mavlink=f"udpout:127.0.0.1:{pc}", await_plan=True,
            sim_time=True, system_id=SYSID, fixes=("127.0.0.1", pf)), self.scenario)
        self.proc.build()
        self._instrument()
        self.pilot = Pilot(pm)
        self.pilot_connect = self.pilot.submit(self.pilot.connect())

    # -- instrumentation ---------------------------------------------------------------
    def _gs_heard(self, msg: wire.Command) -> None:
        if msg.code == wire.CommandCode.RELEASED:
            self.released_heard.append(msg)

    def _instrument(self) -> None:
        """Record, in order, every message the link handles and the endpoint sends."""
        proc, link, endpoint = self.proc, self.proc.link, self.proc.endpoint
        assert link is not None and endpoint is not None
        handle, send = link.handle, endpoint.send

        def t() -> float:
            return float(proc.companion.t) if proc.companion is not None else 0.0

        def handled(msg: Any) -> bool:
            taken = handle(msg)
            mtype = msg.get_type()
            if msg.get_srcSystem() != SYSID:
                return taken
            if mtype == "ATTITUDE":
                self.events.append(Event("rx", mtype, t(), stamp=int(msg.time_boot_ms)))
            elif mtype == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                self.events.append(Event("rx", mtype, t(), mode=int(msg.custom_mode),
                                         control=link.control.name))
            return taken

        def sent(msg: Any) -> None:
            mtype = msg.get_type()
            ev = Event("tx", mtype, t())
            if mtype == "SET_ATTITUDE_TARGET":
                ev.stamp = int(msg.time_boot_ms)
            elif mtype == "NAMED_VALUE_INT":
                ev.stamp = int(msg.time_boot_ms)
            elif mtype == "COMMAND_LONG":
                ev.command = int(msg.command)
                ev.params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                             msg.param6, msg.param7)
            if mtype in ("ODOMETRY", "VISION_POSITION_ESTIMATE"):
                self.extnav_sent.append(ev.t)
            elif mtype != "TIMESYNC":
                self.events.append(ev)
            send(msg)

        def say(text: str) -> None:
            self.said.append((t(), text))
            print(f"companion: {text}", flush=True)

        link.handle = handled  # type: ignore[method-assign]
        endpoint.send = sent  # type: ignore[method-assign]
        proc._say = say  # type: ignore[method-assign]

    def mark(self, name: str) -> None:
        self.marks[name] = (self.t, len(self.events))

    # -- the loop ----------------------------------------------------------------------
    @property
    def t(self) -> float:
        assert self.proc.companion is not None
        return float(self.proc.companion.t)

    @property
    def link(self) -> Any:
        return self.proc.link

    def step(self) -> None:
        t = self.t
        self.gs.set_time(t)
        self.node.poll()
        self.gs.tick(t)
        self.proc.step()
        assert self.proc.phases is not None
        s = (self.t, self.link.control.name, str(self.proc.phases.phase), self.link.mode_name)
        if not self.states or self.states[-1][1:] != s[1:]:
            self.states.append(s)
        if self.sitl.poll() is not None:
            raise AssertionError("sitl exited:\n" + "".join(self.sitl_out[-40:]))

    def run_until(self, done: Callable[[], bool], sim_s: float, what: str,
                  pace: float | None = None) -> float:
        """Step until ``done()``; the simulated seconds it took. Fails after ``sim_s``
        simulated seconds (exact) or WALL_S wall seconds (a stuck loop). ``pace``: at most
        this many simulated seconds per wall second."""
        t0, w0 = self.t, time.monotonic()
        while not done():
            if pace is not None:
                ahead = w0 + (self.t - t0) / pace - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
            if self.t - t0 > sim_s or time.monotonic() - w0 > WALL_S:
                raise AssertionError(
                    f"{self.pers.name}: {what}: not within {sim_s:.0f} s (t={self.t:.1f}, "
                    f"{time.monotonic() - w0:.0f} s wall; control {self.link.control.name}, "
                    f"mode {self.link.mode_name}, armed {self.link.armed}, in_air "
                    f"{self.link.in_air}, alt {self.link.relative_alt}, phase "
                    f"{self.proc.phases.phase}; said {self.said[-5:]})")
            self.step()
        return self.t - t0

    def run_for(self, sim_s: float) -> None:
        t_end = self.t + sim_s
        self.run_until(lambda: self.t >= t_end, sim_s + 1.0, f"run {sim_s:.0f} s")

    def wait_pilot(self, fut: concurrent.futures.Future, what: str, sim_s: float = 30.0) -> Any:
        """Step the lockstep while the pilot's call runs, in real time (MAVSDK's timeouts
        are wall seconds, and so are a pilot's); its result."""
        self.run_until(fut.done, sim_s, what, pace=PILOT_PACE)
        return fut.result()

    def order(self, command: str) -> None:
        rid = f"{command}-{len(self.marks)}-{self.t:.2f}"
        ans = self.gs.vehicle_command(op.VehicleCommand(op.OPERATOR_VERSION, rid, "fw1",
                                                        command), self.t)
        assert ans.ok, ans
        self.mark(command)

    def distance_home(self) -> float:
        assert self.proc.companion is not None
        x, y = (float(v) for v in self.proc.companion.kf.position)
        return math.hypot(x, y)

    def close(self) -> None:
        for what in (self.pilot.close, self.proc.shutdown):
            try:
                what()
            except Exception:  # noqa: BLE001 - closing after a failure must not hide it
                pass
        if self.sitl.poll() is None:
            self.sitl.terminate()  # SIGTERM: it closes the truth log
            try:
                self.sitl.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.sitl.kill()
                self.sitl.wait()

    def truth(self) -> dict[str, np.ndarray]:
        with open(self.truth_path) as f:
            rows = list(csv.DictReader(f))
        return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


# -- the checks ---------------------------------------------------------------------------------
def _offboard_switches(f: Flight, events: list[Event]) -> list[Event]:
    prof = f.link.profile
    want = prof.set_mode_params(prof.offboard_mode)
    return [e for e in events if e.command == M.MAV_CMD_DO_SET_MODE
            and tuple(e.params[:3]) == tuple(want[:3])]


def _arms(events: list[Event]) -> list[Event]:
    return [e for e in events if e.command == M.MAV_CMD_COMPONENT_ARM_DISARM]


def _targets(events: list[Event]) -> list[Event]:
    return [e for e in events if e.mtype == "SET_ATTITUDE_TARGET"]


def _engaged_windows(f: Flight) -> list[tuple[float, float]]:
    """(start, end) companion times of each stretch in ENGAGED."""
    out, start = [], None
    for t, control, _, _ in f.states:
        if control == "ENGAGED" and start is None:
            start = t
        elif control != "ENGAGED" and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, f.t))
    return out


def _cross_track(f: Flight, mission: Any, windows: list[tuple[float, float]],
                 until: float) -> np.ndarray:
    """|cross-track| [m] of the companion's estimate on the plan's straight segments (after
    the first, and 10 s into each engaged stretch) while engaged."""
    assert f.proc.companion is not None
    w = mission.waypoints
    xt = []
    for r in f.proc.companion.history:
        if r.t > until or r.segment != "line" or r.index < 2:
            continue
        if not any(a + 10.0 <= r.t <= b for a, b in windows):
            continue
        (x0, y0, _), (x1, y1, _) = w[r.index - 1], w[r.index]
        d = math.hypot(x1 - x0, y1 - y0)
        xt.append(abs(cross_track_error((x0, y0), ((x1 - x0) / d, (y1 - y0) / d), r.x, r.y)))
    return np.asarray(xt)


def fly(tmp_path: Path, name: str) -> None:
    p = PERS[name]
    wall0 = time.monotonic()
    f = Flight(tmp_path, p)
    try:
        f.start()
        link = f.link
        comp = f.proc.companion
        phases = f.proc.phases
        assert comp is not None and phases is not None

        # -- on the runway: the autopilot known, on the ground, with a position (the
        # companion's external navigation); the pilot's MAVSDK connected.
        f.run_until(lambda: (f.pilot_connect.done() and link.profile is not None
                             and link.in_air is False and link.relative_alt is not None),
                    60.0, "on the runway with a position, MAVSDK connected", pace=PILOT_PACE)
        f.pilot_connect.result()
        assert link.profile.name == name and link.control.name == "IDLE"
        assert not link.armed

        # -- takeoff: the operator's TAKEOFF, then ARM on the ground.
        f.order("takeoff")
        f.run_until(lambda: link.mode_name == p.takeoff_mode, 10.0, "takeoff mode")
        f.order("arm")
        f.run_until(lambda: link.armed, 10.0, "armed on the ground")
        t_armed = f.t
        f.run_until(lambda: link.in_air is True, 20.0, "in the air")
        climb_to = TAKEOFF_ALTITUDE_M - 5.0
        f.run_until(lambda: (link.relative_alt or 0.0) >= climb_to, 120.0, "climb")
        takeoff_s = f.t - t_armed
        f.run_for(3.0)

        # -- the operator's ARM in flight: refused by the companion, nothing sent.
        f.order("arm")
        f.run_for(5.0)
        assert any("arm refused" in s and "in flight" in s for _, s in f.said), f.said[-5:]
        assert len(_arms(f.events)) == 1  # the one on the ground
        assert link.armed and link.in_air

        # -- until the operator's search: no offboard switch, no target, never engaged.
        before = f.events[:]
        assert not _offboard_switches(f, before) and not _targets(before)
        assert {c for _, c, _, _ in f.states} == {"IDLE"}
        f.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "search-1", "parallel"), f.t)
        f.mark("search")
        f.run_until(lambda: link.control.name == "ENGAGED", 30.0, "engaged by the search")
        t_engaged = f.t
        assert f.proc.follower is not None and f.proc.follower.plans.current is not None
        plan = comp.mission
        assert plan is not None and len(plan.waypoints) >= 10
        f.run_for(ENGAGED_FIRST_S)
        assert link.control.name == "ENGAGED" and phases.phase == Phase.ENGAGED

        # -- the pilot's mode change (MAVSDK hold): released within one control step.
        f.mark("hold")
        f.wait_pilot(f.pilot.submit(f.pilot.hold()), "MAVSDK hold()")
        f.run_until(lambda: link.control.name == "RELEASED", 5.0, "released")
        # (the step it let go in: perhaps while MAVSDK waited for its COMMAND_ACK)
        t_released = next(t for t, c, _, _ in f.states
                          if c == "RELEASED" and t >= f.marks["hold"][0])
        assert link.release_reason == f"mode {p.pilot_mode}"
        f.run_for(RELEASED_WATCH_S)

        # -- the pilot's disarm in flight: refused by the autopilot.
        result = f.wait_pilot(f.pilot.submit(f.pilot.disarm()), "MAVSDK disarm()")
        assert result == p.disarm_refused
        f.run_for(3.0)
        assert link.armed and link.in_air and link.control.name == "RELEASED"

        # -- the operator's engage: control taken again, the pattern flown on.
        f.order("engage")
        f.run_until(lambda: link.control.name == "ENGAGED", 20.0, "engaged again")
        t_reengaged = f.t
        f.run_for(ENGAGED_AGAIN_S)
        assert link.control.name == "ENGAGED"
        t_plan_end = f.t

        # -- the operator's return, then land: the autopilot's own.
        f.order("return")
        f.run_until(lambda: link.mode_name == p.return_mode, 10.0, "return mode")
        f.run_until(lambda: f.distance_home() < HOME_NEAR_M, 150.0, "back near home")
        f.order("land")
        f.run_until(lambda: phases.phase == Phase.LANDED and not link.armed, 600.0,
                    "landed and disarmed")
        f.run_for(2.0)
    except BaseException:
        print(f"{name}: sitl said:\n" + "".join(f.sitl_out[-30:]) if hasattr(f, "sitl")
              else "")
        raise
    finally:
        f.close()

    ev = f.events
    # The release: the first autopilot HEARTBEAT in the pilot's mode after the hold.
    i_hold = f.marks["hold"][1]
    i_hb = next(i for i in range(i_hold, len(ev)) if ev[i].mtype == "HEARTBEAT"
                and ev[i].mode == p.pilot_custom_mode)
    assert ev[i_hb].control == "RELEASED"  # let go while handling that heartbeat
    i_engage = f.marks["engage"][1]
    # Within one control step: no target stamped with a later ATTITUDE than the last one
    # received before that heartbeat -- none at all, in fact, until the operator's engage.
    last_att = max(e.stamp for e in ev[:i_hb] if e.mtype == "ATTITUDE")
    late = [e for e in _targets(ev[i_hb:i_engage]) if e.stamp > last_att]
    assert not late, late[:3]
    after_hb = _targets(ev[i_hb:i_engage])
    steps_late = len({e.stamp for e in after_hb})
    assert steps_late == 0
    # Not vacuous: the companion flew up to that heartbeat (its last target answered one
    # of the last two ATTITUDEs before it: the newest is stepped at the end of its batch).
    atts = [e.stamp for e in ev[:i_hb] if e.mtype == "ATTITUDE"]
    assert atts[-2] <= _targets(ev[:i_hb])[-1].stamp <= last_att
    # Stayed released: no offboard switch, control RELEASED until the operator's engage.
    assert not _offboard_switches(f, ev[i_hb:i_engage])
    t_engage_order = f.marks["engage"][0]
    ctl = [c for t, c, _, _ in f.states if t_released <= t < t_engage_order]
    assert ctl and set(ctl) == {"RELEASED"}, ctl
    # Exactly one offboard switch per engagement (PX4's after its setpoint warm-up).
    assert len(_offboard_switches(f, ev[f.marks["search"][1]:i_hb])) == 1
    assert len(_offboard_switches(f, ev[i_engage:])) == 1
    # The station heard exactly one RELEASED for the pilot's take-over, with the reason and
    # the autopilot's mode, and one for the operator's return.
    rel = list(f.gs.control.releases)
    assert [r.reason for r in rel] == ["mode_change", "operator"], rel
    assert rel[0].custom_mode == p.pilot_custom_mode
    assert len([m for m in f.released_heard
                if t_released - 1.0 <= m.t <= t_engage_order]) == 1
    # The companion never disarmed, and armed once, on the ground.
    arms = _arms(ev)
    assert len(arms) == 1 and arms[0].params[0] == 1.0 and arms[0].t <= t_armed
    # The phases, in order (a released vehicle is airborne in the pilot's hands).
    hist = [str(h) for h in phases.history]
    want = ["on_ground", "takeoff", "airborne", "engaged", "airborne", "engaged", "return",
            "landing", "landed"]
    it = iter(hist)
    assert all(w in it for w in want), hist

    # The truth: climbed, flew the pattern, the pilot's mode, landed near the runway.
    tr = f.truth()
    tt, x, y, z = tr["t"], tr["x"], tr["y"], tr["z"]
    armed = tr["armed"].astype(bool)
    # From the runway, on the position the companion told it: external navigation went out
    # before the arming, and the autopilot's estimate was the runway.
    i_arm = int(np.argmax(armed))
    g = i_arm - 1  # the last row on the runway (the catapult fires as it arms in TAKEOFF)
    assert armed[i_arm] and g >= 0 and z[g] < 1.0 and math.hypot(x[g], y[g]) < 5.0
    assert f.extnav_sent and f.extnav_sent[0] < t_armed
    assert math.hypot(tr["est_x"][g] - x[g], tr["est_y"][g] - y[g]) < 5.0
    assert z.max() >= TAKEOFF_ALTITUDE_M - 5.0
    windows = _engaged_windows(f)
    assert len(windows) >= 2
    xt = _cross_track(f, plan, windows, t_plan_end)
    legs = max(r.index for r in comp.history if r.segment == "line" and r.t <= t_plan_end)
    assert legs >= 5, legs  # into the pattern's lanes, not only its first leg
    assert len(xt) > 200, len(xt)
    xt_rms = float(np.sqrt(np.mean(xt**2)))
    assert xt_rms <= 5.0, xt_rms
    # The companion's estimate (what the cross-track is measured on) near the truth.
    assert comp is not None
    hist_t = np.array([r.t for r in comp.history])
    hx = np.array([r.x for r in comp.history])
    hy = np.array([r.y for r in comp.history])
    eng = np.zeros(len(tt), bool)
    for a, b in windows:
        eng |= (tt >= a) & (tt <= b)
    k = np.clip(np.searchsorted(hist_t, tt[eng]), 0, len(hist_t) - 1)
    est_err = np.hypot(hx[k] - x[eng], hy[k] - y[eng])
    assert np.percentile(est_err, 95) <= 15.0, np.percentile(est_err, 95)
    # No failsafe at any hand-over (ArduPlane's GUIDED timeout, PX4's offboard loss).
    assert not tr["failsafe"].any()
    mode = tr["mode"].astype(int)
    offboard = f.link.profile.custom_mode(p.offboard)
    assert {offboard, p.pilot_custom_mode} <= set(mode.tolist())
    i_pilot = int(np.argmax((mode == p.pilot_custom_mode) & (tt > t_engaged)))
    assert mode[i_pilot] == p.pilot_custom_mode
    # The companion hears of it by the autopilot's next HEARTBEAT (both send one at once).
    release_after_s = t_released - tt[i_pilot]
    assert 0.0 <= release_after_s <= 1.0 + 1e-6
    landed = tr["landed"].astype(bool)
    flying = np.flatnonzero(~landed & (z > 5.0))
    i_td = int(flying[-1] + np.argmax(landed[flying[-1]:]))
    assert landed[i_td]
    touchdown_m = float(math.hypot(x[i_td], y[i_td]))
    assert touchdown_m <= p.touchdown_max_m, touchdown_m
    assert landed[-1] and tr["armed"][-1] == 0 and z[-1] < 1.0
    # Armed from the launch to the touchdown (the disarm in flight was refused), disarmed by
    # the autopilot itself after it (the companion sent no DISARM: see above).
    assert armed[i_arm:i_td + 1].all()
    disarm_row = int(i_td + np.argmax(~armed[i_td:]))
    assert not armed[disarm_row]

    engaged_s = sum(b - a for a, b in windows)
    wall = time.monotonic() - wall0
    print(f"\n{name}: takeoff {takeoff_s:.1f} s (armed to {climb_to:.0f} m), engaged "
          f"{engaged_s:.1f} s in {len(windows)} stretches (search at "
          f"{f.marks['search'][0]:.1f} s, re-engaged at {t_reengaged:.1f} s, {legs} legs of "
          f"{len(plan.waypoints) - 1}), release latency {steps_late} control steps after the "
          f"HEARTBEAT showing {p.pilot_mode} ({release_after_s:.2f} s after the autopilot's "
          f"mode change), cross-track RMS {xt_rms:.2f} m, touchdown {touchdown_m:.0f} m from "
          f"home at t={tt[i_td]:.1f} s, disarmed at t={tt[disarm_row]:.1f} s; "
          f"{f.t:.0f} s simulated in {wall:.0f} s wall")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_takeoff_engage_pilot_takes_over_reengage_return_land(tmp_path: Path,
                                                              personality: str) -> None:
    fly(tmp_path, personality)
