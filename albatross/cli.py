"""The `albatross` command line.

Each subcommand lives in a module named for it, in the ``cli`` folder of the package
whose code it drives (``sitl/cli/fleet.py`` is ``albatross fleet``); each exposes
``register(subparsers)``, and this file only lists those modules, so that running one
command imports only its own module (the detector's pulls in PyTorch, the flight
commands JSBSim): ``albatross --help`` imports them all.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from albatross import __version__

#: Modules that each add subcommands via ``register(subparsers)``, and those commands.
COMMANDS: dict[str, tuple[str, ...]] = {
    "sitl.cli.fly": ("fly",),
    "sitl.cli.sitl": ("sitl",),
    "sitl.cli.calibrate": ("calibrate",),
    "companion.cli.companion": ("companion",),
    "companion.cli.preflight": ("preflight",),
    "companion.cli.keys": ("keys",),
    "sitl.cli.plan": ("plan",),
    "sitl.cli.experiment": ("experiment",),
    "sitl.cli.mission": ("mission",),
    "sitl.cli.dataset": ("dataset",),
    "sitl.cli.detector": ("detector",),
    "sitl.cli.link_budget": ("link-budget",),
    "sitl.cli.fleet": ("fleet",),
    "sitl.cli.world": ("world",),
    "groundstation.cli.groundstation": ("groundstation",),
    "groundstation.cli.search": ("search",),
    "groundstation.cli.vehicle": ("vehicle",),
}
COMMAND_MODULES: tuple[str, ...] = tuple(COMMANDS)
#: The optional libraries (pyproject's extras) a command may need, and the extra that has each.
_EXTRAS = {"torch": "torch", "jsbsim": "sim", "matplotlib": "sim", "onnx": "dev",
           "onnxruntime": "onnx"}


def _modules_for(argv: list[str]) -> tuple[str, ...]:
    """The module of the command named in ``argv`` (all of them if none is)."""
    for arg in argv:
        if arg.startswith("-"):
            continue
        for module, names in COMMANDS.items():
            if arg in names:
                return (module,)
        break
    return COMMAND_MODULES


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="albatross",
        description="Companion software, SITL and ground station for GNSS-denied maritime search.",
    )
    parser.add_argument("--version", action="version", version=f"albatross {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules = COMMAND_MODULES if argv is None else _modules_for(argv)
    for name in modules:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as exc:
        extra = _EXTRAS.get((exc.name or "").partition(".")[0])
        if extra is None:
            raise
        # A companion computer installs the package without the simulator's and the training's
        # libraries (docs/deploy.md): say which extra the command needs, not a traceback.
        print(f"albatross: error: `{args.command}` needs {exc.name}, which is not installed: "
              f"pip install 'albatross-uav[{extra}]'", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        # Configuration and input errors: one clear line, no traceback (a TOML parser's or an
        # OS message may hold newlines; the line is what a journal and a test read).
        print(f"albatross: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
