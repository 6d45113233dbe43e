"""`albatross calibrate throttle`: fit the airspeed-propeller curve from SITL trials."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import msgspec
import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from albatross.config import seed_arg
from companion.cli.companion import DEFAULT_VEHICLE_CONFIG
from companion.vehicle import load_vehicle_config, save_vehicle_config

# The SITL trials (sitl.missions: JSBSim, the flight stack) are imported by the command
# itself, so that `albatross --help` and the other commands start quickly.

__all__ = ["register"]

log = logging.getLogger(__name__)

#: Seconds of each trial left out while the speed settles (the rest is measured).
SETTLE_S = 30.0


def register(sub: argparse._SubParsersAction) -> None:
    _register_calibrate(sub)


# -- albatross calibrate throttle -------------------------------------------------------------
def _register_calibrate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit vehicle curves from SITL trials",
                       description="Calibration from SITL trials.")
    csub = p.add_subparsers(dest="what", metavar="WHAT")
    csub.required = True
    t = csub.add_parser(
        "throttle",
        help="fit airspeed V(P) against the propeller command P and store it",
        description="Fly straight and level in SITL at a series of fixed propeller commands, "
        "take each trial's ground speed from the truth track, fit V(P) and store the curve in "
        "the vehicle config (speed.curve) that the companion loads.",
    )
    t.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE_CONFIG,
                   help="vehicle config TOML to read and update")
    t.add_argument("--out", type=Path, help="write the updated config here instead")
    t.add_argument("--min", type=float, default=0.5, help="lowest propeller command")
    t.add_argument("--max", type=float, default=1.0, help="highest propeller command")
    t.add_argument("--trials", type=int, default=11, help="number of commands in the sweep")
    t.add_argument("--degree", type=int, default=2, help="polynomial degree of V(P)")
    t.add_argument("--trial-seconds", type=float, default=60.0,
                   help=f"simulated seconds per trial, the first {SETTLE_S:g} to settle "
                   "(default 60)")
    t.add_argument("--seed", type=seed_arg, default=0)
    t.add_argument("--json", action="store_true", help="end with one JSON line")
    t.set_defaults(func=_run_calibrate)


def _run_calibrate(args: argparse.Namespace) -> int:
    from sitl.missions.single_aircraft import calibrate_speed_curve

    if not (0.0 < args.min < args.max <= 1.0):
        raise ValueError(f"need 0 < --min < --max <= 1, got {args.min}, {args.max}")
    if args.trials < args.degree + 1:
        raise ValueError(f"--trials must be at least --degree + 1 = {args.degree + 1}")
    if not args.trial_seconds > SETTLE_S:
        # Before, a trial with nothing left to measure ended in an IndexError traceback.
        raise ValueError(f"--trial-seconds {args.trial_seconds:g} leaves nothing to measure: "
                         f"the first {SETTLE_S:g} s of a trial are for the speed to settle")
    vehicle = load_vehicle_config(args.vehicle_config)
    commands = np.linspace(args.min, args.max, args.trials)
    console = Console(stderr=args.json)
    with Progress(console=console, transient=True) as prog:
        task = prog.add_task("calibration trials", total=len(commands))
        curve, points = calibrate_speed_curve(
            vehicle, commands, trial_s=args.trial_seconds, settle_s=SETTLE_S, seed=args.seed,
            degree=args.degree,
            on_trial=lambda p, v: prog.advance(task))
    table = Table(title="level-flight speed vs propeller command")
    table.add_column("P")
    table.add_column("V measured [m/s]")
    table.add_column("V fitted [m/s]")
    for p, v in points:
        table.add_row(f"{p:.3f}", f"{v:.2f}", f"{curve.speed(p):.2f}")
    console.print(table)
    resid = float(np.sqrt(np.mean([(v - curve.speed(p)) ** 2 for p, v in points])))
    coef = ", ".join(f"{c:.5g}" for c in curve.coefficients)
    console.print(f"V(P) = poly[{coef}], residual RMS {resid:.3f} m/s")
    new = msgspec.structs.replace(vehicle, speed=msgspec.structs.replace(
        vehicle.speed, curve=list(curve.coefficients), p_min=curve.p_min, p_max=curve.p_max))
    out = args.out or args.vehicle_config
    save_vehicle_config(new, out)
    console.print(f"stored in {out}")
    if args.json:
        print(json.dumps({"coefficients": list(curve.coefficients), "p_min": curve.p_min,
                          "p_max": curve.p_max, "residual_rms_mps": resid,
                          "points": points, "config": str(out)}))
    return 0
