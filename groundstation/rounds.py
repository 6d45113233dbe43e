"""The next round of a search whose plans are flown with no target confirmed (pure).

A search goes on until the target is confirmed or the mission's limit
(``mission.limit_s``): in MBZIRC the mission has an hour, and the vessels move (up to
3 m/s), so a target missed by one sweep may be in a part swept already. The ground station
plans each next round itself (:meth:`groundstation.station.GroundStation.tick`):

* informed: from the newest radar map, from where the fixed-wings are
  (:func:`groundstation.planner.plan_from_scans` with ``starts``), re-tasking on, less the
  candidates of vessels the cameras have lately identified as other types
  (``GroundStation._without_identified``);
* a coverage pattern: the next sweep, from where the fixed-wings are, by
  :func:`next_sweep`: the same pattern again, either entered from where each fixed-wing
  ended (``reverse``: its lanes flown in the order that is cheapest from there, the far end
  first) or with its lanes moved across by half the lane spacing (``offset``: they run
  along the first sweep's seams), by :data:`SWEEPS`.

Both fly the near half first and then the far one, as the first round: the relays are
ordered back to their first configuration when a round starts, and move to the second
when the fixed-wings ask, as in the first round.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from albatross.scenario import Scenario
from groundstation import planner
from groundstation.patterns import PATTERNS, Pose, connect, half_patterns

__all__ = ["SWEEPS", "sweep_shift", "next_sweep"]

#: how a pattern's next round is flown: ``reverse`` (the same lanes, entered from where the
#: fixed-wings are) or ``offset`` (lanes moved across by half their spacing, every other
#: round)
SWEEPS = ("reverse", "offset")


def sweep_shift(sweep: str, round_no: int) -> float:
    """The lanes' shift, in lane spacings, of round ``round_no`` (1: the first) of a pattern
    flown with ``sweep``: 0 for ``reverse``, ½ on every even round for ``offset``."""
    if sweep not in SWEEPS:
        raise ValueError(f"unknown sweep {sweep!r}; one of {SWEEPS}")
    if round_no < 1:
        raise ValueError(f"round {round_no}: rounds count from 1")
    return 0.5 if sweep == "offset" and round_no % 2 == 0 else 0.0


def next_sweep(scenario: Scenario, strategy: str, ids: Sequence[str],
               poses: Sequence[Pose], shift: float = 0.0) -> planner.Plan:
    """Coverage pattern ``strategy`` over the zone again, by the fixed-wings ``ids`` from
    ``poses`` (where they are): each takes its strip of the near half, then of the far half,
    as in :func:`groundstation.planner.make_plan`, the lanes moved across by ``shift`` lane
    spacings. ValueError for an unknown pattern or a vehicle count that leaves strips too
    narrow (as make_plan)."""
    if strategy not in PATTERNS:
        raise ValueError(f"unknown pattern {strategy!r}; one of {PATTERNS}")
    if len(ids) != len(poses) or not ids:
        raise ValueError(f"next_sweep: {len(poses)} poses for {len(ids)} fixed-wings")
    s = scenario
    rad = s.fixed_wing.min_turn_radius
    entries = list(poses)
    halves: list[list[np.ndarray]] = [[] for _ in ids]
    for h in (0, 1):
        tracks = half_patterns(strategy, s.zone.half(h), entries, s.camera.footprint_width,
                               s.camera.footprint_length, rad, s.fixed_wing.lane_overrun_m,
                               shift)
        for k, (e, tr) in enumerate(zip(entries, tracks, strict=True)):
            join = connect(e, tr.entry, rad)
            halves[k].append(np.vstack([join, tr.waypoints]) if len(join) else tr.waypoints)
        entries = [tr.exit for tr in tracks]
    return planner.replan_pattern(s, strategy, ids, poses, halves, [[], []])
