import json

import numpy as np
import pytest

from albatross.cli import main
from albatross.scenario import default_scenario, default_scenario_path


def _run(capsys, *argv):
    rc = main(["plan", *argv])
    out = capsys.readouterr().out
    return rc, out


@pytest.mark.parametrize("strategy", ["parallel", "creeping", "spiral", "informed"])
def test_plan_runs_offline_and_writes_json_and_png(capsys, tmp_path, strategy):
    png = tmp_path / f"{strategy}.png"
    rc, out = _run(capsys, "--strategy", strategy, "--json", "--out", str(png))
    assert rc == 0
    last = out.strip().splitlines()[-1]
    d = json.loads(last)
    for key in ("coverage_pct", "longest_path_m", "est_time_s"):
        assert key in d
    assert d["est_time_s"] == pytest.approx(d["longest_path_m"] / 25.0, abs=0.1)
    assert d["flyable"] is True
    if strategy == "informed":
        assert d["fixed_wings"] == 2 and d["candidates"] >= 1
        assert 0 < d["coverage_pct"] < 100
        assert (tmp_path / "informed-radar.png").read_bytes()[:4] == b"\x89PNG"
    else:
        assert d["fixed_wings"] == 3 and d["coverage_pct"] == 100.0
        assert d["bound_s"] == pytest.approx(533.3, abs=0.1)
        assert d["bound_s"] < d["est_time_s"]
    assert all(m["linked_pct"] == 100.0 for m in d["mesh"])
    # a PNG with something drawn on it
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000
    import matplotlib.image as mpimg
    img = mpimg.imread(png)
    assert img.shape[0] > 500 and np.std(img[..., :3]) > 0.05


def test_summary_prints_the_bound_beside_the_time(capsys):
    rc, out = _run(capsys, "--strategy", "parallel", "--no-png")
    assert rc == 0
    assert "bound A/(W V n) = 533 s" in out and "est. time" in out


def test_bad_scenario_is_one_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nfootprint_widht = 3\n")
    rc = main(["plan", "--scenario", str(bad), "--no-png"])
    err = capsys.readouterr().err
    assert rc == 2 and "footprint_widht" in err


def test_custom_scenario_changes_the_plan(tmp_path, capsys):
    text = (default_scenario_path_text()
            .replace("footprint_width = 100.0", "footprint_width = 200.0"))
    f = tmp_path / "wide.toml"
    f.write_text(text)
    rc, out = _run(capsys, "--scenario", str(f), "--json", "--no-png")
    d = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and d["coverage_pct"] == 100.0
    assert d["bound_s"] == pytest.approx(266.7, abs=0.1)


def default_scenario_path_text():
    return default_scenario_path().read_text()


def test_radar_trials_are_reported(capsys):
    rc, out = _run(capsys, "--strategy", "informed", "--json", "--no-png", "--radar-trials", "2")
    d = json.loads(out.strip().splitlines()[-1])
    assert rc == 0 and d["radar_trials"] == 2
    assert "all_vessels_within_50m_pct" in d and "false_candidates_total" in d
    # a camera that sees 350 m across images the target no later than the 100 m footprint
    assert d["camera_seen_parallel"]["seen_pct"] >= d["target_seen_parallel"]["seen_pct"]
    assert default_scenario().vessels.n_others == 8
