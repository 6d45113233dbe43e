"""Fillet switching with and without the companion's turn lead, on a whole coverage plan.

Peer: Beard & McLain's Algorithm 6 as printed, switching into and out of each fillet at its
half-planes (``path.turn_lead_s = 0``), flown in the same run. One JSBSim fixed-wing (fw1 of
the default scenario) flies its parallel-lines plan (both halves, 40 deg turns, R = 76 m)
on 2 m-noise position fixes, once per lead; the truth track is scored against the planned
fillet path.

    .venv/bin/python bench/turn_lead.py [--lead-s 0.65] [--vehicle fw1]

Prints, per lead, the flown time against the plan's length / speed, the largest excursion
outside a fillet circle and the cross-track error on the lanes; last line JSON with
``flown_over_plan`` and ``turn_overshoot_max_m`` per lead and their ratios (lead / peer).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import msgspec

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from albatross.nodes import node_ids  # noqa: E402
from albatross.scenario import default_scenario  # noqa: E402
from companion import wire  # noqa: E402
from companion.plan_follower import PlanAssembler  # noqa: E402
from companion.vehicle import load_vehicle_config  # noqa: E402
from groundstation.planner import make_plan  # noqa: E402
from groundstation.station import plan_messages  # noqa: E402
from sitl.missions.single_aircraft import fly_inprocess  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lead-s", type=float, default=None,
                    help="turn lead to compare with none (default: the vehicle config's)")
    ap.add_argument("--vehicle", default="fw1", help="fixed-wing of the plan to fly")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    s = default_scenario()
    base = load_vehicle_config()
    lead = base.path.turn_lead_s if args.lead_s is None else args.lead_s
    if lead <= 0:
        raise SystemExit("--lead-s must be positive: it is compared with no lead")
    plan = make_plan(s, "parallel")
    # The mission fw's companion assembles from the ground station's plan messages.
    nid = node_ids(s)[args.vehicle]
    fw = s.fixed_wing
    halves = plan_messages(plan, node_ids(s), 1, fw.altitude_m, fw.speed_mps)[nid]
    assembler = PlanAssembler(nid, fw.min_turn_radius)
    mission = None
    for h in halves:
        mission = assembler.add(wire.Plan(sender=0, seq=0, t=0.0, **h)) or mission
    assert mission is not None
    vp = next(p for p in plan.vehicles if p.id == args.vehicle)
    plan_s = vp.length(s.fixed_wing.min_turn_radius) / s.fixed_wing.speed_mps
    print(f"{args.vehicle}: parallel plan {plan_s:.1f} s at {s.fixed_wing.speed_mps:g} m/s, "
          f"R {s.fixed_wing.min_turn_radius:.0f} m ({s.fixed_wing.bank_limit_deg:g} deg)")
    out: dict[str, dict[str, float]] = {}
    for name, lead_s in (("no_lead", 0.0), ("lead", lead)):
        v = msgspec.structs.replace(base, path=msgspec.structs.replace(base.path,
                                                                       turn_lead_s=lead_s))
        r = fly_inprocess(mission, v, seed=args.seed, fix_sigma_m=2.0)
        t = r.column("t")
        m = r.metrics
        assert m is not None
        flown = float(t[-1] - t[0])
        out[name] = {"turn_lead_s": lead_s, "flown_s": flown, "flown_over_plan": flown / plan_s,
                     "turn_overshoot_max_m": m.turn_overshoot_max_m,
                     "cross_track_rms_m": m.cross_track_rms_m,
                     "cross_track_max_m": m.cross_track_max_m}
        print(f"  lead {lead_s:.2f} s: flown {flown:.1f} s ({flown / plan_s:.3f} x plan), "
              f"overshoot {m.turn_overshoot_max_m:.1f} m, cross-track rms "
              f"{m.cross_track_rms_m:.1f} m, max {m.cross_track_max_m:.1f} m")
    res = {"plan_s": plan_s, **out,
           "flown_ratio": out["lead"]["flown_s"] / out["no_lead"]["flown_s"],
           "overshoot_ratio": (out["lead"]["turn_overshoot_max_m"]
                               / max(out["no_lead"]["turn_overshoot_max_m"], 1e-9))}
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
