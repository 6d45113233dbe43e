"""World truth of one vehicle at one instant (for the world log and metrics only)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["VehicleTruth"]


@dataclass(frozen=True)
class VehicleTruth:
    """ENU position [m], velocity [m/s], attitude [rad] (heading clockwise from north),
    airspeed (a multirotor's horizontal speed) and the propeller command (0 for a
    multirotor)."""

    t: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    roll: float
    pitch: float
    yaw: float
    airspeed: float
    throttle: float
