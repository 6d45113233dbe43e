"""Forged RangeSets against a flying fixed-wing: its control tick, clean and flooded.

The issue's measure of the mesh's bounded state: one in-process world (the default
scenario's informed fleet, the real companions, localization on their mesh), flown first
clean and then, in the same run, with every fixed-wing hearing each second ``--messages``
forged ``RangeSet`` s that name ``--ids`` ids in all (from forged senders, some claiming a
range to the fixed-wing itself, stamped at its own time). Each fixed-wing's control tick --
``FixedWingCompanion.step``, which polls the mesh and localizes once a second -- is timed;
the script prints p50/p99/max of both phases and the ratio of the p99s (the acceptance:
at most 2), then a JSON line.

    .venv/bin/python bench/mesh_flood.py               # 2 000 forged ids, 30 s each phase
    .venv/bin/python bench/mesh_flood.py --ids 500 --seconds 20
    .venv/bin/python bench/mesh_flood.py --no-roster    # the range book's caps alone
    .venv/bin/python bench/mesh_flood.py --spoof        # posing as the real relays
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.scenario import default_scenario  # noqa: E402
from companion import wire  # noqa: E402
from companion.vehicle import load_vehicle_config  # noqa: E402
from sitl.missions.mission import build_world, fixed_wings_of  # noqa: E402
from sitl.radio.radio_bus import _ENC, _Frame  # noqa: E402


def forged_sets(n_ids: int, n_msgs: int, owner: int, t: float, seq0: int,
                senders: list[int] | None = None) -> list[wire.RangeSet]:
    """``n_msgs`` RangeSets from forged senders (or posing as ``senders``, real ids) naming
    ``n_ids`` forged peers in all; every fourth also claims a range to ``owner`` (so the
    forgery is one hop from it)."""
    per = min(127, -(-n_ids // n_msgs))
    out = []
    for k in range(n_msgs):
        sender = senders[k % len(senders)] if senders else 5_000 + k
        peers = [10_000 + (k * per + i) % n_ids for i in range(per)]
        if k % 4 == 0:
            peers[0] = owner
        peers = list(dict.fromkeys(peers))
        out.append(wire.RangeSet(sender=sender, seq=(seq0 + k) | 0x8000_0000, t=t, z=50.0,
                                 peers=peers, ranges=[400.0 + i for i in range(len(peers))]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ids", type=int, default=2000, help="forged ids named in all")
    ap.add_argument("--messages", type=int, default=16, help="forged RangeSets a second")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated s per phase")
    ap.add_argument("--warmup", type=float, default=15.0, help="simulated s before timing")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-roster", action="store_true",
                    help="the nodes take any id (the range book's own caps alone)")
    ap.add_argument("--spoof", action="store_true",
                    help="the forged RangeSets pose as the real relays (their ids and keys)")
    a = ap.parse_args(argv)

    s = default_scenario()
    world, _station = build_world(s, load_vehicle_config(None), a.seed,
                                  fixed_wings_of(s, "informed"))
    if a.no_roster:
        for agent in world.agents.values():
            agent.mesh.node.roster = None
        world.base.roster = None
    spoofed = sorted(world.relay_ids) if a.spoof else None
    times: dict[str, list[float]] = {"clean": [], "flood": []}
    phase = {"name": ""}

    for agent in world.fixed_wings:
        comp = agent.companion
        inner = comp.step

        def timed(*args, _inner=inner, **kw):
            t0 = time.perf_counter()
            try:
                return _inner(*args, **kw)
            finally:
                if phase["name"]:
                    times[phase["name"]].append(time.perf_counter() - t0)

        comp.step = timed  # type: ignore[method-assign]

    def run(seconds: float, flood: bool) -> None:
        t_end = world.clock.now() + seconds
        next_flood = world.clock.now()
        seq = 0
        while world.clock.now() < t_end:
            t = world.clock.now()
            if flood and t >= next_flood:
                next_flood = t + 1.0
                for agent in world.fixed_wings:
                    inbox = world.hub.nodes[agent.node_id]._inbox
                    for m in forged_sets(a.ids, a.messages, agent.node_id, t, seq, spoofed):
                        frame = _ENC.encode(_Frame(m.sender, t, [agent.node_id], wire.encode(m)))
                        inbox.append((wire.key_for(m), frame))
                seq += a.messages
            world.step()

    run(a.warmup, False)
    phase["name"] = "clean"
    run(a.seconds, False)
    phase["name"] = "flood"
    run(a.seconds, True)
    phase["name"] = ""

    def q(v: list[float], p: float) -> float:
        return float(np.percentile(np.asarray(v) * 1e3, p)) if v else float("nan")

    out = {"ids": a.ids, "messages_per_s": a.messages, "seconds": a.seconds,
           "roster": not a.no_roster, "spoof": a.spoof}
    print(f"{'phase':6s} {'ticks':>6s} {'p50 ms':>8s} {'p99 ms':>8s} {'max ms':>8s}")
    for name, v in times.items():
        out[name] = {"ticks": len(v), "p50_ms": q(v, 50), "p99_ms": q(v, 99),
                     "max_ms": q(v, 100)}
        print(f"{name:6s} {len(v):6d} {q(v, 50):8.3f} {q(v, 99):8.3f} {q(v, 100):8.3f}")
    ratio = out["flood"]["p99_ms"] / out["clean"]["p99_ms"]
    out["p99_ratio"] = ratio
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    book = world.fixed_wings[0].mesh.book
    out["book"] = {"agents": len(book.agents()), "pairs": len(book._slot),
                   "dropped": dict(book.dropped)}
    out["node_drops"] = dict(world.fixed_wings[0].mesh.node.drops.counts)
    print(f"p99 flooded / clean: {ratio:.2f} (target <= 2); peak RSS "
          f"{out['peak_rss_mib']:.0f} MiB; book of {world.fixed_wings[0].name}: "
          f"{out['book']}; its node dropped {out['node_drops']}")
    print(json.dumps(out))
    world.close()
    return 0 if ratio <= 2.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
