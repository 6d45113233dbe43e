"""Relay configurations: one per half of the zone, and the repositioning between them.

The radio reaches d_max = 500 m (SPEC §5), so the fixed-wings reach the base station through a
multi-hop mesh of hovering relay quadrotors. Each configuration has

* a **lattice** over its half: columns and rows ``spacing`` apart (300 m, the paper's), as few as
  cover the half, i.e. every point p of the half at the fixed-wing altitude has a relay r with
  ‖p − r‖ ≤ d_max (3-D, relays at their own altitude);
* a **spine** from the base station to the lattice: relays every ``spacing`` metres along the
  straight line to the nearest lattice relay. The spine of the far half is built first and kept
  in both configurations, so the near-half configuration pre-positions it and only the lattice
  moves when the fixed-wings change half.

The mesh property checked by :func:`mesh_check`: in the graph whose nodes are the base station
and the relays, with an edge wherever two nodes are within d_max, every sample point of the half
is within d_max of a relay connected to the base (or of the base itself), so it has a multi-hop
path to the base whose every hop is ≤ d_max.

Repositioning (:func:`reposition_command`): the relays of configuration A are assigned to the
positions of configuration B by a bottleneck assignment minimising the longest move, then the
total (spine relays stay put). It is triggered when every fixed-wing is "almost done" with the
first half: its remaining flight time there is at most the relays' transit time
max_i ‖a_i − b_π(i)‖ / v_relay (:class:`RepositionTrigger`), so the new mesh is up as the
fixed-wings cross into the far half.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgspec
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
from scipy.spatial.distance import cdist

from groundstation.coverage import coverage_grid

__all__ = [
    "RelayConfiguration",
    "RelayMove",
    "RepositionCommand",
    "RepositionTrigger",
    "MeshCheck",
    "lattice",
    "spine",
    "relay_configurations",
    "mesh_check",
    "reposition_assignment",
    "reposition_command",
    "cover_for_lost",
]


class RelayConfiguration(msgspec.Struct, frozen=True):
    """Relay positions for one half: ``positions[i]`` = ``[x, y, z]`` of relay ``ids[i]``."""

    half: int
    ids: list[str]
    positions: list[tuple[float, float, float]]
    #: indices (into ``ids``) of the relays on the spine to the base
    spine: list[int]

    def xyz(self) -> np.ndarray:
        return np.asarray(self.positions, float).reshape(-1, 3)


class RelayMove(msgspec.Struct, frozen=True):
    id: str
    x: float
    y: float
    z: float


class RepositionCommand(msgspec.Struct, frozen=True):
    """Tell the relays to take up configuration ``config_half``; only moving relays listed."""

    config_half: int
    moves: list[RelayMove]
    #: the transit time of the farthest-moving relay at cruise speed [s]
    transit_s: float


@dataclass(frozen=True)
class RepositionTrigger:
    """Fires when every fixed-wing's remaining first-half flight time is ≤ ``lead_time_s``."""

    lead_time_s: float

    def almost_done(self, remaining_s: float) -> bool:
        return remaining_s <= self.lead_time_s

    def fired(self, remaining_s: np.ndarray) -> bool:
        r = np.asarray(remaining_s, float)
        return bool(r.size) and bool(np.all(r <= self.lead_time_s))


@dataclass(frozen=True)
class MeshCheck:
    """Result of :func:`mesh_check`."""

    #: fraction of sample points with a multi-hop path to the base, every hop ≤ d_max
    linked_fraction: float
    #: worst distance from a sample point to its nearest base-connected node [m]
    max_first_hop: float
    #: longest relay-relay or relay-base edge needed to connect every relay [m]
    max_mesh_hop: float
    #: most hops from a relay to the base (fewest-hop paths)
    max_hops: int
    #: relays not connected to the base
    disconnected: int


def _centred(lo: float, hi: float, k: int, spacing: float) -> np.ndarray:
    return (lo + hi) / 2 + spacing * (np.arange(k) - (k - 1) / 2)


def lattice(bounds: tuple[float, float, float, float], spacing: float, radio_range: float,
            dz: float = 0.0, resolution: float = 10.0) -> np.ndarray:
    """Fewest-relay rectangular lattice of pitch ``spacing`` covering ``bounds``.

    Every grid point of the box is within ``radio_range`` (3-D, altitude difference ``dz``) of
    a lattice node; among the (columns, rows) that achieve it the smallest count wins.
    Returns an (n, 2) array of xy positions.
    """
    x0, x1, y0, y1 = bounds
    xs, ys = coverage_grid(bounds, resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    horiz = math.sqrt(max(radio_range**2 - dz**2, 0.0))
    best = None
    max_c = int(math.ceil((x1 - x0) / spacing)) + 2
    max_r = int(math.ceil((y1 - y0) / spacing)) + 2
    for count in range(1, max_c * max_r + 1):
        for nc in range(1, max_c + 1):
            if count % nc:
                continue
            nr = count // nc
            if nr > max_r:
                continue
            cx, cy = _centred(x0, x1, nc, spacing), _centred(y0, y1, nr, spacing)
            nodes = np.array([(a, b) for b in cy for a in cx])
            if cdist(pts, nodes).min(axis=1).max() <= horiz:
                best = nodes
                break
        if best is not None:
            return best
    raise ValueError("no lattice of that spacing covers the region")


def spine(start: np.ndarray, goal: np.ndarray, spacing: float) -> np.ndarray:
    """Relays every ``spacing`` metres from ``start`` towards ``goal`` (excluding both ends),
    until ``goal`` is within ``spacing`` of the last one."""
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    d = goal - start
    dist = float(np.hypot(*d))
    k = max(int(math.ceil(dist / spacing - 1e-9)) - 1, 0)
    return start + np.outer(np.arange(1, k + 1) * spacing / max(dist, 1e-9), d)


def relay_configurations(halves: list[tuple[float, float, float, float]],
                         base: tuple[float, float, float], relay_ids: list[str],
                         spacing: float = 300.0, radio_range: float = 500.0,
                         relay_altitude: float = 40.0,
                         vehicle_altitude: float = 100.0) -> list[RelayConfiguration]:
    """One configuration per half (lattice + spine); see the module docstring.

    Raises ValueError when the fleet has too few relays (naming ``fleet.relays``). Spare relays
    hover at the base station, ``spacing / 10`` apart.
    """
    base_xy = np.asarray(base, float)[:2]
    dz = abs(vehicle_altitude - relay_altitude)
    lattices = [lattice(h, spacing, radio_range, dz) for h in halves]
    # spines, farthest half first; later spines may start from an existing spine relay
    order = np.argsort([-np.hypot(*(lat - base_xy).T).min() for lat in lattices])
    spine_nodes = np.zeros((0, 2))
    spines: dict[int, np.ndarray] = {}
    for h in order:
        lat = lattices[h]
        starts = np.vstack([base_xy, spine_nodes])
        dd = cdist(starts, lat)
        i, j = np.unravel_index(np.argmin(dd), dd.shape)
        new = spine(starts[i], lat[j], spacing)
        spines[int(h)] = new
        spine_nodes = np.vstack([spine_nodes, new])
    out = []
    sizes = [len(lat) + len(spine_nodes) for lat in lattices]
    need = max(sizes)
    if len(relay_ids) < need:
        raise ValueError(f"`fleet.relays` lists {len(relay_ids)} relays; the two relay "
                         f"configurations need {need}")
    for h, lat in enumerate(lattices):
        xy = np.vstack([lat, spine_nodes])
        spare = len(relay_ids) - len(xy)
        if spare > 0:
            ang = np.linspace(0, 2 * np.pi, spare, endpoint=False)
            xy = np.vstack([xy, base_xy + spacing / 10 * np.stack([np.cos(ang), np.sin(ang)], 1)])
        pos = [(float(x), float(y), float(relay_altitude)) for x, y in xy]
        spine_idx = list(range(len(lat), len(lat) + len(spine_nodes)))
        out.append(RelayConfiguration(half=h, ids=list(relay_ids), positions=pos,
                                      spine=spine_idx))
    # keep the ids stable across configurations: config h>0 is re-ordered by assignment
    for h in range(1, len(out)):
        perm = reposition_assignment(out[0].xyz(), out[h].xyz())
        pos = [out[h].positions[k] for k in perm]
        inv = {int(k): i for i, k in enumerate(perm)}
        out[h] = RelayConfiguration(half=h, ids=list(relay_ids), positions=pos,
                                    spine=sorted(inv[k] for k in out[h].spine))
    return out


def mesh_check(relays: np.ndarray, base: tuple[float, float, float],
               bounds: tuple[float, float, float, float], radio_range: float = 500.0,
               vehicle_altitude: float = 100.0, resolution: float = 10.0) -> MeshCheck:
    """Check geometrically that every point of ``bounds`` (at ``vehicle_altitude``) links to
    the base over hops ≤ ``radio_range`` (see the module docstring)."""
    nodes = np.vstack([np.asarray(base, float)[None, :3], np.asarray(relays, float)[:, :3]])
    d = cdist(nodes, nodes)
    adj = (d <= radio_range) & ~np.eye(len(nodes), dtype=bool)
    reach, _ = breadth_first_order(csr_matrix(adj), 0, directed=False)
    connected = np.zeros(len(nodes), bool)
    connected[reach] = True
    # fewest hops from each node to the base
    hops = np.full(len(nodes), -1)
    hops[0] = 0
    frontier = [0]
    while frontier:
        nxt = []
        for u in frontier:
            for v in np.flatnonzero(adj[u]):
                if hops[v] < 0:
                    hops[v] = hops[u] + 1
                    nxt.append(v)
        frontier = nxt
    # bottleneck edge to connect all relays: the longest edge of a minimum spanning tree
    mst = minimum_spanning_tree(csr_matrix(d))
    max_mesh_hop = float(mst.data.max()) if mst.nnz else 0.0
    xs, ys = coverage_grid(bounds, resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, vehicle_altitude)], axis=1)
    first = cdist(pts, nodes[connected]).min(axis=1)
    return MeshCheck(
        linked_fraction=float((first <= radio_range).mean()),
        max_first_hop=float(first.max()),
        max_mesh_hop=max_mesh_hop,
        max_hops=int(hops[connected].max()),
        disconnected=int((~connected[1:]).sum()),
    )


def reposition_assignment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Permutation π: relay i at ``a[i]`` goes to ``b[π[i]]``.

    Bottleneck assignment: π minimises the longest move max_i ‖a_i − b_π(i)‖ (the repositioning
    time), and among those the total Σ_i ‖a_i − b_π(i)‖, so relays already in place stay.
    """
    d = cdist(np.asarray(a, float), np.asarray(b, float))
    levels = np.unique(d)
    big = 1e9

    def solve(th: float) -> tuple[np.ndarray, np.ndarray, float]:
        cost = np.where(d <= th + 1e-9, d, big)
        r, c = linear_sum_assignment(cost)
        return r, c, float(cost[r, c].max()) if len(r) else 0.0

    lo, hi = 0, len(levels) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if solve(levels[mid])[2] < big:
            hi = mid
        else:
            lo = mid + 1
    rows, cols, _ = solve(levels[lo])
    perm = np.empty(len(rows), dtype=np.int64)
    perm[rows] = cols
    return perm


def reposition_command(src: RelayConfiguration, dst: RelayConfiguration,
                       relay_speed: float) -> RepositionCommand:
    """The moves taking ``src`` to ``dst`` (same ids, same order) and their transit time."""
    if src.ids != dst.ids:
        raise ValueError("relay configurations list different relays")
    a, b = src.xyz(), dst.xyz()
    dist = np.linalg.norm(b - a, axis=1)
    moves = [RelayMove(id=i, x=float(p[0]), y=float(p[1]), z=float(p[2]))
             for i, p, dd in zip(src.ids, b, dist, strict=True) if dd > 1e-6]
    transit = float(dist.max() / relay_speed) if len(dist) else 0.0
    return RepositionCommand(config_half=dst.half, moves=moves, transit_s=transit)


def cover_for_lost(cfg: RelayConfiguration, lost: set[str] | frozenset[str],
                   base: tuple[float, float, float], bounds: tuple[float, float, float, float],
                   radio_range: float = 500.0, vehicle_altitude: float = 100.0
                   ) -> tuple[RelayConfiguration, float, float]:
    """Configuration ``cfg`` without the relays ``lost``, each lost relay's place taken by the
    relay whose own place the mesh misses least, where that covers more of ``bounds``
    (greedy, one lost place after the other, in ``cfg``'s order): a lost spine relay cuts
    the half off the base, a lattice corner costs a few per cent, so a corner relay fills
    in for a spine one. Returns the configuration of the relays left (their order kept) and
    the linked fraction of :func:`mesh_check` before the places were filled, and after."""
    ids = [r for r in cfg.ids if r not in lost]
    pos = {r: tuple(cfg.positions[cfg.ids.index(r)]) for r in ids}

    def linked(p: dict) -> float:
        if not ids:
            return 0.0
        return mesh_check(np.array([p[r] for r in ids], float), base, bounds, radio_range,
                          vehicle_altitude).linked_fraction

    before = now = linked(pos)
    for r_lost in (r for r in cfg.ids if r in lost):
        slot = tuple(cfg.positions[cfg.ids.index(r_lost)])
        best, who = now, None
        for r in ids:
            f = linked({**pos, r: slot})
            if f > best + 1e-9:
                best, who = f, r
        if who is not None:
            pos[who], now = slot, best
    spine_xy = {tuple(np.round(cfg.positions[i][:2], 6)) for i in cfg.spine}
    spine = [k for k, r in enumerate(ids) if tuple(np.round(pos[r][:2], 6)) in spine_xy]
    out = RelayConfiguration(half=cfg.half, ids=ids,
                             positions=[tuple(map(float, pos[r])) for r in ids], spine=spine)
    return out, before, now
