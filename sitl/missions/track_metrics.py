"""Track-following metrics of a flight against its mission (pure).

The truth trajectory is classified with the same fillet path manager the companion
flies (:class:`companion.pathmanager.FilletPathManager`), replayed on truth positions,
so a sample belongs to a straight segment or to the turn at a waypoint exactly as the
geometry says, whatever the companion believed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from companion.flight import Mission
from companion.pathfollow import cross_track_error
from companion.pathmanager import FilletPathManager, Line

__all__ = ["TrackMetrics", "evaluate_track"]


@dataclass(frozen=True)
class TrackMetrics:
    cross_track_rms_m: float
    cross_track_max_m: float
    altitude_rms_m: float
    speed_rms_mps: float
    turn_overshoot_max_m: float
    line_samples: int
    turn_samples: int
    laps: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def evaluate_track(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    speed: np.ndarray,
    mission: Mission,
    radius: float,
    lead: float = 0.0,
) -> TrackMetrics:
    """Cross-track on straight segments after the first, altitude and speed errors
    over the same span, and the largest excursion outside each fillet circle. ``lead``: the
    companion's turn lead (:class:`companion.pathmanager.FilletPathManager`), so samples go
    to the segment the companion was flying."""
    pm = FilletPathManager(mission.waypoints, radius, mission.closed, lead)
    xt: list[float] = []
    over: list[float] = []
    keep = np.zeros(len(x), bool)
    started = False
    for k in range(len(x)):
        seg = pm.update(float(x[k]), float(y[k]))
        first_line = pm.laps == 0 and isinstance(seg, Line) and seg.index == 1
        if not first_line:
            started = True
        if not started:
            continue
        if mission.closed and pm.laps >= mission.laps:
            break
        keep[k] = True
        if isinstance(seg, Line):
            xt.append(abs(cross_track_error(seg.r[:2], seg.q[:2], float(x[k]), float(y[k]))))
        else:
            d = math.hypot(float(x[k]) - seg.c[0], float(y[k]) - seg.c[1])
            over.append(d - seg.rho)
    if not xt:
        raise ValueError("the track never reached a straight segment after the first")
    h_ref = np.array([mission.waypoints[0][2]])
    xt_a = np.asarray(xt)
    return TrackMetrics(
        cross_track_rms_m=float(np.sqrt(np.mean(xt_a**2))),
        cross_track_max_m=float(xt_a.max()),
        altitude_rms_m=float(np.sqrt(np.mean((z[keep] - h_ref) ** 2))),
        speed_rms_mps=float(np.sqrt(np.mean((speed[keep] - mission.speed) ** 2))),
        turn_overshoot_max_m=float(max(over)) if over else 0.0,
        line_samples=len(xt),
        turn_samples=len(over),
        laps=pm.laps,
    )
