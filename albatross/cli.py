"""The `albatross` command line.

Each subcommand lives beside the code it drives, in a module that exposes
``register(subparsers)``; this file only lists those modules.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from albatross import __version__

#: Modules that each add one or more subcommands via ``register(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = (
    "sitl.linkbudget",
    "sitl.commands",
    "companion.commands",
    "sitl.commands_dataset",
    "companion.commands_detector",
    "groundstation.commands",
    "sitl.commands_experiment",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="albatross",
        description="Companion software, SITL and ground station for GNSS-denied maritime search.",
    )
    parser.add_argument("--version", action="version", version=f"albatross {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, FileNotFoundError) as exc:
        # Configuration and input errors: one clear line, no traceback.
        print(f"albatross: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
