"""Target search: confirmation logic, and whole short searches in lockstep SITL (small zone)
with rendered cameras and the shipped detector in the loop."""

import csv
import json
import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from albatross.config import dump_toml
from albatross.nodes import node_ids
from albatross.scenario import Zone, default_scenario, place_vessels
from companion import wire
from groundstation.confirm import TargetConfirmer
from sitl.missions.experiments import _SEARCH_FIELDS, search_experiment, summarise_search
from sitl.missions.mission import run_search, truth_at

E = 4  # wire index of type E


def det(t, x, y, vessel=E, conf=0.8, sender=101, seq=[0], banked=False):  # noqa: B006
    seq[0] += 1  # a counter shared by every call
    return wire.Detection(sender=sender, seq=seq[0], t=t, vessel=vessel, confidence=conf,
                          x=x, y=y, banked=banked)


def test_frames_taken_steeply_banked_cannot_confirm_on_their_own():
    """Search layout 70: a tug called E on three frames of one steep turn was confirmed.
    Such detections still join the cluster, but one frame within the bank envelope is
    needed, and once it comes the banked frames count."""
    c = TargetConfirmer("E", radius_m=50, min_hits=3)
    for t in (1.0, 1.5, 2.0, 2.5):
        assert c.add(det(t, 100, 100, banked=True), t + 0.1) is None
    got = c.add(det(3.0, 102, 99), 3.1)
    assert got is not None and got.hits == 5 and got.first_detection_t == 1.0
    with pytest.raises(ValueError, match="min_level_hits"):
        TargetConfirmer("E", min_hits=3, min_level_hits=4)


def test_confirmer_needs_repeated_consistent_detections_of_the_target_type():
    c = TargetConfirmer("E", radius_m=50, min_hits=3)
    assert c.add(det(1.0, 100, 100), 1.1) is None
    # the same frame twice (two boxes) does not count twice
    assert c.add(det(1.0, 105, 100), 1.1) is None
    # another type at the same place does not count at all
    assert c.add(det(2.0, 100, 100, vessel=2), 2.1) is None
    # far away: a separate cluster
    assert c.add(det(2.0, 400, 100), 2.1) is None
    assert c.add(det(3.0, 98, 104), 3.1) is None
    got = c.add(det(4.0, 102, 96), 4.2)
    assert got is not None and got.t == 4.2 and got.hits == 4
    assert math.hypot(got.x - 101, got.y - 100) < 5
    assert got.first_detection_t == 1.0
    assert c.add(det(9.0, 500, 500), 9.0) is got  # stays confirmed


def test_the_confirmed_position_is_where_the_target_was_when_seen():
    """Parallel search layout 60: three detections 7-13 m from a target at 3 m/s, frames at
    349-352 s, reached the ground station resent, confirming at 385 s; the target was 105 m
    on by then. The confirmation gives the time its position is the target's at: the
    detections' confidence-weighted mean frame time, as the position is their mean (the
    evidence they must hold is another test's)."""
    c = TargetConfirmer("E", radius_m=50, min_hits=3, min_evidence=0.0)
    for t, y, conf in ((349.0, 2209.0, 0.9), (350.0, 2212.0, 0.3), (351.0, 2215.0, 0.3)):
        got = c.add(det(t, 550.0, y, conf=conf), 385.0)
    assert got is not None and got.t == 385.0
    # weighted by confidence (a plain mean would say 350 s, 2212 m): 3 m/s north
    assert got.seen_t == pytest.approx(349.6) and got.y == pytest.approx(2209.0 + 3 * 0.6)


def test_a_zero_confidence_detection_is_taken_without_dividing_by_zero():
    from groundstation.retask import OtherVessels

    c = TargetConfirmer("E", min_hits=1, min_evidence=0.0, min_margin=0)
    got = c.add(det(1.0, 100.0, 200.0, conf=0.0), 1.5)
    assert got is not None and (got.x, got.y, got.seen_t) == pytest.approx((100.0, 200.0, 1.0))
    others = OtherVessels(E)
    others.add(det(1.0, 300.0, 200.0, vessel=2, conf=0.0))
    assert (others.clusters[0].x, others.clusters[0].y) == pytest.approx((300.0, 200.0))


def test_truth_is_interpolated_along_the_target_track():
    track = [(0.0, 0.0, 0.0), (1.0, 3.0, 0.0), (2.0, 3.0, 4.0)]
    assert truth_at(track, 0.5) == pytest.approx((1.5, 0.0))
    assert truth_at(track, 1.75) == pytest.approx((3.0, 3.0))
    assert truth_at(track, -1.0) == (0.0, 0.0) and truth_at(track, 9.0) == (3.0, 4.0)


def test_confirmer_does_not_confirm_a_vessel_mostly_seen_as_another_type():
    c = TargetConfirmer("E", min_hits=3)
    F = 5
    for k in range(10):  # an F, called F ten times ...
        c.add(det(float(k), 500, 500, vessel=F, conf=0.8), float(k))
    for k in range(3):  # ... and E three times: not the target
        assert c.add(det(10.0 + k, 505, 498, conf=0.6), 10.0 + k) is None
    assert c.type_share(500, 500) == pytest.approx(3 / 13)
    # the real E elsewhere, mostly seen as E (once as D)
    c.add(det(20.0, -300, 900, vessel=3), 20.0)
    for k in range(2):
        assert c.add(det(21.0 + k, -302, 903), 21.0 + k) is None
    got = c.add(det(23.0, -298, 899), 23.0)
    assert got is not None and math.hypot(got.x + 300, got.y - 900) < 5


def test_a_vessel_beside_the_target_is_no_vote_against_it():
    """Search layout 98: the target E and an F 35 m from it, both called in the same frames
    from take-off on (the F as often as the E, and more strongly): the F is another vessel
    (farther from every E call than a vessel could have moved), so the E is confirmed on its
    own calls. The same F calls at the E's place would be its own type's votes (the
    F-called-E case) and are counted, and so are an F's calls left behind on its track at up
    to 3 m/s (one vessel, moving)."""
    F = 5
    c = TargetConfirmer("E", min_hits=3)
    got = None
    for k in range(4):
        t = 4.7 + 0.52 * k
        c.add(det(t, -420.0 + 35.0, 220.0, vessel=F, conf=0.8), t)
        c.add(det(t + 0.01, -420.0 + 35.0, 221.0, vessel=F, conf=0.7), t)
        got = c.add(det(t, -420.0, 220.0, conf=0.75), t)
        if got is not None:
            break
    assert got is not None and abs(got.x + 420.0) < 1.0 and got.hits == 3
    # before: every detection within the 50 m radius counted, the F's too
    assert c.type_counts(-420.0, 220.0) == (3, 6)
    # the same F calls where the E calls are: the vessel's own votes, not confirmed
    c = TargetConfirmer("E", min_hits=3)
    for k in range(4):
        t = 4.7 + 0.52 * k
        c.add(det(t, -418.0, 221.0, vessel=F, conf=0.8), t)
        c.add(det(t + 0.01, -419.0, 219.0, vessel=F, conf=0.7), t)
        assert c.add(det(t, -420.0, 220.0, conf=0.75), t) is None
    # an F called F for 10 s while it moved 30 m at 3 m/s, then E where it now is
    c = TargetConfirmer("E", min_hits=3)
    for k in range(20):
        c.add(det(0.5 * k, 0.0, 1.5 * k, vessel=F, conf=0.8), 0.5 * k)
    for k in range(3):
        assert c.add(det(10.0 + 0.5 * k, 0.0, 30.0 + 1.5 * k, conf=0.8), 10.0 + k) is None
    with pytest.raises(ValueError, match="same_vessel_m"):
        TargetConfirmer("E", same_vessel_m=-1.0)


def test_confirmer_wants_the_target_type_to_outnumber_the_others():
    # Search layout 7 (parallel lines): a D seen from one aspect, called D, D, E, E, E in
    # five successive frames. Three of five is 60 %, but not evidence enough (the scores'
    # evidence is another test's).
    c = TargetConfirmer("E", min_hits=3, min_evidence=0.0)
    D = 3
    seq = [(33.80, E, 0.31), (34.32, D, 0.45), (34.84, D, 0.52), (35.36, E, 0.55),
           (35.88, E, 0.51)]
    for t, v, conf in seq:
        assert c.add(det(t, -480, 940, vessel=v, conf=conf), t + 0.1) is None
    assert c.type_counts(-480, 940) == (3, 2)
    # One more frame of E: four to two, confirmed.
    assert c.add(det(36.40, -479, 939, conf=0.6), 36.5) is not None


def test_confirmer_weak_scores_do_not_confirm_and_bad_type_is_an_error():
    """The acceptance run's false confirmations were three weak calls of another vessel,
    which a summed score of 1.2 let through (layout 7: a D called E at 0.42, 0.53, 0.36);
    the target's own calls are mostly strong. Evidence is the calls' log-odds above one
    half, each counted up to half of what is needed."""
    from groundstation.confirm import call_evidence

    assert call_evidence(0.3) == 0.0 and call_evidence(0.8) == pytest.approx(math.log(4))
    c = TargetConfirmer("E", min_hits=3)
    for k, conf in enumerate((0.42, 0.53, 0.36, 0.3, 0.45, 0.5)):
        assert c.add(det(float(k), 0, 0, conf=conf), float(k)) is None
    # three strong calls elsewhere: 0.85 + 0.85 + 1.0 (0.8 adds 1.39, capped) > 2.0
    for k, conf in enumerate((0.7, 0.7)):
        assert c.add(det(10.0 + k, 600, 0, conf=conf), 10.0 + k) is None
    assert c.add(det(12.0, 600, 0, conf=0.8), 12.0) is not None
    # no one call decides: one near-certain call and two weak ones are not enough
    c = TargetConfirmer("E", min_hits=3)
    for k, conf in enumerate((0.999, 0.55, 0.6)):
        assert c.add(det(float(k), 0, 0, conf=conf), float(k)) is None
    assert c.add(det(3.0, 0, 0, conf=0.9), 3.0) is not None  # a second strong call
    with pytest.raises(ValueError, match="target type"):
        TargetConfirmer("Q")
    with pytest.raises(ValueError, match="min_evidence"):
        TargetConfirmer("E", min_evidence=-1.0)


def test_search_summary_counts_not_found_as_slower():
    rows = [{"method": "informed", "seed": k, "found": True, "time_to_detect_s": 100.0 + k,
             "false_confirmation": False, "position_error_m": 10.0, "sim_time_s": 100.0,
             "wall_time_s": 10.0} for k in range(4)]
    rows += [{"method": "parallel", "seed": k, "found": k < 2, "time_to_detect_s":
              300.0 if k < 2 else math.inf, "false_confirmation": False,
              "position_error_m": 10.0, "sim_time_s": 100.0, "wall_time_s": 10.0}
             for k in range(4)]
    rows += [{**r, "method": "informed-retask", "time_to_detect_s": 50.0 + r["seed"]}
             for r in rows[:3]]  # re-tasking, on three of the layouts
    s = summarise_search(rows, boot=200)
    assert s["methods"]["parallel"]["found_pct"] == 50.0
    assert s["methods"]["informed"]["median_s"] == 101.0  # lower median of 100..103
    assert s["methods"]["parallel"]["median_s"] == 300.0
    assert s["median_ratio"] == pytest.approx(101.0 / 300.0)
    lo, hi = s["median_ratio_ci95"]
    assert lo <= s["median_ratio"] <= hi
    assert s["informed_faster_pct"] == 100.0
    # every informed method gets its own ratio, over the layouts it shares with parallel
    rt = s["ratios"]["informed-retask"]
    assert rt["layouts"] == 3 and rt["median_ratio"] == pytest.approx(51.0 / 300.0)
    assert s["ratios"]["informed"]["median_ratio"] == s["median_ratio"]


def _rows(method, times, seed0=0, **kw):
    """Summary rows of one method: a time per layout, None for a miss."""
    return [{"method": method, "seed": seed0 + k, "found": t is not None,
             "time_to_detect_s": math.inf if t is None else t, "false_confirmation": False,
             "position_error_m": 5.0, "sim_time_s": 100.0, "wall_time_s": 10.0, **kw}
            for k, t in enumerate(times)]


def test_search_summary_counts_a_miss_at_the_limit():
    """A miss weighs what it costs, the search's whole limit: in the mean, the p90 and the
    quartiles, not dropped; a row found after the limit is a miss under that limit, and a
    false confirmation (found False, a finite time) one too."""
    rows = _rows("parallel", [100.0, 200.0, 300.0, None, 1500.0])
    rows[2]["found"] = False  # a false confirmation at 300 s
    s = summarise_search(rows, boot=50, limit_s=1000.0)
    m = s["methods"]["parallel"]
    assert s["limit_s"] == 1000.0
    assert (m["found_pct"], m["missed"]) == (40.0, 3)
    assert m["mean_s"] == pytest.approx((100 + 200 + 3 * 1000) / 5)
    # the times 100, 200, 1000, 1000, 1000: observed quantiles
    assert (m["median_s"], m["p90_s"], m["q1_s"], m["q3_s"]) == (1000.0, 1000.0, 200.0, 1000.0)
    assert m["iqr_s"] == 800.0
    with pytest.raises(ValueError, match="limit_s"):
        summarise_search(rows, limit_s=0.0)


def test_search_pairs_ratios_and_cis_by_hand():
    """Informed twice as fast as parallel lines on every layout: every ratio is 0.5, and so
    is every bootstrap resample's (the layouts keep their two times), so the CIs close on it;
    A faster on all, and the signed-rank p of 8 layouts all one way is exact, 2 / 2⁸."""
    tb = [20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0]
    rows = _rows("informed", [t / 2 for t in tb]) + _rows("parallel", tb)
    s = summarise_search(rows, boot=300, limit_s=3600.0)
    r = s["ratios"]["informed"]
    for k in ("median", "mean", "p90"):
        assert r[f"{k}_ratio"] == pytest.approx(0.5)
        assert r[f"{k}_ratio_ci95"] == pytest.approx([0.5, 0.5])
    assert (r["a_faster_pct"], r["b_faster_pct"], r["ties_pct"]) == (100.0, 0.0, 0.0)
    assert r["wilcoxon_p"] == pytest.approx(2 / 2 ** 8) and r["wilcoxon_untied"] == 8
    assert r["wilcoxon_reason"] == ""
    assert s["pairs"] == [{"a": "informed", "b": "parallel", **r}]

    # Two layouts, the informed one missing the second: times (100, limit) against (200, 400).
    rows = _rows("informed", [100.0, None]) + _rows("parallel", [200.0, 400.0])
    r = summarise_search(rows, boot=400, limit_s=1000.0)["ratios"]["informed"]
    assert r["median_ratio"] == pytest.approx(100 / 200)  # lower medians
    assert r["mean_ratio"] == pytest.approx(1100 / 600)
    assert r["p90_ratio"] == pytest.approx(1000 / 400)
    assert (r["a_faster_pct"], r["b_faster_pct"], r["ties_pct"]) == (50.0, 50.0, 0.0)
    # Resamples: layout 0 twice (ratios 0.5), layout 1 twice (2.5), or both: the CIs span
    # from the one to the other.
    for k in ("median", "mean", "p90"):
        assert r[f"{k}_ratio_ci95"] == pytest.approx([0.5, 2.5])
    assert math.isnan(r["per_layout_ratio_median"]) is False
    assert r["per_layout_ratio_median"] == pytest.approx(0.5)  # over the layout both found
    assert math.isnan(r["wilcoxon_p"]) and "fewer than 6" in r["wilcoxon_reason"]


@pytest.mark.filterwarnings("error")
def test_wilcoxon_on_all_ties_is_nan_with_its_reason():
    """Every layout ties (the same times, or both missed): scipy would say p = 1 with a
    warning; the summary says there is no p and why, and does not fail."""
    from sitl.missions.experiments import wilcoxon_p

    rows = _rows("informed", [50.0, None, None]) + _rows("parallel", [50.0, None, None])
    r = summarise_search(rows, boot=50, limit_s=600.0)["ratios"]["informed"]
    assert math.isnan(r["wilcoxon_p"]) and r["wilcoxon_reason"] == "every layout ties"
    assert (r["ties_pct"], r["wilcoxon_untied"]) == (100.0, 0)
    assert r["median_ratio"] == r["mean_ratio"] == r["p90_ratio"] == 1.0
    p, n, why = wilcoxon_p(np.array([]), np.array([]))
    assert math.isnan(p) and n == 0 and why
    # A take-off detection at 0 s on both: no ratio of medians, and no crash either.
    rows = _rows("informed", [0.0, 0.0, 10.0]) + _rows("parallel", [0.0, 0.0, 20.0])
    r = summarise_search(rows, boot=50, limit_s=600.0)["ratios"]["informed"]
    assert math.isnan(r["median_ratio"]) and r["mean_ratio"] == pytest.approx(0.5)


def test_search_outputs_name_the_misses_and_explain_the_columns(tmp_path):
    from sitl.missions.experiments import write_search_outputs

    rows = (_rows("informed", [60.0, 90.0, None, 30.0])
            + _rows("parallel", [120.0, None, None, 10.0])
            + _rows("informed", [60.0, None, None, 30.0], fault="kill:fw1@60"))
    s = summarise_search(rows, boot=50, limit_s=3600.0)
    md, png = write_search_outputs(rows, s, tmp_path)
    text = md.read_text()
    # the misses in the mean and the p90, not dropped
    assert "| parallel | 4 | 50.0 | 2 | 120.0 | 1832.5 | 3600.0 | 10.0 – 3600.0 |" in text
    assert "counts as the limit, 3600 s" in text and "*Wilcoxon p*" in text
    assert "| informed | parallel | 4 | 50 | 25 | 25 |" in text
    assert "| informed, kill:fw1@60 | informed | 4 |" in text
    assert "Found with `kill:fw1@60` over without" in text
    assert png.stat().st_size > 10_000


def test_a_fault_experiment_s_plot_draws_each_layout_with_the_fault_against_without(tmp_path):
    """Without parallel lines (``--method informed --fault ...``) the per-layout panel sets
    the fault's times against the same layouts' without it; it was left blank."""
    import cv2

    from sitl.missions.experiments import write_search_outputs

    rows = (_rows("informed", [60.0, 90.0, 40.0, 30.0])
            + _rows("informed", [120.0, None, 40.0, 30.0], fault="kill:fw1@60"))
    _, png = write_search_outputs(rows, summarise_search(rows, boot=50, limit_s=3600.0),
                                  tmp_path)
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    right = img[:, img.shape[1] // 2 + 40:]
    assert (right < 128).mean() > 0.01  # axes, points and labels drawn, not a blank half


def test_search_experiment_refuses_a_csv_of_another_version(tmp_path):
    old = tmp_path / "search.csv"
    old.write_text("method,strategy,seed,found,time_to_detect_s,footprint\n"
                   "informed,informed,0,True,100.0,paper\n")
    with pytest.raises(ValueError, match="other columns.*another --out"):
        search_experiment(1, old)
    assert old.read_text().count("\n") == 2  # nothing appended


def test_search_experiment_resumes_per_camera_rate(tmp_path):
    """A mission already in the CSV is not flown again, and only when its camera rate is the
    asked one: rows at another rate are neither returned nor taken for this run's."""
    path = tmp_path / "search.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_SEARCH_FIELDS)
        w.writeheader()
        for rate in (1.0, 2.0):
            for m in ("informed", "parallel"):
                w.writerow({k: "" for k in _SEARCH_FIELDS} | {
                    "method": m, "strategy": m, "seed": 0, "found": True,
                    "time_to_detect_s": 100.0 * rate, "false_confirmation": False,
                    "footprint": "paper", "camera_rate_hz": rate})
    before = path.read_text()
    for rate in (1.0, 2.0):
        rows = search_experiment(1, path, camera_rate_hz=rate)
        assert sorted(r["method"] for r in rows) == ["informed", "parallel"]
        assert {r["time_to_detect_s"] for r in rows} == {100.0 * rate}
    assert path.read_text() == before  # nothing flown, nothing appended




def test_experiment_search_json_gives_every_informed_methods_ratio(tmp_path):
    """`experiment search --json` over missions already in its CSV: nothing is flown, and the
    last line has the issue's keys plus a ratio for each informed method it was asked for."""
    times = {"informed": [100.0, 120.0, 140.0], "informed-retask": [60.0, 70.0, 80.0],
             "parallel": [200.0, 240.0, 280.0]}
    path = tmp_path / "search.csv"
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=_SEARCH_FIELDS)
        w.writeheader()
        for m, ts in times.items():
            for seed, t in enumerate(ts):
                w.writerow({k: "" for k in _SEARCH_FIELDS} | {
                    "method": m, "strategy": m.split("-")[0], "seed": seed, "found": True,
                    "time_to_detect_s": t, "false_confirmation": False, "position_error_m": 5.0,
                    "sim_time_s": t, "wall_time_s": 1.0, "footprint": "paper",
                    "camera_rate_hz": 2.0})
    before = path.read_text()
    p = subprocess.run([sys.executable, "-m", "albatross.cli", "experiment", "search",
                        "--runs", "3", "--method", "informed", "--method", "informed-retask",
                        "--method", "parallel", "--out", str(tmp_path), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert path.read_text() == before  # nothing flown
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["informed_median_s"] == 120.0 and out["parallel_median_s"] == 240.0
    assert out["median_ratio"] == pytest.approx(0.5)
    assert out["informed-retask_median_ratio"] == pytest.approx(70.0 / 240.0)
    lo, hi = out["informed-retask_median_ratio_ci95"]
    assert lo <= 70.0 / 240.0 <= hi
    assert "informed_median_ratio" not in out  # the issue's own key says it
    assert out["found_pct"] == {"informed": 100.0, "informed-retask": 100.0, "parallel": 100.0}
    # the measures that tell a user what to pick, per informed method, and the limit
    assert out["limit_s"] == default_scenario().mission.limit_s
    assert out["mean_ratio"] == pytest.approx(120.0 / 240.0)
    assert out["p90_ratio"] == pytest.approx(140.0 / 280.0)
    assert out["informed-retask_mean_ratio"] == pytest.approx(70.0 / 240.0)
    assert out["informed-retask_p90_ratio"] == pytest.approx(80.0 / 280.0)
    for pre in ("", "informed-retask_"):
        for k in ("median_ratio_ci95", "mean_ratio_ci95", "p90_ratio_ci95"):
            lo, hi = out[pre + k]
            assert lo <= out[pre + k.removesuffix("_ci95")] <= hi
        assert out[pre + "wilcoxon_p"] is None  # 3 layouts: too few for a p (null, not NaN)
    assert out["parallel_mean_s"] == 240.0 and out["parallel_p90_s"] == 280.0


def small_search_scenario():
    s = default_scenario()
    return msgspec.structs.replace(
        s, zone=Zone(x_min=-300, x_max=300, y_min=100, y_max=700, split_y=400),
        fleet=msgspec.structs.replace(s.fleet, relays=[f"r{i}" for i in range(1, 7)]),
        vessels=msgspec.structs.replace(s.vessels, n_others=2))


@pytest.mark.sitl
@pytest.mark.parametrize("strategy,scan_legs", [("parallel", True), ("informed", True),
                                                ("informed", False)])
def test_short_search_finds_the_target_and_writes_the_report(tmp_path, strategy, scan_legs):
    """A whole search to confirmed detection, every vehicle in lockstep SITL, through the CLI
    (the demo's command): the report folder holds the map, the summary, the world log, the
    detections and a tlog per vehicle. Informed, seed 4: with scan legs (the default) the
    fixed-wings fly out while the radar scans, and in this small zone their cameras see
    most of it meanwhile; circling the runway instead (``fleet.scan_legs = false``) they
    find the target on the routes handed over at the map time (re-tasked on the way, the
    command's default)."""
    scen = tmp_path / "small.toml"
    s = small_search_scenario()
    s = msgspec.structs.replace(s, fleet=msgspec.structs.replace(s.fleet, scan_legs=scan_legs))
    scen.write_text(dump_toml(s))
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "albatross.cli", "mission", "--strategy", strategy, "--scenario",
         str(scen), "--seed", "4", "--out", str(out), "--no-live", "--json"],
        capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["found"] and not r["false_confirmation"]
    assert r["position_error_m"] < 60.0
    assert 0 < r["time_to_detect_s"] < 600
    # the error is measured where the target was when its detections were taken
    assert r["first_detection_s"] <= r["seen_s"] < r["time_to_detect_s"]
    assert r["fixed_wings"] == (2 if strategy == "informed" else 3)
    # the routes come over the radio once the radar has scanned: none if the target is
    # confirmed from the scan legs before (informed, seed 4 with scan legs), and then no plan
    before_map = r["time_to_detect_s"] < s.radar.duration_s
    if strategy == "informed" and not before_map:
        assert s.radar.duration_s <= r["release_s"] < s.radar.duration_s + 3.0
        assert r["time_to_detect_s"] > r["release_s"]
    if strategy == "informed" and before_map:
        assert scan_legs and r["release_s"] is None and r["plan_seen_camera_s"] is None
    if strategy == "parallel":
        assert 0.0 < r["release_s"] < 2.0  # the plan, over the radio from the runway
    assert r["frames_rendered"] > 0 and r["target_detections"] >= 3
    # the plan's prediction with the measured camera footprint: when it is first detected
    # (no later; the informed fixed-wings may see it sooner, from their scan legs)
    if r["plan_seen_camera_s"] is not None:
        assert r["first_detection_s"] <= r["plan_seen_camera_s"] + 20.0
    if strategy == "parallel":
        assert abs(r["first_detection_s"] - r["plan_seen_camera_s"]) < 20.0
    for name in ("map.png", "summary.json", "world.json", "detections.csv"):
        assert (out / name).stat().st_size > 100, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["confirmation"]["hits"] >= 3
    tlogs = sorted(p.name for p in (out / "tlogs").glob("*.tlog"))
    n_vehicles = len(s.fleet.anchors) + len(s.fleet.relays) + r["fixed_wings"]
    assert len(tlogs) == n_vehicles
    # the tlogs are real MAVLink: the fixed-wing's holds its attitude targets
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(out / "tlogs" / "fw1.tlog"))
    types = set()
    for _ in range(2000):
        m = mlog.recv_match()
        if m is None:
            break
        types.add(m.get_type())
    assert {"ATTITUDE", "SET_ATTITUDE_TARGET"} <= types
    rows = (out / "detections.csv").read_text().splitlines()[1:]
    xy = np.array([[float(v) for v in line.split(",")[5:7]] for line in rows])
    assert len(xy) == r["detections"]
    # every detection lies on the sea within the camera's reach of the zone
    z = s.zone
    assert (xy[:, 0] > z.x_min - 600).all() and (xy[:, 0] < z.x_max + 600).all()


@pytest.mark.sitl
def test_informed_search_takes_out_the_visit_of_a_vessel_already_identified():
    """Seed 0 of the small zone with six other vessels, the fixed-wings circling while the
    radar scans: by the map time their cameras have identified another vessel on fw2's
    route; once the station hears fw2 on that route it sends it the route without that
    visit, and the target is still found."""
    s = small_search_scenario()
    s = msgspec.structs.replace(s, fleet=msgspec.structs.replace(s.fleet, scan_legs=False),
                                vessels=msgspec.structs.replace(s.vessels, n_others=6))
    keep: dict = {}
    r = run_search(s, "informed", 0, retask=True,
                   on_finish=lambda w, st: keep.update(world=w, station=st))
    assert r.found and not r.false_confirmation
    assert r.visits_skipped == 1
    station = keep["station"]
    t_map = station.plan.informed.t_map
    (t, name, visit), = station.skipped
    # taken out once the station has heard fw2 on its route (its States, once a second)
    assert name == "fw2" and t_map <= t <= t_map + 5.0
    # the candidate taken out is another vessel's: the nearest vessel is not the target
    c = visit.at(t, t_map)
    near = min(keep["world"].vessels, key=lambda v: np.hypot(v.x - c[0], v.y - c[1]))
    assert near.letter != s.vessels.target_type and near is not keep["world"].vessels[0]
    # the base acknowledged the detections (companion.delivery)
    w = keep["world"]
    assert all(a.mesh.outbox.stats.acked > 0 for a in w.fixed_wings)


@pytest.mark.sitl
def test_one_ground_station_in_process_in_the_fleet_and_in_albatross_plan():
    """One ground station. The in-process mission hosts the real GroundStation, whose plans
    reach the fixed-wings as wire.Plan messages over the simulated radio. The fleet's
    station process (StationProcess on a memory bus: the local links' encoded clock, radar
    and search messages, the round order of ``albatross groundstation``), given the same
    revolutions at the same times, sends the very same plans: the scan legs at once, then
    the routes planned from the map at 30 s. And ``albatross plan``'s informed plan of that
    seed (sitl.missions.plan_truth) is the plan flown. Default scenario, its first 40 s."""
    from companion import wire
    from companion.bus import MemoryHub
    from companion.mesh import MeshNode, MeshRouter
    from groundstation import local_wire as op
    from groundstation.cli.groundstation import StationProcess
    from groundstation.station import GroundStation, plan_messages
    from sitl.missions.plan_truth import simulated_informed_plan

    s = default_scenario()
    s = msgspec.structs.replace(s, mission=msgspec.structs.replace(s.mission, limit_s=40.0))
    seed = 0

    def keep_plans(node, node_id: int, into: dict) -> None:
        """Record the first copy of each plan half addressed to ``node_id``."""
        def on_plan(m: wire.Plan) -> None:
            if m.target == node_id:
                into.setdefault((m.plan_id, m.half), m)
        node.on(wire.Plan, on_plan)

    flown: dict[int, dict] = {}  # fixed-wing id -> (plan id, half) -> the wire.Plan it got
    scans: list = []  # (t, the radar revolution handed to the station)

    def on_start(world, station) -> None:
        for a in world.fixed_wings:
            keep_plans(a.mesh.node, a.node_id, flown.setdefault(a.node_id, {}))
        hand_over = station.on_radar
        station.on_radar = lambda msg: (scans.append((world.clock.now(), msg)),
                                        hand_over(msg))

    r = run_search(s, "informed", seed, on_start=on_start)
    assert s.radar.duration_s <= r.release_s < s.radar.duration_s + 3.0  # routes, by radio
    assert all({pid for pid, _ in got} == {1, 2} for got in flown.values())  # legs, routes
    assert len(flown) == s.fleet.informed_fixed_wings

    # The fleet's station process, on a memory bus.
    hub = MemoryHub()
    bus = hub.connect(0)
    node = MeshNode(bus, MeshRouter(0, relay=False))
    proc = StationProcess(GroundStation(s, node, seed=seed), node, bus, sim=True)
    world = hub.connect(900)  # the world process's and the operator's local links
    heard: dict[int, dict] = {i: {} for i in flown}
    nodes = [MeshNode(hub.connect(i), MeshRouter(i, relay=False)) for i in flown]
    for fw, i in zip(nodes, flown, strict=True):
        keep_plans(fw, i, heard[i])
    world.publish(op.SEARCH_KEY, op.encode(op.SearchRequest(op.OPERATOR_VERSION, "r",
                                                            "informed")))
    for t, msg in scans:
        world.publish(op.CLOCK_KEY, op.encode(op.SimClockMsg(1, t)))
        world.publish(op.RADAR_KEY, op.encode(msg))
        hub.poll_all()
        proc.round()
    hub.poll_all()
    assert heard.keys() == flown.keys()
    for i, got in flown.items():
        assert heard[i].keys() == got.keys()
        for key, m in got.items():
            assert heard[i][key].waypoints == m.waypoints, (i, key)
            assert heard[i][key].relay_after == m.relay_after

    # albatross plan's informed plan of this seed is the one flown.
    rng = np.random.default_rng(seed)
    plan, _ = simulated_informed_plan(s, place_vessels(s, rng), seed)
    ids = node_ids(s)
    offline = plan_messages(plan, ids, 2, s.fixed_wing.altitude_m, s.fixed_wing.speed_mps)
    for i, got in flown.items():
        for h in (0, 1):
            assert [tuple(w) for w in offline[i][h]["waypoints"]] == \
                [tuple(w) for w in got[(2, h)].waypoints], (i, h)


def test_the_harness_counts_a_plan_flown_only_when_the_station_sent_it():
    """PlanProgress, the missions' truth-side view of who has flown the station's plan: a
    fixed-wing the station sent nothing to fly is done from the start; one on a transit
    (a scan leg), or done with an older plan than the one the station is sending it (a
    re-tasked route on its way), is not; done with the plan sent, it is, at its time."""
    from types import SimpleNamespace

    from companion.plan_follower import FlightProgress
    from sitl.missions.mission import PlanProgress

    def fw(node_id: int, name: str, progress, current: int | None, transit: bool = False,
           done_t: float | None = None):
        plans = SimpleNamespace(progress=progress, done_t=done_t,
                                plans=SimpleNamespace(current=current, transit=transit))
        return SimpleNamespace(node_id=node_id, name=name, plans=plans)

    fws = [fw(101, "fw1", FlightProgress.DONE, 4, done_t=300.0),
           fw(102, "fw2", FlightProgress.SEARCH, 2),
           fw(103, "fw3", FlightProgress.DONE, 1, transit=True, done_t=28.0)]
    world = SimpleNamespace(fixed_wings=fws)
    pending = {101: SimpleNamespace(plan_id=4), 102: SimpleNamespace(plan_id=2)}
    station = SimpleNamespace(plan=object(), pending=pending)
    progress = PlanProgress(world, station)
    # fw3 was sent nothing of this plan (its transit was the last search's)
    assert progress.done_at() == {"fw1": 300.0, "fw3": 0.0} and not progress.all_done
    pending[101] = SimpleNamespace(plan_id=5)  # fw1 re-tasked: a newer route on its way
    assert "fw1" not in progress.done_at()
    fws[1] = fw(102, "fw2", FlightProgress.DONE, 2, done_t=310.0)
    fws[0] = fw(101, "fw1", FlightProgress.DONE, 5, done_t=320.0)
    assert progress.done_at() == {"fw1": 320.0, "fw2": 310.0, "fw3": 0.0}
    assert progress.all_done
    station.plan = None  # an informed search waiting for its map: nothing to have flown
    assert progress.done_at() == {} and not progress.all_done
