"""A seeded fuzzer for the project's receive paths: no input may crash a receiver.

A *receive path* is everything a process does with bytes (or a decoded message) that arrived
from outside: decoding, validation and the handler that acts on the result. Each path is a
:class:`Target`: a factory for a fresh receiver (a real station, companion, shim or world
object, set up as in flight) and the valid inputs it is fed mutations of. The runner feeds it
inputs from four generators and sorts every call's outcome:

* ``accepted``: the feed returned True (the receiver acted on it);
* ``rejected``: the feed returned False (dropped, with the receiver's own log line);
* ``crashed``: the feed raised anything at all. A receive path is total when this stays 0.

Generators (drawn in turn, all from one :class:`random.Random`):

* ``random``: random bytes of random length;
* ``mutated``: a valid encoding with bit flips, byte overwrites, insertions, deletions,
  truncation, splices of two encodings and repeated runs;
* ``structured``: the target's own in-range messages with NaN, inf, huge, negative or
  wrong-typed fields and forged sender ids (``Target.structured``);
* ``valid``: a seed as it is, so that the accepted count shows the path still works.

The module has no project imports: targets live beside the code they exercise
(``sitl.fuzz``), the short seeded run is in the test suite and the long one is
``bench/fuzz.py``.
"""

from __future__ import annotations

import logging
import math
import random
import resource
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

__all__ = ["Target", "PathStats", "mutate", "random_bytes", "fuzz_target", "EXTREMES"]

#: Feed function: takes one input, returns True (accepted) or False (rejected). Anything
#: it raises is a crash of the receive path.
Feed = Callable[[object], bool]

#: Field values that break naive numeric code: non-finite, huge, tiny, negative, off-by-one.
EXTREMES: tuple[object, ...] = (
    math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-320, -0.0, 0, -1, 2**31, -(2**31) - 1,
    2**63, 2**64 + 1, 10**30, "", "x" * 300, None, True, [], {}, b"\xff",
)


@dataclass(frozen=True)
class Target:
    """One receive path.

    Attributes
    ----------
    name : str
        Short dotted name printed in the report (``wire.decode``, ``station.on_message``).
    setup : callable
        Builds a fresh receiver and returns its feed function. Called once per run, and
        again every ``reset_every`` inputs so that state a path keeps (tables, queues) is
        exercised but a long run measures the path, not a million-entry table it built.
    seeds : callable
        ``seeds(rng)`` -> a list of valid inputs (bytes, or whatever the feed takes) to
        mutate; bytes seeds are mutated byte-wise, others are passed to ``structured`` only.
    structured : callable, optional
        ``structured(rng)`` -> one in-range input with extreme fields or forged ids.
    reset_every : int
        Inputs between fresh receivers (0: never).
    """

    name: str
    setup: Callable[[], Feed]
    seeds: Callable[[random.Random], Sequence[object]]
    structured: Callable[[random.Random], object] | None = None
    reset_every: int = 100_000


@dataclass
class PathStats:
    """What a run of one target found."""

    name: str
    inputs: int = 0
    accepted: int = 0
    rejected: int = 0
    crashed: int = 0
    slowest_s: float = 0.0  #: the slowest call's wall time
    slowest_kind: str = ""
    #: the most CPU time one call used (this thread's): on a shared machine the wall time
    #: of a call includes waiting for a core, its CPU time is the path's own cost
    slowest_cpu_s: float = 0.0
    wall_s: float = 0.0
    peak_rss_mib: float = 0.0
    #: The first few crashes: (generator, input repr, traceback's last lines).
    crashes: list[tuple[str, str, str]] = field(default_factory=list)
    by_kind: dict[str, int] = field(default_factory=dict)

    def row(self) -> str:
        return (f"{self.name:32s} {self.inputs:9d} {self.accepted:9d} {self.rejected:9d} "
                f"{self.crashed:7d} {self.slowest_s * 1e3:9.2f} {self.slowest_cpu_s * 1e3:9.2f} "
                f"{self.peak_rss_mib:8.0f}")

    @staticmethod
    def header() -> str:
        return (f"{'path':32s} {'inputs':>9s} {'accepted':>9s} {'rejected':>9s} "
                f"{'crashed':>7s} {'max ms':>9s} {'max CPU':>9s} {'RSS MiB':>8s}")


def random_bytes(rng: random.Random, max_len: int = 512) -> bytes:
    """Random bytes, short lengths more often than long ones (headers are where parsers
    branch)."""
    n = min(max_len, int(rng.expovariate(1 / 24)))
    return rng.randbytes(n)


def mutate(rng: random.Random, data: bytes, other: bytes | None = None) -> bytes:
    """One to four random edits of ``data`` (flip, overwrite, insert, delete, truncate,
    splice with ``other``, repeat a run)."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        n = len(b)
        if op == 0 and n:
            i = rng.randrange(n)
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            i = rng.randrange(n)
            b[i] = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
        elif op == 2:
            i = rng.randint(0, n)
            b[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 3 and n:
            i = rng.randrange(n)
            del b[i:i + rng.randint(1, 8)]
        elif op == 4 and n:
            del b[rng.randrange(n):]
        elif op == 5 and other:
            i, j = rng.randint(0, n), rng.randint(0, len(other))
            b = b[:i] + bytearray(other[j:])
        elif op == 6 and n:
            i = rng.randrange(n)
            j = min(n, i + rng.randint(1, 16))
            b[j:j] = b[i:j] * rng.randint(1, 8)
    return bytes(b)


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def fuzz_target(target: Target, n_inputs: int, seed: int = 0, *,
                progress: Callable[[PathStats], None] | None = None,
                keep_crashes: int = 5) -> PathStats:
    """Feed ``n_inputs`` generated inputs to ``target`` and count the outcomes.

    Logging is silenced below CRITICAL for the run: the receivers' rate-limited rejection
    lines are part of the path (they run), but a million of them would drown the report.
    """
    rng = random.Random(f"{target.name}:{seed}")
    stats = PathStats(target.name)
    seeds = list(target.seeds(rng))
    byte_seeds = [s for s in seeds if isinstance(s, bytes | bytearray)]
    kinds = ["random", "mutated", "structured", "valid"]
    weights = [2, 5, 3 if target.structured else 0, 1 if seeds else 0]
    if not byte_seeds:
        weights[1] = 0
    previous = logging.root.manager.disable
    logging.disable(logging.ERROR)
    feed = target.setup()
    t_start = time.perf_counter()
    try:
        for i in range(n_inputs):
            if target.reset_every and i and i % target.reset_every == 0:
                feed = target.setup()
            kind = rng.choices(kinds, weights)[0]
            if kind == "random":
                data: object = random_bytes(rng)
            elif kind == "mutated":
                data = mutate(rng, rng.choice(byte_seeds), rng.choice(byte_seeds))
            elif kind == "structured":
                assert target.structured is not None
                data = target.structured(rng)
            else:
                data = rng.choice(seeds)
            stats.by_kind[kind] = stats.by_kind.get(kind, 0) + 1
            c0 = time.thread_time()
            t0 = time.perf_counter()
            crashed = False
            try:
                ok = feed(data)
            except Exception:  # noqa: BLE001 - counting every crash is the point
                crashed, ok = True, False
                stats.crashed += 1
                if len(stats.crashes) < keep_crashes:
                    tb = traceback.format_exc().strip().splitlines()[-3:]
                    stats.crashes.append((kind, repr(data)[:200], " | ".join(tb)))
            dt = time.perf_counter() - t0
            stats.slowest_cpu_s = max(stats.slowest_cpu_s, time.thread_time() - c0)
            if ok:
                stats.accepted += 1
            elif not crashed:
                stats.rejected += 1
            if dt > stats.slowest_s:
                stats.slowest_s, stats.slowest_kind = dt, kind
            stats.inputs += 1
            if progress is not None and (i + 1) % 100_000 == 0:
                stats.wall_s = time.perf_counter() - t_start
                progress(stats)
    finally:
        logging.disable(previous)
    stats.wall_s = time.perf_counter() - t_start
    stats.peak_rss_mib = _peak_rss_mib()
    return stats
