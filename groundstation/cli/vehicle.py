"""`albatross vehicle NAME COMMAND`: an operator's order to one vehicle, through the station.

Beside ``albatross search``, and reaching the ground station the same way (``--bus``, or the
run folder's :data:`~groundstation.cli.search.STATION_BUS_FILE`, on the station's local keys,
never over the radio): ``engage`` tells a vehicle's companion to take control again (after a
release: the station never does so by itself), ``arm`` (on the ground only: the companion
refuses in flight), ``takeoff``, ``return`` and ``land`` go to its autopilot. ``releases``
sends nothing: it lists when and why the vehicle's companion let go. The command is resent
once a second until the station answers (:class:`~groundstation.local_wire.ControlStatus`);
the station sends it over the mesh.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from albatross.clock import WallClock
from companion.bus import open_bus
from groundstation import local_wire as op
from groundstation.cli.search import DEFAULT_RUN, OPERATOR_NODE_ID, STATION_BUS_FILE, station_bus

__all__ = ["register", "CommandClient", "RELEASES"]

#: The verb that lists a vehicle's releases and sends nothing.
RELEASES = "releases"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "vehicle",
        help="an operator's order to one vehicle (engage again, arm, takeoff, return, land) "
        "or its releases",
        description="Send one vehicle an order through the ground station (of a fleet "
        "brought up by `albatross fleet up`, or of real vehicles): `engage` (its companion "
        "takes control again, once the autopilot is armed, airborne and healthy; the station "
        "never re-engages a released vehicle by itself), `arm` (on the ground only), "
        "`takeoff`, `return`, `land` (the autopilot's own). `releases` lists when and why "
        "the vehicle's companion let go. Exits 0 once the station has sent the order, 1 if "
        "it refuses it or does not answer.")
    p.add_argument("name", help="the vehicle's name in the scenario (fw1, ...)")
    p.add_argument("command", choices=[*op.VEHICLE_COMMANDS, RELEASES])
    p.add_argument("--bus", help="bus that reaches the ground station (default: "
                   f"zenoh:RUN/{STATION_BUS_FILE})")
    p.add_argument("--run", type=Path, default=DEFAULT_RUN,
                   help=f"run folder of a SITL fleet, for its {STATION_BUS_FILE} "
                   f"(default: {DEFAULT_RUN})")
    p.add_argument("--wall-timeout", type=float, default=15.0,
                   help="give up after this many wall seconds without an answer (default 15)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.set_defaults(func=_run)


@dataclass
class CommandClient:
    """One operator command and what the station answers (pure: wall times passed in).

    ``command`` :data:`RELEASES` sends nothing and ends at the first control status."""

    request: op.VehicleCommand
    latest: op.ControlStatus | None = field(default=None, init=False)
    t_asked: float = field(default=-math.inf, init=False)

    @property
    def sends(self) -> bool:
        return self.request.command != RELEASES

    def on_control(self, m: op.ControlStatus) -> None:
        self.latest = m

    @property
    def answer(self) -> op.CommandAnswer | None:
        if self.latest is None:
            return None
        return next((a for a in self.latest.answers
                     if a.request_id == self.request.request_id), None)

    def should_ask(self, now: float) -> bool:
        """Whether to (re)send the command: once a second until answered."""
        if not self.sends or self.answer is not None or now - self.t_asked < 1.0:
            return False
        self.t_asked = now
        return True

    def releases(self) -> list[op.Release]:
        """The vehicle's releases the station knows of."""
        rel = self.latest.releases if self.latest is not None else []
        return [r for r in rel if r.vehicle == self.request.vehicle]

    def outcome(self) -> tuple[list[str], int] | None:
        """The lines to print and the exit code once done, else None."""
        if self.latest is None:
            return None
        lines = [f"{r.vehicle} released control at t={r.t:.1f} s: {r.reason} "
                 f"(autopilot mode {r.custom_mode})" for r in self.releases()]
        if not self.sends:
            return lines or [f"{self.request.vehicle}: no release heard"], 0
        a = self.answer
        if a is None:
            return None
        return [*lines, a.message], 0 if a.ok else 1

    def result(self) -> dict:
        a = self.answer
        return {"vehicle": self.request.vehicle, "command": self.request.command,
                "ok": bool(a.ok) if a is not None else (self.latest is not None
                                                        and not self.sends),
                "message": a.message if a is not None else "",
                "releases": [{"t": r.t, "reason": r.reason, "custom_mode": r.custom_mode}
                             for r in self.releases()]}


def _run(args: argparse.Namespace) -> int:
    spec = station_bus(args.bus, args.run)
    if spec is None:
        print(f"albatross vehicle: no fleet in {args.run} (no {STATION_BUS_FILE}); reach the "
              "ground station with --bus", file=sys.stderr)
        return 1
    client = CommandClient(op.VehicleCommand(op.OPERATOR_VERSION, uuid.uuid4().hex[:12],
                                             args.name, args.command))
    bus = open_bus(spec, OPERATOR_NODE_ID)
    wall = WallClock()

    def on_control(_key: str, data: bytes) -> None:
        m = op.decode(data, op.ControlStatus)
        if m is not None:
            client.on_control(m)

    bus.subscribe(op.CONTROL_KEY, on_control)
    rc = 1
    try:
        while wall.now() < args.wall_timeout:
            bus.poll()
            if client.should_ask(wall.now()):
                bus.publish(op.COMMAND_KEY, op.encode(client.request))
            done = client.outcome()
            if done is not None:
                lines, rc = done
                for line in lines:
                    print(line, file=sys.stderr if args.json else sys.stdout, flush=True)
                break
            time.sleep(0.05)
        else:
            print(f"albatross vehicle: no answer from the ground station in "
                  f"{args.wall_timeout:.0f} s: is it up?", file=sys.stderr)
    except KeyboardInterrupt:
        rc = 130
    finally:
        bus.close()
    if args.json:
        print(json.dumps(client.result()))
    return rc
