"""Re-tasking an informed search: other vessels told apart, their visits taken out."""

import numpy as np
import pytest

from companion import wire
from groundstation.coverage import flyability_violations
from groundstation.planner import Visit
from groundstation.retask import (
    OtherVessels,
    RouteVisits,
    cleared_visit,
    new_index,
    skip_visit,
)

E, F = 4, 5
R = 76.0


def _det(t, vessel, x=500.0, y=800.0, sender=11, banked=False):
    return wire.Detection(sender=sender, seq=int(t * 10), t=t, vessel=vessel, confidence=0.8,
                          x=x, y=y, banked=banked)


def test_a_vessel_seen_three_times_as_another_type_is_identified_once():
    ov = OtherVessels(E)
    assert ov.add(_det(1.0, F)) is None
    assert ov.add(_det(1.5, F, x=505.0)) is None
    got = ov.add(_det(2.0, F, y=795.0))
    assert got is not None and got.vessel == F and got.frames == 3
    assert abs(got.x - 501.7) < 0.1 and abs(got.y - 798.3) < 0.1
    assert ov.add(_det(2.5, F)) is None  # reported once


@pytest.mark.parametrize("case", ["target near", "mixed types", "all banked", "one frame"])
def test_a_vessel_is_not_identified_on_doubtful_evidence(case):
    ov = OtherVessels(E)
    dets = [_det(t, F) for t in (1.0, 1.5, 2.0, 2.5)]
    if case == "target near":  # a target-type call 80 m away: it may be the target beside
        ov.add(_det(0.5, E, x=580.0))
    elif case == "mixed types":
        dets[1] = _det(1.5, E)
    elif case == "all banked":
        dets = [_det(t, F, banked=True) for t in (1.0, 1.5, 2.0, 2.5)]
    else:
        dets = [_det(1.0, F, sender=s) for s in (11, 11, 11)]
    assert all(ov.add(d) is None for d in dets)


def _visit(half, x, y, vel=(0.0, 0.0), extent=0.0, heading=(0.0, 1.0)):
    c = np.array([x, y], float)
    h = np.array(heading, float)
    return Visit(half, c, np.array(vel, float), extent, c - 150 * h,
                 np.stack([c - 100 * h, c + 100 * h]))


def test_the_visit_cleared_is_the_candidate_the_vessel_explains_where_it_has_moved():
    ov = OtherVessels(E)
    for t in (40.0, 40.5, 41.0):
        got = ov.add(_det(t, F, x=500.0, y=850.0))
    visits = [[_visit(0, 0.0, 400.0), _visit(0, 500.0, 800.0, vel=(0.0, 5.0))],
              [_visit(0, 560.0, 850.0, extent=60.0)]]
    # candidate (500, 800) moving 5 m/s north since t_map = 30 s: at (500, 855) by t = 41
    assert cleared_visit(visits, got, t_map=30.0) == (0, 1)
    assert cleared_visit(visits, got, t_map=30.0, done={(0, 1)}) is None  # the wide one stays


def _route():
    """A route from (0, 0) north: three passes, A and B in half 0, C in half 0 too, D in
    half 1; corners between them as a planner would put them."""
    visits = [_visit(0, 0.0, 400.0), _visit(0, 0.0, 1000.0), _visit(0, 0.0, 1600.0),
              _visit(1, 0.0, 2400.0)]
    pts = [np.array([0.0, 0.0])]
    for v in visits:
        pts += [v.leg_start, *v.spiral]
    return np.array(pts), visits


def test_skip_visit_flies_on_to_the_next_pass_and_keeps_the_rest():
    w, visits = _route()
    # flying towards A's pass (index 2); skip B: keep A, connect to C, then C and D as planned
    got = skip_visit(w, 2, np.array([0.0, 200.0]), np.array([0.0, 1.0]), visits, 1, R, 25.0)
    assert got is not None
    new, index, _ = got
    assert not any(np.allclose(p, q) for p in new for q in visits[1].spiral)
    s_c = int(np.flatnonzero(np.all(w == visits[2].spiral[0], axis=1))[0])
    assert np.array_equal(new[index[s_c]:], w[s_c:])
    assert np.array_equal(new[index[2]], w[2]) and np.array_equal(new[0], [0.0, 200.0])
    assert flyability_violations(new, R) == []
    # the same from within B's transit: straight from where the vehicle is
    new2, index2, _ = skip_visit(w, 5, np.array([0.0, 760.0]), np.array([0.0, 1.0]), visits, 1,
                                 R, 25.0)
    assert np.array_equal(new2[0], [0.0, 760.0]) and 2 not in index2
    assert np.array_equal(new2[index2[s_c]:], w[s_c:])


def test_skip_visit_refuses_a_pass_begun_or_the_last_of_a_half():
    w, visits = _route()
    pos, hd = np.array([0.0, 950.0]), np.array([0.0, 1.0])
    assert skip_visit(w, 7, pos, hd, visits, 1, R, 25.0) is None   # on B's pass already
    assert skip_visit(w, 2, pos, hd, visits, 2, R, 25.0) is None   # C leads into the next half
    assert skip_visit(w, 2, pos, hd, visits, 3, R, 25.0) is None   # D is the last visit


def test_skip_visit_moves_the_later_passes_back_along_their_candidates_velocity():
    # Half 1, the last: P off to the west, then Q and R ahead, both candidates drifting
    # east at 2 m/s. Without P they are reached sooner, where the candidates are further
    # west than the planned passes.
    c = np.array
    p, q, r = _visit(1, -300.0, 500.0), _visit(1, 0.0, 1000.0, vel=(2.0, 0.0)), \
        _visit(1, 0.0, 1600.0, vel=(2.0, 0.0))
    w = np.vstack([[0.0, 0.0], p.leg_start, p.spiral, q.leg_start, q.spiral, r.leg_start,
                   r.spiral])
    new, index, moved = skip_visit(w, 1, c([0.0, 100.0]), c([0.0, 1.0]), [p, q, r], 0, R,
                                   25.0)
    assert flyability_violations(new, R) == []
    shift = new[-1] - r.spiral[-1]
    assert shift[1] == pytest.approx(0.0) and -40.0 < shift[0] < -10.0  # 5-20 s sooner
    for m, v in ((1, q), (2, r)):
        k = int(np.argmin(np.hypot(*(new - (v.spiral[0] + shift)).T)))
        assert np.allclose(new[k:k + 2], v.spiral + shift)
        assert np.allclose(moved[m], v.spiral + shift)
        assert index[int(np.flatnonzero(np.all(w == v.spiral[0], axis=1))[0])] == k
    # a second skip finds the moved passes: R's stays where the first put it
    rv = RouteVisits([[p, q, r]], t_map=0.0)
    first = rv.skip(0, 0, w, 1, c([0.0, 100.0]), c([0.0, 1.0]), R, 25.0)
    assert first is not None and np.allclose(rv.visits[0][2].spiral, r.spiral + shift)
    k_q = int(np.argmin(np.hypot(*(first[0] - rv.visits[0][1].spiral[0]).T)))
    again = rv.skip(0, 1, first[0], k_q, first[0][k_q - 1], c([0.0, 1.0]), R, 25.0)
    assert again is not None and rv.removed == {(0, 0), (0, 1)}
    assert np.allclose(again[0][-1], rv.visits[0][2].spiral[-1])


def test_time_saved_in_the_first_half_is_flown_as_laps_before_the_second():
    # Without P (far to the west) the vehicle would be done with the first half a minute
    # early, before the relays move: it flies that minute as laps after Q, the half's last.
    c = np.array
    p, q, d = _visit(0, -800.0, 500.0), _visit(0, 0.0, 1000.0), _visit(1, 0.0, 1600.0)
    w = np.vstack([[0.0, 0.0], p.leg_start, p.spiral, q.leg_start, q.spiral, d.leg_start,
                   d.spiral])
    new, index, _ = skip_visit(w, 1, c([0.0, 100.0]), c([0.0, 1.0]), [p, q, d], 0, R, 25.0,
                               wait_toward=c([0.0, 600.0]))
    e_q = 6  # Q's pass end in w
    k = index[e_q]
    assert np.array_equal(new[k - 1:k + 1], q.spiral)
    laps = new[k + 1:index[e_q + 1]]
    assert len(laps) % 5 == 0 and len(laps) >= 10   # whole laps of the square, 2 or more
    assert np.allclose(laps[4::5], w[e_q])            # each lap ends on Q's pass end
    assert np.array_equal(new[index[e_q + 1]:], w[e_q + 1:])  # the second half as planned
    assert flyability_violations(new, R) == []


def test_new_index_of_waypoints_kept_passed_and_taken_out():
    index = {3: 1, 4: 2, 9: 5}  # 5..8 taken out, the connection from new index 3 on
    assert new_index(index, 4, heading_to=3) == 2
    assert new_index(index, 1, heading_to=3) == 0   # passed: at once
    assert new_index(index, 6, heading_to=3) == 3   # taken out: where the connection starts
