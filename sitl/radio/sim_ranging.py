"""SITL RF ranging: every pair within ~1200 m measures its distance at 1 Hz.

Paper section II-C / SPEC section 6. One :class:`SimRanging` per simulation
draws, at every tick ``k / rate_hz``, one measurement per pair of agents within
``max_range_m`` from the truth positions:

.. math:: \\tilde d_{ij} = d_{ij}\\,(1 + \\epsilon),\\quad \\epsilon \\sim \\mathcal{N}(0, s^2),
          \\ s = 0.01

optionally replaced, with probability ``outlier_prob``, by a gross outlier
:math:`d_{ij}(1 + u),\\ u \\sim U(0.1, 1)` (multipath makes ranges long). Both ends
of a pair receive the same measurement (two-way ranging), through the
:class:`~companion.ranging.RangeSource` of each agent (:meth:`SimRanging.source`).
Ticks are generated lazily when a source is read, from the truth positions at that
moment; in lockstep every companion reads each step, so that is the tick's step.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from companion.ranging import RangeMeasurement

__all__ = ["SimRanging", "SimRangeSource"]


@lru_cache(maxsize=8)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


class SimRanging:
    """Truth-fed range generator shared by all agents of a simulation.

    Parameters
    ----------
    positions : callable
        ``positions() -> {agent_id: (x, y, z)}`` truth positions now [m].
    rng : numpy.random.Generator
        Source of the ranging noise.
    max_range_m, rate_hz, rel_std, outlier_prob : float
        Sensor model (defaults: 1200 m, 1 Hz, 1 %, no outliers).
    t0 : float
        Time of the first tick.
    """

    def __init__(
        self,
        positions: Callable[[], Mapping[int, ArrayLike]],
        rng: np.random.Generator,
        *,
        max_range_m: float = 1200.0,
        rate_hz: float = 1.0,
        rel_std: float = 0.01,
        outlier_prob: float = 0.0,
        t0: float = 0.0,
    ):
        if rate_hz <= 0 or max_range_m <= 0 or rel_std < 0 or not 0 <= outlier_prob <= 1:
            raise ValueError("bad ranging parameters")
        self.positions = positions
        self.rng = rng
        self.max_range_m = max_range_m
        self.rate_hz = rate_hz
        self.rel_std = rel_std
        self.outlier_prob = outlier_prob
        self._next_tick = 0
        self._t0 = t0
        self._queues: dict[int, list[RangeMeasurement]] = {}

    def source(self, agent_id: int) -> SimRangeSource:
        """The :class:`~companion.ranging.RangeSource` of one agent."""
        self._queues.setdefault(agent_id, [])
        return SimRangeSource(self, agent_id)

    def measure(self, t: float) -> list[RangeMeasurement]:
        """One tick: a measurement per pair in range, from truth now (a < b)."""
        pos = self.positions()
        ids = sorted(pos)
        n = len(ids)
        if n < 2:
            return []
        xyz = np.asarray([pos[i] for i in ids], dtype=float).reshape(n, -1)
        # Every pair p < q in the order of the double loop over ids; the distance as
        # norm(xyz[p] - xyz[q]) computes it (the square root of a dot product).
        P, Q = _pairs(n)
        diff = xyz[P] - xyz[Q]
        dist = np.sqrt([v.dot(v) for v in diff])
        near = np.flatnonzero(~(dist > self.max_range_m))
        d = dist[near].tolist()
        a = [ids[k] for k in P[near].tolist()]
        b = [ids[k] for k in Q[near].tolist()]
        s = self.rel_std
        if not self.outlier_prob:
            # One normal draw per pair in range, in pair order: the same stream as
            # drawing them one by one.
            eps = (self.rng.standard_normal(len(d)) * s).tolist()
        else:
            eps = []
            for _ in d:
                e = self.rng.standard_normal() * s
                if self.rng.random() < self.outlier_prob:
                    e = self.rng.uniform(0.1, 1.0)
                eps.append(e)
        out: list[RangeMeasurement] = []
        for ai, bi, di, e in zip(a, b, d, eps, strict=True):
            r = max(0.0, di * (1.0 + e))
            out.append(RangeMeasurement(t, ai, bi, r, s * r))
        return out

    def advance(self, t: float) -> None:
        """Generate every tick up to time ``t`` not generated yet."""
        while True:
            t_tick = self._t0 + self._next_tick / self.rate_hz
            if t_tick > t + 1e-9:
                return
            self._next_tick += 1
            for m in self.measure(t_tick):
                for me, peer in ((m.a, m.b), (m.b, m.a)):
                    q = self._queues.get(me)
                    if q is not None:
                        q.append(RangeMeasurement(m.t, me, peer, m.range_m, m.std_m))

    def _take(self, agent_id: int, t: float) -> list[RangeMeasurement]:
        self.advance(t)
        q = self._queues[agent_id]
        self._queues[agent_id] = []
        return q


class SimRangeSource:
    """One agent's view of :class:`SimRanging` (satisfies ``RangeSource``)."""

    def __init__(self, world: SimRanging, agent_id: int):
        self.world = world
        self.agent_id = agent_id

    def read(self, t: float) -> list[RangeMeasurement]:
        return self.world._take(self.agent_id, t)

