"""The world process of a multi-process SITL fleet (``albatross world``).

It owns the truth and the clock. Each world tick (:data:`sitl.fleet.manifest.TICK_S`):

1. wait until every shim has reported the end of the current grant
   (:class:`sitl.fleet.lockstep.LockstepMaster`; real-time mode also waits for the wall
   clock × speedup);
2. take the truth positions from those reports, move the vessels and run a radar
   revolution when one is due (the mission's :class:`~sitl.world.sea.Sea` and
   :class:`~sitl.world.sea.BaseRadar`, as the in-process world steps them: the vessels once
   a second, a revolution every ``radar.scan_period_s`` while the world runs, as the base
   radar keeps turning; published to the ground station on a local key), send the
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
from albatross.ratelog import DropLog
from albatross.scenario import Scenario, place_vessels
from companion.bus import open_bus
from companion.ranging import format_line
from groundstation import local_wire as op
from sitl.fleet.lockstep import Grant, LockstepMaster, Report, decode, encode
from sitl.radio.bridge import RadioBridge
from sitl.radio.channel import ChannelParams
from sitl.radio.sim_ranging import SimRanging
from sitl.vision.scene_camera import SCENE_KEY, SceneMsg, encode_scene
from sitl.world.sea import BaseRadar, Sea

__all__ = ["WorldOptions", "WorldProcess", "run_world"]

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
    world = WorldProcess(opts)
    try:
        world.run(should_stop)
    finally:
        world.close()
    return world.stats


class WorldProcess:
    """The world of a multi-process fleet: its truth, its clock and its sockets (see the
    module docstring for what a tick does).

    Built from :class:`WorldOptions`, it opens its bus and its lockstep socket at once;
    :meth:`run` loops until told to stop, :meth:`close` writes the final status and closes
    everything. ``stats`` holds the latest ``RUN/world.json``.
    """

    def __init__(self, opts: WorldOptions) -> None:
        self.opts = opts
        s = self.scenario = opts.scenario
        self.ids = ids = node_ids(s)
        self.names = {ids[n]: n for n in ids if n != "base"}
        self.expected = set(self.names.values())
        self.fixed_wings = set(s.fleet.fixed_wings)
        #: Truth positions by agent id: the base, the shims' latest reports (until the
        #: first, the start positions of ``opts.initial``).
        self.positions: dict[int, np.ndarray] = {BASE_ID: np.asarray(s.fleet.base_station,
                                                                     float)}
        for n, xyz in (opts.initial or {}).items():
            if n in ids:
                self.positions[ids[n]] = np.asarray(xyz, float)
        self.master = LockstepMaster(self.expected, opts.tick_s, opts.stall_s)
        self.bridge = RadioBridge(opts.seed, _channel_params(s))
        positions = self.positions
        self.ranging = SimRanging(lambda: {i: p for i, p in positions.items() if i != BASE_ID},
                                  np.random.default_rng([opts.seed, 7]))
        # The mission's sea and base radar, as the in-process world steps them.
        self.sea = Sea(place_vessels(s, np.random.default_rng(opts.seed)), opts.seed,
                       s.vessel_bounds(), s.coast_polygon)
        self.radar = BaseRadar(s, opts.seed)
        self.ranging_addr = {ids[n]: ("127.0.0.1", p)
                             for n, p in (opts.ranging_ports or {}).items()}
        self.bus = open_bus(opts.bus, 0xFFFF)
        self.t = 0.0  #: the simulated time every shim has reached
        self.bus.subscribe("albatross/radio/tx/*", self._on_tx)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", opts.lockstep_port))
        self.sock.setblocking(False)
        self.rsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.wall = WallClock()
        self.t_wall0: float | None = None
        self.next_range = 0.0
        self.next_status = 0.0
        self.status_path = opts.run / "world.json"
        self.stats: dict = {}
        #: radio frames and lockstep datagrams dropped, by reason (world.json's "dropped")
        self.drops = DropLog(log, "world input")
        port = self.sock.getsockname()[1]
        log.info("world: %d vehicles, %s, tick %.2f s, lockstep UDP %d", len(self.expected),
                 opts.mode, opts.tick_s, port)
        print(f"world: {len(self.expected)} vehicles, {opts.mode}, lockstep UDP {port}",
              flush=True)

    def _on_tx(self, key: str, data: bytes) -> None:
        # The world serves every node: one frame that breaks it must not end the fleet.
        try:
            out = self.bridge.route(key, data, self.positions, self.t)
        except Exception as exc:  # noqa: BLE001 - counted and logged, the loop goes on
            self.drops.drop(f"radio frame raised {type(exc).__name__}", exc, where=str(key)[:80])
            return
        for rk, frame in out:
            self.bus.publish(rk, frame)

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Tick until ``should_stop()`` or ``duration_s``."""
        master = self.master
        while not should_stop():
            self._take_reports()
            self.bus.poll()
            now = self.wall.now()
            if now >= self.next_status:
                self.write_status()
                self.next_status = now + 1.0
            if not master.reports or not master.all_reported(now):
                select.select([self.sock], [], [], 0.002)
                continue
            t = master.until  # every shim has reached t
            if t >= self.opts.duration_s:
                break
            self._advance(t)
            if self.opts.mode == "realtime":
                self._pace(t, should_stop)
            g = encode(Grant(1, master.next_grant()))
            for addr in master.addresses.values():
                self.sock.sendto(g, addr)

    def _take_reports(self) -> None:
        """Every shim's report waiting on the lockstep socket: its truth pose, its time."""
        master, ids = self.master, self.ids
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except BlockingIOError:
                return
            msg = decode(data)
            if not isinstance(msg, Report):
                self.drops.drop("not a lockstep report", where=f"{addr}")
                continue
            if msg.name not in self.expected:
                # (an unknown name would be waited for, and kept, for ever)
                self.drops.drop("report of a shim not in the fleet", repr(msg.name)[:40])
                continue
            master.on_report(msg, addr, self.wall.now())
            if msg.name in ids:
                self.positions[ids[msg.name]] = np.array([msg.x, msg.y, msg.z])
            if msg.t < master.until - 1e-6:  # it lost its grant: send it again
                self.sock.sendto(encode(Grant(1, master.until)), addr)

    def _advance(self, t: float) -> None:
        """The world's part of the tick ending at ``t``: vessels, ranges, radar, clock,
        camera scene."""
        opts = self.opts
        self.t = t
        if self.t_wall0 is None:
            self.t_wall0 = self.wall.now()
        self.sea.advance(t)
        vessels = self.sea.vessels
        if t + 1e-9 >= self.next_range:
            for nid, data in _ranging_datagrams(self.ranging, t, self.names).items():
                addr = self.ranging_addr.get(nid)
                if addr is not None:
                    self.rsock.sendto(data, addr)
            self.next_range += 1.0
        while self.radar.due(t):
            self.bus.publish(op.RADAR_KEY, op.encode(self.radar.revolve(vessels).message()))
        self.bus.publish(op.CLOCK_KEY, op.encode(op.SimClockMsg(1, t)))
        if opts.publish_vessels:
            poses = {n: (r.x, r.y, r.z, r.roll, r.pitch, r.yaw)
                     for n, r in self.master.reports.items() if n in self.fixed_wings}
            self.bus.publish(SCENE_KEY, encode_scene(SceneMsg(
                1, t, opts.seed, [v.letter for v in vessels], [v.x for v in vessels],
                [v.y for v in vessels], [v.heading for v in vessels],
                [v.speed for v in vessels], poses)))

    def _pace(self, t: float, should_stop: Callable[[], bool]) -> None:
        """Real-time mode: the steps of [t, t + tick) may start once the wall clock reaches
        t (× speedup); the radio is routed meanwhile."""
        assert self.t_wall0 is not None
        target = self.t_wall0 + t / self.opts.speedup
        while self.wall.now() < target and not should_stop():
            self.bus.poll()
            select.select([], [], [], min(0.005, max(target - self.wall.now(), 0)))

    def write_status(self, final: bool = False) -> None:
        """``RUN/world.json`` (and :attr:`stats`): time, real-time factor, radio counters,
        shims waited for, the target's truth."""
        wall, master, bridge = self.wall, self.master, self.bridge
        elapsed = wall.now() - (self.t_wall0 if self.t_wall0 is not None else wall.now())
        self.stats = {
            "t": self.t, "wall_s": elapsed,
            "realtime_factor": self.t / elapsed if elapsed > 0 else 0.0,
            "mode": self.opts.mode, "tick_s": self.opts.tick_s,
            "waiting_for": master.waiting_for(wall.now()), "stalled": sorted(master.stalled),
            "reported": sorted(master.reports), "radar_scans": self.radar.revolutions,
            "radio": msgspec.structs.asdict(bridge.stats),
            "dropped": {**self.drops.counts, **{f"radio: {k}": v
                                                for k, v in bridge.drops.counts.items()}},
            "radio_per_sender": {self.names.get(k, "base"): v
                                 for k, v in sorted(bridge.per_sender.items())},
            # (the layout puts the target first)
            "target_truth": [[float(v.x), float(v.y)] for v in self.sea.vessels[:1]],
            "final": final,
        }
        tmp = self.status_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.stats, indent=1))
        tmp.replace(self.status_path)

    def close(self) -> None:
        """The final status, then every socket and the bus."""
        self.write_status(final=True)
        self.sock.close()
        self.rsock.close()
        self.bus.close()


def _channel_params(s: Scenario) -> ChannelParams:
    return ChannelParams(d_max_m=s.radio.range_m)
