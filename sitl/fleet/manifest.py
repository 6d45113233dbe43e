"""The multi-process SITL fleet: who runs, on which ports, with which command line.

``albatross fleet up`` (:mod:`sitl.cli.fleet`) starts, for a scenario:

* one **world** process (``albatross world``, :mod:`sitl.fleet.world_process`): the master clock,
  vessels, the base radar, RF ranging and the radio channel between every agent;
* one **ground station** (``albatross groundstation``, node 0);
* per vehicle of the fleet (anchors, relays, fixed-wings; ids of
  :mod:`albatross.nodes`) one **shim** (``albatross sitl --lockstep --world ...``) and
  one **companion** (``albatross companion --sim-radio --sim-time ...``).

This module is the pure part: the vehicles and their start poses (:func:`vehicles`),
the port map and the command lines (:func:`layout`), the run folder's ``fleet.json``
(:class:`FleetFile`). Starting and stopping processes is in :mod:`sitl.fleet.processes`.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

from albatross.config import MAX_SEED, ConfigError
from albatross.nodes import node_ids
from albatross.roles import Role
from albatross.scenario import Scenario

__all__ = ["FLEET_FILE", "VehicleSpec", "ProcSpec", "FleetFile", "vehicles", "layout",
           "zenoh_config", "check_fleet", "TICK_S", "HOVER_RATE_HZ", "MAX_FLEET_VEHICLES"]

FLEET_FILE = "fleet.json"
#: The world's lockstep tick: 5 steps of a 25 Hz fixed-wing, 1 of a 5 Hz hover vehicle.
TICK_S = 0.2
HOVER_RATE_HZ = 5.0
FIXED_WING_RATE_HZ = 25.0
#: A relay hovers off its set-point by its own estimate's error
#: (as sitl.world.mesh_world.MeshWorld).
RELAY_POSITION_ERROR_M = 2.0
#: The most vehicles `fleet up` starts: two processes each (shim, companion), plus the world
#: and the station, on one machine's cores; the default fleet is 23.
MAX_FLEET_VEHICLES = 64
#: A shim's seed is the fleet's seed x this + its node id (:func:`layout`).
SHIM_SEED_STRIDE = 1000


def check_fleet(scenario: Scenario, source: str, seed: int | None = None) -> None:
    """What a multi-process fleet needs of a scenario beyond what the scenario loader
    checks (ConfigError naming ``source`` and the key): a bounded number of processes, and
    a seed whose shims' seeds (``seed x 1000 + node id``) are seeds too."""
    f = scenario.fleet
    n = len(f.anchors) + len(f.relays) + len(f.fixed_wings)
    if n > MAX_FLEET_VEHICLES:
        raise ConfigError(f"{source}: fleet: {n} vehicles would start {2 * n + 2} processes; "
                          f"`fleet up` starts at most {MAX_FLEET_VEHICLES} vehicles")
    s = scenario.seed if seed is None else seed
    top = (MAX_SEED - SHIM_SEED_STRIDE) // SHIM_SEED_STRIDE
    if s > top:
        raise ConfigError(f"{source}: seed: must be at most {top} in a fleet (each shim's "
                          f"seed is it x {SHIM_SEED_STRIDE} + its node id), got {s}")


@dataclass(frozen=True)
class VehicleSpec:
    name: str
    node_id: int
    role: Role  #: written to fleet.json by its label (anchor | relay | fixedwing)
    x: float
    y: float
    z: float
    heading_deg: float = 0.0


@dataclass
class ProcSpec:
    name: str  #: world, groundstation, <vehicle>.sitl, <vehicle>.companion
    kind: str  #: world | groundstation | sitl | companion
    argv: list[str]
    log: str
    pid: int | None = None
    start_ticks: int | None = None  #: /proc start time, tells a reused pid apart
    #: up | restarting | down (:mod:`sitl.fleet.supervisor`; "up" says nothing of a pid
    #: that died since: ``fleet status`` checks /proc)
    state: str = "up"
    restarts: int = 0  #: restarts by the supervisor so far
    exit_code: int | None = None  #: the last exit's Popen return code (< 0: a signal)
    reason: str = ""  #: why it is down or restarting, or how often it was restarted


@dataclass
class FleetFile:
    """``RUN/fleet.json``: what ``fleet status`` and ``fleet down`` need."""

    run_dir: str
    mode: str
    speedup: float
    scenario: str
    started_unix: float
    launcher_pid: int
    ports: dict[str, int]
    vehicles: list[dict]
    procs: list[ProcSpec] = field(default_factory=list)
    launcher_start_ticks: int | None = None

    def write(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(self), indent=2))
        tmp.replace(path)

    @classmethod
    def read(cls, path: Path) -> FleetFile:
        try:
            d = json.loads(path.read_text())
            procs = [ProcSpec(**p) for p in d.pop("procs", [])]
            return cls(**d, procs=procs)
        except (OSError, ValueError, TypeError) as exc:
            raise ValueError(f"{path}: not a readable fleet file ({exc})") from None


def vehicles(scenario: Scenario) -> list[VehicleSpec]:
    """Every vehicle of the scenario's fleet at its start pose.

    Anchors at their surveyed positions, relays at the first relay configuration
    (:func:`groundstation.planner.relay_setup`), fixed-wings over the runway heading north
    (as :func:`groundstation.planner.start_poses`), 40 m apart across the runway.
    """
    # Here, not at the top: the planner loads scipy.optimize, and `albatross --help` imports
    # this module (through `albatross fleet`).
    from groundstation.planner import relay_setup

    s = scenario
    ids = node_ids(s)
    out = [VehicleSpec(a.id, ids[a.id], Role.ANCHOR, a.x, a.y, a.z) for a in s.fleet.anchors]
    cfgs, _, _ = relay_setup(s)
    cfg0 = cfgs[0]
    for name, xyz in zip(cfg0.ids, cfg0.xyz(), strict=True):
        out.append(VehicleSpec(name, ids[name], Role.RELAY, float(xyz[0]), float(xyz[1]),
                               float(xyz[2])))
    n = len(s.fleet.fixed_wings)
    for k, name in enumerate(s.fleet.fixed_wings):
        dx = 40.0 * (k - (n - 1) / 2)
        out.append(VehicleSpec(name, ids[name], Role.FIXED_WING, s.runway.x + dx, s.runway.y,
                               s.fixed_wing.altitude_m, 0.0))
    return out


def zenoh_config(connect: list[int], listen: int | None = None) -> str:
    """Peer on 127.0.0.1, no scouting at all: links only to the listed ports (a star
    around the world process, so no two companions are linked)."""
    cfg = {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{listen}"] if listen else []},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in connect]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return json.dumps(cfg)


def layout(scenario: Scenario, scenario_path: Path, run: Path, mode: str, speedup: float,
           ports: dict[str, int], seed: int | None = None,
           python: str | None = None, camera: bool = False,
           retask: bool = False,
           mavlink_keys: dict[str, tuple[Path, Path]] | None = None,
           objective: str = "makespan", anytime: bool = False) -> list[ProcSpec]:
    """The processes of a fleet and their command lines (nothing is started).

    ``ports`` holds ``world_udp`` (lockstep), ``world_zenoh``, ``station_zenoh``
    (operator link) and, per vehicle, ``<name>.mavlink`` and ``<name>.ranging``.
    ``mavlink_keys``: per vehicle, the MAVLink signing key files of its shim and its
    companion (companion/signing.py ``vehicle_keys``); None: unsigned. ``retask``,
    ``objective`` and ``anytime``: how the ground station plans (``albatross groundstation``).
    """
    exe = [python or sys.executable, "-m", "albatross.cli"]
    seed = scenario.seed if seed is None else seed
    logs, tlogs, truth = run / "logs", run / "tlogs", run / "truth"
    world_bus = "zenoh:" + zenoh_config([], listen=ports["world_zenoh"])
    sim_bus = "zenoh:" + zenoh_config([ports["world_zenoh"]])
    procs = [ProcSpec("world", "world", exe + [
        "world", "--scenario", str(scenario_path), "--run", str(run),
        "--mode", mode, "--speedup", str(speedup), "--tick", str(TICK_S),
        "--lockstep-port", str(ports["world_udp"]), "--bus", world_bus,
        "--seed", str(seed)] + (["--camera"] if camera else []), str(logs / "world.log"))]
    procs.append(ProcSpec("groundstation", "groundstation", exe + [
        "groundstation", "--scenario", str(scenario_path), "--run", str(run), "--sim",
        "--bus", "zenoh:" + zenoh_config([ports["world_zenoh"]],
                                         listen=ports["station_zenoh"]),
        "--seed", str(seed), "--retask" if retask else "--no-retask",
        "--objective", objective, "--anytime" if anytime else "--no-anytime"],
        str(logs / "groundstation.log")))
    for v in vehicles(scenario):
        hover = v.role != Role.FIXED_WING
        rate = HOVER_RATE_HZ if hover else FIXED_WING_RATE_HZ
        mav = ports[f"{v.name}.mavlink"]
        shim = exe + [
            "sitl", "--vehicle", v.name, "--kind", "multirotor" if hover else "fixedwing",
            "--lockstep", "--airborne", "--rate", str(rate), "--system-id", str(v.node_id),
            "--seed", str(seed * 1000 + v.node_id),
            "--mavlink", f"udpin:127.0.0.1:{mav}",
            f"--start={v.x},{v.y},{v.heading_deg}", f"--altitude={v.z}",
            "--speed", str(scenario.fixed_wing.speed_mps),
            "--world", f"127.0.0.1:{ports['world_udp']}", "--lockstep-grace", "5",
            "--tlog", str(tlogs / f"{v.name}.sitl.tlog"),
            "--truth-log", str(truth / f"{v.name}.csv")]
        comp = exe + [
            "companion", "--vehicle", v.name, "--scenario", str(scenario_path),
            "--bus", sim_bus, "--sim-radio", "--sim-time",
            "--ranging", f"udp://127.0.0.1:{ports[f'{v.name}.ranging']}",
            "--mavlink", f"udpout:127.0.0.1:{mav}", "--system-id", str(v.node_id),
            "--tlog", str(tlogs / f"{v.name}.tlog")]
        if mavlink_keys is not None:
            shim += ["--signing-key", str(mavlink_keys[v.name][0])]
            comp += ["--signing-key", str(mavlink_keys[v.name][1])]
        if v.role == Role.RELAY:
            comp += [f"--position={v.x},{v.y},{v.z}"]
        if v.role == Role.FIXED_WING:
            comp += [f"--start={v.x},{v.y},{v.heading_deg}", "--await-plan",
                     "--log", str(run / "companion" / f"{v.name}.csv")]
            if camera:
                comp += ["--camera", "sim"]
        if v.role == Role.RELAY:
            shim += ["--position-error", str(RELAY_POSITION_ERROR_M),
                     "--max-speed", str(scenario.relays.speed_mps)]
        procs.append(ProcSpec(f"{v.name}.sitl", "sitl", shim, str(logs / f"{v.name}.sitl.log")))
        procs.append(ProcSpec(f"{v.name}.companion", "companion", comp,
                              str(logs / f"{v.name}.companion.log")))
    return procs


def read_json(path: Path) -> dict:
    """A run folder's JSON file (``fleet.json``, a process's status), ``{}`` while it is
    absent or half-written."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
