"""Candidate vessel points from the radar map, their clusters, and the spiral flown at each.

**Extraction** (:func:`extract_candidates`): cells with P ≥ ``p_low`` inside the zone (grown by
``zone_margin``: a vessel may drift out across the edge) and at least ``coast_margin`` from land
form 8-connected blobs. A blob holds one candidate per peak of the smoothed log-odds (non-
maximum suppression, peaks ≥ ``peak_sep`` apart: two vessels may share a blob). Each candidate's
position is refined from the returns that fell in its blob (dilated by ``gate`` metres) and lie
nearest its peak: a least-squares constant-velocity fit

    z_k ≈ p + v (t_k − t_now),   weights 1/σ_k²,

evaluated at t_now (the map time), with the velocity's standard deviation from the fit's
covariance s² (AᵀWA)⁻¹, and one round of 3σ outlier rejection; fewer than 4 returns
or less than ``min_span_s`` of them fall back to their weighted mean. A candidate is kept if its
peak has P ≥ ``p_min``, or if its returns come from at least ``min_scans`` distinct revolutions
(a small or fast hull paints a weak but persistent trail; a false alarm appears on one
revolution). Candidates whose refined positions are closer than ``merge_dist`` merge (score-
weighted).

Each candidate also carries what its returns say of its hull, for ranking it
(:mod:`groundstation.candidate_prior`): its *strength*, the revolutions that painted it out
of those in the map (the radar's P_d grows with hull length), and its *spread*, the mean
squared residual of its returns from the fitted track along the hull axis beside their
measurement noise along it (a hull of length L, painted anywhere along it, adds L²/12).

**Clusters** (:func:`cluster_candidates`): candidates within ``link_dist`` of each other (single
linkage) share one spiral; the spiral is enlarged to the cluster's extent. A chain of links
wider than the planner's bound (``max_diameter``) is split by complete linkage, so that no
spiral grows to cover a chain of vessels across the zone.

**Spiral** (:func:`expanding_square`): a square spiral of increasing radius stepped by the
footprint width s, flyable with fillets of radius R. The approach crosses the centre c on the
first leg; leg i (i = 0, 1, …) has length (k₀ + ⌊i/2⌋) s with k₀ = ⌈2R/s⌉ (legs shorter than
2R cannot hold two fillets), turning left (or right) each time, so successive parallel legs on
one side are s apart. The first leg runs from c − (k₀ s / 2) h to c + (k₀ s / 2) h along the
arrival heading h. A cluster of half-extent e gets ⌈e / s⌉ more rings, and is entered along its
principal axis so the first leg passes over its members. The price of k₀ ≥ 2: between the first
leg and the parallel leg k₀ s beside it lies a strip (k₀ − 1) s wide that the first ring does not
image; everything within W/2 of the first leg and beyond the first ring is covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import pdist

from albatross.scenario import distance_to_polygon
from groundstation.radarmap import RadarMap

__all__ = ["Candidate", "extract_candidates", "cluster_candidates", "expanding_square",
           "match_candidates", "CandidateMatch"]


@dataclass(frozen=True)
class Candidate:
    """A likely vessel: position [m] at the map time, velocity estimate [m/s], peak P, size."""

    x: float
    y: float
    vx: float
    vy: float
    score: float
    cells: int
    n_returns: int
    #: standard deviation of each velocity component [m/s] (inf: no velocity fit)
    sigma_v: float = float("inf")
    #: revolutions that painted it (distinct revolutions among its returns): the radar's
    #: P_d grows with hull length, so this is its strength
    revolutions: int = 0
    #: revolutions folded into the map (how often it could have been painted)
    map_revolutions: int = 0
    #: mean squared residual of its returns along the hull axis (the fitted track's
    #: direction, or the returns' principal axis) [m²], corrected for the fit's two
    #: parameters along that axis: a hull of length L painted at a uniform point along it
    #: adds L²/12 to the measurement noise (nan: fewer than 3 returns)
    along_m2: float = float("nan")
    #: the returns' mean measurement variance along that axis [m²] (radial and cross-range
    #: noise projected on it)
    along_noise_m2: float = float("nan")
    #: returns behind ``along_m2``
    n_along: int = 0

    @property
    def extent_m(self) -> float:
        """The hull length the returns' spread suggests, √(12 max(0, along − noise)) [m]
        (0 where the spread is all noise; nan without a spread)."""
        return math.sqrt(12.0 * max(self.along_m2 - self.along_noise_m2, 0.0)) \
            if self.n_along else float("nan")


def _refine(t: np.ndarray, xy: np.ndarray, sig: np.ndarray, t_now: float,
            min_span_s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Weighted constant-velocity fit → position at t_now, velocity, velocity std (per axis,
    RMS of the two; inf when there is no fit)."""
    w = 1.0 / np.maximum(sig, 1e-3) ** 2
    keep = np.ones(len(t), bool)
    p, v, sv = np.average(xy, axis=0, weights=w), np.zeros(2), np.inf
    for _ in range(2):
        tt, zz, ww = t[keep], xy[keep], w[keep]
        if len(tt) >= 4 and np.ptp(tt) >= min_span_s:
            a = np.column_stack([np.ones(len(tt)), tt - t_now])
            sw = np.sqrt(ww)[:, None]
            coef, *_ = np.linalg.lstsq(a * sw, zz * sw, rcond=None)
            p, v = coef[0], coef[1]
            pred = p + np.outer(t - t_now, v)
            r = zz - (p + np.outer(tt - t_now, v))
            s2 = float((ww[:, None] * r**2).sum() / max(2 * (len(tt) - 2), 1))
            cov = np.linalg.inv((a * ww[:, None]).T @ a)
            sv = float(np.sqrt(max(s2, 1.0) * cov[1, 1]))
        else:
            p, v, sv = np.average(zz, axis=0, weights=ww), np.zeros(2), np.inf
            pred = np.broadcast_to(p, xy.shape)
        res = np.hypot(*(xy - pred).T)
        new_keep = res <= 3 * np.maximum(sig, 1.0)
        if new_keep.sum() < 2 or (new_keep == keep).all():
            break
        keep = new_keep
    return p, v, sv


#: How far outside the zone [m] a cell may be a candidate (a vessel may drift out across
#: the edge), and an informed route aims its passes: the area the search looks in.
ZONE_MARGIN_M = 100.0


def extract_candidates(radar_map: RadarMap, zone: tuple[float, float, float, float],
                       coast: np.ndarray | None = None, p_min: float = 0.86,
                       coast_margin: float = 50.0, gate: float = 30.0,
                       merge_dist: float = 40.0, min_span_s: float = 8.0,
                       peak_sep: float = 40.0, zone_margin: float = ZONE_MARGIN_M,
                       p_low: float = 0.7, min_scans: int = 4,
                       t_now: float | None = None,
                       radar_xy: tuple[float, float] | None = None,
                       range_sigma_m: float | None = None) -> list[Candidate]:
    """Candidates from ``radar_map`` (see the module docstring). ``radar_xy`` and
    ``range_sigma_m`` (the radar's position and range noise) split each return's spread
    into its line-of-sight and cross-range parts for the spread along the hull."""
    prob = radar_map.probability
    gx, gy = np.meshgrid(radar_map.xs, radar_map.ys)
    x0, x1, y0, y1 = zone
    x0, x1, y0, y1 = x0 - zone_margin, x1 + zone_margin, y0 - zone_margin, y1 + zone_margin
    mask = (prob >= min(p_low, p_min)) & (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
    land_ok = np.ones_like(mask)
    if coast is not None and len(coast) >= 3:
        cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
        land_ok = (distance_to_polygon(cells, coast) >= coast_margin).reshape(mask.shape)
        mask &= land_ok
    labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
    if n == 0:
        return []
    t, xy, sig = radar_map.returns()
    scan_id = radar_map.return_scans()
    ci, cj, ok = radar_map.cell_index(xy)
    t_now = radar_map.t_last if t_now is None else t_now
    grow = max(int(math.ceil(gate / radar_map.cell)), 0)
    # peaks: two vessels can share a blob; non-maximum suppression on the smoothed map
    smooth = ndimage.gaussian_filter(radar_map.logodds, 1.0)
    rad = max(int(round(peak_sep / 2 / radar_map.cell)), 1)
    is_peak = (smooth == ndimage.maximum_filter(smooth, size=2 * rad + 1)) & mask
    pj, pi = np.nonzero(is_peak)
    order = np.argsort(-smooth[pj, pi])
    peaks: list[tuple[int, int]] = []
    for k in order:
        if all(math.hypot(pi[k] - a, pj[k] - b) * radar_map.cell >= peak_sep for a, b in peaks):
            peaks.append((int(pi[k]), int(pj[k])))
    raw: list[Candidate] = []
    owned: list[np.ndarray] = []  # per raw candidate, the indices of its returns
    for lab in range(1, n + 1):
        blob = labels == lab
        mine = [(a, b) for a, b in peaks if blob[b, a]]
        if not mine:
            continue
        region = ndimage.binary_dilation(blob, iterations=grow) & land_ok if grow else blob
        sel = ok.copy()
        sel[ok] = region[cj[ok], ci[ok]]
        idx = np.flatnonzero(sel)
        pk = np.array([(radar_map.xs[a], radar_map.ys[b]) for a, b in mine])
        owner = np.argmin(np.hypot(*(xy[idx, None, :] - pk[None]).transpose(2, 0, 1)), axis=1) \
            if len(idx) else np.zeros(0, int)
        for q, (a, b) in enumerate(mine):
            own = idx[owner == q]
            score = float(radar_map.probability[b, a])
            if score < p_min and len(np.unique(scan_id[own])) < min_scans:
                continue   # weak and not seen on enough revolutions: a false alarm or two
            if len(own) == 0:
                p, v, sv = pk[q], np.zeros(2), np.inf
            else:
                p, v, sv = _refine(t[own], xy[own], sig[own], t_now, min_span_s)
            raw.append(Candidate(float(p[0]), float(p[1]), float(v[0]), float(v[1]), score,
                                 int(blob.sum()) // len(mine), len(own), sv))
            owned.append(own)
    merged, groups = _merge(raw, merge_dist)
    out = []
    for c, g in zip(merged, groups, strict=True):
        own = np.unique(np.concatenate([owned[i] for i in g]))
        along, noise, n_along = _along_spread(c, t[own], xy[own], sig[own], t_now, radar_xy,
                                              range_sigma_m)
        out.append(replace(c, revolutions=int(len(np.unique(scan_id[own]))),
                           map_revolutions=radar_map.n_updates, along_m2=along,
                           along_noise_m2=noise, n_along=n_along))
    return out


def _along_spread(c: Candidate, t: np.ndarray, xy: np.ndarray, sig: np.ndarray, t_now: float,
                  radar_xy: tuple[float, float] | None, range_sigma_m: float | None,
                  gate_m: float = 40.0) -> tuple[float, float, int]:
    """The spread of a candidate's returns along its hull axis: (mean squared residual from
    its fitted track, dof-corrected; their mean measurement variance along the axis; how
    many returns), for :attr:`Candidate.extent_m` and the type likelihoods of
    :mod:`groundstation.candidate_prior`.

    The axis is the fitted velocity's direction where it is significant (|v̂| > 2σ_v: a
    vessel moves along its hull), else the residuals' principal axis. A return is measured
    with σ_r along the line of sight and the rest of its spread σ across it (with no radar
    position: half its variance each way). Residuals beyond ``gate_m`` of the track (a
    false alarm in the gate) are left out."""
    p, v = np.array([c.x, c.y]), np.array([c.vx, c.vy])
    r = xy - (p + np.outer(t - t_now, v))
    keep = np.hypot(*r.T) <= gate_m if len(r) else np.zeros(0, bool)
    r, xy, sig = r[keep], xy[keep], sig[keep]
    n = len(r)
    fitted = math.isfinite(c.sigma_v)
    if n < 3 or (fitted and n < 4):
        return float("nan"), float("nan"), 0
    speed = float(np.hypot(*v))
    if fitted and speed > 2 * c.sigma_v:
        axis = v / speed
    else:
        axis = np.linalg.svd(r - r.mean(axis=0), full_matrices=False)[2][0]
    var = sig**2
    if radar_xy is not None and range_sigma_m is not None:
        los = xy - np.asarray(radar_xy, float)
        los /= np.maximum(np.hypot(*los.T), 1e-9)[:, None]
        cos2 = (los @ axis) ** 2
        sr2 = min(range_sigma_m**2, float(var.min()))
        noise = sr2 * cos2 + (var - sr2) * (1.0 - cos2)
    else:
        noise = var / 2
    a = r @ axis
    along = float((a**2).sum() / (n - (2 if fitted else 1)))
    return along, float(noise.mean()), n


def _merge(cands: list[Candidate], dist: float) -> tuple[list[Candidate], list[list[int]]]:
    """Candidates closer than ``dist`` merged (score-weighted), and which raw ones each
    merged candidate is."""
    if len(cands) <= 1:
        return cands, [[i] for i in range(len(cands))]
    groups = cluster_candidates(np.array([[c.x, c.y] for c in cands]), dist)
    out = []
    for g in groups:
        cs = [cands[i] for i in g]
        w = np.array([c.score * c.cells for c in cs])
        def avg(attr: str, cs: list[Candidate] = cs, w: np.ndarray = w) -> float:
            return float(np.average([getattr(c, attr) for c in cs], weights=w))
        out.append(Candidate(avg("x"), avg("y"), avg("vx"), avg("vy"),
                             max(c.score for c in cs), sum(c.cells for c in cs),
                             sum(c.n_returns for c in cs), min(c.sigma_v for c in cs)))
    return out, groups


def cluster_candidates(xy: np.ndarray, link_dist: float,
                       max_diameter: float | None = None) -> list[list[int]]:
    """Single-linkage groups of points closer than ``link_dist`` (lists of indices, each in
    increasing order, the groups by their first index). With ``max_diameter``, a group
    whose points lie farther apart than that (a chain of links) is split by complete
    linkage into groups no wider than it: one pass can image a group, not a chain across
    the zone."""
    groups = _single_linkage(np.asarray(xy, float).reshape(-1, 2), link_dist)
    if max_diameter is None:
        return groups
    pts = np.asarray(xy, float).reshape(-1, 2)
    out: list[list[int]] = []
    for g in groups:
        if len(g) == 1 or float(pdist(pts[g]).max()) <= max_diameter:
            out.append(g)
            continue
        labels = fcluster(linkage(pts[g], method="complete"), t=max_diameter,
                          criterion="distance")
        parts: dict[int, list[int]] = {}
        for i, lab in zip(g, labels, strict=True):
            parts.setdefault(int(lab), []).append(i)
        out.extend(parts.values())
    return sorted(out, key=lambda grp: grp[0])


def _single_linkage(pts: np.ndarray, link_dist: float) -> list[list[int]]:
    """The single-linkage groups of :func:`cluster_candidates`."""
    n = len(pts)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    d = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1)) if n else np.zeros((0, 0))
    for i, j in zip(*np.nonzero(np.triu(d < link_dist, 1)), strict=True):
        parent[find(int(i))] = find(int(j))
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def expanding_square(center: np.ndarray, heading: np.ndarray, step: float,
                     min_turn_radius: float, rings: int = 1,
                     half_extent: float = 0.0, turn: int = 1) -> np.ndarray:
    """Corner waypoints of the square spiral around ``center`` (see the module docstring).

    The vehicle arrives along ``heading``; the first waypoint is the start of the first leg.
    ``rings`` full turns (4 legs each) follow the first leg; ``turn`` = +1 turns left at each
    corner, −1 right.
    """
    c = np.asarray(center, float)[:2]
    h = np.asarray(heading, float)[:2]
    h = h / np.linalg.norm(h)
    k0 = max(int(math.ceil(2 * min_turn_radius / step - 1e-9)), 1)
    rings = rings + int(math.ceil(half_extent / step - 1e-9))
    p = c - h * (k0 * step / 2)
    pts = [p.copy()]
    d = h.copy()
    for i in range(4 * rings + 1):
        p = p + d * (k0 + i // 2) * step
        pts.append(p.copy())
        d = np.array([-d[1], d[0]]) if turn > 0 else np.array([d[1], -d[0]])
    return np.array(pts)


@dataclass(frozen=True)
class CandidateMatch:
    """How candidates match the true vessels (evaluation only)."""

    found: np.ndarray        #: per vessel: a candidate within the tolerance
    error_m: np.ndarray      #: per vessel: distance to the nearest candidate
    false_candidates: int    #: candidates with no vessel within the tolerance

    @property
    def all_found(self) -> bool:
        return bool(self.found.all())


def match_candidates(cands: list[Candidate], vessels_xy: np.ndarray,
                     tol: float = 50.0) -> CandidateMatch:
    """Per vessel, is some candidate within ``tol``; and how many candidates are false."""
    v = np.asarray(vessels_xy, float).reshape(-1, 2)
    c = np.array([[k.x, k.y] for k in cands], float).reshape(-1, 2)
    if len(c) == 0:
        return CandidateMatch(np.zeros(len(v), bool), np.full(len(v), np.inf), 0)
    d = np.hypot(*(v[:, None] - c[None]).transpose(2, 0, 1))
    err = d.min(axis=1) if len(v) else np.zeros(0)
    false = int((d.min(axis=0) > tol).sum()) if len(v) else len(c)
    return CandidateMatch(err <= tol, err, false)
