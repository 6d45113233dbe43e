"""`albatross search`: ask the ground station for a search and follow it.

The operator's terminal reaches the ground station the way every node reaches the mesh: by a
bus configuration (``--bus``, the syntax of ``albatross companion --bus``), on the station's
local keys (:mod:`groundstation.local_wire`), never over the radio. Nothing of the simulator
is read, so the same command serves a SITL fleet and the station of a real one.
``albatross fleet up`` writes the configuration that reaches its station into its run folder
(:data:`STATION_BUS_FILE`); without ``--bus``, ``--run`` (default ``runs/fleet``) reads it,
and the scenario beside it for the default time limit.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from albatross.clock import WallClock
from albatross.roles import Role
from albatross.scenario import default_scenario, load_scenario
from companion.bus import Bus, open_bus
from companion.wire import Mode
from groundstation import local_wire as op

__all__ = ["register", "STATION_BUS_FILE", "DEFAULT_RUN", "SearchFollower", "station_bus"]

log = logging.getLogger(__name__)

#: The Zenoh config (JSON5) that reaches the ground station, in a run folder.
STATION_BUS_FILE = "station_bus.json5"
DEFAULT_RUN = Path("runs/fleet")
#: The operator's node id on the bus: no vehicle's, never routed by the mesh.
OPERATOR_NODE_ID = 0xFFFE


def register(sub: argparse._SubParsersAction) -> None:
    _register_search(sub)


# -- albatross search -------------------------------------------------------------------------
def _register_search(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "search",
        help="start a search on the ground station and follow it",
        description="Ask the ground station (of a fleet brought up by `albatross fleet up`, "
        "or of real vehicles) for a search: it builds the plan (informed: from the base "
        "radar's scans) and sends each fixed-wing its waypoints over the mesh. The station "
        f"is reached by --bus, or else by RUN/{STATION_BUS_FILE}, which `fleet up` writes. "
        "Shows time, each vehicle's position and "
        "mode and the detections; exits 0 with a summary once the ground station has the "
        "target confirmed; 1 on timeout, when no plan can be made, when the search ends "
        "with no target confirmed (the station plans round after round until the "
        "scenario's mission.limit_s), or when the ground station goes silent or the "
        "fleet's clock stops (--stale-after).")
    p.add_argument("--strategy", required=True,
                   choices=["informed", "parallel", "creeping", "spiral"])
    p.add_argument("--bus", help="bus that reaches the ground station: `zenoh`, "
                   "`zenoh:CONFIG.json5` or inline `zenoh:{...}` (default: "
                   f"zenoh:RUN/{STATION_BUS_FILE})")
    p.add_argument("--run", type=Path, default=DEFAULT_RUN,
                   help=f"run folder of a SITL fleet, for its {STATION_BUS_FILE} and "
                   f"scenario.toml when --bus or --scenario is not given (default: {DEFAULT_RUN})")
    p.add_argument("--scenario", type=Path,
                   help="scenario TOML, for the default --timeout (default: RUN/scenario.toml "
                   "without --bus, else the built-in one)")
    p.add_argument("--timeout", type=float,
                   help="seconds of the station's time (SITL: simulated) after the start of "
                   "the search (default: the scenario's mission time limit)")
    p.add_argument("--wall-timeout", type=float, default=math.inf,
                   help="give up after this many wall seconds")
    p.add_argument("--stale-after", type=float, default=30.0, metavar="S",
                   help="give up when the ground station has sent no status, or the fleet's "
                   "clock has not moved, for S wall seconds (fleet down, world stopped; "
                   "default 30)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.add_argument("--view", action="store_true",
                   help="serve a live map on localhost (URL printed) of the station's status: "
                   "each vehicle where the station hears it, the phase, the confirmed target")
    p.add_argument("--view-port", type=int, default=0, help="the live map's port (0: a free one)")
    p.add_argument("--view-hold", type=float, default=0.0, metavar="S",
                   help="keep serving the live map S seconds after the search ends")
    p.set_defaults(func=_run_search)


def station_bus(bus: str | None, run: Path) -> str | None:
    """The bus spec that reaches the station: ``bus``, else the run folder's
    :data:`STATION_BUS_FILE`; None when neither is there."""
    if bus:
        return bus
    path = run / STATION_BUS_FILE
    return f"zenoh:{path}" if path.is_file() else None


def _time_limit(args: argparse.Namespace) -> float:
    """``--timeout``, else the mission time limit of the scenario in use."""
    if args.timeout is not None:
        return float(args.timeout)
    return _scenario(args).mission.limit_s


def _scenario(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The scenario in use: ``--scenario``, a SITL fleet's, else the built-in one."""
    path = args.scenario
    if path is None and not args.bus and (args.run / "scenario.toml").is_file():
        path = args.run / "scenario.toml"
    return load_scenario(path) if path is not None else default_scenario()


@dataclass
class SearchFollower:
    """What the operator knows of the station and of its own search, status by status.

    Pure bookkeeping on wall times passed in (no I/O), so that the rules can be read in one
    place: :meth:`should_ask` when to (re)send the request, :meth:`check_link` why to give
    up on the station, :meth:`follow` what to show and when the search has ended.

    Parameters
    ----------
    request : SearchRequest
        This operator's request; only statuses that name its ``request_id`` are followed.
    timeout_s : float
        Station seconds after the start of the search before a timeout.
    stale_after_s : float
        Wall seconds without a status, or without the station's clock moving, before
        giving up.
    hint : str
        Where to look when the station is silent (appended to the messages).
    """

    request: op.SearchRequest
    timeout_s: float
    stale_after_s: float
    hint: str = ""
    latest: op.StationStatus | None = field(default=None, init=False)
    t_status: float = field(default=-math.inf, init=False)  #: wall time of the last status
    #: wall time of the last move of the station's clock
    t_moved: float = field(default=-math.inf, init=False)
    #: The clock has moved since first heard: a fleet just brought up waits for every shim
    #: before its first tick, and is not stopped.
    ticking: bool = field(default=False, init=False)
    t_asked: float = field(default=-math.inf, init=False)
    #: station time at which the search started
    t_start: float | None = field(default=None, init=False)
    t_line: float = field(default=-math.inf, init=False)
    #: what ``--json`` prints at the end
    result: dict = field(init=False)
    #: the releases already shown (:meth:`on_control`)
    releases_shown: set[tuple[int, float]] = field(default_factory=set, init=False)
    #: the vehicles shown as lost (:meth:`follow`)
    lost_shown: set[str] = field(default_factory=set, init=False)
    #: ``--view``: a :class:`groundstation.live_view.StatusFollower` given every status
    view: Any = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.result = {"strategy": self.request.strategy, "confirmed": False}

    def on_status(self, m: op.StationStatus, now: float) -> None:
        if self.latest is not None and m.t != self.latest.t:
            self.t_moved, self.ticking = now, True
        self.latest = m
        self.t_status = now
        if self.view is not None:
            self.view.on_status(m)

    def on_control(self, m: op.ControlStatus) -> list[str]:
        """Console lines for the releases in the station's control status not shown yet: a
        vehicle whose companion let go flies on in its pilot's or autopilot's hands until
        the operator engages it again (``albatross vehicle NAME engage``)."""
        lines = []
        for r in m.releases:
            if (r.node_id, r.vehicle_t) in self.releases_shown:
                continue
            self.releases_shown.add((r.node_id, r.vehicle_t))
            self.result.setdefault("releases", []).append(
                {"vehicle": r.vehicle, "t": r.t, "reason": r.reason})
            lines.append(f"[yellow]{r.vehicle} released control at t={r.t:.1f} s: {r.reason} "
                         f"(autopilot mode {r.custom_mode}); `albatross vehicle {r.vehicle} "
                         "engage` takes it again")
        return lines

    @property
    def mine(self) -> bool:
        """The station's status is about this operator's request."""
        return self.latest is not None and self.latest.request_id == self.request.request_id

    def should_ask(self, now: float) -> bool:
        """Whether to (re)send the request: once a second until the station takes it."""
        if self.mine or now - self.t_asked < 1.0:
            return False
        self.t_asked = now
        return True

    def check_link(self, now: float) -> tuple[str, str] | None:
        """``(message, console line)`` when the station or its clock is gone, else None."""
        st, stale = self.latest, self.stale_after_s
        if st is None and now > stale:
            return "no ground station", (
                f"[red]no answer from the ground station in {stale:.0f} s: "
                f"is it up?{self.hint}")
        if st is not None and now - self.t_status > stale:
            return "ground station lost", (
                f"[red]lost the ground station: no status for {stale:.0f} s "
                f"(is it down?{self.hint})")
        if st is not None and self.ticking and now - self.t_moved > stale:
            return "fleet clock stopped", (
                f"[red]the fleet's clock has stopped at t={st.t:.1f} s for {stale:.0f} s "
                f"(world process down or stalled?{self.hint})")
        return None

    def follow(self, now: float) -> tuple[list[str], int | None]:
        """Console lines for the latest status of this search, and the exit code once it
        has ended (None while it goes on)."""
        st = self.latest
        if st is None or not self.mine:
            return [], None
        lines: list[str] = []
        if self.t_start is None:
            self.t_start = st.t
            lines.append(f"search {self.request.request_id} ({self.request.strategy}) "
                         f"started at t={st.t:.1f} s: {st.message}")
        if st.phase in (op.Phase.FAILED, op.Phase.FLOWN):
            self.result["message"] = st.message
            return [*lines, f"[red]search {st.phase}: {st.message}"], 1
        if st.confirmed:
            dt = st.confirmed_t - self.t_start
            at = (f" at t={st.target_seen_t:.1f} s" if st.target_seen_t > 0
                  else "")  # a station before target_seen_t sends 0
            self.result.update(confirmed=True, x=st.target_x, y=st.target_y,
                               seen_t=st.target_seen_t, t=st.confirmed_t, search_s=dt,
                               hits=st.target_hits, detections=st.detections)
            return [*lines, f"[green]target confirmed at t={st.confirmed_t:.1f} s, "
                    f"{dt:.1f} s after the start: at ({st.target_x:.1f}, "
                    f"{st.target_y:.1f}){at}; "
                    f"{st.target_hits} target detections of {st.detections}"], 0
        if st.t - self.t_start > self.timeout_s:
            self.result["message"] = "timeout"
            return [*lines, f"[red]timeout: no confirmed target {self.timeout_s:.0f} s "
                    "(simulated) after the start of the search"], 1
        lost = set(st.lost)
        for name in sorted(lost - self.lost_shown):
            lines.append(f"[red]{name} lost: the station has not heard it for "
                         f"{next((v.silent_s for v in st.vehicles if v.name == name), 0):.0f} "
                         f"s; {st.message}")
        for name in sorted(self.lost_shown - lost):
            lines.append(f"[green]{name} back: {st.message}")
        self.lost_shown = lost
        if now - self.t_line >= 2.0:
            self.t_line = now
            lines.append(_progress_line(st))
        return lines, None


def _progress_line(st: op.StationStatus) -> str:
    """One line of the search's progress: per fixed-wing its mode, position and the age of
    its latest State; a vehicle the station has lost reads LOST, its last position marked
    stale, with how long it has been silent."""
    parts = [f"{v.name} LOST (last at {v.x:.0f},{v.y:.0f}, stale {v.silent_s:.0f}s)" if v.lost
             else f"{v.name} {Mode(v.mode).name.lower()} ({v.x:.0f},{v.y:.0f}) {st.t - v.t:.0f}s"
             for v in st.vehicles if v.role == Role.FIXED_WING]
    return (f"t={st.t:7.1f} s  {st.phase:9s} plans {len(st.plan_acked)}/"
            f"{len(st.plan_vehicles)}  detections {st.detections} "
            f"(target {st.target_hits})  " + "  ".join(parts))


def _run_search(args: argparse.Namespace) -> int:
    spec = station_bus(args.bus, args.run)
    if spec is None:
        print(f"albatross search: no fleet in {args.run} (no {STATION_BUS_FILE}); start one "
              "with `albatross fleet up`, or reach the ground station with --bus",
              file=sys.stderr)
        return 1
    if not args.stale_after > 0:
        print(f"albatross search: --stale-after {args.stale_after} must be positive",
              file=sys.stderr)
        return 2
    hint = "" if args.bus else f" `albatross fleet status --run {args.run}`"
    follower = SearchFollower(
        op.SearchRequest(op.OPERATOR_VERSION, uuid.uuid4().hex[:12], args.strategy),
        _time_limit(args), args.stale_after, hint)
    view = None
    if args.view:
        from groundstation.live_view import LiveScene, LiveView, StatusFollower, static_layers

        view = LiveView(LiveScene(static_layers(_scenario(args))), port=args.view_port)
        follower.view = StatusFollower(view.scene)
        print(f"live view: {view.url}", file=sys.stderr, flush=True)
    bus = open_bus(spec, OPERATOR_NODE_ID)
    console = Console(stderr=args.json)
    try:
        rc = _follow_search(bus, follower, console, args.wall_timeout)
    except KeyboardInterrupt:
        rc = 130
    finally:
        bus.close()
        if view is not None:
            view.scene.update(ended=True)
            if args.view_hold > 0:
                time.sleep(args.view_hold)
            view.close()
    if args.json:
        print(json.dumps(follower.result))
    return rc


def _follow_search(bus: Bus, f: SearchFollower, console: Console, wall_timeout: float) -> int:
    """Ask and follow until the search ends, the station is gone or ``wall_timeout``."""
    wall = WallClock()

    def on_status(_key: str, data: bytes) -> None:
        m = op.decode(data, op.StationStatus)
        if m is not None:
            f.on_status(m, wall.now())

    def on_control(_key: str, data: bytes) -> None:
        m = op.decode(data, op.ControlStatus)
        if m is not None:
            for line in f.on_control(m):
                console.print(line)

    bus.subscribe(op.STATUS_KEY, on_status)
    bus.subscribe(op.CONTROL_KEY, on_control)
    while wall.now() < wall_timeout:
        bus.poll()
        now = wall.now()
        gone = f.check_link(now)
        if gone is not None:
            f.result["message"], line = gone
            console.print(line)
            return 1
        if f.should_ask(now):
            bus.publish(op.SEARCH_KEY, op.encode(f.request))
        lines, rc = f.follow(now)
        for line in lines:
            console.print(line)
        if rc is not None:
            return rc
        time.sleep(0.05)
    console.print(f"[red]timeout: {wall_timeout:.0f} s wall without a confirmed target")
    f.result["message"] = "wall timeout"
    return 1
