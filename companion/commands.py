"""`albatross companion`: the per-vehicle companion process (SITL or real autopilot)."""

from __future__ import annotations

import argparse
import csv
import logging
import math
import signal
import sys
from dataclasses import astuple, fields
from pathlib import Path

from companion.vehicle import DEFAULT_VEHICLE_CONFIG

# Heavy imports live inside run(): `albatross --help` must not load the flight stack.

__all__ = ["register", "parse_host_port", "parse_start"]

log = logging.getLogger(__name__)


def parse_host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got `{text}`") from None


def parse_start(text: str) -> tuple[float, float, float]:
    try:
        x, y, hdg = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--start expects X,Y,HEADING_DEG, got `{text}`") from None
    return x, y, math.radians(hdg)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "companion",
        help="run the companion process of one fixed-wing against its autopilot",
        description="Connect to one autopilot over MAVLink (the SITL shim, ArduPlane or PX4), "
        "request GUIDED and arm, and fly the mission with the companion's estimator, path "
        "following and control loops, streaming SET_ATTITUDE_TARGET every autopilot step.",
    )
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550",
                   help="pymavlink connection string of the autopilot "
                   "(default: udpout:127.0.0.1:14550)")
    p.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG,
                   help="vehicle config TOML (gains, limits, speed curve)")
    p.add_argument("--mission", type=Path,
                   help="mission TOML (waypoints, speed, closed, laps); default: the "
                   "2000 m x 300 m test rectangle")
    p.add_argument("--start", default="0,0,0", help="initial estimate X,Y,HEADING_DEG")
    p.add_argument("--fixes", metavar="HOST:PORT",
                   help="receive position fixes as datagrams on this UDP address")
    p.add_argument("--system-id", type=int, default=1, help="autopilot system id")
    p.add_argument("--duration", type=float, default=math.inf,
                   help="stop after this much autopilot time [s]")
    p.add_argument("--log", type=Path, help="write the companion's per-step log (CSV)")
    p.add_argument("--tlog", type=Path, help="write a MAVLink telemetry log (.tlog)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from albatross.clock import WallClock
    from companion.fixes import UdpFixSource
    from companion.flight import (
        FixedWingCompanion,
        StepRecord,
        load_mission,
        rectangle_mission,
    )
    from companion.link import AutopilotLink
    from companion.mavio import MavEndpoint, TlogWriter, open_transport
    from companion.vehicle import load_vehicle_config

    vehicle = load_vehicle_config(args.vehicle_config)
    mission = load_mission(args.mission) if args.mission else rectangle_mission()
    clock = WallClock()
    tlog = TlogWriter(args.tlog) if args.tlog else None
    endpoint = MavEndpoint(open_transport(args.mavlink), 190, 191, tlog=tlog,
                           time_source=clock.now, name="companion")
    link = AutopilotLink(endpoint, clock, target_system=args.system_id,
                         loss_timeout_s=vehicle.link.loss_timeout_s)
    fixes = UdpFixSource(*parse_host_port(args.fixes)) if args.fixes else None
    comp = FixedWingCompanion(vehicle, link, mission, parse_start(args.start), fixes)
    stop = False

    def _stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    written = 0
    writer = None
    log_f = None
    if args.log:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        log_f = open(args.log, "w", newline="")  # noqa: SIM115 - closed below
        writer = csv.writer(log_f)
        writer.writerow([f.name for f in fields(StepRecord)])
    reported_loss = 0
    try:
        while not stop:
            endpoint.transport.wait(0.05)
            comp.process(endpoint.poll())
            link.service()
            if link.loss_events > reported_loss:
                reported_loss = link.loss_events
                print("companion: autopilot link lost", file=sys.stderr, flush=True)
            if writer is not None and len(comp.history) > written:
                writer.writerows(astuple(r) for r in comp.history[written:])
                written = len(comp.history)
            if comp.finished or comp.t >= args.duration:
                break
    except KeyboardInterrupt:
        pass
    finally:
        if log_f is not None:
            log_f.close()
        endpoint.close()
        if fixes is not None:
            fixes.close()
    print(f"companion: done at t={comp.t:.1f} s, finished={comp.finished}", flush=True)
    return 0
