"""`albatross groundstation`: the ground station, node 0 of the mesh."""

from __future__ import annotations

import argparse
import logging
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from albatross.clock import WallClock
from albatross.config import seed_arg
from albatross.nodes import node_ids
from albatross.scenario import default_scenario, load_scenario
from companion import registry
from companion.bus import Bus, open_bus
from companion.mesh import MeshNode, MeshRouter, random_first_seq
from groundstation import local_wire as op
from groundstation.cli.planning_args import add_planning_args

if TYPE_CHECKING:
    from groundstation.station import GroundStation

# groundstation.station (its planners load scipy.optimize) is imported by the command
# itself: `albatross --help` must not load it.

__all__ = ["register", "StationProcess"]

log = logging.getLogger(__name__)

#: The bus wrapper of a SITL fleet's radio (:mod:`companion.registry`), for --sim.
SIM_RADIO = "sim-radio"


def register(sub: argparse._SubParsersAction) -> None:
    _register_station(sub)


def _register_station(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "groundstation",
        help="the ground-station process: node 0 of the mesh (started by `fleet up`)",
        description="Join the mesh as node 0: track every vehicle's State (heartbeat), "
        "keep the base radar's scans, run the relay repositioning, take detections and "
        "confirm the target. A search's start tells each fixed-wing given a plan to take "
        "control (ENGAGE); a vehicle whose companion lets go reports RELEASED, which is "
        "logged and never answered by an engage of the station's own: the operator asks "
        "(`albatross vehicle NAME engage`). Serves operators (`albatross search`, "
        "`albatross vehicle`) on the local Zenoh keys albatross/operator/... (never over "
        "the radio), and writes RUN/groundstation.json for `albatross fleet status`.")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the built-in one)")
    p.add_argument("--bus", default="zenoh", help="Zenoh bus: `zenoh`, `zenoh:CFG.json5` or "
                   "inline `zenoh:{...}`")
    p.add_argument("--sim", action="store_true",
                   help="SITL fleet: the mesh goes through the world's simulated radio and "
                   "time is the world's simulated time (albatross/sim/clock)")
    p.add_argument("--run", type=Path, help="run folder for groundstation.json")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the planner's restarts")
    p.add_argument("--retask", action=argparse.BooleanOptionalAction, default=True,
                   help="informed: take out of the routes the visits of candidates the "
                   "cameras have identified as other vessels (default; --no-retask flies "
                   "the routes as planned at the map time, as the paper does; docs/missions.md)")
    add_planning_args(p)
    p.add_argument("--engage", action=argparse.BooleanOptionalAction, default=True,
                   help="tell the fixed-wings given a search's plan to take control (default; "
                   "--no-engage leaves that to `albatross vehicle NAME engage` or to "
                   "`albatross companion --engage`)")
    p.add_argument("--record", type=Path, metavar="RRD",
                   help="write the mission as the station sees it to a Rerun recording "
                   "(`fleet up` passes RUN/mission.rrd; groundstation/station_recording.py)")
    p.add_argument("--view", action="store_true",
                   help="serve the live map on localhost (prints its URL)")
    p.add_argument("--view-port", type=int, default=0, help="the live map's port (0: a free one)")
    p.set_defaults(func=_run_station)


def _run_station(args: argparse.Namespace) -> int:
    from groundstation.station import GroundStation

    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    inner = open_bus(args.bus, 0)
    # In SITL the mesh goes through the world's simulated radio, registered from outside
    # this package as a bus wrapper; the local links stay on the plain session.
    bus = registry.wrap_bus(SIM_RADIO, inner, 0, "--sim") if args.sim else inner
    # The scenario's ids: a message from, or a RangeSet naming, any other is dropped.
    node = MeshNode(bus, MeshRouter(0, relay=False), random_first_seq(),
                    roster=frozenset(node_ids(scenario).values()))
    gs = GroundStation(scenario, node, seed=args.seed, retask=args.retask, shared_clock=args.sim,
                       engage=args.engage, objective=args.objective, anytime=args.anytime)
    proc = StationProcess(gs, node, inner, sim=args.sim,
                          status_path=args.run / "groundstation.json" if args.run else None)
    proc.recorder = _recorder(args, scenario)
    signal.signal(signal.SIGTERM, proc.stop)
    print(f"groundstation: node 0, {len(gs.ids) - 1} vehicles in the scenario"
          + (", SITL radio and clock" if args.sim else ""), flush=True)
    try:
        proc.run()
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
        if proc.recorder is not None:
            proc.recorder.close(gs, proc.now())
    print(f"groundstation: stopped at t={proc.now():.1f} s, phase {gs.phase}", flush=True)
    return 0


def _recorder(args: argparse.Namespace, scenario):  # type: ignore[no-untyped-def]
    """The station's recorder for ``--record`` and ``--view`` (None for neither)."""
    if args.record is None and not args.view:
        return None
    from groundstation.live_view import LiveScene, LiveView
    from groundstation.station_recording import StationRecorder

    scene = LiveScene() if args.view else None
    if scene is not None:
        print(f"groundstation: live view {LiveView(scene, port=args.view_port).url}", flush=True)
    return StationRecorder(scenario, args.record, scene)


class StationProcess:
    """The ground-station process around a :class:`~groundstation.station.GroundStation`:
    its clock, its local links and its loop.

    The station itself does no I/O; this takes what reaches the base on the local keys of
    :mod:`groundstation.local_wire` (never over the radio): the SITL world's clock, the base
    radar's revolutions, the operators' search requests and vehicle commands, and publishes
    the station's status and its control status (releases, commands answered) to the
    operators (and the status to ``status_path`` for ``albatross fleet status``); each
    release heard is printed.

    Parameters
    ----------
    gs : GroundStation
        The station, already on the mesh through ``node``.
    node : MeshNode
        Polled every loop.
    local : Bus
        The process's own bus session, for the local keys.
    sim : bool
        Time is the SITL world's simulated time (``albatross/sim/clock``), not the wall's.
    status_path : Path or None
        Where to write each status as JSON.
    """

    #: Wall seconds between two statuses to the operators.
    STATUS_PERIOD_S = 0.5
    #: Wall seconds the loop sleeps between two rounds.
    LOOP_SLEEP_S = 0.01

    def __init__(self, gs: GroundStation, node: MeshNode, local: Bus, *, sim: bool,
                 status_path: Path | None = None) -> None:
        self.gs = gs
        self.node = node
        self.local = local
        self.sim = sim
        self.status_path = status_path
        self.wall = WallClock()
        self.t_sim = 0.0
        self.requests: list[op.SearchRequest] = []
        self.commands: list[op.VehicleCommand] = []
        self._releases_said = 0
        self.stopped = False
        self._next_status = 0.0
        self._said = ""
        #: a :class:`groundstation.station_recording.StationRecorder`, sampled after each tick
        self.recorder: Any = None
        local.subscribe(op.CLOCK_KEY, self._on_clock)
        local.subscribe(op.RADAR_KEY, self._on_radar)
        local.subscribe(op.SEARCH_KEY, self._on_search)
        local.subscribe(op.COMMAND_KEY, self._on_command)

    def now(self) -> float:
        return self.t_sim if self.sim else self.wall.now()

    def stop(self, *_: object) -> None:
        """Ends :meth:`run` after the current round (a signal handler)."""
        self.stopped = True

    def _on_clock(self, _key: str, data: bytes) -> None:
        m = op.decode(data, op.SimClockMsg)
        if m is not None and m.t >= self.t_sim:
            self.t_sim = m.t

    def _on_radar(self, _key: str, data: bytes) -> None:
        m = op.decode(data, op.RadarScanMsg)
        if m is not None:
            self.gs.on_radar(m)

    def _on_search(self, _key: str, data: bytes) -> None:
        m = op.decode(data, op.SearchRequest)
        if m is not None:
            self.requests.append(m)

    def _on_command(self, _key: str, data: bytes) -> None:
        m = op.decode(data, op.VehicleCommand)
        if m is not None:
            self.commands.append(m)

    def run(self) -> None:
        while not self.stopped:
            self.round()
            time.sleep(self.LOOP_SLEEP_S)

    def round(self) -> None:
        """One pass: deliver what came, start what operators asked for, tick the station,
        say what changed, and publish its status when one is due."""
        gs = self.gs
        gs.set_time(self.now())
        self.node.poll()
        t = self.now()
        while self.requests:
            req = self.requests.pop(0)
            if req.request_id != gs.request_id:
                print(f"groundstation: search request {req.request_id} "
                      f"({req.strategy}) at t={t:.1f} s", flush=True)
            gs.start_search(req, t)
        while self.commands:
            cmd = self.commands.pop(0)
            new = gs.control.answered(cmd.request_id) is None
            answer = gs.vehicle_command(cmd, t)
            if new:
                print(f"groundstation: t={t:.1f} s operator: {cmd.command} {cmd.vehicle}: "
                      f"{answer.message}", flush=True)
        gs.tick(t)
        if self.recorder is not None:
            self.recorder.sample(gs, t)
        fresh = min(gs.control.released - self._releases_said, len(gs.control.releases))
        for r in list(gs.control.releases)[len(gs.control.releases) - fresh:]:
            print(f"groundstation: t={r.t:.1f} s {r.vehicle} released control: {r.reason} "
                  f"(autopilot mode {r.custom_mode}); engage it again with `albatross "
                  f"vehicle {r.vehicle} engage`", flush=True)
        self._releases_said = gs.control.released
        if gs.message != self._said:
            self._said = gs.message
            print(f"groundstation: t={t:.1f} s {gs.phase}: {gs.message}", flush=True)
        if self.wall.now() >= self._next_status:
            self._next_status = self.wall.now() + self.STATUS_PERIOD_S
            self._publish_status(t)

    def _publish_status(self, t: float) -> None:
        st = self.gs.status(t)
        self.local.publish(op.STATUS_KEY, op.encode(st))
        self.local.publish(op.CONTROL_KEY, op.encode(self.gs.control.status(t)))
        if self.status_path is not None:
            tmp = self.status_path.with_suffix(".tmp")
            tmp.write_bytes(msgspec.json.encode(st))
            tmp.replace(self.status_path)
