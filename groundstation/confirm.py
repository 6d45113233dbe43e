"""Search supervision at the ground station: from vessel detections to a confirmed target.

A single detection is not enough to stop a search: the detector confuses types now and then
(C with B or D, the paper says; see ``docs/detector.md`` for ours) and a projection through a
banked frame can land far off. :class:`TargetConfirmer` clusters the detections of the target
type on the sea and confirms the target when one cluster holds ``min_hits`` detections taken at
distinct frames (so one frame cannot confirm itself), with at least ``min_evidence`` (2.0)
between them (:func:`call_evidence`, below), and the target's type is at least
``min_type_share`` (60 %) of every detection, of any type, within the cluster radius, and
outnumbers the others there by ``min_margin`` (2): a vessel of another type that the detector
calls the target now and then (an F seen as E three times out of seventeen; a D seen as E
three times out of five, at one aspect, on search layout 7) is not confirmed. A detection of
another type counts there only if it could be the same vessel as one of the cluster's: within
``same_vessel_m`` (20 m) of one of its detections, plus ``vessel_speed_mps`` (3 m/s) for
each second between their frames. Another vessel beside the target is not a vote against it
(search layout 98: the target E and an F 35 m from it, both called in the same frames from
take-off on, were confirmed only at 86 s, once the F had fallen behind). At least
``min_level_hits`` (1) of the cluster's frames must have been taken within the detector's
bank envelope (``wire.Detection.banked`` false): banked beyond 45° the detector calls a tug
the target in 3.4 % of frames instead of 0.5 %, in runs (search layout 70 confirmed a tug on
three frames of one steep turn), ``docs/detector.md``.

The evidence of a detection is the log-odds of its score, log(c / (1 − c)), where the score
is above one half, and nothing where it is not: a call at 0.8 adds 1.39, one at 0.6 adds
0.41, one at 0.55 adds 0.20; no one call adds more than half of ``min_evidence``, so that
two strong calls at least are needed. The detector calls another vessel the target with weak
scores, the target mostly with strong ones, and three weak calls are not three strong ones.
In the acceptance run of the search (100 layouts, every method, when the rule was a summed
score of 1.2) every miss was another vessel confirmed on three weak calls: a D at 0.36–0.53
(layout 7; evidence 0.12), a D at 0.55–0.64 (layout 27; 1.05), an F just after take-off at
0.49–0.64 (layout 94; 0.74). A target whose first calls fall short waits for more frames
(two a second while it is in view).

The confirmed
position is the confidence-weighted mean of the cluster, and ``seen_t`` the same mean of its
frame times: where the target was then. A detection can reach the ground station long after
its frame (resent, :mod:`companion.delivery`), and a vessel at 3 m/s moves 100 m in 35 s, so
the position is the target's at ``seen_t``, not at the confirmation.

:class:`TargetWatch` is the ground station's use of it: one confirmer per search, fed only
the detections of frames taken since that search began, and the ``TARGET_CONFIRMED``
broadcast, repeated.

Pure logic: detections and times come in as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion import wire
from companion.detector_config import CLASS_NAMES

__all__ = ["Confirmation", "TargetConfirmer", "TargetWatch", "call_evidence"]


def call_evidence(score: float) -> float:
    """What one detection of the target's type adds to a cluster's evidence: the log-odds
    of its score where the score is above one half (were it a calibrated probability, how
    much likelier the call is right than wrong), 0 where it is not (a weak call is counted
    as a frame but adds nothing)."""
    c = min(max(score, 0.5), 1.0 - 1e-6)
    return math.log(c / (1.0 - c))


@dataclass(frozen=True)
class Confirmation:
    """The target, confirmed at time ``t`` (ground-station time of the deciding detection)."""

    t: float
    x: float
    y: float
    hits: int
    senders: tuple[int, ...]
    first_detection_t: float  #: frame time of the cluster's first detection
    #: frame time the position is the target's at (the cluster's confidence-weighted mean)
    seen_t: float = math.nan


@dataclass
class _Cluster:
    x: float
    y: float
    w: float
    #: detections it holds
    n_hits: int = 0
    #: distinct frames (sender, frame t to the ms), and those taken within the bank envelope
    frames: set[tuple[int, float]] = field(default_factory=set)
    level: set[tuple[int, float]] = field(default_factory=set)
    #: summed evidence of its calls, each capped (:meth:`TargetConfirmer.add`)
    evidence: float = 0.0
    senders: set[int] = field(default_factory=set)
    first_t: float = math.inf  #: frame time of its earliest detection
    last_t: float = -math.inf  #: and of its latest
    #: (frame t, x, y) of its latest MAX_PLACES hits
    places: list[tuple[float, float, float]] = field(default_factory=list)
    t: float = 0.0  #: confidence-weighted mean frame time, as x and y

    def add(self, x: float, y: float, conf: float, t: float, sender: int,
            banked: bool, evidence: float) -> None:
        """One detection more (``evidence``: its call's, capped); the cluster keeps sums
        and sets, not the detections, so a cluster hit for an hour costs each hit the same."""
        conf = max(conf, 1e-9)  # a zero-confidence detection still places the cluster
        w = self.w + conf
        self.x = (self.x * self.w + x * conf) / w
        self.y = (self.y * self.w + y * conf) / w
        self.t = (self.t * self.w + t * conf) / w
        self.w = w
        self.n_hits += 1
        frame = (sender, round(t, 3))
        self.frames.add(frame)
        if not banked:
            self.level.add(frame)
        self.evidence += evidence
        self.senders.add(sender)
        self.first_t, self.last_t = min(self.first_t, t), max(self.last_t, t)
        self.places.append((t, x, y))
        if len(self.places) > MAX_PLACES:
            del self.places[: len(self.places) - MAX_PLACES]


#: Detections a confirmer keeps (an hour of three cameras at 2 Hz is 21 600): beyond it the
#: older half goes. Each detection of the target's type scans the recent ones, so a flood
#: of them would otherwise make every later one slower, without end.
MAX_DETECTIONS = 100_000
#: Clusters a confirmer keeps (each far from the others is one): beyond it the stalest go.
MAX_CLUSTERS = 10_000
#: A cluster's latest detections that the same-vessel test of the type share looks at (a
#: cluster hit for 100 s at 2 Hz and still not confirmed has 200); it bounds that test's cost
#: per detection of another type nearby.
MAX_PLACES = 200


class TargetConfirmer:
    """Confirms the target from repeated, consistent detections of its type.

    Parameters
    ----------
    target_letter : str
        The target's type, "A".."G".
    radius_m : float
        Detections within this distance of a cluster's centre join it.
    min_hits : int
        Detections at distinct frame times needed in one cluster.
    min_evidence : float
        Summed :func:`call_evidence` of the cluster's detections needed, each call's
        counted up to half of it.
    max_age_s : float
        A cluster not hit for this long is forgotten (a moving false alarm).
    min_type_share : float
        Share of the target's type among all detections within ``radius_m`` of the cluster.
    min_margin : int
        How many more detections of the target's type than of all others together there
        must be within ``radius_m`` of the cluster. Successive frames of one vessel look
        alike, so a type confusion comes in runs: three of five is not enough.
    min_level_hits : int
        Distinct frames of the cluster that must have been taken within the detector's bank
        envelope (detections not marked ``banked``).
    same_vessel_m, vessel_speed_mps : float
        A detection of another type is counted against the cluster only if it lies within
        ``same_vessel_m`` + ``vessel_speed_mps`` × |Δt| of one of the cluster's detections
        (Δt between their frames): it could be the same vessel.
    """

    def __init__(self, target_letter: str = "E", radius_m: float = 50.0, min_hits: int = 3,
                 min_evidence: float = 2.0, max_age_s: float = 120.0,
                 min_type_share: float = 0.6, min_margin: int = 2,
                 min_level_hits: int = 1, same_vessel_m: float = 20.0,
                 vessel_speed_mps: float = 3.0) -> None:
        if target_letter not in CLASS_NAMES:
            raise ValueError(f"target type {target_letter!r} is not one of {CLASS_NAMES}")
        if min_hits < 1:
            raise ValueError("min_hits must be at least 1")
        if radius_m <= 0:
            raise ValueError("radius_m must be positive")
        if not 0.0 <= min_type_share <= 1.0:
            raise ValueError("min_type_share must be within [0, 1]")
        if min_margin < 0:
            raise ValueError("min_margin must be at least 0")
        if not 0 <= min_level_hits <= min_hits:
            raise ValueError("min_level_hits must be within [0, min_hits]")
        if same_vessel_m < 0 or vessel_speed_mps < 0:
            raise ValueError("same_vessel_m and vessel_speed_mps must be at least 0")
        self.same_vessel_m, self.vessel_speed_mps = same_vessel_m, vessel_speed_mps
        self.min_level_hits = min_level_hits
        self.min_type_share = min_type_share
        self.min_margin = min_margin
        self.target = CLASS_NAMES.index(target_letter)
        self.radius = radius_m
        self.min_hits = min_hits
        if min_evidence < 0:
            raise ValueError("min_evidence must be at least 0")
        self.min_evidence = min_evidence
        self.max_age_s = max_age_s
        self.clusters: list[_Cluster] = []
        #: every detection received, any type (the latest MAX_DETECTIONS at most)
        self.detections: list[wire.Detection] = []
        self.confirmed: Confirmation | None = None

    def add(self, msg: wire.Detection, t: float) -> Confirmation | None:
        """Take one detection (received at ground-station time ``t``); the confirmation once
        it happens (and on every later call), else None."""
        self.detections.append(msg)
        if len(self.detections) > MAX_DETECTIONS:
            del self.detections[: MAX_DETECTIONS // 2]
        if self.confirmed is not None:
            return self.confirmed
        if msg.vessel != self.target:
            return None
        self.clusters = [c for c in self.clusters if msg.t - c.last_t <= self.max_age_s]
        best = min(self.clusters, key=lambda c: math.hypot(c.x - msg.x, c.y - msg.y),
                   default=None)
        if best is None or math.hypot(best.x - msg.x, best.y - msg.y) > self.radius:
            best = _Cluster(msg.x, msg.y, 0.0)
            if len(self.clusters) >= MAX_CLUSTERS:
                self.clusters.sort(key=lambda c: c.last_t)
                del self.clusters[: MAX_CLUSTERS // 2]
            self.clusters.append(best)
        cap = self.min_evidence / 2  # no one call decides: two strong ones at least
        best.add(msg.x, msg.y, msg.confidence, msg.t, msg.sender, msg.banked,
                 min(call_evidence(msg.confidence), cap))
        if (len(best.frames) < self.min_hits or len(best.level) < self.min_level_hits
                or best.evidence < self.min_evidence):
            return None
        n_target, n_other = self.type_counts(best.x, best.y, best)  # a scan of every one
        if (n_target >= self.min_type_share * (n_target + n_other)
                and n_target - n_other >= self.min_margin):
            self.confirmed = Confirmation(
                t=t, x=best.x, y=best.y, hits=best.n_hits, senders=tuple(sorted(best.senders)),
                first_detection_t=best.first_t, seen_t=best.t)
        return self.confirmed

    def type_counts(self, x: float, y: float, cluster: _Cluster | None = None
                    ) -> tuple[int, int]:
        """Recent detections (at most ``max_age_s`` older than the one received last: in
        :meth:`add`, the one being added, so that one resent late is weighed among those of
        its own time) within the radius of (x, y): (of the target's type, of any other).
        With ``cluster``, one of another type counts only if it could be the same vessel as
        one of the cluster's detections (see the class)."""
        if not self.detections:
            return 0, 0
        t_new = self.detections[-1].t
        n_target = n_other = 0
        for m in self.detections:
            if t_new - m.t > self.max_age_s or math.hypot(m.x - x, m.y - y) > self.radius:
                continue
            if m.vessel == self.target:
                n_target += 1
            elif cluster is None or self._same_vessel(m, cluster):
                n_other += 1
        return n_target, n_other

    def _same_vessel(self, m: wire.Detection, cluster: _Cluster) -> bool:
        """Whether detection ``m`` could be of the vessel of one of ``cluster``'s."""
        return any(math.hypot(m.x - hx, m.y - hy)
                   <= self.same_vessel_m + self.vessel_speed_mps * abs(m.t - ht)
                   for ht, hx, hy in cluster.places)

    def type_share(self, x: float, y: float) -> float:
        """Share of the target's type among the recent detections within the radius of
        (x, y)."""
        n_target, n_other = self.type_counts(x, y)
        return n_target / (n_target + n_other) if n_target + n_other else 0.0


class TargetWatch:
    """The target within the current search: a :class:`TargetConfirmer` per search and the
    broadcasts of its confirmation.

    Before the first search nothing is confirmed (a fleet loitering is not searching). A
    search counts only the detections of frames taken from its start, by each vehicle's
    own clock: copies of earlier frames still arrive (resent, or late), and are the last
    search's.

    Parameters
    ----------
    target_letter : the target's type, "A".."G".
    shared_clock : the station's time and the vehicles' frame times are one clock (SITL:
        the world's; the station's time is the last tick it heard, so a frame can be a
        little later): a confirmation is then not earlier than the detection that makes it.
    repeats, every_s : ``TARGET_CONFIRMED`` is broadcast ``repeats`` times ``every_s``
        apart (no acknowledgement: the radio may lose one).
    """

    def __init__(self, target_letter: str, shared_clock: bool = True, repeats: int = 3,
                 every_s: float = 2.0) -> None:
        self.target_letter = target_letter
        self.shared_clock = shared_clock
        self.repeats, self.every_s = repeats, every_s
        self.confirmer = TargetConfirmer(target_letter)
        self.confirmation: Confirmation | None = None
        self.searching = False  #: a search was asked for: detections count
        #: per vehicle, the search's start by its own clock: its frames from then on count
        self._from: dict[int, float] = {}
        self._sent = 0
        self._last = -math.inf

    def new_search(self, starts: dict[int, float]) -> None:
        """A search begins; ``starts``: its start by each vehicle's clock (a vehicle not in
        it has every frame counted)."""
        self.searching = True
        self._from = starts
        self.confirmer = TargetConfirmer(self.target_letter)
        self.confirmation = None
        self._sent = 0

    def add(self, msg: wire.Detection, t: float) -> Confirmation | None:
        """Take a detection (a copy received once) at station time ``t``; the confirmation
        it makes, the first time, else None."""
        if not self.searching or msg.t < self._from.get(msg.sender, -math.inf):
            return None
        c = self.confirmer.add(msg, max(t, msg.t) if self.shared_clock else t)
        if c is None or self.confirmation is not None:
            return None
        self.confirmation = c
        return c

    def due(self, t: float) -> Confirmation | None:
        """The confirmation to broadcast at ``t`` (None: nothing due)."""
        c = self.confirmation
        if c is None or self._sent >= self.repeats or t - self._last < self.every_s:
            return None
        self._sent += 1
        self._last = t
        return c
