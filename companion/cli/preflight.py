"""`albatross preflight`: check a companion computer's installation before flight."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "preflight",
        help="check the autopilot's parameters and streams, time sync, camera, detector and "
        "mesh before flight: a go / no-go table",
        description="Check what the companion relies on, on the real links: the autopilot's "
        "HEARTBEAT, the deployment kit's parameters read back (deploy/ardupilot/albatross.parm "
        "or deploy/px4/albatross.params), the telemetry streams asked for as the companion "
        "asks and measured, the TIMESYNC round trip; with --vehicle-config the roll limit "
        "against the course loop's bank; with --camera that the camera gives a frame and the "
        "detector runs on it; with --bus that the mesh opens and the ground station's status "
        "arrives. Prints a table naming each failed check and its fix. Exit status 0 only on "
        "go, 1 on no-go, 2 on a usage error. Stop albatross-companion first: it holds the "
        "serial port (docs/deploy.md).")
    p.add_argument("--mavlink", required=True, metavar="CONNECTION",
                   help="the autopilot's link, as `albatross companion --mavlink`: "
                   "serial:/dev/ttyAMA0:921600, /dev/ttyACM0, udpin:HOST:PORT, tcp:HOST:PORT …")
    p.add_argument("--baud", type=int, metavar="N",
                   help="serial baud when --mavlink names none (default 921600)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="the companion's MAVLink signing key, as `albatross companion "
                   "--signing-key`: the link is checked signed (a row says whether the "
                   "autopilot has a key and whether it is this one)")
    p.add_argument("--system-id", type=int, metavar="ID",
                   help="the autopilot's system id (default: the first autopilot heard)")
    p.add_argument("--autopilot", choices=["auto", "ardupilot", "px4"],
                   help="the autopilot's kind (default: the vehicle config's link.autopilot, "
                   "else `auto`: from its HEARTBEAT)")
    p.add_argument("--vehicle", metavar="NAME",
                   help="this vehicle's name in the scenario's fleet (fw1), as `albatross "
                   "companion --vehicle`: its mesh id")
    p.add_argument("--vehicle-config", type=Path, metavar="CFG",
                   help="the vehicle config TOML the companion flies with: checked, its "
                   "link.autopilot and [camera] used, its bank limit held against the "
                   "autopilot's roll limit")
    p.add_argument("--scenario", type=Path, help="scenario TOML (for --vehicle's mesh id; "
                   "default: the built-in one)")
    p.add_argument("--camera", metavar="SOURCE",
                   help="the camera, as `albatross companion --camera` (device index, file, "
                   "URL, GStreamer pipeline): a frame from it, and the detector run on it")
    p.add_argument("--detector-backend", choices=["auto", "onnxruntime", "torch"],
                   default="auto", help="the detector's runtime, as `albatross companion` "
                   "(default auto: ONNX Runtime when installed)")
    p.add_argument("--bus", metavar="BUS",
                   help="the mesh, as `albatross companion --bus` (zenoh:CONFIG.json5): it "
                   "opens, and the ground station's status arrives over it")
    p.add_argument("--params", type=Path, metavar="FILE",
                   help="compare with this parameter file instead of the kit's (.parm: "
                   "ArduPilot, .params: QGroundControl)")
    p.add_argument("--epoch", type=float, metavar="UNIX_S",
                   help="the mission epoch the companion runs with (ALBATROSS_EPOCH): mesh "
                   "times count from it and must stay below 1e7 s")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="how long to wait for the autopilot's HEARTBEAT and for the "
                   "station's status (default 10)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import shutil

    from rich.console import Console

    from companion.mavio import parse_connection
    from companion.preflight import Preflight, PreflightOptions, Progress, render

    if args.vehicle is not None and args.vehicle.endswith(".toml"):
        raise ValueError(f"--vehicle {args.vehicle}: takes the vehicle's name in the fleet "
                         "(as `albatross companion --vehicle`); the config goes to "
                         "--vehicle-config")
    parse_connection(args.mavlink, args.baud)  # a malformed string is a usage error (2)
    if args.signing_key is not None:
        from companion.signing import load_key

        load_key(args.signing_key)  # a bad key file is a usage error too, naming it
    opts = PreflightOptions(
        mavlink=args.mavlink, baud=args.baud, system_id=args.system_id,
        autopilot=args.autopilot, vehicle=args.vehicle, vehicle_config=args.vehicle_config,
        scenario=args.scenario, camera=args.camera, detector_backend=args.detector_backend,
        bus=args.bus, params=args.params, epoch=args.epoch, timeout=args.timeout,
        signing_key=args.signing_key)
    console = Console()
    if not console.is_terminal:
        # A log or a pipe: wide enough that a fix is not folded mid-command.
        console = Console(width=max(shutil.get_terminal_size((160, 24)).columns, 160))
    progress = Progress(console)
    try:
        report = Preflight(opts, say=progress).run()
    finally:
        progress.done()
    render(report, console)
    return report.exit_code
