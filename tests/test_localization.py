"""Relative localization: SMACOF exact recovery, sparse matrices, outliers, warm start,
alignment and the covariance handed to the Kalman filter."""

import numpy as np
import pytest

from companion.localization import (
    Reference,
    RelativeLocalizer,
    classical_mds,
    fisher_covariance,
    horizontal_ranges,
    horizontal_std,
    rigid_align,
    robust_smacof,
    smacof,
    stress,
)


def dmat(X):
    return np.linalg.norm(X[:, None] - X[None], axis=-1)


def rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def fleet(rng):
    """17 agents as in the mission: anchors, relays 300 m apart, three fixed-wings."""
    anchors = np.array([(-25, -25), (25, -25), (25, 25), (-25, 25)], float)
    relays = np.array([(x, y) for y in (250, 550, 850) for x in (-100, -400, -700)]
                      + [(-400, 1150)], float)
    fw = np.column_stack([rng.uniform(-1000, 0, 3), rng.uniform(100, 2100, 3)])
    return np.vstack([anchors, relays, fw])


def anchor_refs(X):
    return {k: Reference(tuple(X[k]), 0.01, 1) for k in range(4)}


def test_smacof_exact_recovery_up_to_rigid_motion():
    rng = np.random.default_rng(0)
    X = rng.uniform(-500, 500, (12, 2))
    D = dmat(X)
    W = 1.0 - np.eye(12)
    start = X @ rot(0.4).T + 30.0 + rng.normal(0, 40, X.shape)  # moved and distorted
    res = smacof(D, W, start, max_iter=5000, rtol=0, xtol=1e-10)
    assert res.converged and res.stress < 1e-12 * np.sum(D**2)
    R, t = rigid_align(res.X, X)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.abs(res.X @ R.T + t - X).max() < 1e-5
    # Stress never increases along the iterations (majorization).
    s_prev = stress(start, D, W)
    Y = start
    for _ in range(20):
        Y = smacof(D, W, Y, max_iter=1, rtol=0).X
        s = stress(Y, D, W)
        assert s <= s_prev + 1e-9
        s_prev = s


def test_relaxed_update_also_converges():
    rng = np.random.default_rng(1)
    X = rng.uniform(-300, 300, (9, 2))
    D, W = dmat(X), 1.0 - np.eye(9)
    start = X + rng.normal(0, 20, X.shape)
    plain = smacof(D, W, start, max_iter=5000, rtol=0, xtol=1e-8)
    fast = smacof(D, W, start, max_iter=5000, rtol=0, xtol=1e-8, relax=1.6)
    assert fast.stress < 1e-10 and plain.stress < 1e-10
    assert fast.n_iter < plain.n_iter
    with pytest.raises(ValueError):
        smacof(D, W, start, relax=2.0)


def test_rigid_align_no_reflection():
    rng = np.random.default_rng(2)
    X = rng.normal(0, 100, (8, 2))
    Y = X @ rot(1.1).T + np.array([500.0, -20.0])
    R, t = rigid_align(X, Y, rng.uniform(0.5, 2, 8))
    assert np.allclose(R, rot(1.1)) and np.allclose(t, [500.0, -20.0])
    mirrored = X * np.array([1.0, -1.0])
    R, _ = rigid_align(mirrored, Y)
    assert np.linalg.det(R) == pytest.approx(1.0)  # best proper rotation, never a flip
    R, _ = rigid_align(mirrored, Y, allow_reflection=True)
    assert np.linalg.det(R) == pytest.approx(-1.0)


def test_horizontal_projection_and_classical_mds():
    D = np.array([[0.0, 50.0], [50.0, 0.0]])
    H = horizontal_ranges(D, [0.0, 30.0])
    assert H[0, 1] == pytest.approx(40.0) and H[1, 1] == 0.0
    assert horizontal_ranges([[0, 10.0], [10.0, 0]], [0, 20.0])[0, 1] == 0.0  # clipped
    X = np.random.default_rng(3).normal(0, 50, (6, 2))
    C = classical_mds(dmat(X))
    assert np.allclose(dmat(C), dmat(X))


def test_horizontal_std_of_steep_pairs():
    D = np.array([[0.0, 100.0, 1000.0], [100.0, 0.0, 1000.0], [1000.0, 1000.0, 0.0]])
    z = [0.0, 80.0, 0.0]
    H = horizontal_ranges(D, z)
    S = np.ones((3, 3))
    Sh = horizontal_std(D, H, z, S, alt_std_m=0.0)
    assert Sh[0, 1] == pytest.approx(100.0 / 60.0)  # h = 60 m from d = 100 m
    assert Sh[0, 2] == pytest.approx(1.0)            # a level pair keeps the slant std
    Sh = horizontal_std(D, H, z, S, alt_std_m=2.0)
    assert Sh[0, 1] == pytest.approx(np.hypot(100.0, 80.0 * np.sqrt(2) * 2.0) / 60.0)


def test_fix_of_an_aircraft_climbing_over_the_anchors_is_consistent():
    """Just after take-off the aircraft is 60-90 m above the 50 m anchor square: its
    horizontal ranges to the anchors are short and steep, and an altitude a metre off moves
    them by metres. The fix must say so in its covariance (what the Kalman filter's
    innovation gate trusts), not claim the slant ranges' 1 %."""
    rng = np.random.default_rng(11)
    anchors = [(-25, -25), (25, -25), (25, 25), (-25, 25)]
    relays = [(-300, 250), (300, 300), (0, 600)]
    X = np.array(anchors + relays + [(20.0, 40.0)], float)
    z_true = np.array([2.0] * 4 + [60.0] * 3 + [75.0])
    refs = {k: Reference(tuple(X[k]), 0.01, 1) for k in range(4)}
    refs.update({k: Reference(tuple(X[k]), 3.0, 2) for k in range(4, 7)})
    T = np.sqrt(dmat(X) ** 2 + (z_true[:, None] - z_true[None]) ** 2)
    nees = []
    for _ in range(80):
        D = T * (1 + 0.01 * rng.standard_normal(T.shape))
        D = np.triu(D, 1) + np.triu(D, 1).T
        z = z_true + rng.normal(0.0, 1.0, len(z_true))   # barometric altitudes, 1 m std
        res = RelativeLocalizer().solve(range(8), D, refs, z=z)
        e = res.positions[7] - X[7]
        nees.append(e @ np.linalg.solve(res.cov[7], e))
    assert np.mean(nees) < 4.0  # ~2 when the covariance covers the error


def test_localizer_exact_on_noiseless_sparse_fleet():
    rng = np.random.default_rng(4)
    X = fleet(rng)
    D = dmat(X)
    D[D > 1200.0] = np.nan  # sparse: beyond the ranging radius
    drop = np.triu(rng.random(D.shape) < 0.15, 1)
    D[drop | drop.T] = np.nan  # and random dropouts
    assert np.isnan(D).sum() >= 40  # at least 20 of the 136 pairs missing
    n = len(X)
    warm = {k: X[k] + rng.normal(0, 20, 2) for k in range(n)}
    for mode in ("anchored", "relative"):
        loc = RelativeLocalizer(mode=mode, xtol=1e-7, rtol=0, max_iter=20000)
        res = loc.solve(range(n), D, anchor_refs(X), S=np.full((n, n), 1.0), warm=warm)
        assert np.abs(res.positions - X).max() < 1e-3, mode
        assert res.rms_residual_m < 1e-3 and res.observed.all()


def noisy(X, rng, rel=0.01, outliers=0.0):
    n = len(X)
    T = dmat(X)
    D = T * (1 + rel * rng.standard_normal((n, n)))
    bad = np.triu(rng.random((n, n)) < outliers, 1)
    D[bad] = T[bad] * (1 + rng.uniform(0.1, 1.0, bad.sum()))
    D = np.triu(D, 1) + np.triu(D, 1).T
    D[T > 1200] = np.nan
    return D, bad


def field_refs(X, rng):
    refs = anchor_refs(X)
    for k in range(4, 14):
        refs[k] = Reference(tuple(X[k] + rng.normal(0, 3, 2)), 3.0, 2)
    for k in range(14, 17):
        refs[k] = Reference(tuple(X[k] + rng.normal(0, 15, 2)), 15.0, 0)
    return refs


def test_outliers_are_rejected():
    rng = np.random.default_rng(5)
    err = {"clean": [], "robust": [], "plain": []}
    caught = []
    for _ in range(12):
        X = fleet(rng)
        refs = field_refs(X, rng)
        Dc, _ = noisy(X, np.random.default_rng(rng.integers(1 << 30)))
        Do, bad = noisy(X, np.random.default_rng(rng.integers(1 << 30)), outliers=0.1)
        err["clean"].append(np.abs(RelativeLocalizer().solve(range(17), Dc, refs).positions - X))
        r = RelativeLocalizer().solve(range(17), Do, refs)
        err["robust"].append(np.abs(r.positions - X))
        p = RelativeLocalizer(robust=False).solve(range(17), Do, refs)
        err["plain"].append(np.abs(p.positions - X))
        measured_bad = bad & np.isfinite(Do)
        caught.append((~r.inliers[measured_bad]).mean())
    med = {k: float(np.median(np.concatenate(v))) for k, v in err.items()}
    assert med["robust"] <= 2.0 * med["clean"]
    assert med["plain"] > 2.0 * med["robust"]  # without reweighting the outliers hurt
    assert np.mean(caught) > 0.9


def test_warm_start_from_last_solution():
    rng = np.random.default_rng(6)
    X = fleet(rng)
    D, _ = noisy(X, rng)
    refs = field_refs(X, rng)
    loc = RelativeLocalizer(xtol=0.01)
    loc.solve(range(17), D, refs)
    assert set(loc.last) == set(range(17))
    # Next second: the fixed-wings moved 25 m; they have no prior now, only the
    # stored last solution as a start.
    X2 = X.copy()
    X2[14:] += np.array([0.0, 25.0])
    D2, _ = noisy(X2, rng)
    refs2 = {k: r for k, r in refs.items() if k < 14}
    n_ranges = np.isfinite(D2).sum(axis=1) - 1
    fixed = (np.arange(17) >= 14) & (n_ranges >= 3)
    assert fixed.any()
    second = loc.solve(range(17), D2, refs2)
    err = np.linalg.norm(second.positions - X2, axis=1)
    assert np.median(err) < 5.0 and (err[fixed] < 20.0).all()
    # A cold solver has no start for the fixed-wings: classical MDS of the
    # shortest-path completion places them, and those the ranges fix come out right.
    cold = RelativeLocalizer(xtol=0.01).solve(range(17), D2, refs2)
    err_cold = np.linalg.norm(cold.positions - X2, axis=1)
    assert (err_cold[fixed] < 30.0).all()


def test_warm_start_picks_the_right_local_minimum():
    # An agent ranged by only two others has two solutions, mirror images across
    # the line through them: the warm start decides which one SMACOF finds.
    X = np.array([[0.0, 0.0], [400.0, 0.0], [0.0, 400.0], [400.0, 400.0], [200.0, 150.0]])
    D = dmat(X)
    D[4, 2] = D[2, 4] = D[4, 3] = D[3, 4] = np.nan  # agent 4 hears agents 0 and 1 only
    refs = {k: Reference(tuple(X[k]), 0.01, 1) for k in range(4)}
    mirror = np.array([200.0, -150.0])
    near_truth = RelativeLocalizer(xtol=1e-6).solve(
        range(5), D, refs, warm={4: X[4] + [30.0, 40.0]})
    near_mirror = RelativeLocalizer(xtol=1e-6).solve(
        range(5), D, refs, warm={4: mirror + [30.0, -40.0]})
    assert np.linalg.norm(near_truth.position(4) - X[4]) < 0.01
    assert np.linalg.norm(near_mirror.position(4) - mirror) < 0.01
    # Its covariance says it is only determined locally, not that it is unknown.
    assert np.isfinite(near_truth.covariance(4)).all()


def test_covariance_is_consistent_with_the_errors():
    rng = np.random.default_rng(8)
    X = fleet(rng)
    errs, covs = [], []
    for _ in range(60):
        D, _ = noisy(X, rng)
        refs = field_refs(X, rng)
        res = RelativeLocalizer().solve(range(17), D, refs)
        errs.append(res.positions[14:] - X[14:])
        covs.append(res.cov[14:])
        c = res.cov
        assert np.allclose(c, c.transpose(0, 2, 1))
        assert (np.linalg.eigvalsh(c) > 0).all()
    e = np.array(errs)  # (trials, 3, 2)
    C = np.mean(covs, axis=0)
    # Normalised squared error (NEES) per fixed-wing: ~2 for a consistent estimate.
    nees = np.mean([[ei @ np.linalg.solve(Ci, ei) for ei, Ci in zip(t, C, strict=True)]
                    for t in e])
    assert 0.7 < nees < 4.0
    # Tier 1 anchors are pinned to their known positions.
    assert res.cov[:4, 0, 0].max() < 0.01


def test_unranged_agent_is_flagged_not_fatal():
    rng = np.random.default_rng(9)
    X = fleet(rng)
    D, _ = noisy(X, rng)
    D[16, :] = D[:, 16] = np.nan
    D[16, 16] = 0.0
    res = RelativeLocalizer().solve(range(17), D, field_refs(X, rng))
    assert not res.observed[16] and res.observed[:16].all()
    assert res.covariance(16)[0, 0] > 100.0  # only its prior (15 m) left
    assert np.isfinite(res.positions).all()
    with pytest.raises(ValueError):
        RelativeLocalizer().solve(range(3), np.zeros((4, 4)), {})


def test_fisher_covariance_simple_case():
    # One agent ranged from two fixed points at right angles: variance s^2 per axis.
    X = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    W = np.zeros((3, 3))
    W[0, 1] = W[1, 0] = W[0, 2] = W[2, 0] = 1.0 / 4.0  # s = 2 m
    cov = fisher_covariance(X, W, [1, 2], [1e-4, 1e-4])
    assert np.allclose(cov[0], 4.0 * np.eye(2), rtol=1e-3)


def test_robust_smacof_returns_rejected_weights():
    X = np.array([[0, 0], [100, 0], [0, 100], [100, 100], [50, 160]], float)
    D = dmat(X)
    D[0, 3] = D[3, 0] = 400.0  # one gross outlier
    mask = ~np.eye(5, dtype=bool)
    res, W = robust_smacof(D, np.full((5, 5), 0.5), mask, X + 3.0)
    assert W[0, 3] == 0.0 and (W[mask & (D != 400.0)] > 0).all()
    R, t = rigid_align(res.X, X)
    assert np.abs(res.X @ R.T + t - X).max() < 0.05


def test_end_to_end_ranges_over_the_mesh():
    """SITL ranging -> RangeSet over the radio mesh -> one fixed-wing's solve."""
    from albatross.clock import SimClock
    from companion import wire
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from companion.ranging import RangeBook
    from sitl.radio.channel import ChannelParams
    from sitl.radio.radio_bus import RadioBus
    from sitl.radio.sim_ranging import SimRanging

    rng = np.random.default_rng(10)
    X = fleet(rng)
    X[14:] = [(-300.0, 700.0), (-600.0, 400.0), (-200.0, 1000.0)]  # inside the mesh
    z = np.array([10.0] * 4 + [30.0] * 10 + [100.0] * 3)
    truth = {k: np.array([*X[k], z[k]]) for k in range(17)}
    clock = SimClock()
    hub = MemoryHub()
    world = SimRanging(lambda: truth, np.random.default_rng(11))
    agents = {}
    for k in range(17):
        bus = RadioBus(hub.connect(k), lambda: truth, clock, 12, ChannelParams(loss=False))
        node = MeshNode(bus, MeshRouter(k, relay=4 <= k < 14))
        book = RangeBook()
        node.on(wire.RangeSet, book.add_range_set)
        agents[k] = (node, book, world.source(k))
    me = 15
    for step in range(3):
        clock.set(float(step))
        for k, (node, book, src) in agents.items():
            book.add_many(src.read(clock.now()))
            book.set_altitude(k, z[k], clock.now())
            node.send(book.own_range_set(k, node.next_seq(), clock.now(), z[k],
                                         since=clock.now()))
        hub.poll_all()
    node, book, _ = agents[me]
    D, S = book.matrix(range(17), clock.now())
    assert np.isfinite(D).sum() > 17 + 2 * 60  # it heard far more than its own ranges
    refs = field_refs(X, rng)
    res = RelativeLocalizer().solve(range(17), D, refs, S=S, z=book.altitude_vector(range(17)))
    assert np.linalg.norm(res.position(me) - X[me]) < 10.0
    assert res.covariance(me)[0, 0] < 100.0


def test_anchor_tiers_from_the_range_graph():
    from companion.localization import anchor_tiers

    X = fleet(np.random.default_rng(11))
    X[13] = (-400.0, 1800.0)  # a relay beyond the anchors' 1200 m
    D = dmat(X)
    D[D > 1200.0] = np.nan
    tiers = anchor_tiers(range(17), D, tier1=range(4), hovering=range(4, 14))
    assert all(tiers[k] == 1 for k in range(4))
    assert tiers[4] == 2 and tiers[13] == 3
    assert not any(k in tiers for k in range(14, 17))  # fixed-wings are never anchors


def test_smacof_separates_coincident_starting_points():
    """Two agents warm-started at the same point (fixed-wings on one runway) get a finite
    solution: the Guttman transform's 0/0 is 0, not NaN."""
    from companion.localization import smacof

    truth = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0], [60.0, 40.0], [30.0, 70.0]])
    D = np.hypot(*(truth[:, None] - truth[None]).transpose(2, 0, 1))
    X0 = truth.copy()
    X0[3] = X0[4] = (40.0, 40.0)
    with np.errstate(invalid="raise", divide="raise"):
        res = smacof(D, np.ones_like(D) - np.eye(5), X0, max_iter=300)
    assert np.all(np.isfinite(res.X))
    assert res.stress < 1.0


def test_a_reference_the_ranges_contradict_is_dropped():
    # A relay that moved on an order this agent never heard: its announced position is
    # 150 m from where it now is, and its ranges are measured where it is. The aircraft
    # are at the far edge of the relays, where that relay is among the few they range to.
    rng = np.random.default_rng(21)
    errs, errs_kept = [], []
    for _ in range(8):
        X = fleet(rng)
        X[14:, 1] = rng.uniform(1500, 2000, 3)
        refs = {k: r for k, r in field_refs(X, rng).items() if r.tier > 0}
        refs[13] = Reference((X[13, 0] + 150.0, X[13, 1]), 8.0, 3)
        D, _ = noisy(X, np.random.default_rng(rng.integers(1 << 30)))
        res = RelativeLocalizer().solve(range(17), D, refs)
        assert res.dropped_refs == (13,)
        errs.append(np.abs(res.positions[14:] - X[14:]).max())
        # The iteration budget shared by the re-solves is far from binding here: the
        # same result as with no budget at all.
        free = RelativeLocalizer(max_total_iter=10**9).solve(range(17), D, refs)
        assert free.n_iter < RelativeLocalizer().max_total_iter
        assert np.array_equal(free.positions, res.positions)
        assert np.array_equal(free.cov, res.cov)
        kept = RelativeLocalizer(max_ref_drops=0).solve(range(17), D, refs)
        assert kept.dropped_refs == ()
        errs_kept.append(np.abs(kept.positions[14:] - X[14:]).max())
    assert np.median(errs_kept) > 2.0 * np.median(errs), (errs, errs_kept)
    # Consistent references are all kept.
    X = fleet(rng)
    D, _ = noisy(X, np.random.default_rng(3))
    assert RelativeLocalizer().solve(range(17), D, field_refs(X, rng)).dropped_refs == ()
    # Without anchors, two references are kept whatever they say (the rigid fit needs two).
    two = {5: Reference(tuple(X[5] + 200.0), 8.0, 3), 6: Reference(tuple(X[6]), 8.0, 3)}
    res = RelativeLocalizer().solve(range(17), D, two)
    assert res.dropped_refs == () and np.all(np.isfinite(res.positions))


def test_forged_references_and_ranges_share_one_iteration_budget(monkeypatch):
    # What a forger on the mesh can send: RangeSets from four relays with made-up ranges and
    # five relays' positions announced hundreds of metres from where they are. Each such
    # reference the solution contradicts is dropped and solved for again; every solve of
    # the call draws on one budget of Guttman iterations, so together they cost at most
    # that many, whatever was forged.
    import companion.localization as loc_mod

    iters = []
    real = loc_mod.smacof

    def counted(*args, **kwargs):
        r = real(*args, **kwargs)
        iters.append(r.n_iter)
        return r

    monkeypatch.setattr(loc_mod, "smacof", counted)
    assert RelativeLocalizer().max_total_iter == 3 * 200  # the first solve's own limit
    budget, exceeded = 60, 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        X = fleet(rng)
        D, _ = noisy(X, np.random.default_rng(seed + 100))
        F = rng.uniform(50, 1200, (4, 17))
        D[4:8], D[:, 4:8] = F, F.T
        np.fill_diagonal(D, 0.0)
        refs = field_refs(X, rng)
        for k in (5, 6, 7, 8, 9):
            refs[k] = Reference(tuple(X[k] + rng.uniform(-400, 400, 2)), 3.0, 2)
        iters.clear()
        free = RelativeLocalizer(max_total_iter=10**9).solve(range(17), D, refs)
        assert free.dropped_refs  # the forged positions are caught ...
        exceeded += sum(iters) > budget  # ... at a cost over the budget
        for loc in (RelativeLocalizer(max_total_iter=budget), RelativeLocalizer()):
            iters.clear()
            res = loc.solve(range(17), D, refs)
            assert sum(iters) == res.n_iter <= loc.max_total_iter
            # at most 1 + max_ref_drops solves of at most 3 reweighting rounds each
            assert len(iters) <= 3 * (1 + loc.max_ref_drops)
            assert len(res.dropped_refs) <= loc.max_ref_drops
            assert np.all(np.isfinite(res.positions))
    assert exceeded >= 4
