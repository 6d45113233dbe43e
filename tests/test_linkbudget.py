"""`albatross link-budget`: numbers from the channel model, JSON, and input errors."""

import json
import math
import subprocess
import sys

import pytest

from albatross.cli import main
from sitl.radio.channel import ChannelParams, expected_drop_probability


def run_json(capsys, *argv):
    assert main(["link-budget", *argv, "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1]), out


def test_values_match_the_channel(capsys):
    data, lines = run_json(capsys, "--distance", "100", "--bytes", "64")
    assert data["rx_mean_dbm"] == pytest.approx(-65.0)
    snr = 10 ** ((-65.0 + 90.0) / 10)
    assert data["ber_at_mean"] == pytest.approx(math.erfc(math.sqrt(snr)), rel=1e-9)
    assert data["drop_probability"] == pytest.approx(expected_drop_probability(100.0, 64))
    assert 0.0 < data["drop_probability"] < 0.1
    assert len(lines) > 1  # a human-readable part before the JSON line


def test_variance_reading_and_out_of_range(capsys):
    a, _ = run_json(capsys, "--distance", "300", "--bytes", "100")
    b, _ = run_json(capsys, "--distance", "300", "--bytes", "100", "--sigma-is-variance")
    assert b["rx_std_db"] == pytest.approx(math.sqrt(10))
    assert b["drop_probability"] == pytest.approx(
        expected_drop_probability(300.0, 100, ChannelParams(sigma_is_variance=True)))
    assert b["drop_probability"] < a["drop_probability"]
    far, _ = run_json(capsys, "--distance", "501", "--bytes", "1")
    assert far["drop_probability"] == 1.0 and far["rx_mean_dbm"] is None
    assert not far["in_range"]


@pytest.mark.parametrize("argv,word", [
    (["--distance", "-5", "--bytes", "10"], "distance"),
    (["--distance", "abc", "--bytes", "10"], "distance"),
    (["--distance", "nan", "--bytes", "10"], "distance"),
    (["--distance", "100", "--bytes", "0"], "bytes"),
    (["--distance", "100", "--bytes", "2.5"], "bytes"),
    (["--bytes", "10"], "distance"),
])
def test_bad_input_is_a_clear_error(capsys, argv, word):
    with pytest.raises(SystemExit) as exc:
        main(["link-budget", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert word in err and "Traceback" not in err


def test_console_entry_point():
    r = subprocess.run([sys.executable, "-m", "albatross.cli", "link-budget", "--distance",
                        "250", "--bytes", "80", "--json"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0
    assert set(json.loads(r.stdout.strip().splitlines()[-1])) >= {
        "rx_mean_dbm", "drop_probability", "ber_at_mean"}
