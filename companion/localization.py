"""Relative localization: weighted metric MDS by SMACOF, then rigid alignment.

Paper section II-C, SPEC section 6. The measurement model is (paper eq. (12))

.. math:: d_{ij} = \\lVert a_i - a_j \\rVert + \\epsilon_{ij},

and the positions of all agents minimise the weighted raw stress (paper eq. (13))

.. math:: \\sigma(X) = \\sum_{i<j} \\lambda_{ij}\\,(d_{ij} - \\lVert x_i - x_j \\rVert)^2,

with :math:`\\lambda_{ij} = 0` for pairs without a range. It is solved by
majorization (SMACOF, de Leeuw; Groenen & van de Velden, the paper's
[groenen_multidimensional_2016]): each iteration is the Guttman transform

.. math:: X^{k+1} = V^{+} B(X^k)\\,X^k, \\qquad
          V = \\sum_{i<j} \\lambda_{ij} (e_i - e_j)(e_i - e_j)^T,

.. math:: B(X)_{ij} = -\\frac{\\lambda_{ij} d_{ij}}{\\lVert x_i - x_j \\rVert}\\ (i \\ne j,
          \\text{ 0 if the distance is 0}), \\qquad B_{ii} = -\\sum_{j \\ne i} B_{ij},

which never increases the stress. The solution is defined up to a rigid motion
(and a reflection); :func:`rigid_align` fixes it by a weighted Kabsch/Umeyama fit
without scale and without reflection to reference positions: Tier 1 anchors
(known exactly), hovering relays (Tier 2/3, larger uncertainty) and the last
known state of the other agents, each weighted by the inverse of its variance.

Choices
-------
* 2-D: the fixed-wing altitude comes from the barometer, so slant ranges are
  projected to the horizontal with known altitudes,
  :math:`h_{ij} = \\sqrt{\\max(d_{ij}^2 - (z_i - z_j)^2, 0)}`
  (:func:`horizontal_ranges`), and the problem is solved in x-y.
* Weights :math:`\\lambda_{ij} = 1/s_{ij}^2` with :math:`s_{ij}` the range standard
  deviation (1 % of the range by default), so the stress is a chi-square.
* Local minima: warm start from the last solution, or the predicted positions
  given as references; agents known by neither are placed by classical MDS of the
  shortest-path-completed matrix, aligned (reflection allowed, it is only a start)
  to the known ones.
* Outliers: iteratively reweighted SMACOF with Tukey's biweight on the
  standardised residuals :math:`u_{ij} = r_{ij} / (s_{ij} \\hat\\sigma_{ij})`, with a
  robust scale per agent (:func:`robust_smacof`) so that an agent whose warm start
  is poor does not lose its good ranges; a range with :math:`|u| > c` gets weight 0.
  References are tested too: a reference (not a Tier 1 anchor) the solution puts more than
  ``ref_c`` of its standard deviations from its announced position (a relay that
  moved on an order this agent never heard) is dropped and the problem solved again, the
  solves of one call sharing one budget of iterations (so that forged references cannot
  multiply a tick's cost, :meth:`RelativeLocalizer._place`).
* Covariance: the inverse of the Fisher information of the horizontal positions,
  :math:`J = \\sum_{ij} \\frac{w_{ij}}{s_{ij}^2} (e_i - e_j)(e_i - e_j)^T \\otimes u_{ij}u_{ij}^T
  + \\sum_{k \\in \\text{refs}} \\frac{1}{\\sigma_k^2} e_k e_k^T \\otimes I_2`
  (:math:`u_{ij}` the unit vector between the solved positions, the reference
  terms fixing the gauge the way the alignment does), inflated by the variance
  factor :math:`\\max(1, \\chi^2/\\nu)`. Its 2x2 diagonal blocks are the ``R`` of each
  agent's Kalman filter.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import shortest_path

__all__ = [
    "Reference",
    "SmacofResult",
    "LocalizationResult",
    "RelativeLocalizer",
    "horizontal_ranges",
    "horizontal_std",
    "stress",
    "smacof",
    "robust_smacof",
    "rigid_align",
    "classical_mds",
    "complete_by_shortest_path",
    "fisher_covariance",
    "anchor_tiers",
    "TIER_STD_M",
]

Array = NDArray[np.float64]

#: Default position standard deviation of a reference by tier [m]: Tier 1 anchors
#: are known exactly (a small value keeps the information matrix finite).
TIER_STD_M: dict[int, float] = {1: 0.01, 2: 3.0, 3: 8.0}


@dataclass(frozen=True)
class Reference:
    """A position the solution is aligned to.

    Attributes
    ----------
    xy : (2,) array
        Position in the world frame [m].
    std : float
        Its standard deviation per axis [m] (alignment weight ``1/std**2``).
    tier : int
        1 Tier 1 anchor, 2/3 hovering relay, 0 last known / predicted state.
    """

    xy: tuple[float, float]
    std: float
    tier: int = 0


@dataclass
class SmacofResult:
    X: Array
    stress: float
    n_iter: int
    converged: bool


@dataclass
class LocalizationResult:
    """Output of :meth:`RelativeLocalizer.solve`.

    Attributes
    ----------
    ids : list of int
        Agent ids, the row order of the arrays.
    positions : (n, 2) array
        Horizontal positions in the world frame [m].
    cov : (n, 2, 2) array
        Position covariance per agent [m^2] (``R`` for the Kalman filter); 1e8 m^2
        on the diagonal for an agent the ranges and references do not determine.
    observed : (n,) bool array
        Whether the agent had at least one usable range.
    inliers : (n, n) bool array
        Ranges used (not rejected as outliers) in the final solution.
    stress : float
        Final weighted stress (chi-square of the used ranges).
    n_iter : int
        Total Guttman iterations: every reweighting round and every re-solve after a
        dropped reference (at most ``RelativeLocalizer.max_total_iter``).
    rms_residual_m : float
        RMS of the used range residuals [m].
    align_rms_m : float
        Weighted RMS distance between the aligned solution and the references [m].
    dropped_refs : tuple of int
        References (never Tier 1 anchors) the ranges contradicted, left out of the
        solution.
    """

    ids: list[int]
    positions: Array
    cov: Array
    observed: NDArray[np.bool_]
    inliers: NDArray[np.bool_]
    stress: float
    n_iter: int
    rms_residual_m: float
    align_rms_m: float
    index: dict[int, int] = field(default_factory=dict)
    dropped_refs: tuple[int, ...] = ()

    def position(self, agent: int) -> Array:
        return self.positions[self.index[agent]]

    def covariance(self, agent: int) -> Array:
        return self.cov[self.index[agent]]


# ------------------------------------------------------------------ geometry


def horizontal_ranges(D: ArrayLike, z: ArrayLike) -> Array:
    """Project slant ranges to the horizontal: :math:`\\sqrt{\\max(d^2 - \\Delta z^2, 0)}`.

    NaN (missing) entries stay NaN.
    """
    D = np.asarray(D, dtype=float)
    z = np.asarray(z, dtype=float)
    dz = z[:, None] - z[None, :]
    return np.sqrt(np.maximum(D * D - dz * dz, 0.0))


def horizontal_std(D: ArrayLike, H: ArrayLike, z: ArrayLike, S: ArrayLike,
                   alt_std_m: float, h_min_m: float = 1.0) -> Array:
    """Standard deviation of the horizontal ranges ``H`` projected from slant ranges ``D``
    (std ``S``) with altitudes ``z`` (std ``alt_std_m`` each), to first order:

    .. math:: s_h = \\sqrt{(d\\,s_d)^2 + (\\Delta z\\,\\sqrt2\\,s_z)^2}\\,/\\,\\max(h, h_{min}).

    A steep pair (a climbing aircraft above the anchors) has a horizontal range far less
    certain than its slant range; at :math:`\\Delta z \\ll d` it is the slant std.
    """
    D = np.asarray(D, dtype=float)
    z = np.asarray(z, dtype=float)
    dz = z[:, None] - z[None, :]
    num = np.hypot(D * np.asarray(S, dtype=float), dz * (np.sqrt(2.0) * alt_std_m))
    return num / np.maximum(np.asarray(H, dtype=float), h_min_m)


@lru_cache(maxsize=64)
def _triu(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    iu = np.triu_indices(n, 1)
    iu[0].setflags(write=False)
    iu[1].setflags(write=False)
    return iu


def _dist(X: Array) -> Array:
    diff = X[:, None, :] - X[None, :, :]
    return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))


def stress(X: ArrayLike, D: ArrayLike, W: ArrayLike) -> float:
    """Weighted raw stress :math:`\\sum_{i<j} w_{ij}(d_{ij} - \\lVert x_i - x_j\\rVert)^2`."""
    X = np.asarray(X, dtype=float)
    D = np.nan_to_num(np.asarray(D, dtype=float))
    W = np.asarray(W, dtype=float)
    return float(0.5 * np.sum(W * (D - _dist(X)) ** 2))


def _v_pinv(W: Array) -> Array:
    """Moore-Penrose inverse of V = diag(W 1) - W (the weighted Laplacian)."""
    V = -W.copy()
    np.fill_diagonal(V, W.sum(axis=1))
    n = len(W)
    J = np.full((n, n), 1.0 / n)
    try:
        # Exact and cheap when the weight graph is connected: V + 11^T/n is invertible.
        Vp = np.linalg.inv(V + J) - J
        if np.allclose(V @ Vp @ V, V, atol=1e-8 * max(1.0, float(np.abs(V).max()))):
            return Vp
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(V)


def _system_inverse(W: Array, T: Array | None) -> Array:
    """Inverse of the majorizer's matrix: V + diag(T), or V^+ without priors."""
    if T is None or not np.any(T > 0):
        return _v_pinv(W)
    M = -W.copy()
    np.fill_diagonal(M, W.sum(axis=1) + T)
    try:
        return np.linalg.inv(M)
    except np.linalg.LinAlgError:  # a component without any reference
        return np.linalg.pinv(M)


# Kept whole: one majorization loop whose steps (distances, objective, Guttman transform,
# relaxed update) are the docstring's equations in sequence, over a dozen shared locals.
def smacof(
    D: ArrayLike,
    W: ArrayLike,
    X0: ArrayLike,
    *,
    prior_w: ArrayLike | None = None,
    prior_xy: ArrayLike | None = None,
    max_iter: int = 300,
    rtol: float = 1e-7,
    xtol: float = 0.0,
    relax: float = 1.0,
) -> SmacofResult:
    """Weighted metric SMACOF from the start configuration ``X0``.

    Minimises the stress of paper eq. (13), optionally plus reference terms
    :math:`\\sum_k \\tau_k \\lVert x_k - p_k \\rVert^2` (``prior_w`` = τ, ``prior_xy`` = p:
    the tiered anchor uncertainty as a prior). The majorization step is then

    .. math:: X^{k+1} = (V + T)^{-1} (B(X^k) X^k + T P), \\qquad T = \\mathrm{diag}(\\tau)

    (the Guttman transform :math:`V^+ B(X^k) X^k` when there is no prior), and the
    relaxed update :math:`X + \\alpha (X^{k+1} - X)`, :math:`0 < \\alpha < 2`, never
    increases the objective either.

    Parameters
    ----------
    D : (n, n) array
        Dissimilarities (ranges); entries with zero weight are ignored (may be NaN).
    W : (n, n) array
        Symmetric non-negative weights :math:`\\lambda_{ij}`, zero diagonal.
    X0 : (n, dim) array
        Start configuration (warm start).
    prior_w, prior_xy : (n,) and (n, dim) arrays, optional
        Reference weights and positions (weight 0: no reference).
    max_iter : int
        Iteration limit.
    rtol : float
        Stop when the objective decreases by less than ``rtol`` times itself.
    xtol : float
        Stop when no point moves by more than ``xtol`` [m] in one iteration.
    relax : float
        Over-relaxation factor α.

    Returns
    -------
    SmacofResult
        ``stress`` is the raw stress (eq. (13)) of the result, without the prior.
    """
    W = np.asarray(W, dtype=float)
    D = np.where(W > 0, np.asarray(D, dtype=float), 0.0)
    X = np.array(X0, dtype=float, copy=True)
    n, dim = X.shape
    if not 0.0 < relax < 2.0:
        raise ValueError("relax must lie in (0, 2)")
    T = None if prior_w is None else np.asarray(prior_w, dtype=float)
    P = np.zeros_like(X) if prior_xy is None else np.asarray(prior_xy, dtype=float)
    if T is not None:
        P = np.where(T[:, None] > 0, P, 0.0)
    Minv = _system_inverse(W, T)
    WD = W * D
    zeros = np.zeros((n, n))
    # In 2-D a configuration is a complex vector: one abs() gives all distances.
    cplx = dim == 2
    if cplx:
        # Cast once: a real matrix times a complex vector is cast in every product, the
        # same exact cast, so the result is the same to the bit.
        Minv = Minv.astype(complex)
        x = X[:, 0] + 1j * X[:, 1]
        pc = P[:, 0] + 1j * P[:, 1]
    else:
        x, pc = X, P
    tp = (T * pc if cplx else T[:, None] * P) if T is not None else 0.0

    def objective(x: Any, dist: Array) -> float:
        f = 0.5 * float(np.sum(W * (D - dist) ** 2))
        if T is not None:
            dp = np.abs(x - pc) ** 2 if cplx else np.sum((x - pc) ** 2, axis=1)
            f += float(np.sum(T * dp))
        return f

    # The objective costs as much as the step itself: with an xtol it is only
    # evaluated every `check` iterations.
    check = 8 if xtol > 0 else 1
    f_old = np.inf
    converged = False
    if cplx:
        # The 2-D iteration writes into buffers of its own: the same operations on the same
        # values as the expressions of the general case, without an allocation each. The
        # ratios live as the real part of a complex matrix (imaginary part 0), which is
        # what the product with dz would cast them to.
        dz = np.empty((n, n), complex)
        dist = np.empty((n, n))
        pos = np.empty((n, n), bool)
        ratio_c = np.zeros((n, n), complex)
        prod = np.empty((n, n), complex)
    k = 0
    for k in range(1, max_iter + 1):
        if cplx:
            np.subtract(x[:, None], x[None, :], out=dz)
            np.abs(dz, out=dist)
        else:
            dz = x[:, None] - x[None, :]
            dist = np.sqrt(np.einsum("ijk,ijk->ij", dz, dz))
        if rtol > 0 and k % check == 1 % check:
            f = objective(x, dist)
            if f_old - f <= rtol * f_old and k > 1:
                converged = True
                break
            f_old = f
        # Guttman transform: b_ij = w_ij d_ij / ‖x_i − x_j‖, 0 where two points coincide
        if cplx:
            ratio = ratio_c.real
            ratio.fill(0.0)
            np.divide(WD, dist, out=ratio, where=np.greater(dist, 0.0, out=pos))
            bx = np.multiply(ratio_c, dz, out=prod).sum(axis=1)
        else:
            ratio = np.divide(WD, dist, out=zeros.copy(), where=dist > 0)
            bx = np.einsum("ij,ijk->ik", ratio, dz)
        g = Minv @ (bx + tp)
        step = g - x
        if xtol > 0:
            moved = float(np.max(np.abs(step))) * relax
        x = x + relax * step if relax != 1.0 else g
        if xtol > 0 and moved < xtol:
            converged = True
            break
    X = np.column_stack([x.real, x.imag]) if cplx else x
    return SmacofResult(X, float(0.5 * np.sum(W * (D - _dist(X)) ** 2)), k, converged)


#: Reweighting rounds of :func:`robust_smacof` (and so of a robust localization solve).
_REWEIGHT_ROUNDS = 3


def _tukey(u: Array, c: float) -> Array:
    a = np.abs(u) / c
    return np.where(a < 1.0, (1.0 - a * a) ** 2, 0.0)


def _biweights(u: Array, mask: NDArray[np.bool_], c: float) -> Array:
    """Tukey biweights of the standardised residuals ``u`` on a robust scale per agent.

    The scale of an agent is the median |u| of its ranges (``mask``). A pair is judged
    on the larger scale of its two ends, so an agent whose start is still far off keeps
    its ranges (all large) while one range that disagrees with the others of both its
    ends is rejected.
    """
    n = len(u)
    cnt = mask.sum(axis=1)
    a = np.where(mask, np.abs(u), np.inf)
    a.sort(axis=1)
    med = np.where(cnt > 0, a[np.arange(n), np.minimum(cnt // 2, n - 1)], 0.0)
    scale = np.maximum(1.0, 1.4826 * np.maximum(med[:, None], med[None, :]))
    return np.where(mask, _tukey(u / scale, c), 0.0)


# Long by its docstring: the code is the reweighting loop alone (the scale is _biweights).
def robust_smacof(
    D: ArrayLike,
    S: ArrayLike,
    mask: ArrayLike,
    X0: ArrayLike,
    *,
    c: float = 4.685,
    n_reweight: int = _REWEIGHT_ROUNDS,
    max_iter: int = 200,
    rtol: float = 1e-7,
    xtol: float = 0.0,
    relax: float = 1.0,
    min_redundant: int = 4,
    pair_w: ArrayLike | None = None,
    prior_w: ArrayLike | None = None,
    prior_xy: ArrayLike | None = None,
    max_total_iter: int | None = None,
) -> tuple[SmacofResult, Array]:
    """Iteratively reweighted SMACOF with Tukey's biweight (outlier-robust).

    Each round computes the standardised residuals :math:`u_{ij} = r_{ij}/s_{ij}` of
    the current configuration, the robust scale of each agent
    :math:`\\hat\\sigma_i = \\max(1, 1.4826\\,\\mathrm{median}_j|u_{ij}|)`, and the
    biweights :math:`\\rho_{ij} = (1 - (u_{ij}/(c\\hat\\sigma_{ij}))^2)^2` (0 beyond) with
    :math:`\\hat\\sigma_{ij} = \\max(\\hat\\sigma_i, \\hat\\sigma_j)`, then runs
    :func:`smacof` with weights :math:`\\rho_{ij}/s_{ij}^2`; it stops when a round
    rejects the same ranges as the one before.

    Parameters
    ----------
    D : (n, n) array
        Ranges (NaN where missing).
    S : (n, n) array
        Range standard deviations [m].
    mask : (n, n) bool array
        Pairs that have a range.
    X0 : (n, dim) array
        Warm start.
    c : float
        Tukey constant in units of the standardised residual (4.685: 95 %
        efficiency at the Gaussian).
    n_reweight : int
        Maximum number of reweighting rounds.
    min_redundant : int
        Ranges of an agent with fewer ranges than this are never down-weighted
        (in 2-D three ranges fix a position; only a fourth can expose a bad one).
    pair_w : (n, n) array, optional
        Multiplier of the weights (1 by default); e.g. larger for exact
        anchor-anchor distances.
    prior_w, prior_xy : arrays, optional
        Reference terms passed on to :func:`smacof`.
    max_total_iter : int, optional
        Guttman iterations of all rounds together (default ``n_reweight * max_iter``, what
        the rounds' own limits allow): the rounds stop once it is spent, the last one cut
        short to what is left (a caller's budget for several solves, see
        :meth:`RelativeLocalizer._place`).

    Returns
    -------
    (SmacofResult, W) : the final solution and the weights it used
        (``pair_w * rho / s**2``); ``n_iter`` counts the iterations of every round.
    """
    mask = np.asarray(mask, dtype=bool)
    S = np.where(mask, np.asarray(S, dtype=float), 1.0)
    D = np.where(mask, np.asarray(D, dtype=float), 0.0)
    base = np.where(mask, 1.0 / (S * S), 0.0)
    if pair_w is not None:
        base = base * np.asarray(pair_w, dtype=float)
    X = np.asarray(X0, dtype=float)
    rw = mask.astype(float)
    total = 0
    res = SmacofResult(X, float("nan"), 0, False)
    # Without redundancy a bad range cannot be told from a good one: the
    # ranges of an agent with fewer than `min_redundant` are always kept.
    weak = mask.sum(axis=1) < min_redundant
    protect = mask & (weak[:, None] | weak[None, :])
    budget = max(1, n_reweight) * max_iter if max_total_iter is None else max_total_iter
    for r in range(max(1, n_reweight)):
        if r and total >= budget:
            break
        new_rw = np.where(protect, 1.0, _biweights((D - _dist(X)) / S, mask, c))
        if r and np.array_equal(new_rw > 0, rw > 0):
            break  # the same ranges are rejected: the soft weights alone move little
        rw = new_rw
        res = smacof(D, base * rw, X, prior_w=prior_w, prior_xy=prior_xy,
                     max_iter=max(1, min(max_iter, budget - total)),
                     rtol=rtol, xtol=xtol, relax=relax)
        total += res.n_iter
        X = res.X
    res.n_iter = total
    return res, base * rw


def rigid_align(
    X: ArrayLike, Y: ArrayLike, w: ArrayLike | None = None, *, allow_reflection: bool = False
) -> tuple[Array, Array]:
    """Weighted rigid fit (Kabsch/Umeyama without scale): ``Y ≈ X @ R.T + t``.

    Minimises :math:`\\sum_k w_k \\lVert R x_k + t - y_k \\rVert^2` over rotations
    ``R`` (det +1 unless ``allow_reflection``) and translations ``t``.

    Returns
    -------
    (R, t) : (dim, dim) rotation and (dim,) translation.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    w = np.ones(len(X)) if w is None else np.asarray(w, dtype=float)
    if len(X) == 0 or w.sum() <= 0:
        return np.eye(X.shape[1]), np.zeros(X.shape[1])
    w = w / w.sum()
    mx, my = w @ X, w @ Y
    if len(X) == 1:
        return np.eye(X.shape[1]), my - mx
    H = (X - mx).T @ ((Y - my) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    E = np.eye(X.shape[1])
    if not allow_reflection and d < 0:
        E[-1, -1] = -1.0
    R = Vt.T @ E @ U.T
    return R, my - R @ mx


def classical_mds(D: ArrayLike, dim: int = 2) -> Array:
    """Torgerson's classical MDS of a complete distance matrix."""
    D = np.asarray(D, dtype=float)
    n = len(D)
    J = np.eye(n) - 1.0 / n
    Bm = -0.5 * J @ (D * D) @ J
    vals, vecs = np.linalg.eigh(Bm)
    order = np.argsort(vals)[::-1][:dim]
    return vecs[:, order] * np.sqrt(np.maximum(vals[order], 0.0))


def complete_by_shortest_path(D: ArrayLike, mask: ArrayLike) -> Array:
    """Fill missing pairs with the shortest path through measured ones.

    Pairs in disconnected components get the largest finite value times 2.
    """
    D = np.asarray(D, dtype=float)
    G = np.where(np.asarray(mask, dtype=bool), D, 0.0)
    P = shortest_path(G, method="D", directed=False)
    finite = np.isfinite(P)
    if not finite.all():
        P[~finite] = 2.0 * (P[finite].max() if finite.any() else 1.0)
    return P


def fisher_covariance(
    X: ArrayLike, W: ArrayLike, ref_idx: Sequence[int], ref_std: Sequence[float]
) -> Array:
    """Per-agent 2x2 covariance from the Fisher information of the ranges.

    ``W`` are the information weights :math:`w_{ij}/s_{ij}^2` of the used ranges;
    references add :math:`I/\\sigma_k^2` to their agent's block (module docstring).
    An agent whose block is not determined gets 1e8 m^2 variances.
    """
    X = np.asarray(X, dtype=float)
    W = np.asarray(W, dtype=float)
    n, dim = X.shape
    diff = X[:, None, :] - X[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    with np.errstate(divide="ignore", invalid="ignore"):
        U = np.where(dist[..., None] > 0, diff / dist[..., None], 0.0)
    outer = W[..., None, None] * U[..., :, None] * U[..., None, :]  # (n, n, 2, 2)
    J4 = -outer.transpose(0, 2, 1, 3)  # (n, dim, n, dim)
    ar = np.arange(n)
    diag = outer.sum(axis=1)  # (n, dim, dim)
    if len(ref_idx):
        diag[np.asarray(ref_idx)] += np.eye(dim) / np.square(np.asarray(ref_std))[:, None, None]
    J4[ar, :, ar, :] = diag
    big = 1e8
    # A small ridge keeps undetermined directions finite (variance ~ big).
    C = np.linalg.inv(J4.reshape(n * dim, n * dim) + np.eye(n * dim) / big)
    cov = C.reshape(n, dim, n, dim)[ar, :, ar, :]
    return 0.5 * (cov + cov.transpose(0, 2, 1))


def anchor_tiers(
    ids: Sequence[int], D: ArrayLike, tier1: Sequence[int], hovering: Sequence[int]
) -> dict[int, int]:
    """Tier of each hovering agent from the range graph (paper section II-C).

    Tier 1: the anchors of ``tier1``. A hovering agent (relay) with ranges to at
    least two Tier 1 anchors is Tier 2; one with ranges to at least two agents of
    Tier <= 2 is Tier 3. Others get no tier (absent from the result). ``D`` is
    the range matrix over ``ids`` (NaN where missing).
    """
    D = np.asarray(D, dtype=float)
    has = np.isfinite(D) & (D > 0)
    idx = {a: k for k, a in enumerate(ids)}
    tiers = {a: 1 for a in tier1 if a in idx}
    for tier in (2, 3):
        known = [idx[a] for a, t in tiers.items() if t < tier]
        for a in hovering:
            if a in idx and a not in tiers and has[idx[a], known].sum() >= 2:
                tiers[a] = tier
    return tiers


# ---------------------------------------------------------------- the solver


@dataclass
class _Ranges:
    """The problem :meth:`RelativeLocalizer.solve` hands to SMACOF (rows in ``ids`` order).

    ``D`` horizontal ranges [m] (NaN where missing), ``S`` their stds [m], ``mask`` the
    pairs that have a range, ``pair_w`` the weight multipliers (``anchor_weight`` on the
    Tier 1 anchor pairs).
    """

    D: Array
    S: Array
    mask: NDArray[np.bool_]
    pair_w: Array


@dataclass(frozen=True)
class _RefSet:
    """The references in use: rows ``idx``, stds, positions and weights ``tau = 1/std**2``."""

    idx: list[int]
    std: Array
    xy: Array
    tau: Array

    @classmethod
    def of(cls, ids: Sequence[int], refs: Mapping[int, Reference], idx: list[int]) -> _RefSet:
        std = np.array([max(refs[ids[k]].std, 1e-3) for k in idx])
        xy = np.array([refs[ids[k]].xy for k in idx], dtype=float).reshape(-1, 2)
        return cls(idx, std, xy, 1.0 / std**2)

    def align(self, X: Array) -> Array:
        """``X`` moved by the weighted rigid fit to the references (unchanged without)."""
        if not self.idx:
            return X
        R, t = rigid_align(X[self.idx], self.xy, self.tau)
        return X @ R.T + t

    def align_rms(self, X: Array) -> float:
        """Weighted RMS distance of ``X`` to the references [m] (NaN without)."""
        if not self.idx:
            return float("nan")
        r2 = np.sum((X[self.idx] - self.xy) ** 2, axis=1)
        return float(np.sqrt(np.sum(self.tau * r2) / np.sum(self.tau)))


@dataclass
class _Placement:
    """What :meth:`RelativeLocalizer._place` found: the last solve, the weights it used,
    the aligned positions, the references kept and the ids of those dropped."""

    res: SmacofResult
    W: Array
    X: Array
    refs: _RefSet
    dropped: tuple[int, ...]


class RelativeLocalizer:
    """The localization an agent runs on the ranges it knows.

    It keeps its last solution (per agent id) for the next warm start.

    Parameters
    ----------
    mode : {"anchored", "relative"}
        ``"relative"`` is the paper's pipeline as printed: SMACOF of eq. (13)
        alone, then the weighted rigid alignment to the references.
        ``"anchored"`` (default) runs the same pipeline and then refines the
        aligned solution by majorizing eq. (13) plus the reference terms
        :math:`\\sum_k \\lVert x_k - p_k\\rVert^2/\\sigma_k^2` (the tiered anchor
        uncertainty as a prior: the MAP estimate). A pure rigid fit lets the 50 m
        anchor square, weighted as exactly known, decide the rotation of the
        whole constellation, whose ranges to it fix it badly; the prior terms let
        the widely spread Tier 2/3 relays and last known states weigh in.
    rel_std : float
        Default range standard deviation as a fraction of the range.
    min_std_m : float
        Floor of the range standard deviation [m].
    robust : bool
        Use the reweighted (outlier-robust) solver.
    tukey_c : float
        Tukey constant.
    anchor_weight : float
        Multiplier of the weight of the exactly known distances between Tier 1
        anchors, added to the problem as measurements.
    max_iter, rtol, xtol, relax : solver limits (per reweighting round) and the
        over-relaxation factor, see :func:`smacof`.
    alt_std_m : float
        Standard deviation of each agent's altitude [m]: with altitudes given, the
        horizontal ranges' std follows from it and the slant std (:func:`horizontal_std`).
    ref_c, max_ref_drops : float, int
        Anchored mode: a reference other than a Tier 1 anchor whose solved position lies
        more than ``ref_c`` of its standard deviations from where it claims to be is
        dropped and the problem solved again, at most ``max_ref_drops`` times (the worst
        first, never below two references).
        An announced relay position can be stale: the relay may have moved on an
        order this agent never heard.
    max_agents : int
        A problem of more agents is trimmed before it is solved (:meth:`_trim`): the cost
        of a solve grows with the square of its agents at least, and the ids come from
        the mesh, which anyone may fill with forged ones. A fleet below it is solved as
        it is.
    max_total_iter : int, optional
        Guttman iterations of one :meth:`solve`, the re-solves after dropped references
        included (default: what the first solve may use alone, 3 reweighting rounds of
        ``max_iter``, or ``max_iter`` when not robust). With ``max_agents`` it bounds the
        cost of a call whatever the mesh sends (:meth:`_place`).
    """

    def __init__(
        self,
        *,
        mode: str = "anchored",
        rel_std: float = 0.01,
        min_std_m: float = 0.3,
        robust: bool = True,
        tukey_c: float = 4.685,
        anchor_weight: float = 100.0,
        max_iter: int = 200,
        rtol: float = 1e-5,
        xtol: float = 0.1,
        relax: float = 1.5,
        alt_std_m: float = 1.0,
        ref_c: float = 4.0,
        max_ref_drops: int = 3,
        max_agents: int = 32,
        max_total_iter: int | None = None,
    ):
        if mode not in ("anchored", "relative"):
            raise ValueError(f"mode must be 'anchored' or 'relative', not {mode!r}")
        self.mode = mode
        self.rel_std = rel_std
        self.min_std_m = min_std_m
        self.robust = robust
        self.tukey_c = tukey_c
        self.anchor_weight = anchor_weight
        self.max_iter = max_iter
        self.rtol = rtol
        self.xtol = xtol
        self.relax = relax
        self.alt_std_m = alt_std_m
        self.ref_c = ref_c
        self.max_ref_drops = max_ref_drops
        self.max_agents = max_agents
        self.max_total_iter = ((_REWEIGHT_ROUNDS if robust else 1) * max_iter
                               if max_total_iter is None else max_total_iter)
        if self.max_total_iter < 1:
            raise ValueError(f"max_total_iter must be at least 1, not {self.max_total_iter}")
        #: solves whose problem was trimmed to ``max_agents`` (see :meth:`solve`)
        self.trimmed = 0
        self.last: dict[int, Array] = {}

    def reset(self) -> None:
        self.last.clear()

    def _start(
        self,
        ids: Sequence[int],
        D: Array,
        mask: Array,
        refs: Mapping[int, Reference],
        warm: Mapping[int, ArrayLike] | None,
    ) -> Array:
        n = len(ids)
        X0 = np.full((n, 2), np.nan)
        for k, a in enumerate(ids):
            if warm is not None and a in warm:
                X0[k] = np.asarray(warm[a], dtype=float)[:2]
            elif a in self.last:
                X0[k] = self.last[a]
            elif a in refs:
                X0[k] = refs[a].xy
        missing = np.isnan(X0[:, 0])
        if missing.any():
            C = classical_mds(complete_by_shortest_path(np.nan_to_num(D), mask))
            known = ~missing
            if known.sum() >= 2:
                R, t = rigid_align(C[known], X0[known], allow_reflection=True)
                X0[missing] = C[missing] @ R.T + t
            elif known.sum() == 1:
                X0[missing] = C[missing] - C[known][0] + X0[known][0]
            else:
                X0 = C
        # Coincident points make the Guttman transform lose a direction: spread
        # them deterministically by a millimetre.
        d = _dist(X0)
        np.fill_diagonal(d, np.inf)
        if (d < 1e-3).any():
            X0 = X0 + 1e-3 * np.stack([np.cos(np.arange(n)), np.sin(np.arange(n))], axis=1)
        return X0

    def solve(
        self,
        ids: Sequence[int],
        D: ArrayLike,
        references: Mapping[int, Reference],
        *,
        S: ArrayLike | None = None,
        z: ArrayLike | None = None,
        warm: Mapping[int, ArrayLike] | None = None,
    ) -> LocalizationResult:
        """Locate every agent of ``ids`` from their ranges.

        The steps of paper section II-C: the range and std matrices, projected to the
        horizontal (:meth:`_ranges`), with the Tier 1 anchors' known distances added
        (:meth:`_add_anchor_distances`); a start (:meth:`_start`); the SMACOF solve and
        the rigid alignment, with the references as a prior and stale ones dropped in
        anchored mode (:meth:`_place`); the quality figures: alignment RMS
        (:meth:`_RefSet.align_rms`), χ²-scaled Fisher covariance and range residuals
        (:meth:`_range_fit`).

        Parameters
        ----------
        ids : sequence of int
            Agents (row/column order of ``D``).
        D : (n, n) array
            Measured ranges [m], NaN where missing (e.g. ``RangeBook.matrix``).
        references : mapping id -> Reference
            Tier 1 anchors, hovering relays and last known / predicted states;
            they fix the global placement and, with no other start, warm-start it.
        S : (n, n) array, optional
            Range standard deviations [m] (default ``max(min_std, rel_std * d)``).
        z : (n,) array, optional
            Altitudes [m]; when given, ``D`` holds slant ranges and is projected to
            the horizontal.
        warm : mapping id -> xy, optional
            Start positions overriding the stored last solution (e.g. the Kalman
            filter's prediction).

        Returns
        -------
        LocalizationResult
        """
        ids = list(ids)
        if len(ids) > self.max_agents:
            return self._solve_trimmed(ids, D, references, S, z, warm)
        prob = self._ranges(ids, D, S, z)
        idset = set(ids)
        refs = {a: r for a, r in references.items() if a in idset}
        self._add_anchor_distances(ids, refs, prob)
        X0 = self._start(ids, prob.D, prob.mask, refs, warm)
        fit = self._place(ids, prob, refs, X0)
        X = fit.X
        cov, used, rms = self._range_fit(prob, X, fit.W, fit.refs)
        observed = used.any(axis=1)
        for k, a in enumerate(ids):
            if observed[k] or a in refs:
                self.last[a] = X[k].copy()
        return LocalizationResult(
            ids=ids,
            positions=X,
            cov=cov,
            observed=observed,
            inliers=used,
            stress=fit.res.stress,
            n_iter=fit.res.n_iter,
            rms_residual_m=rms,
            align_rms_m=fit.refs.align_rms(X),
            index={a: k for k, a in enumerate(ids)},
            dropped_refs=fit.dropped,
        )

    def _trim(self, ids: list[int], D: ArrayLike, keep: set[int]) -> list[int]:
        """The rows of ``ids`` to solve when there are more than ``max_agents``.

        First, repeatedly, every agent with at most one range that is not in ``keep`` (the
        references and the warm-started agents): such a leaf can always sit exactly at its
        one range, so it changes nobody else's solution nor their information; a forged
        ``RangeSet`` naming many ids is mostly leaves. Then, if still too many, the agents
        nearest (in hops of ranges) to the warm-started ones, ``keep`` first.
        """
        Dm = np.asarray(D, dtype=float)
        adj = np.isfinite(Dm) | np.isfinite(Dm.T)
        np.fill_diagonal(adj, False)
        alive = np.ones(len(ids), bool)
        protected = np.array([a in keep for a in ids])
        while True:
            deg = (adj & alive[None, :]).sum(axis=1)
            leaf = alive & ~protected & (deg <= 1)
            if not leaf.any():
                break
            alive &= ~leaf
        rows = [k for k in range(len(ids)) if alive[k]]
        if len(rows) <= self.max_agents:
            return rows
        # Breadth first from the warm-started agents (the solver's own), then the rest of
        # keep, then by hops; at most max_agents.
        order = [k for k in rows if protected[k]]
        seen = set(order)
        frontier = list(order)
        while frontier and len(order) < self.max_agents:
            nxt = [j for k in frontier for j in np.flatnonzero(adj[k] & alive).tolist()
                   if j not in seen]
            nxt = list(dict.fromkeys(nxt))
            seen.update(nxt)
            order.extend(nxt)
            frontier = nxt
        return sorted(order[: max(self.max_agents, int(protected.sum()))])

    def _solve_trimmed(self, ids: list[int], D: ArrayLike, references: Mapping[int, Reference],
                       S: ArrayLike | None, z: ArrayLike | None,
                       warm: Mapping[int, ArrayLike] | None) -> LocalizationResult:
        """:meth:`solve` on the rows :meth:`_trim` keeps; the others come back unobserved
        (NaN position, 1e8 m^2 variance)."""
        self.trimmed += 1
        keep = set(warm or ()) | (set(references) & set(ids))
        rows = self._trim(ids, D, keep)
        ix = np.ix_(rows, rows)
        sub = self.solve([ids[k] for k in rows], np.asarray(D, dtype=float)[ix], references,
                         S=None if S is None else np.asarray(S, dtype=float)[ix],
                         z=None if z is None else np.asarray(z, dtype=float)[rows],
                         warm=warm) if len(rows) <= self.max_agents else None
        n = len(ids)
        pos = np.full((n, 2), np.nan)
        cov = np.tile(np.eye(2) * 1e8, (n, 1, 1))
        observed = np.zeros(n, bool)
        inliers = np.zeros((n, n), bool)
        if sub is None:  # (max_agents below the references and warm ones: nothing solved)
            return LocalizationResult(ids, pos, cov, observed, inliers, math.nan, 0, math.nan,
                                      math.nan, {a: k for k, a in enumerate(ids)})
        r = np.asarray(rows)
        pos[r] = sub.positions
        cov[r] = sub.cov
        observed[r] = sub.observed
        inliers[np.ix_(r, r)] = sub.inliers
        return LocalizationResult(ids, pos, cov, observed, inliers, sub.stress, sub.n_iter,
                                  sub.rms_residual_m, sub.align_rms_m,
                                  {a: k for k, a in enumerate(ids)}, sub.dropped_refs)

    def _ranges(
        self, ids: list[int], D: ArrayLike, S: ArrayLike | None, z: ArrayLike | None
    ) -> _Ranges:
        """The symmetric (horizontal) range matrix, its stds and the pairs that have a range."""
        n = len(ids)
        D = np.array(D, dtype=float, copy=True)
        if D.shape != (n, n):
            raise ValueError(f"D is {D.shape}, expected {(n, n)}")
        # Use both directions of a pair when both arrived.
        D = np.where(np.isfinite(D) & np.isfinite(D.T), 0.5 * (D + D.T),
                     np.where(np.isfinite(D), D, D.T))
        mask = np.isfinite(D) & (D > 0)
        np.fill_diagonal(mask, False)
        D0 = np.where(mask, D, 0.0)
        if S is None:
            S = np.maximum(self.min_std_m, self.rel_std * D0)
        else:
            S = np.asarray(S, dtype=float)
            S = np.where(np.isfinite(S), S, S.T)
            S = np.maximum(np.nan_to_num(S, nan=1.0), 1e-6)
        if z is not None:
            H = horizontal_ranges(D0, z)
            S = np.where(mask, horizontal_std(D0, H, z, S, self.alt_std_m), S)
            D = np.where(mask, H, np.nan)
        return _Ranges(D=D, S=S, mask=mask, pair_w=np.ones((n, n)))

    def _add_anchor_distances(
        self, ids: list[int], refs: Mapping[int, Reference], prob: _Ranges
    ) -> None:
        """Add the Tier 1 anchors' mutual distances to ``prob`` as measurements.

        The anchors know them exactly, so they enter with ``anchor_weight`` times the
        weight of a range of ``min_std_m``: they fix the local geometry.
        """
        t1 = np.array([k for k, a in enumerate(ids) if a in refs and refs[a].tier == 1], int)
        if len(t1) > 1:
            A = np.array([refs[ids[k]].xy for k in t1], dtype=float)
            dA = _dist(A)
            p, q = np.nonzero(dA > 0)
            p, q = t1[p], t1[q]
            prob.D[p, q] = dA[dA > 0]
            prob.S[p, q] = self.min_std_m
            prob.pair_w[p, q] = self.anchor_weight
            prob.mask[p, q] = True

    def _smacof(
        self, prob: _Ranges, X_start: Array, ref_set: _RefSet, prior: bool, budget: int
    ) -> tuple[SmacofResult, Array]:
        """One solve from ``X_start`` (robust or plain), with ``ref_set`` as a prior when
        ``prior``, in at most ``budget`` Guttman iterations; returns the solution and the
        weights it used."""
        n = len(prob.D)
        pw = px = None
        if prior:
            pw = np.zeros(n)
            pw[ref_set.idx] = ref_set.tau
            px = np.zeros((n, 2))
            px[ref_set.idx] = ref_set.xy
        kw = dict(rtol=self.rtol, xtol=self.xtol, relax=self.relax, prior_w=pw, prior_xy=px)
        if self.robust:
            return robust_smacof(prob.D, prob.S, prob.mask, X_start, c=self.tukey_c,
                                 pair_w=prob.pair_w, max_iter=self.max_iter,
                                 max_total_iter=budget, **kw)
        Wf = np.where(prob.mask, prob.pair_w / (prob.S * prob.S), 0.0)
        return smacof(prob.D, Wf, X_start, max_iter=min(self.max_iter, budget), **kw), Wf

    def _place(
        self, ids: list[int], prob: _Ranges, refs: Mapping[int, Reference], X0: Array
    ) -> _Placement:
        """Solve from ``X0`` and align to the references; anchored mode drops stale ones.

        Every solve here, the re-solves after a dropped reference included, draws on one
        budget of ``max_total_iter`` Guttman iterations (by default what the first solve
        may use by itself): a re-solve gets only what the solves before it left, and none
        is started once it is spent. The cost of a call is so bounded whatever the mesh
        sends: at most ``max_total_iter`` iterations of O(n^2) each, n <= ``max_agents``,
        and at most ``1 + max_ref_drops`` solves of at most 3 reweighting rounds (their
        set-up O(n^3) each), where it was ``1 + max_ref_drops`` full solves. Forged relay
        positions can make every solve fight its prior to the iteration limit and every
        forged reference be dropped and solved for again: four solves' worth, over 50 ms.
        With the default budget a call costs no more than one genuine solve may already
        (``docs/benchmarks.md``, fuzz). The results of genuine traffic do not change: a
        call without a dropped reference is the first solve alone, with its own limits as
        before, and one with drops changes only if its solves together would need more
        than the budget (the missions measured drop none; a stale relay's case in the
        tests takes a fraction of it).
        """
        ref_set = _RefSet.of(ids, refs, [k for k, a in enumerate(ids) if a in refs])
        if self.mode == "relative" or not ref_set.idx:
            res, W = self._smacof(prob, X0, ref_set, prior=False, budget=self.max_total_iter)
            return _Placement(res, W, ref_set.align(res.X), ref_set, ())
        # Global placement by the prior-weighted majorization, started from the
        # warm start (already in the world frame); the final rigid fit only
        # removes what is left of a rotation/translation bias.
        res, W = self._smacof(prob, X0, ref_set, prior=True, budget=self.max_total_iter)
        used = res.n_iter
        X = ref_set.align(res.X)
        # A reference (not a Tier 1 anchor) the ranges put further than ref_c of its
        # own std from where it claims to be is not there (a relay that moved since
        # it was last heard): drop the worst and solve again, from this solution.
        # Two references are always kept: the rigid fit needs them.
        dropped: list[int] = []
        while (len(dropped) < self.max_ref_drops and len(ref_set.idx) > 2
               and used < self.max_total_iter):
            u = np.linalg.norm(X[ref_set.idx] - ref_set.xy, axis=1) / ref_set.std
            u[[refs[ids[k]].tier == 1 for k in ref_set.idx]] = 0.0
            j = int(np.argmax(u))
            if u[j] <= self.ref_c:
                break
            idx = list(ref_set.idx)
            dropped.append(ids[idx.pop(j)])
            ref_set = _RefSet.of(ids, refs, idx)
            res, W = self._smacof(prob, X, ref_set, prior=True,
                                  budget=self.max_total_iter - used)
            used += res.n_iter
            X = ref_set.align(res.X)
        res.n_iter = used
        return _Placement(res, W, X, ref_set, tuple(dropped))

    @staticmethod
    def _range_fit(
        prob: _Ranges, X: Array, W: Array, ref_set: _RefSet
    ) -> tuple[Array, NDArray[np.bool_], float]:
        """Covariance (Fisher information inflated by χ²/ν), the used ranges and their
        RMS residual [m] at the solution ``X`` solved with weights ``W``."""
        n = len(X)
        # Information of the used (inlier) ranges, without the anchor-distance boost.
        W_info = np.where(W > 0, W / prob.pair_w, 0.0)
        used = W_info > 0
        resid = np.where(used, prob.D - _dist(X), 0.0)
        iu = _triu(n)
        m = int(used[iu].sum())
        chi2 = float(np.sum((resid[iu] ** 2) * W_info[iu]))
        dof = m - (2 * n - 3)
        factor = max(1.0, chi2 / dof) if dof > 0 else 1.0
        cov = fisher_covariance(X, W_info, ref_set.idx, list(ref_set.std)) * factor
        rms = float(np.sqrt(np.mean(resid[iu][used[iu]] ** 2))) if m else float("nan")
        return cov, used, rms
