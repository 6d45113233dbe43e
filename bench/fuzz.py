"""The long fuzz run of every receive path (:mod:`albatross.fuzz`, :func:`sitl.fuzz.all_targets`).

Each path gets ``--inputs`` inputs (default 10^6: random bytes, mutated valid encodings,
in-range messages with NaN/inf/extreme fields and forged ids, valid ones), and the table
says per path: inputs, accepted, rejected, crashed, the slowest call [ms of wall time],
the most CPU one call used [ms; the wall time on a shared machine includes waiting for a
core] and the peak RSS
of the process so far [MiB] (one process runs every path: the column only grows). The
issue's acceptance: 0 crashed, no call over 50 ms. Each receiver's start-up heap is frozen
out of the cyclic collector (``gc.freeze``; ``--no-gc-freeze`` leaves it in: its full
collections then add 100-300 ms pauses to a few feeds of the world-based paths).
Progress goes to stderr every 10^5 inputs; the last line is JSON (with the first crashes'
inputs and tracebacks).

    .venv/bin/python bench/fuzz.py                              # every path, 10^6 each
    .venv/bin/python bench/fuzz.py --inputs 20000 --paths 'wire.*,station.*'
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import gc
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.fuzz import PathStats, fuzz_target  # noqa: E402
from sitl.fuzz import all_targets  # noqa: E402


def _frozen(setup):  # type: ignore[no-untyped-def]
    def wrapped():  # type: ignore[no-untyped-def]
        gc.unfreeze()
        feed = setup()
        gc.collect()
        gc.freeze()
        return feed
    return wrapped


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inputs", type=int, default=1_000_000, help="inputs per path")
    ap.add_argument("--paths", default="*",
                    help="comma-separated globs of path names (default: every path)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--list", action="store_true", help="print the path names and exit")
    ap.add_argument("--no-gc-freeze", action="store_true",
                    help="leave the receiver's start-up heap to the cyclic collector")
    a = ap.parse_args(argv)
    if a.inputs < 1:
        ap.error(f"--inputs {a.inputs}: at least 1")
    globs = [g.strip() for g in a.paths.split(",") if g.strip()]
    targets = [t for t in all_targets() if any(fnmatch.fnmatch(t.name, g) for g in globs)]
    if a.list:
        print("\n".join(t.name for t in targets))
        return 0
    if not targets:
        ap.error(f"--paths {a.paths!r} matches no path (see --list)")
    if not a.no_gc_freeze:
        # A receiver built as in flight (a whole in-process world for the companions') is
        # hundreds of thousands of long-lived objects; a full collection walks them all,
        # 100-300 ms in the middle of some feed, which is the collector's pause, not the
        # path's. Frozen after set-up (as a long-running process does after start-up),
        # the collector walks only what the feeds make.
        targets = [dataclasses.replace(t, setup=_frozen(t.setup)) for t in targets]

    def progress(st: PathStats) -> None:
        print(f"  {st.name}: {st.inputs} inputs, {st.crashed} crashed, slowest "
              f"{st.slowest_s * 1e3:.1f} ms, {st.wall_s:.0f} s", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    rows = []
    print(PathStats.header(), flush=True)
    for target in targets:
        print(f"{target.name} ...", file=sys.stderr, flush=True)
        st = fuzz_target(target, a.inputs, a.seed, progress=progress)
        rows.append(st)
        print(st.row(), flush=True)
        for kind, data, tb in st.crashes:
            print(f"    crash ({kind}): {data} -> {tb}", flush=True)
    crashed = sum(r.crashed for r in rows)
    over = [r.name for r in rows if r.slowest_s > 0.050]
    over_cpu = [r.name for r in rows if r.slowest_cpu_s > 0.050]
    print(f"{len(rows)} paths, {sum(r.inputs for r in rows)} inputs, {crashed} crashed; "
          f"calls over 50 ms (wall) on: {', '.join(over) or 'none'}; "
          f"over 50 ms of CPU on: {', '.join(over_cpu) or 'none'}; "
          f"peak RSS {max(r.peak_rss_mib for r in rows):.0f} MiB; "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    print(json.dumps({
        "inputs_per_path": a.inputs, "seed": a.seed,
        "paths": [{"name": r.name, "inputs": r.inputs, "accepted": r.accepted,
                   "rejected": r.rejected, "crashed": r.crashed,
                   "slowest_ms": round(r.slowest_s * 1e3, 3), "slowest_kind": r.slowest_kind,
                   "slowest_cpu_ms": round(r.slowest_cpu_s * 1e3, 3),
                   "wall_s": round(r.wall_s, 1), "peak_rss_mib": round(r.peak_rss_mib, 1),
                   "by_kind": r.by_kind, "crashes": r.crashes} for r in rows],
        "crashed": crashed, "over_50ms": over, "over_50ms_cpu": over_cpu}))
    return 1 if crashed else 0


if __name__ == "__main__":
    raise SystemExit(main())
