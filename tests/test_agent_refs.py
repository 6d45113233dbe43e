"""Which announced positions a fixed-wing's localization takes as references."""

from companion import wire
from companion.agent import MeshAgent, OwnState
from companion.bus import MemoryHub
from companion.mesh import MeshNode, MeshRouter

FW, R_STAY, R_MOVED, R_TRANSIT = 11, 21, 22, 23
TIER1 = {1: (-25.0, -25.0), 2: (25.0, -25.0), 3: (25.0, 25.0), 4: (-25.0, 25.0)}


class _NoRanges:
    def read(self, t):
        return []


def _agent():
    hub = MemoryHub()
    node = MeshNode(hub.connect(FW), MeshRouter(FW, relay=False))
    return MeshAgent(node, wire.Role.FIXED_WING, _NoRanges(), lambda: OwnState(500.0, 800.0, 100.0),
                     TIER1, relay_ids={R_STAY, R_MOVED, R_TRANSIT})


def _estimate(agent, t, x, y, tier):
    return wire.PositionEstimate(sender=agent, seq=int(t), t=t, agent=agent, tier=tier, x=x, y=y,
                                 cov_xx=9.0, cov_yy=9.0)


def test_hovering_relays_stay_references_when_no_longer_heard():
    a = _agent()
    # R_STAY hovers where it was put and is never ordered; R_MOVED was ordered to
    # (900, 900) and has announced itself there; R_TRANSIT was ordered since it spoke.
    a._on_estimate(_estimate(R_STAY, 100.0, 300.0, 300.0, 2))
    a._on_reposition(wire.RelayReposition(sender=0, seq=1, t=50.0, target=R_MOVED,
                                          x=900.0, y=900.0, z=30.0))
    a._on_estimate(_estimate(R_MOVED, 100.0, 905.0, 897.0, 3))
    a._on_estimate(_estimate(R_TRANSIT, 100.0, 600.0, 300.0, 2))
    a._on_reposition(wire.RelayReposition(sender=0, seq=2, t=101.0, target=R_TRANSIT,
                                          x=900.0, y=100.0, z=30.0))
    fresh = a._references(105.0)
    assert {R_STAY, R_MOVED} <= set(fresh) and R_TRANSIT not in fresh
    assert fresh[R_STAY].tier == 2 and fresh[R_STAY].xy == (300.0, 300.0)
    # Beyond the mesh for 40 s: the hovering relays are where they were.
    stale = a._references(140.0)
    assert {R_STAY, R_MOVED} <= set(stale) and R_TRANSIT not in stale
    assert set(TIER1) <= set(stale)
    # ... but not forever.
    assert R_STAY not in a._references(100.0 + a.hover_ref_age_s + 1.0)


def test_a_relay_in_transit_is_a_reference_only_while_its_announcement_is_fresh():
    a = _agent()
    a._on_reposition(wire.RelayReposition(sender=0, seq=1, t=50.0, target=R_MOVED,
                                          x=900.0, y=900.0, z=30.0))
    # announced on its way (far from where it was sent): it moves on at ~10 m/s
    a._on_estimate(_estimate(R_MOVED, 60.0, 600.0, 600.0, 3))
    assert R_MOVED in a._references(60.0 + a.period_s)
    assert R_MOVED not in a._references(60.0 + 2 * a.period_s)


def test_own_reference_geometry_bound():
    from companion.agent import MAX_OWN_STD_M, _own_reference_std

    square = [(xy, 0.01, 9.0) for xy in TIER1.values()]
    # 900 m from the 50 m anchor square: the ranges fix the distance, not the bearing
    assert _own_reference_std((900.0, 300.0), square) > 2 * MAX_OWN_STD_M
    spread = square + [((600.0, 900.0), 3.0, 6.0), ((1200.0, -200.0), 3.0, 6.0)]
    assert _own_reference_std((900.0, 300.0), spread) < 15.0
    assert _own_reference_std((900.0, 300.0), []) == float("inf")


def _fixes_along(a, me, t0, n, x0, y0, vx, vy, jitter=None):
    """Feed ``n`` 1 Hz fixes along a straight track to the gate; the fixes it returned."""
    import numpy as np

    from companion.estimator import PositionFix

    rng = np.random.default_rng(4)
    out = []
    for k in range(n):
        t = t0 + k
        dx, dy = (jitter(k) if jitter else rng.normal(0.0, 2.0, 2))
        f = a._gate(PositionFix(t, x0 + vx * k + dx, y0 + vy * k + dy, ((16.0, 0.0), (0.0, 16.0))),
                    me)
        if f is not None:
            out.append(f)
    return out


def test_a_filter_with_a_wrong_velocity_is_restarted_by_fixes_that_agree_with_each_other():
    # The filter is 300 m off and believes 15 m/s north; the aircraft flies 25 m/s
    # north-north-west. Its fixes never move as the filter says, but after stale_s of
    # rejections a run of them that move as each other restarts it.
    a = _agent()
    a._last_accepted_t = 99.0
    me = OwnState(0.0, 0.0, 100.0, 0.0, 15.0, pos_std=10.0)
    got = _fixes_along(a, me, 100.0, 40, 300.0, 0.0, -3.0, 25.0)
    assert got and got[0].reset
    assert got[0].t <= 100.0 + a.stale_s + a.max_rejected + 1
    assert abs(got[0].vx + 3.0) < 3.0 and abs(got[0].vy - 25.0) < 3.0
    # Fixes that jump about (a wrong local minimum one second, another the next) never do.
    b = _agent()
    b._last_accepted_t = 99.0
    assert _fixes_along(b, me, 100.0, 40, 300.0, 0.0, -3.0, 25.0,
                        jitter=lambda k: (150.0 * (k % 2), -120.0 * (k % 3 == 0))) == []
