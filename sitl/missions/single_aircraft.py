"""Single-aircraft flights run in-process: the slice's flight test, calibration, benchmarks.

The shim and the companion objects are the very ones the two-process runs use, joined by
in-memory MAVLink byte pipes and stepped on one simulated clock. The aircraft starts
airborne (armed, in its autopilot's loiter) and the companion takes control at t = 0, as
the in-process missions' do (:mod:`sitl.world.mesh_world`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from albatross.clock import SimClock
from companion.control import SpeedCurve
from companion.flight import FixedWingCompanion, Mission
from companion.link import AutopilotLink
from companion.mavio import TlogWriter
from companion.vehicle import VehicleConfig
from sitl.autopilot.fixedwing import FixedWingInit
from sitl.autopilot.personality import airframe_params
from sitl.autopilot.runner import FleetMember, InProcessFleet
from sitl.autopilot.shim import AutopilotShim, ShimConfig, TruthLog
from sitl.missions.track_metrics import TrackMetrics, evaluate_track
from sitl.world.truth_fixes import NoisyTruthFixes

__all__ = ["FlightSetup", "FlightResult", "build_flight", "fly_inprocess",
           "calibrate_speed_curve", "TRUTH_COLUMNS"]

TRUTH_COLUMNS = TruthLog.COLUMNS


@dataclass
class FlightSetup:
    fleet: InProcessFleet
    member: FleetMember
    shim: AutopilotShim
    companion: FixedWingCompanion
    fixes: NoisyTruthFixes | None
    truth: list[tuple] = field(default_factory=list)


@dataclass
class FlightResult:
    truth: np.ndarray  #: rows of TRUTH_COLUMNS
    companion: FixedWingCompanion
    shim: AutopilotShim
    metrics: TrackMetrics | None

    def column(self, name: str) -> np.ndarray:
        return self.truth[:, TRUTH_COLUMNS.index(name)]


def build_flight(
    mission: Mission,
    vehicle: VehicleConfig,
    seed: int = 0,
    fix_sigma_m: float | None = 2.0,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    shim_config: ShimConfig | None = None,
    run_dir: str | Path | None = None,
    outage: Callable[[float], bool] | None = None,
) -> FlightSetup:
    """One fixed-wing in flight over ``start`` (x, y, heading rad) at the mission altitude,
    its companion engaged at t = 0."""
    x0, y0, hdg = start
    base = shim_config or ShimConfig(seed=seed)
    curve = vehicle.speed_curve()
    init = FixedWingInit(x=x0, y=y0, altitude_m=mission.waypoints[0][2],
                         heading_deg=math.degrees(hdg), speed_mps=mission.speed,
                         throttle=curve.command_for(mission.speed))
    cfg = msgspec.structs.replace(
        base, seed=seed, fixedwing=msgspec.structs.replace(base.fixedwing, init=init),
        loiter_throttle=curve.command_for(mission.speed), start="airborne",
        params={**airframe_params(base.personality), **base.params})
    truth_log = TruthLog(Path(run_dir) / f"{cfg.vehicle_id}.truth.csv") if run_dir else None
    tlog = TlogWriter(Path(run_dir) / f"{cfg.vehicle_id}.tlog") if run_dir else None
    shim = AutopilotShim(cfg, truth_log)
    fleet = InProcessFleet(SimClock())
    member = fleet.add(shim, tlog=tlog)
    link = AutopilotLink(member.companion_ep, fleet.clock, target_system=cfg.system_id,
                         loss_timeout_s=vehicle.link.loss_timeout_s,
                         autopilot=vehicle.link.autopilot)
    link.engage()
    fixes = None
    if fix_sigma_m is not None:
        fixes = NoisyTruthFixes(shim.truth, fix_sigma_m, 1.0, np.random.default_rng(seed + 1000),
                                outage)
    comp = FixedWingCompanion(vehicle, link, mission, start, fixes)
    member.companion = comp
    return FlightSetup(fleet, member, shim, comp, fixes)


def fly_inprocess(
    mission: Mission,
    vehicle: VehicleConfig,
    seed: int = 0,
    fix_sigma_m: float | None = 2.0,
    duration: float | None = None,
    run_dir: str | Path | None = None,
    evaluate: bool = True,
    on_step: Callable[[float], None] | None = None,
    setup_hook: Callable[[FlightSetup], None] | None = None,
) -> FlightResult:
    """Fly ``mission`` to completion (or ``duration`` s) and evaluate the truth track."""
    setup = build_flight(mission, vehicle, seed, fix_sigma_m, run_dir=run_dir)
    if setup_hook is not None:
        setup_hook(setup)
    shim, comp = setup.shim, setup.companion
    rows: list[tuple] = []

    def record(t: float) -> None:
        rows.append(shim.truth_row())
        if on_step is not None:
            on_step(t)

    limit = duration if duration is not None else _mission_duration(mission)
    setup.fleet.run(limit, until=(lambda: comp.finished) if duration is None else None,
                    on_step=record)
    if shim.truth_log is not None:
        shim.truth_log.close()
    if setup.member.companion_ep.tlog is not None:
        setup.member.companion_ep.tlog.close()
    truth = np.array([[float(v) for v in r] for r in rows])
    metrics = None
    if evaluate:
        metrics = evaluate_track(truth[:, 1], truth[:, 2], truth[:, 3], truth[:, 10], mission,
                                 comp.radius, comp.path.lead if comp.path else 0.0)
    return FlightResult(truth, comp, shim, metrics)


def _mission_duration(mission: Mission) -> float:
    w = np.asarray(mission.waypoints)
    legs = np.linalg.norm(np.diff(np.vstack([w, w[:1]]) if mission.closed else w, axis=0),
                          axis=1)
    return 1.5 * legs.sum() * mission.laps / mission.speed + 60.0


def calibrate_speed_curve(
    vehicle: VehicleConfig,
    commands: np.ndarray,
    trial_s: float = 60.0,
    settle_s: float = 30.0,
    seed: int = 0,
    degree: int = 2,
    on_trial: Callable[[float, float], None] | None = None,
) -> tuple[SpeedCurve, list[tuple[float, float]]]:
    """Fit V(P): fly straight and level at each propeller command P (fixed), and take
    the ground speed from the truth track over the last ``trial_s − settle_s`` seconds
    (the paper: "the ground velocity is calculated from the ground truth location data")."""
    points: list[tuple[float, float]] = []
    mission = Mission.from_points([(0, 0, 100), (0, 100_000, 100)], speed=vehicle.speed.cruise_mps)
    for p in commands:
        setup = build_flight(mission, vehicle, seed, fix_sigma_m=2.0)
        setup.companion.thrust_override = float(p)
        rows: list[tuple[float, float, float]] = []
        setup.fleet.run(trial_s, on_step=lambda t, s=setup.shim, rows=rows: rows.append(
            (s.t, s.truth().x, s.truth().y)))
        arr = np.array(rows)
        sel = arr[:, 0] >= settle_s
        d = np.hypot(np.diff(arr[sel, 1]), np.diff(arr[sel, 2])).sum()
        v = float(d / (arr[sel, 0][-1] - arr[sel, 0][0]))
        points.append((float(p), v))
        if on_trial is not None:
            on_trial(float(p), v)
    ps, vs = zip(*points, strict=True)
    return SpeedCurve.fit(ps, vs, degree), points
