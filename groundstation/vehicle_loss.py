"""Which vehicles the ground station has lost: silent over the mesh for too long.

Every vehicle sends its ``State`` once a second over the mesh, and the radio loses some of
them: a fixed-wing at the edge of the relays' reach, or behind a relay that has not moved
yet, may go unheard for several seconds and still be flying its plan. A vehicle is
declared lost only after ``lost_s`` of silence by the station's clock (SITL: the world's),
which is well beyond those gaps (:data:`DEFAULT_LOST_S`); whatever it sends (a State, a
Detection, a Command) counts as heard. A vehicle never heard is not watched: before its
first word the station cannot tell a vehicle still starting from one that is gone. A relay
the station has ordered to move is excused for its transit (:meth:`LossWatch.excuse`): on its
way it may be out of every other's reach, and declaring it lost would re-place the others,
moving them out of reach in turn. So is a fixed-wing of the search while the relays move:
they leave for the far half before it has flown the near one, and it may be out of the
mesh until it follows them.

:class:`LossWatch` says when a vehicle becomes lost (:meth:`LossWatch.due`) and when a lost
one is heard again (:meth:`LossWatch.heard`); the station re-plans on both
(:mod:`groundstation.replan`). Pure logic: times come in as arguments.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

__all__ = ["DEFAULT_LOST_S", "LossWatch"]

log = logging.getLogger(__name__)

#: Default silence [s] after which a vehicle is lost (the scenario's
#: ``mission.vehicle_lost_s``). The flooded mesh loses States in runs: on the default
#: scenario's informed layout 0, 61 % of a fixed-wing's 1 Hz States reach the station, and
#: the longest gap between two of a live fixed-wing's is 22 s (a hovering relay's: 10 s).
#: Twice that is not a gap; it costs 1.1 km of route at 25 m/s before the others fly it.
DEFAULT_LOST_S = 45.0


class LossWatch:
    """Each vehicle's last word (station time) and which are lost.

    Parameters
    ----------
    names : vehicle name per node id (for the log lines).
    lost_s : the silence after which a vehicle heard before is lost.
    """

    def __init__(self, names: Mapping[int, str], lost_s: float = DEFAULT_LOST_S) -> None:
        if not (math.isfinite(lost_s) and lost_s > 0):
            raise ValueError(f"lost_s {lost_s} must be a positive number of seconds")
        self.names = names
        self.lost_s = lost_s
        self.last: dict[int, float] = {}  #: per vehicle heard, when it was last heard
        self.lost: dict[int, float] = {}  #: per lost vehicle, when it was declared lost
        self.losses = 0  #: vehicles declared lost so far (a vehicle once per loss)
        #: per vehicle, the end of a silence the station expects (:meth:`excuse`)
        self.excused: dict[int, float] = {}

    def _name(self, fid: int) -> str:
        return self.names.get(fid, str(fid))

    def heard(self, fid: int, t: float) -> bool:
        """A message from ``fid`` at station time ``t``; True when it was lost (it is back)."""
        if fid not in self.names or fid == 0:
            return False  # not a vehicle of the scenario (the station itself, or unknown)
        self.last[fid] = max(t, self.last.get(fid, -math.inf))
        if fid not in self.lost:
            return False
        since = self.lost.pop(fid)
        log.warning("vehicle %s back (heard again after %.1f s lost)", self._name(fid),
                    t - since)
        return True

    def excuse(self, fid: int, until: float) -> None:
        """``fid`` may be out of the mesh's reach until station time ``until`` (a relay
        ordered to move, in transit): its silence counts from then, if it is not heard
        after, so a relay on its way is not declared lost for being on its way."""
        self.excused[fid] = max(until, self.excused.get(fid, -math.inf))

    def due(self, t: float) -> list[int]:
        """The vehicles that become lost at ``t`` (each logged once per loss)."""
        out = []
        for fid, heard in self.last.items():
            last = max(heard, self.excused.get(fid, -math.inf))
            silent = t - last
            if fid not in self.lost and silent > self.lost_s:
                self.lost[fid] = t
                self.losses += 1
                out.append(fid)
                log.warning("vehicle %s lost (silent for %.1f s)", self._name(fid), silent)
        return sorted(out)

    def is_lost(self, fid: int) -> bool:
        return fid in self.lost

    def silent_s(self, fid: int, t: float) -> float:
        """How long ``fid`` has been silent at ``t`` (0 if never heard)."""
        last = self.last.get(fid)
        return max(t - last, 0.0) if last is not None else 0.0
