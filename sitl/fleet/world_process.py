"""The world process of a multi-process SITL fleet (``albatross world``).

It owns the truth and the clock. Each world tick (:data:`sitl.fleet.manifest.TICK_S`):

1. wait until every shim has reported the end of the current grant
   (:class:`sitl.fleet.lockstep.LockstepMaster`; real-time mode also waits for the wall
   clock × speedup);
2. take the truth positions from those reports, move the vessels
   (:func:`sitl.world.vessels.step_vessel` kinematics), run a radar revolution when one is due
   (every ``radar.scan_period_s`` while the world runs, as the base radar keeps turning;
   published to the ground station on a local key), send the
   RF ranges at 1 Hz to each companion's UDP ranging port (the ``$RNG`` line format of
   :mod:`companion.ranging`), publish the simulated time;
3. grant the next tick to every shim.

All the while it routes the radio: every frame a companion or the ground station puts on
``albatross/radio/tx/<id>`` goes through :class:`sitl.radio.bridge.RadioBridge` with the
current truth positions and is handed to the receivers that drew a delivery.

Every second of wall time it writes ``RUN/world.json`` (simulated time, real-time factor,
radio counters, shims waited for) for ``albatross fleet status``.
"""

from __future__ import annotations

import json
import logging
import math
import select
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from albatross.clock import WallClock
from albatross.nodes import BASE_ID, node_ids
from albatross.scenario import Scenario, place_vessels
from companion.ranging import format_line
from groundstation import local_wire as op
from sitl.fleet.lockstep import Grant, LockstepMaster, Report, decode, encode
from sitl.radio.bridge import RadioBridge
from sitl.radio.sim_ranging import SimRanging
from sitl.vision.scene_camera import SCENE_KEY, SceneMsg, encode_scene

__all__ = ["WorldOptions", "VesselField", "run_world"]

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class WorldOptions:
    scenario: Scenario
    run: Path
    mode: str = "lockstep"  #: lockstep | realtime
    speedup: float = 1.0
    tick_s: float = 0.2
    lockstep_port: int = 0
    bus: str = "zenoh"
    seed: int = 0
    ranging_ports: dict[str, int] | None = None  #: vehicle name -> UDP port
    duration_s: float = math.inf
    stall_s: float = 15.0
    publish_vessels: bool = False
    #: vehicle name -> start position, until its shim's first report
    initial: dict[str, tuple[float, float, float]] | None = None


class VesselField:
    """The vessels moving on the sea (the same kinematics as :mod:`sitl.world.radar`)."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator,
                 turn_sigma_rad_s: float = 0.02) -> None:
        self.placements = place_vessels(scenario, rng)
        self.rng = rng
        self.turn_sigma = turn_sigma_rad_s
        self.xy = np.array([[v.x, v.y] for v in self.placements], float).reshape(-1, 2)
        self.hd = np.array([v.heading for v in self.placements], float)
        self.sp = np.array([v.speed for v in self.placements], float)
        self.letters = [v.letter for v in self.placements]
        self.target = [v.target for v in self.placements]

    @property
    def velocity(self) -> np.ndarray:
        return self.sp[:, None] * np.stack([np.sin(self.hd), np.cos(self.hd)], axis=1)

    def step(self, dt: float) -> None:
        n = len(self.hd)
        self.hd = (self.hd + self.rng.normal(0.0, self.turn_sigma * math.sqrt(dt), n)) % (
            2 * math.pi)
        self.xy = self.xy + self.velocity * dt


def _ranging_datagrams(ranging: SimRanging, t: float, ids: dict[int, str]
                       ) -> dict[int, bytes]:
    """One tick of truth ranges as ``$RNG`` lines, per receiving agent."""
    out: dict[int, list[bytes]] = {}
    ms = int(round(t * 1000))
    for m in ranging.measure(t):
        for me, peer in ((m.a, m.b), (m.b, m.a)):
            if me in ids:
                out.setdefault(me, []).append(format_line(ms, peer, m.range_m, m.std_m))
    return {k: b"".join(v) for k, v in out.items()}


def run_world(opts: WorldOptions, should_stop: Callable[[], bool]) -> dict:
    """Run the world until ``should_stop()`` or ``duration_s``; the final counters."""
    from companion.bus import open_bus
    from sitl.world.radar import ShipRadar, _hull_lengths

    s = opts.scenario
    ids = node_ids(s)
    names = {ids[n]: n for n in ids if n != "base"}
    expected = set(names.values())
    fixed_wings = set(s.fleet.fixed_wings)
    base_xyz = np.asarray(s.fleet.base_station, float)
    positions: dict[int, np.ndarray] = {BASE_ID: base_xyz}
    for n, xyz in (opts.initial or {}).items():
        if n in ids:
            positions[ids[n]] = np.asarray(xyz, float)
    master = LockstepMaster(expected, opts.tick_s, opts.stall_s)
    bridge = RadioBridge(opts.seed, _channel_params(s))
    rng_rng = np.random.default_rng([opts.seed, 7])
    ranging = SimRanging(lambda: {i: p for i, p in positions.items() if i != BASE_ID},
                         rng_rng)
    vessels = VesselField(s, np.random.default_rng(opts.seed))
    radar = ShipRadar(s.radar, s.coast_polygon)
    lengths_by_type = _hull_lengths()
    lengths = np.array([lengths_by_type.get(v, s.radar.reference_length_m)
                        for v in vessels.letters])
    radar_rng = np.random.default_rng([opts.seed, 13])
    ranging_addr = {ids[n]: ("127.0.0.1", p) for n, p in (opts.ranging_ports or {}).items()}

    bus = open_bus(opts.bus, 0xFFFF)
    t_now = [0.0]

    def on_tx(key: str, data: bytes) -> None:
        for rk, frame in bridge.route(key, data, positions, t_now[0]):
            bus.publish(rk, frame)

    bus.subscribe("albatross/radio/tx/*", on_tx)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", opts.lockstep_port))
    sock.setblocking(False)
    rsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wall = WallClock()
    t_wall0: float | None = None
    next_range = 0.0
    next_scan = 0.0
    scans = 0
    next_status = 0.0
    status_path = opts.run / "world.json"
    stats: dict = {}
    log.info("world: %d vehicles, %s, tick %.2f s, lockstep UDP %d", len(expected), opts.mode,
             opts.tick_s, sock.getsockname()[1])
    print(f"world: {len(expected)} vehicles, {opts.mode}, lockstep UDP "
          f"{sock.getsockname()[1]}", flush=True)

    def write_status(final: bool = False) -> None:
        nonlocal stats
        elapsed = wall.now() - (t_wall0 if t_wall0 is not None else wall.now())
        stats = {
            "t": t_now[0], "wall_s": elapsed,
            "realtime_factor": t_now[0] / elapsed if elapsed > 0 else 0.0,
            "mode": opts.mode, "tick_s": opts.tick_s,
            "waiting_for": master.waiting_for(wall.now()), "stalled": sorted(master.stalled),
            "reported": sorted(master.reports), "radar_scans": scans,
            "radio": msgspec.structs.asdict(bridge.stats),
            "radio_per_sender": {names.get(k, "base"): v
                                 for k, v in sorted(bridge.per_sender.items())},
            "target_truth": [[float(x), float(y)] for (x, y), tg
                             in zip(vessels.xy, vessels.target, strict=True) if tg],
            "final": final,
        }
        tmp = status_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(stats, indent=1))
        tmp.replace(status_path)

    try:
        while not should_stop():
            # Reports from the shims.
            while True:
                try:
                    data, addr = sock.recvfrom(4096)
                except BlockingIOError:
                    break
                msg = decode(data)
                if not isinstance(msg, Report):
                    continue
                master.on_report(msg, addr, wall.now())
                if msg.name in ids:
                    positions[ids[msg.name]] = np.array([msg.x, msg.y, msg.z])
                if msg.t < master.until - 1e-6:  # it lost its grant: send it again
                    sock.sendto(encode(Grant(1, master.until)), addr)
            bus.poll()
            now = wall.now()
            if now >= next_status:
                write_status()
                next_status = now + 1.0
            if not master.reports or not master.all_reported(now):
                select.select([sock], [], [], 0.002)
                continue
            t = master.until  # every shim has reached t
            if t >= opts.duration_s:
                break
            t_now[0] = t
            if t_wall0 is None:
                t_wall0 = wall.now()
            if t > 0:
                vessels.step(opts.tick_s)
            if t + 1e-9 >= next_range:
                for nid, data in _ranging_datagrams(ranging, t, names).items():
                    addr = ranging_addr.get(nid)
                    if addr is not None:
                        rsock.sendto(data, addr)
                next_range += 1.0
            if t + 1e-9 >= next_scan:
                sc = radar.scan(t, vessels.xy, vessels.velocity, lengths, vessels.hd,
                                radar_rng)
                bus.publish(op.RADAR_KEY, op.encode(op.RadarScanMsg(
                    1, sc.t0, sc.t.tolist(), sc.xy[:, 0].tolist(), sc.xy[:, 1].tolist(),
                    sc.sigma_m.tolist())))
                scans += 1
                next_scan += s.radar.scan_period_s
            bus.publish(op.CLOCK_KEY, op.encode(op.SimClockMsg(1, t)))
            if opts.publish_vessels:
                poses = {n: (r.x, r.y, r.z, r.roll, r.pitch, r.yaw)
                         for n, r in master.reports.items() if n in fixed_wings}
                bus.publish(SCENE_KEY, encode_scene(SceneMsg(
                    1, t, opts.seed, vessels.letters, vessels.xy[:, 0].tolist(),
                    vessels.xy[:, 1].tolist(), vessels.hd.tolist(), vessels.sp.tolist(),
                    poses)))
            if opts.mode == "realtime":
                # The steps of [t, t + tick) may start once the wall clock reaches t.
                target = t_wall0 + t / opts.speedup
                while wall.now() < target and not should_stop():
                    bus.poll()
                    select.select([], [], [], min(0.005, max(target - wall.now(), 0)))
            g = encode(Grant(1, master.next_grant()))
            for addr in master.addresses.values():
                sock.sendto(g, addr)
    finally:
        write_status(final=True)
        sock.close()
        rsock.close()
        bus.close()
    return stats


def _channel_params(s: Scenario):
    from sitl.radio.channel import ChannelParams

    return ChannelParams(d_max_m=s.radio.range_m)
