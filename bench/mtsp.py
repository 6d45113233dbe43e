"""Benchmark: groundstation.mtsp vs OR-Tools (MinMax mTSP); groundstation.latency vs the optimum.

Seeded instances of 20, 40 and 60 uniform points in a 2 km x 1 km half-zone, 2 and 3 vehicles
starting at given positions, open routes. OR-Tools (a dev dependency) gets the same integer
distances (mm), a dummy free end node, arc cost = distance, a "distance" dimension with
SetGlobalSpanCostCoefficient(100), PATH_CHEAPEST_ARC + GUIDED_LOCAL_SEARCH and a time limit
(10 s by default). Both results are scored by the same longest-route metric.

The expected-time objective (``groundstation.latency.solve_latency``: Σ p_i t_i, the
informed plan's ``objective = "expected"``) is compared with its exact optimum by enumeration
(``enumerate_latency``) on small seeded instances (2 vehicles, 5-8 points in the same
half-zone, probabilities drawn from a flat Dirichlet), and the MinMax routes are scored on the
same measure (what ordering by the paper's objective costs in expected time).

Prints the tables and, as its last line, one JSON object with the medians over the instances:
``makespan_ratio_vs_ortools`` (ours / OR-Tools, lower is better),
``time_ratio_vs_ortools`` (our solve time / OR-Tools solve time), and for the expected
time ``expected_ratio_vs_optimum`` (heuristic / optimum, ≥ 1) and
``makespan_routes_expected_ratio`` (MinMax routes / optimum).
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

from groundstation.latency import enumerate_latency, latency_cost, solve_latency  # noqa: E402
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


def expected_time(sizes: list[int], seeds: int) -> dict:
    """The expected-time heuristic and the MinMax routes against the enumerated optimum."""
    rows = []
    print(f"{'n':>3} {'m':>2} {'seed':>4} {'heur. [m]':>10} {'optimum [m]':>11} {'ratio':>7} "
          f"{'MinMax':>7} {'heur. [s]':>9} {'enum. [s]':>9}")
    for n in sizes:
        for seed in range(seeds):
            pts, st = instance(n, 2, seed)
            w = np.random.default_rng([n, seed]).dirichlet(np.ones(n))
            t0 = time.perf_counter()
            ours = solve_latency(pts, st, w, np.random.default_rng(seed))
            t_ours = time.perf_counter() - t0
            t0 = time.perf_counter()
            best = enumerate_latency(pts, st, w)
            t_enum = time.perf_counter() - t0
            mk = latency_cost(pts, st, w, solve_minmax_mtsp(pts, st,
                                                             np.random.default_rng(seed)).routes)[0]
            rows.append((ours.expected / best.expected, mk / best.expected))
            print(f"{n:3d} {2:2d} {seed:4d} {ours.expected:10.1f} {best.expected:11.1f} "
                  f"{rows[-1][0]:7.4f} {rows[-1][1]:7.3f} {t_ours:9.3f} {t_enum:9.2f}",
                  flush=True)
    med = statistics.median(r[0] for r in rows)
    worst = max(r[0] for r in rows)
    mk_med = statistics.median(r[1] for r in rows)
    print(f"expected time: median heuristic/optimum {med:.4f}, worst {worst:.4f}; MinMax "
          f"routes/optimum median {mk_med:.3f}, worst {max(r[1] for r in rows):.3f}")
    return {"expected_ratio_vs_optimum": round(med, 4),
            "worst_expected_ratio_vs_optimum": round(worst, 4),
            "makespan_routes_expected_ratio": round(mk_med, 4),
            "expected_instances": len(rows)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 60])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--seeds", type=int, default=2, help="instances per (size, vehicles)")
    ap.add_argument("--ortools-time", type=float, default=10.0, help="OR-Tools limit [s]")
    ap.add_argument("--objective", choices=["makespan", "expected", "both"], default="both",
                    help="which comparison: MinMax vs OR-Tools, expected time vs its optimum")
    ap.add_argument("--expected-sizes", type=int, nargs="+", default=[5, 6, 7, 8],
                    help="points per expected-time instance (enumerated: keep it <= 8)")
    ap.add_argument("--expected-seeds", type=int, default=4, help="instances per size")
    args = ap.parse_args(argv)
    out: dict = {}
    if args.objective in ("makespan", "both"):
        out.update(makespan(args))
    if args.objective in ("expected", "both"):
        out.update(expected_time(args.expected_sizes, args.expected_seeds))
    print(json.dumps(out))
    return 0


def makespan(args: argparse.Namespace) -> dict:
    """MinMax mTSP: ours against OR-Tools."""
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
    return {"makespan_ratio_vs_ortools": round(mk, 4), "time_ratio_vs_ortools": round(tr, 4),
            "worst_makespan_ratio": round(max(r[0] for r in rows), 4),
            "instances": len(rows), "ortools_time_limit_s": args.ortools_time}


if __name__ == "__main__":
    sys.exit(main())
