"""Benchmark: groundstation.mtsp vs OR-Tools routing with a global span cost (MinMax mTSP).

Seeded instances of 20, 40 and 60 uniform points in a 2 km x 1 km half-zone, 2 and 3 vehicles
starting at given positions, open routes. OR-Tools (a dev dependency) gets the same integer
distances (mm), a dummy free end node, arc cost = distance, a "distance" dimension with
SetGlobalSpanCostCoefficient(100), PATH_CHEAPEST_ARC + GUIDED_LOCAL_SEARCH and a time limit
(10 s by default). Both results are scored by the same longest-route metric.

Prints a table and, as its last line, one JSON object with the medians over the instances:
``makespan_ratio_vs_ortools`` (ours / OR-Tools, lower is better) and
``time_ratio_vs_ortools`` (our solve time / OR-Tools solve time).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.mtsp import route_lengths, solve_minmax_mtsp  # noqa: E402


def instance(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1000 * n + 10 * m + seed)
    pts = np.column_stack([rng.uniform(-1000, 1000, n), rng.uniform(100, 1100, n)])
    starts = np.column_stack([rng.uniform(-100, 100, m), rng.uniform(0, 100, m)])
    return pts, starts


def solve_ortools(points: np.ndarray, starts: np.ndarray, time_limit_s: float) -> list[list[int]]:
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n, m = len(points), len(starts)
    allp = np.vstack([points, starts])
    d = np.rint(1000 * np.linalg.norm(allp[:, None] - allp[None], axis=-1)).astype(np.int64)
    end = n + m
    size = n + m + 1
    big = int(d.max()) * 10 + 1
    full = np.zeros((size, size), np.int64)
    full[: n + m, : n + m] = d
    full[end, :] = big
    full[:, end] = 0
    full[n:n + m, n:n + m] = big       # no start-to-start hops
    mat = full.tolist()
    manager = pywrapcp.RoutingIndexManager(size, m, list(range(n, n + m)), [end] * m)
    routing = pywrapcp.RoutingModel(manager)

    def cost(i: int, j: int) -> int:
        return mat[manager.IndexToNode(i)][manager.IndexToNode(j)]

    cb = routing.RegisterTransitCallback(cost)
    routing.SetArcCostEvaluatorOfAllVehicles(cb)
    routing.AddDimension(cb, 0, int(full.sum()) + 1, True, "distance")
    routing.GetDimensionOrDie("distance").SetGlobalSpanCostCoefficient(100)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(int(1000 * time_limit_s))
    sol = routing.SolveWithParameters(params)
    if sol is None:
        raise RuntimeError("OR-Tools found no solution")
    routes = []
    for k in range(m):
        idx = routing.Start(k)
        r = []
        while not routing.IsEnd(idx):
            node = manager.IndexToNode(idx)
            if node < n:
                r.append(node)
            idx = sol.Value(routing.NextVar(idx))
        routes.append(r)
    return routes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 60])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--seeds", type=int, default=2, help="instances per (size, vehicles)")
    ap.add_argument("--ortools-time", type=float, default=10.0, help="OR-Tools limit [s]")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'n':>3} {'m':>2} {'seed':>4} {'ours [m]':>10} {'OR-Tools [m]':>12} "
          f"{'ratio':>6} {'ours [s]':>9} {'OR-T [s]':>9} {'t ratio':>8}")
    for n in args.sizes:
        for m in args.vehicles:
            for seed in range(args.seeds):
                pts, st = instance(n, m, seed)
                t0 = time.perf_counter()
                ours = solve_minmax_mtsp(pts, st, np.random.default_rng(seed))
                t_ours = time.perf_counter() - t0
                t0 = time.perf_counter()
                ref_routes = solve_ortools(pts, st, args.ortools_time)
                t_ref = time.perf_counter() - t0
                ref = float(route_lengths(pts, st, ref_routes).max())
                assert sorted(v for r in ours.routes for v in r) == list(range(n))
                rows.append((ours.makespan / ref, t_ours / t_ref))
                print(f"{n:3d} {m:2d} {seed:4d} {ours.makespan:10.1f} {ref:12.1f} "
                      f"{ours.makespan / ref:6.3f} {t_ours:9.3f} {t_ref:9.3f} "
                      f"{t_ours / t_ref:8.3f}", flush=True)
    mk = statistics.median(r[0] for r in rows)
    tr = statistics.median(r[1] for r in rows)
    print(f"median makespan ratio {mk:.4f} (target <= 1.01), median time ratio {tr:.4f} "
          f"(target <= 0.1), worst makespan ratio {max(r[0] for r in rows):.4f}")
    print(json.dumps({"makespan_ratio_vs_ortools": round(mk, 4),
                      "time_ratio_vs_ortools": round(tr, 4),
                      "worst_makespan_ratio": round(max(r[0] for r in rows), 4),
                      "instances": len(rows), "ortools_time_limit_s": args.ortools_time}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
