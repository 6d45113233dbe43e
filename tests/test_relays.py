import numpy as np
import pytest

from albatross.scenario import default_scenario
from groundstation.planner import relay_setup
from groundstation.relays import (
    RepositionTrigger,
    lattice,
    mesh_check,
    reposition_assignment,
    spine,
)


def test_both_configurations_link_every_point_of_their_half():
    s = default_scenario()
    cfgs, cmd, checks = relay_setup(s)
    assert [c.half for c in cfgs] == [0, 1]
    for cfg, chk in zip(cfgs, checks, strict=True):
        # an independent geometric check on a finer grid
        again = mesh_check(cfg.xyz(), s.fleet.base_station, s.zone.half(cfg.half),
                           s.radio.range_m, s.fixed_wing.altitude_m, resolution=5.0)
        for m in (chk, again):
            assert m.linked_fraction == 1.0
            assert m.max_first_hop <= s.radio.range_m
            assert m.max_mesh_hop <= s.radio.range_m
            assert m.disconnected == 0
        # neighbours at the design spacing (300 m), give or take the spine's slant
        xy = cfg.xyz()[:, :2]
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
        assert np.percentile(d.min(axis=1), 50) == pytest.approx(300.0, abs=1.0)
    # the far half really needs multi-hop: its lattice is > 500 m from the base
    assert checks[1].max_hops >= 3
    # only the lattice moves; the spine stays
    assert 0 < len(cmd.moves) < len(s.fleet.relays)
    assert cmd.transit_s == pytest.approx(1000.0 / s.relays.speed_mps)


def test_mesh_check_fails_without_the_spine():
    s = default_scenario()
    cfgs, _, _ = relay_setup(s)
    far = cfgs[1]
    no_spine = np.delete(far.xyz(), far.spine, axis=0)
    m = mesh_check(no_spine, s.fleet.base_station, s.zone.half(1), s.radio.range_m,
                   s.fixed_wing.altitude_m)
    assert m.linked_fraction < 1.0 and m.disconnected > 0


def test_lattice_and_spine_geometry():
    nodes = lattice((0.0, 1000.0, 0.0, 600.0), 300.0, 500.0)
    assert len(nodes) <= 8
    sp = spine(np.zeros(2), np.array([0.0, 1000.0]), 300.0)
    assert np.allclose(sp[:, 1], [300, 600, 900])


def test_assignment_minimises_the_longest_move():
    a = np.array([[0, 0], [10, 0], [20, 0]], float)
    b = np.array([[20, 0], [10, 0], [30, 0]], float)
    perm = reposition_assignment(a, b)
    moves = np.linalg.norm(a - b[perm], axis=1)
    assert moves.max() == pytest.approx(10.0)


def test_trigger_needs_every_fixed_wing_almost_done():
    t = RepositionTrigger(100.0)
    assert not t.fired(np.array([50.0, 120.0, 10.0]))
    assert t.fired(np.array([50.0, 99.0, 0.0]))
    assert not t.fired(np.array([]))
