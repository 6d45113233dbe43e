"""The radar candidates' probabilities of being the target (groundstation.candidate_prior)."""

import numpy as np
import pytest

from albatross.config import ConfigError
from albatross.scenario import default_scenario, place_vessels
from groundstation.candidate_prior import (
    TRACK_VAR_M2,
    identified,
    load_vessel_sizes,
    target_probabilities,
)
from groundstation.candidates import Candidate


def _return(length_m, revolutions, n_rev=12, noise_m2=60.0):
    """A candidate whose returns look like a hull of ``length_m``: painted on
    ``revolutions`` of ``n_rev``, spread along its axis as the model expects."""
    along = noise_m2 + TRACK_VAR_M2 + length_m**2 / 12
    return Candidate(0.0, 0.0, 0.0, 0.0, 0.9, 20, revolutions, 0.3, revolutions, n_rev,
                     along, noise_m2, revolutions)


def test_the_station_knows_the_simulated_types_lengths():
    from sitl.world.vessels import VESSEL_TYPES

    assert load_vessel_sizes() == {k: v.length_m for k, v in VESSEL_TYPES.items()}


def test_a_return_of_the_targets_size_ranks_above_smaller_and_bigger_ones():
    cands = [_return(5.0, 7), _return(8.0, 9), _return(13.0, 11), _return(45.0, 12)]
    p = target_probabilities(cands, default_scenario())
    assert p.sum() == pytest.approx(1.0)
    assert int(np.argmax(p)) == 2
    assert p[2] > 2 * max(p[0], p[1], p[3])
    # the same return painted more often is more likely a bigger hull, the target's
    assert target_probabilities([_return(8.0, 7), _return(8.0, 11)], default_scenario())[1] \
        > 0.5


def test_candidates_without_returns_statistics_are_equally_likely():
    cands = [Candidate(float(i), 0.0, 0.0, 0.0, 0.9, 10, 5) for i in range(4)]
    assert np.allclose(target_probabilities(cands, default_scenario()), 0.25)
    assert target_probabilities([], default_scenario()).shape == (0,)


def test_identified_as_another_vessel_is_zero_and_the_rest_renormalised():
    p = np.array([0.1, 0.5, 0.4])
    q = identified(p, 1)
    assert q[1] == 0.0 and q.sum() == pytest.approx(1.0)
    assert q[0] / q[2] == pytest.approx(0.25)
    assert np.array_equal(identified(q, [0, 2]), np.zeros(3))
    assert p[1] == 0.5  # not changed in place


def test_simulated_radar_candidates_carry_strength_and_spread():
    from groundstation.planner import informed_plan
    from sitl.world.radar import simulate_radar

    s = default_scenario()
    rng = np.random.default_rng(0)
    scans, _ = simulate_radar(s, place_vessels(s, rng), rng)
    plan = informed_plan(s, [sc.returns() for sc in scans], s.radar.duration_s,
                         np.random.default_rng(0))
    info = plan.informed
    assert len(info.p_target) == len(info.candidates) > 0
    assert sum(info.p_target) == pytest.approx(1.0)
    for c in info.candidates:
        assert 0 < c.revolutions <= c.map_revolutions == len(scans)
        assert c.n_along >= 3 and np.isfinite(c.extent_m)


def test_a_sizes_file_missing_a_type_names_the_file(tmp_path):
    f = tmp_path / "sizes.toml"
    f.write_text("[A]\nlength_m = 5.0\n")
    with pytest.raises(ConfigError, match="sizes.toml.*missing"):
        load_vessel_sizes(f)
    f.write_text("[A]\nlength_m = -5.0\n")
    with pytest.raises(ConfigError, match="sizes.toml.*length_m"):
        load_vessel_sizes(f)


def test_a_visit_identified_as_another_vessel_weighs_nothing_in_a_replan():
    from groundstation.planner import Visit
    from groundstation.retask import RouteVisits

    def visit(y, p):
        c = np.array([0.0, y])
        return Visit(0, c, np.zeros(2), 0.0, c - [0, 150], np.stack([c - [0, 100], c + [0, 100]]),
                     p_target=p)

    rv = RouteVisits([[visit(400, 0.5), visit(900, 0.3)], [visit(600, 0.2)]], t_map=0.0)
    rv.skip(0, 0, np.zeros((2, 2)), 1, np.zeros(2), np.array([0.0, 1.0]), 76.0, 25.0)
    assert [v.p_target for r in rv.visits for v in r] == pytest.approx([0.0, 0.6, 0.4])
