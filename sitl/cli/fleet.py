"""`albatross fleet up|status|down`: the multi-process SITL fleet."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import socket
import sys
import time
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from albatross.config import dump_toml, seed_arg
from albatross.scenario import Scenario, default_scenario, load_scenario
from companion.signing import vehicle_keys
from companion.wire import Mode
from groundstation.cli.planning_args import add_planning_args
from groundstation.cli.search import STATION_BUS_FILE
from sitl.fleet import processes as P
from sitl.fleet.manifest import (
    FLEET_FILE,
    FleetFile,
    ProcSpec,
    VehicleSpec,
    check_fleet,
    layout,
    read_json,
    vehicles,
    zenoh_config,
)
from sitl.fleet.secure_bus import secure_fleet
from sitl.fleet.supervisor import RestartPolicy, Supervisor

__all__ = ["register"]

log = logging.getLogger(__name__)

DEFAULT_RUN = Path("runs/fleet")
#: RUN/logs/SUPERVISOR_LOG: each exit, restart and give-up of a fleet process, one a line.
SUPERVISOR_LOG = "supervisor.log"


def register(sub: argparse._SubParsersAction) -> None:
    _register_fleet(sub)


# -- albatross fleet --------------------------------------------------------------------------
def _register_fleet(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fleet",
        help="bring a multi-process SITL fleet up, show its status, bring it down",
        description="A SITL fleet as separate processes: one world (master clock, vessels, "
        "radar, RF ranging, the radio channel between every agent), one ground station "
        "(node 0) and, per vehicle of the scenario, a SITL shim and a companion joined by "
        "MAVLink over UDP. Companions reach each other only through the world's simulated "
        "radio. See docs/fleet.md.",
    )
    fsub = p.add_subparsers(dest="action", metavar="ACTION")
    fsub.required = True
    up = fsub.add_parser(
        "up", help="start the fleet and show its status until Ctrl-C or `fleet down`",
        description="Start the world, the ground station and a shim + companion per vehicle; "
        "per-process logs in RUN/logs/, tlogs in RUN/tlogs/, truth in RUN/truth/, pids and "
        f"ports in RUN/fleet.json, the ground station's bus config in RUN/{STATION_BUS_FILE} "
        "(for `albatross search`). Stays in the foreground with a compact status; Ctrl-C "
        "(or `albatross fleet down` from another terminal) stops every process.")
    up.add_argument("--scenario", type=Path, help="scenario TOML (default: the built-in one)")
    mode = up.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep",
                      help="the world advances as soon as every vehicle has answered (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="the world paces its ticks to the wall clock (x --speedup)")
    up.set_defaults(mode="lockstep")
    up.add_argument("--speedup", type=float, default=1.0,
                    help="real-time mode: simulated seconds per wall second (default 1)")
    up.add_argument("--run", type=Path, default=DEFAULT_RUN,
                    help=f"run folder (default: {DEFAULT_RUN})")
    up.add_argument("--seed", type=seed_arg, help="seed (default: the scenario's)")
    up.add_argument("--retask", action=argparse.BooleanOptionalAction, default=True,
                    help="the ground station re-tasks informed routes: a candidate the cameras "
                    "have identified as another vessel is not visited (default; --no-retask "
                    "flies the routes as planned; docs/missions.md)")
    add_planning_args(up)
    up.add_argument("--camera", action="store_true",
                    help="fixed-wings run the vessel detector on SITL camera frames")
    up.add_argument("--signing", action=argparse.BooleanOptionalAction, default=True,
                    help="MAVLink 2 signing between each shim and its companion, a fresh key "
                    "per vehicle in RUN/keys/mavlink/ (default; --no-signing: unsigned links)")
    up.add_argument("--nice", type=int, default=0, help="nice increment of every process")
    up.add_argument("--quiet", action="store_true", help="no live status table")
    up.add_argument("--insecure-bus", action="store_true",
                    help="plain TCP Zenoh without certificates or access control (debugging "
                    "with stock Zenoh tools); by default every link is mutual TLS from a fleet "
                    "CA made in RUN/keys/zenoh, with access control (docs/fleet.md)")
    up.add_argument("--restart-delay", type=float, default=RestartPolicy.first_delay_s,
                    help="wall seconds before a crashed companion is started again, doubling "
                    f"for each further restart; at most {RestartPolicy.max_restarts} within "
                    f"{RestartPolicy.window_s:.0f} s, never after exit 2 (default "
                    f"{RestartPolicy.first_delay_s:g}; longer: an outage the station notices)")
    up.add_argument("--record", action=argparse.BooleanOptionalAction, default=True,
                    help="the ground station writes the mission as it sees it to "
                    "RUN/mission.rrd (default; Rerun: `rerun RUN/mission.rrd`, docs/missions.md)")
    up.add_argument("--view", action="store_true",
                    help="the ground station serves the live map on localhost (URL printed)")
    up.add_argument("--view-port", type=int, default=0,
                    help="the live map's port (0: a free one)")
    up.set_defaults(func=_fleet_up)
    st = fsub.add_parser("status", help="each process alive/dead, each vehicle as the ground "
                         "station sees it", description="Print each process of the fleet "
                         "(alive/dead) and each vehicle's last heartbeat age, mode and "
                         "position as the ground station sees them.")
    st.add_argument("--run", type=Path, default=DEFAULT_RUN)
    st.add_argument("--json", action="store_true", help="one JSON object instead of tables")
    st.set_defaults(func=_fleet_status)
    dn = fsub.add_parser("down", help="stop every process of the fleet",
                         description="SIGTERM every process group of the fleet (and the "
                         "`fleet up` launcher), wait, SIGKILL what is left after --timeout.")
    dn.add_argument("--run", type=Path, default=DEFAULT_RUN)
    dn.add_argument("--timeout", type=float, default=10.0, help="seconds before SIGKILL")
    dn.set_defaults(func=_fleet_down)


def _fleet_up(args: argparse.Namespace) -> int:
    if not (args.speedup > 0 and math.isfinite(args.speedup)):
        raise ValueError(f"--speedup must be positive, got {args.speedup}")
    if not (0 <= args.restart_delay <= 600):
        raise ValueError(f"--restart-delay must be 0 to 600 s, got {args.restart_delay}")
    run: Path = args.run
    ff_path = run / FLEET_FILE
    _refuse_a_running_fleet(run)
    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    check_fleet(scenario, str(args.scenario or "the built-in scenario"), args.seed)
    scen_path = _prepare_run(run, scenario)
    vs = vehicles(scenario)
    ports = _ports(vs)
    keys = ({v.name: vehicle_keys(run.resolve() / "keys" / "mavlink", v.name) for v in vs}
            if args.signing else None)
    specs = layout(scenario, scen_path.resolve(), run.resolve(), args.mode, args.speedup, ports,
                   seed=args.seed, camera=args.camera, retask=args.retask, mavlink_keys=keys,
                   objective=args.objective, anytime=args.anytime)
    view_url = _station_view(specs, run, args)
    operator_bus = (zenoh_config([ports["station_zenoh"]]) if args.insecure_bus
                    else secure_fleet(run, specs, vs, ports))
    # The world learns the ranging ports from fleet.json's vehicles.
    vdicts = [dict(v.__dict__, role=v.role.label, mavlink_port=ports[f"{v.name}.mavlink"],
                   ranging_port=ports[f"{v.name}.ranging"]) for v in vs]
    ff = FleetFile(str(run.resolve()), args.mode, args.speedup, str(scen_path.resolve()),
                   time.time(), os.getpid(), ports, vdicts, specs,
                   P.start_ticks(os.getpid()))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    children = []
    stop = [False]

    def _stop(*_: object) -> None:
        stop[0] = True

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):  # SIGHUP: terminal closed
        signal.signal(sig, _stop)
    t0 = time.monotonic()
    try:
        # How an operator reaches this fleet's station (`albatross search`): the kind of
        # bus config a real station's operator is given, not this launcher's bookkeeping.
        (run / STATION_BUS_FILE).write_text(operator_bus)
        for spec in specs:
            if stop[0]:
                break
            proc = P.spawn(spec.argv, Path(spec.log), env=env, nice=args.nice)
            children.append(proc)
            spec.pid = proc.pid
            spec.start_ticks = P.start_ticks(proc.pid)
            ff.write(ff_path)
            if spec.kind == "world":
                if not P.wait_port(ports["world_zenoh"], 60.0, lambda p=proc: p.poll() is None):
                    # ValueError: the CLI prints one line, the finally stops what started.
                    raise ValueError(f"the world process did not start; see {spec.log}")
        print(f"fleet up: {len(specs)} processes ({len(vs)} vehicles), {args.mode}, "
              f"run folder {run} (started in {time.monotonic() - t0:.1f} s)", flush=True)
        if view_url:
            print(f"live view: {view_url}", flush=True)
        policy = RestartPolicy(first_delay_s=args.restart_delay,
                               max_delay_s=max(RestartPolicy.max_delay_s, args.restart_delay))
        sup = Supervisor(zip(specs, children, strict=False),
                         lambda s: _respawn(s, env, args.nice), time.monotonic, policy,
                         on_event=lambda line: _supervisor_event(run, line))
        children = sup.children  # the restarted ones too, for the reaping below
        _watch(run, ff, stop, quiet=args.quiet, sup=sup, ff_path=ff_path)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):  # let the cleanup finish
            signal.signal(sig, signal.SIG_IGN)
        killed = P.stop_groups([(s.pid, s.start_ticks) for s in specs if s.pid],
                               timeout_s=10.0, reap=children)
        _remove_fleet_files(run)
        try:
            print(f"fleet down: {sum(1 for s in specs if s.pid)} processes stopped"
                  + (f", {len(killed)} killed" if killed else ""), flush=True)
        except OSError:
            pass  # the terminal is gone
    return 0


def _station_view(specs: list, run: Path, args: argparse.Namespace) -> str | None:
    """Give the ground station's process ``--record RUN/mission.rrd`` and ``--view`` as
    asked (it sees the most of the fleet's processes: groundstation/station_recording.py);
    returns the live view's URL, or None."""
    station = next(s for s in specs if s.kind == "groundstation")
    if args.record:
        station.argv += ["--record", str(run.resolve() / "mission.rrd")]
    if not args.view:
        return None
    port = args.view_port or P.free_ports(1, kind=socket.SOCK_STREAM)[0]
    station.argv += ["--view", "--view-port", str(port)]
    return f"http://127.0.0.1:{port}/"


def _refuse_a_running_fleet(run: Path) -> None:
    """ValueError if a fleet of ``run`` is still up; a stale fleet file is removed."""
    ff_path = run / FLEET_FILE
    if not ff_path.exists():
        return
    old = FleetFile.read(ff_path)
    if any(P.alive(p.pid, p.start_ticks) for p in old.procs) or P.alive(
            old.launcher_pid, old.launcher_start_ticks):
        raise ValueError(f"a fleet is already up in {run} (launcher pid "
                         f"{old.launcher_pid}); run `albatross fleet down --run {run}`")
    ff_path.unlink()


def _prepare_run(run: Path, scenario: Scenario) -> Path:
    """The run folder's sub-folders, no stale status file, and the scenario every process
    loads (its path)."""
    run.mkdir(parents=True, exist_ok=True)
    for sub in ("logs", "tlogs", "truth", "companion"):
        (run / sub).mkdir(exist_ok=True)
    for stale in ("world.json", "groundstation.json", STATION_BUS_FILE):
        (run / stale).unlink(missing_ok=True)
    scen_path = run / "scenario.toml"
    scen_path.write_text(dump_toml(scenario))
    return scen_path


def _ports(vs: list[VehicleSpec]) -> dict[str, int]:
    """Free local ports: the world's lockstep (UDP) and Zenoh (TCP), the station's operator
    link (TCP), and per vehicle its MAVLink and ranging ports (UDP)."""
    udp = P.free_ports(1 + 2 * len(vs))
    tcp = P.free_ports(2, kind=socket.SOCK_STREAM)
    ports = {"world_udp": udp[0], "world_zenoh": tcp[0], "station_zenoh": tcp[1]}
    for k, v in enumerate(vs):
        ports[f"{v.name}.mavlink"] = udp[1 + 2 * k]
        ports[f"{v.name}.ranging"] = udp[2 + 2 * k]
    return ports


def _remove_fleet_files(run: Path) -> None:
    """What says a fleet is up: gone with it, so that `status`, `down` and `search` say at
    once that there is none."""
    for name in (FLEET_FILE, STATION_BUS_FILE):
        (run / name).unlink(missing_ok=True)


def _respawn(spec: ProcSpec, env: dict[str, str], nice: int):
    """``spec`` started again with its own command line, its log appended to (a line says
    where the restart begins)."""
    with open(spec.log, "a") as f:
        f.write(f"\n=== fleet up: restarted ({spec.reason}) ===\n")
    return P.spawn(spec.argv, Path(spec.log), env=env, nice=nice)


def _supervisor_event(run: Path, line: str) -> None:
    """One exit, restart or give-up: printed, and appended to RUN/logs/supervisor.log with
    the fleet's simulated time (the figures from a kill to the restart read from it)."""
    t = read_json(run / "world.json").get("t")
    text = f"fleet: t={t if t is not None else float('nan'):.1f} s sim: {line}"
    try:
        with open(run / "logs" / SUPERVISOR_LOG, "a") as f:
            f.write(f"{time.time():.3f} {text}\n")
        print(text, flush=True)
    except OSError:
        pass  # the terminal is gone; the log line is written first


def _watch(run: Path, ff: FleetFile, stop: list[bool], quiet: bool,
           sup: Supervisor | None = None, ff_path: Path | None = None) -> None:
    """Until stopped: the supervisor's rounds every 0.2 s (``fleet.json`` rewritten when a
    process changes), the live table every 0.5 s unless ``quiet``."""
    console = Console()
    live = None
    if not quiet and console.is_terminal:
        live = Live(_status_table(run, ff), console=console, refresh_per_second=2,
                    transient=True)
        live.start()
    try:
        last = time.monotonic()
        while not stop[0]:
            time.sleep(0.2)
            if sup is not None and not stop[0] and sup.poll() and ff_path is not None:
                ff.write(ff_path)
            if live is not None and time.monotonic() - last >= 0.5:
                last = time.monotonic()
                live.update(_status_table(run, ff))
    finally:
        if live is not None:
            live.stop()


def _fmt_mode(mode: int) -> str:
    try:
        return Mode(mode).name
    except ValueError:
        return str(mode)


def status_dict(run: Path) -> dict:
    """What ``fleet status`` shows, as one dict (also the test's view)."""
    ff = FleetFile.read(run / FLEET_FILE)
    world = read_json(run / "world.json")
    gs = read_json(run / "groundstation.json")
    t_gs = float(gs.get("t", 0.0))
    procs = {p.name: {"pid": p.pid, "alive": P.alive(p.pid, p.start_ticks), "state": p.state,
                      "restarts": p.restarts, "exit_code": p.exit_code, "reason": p.reason}
             for p in ff.procs}
    seen = {v["name"]: v for v in gs.get("vehicles", [])}
    vehicles = {}
    for v in ff.vehicles:
        s = seen.get(v["name"])
        vehicles[v["name"]] = None if s is None else {
            "age_s": round(t_gs - s["t"], 2), "mode": _fmt_mode(s["mode"]),
            "x": round(s["x"], 1), "y": round(s["y"], 1), "z": round(s["z"], 1),
            "heard": s["heard"], "lost": bool(s.get("lost", False)),
            "silent_s": round(float(s.get("silent_s", 0.0)), 1)}
    return {"run": str(run), "mode": ff.mode, "launcher_alive": P.alive(
        ff.launcher_pid, ff.launcher_start_ticks), "sim_time_s": world.get("t"),
        "realtime_factor": world.get("realtime_factor"),
        "waiting_for": world.get("waiting_for", []), "radio": world.get("radio", {}),
        "groundstation_t": t_gs, "phase": gs.get("phase"), "procs": procs,
        "vehicles": vehicles}


def _fmt_seen(v: dict) -> str:
    """The vehicle's mode, or LOST once the station has declared it so (its mode and
    position are then the last it said, not where it is)."""
    if v.get("lost"):
        return f"[red]LOST[/red] (silent {v['silent_s']:.0f} s; was {v['mode']})"
    return v["mode"]


def _proc_state(p: dict) -> str:
    """alive, restarting, down (the supervisor gave up or may not restart it), or dead (it
    died and the launcher has not seen it yet, or the launcher is gone)."""
    if p["alive"]:
        return "alive"
    if p["state"] == "restarting":
        return "[yellow]restarting"
    return "[red]down" if p["state"] == "down" else "[red]dead"


def _status_table(run: Path, ff=None):
    try:
        d = status_dict(run)
    except ValueError as exc:
        return Table(title=str(exc))
    dead = [f"{n} ({_proc_state(p)})" for n, p in d["procs"].items() if not p["alive"]]
    rtf = d["realtime_factor"]
    head = Table.grid(padding=(0, 2))
    head.add_row(f"t = {d['sim_time_s'] or 0:.1f} s sim", f"{rtf or 0:.2f}x real time",
                 f"{len(d['procs']) - len(dead)}/{len(d['procs'])} processes alive",
                 f"phase: {d['phase'] or '-'}")
    if dead:
        head.add_row("[red]not running: " + ", ".join(dead[:8]) + (" ..." if len(dead) > 8 else ""))
    tab = Table(show_edge=False, pad_edge=False)
    for c in ("vehicle", "procs", "age s", "mode", "x", "y", "z"):
        tab.add_column(c)
    for name, v in d["vehicles"].items():
        ok = all(d["procs"].get(f"{name}.{k}", {}).get("alive") for k in ("sitl", "companion"))
        pr = "up" if ok else "[red]down"
        if v is None:
            tab.add_row(name, pr, "-", "not heard", "", "", "")
        else:
            tab.add_row(name, pr, f"{v['age_s']:.1f}", _fmt_seen(v), f"{v['x']:.0f}",
                        f"{v['y']:.0f}", f"{v['z']:.0f}")
    return Group(head, tab)


def _fleet_status(args: argparse.Namespace) -> int:
    if not (args.run / FLEET_FILE).exists():
        print(f"no fleet in {args.run} (no {FLEET_FILE}); start one with `albatross fleet up`",
              file=sys.stderr)
        return 1
    d = status_dict(args.run)
    if args.json:
        print(json.dumps(d))
        return 0
    console = Console()
    if not d["launcher_alive"] and not any(p["alive"] for p in d["procs"].values()):
        console.print(f"[yellow]stale {FLEET_FILE}: no process of this fleet is alive; "
                      f"`albatross fleet down --run {args.run}` cleans it up")
    console.print(f"fleet in {d['run']}: {d['mode']}, simulated t = "
                  f"{d['sim_time_s'] or 0:.1f} s, {d['realtime_factor'] or 0:.2f}x real time, "
                  f"ground station t = {d['groundstation_t']:.1f} s, phase {d['phase']}")
    pt = Table(title="processes")
    pt.add_column("process")
    pt.add_column("pid")
    pt.add_column("state")
    pt.add_column("restarts")
    pt.add_column("why")
    for name, p in d["procs"].items():
        pt.add_row(name, str(p["pid"]), _proc_state(p), str(p["restarts"]), p["reason"])
    console.print(pt)
    vt = Table(title="vehicles as the ground station sees them")
    for c in ("vehicle", "heartbeat age [s]", "mode", "x", "y", "z", "states heard"):
        vt.add_column(c)
    for name, v in d["vehicles"].items():
        if v is None:
            vt.add_row(name, "never heard", "", "", "", "", "0")
        else:
            vt.add_row(name, f"{v['age_s']:.1f}", _fmt_seen(v), f"{v['x']:.1f}", f"{v['y']:.1f}",
                       f"{v['z']:.1f}", str(v["heard"]))
    console.print(vt)
    return 0


def _fleet_down(args: argparse.Namespace) -> int:
    path = args.run / FLEET_FILE
    if not path.exists():
        print(f"no fleet in {args.run} (no {FLEET_FILE}): nothing to stop", file=sys.stderr)
        return 1
    ff = FleetFile.read(path)
    targets = [(p.pid, p.start_ticks) for p in ff.procs if p.pid]
    live = [t for t in targets if P.alive(*t)]
    launcher = (ff.launcher_pid, ff.launcher_start_ticks)
    launcher_alive = P.alive(*launcher) and ff.launcher_pid != os.getpid()
    if not live and not launcher_alive:
        _remove_fleet_files(args.run)
        print(f"stale {FLEET_FILE} in {args.run}: none of its {len(targets)} processes is "
              "alive; removed it")
        return 0
    t0 = time.monotonic()
    if launcher_alive:
        try:
            os.kill(ff.launcher_pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    killed = P.stop_groups(live, timeout_s=args.timeout)
    deadline = time.monotonic() + args.timeout
    while launcher_alive and P.alive(*launcher) and time.monotonic() < deadline:
        time.sleep(0.05)
    if P.alive(*launcher) and ff.launcher_pid != os.getpid():
        os.kill(ff.launcher_pid, signal.SIGKILL)
    _remove_fleet_files(args.run)
    print(f"fleet down: {len(live)} processes stopped in {time.monotonic() - t0:.1f} s"
          + (f" ({len(killed)} needed SIGKILL)" if killed else ""))
    return 0
