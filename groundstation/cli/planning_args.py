"""The informed planning options every command that hosts a ground station takes."""

from __future__ import annotations

import argparse

__all__ = ["OBJECTIVES", "add_objective_arg", "add_planning_args"]

#: :data:`groundstation.planner.OBJECTIVES`, named here so that parsing a command line does
#: not import the planner (seconds of numpy and scipy; tests/test_rounds.py holds them equal)
OBJECTIVES = ("makespan", "expected")


def add_objective_arg(p: argparse.ArgumentParser) -> None:
    """``--objective``: the informed routes' objective."""
    p.add_argument("--objective", choices=list(OBJECTIVES), default="makespan",
                   help="informed: order the visits for the least time to fly them all "
                   "(makespan, the paper's MinMax; default) or for the least expected time "
                   "until the target is seen, the candidates ranked by the radar's returns, "
                   "a first round leaving the near half's candidates under 10 %% to the next "
                   "(expected; docs/groundstation.md)")


def add_planning_args(p: argparse.ArgumentParser) -> None:
    """``--objective`` and ``--anytime``."""
    add_objective_arg(p)
    p.add_argument("--anytime", action=argparse.BooleanOptionalAction, default=False,
                   help="informed: plan from the first radar revolutions whose map holds a "
                   "candidate and again as the map firms up, the fixed-wings flying "
                   "meanwhile, instead of waiting for radar.duration_s of them (the "
                   "paper's; default --no-anytime)")
