"""Whole missions in the simulated world: the non-informed coverage run of Table I.

:func:`run_coverage` flies a ground-station plan (:func:`groundstation.plan.make_plan`)
with every vehicle of the scenario in one lockstep :class:`sitl.world.MeshWorld`: the
fixed-wings on their own SMACOF/IMU estimates, the relays in the first configuration,
repositioned over the mesh when every fixed-wing has signalled that it has almost
finished the first half, the anchors at the runway corners. The truth-side bookkeeping
measures the time to cover the whole zone (the camera footprint swept along the truth
track), the in-the-range time and the share of time with more than five relays.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import msgspec
import numpy as np

from albatross.nodes import node_ids
from albatross.scenario import Scenario
from companion import wire
from companion.flight import Mission
from companion.vehicle import VehicleConfig, load_vehicle_config
from groundstation.plan import Plan, make_plan
from groundstation.supervisor import RelaySupervisor
from sitl.world import BASE_ID, MeshWorld

__all__ = ["CoverageResult", "CoverageTracker", "build_coverage_world", "run_coverage"]


class CoverageTracker:
    """Share of the zone swept by the camera footprint along the truth tracks.

    A grid of ``resolution`` m cells; a fixed-wing images while level (|roll| below
    ``max_roll``), covering a ``width`` × ``length`` rectangle centred on it, aligned
    with its heading (the planner's footprint convention).
    """

    def __init__(self, bounds: tuple[float, float, float, float], width: float, length: float,
                 resolution: float = 10.0, max_roll_deg: float = 10.0,
                 mark_pct: float = 95.0) -> None:
        x0, x1, y0, y1 = bounds
        self.xs = np.arange(x0 + resolution / 2, x1, resolution)
        self.ys = np.arange(y0 + resolution / 2, y1, resolution)
        self.covered = np.zeros((len(self.ys), len(self.xs)), bool)
        self.hw, self.hl = width / 2, length / 2
        self.max_roll = math.radians(max_roll_deg)
        self.mark = mark_pct / 100.0
        self.t_mark: float | None = None

    def add(self, t: float, x: float, y: float, yaw: float, roll: float) -> None:
        if abs(roll) > self.max_roll:
            return
        r = math.hypot(self.hw, self.hl)
        i0, i1 = np.searchsorted(self.xs, [x - r, x + r])
        j0, j1 = np.searchsorted(self.ys, [y - r, y + r])
        if i0 >= i1 or j0 >= j1:
            return
        dx = self.xs[i0:i1][None, :] - x
        dy = self.ys[j0:j1][:, None] - y
        along = dx * math.sin(yaw) + dy * math.cos(yaw)
        across = dx * math.cos(yaw) - dy * math.sin(yaw)
        self.covered[j0:j1, i0:i1] |= (np.abs(along) <= self.hl) & (np.abs(across) <= self.hw)
        if self.t_mark is None and self.fraction >= self.mark:
            self.t_mark = t

    @property
    def fraction(self) -> float:
        return float(self.covered.mean())


@dataclass(frozen=True)
class CoverageResult:
    pattern: str
    seed: int
    #: time to cover the whole area: the last fixed-wing's end of its (100 % covering) plan
    coverage_time_s: float
    final_coverage_pct: float  #: share of the zone swept by the footprint along truth tracks
    t95_s: float  #: first time the truth-swept share reached 95 %
    in_range_pct: float  #: mean over fixed-wings (multi-hop path to the base within d_max)
    gt5_relays_pct: float  #: mean over fixed-wings, more than five relays heard directly
    gt5_in_range_pct: float  #: mean over fixed-wings, more than five relays within d_max
    delivered_pct: float
    loc_rmse_m: float
    reposition_s: float | None
    plan_est_time_s: float
    sim_time_s: float
    wall_time_s: float

    def as_dict(self) -> dict:
        return asdict(self)


def _waypoints(plan_wp: np.ndarray, altitude: float) -> list[tuple[float, float, float]]:
    out: list[tuple[float, float, float]] = []
    for x, y in plan_wp:
        if out and math.hypot(x - out[-1][0], y - out[-1][1]) < 1.0:
            continue  # the start pose repeats as the transit's first point
        out.append((float(x), float(y), altitude))
    return out


def build_coverage_world(scenario: Scenario, plan: Plan, vehicle: VehicleConfig,
                         seed: int) -> tuple[MeshWorld, dict[int, int], RelaySupervisor]:
    """The world for ``plan``: anchors, relays in the first configuration, fixed-wings."""
    s = scenario
    ids = node_ids(s)
    world = MeshWorld(seed=seed, base_xyz=tuple(s.fleet.base_station))
    for a in s.fleet.anchors:
        world.add_anchor(ids[a.id], (a.x, a.y, a.z), a.id)
    cfg0 = plan.relays[0]
    for name, xyz in zip(cfg0.ids, cfg0.xyz(), strict=True):
        world.add_relay(ids[name], tuple(map(float, xyz)), name, s.relays.speed_mps)
    triggers: dict[int, int] = {}
    radius = s.fixed_wing.min_turn_radius
    for vp in plan.vehicles:
        wps = _waypoints(vp.waypoints, s.fixed_wing.altitude_m)
        mission = Mission.from_points(wps, speed=s.fixed_wing.speed_mps, radius=radius)
        hdg = math.atan2(vp.start.heading[0], vp.start.heading[1])
        world.add_fixed_wing(ids[vp.id], mission, vehicle, (vp.start.xy[0], vp.start.xy[1], hdg),
                             vp.id)
        # waypoint index (in the mission list) past which the first half is almost done
        triggers[ids[vp.id]] = _waypoints(
            np.vstack([vp.start.xy[None, :], vp.halves[0][: vp.trigger_index + 1]]),
            s.fixed_wing.altitude_m).__len__()
    sup = RelaySupervisor(plan.reposition, [ids[v.id] for v in plan.vehicles], ids)
    return world, triggers, sup


def run_coverage(scenario: Scenario, pattern: str, seed: int = 0,
                 vehicle: VehicleConfig | None = None,
                 on_progress: Callable[[float, float], None] | None = None,
                 on_finish: Callable[[MeshWorld, Plan], None] | None = None) -> CoverageResult:
    """Fly ``pattern`` over the scenario's zone with the whole fleet, in lockstep.

    ``on_progress(t, swept_pct)`` is called twice a second of simulated time;
    ``on_finish(world, plan)`` gets the world at the end (its logs, its vehicles).
    """
    s = msgspec.structs.replace(scenario, seed=seed)
    plan = make_plan(s, pattern, np.random.default_rng(seed))
    vehicle = vehicle or load_vehicle_config()
    world, triggers, sup = build_coverage_world(s, plan, vehicle, seed)
    cov = CoverageTracker(s.zone.bounds(), s.camera.footprint_width, s.camera.footprint_length)
    fws = world.fixed_wings
    signalled: set[int] = set()
    done_at: dict[int, float] = {}

    def on_command(msg: wire.Command) -> None:
        for o in sup.on_command(msg, world.clock.now()):
            world.base.send(world.base.make(wire.RelayReposition, t=world.clock.now(),
                                            target=o.target, config=o.config,
                                            x=o.x, y=o.y, z=o.z))

    world.base.on(wire.Command, on_command)
    next_sample = [0.0]

    def on_step(t: float) -> None:
        if t + 1e-9 < next_sample[0]:
            return
        next_sample[0] += 0.5
        for a in fws:
            tr = a.member.shim.truth()
            cov.add(t, tr.x, tr.y, tr.yaw, tr.roll)
            c = a.companion
            if a.node_id not in signalled and c.path.i >= triggers[a.node_id]:
                signalled.add(a.node_id)
                a.mesh.send_command(t, BASE_ID, wire.CommandCode.REQUEST_RELAY_CONFIG,
                                    [float(plan.reposition.config_half)])
            if c.finished and a.node_id not in done_at:
                done_at[a.node_id] = t
        if on_progress is not None:
            on_progress(t, 100 * cov.fraction)

    # Retry a lost request: the radio may drop it; a fixed-wing asks again each 5 s.
    def resend(t: float) -> None:
        if sup.issued_at is not None or int(t * 10) % 50:
            return
        for a in fws:
            if a.node_id in signalled:
                a.mesh.send_command(t, BASE_ID, wire.CommandCode.REQUEST_RELAY_CONFIG,
                                    [float(plan.reposition.config_half)])

    t_wall = time.perf_counter()
    limit = s.mission.time_limit_s
    world.run(limit, until=lambda: len(done_at) == len(fws),
              on_step=lambda t: (on_step(t), resend(t)))
    wall = time.perf_counter() - t_wall
    if on_finish is not None:
        on_finish(world, plan)
    ms = [world.metrics(a) for a in fws]
    return CoverageResult(
        pattern=pattern, seed=seed,
        coverage_time_s=max(done_at.values()) if len(done_at) == len(fws) else math.inf,
        final_coverage_pct=100 * cov.fraction,
        t95_s=cov.t_mark if cov.t_mark is not None else math.inf,
        in_range_pct=float(np.mean([m.in_range_pct for m in ms])),
        gt5_relays_pct=float(np.mean([m.gt5_relays_pct for m in ms])),
        gt5_in_range_pct=float(np.mean([m.gt5_in_range_pct for m in ms])),
        delivered_pct=float(np.mean([m.delivered_pct for m in ms])),
        loc_rmse_m=float(np.sqrt(np.mean([m.loc_rmse_m**2 for m in ms]))),
        reposition_s=sup.issued_at,
        plan_est_time_s=plan.metrics.est_time_s,
        sim_time_s=world.clock.now(), wall_time_s=wall)
