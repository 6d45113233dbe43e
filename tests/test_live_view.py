"""The live operator view, looked at as a person would: a short mission with ``--view``, the
page opened in headless Chromium, a screenshot, and what it shows checked.

Chromium is Debian's ``chromium`` package; the set-up installs it when absent (as root, with
``apt-get``) and the test is skipped, saying why, when it cannot be had. The screenshots are
kept in ``tests/artifacts/live_view/`` (ignored by git).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from sitl_procs import fleet_down, stop, stop_fleet_up
from test_search import small_search_scenario

from albatross.config import dump_toml
from groundstation.live_view import FIXED_WING_COLOURS, MAP_PX, LiveScene, LiveView, project

ARTIFACTS = Path(__file__).parent / "artifacts" / "live_view"
WINDOW = (1120, 760)


_NO_CHROMIUM: list[str] = []  # why it could not be installed, once tried


def _chromium() -> str:
    """The chromium binary, installed from Debian's package when absent (tried once per
    session, within the test's time limit); skips the test with the reason when it cannot
    be."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    if _NO_CHROMIUM:
        pytest.skip(_NO_CHROMIUM[0])
    why = "chromium is not installed"
    if shutil.which("apt-get") and hasattr(os, "geteuid") and os.geteuid() == 0:
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        try:
            subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True,
                           timeout=150)
            p = subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], env=env,
                               capture_output=True, text=True, timeout=400)
            why += f"; `apt-get install -y chromium` exited {p.returncode}: " \
                   f"{(p.stderr or p.stdout).strip()[-300:]}"
        except (OSError, subprocess.TimeoutExpired) as e:
            why += f"; `apt-get install -y chromium` failed: {e}"
    else:
        why += " and this user cannot apt-get install it (not root, or no apt-get)"
    found = shutil.which("chromium")
    if not found:
        _NO_CHROMIUM.append(why)
        pytest.skip(why)
    return found


def _screenshot(chromium: str, url: str, out: Path) -> np.ndarray:
    """A headless Chromium screenshot of ``url`` (BGR), the page given a few seconds of
    virtual time to run its script."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    p = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         "--force-device-scale-factor=1", f"--window-size={WINDOW[0]},{WINDOW[1]}",
         "--virtual-time-budget=3000", f"--user-data-dir={out.parent / 'profile'}",
         f"--screenshot={out}", url],
        capture_output=True, text=True, timeout=120)
    assert out.is_file(), f"no screenshot (exit {p.returncode}): {p.stderr[-2000:]}"
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (WINDOW[1], WINDOW[0])
    return img


def _dom(chromium: str, url: str, profile: Path) -> str:
    p = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu",
         "--virtual-time-budget=3000", f"--user-data-dir={profile}", "--dump-dom", url],
        capture_output=True, text=True, timeout=120)
    return p.stdout


def _bgr(hex_colour: str) -> np.ndarray:
    h = hex_colour.lstrip("#")
    return np.array([int(h[4:6], 16), int(h[2:4], 16), int(h[0:2], 16)], float)


def _share_of_colour(img: np.ndarray, cx: float, cy: float, colour: str, r: int = 5,
                     tol: float = 40.0) -> float:
    """Share of the pixels within ``r`` of (cx, cy) that are ``colour`` (± ``tol`` per
    channel)."""
    x0, y0 = int(round(cx)) - r, int(round(cy)) - r
    patch = img[max(y0, 0):y0 + 2 * r + 1, max(x0, 0):x0 + 2 * r + 1].astype(float)
    if patch.size == 0:
        return 0.0
    near = np.all(np.abs(patch - _bgr(colour)) <= tol, axis=2)
    return float(near.mean())


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as r:
        return json.loads(r.read())


def test_page_draws_each_vehicle_in_its_colour_where_the_projection_puts_it(tmp_path):
    """The page alone, on a scene made by hand: each fixed-wing's marker is drawn in its
    colour at :func:`project` of its position, the phase and the confirmation are shown."""
    chromium = _chromium()
    s = small_search_scenario()
    from groundstation.live_view import static_layers

    scene = LiveScene(static_layers(s))
    pos = {"fw1": (-200.0, 300.0), "fw2": (150.0, 600.0)}
    scene.update(t=42.0, phase="searching", message="",
                 vehicles=[{"name": n, "truth": [[0, 0], list(p)], "est": [[0, 0], list(p)],
                            "lost": False} for n, p in pos.items()],
                 confirmed={"x": 0.0, "y": 650.0, "t": 41.0})
    view = LiveView(scene)
    try:
        img = _screenshot(chromium, view.url, ARTIFACTS / "hand_made.png")
        dom = _dom(chromium, view.url, tmp_path / "profile")
    finally:
        view.close()
    v = static_layers(s)["view"]
    for k, (name, (x, y)) in enumerate(pos.items()):
        px, py = project(v, x, y)
        assert 0 <= px < MAP_PX and 0 <= py < MAP_PX
        assert _share_of_colour(img, px, py, FIXED_WING_COLOURS[k]) > 0.6, name
    assert "phase: searching" in dom and 'data-name="fw1"' in dom and 'data-name="fw2"' in dom


@pytest.mark.sitl
def test_mission_view_shows_the_vehicles_live_and_the_confirmed_target(tmp_path):
    """`albatross mission --view` on a small scenario: the page shows the fixed-wings while
    the mission flies (their markers' colours on the map, their names in the page), and at
    its end each fixed-wing's marker where its last truth position projects, the confirmed
    target's cross, and the phase."""
    chromium = _chromium()
    scen = tmp_path / "small.toml"
    scen.write_text(dump_toml(small_search_scenario()))
    err = tmp_path / "mission.err"
    with open(err, "w") as ferr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "albatross.cli", "mission", "--strategy", "parallel",
             "--scenario", str(scen), "--seed", "4", "--out", str(tmp_path / "run"),
             "--no-live", "--json", "--view", "--view-hold", "90"],
            stdout=subprocess.PIPE, stderr=ferr, text=True)
    try:
        url = None
        deadline = time.monotonic() + 300
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            m = re.search(r"live view: (http://127\.0\.0\.1:\d+/)", err.read_text())
            url = m.group(1) if m else None
            time.sleep(0.2)
        assert url, f"no live view URL: {err.read_text()[-2000:]}"
        # live: wait until the fixed-wings are out over the sea apart (their markers,
        # 16 px across, do not overlap), then look
        while time.monotonic() < deadline:
            assert proc.poll() is None, err.read_text()[-3000:]
            sc = _get(url + "scene.json")
            last = [np.asarray(v["truth"][-1]) for v in sc["vehicles"] if v["truth"]]
            if len(last) == 3 and min(np.linalg.norm(a - b) for i, a in enumerate(last)
                                      for b in last[i + 1:]) > 80.0:
                break
            time.sleep(0.2)
        live = _screenshot(chromium, url, ARTIFACTS / "mission_live.png")
        shown = [k for k in range(3)
                 if np.any(np.all(np.abs(live[:MAP_PX, :MAP_PX].astype(float)
                                         - _bgr(FIXED_WING_COLOURS[k])) <= 30, axis=2))]
        assert shown == [0, 1, 2], "the three fixed-wings' markers while the mission flies"
        # the end: the view is held, the scene no longer moves
        while time.monotonic() < deadline and not _get(url + "scene.json")["ended"]:
            assert proc.poll() is None, err.read_text()[-3000:]
            time.sleep(0.5)
        sc = _get(url + "scene.json")
        assert sc["ended"] and sc["confirmed"] is not None and sc["phase"] == "confirmed"
        img = _screenshot(chromium, url, ARTIFACTS / "mission_end.png")
        dom = _dom(chromium, url, tmp_path / "profile")
        # the camera frames with their boxes are served beside the map
        assert sc["frames"], "no camera frame"
        name = next(iter(sc["frames"]))
        with urllib.request.urlopen(f"{url}frame/{name}.jpg", timeout=10) as r:
            assert r.headers["Content-Type"] == "image/jpeg" and len(r.read()) > 1000
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    view = sc["static"]["view"]
    names = [v["name"] for v in sc["vehicles"]]
    assert names == ["fw1", "fw2", "fw3"]
    for k, v in enumerate(sc["vehicles"]):
        px, py = project(view, *v["truth"][-1])
        assert _share_of_colour(img, px, py, FIXED_WING_COLOURS[k]) > 0.5, v["name"]
        assert f'data-name="{v["name"]}"' in dom
    c = sc["confirmed"]
    px, py = project(view, c["x"], c["y"])
    assert _share_of_colour(img, px, py, "#00a000", r=3) > 0.5, "the confirmed target's cross"
    assert "phase: confirmed" in dom and "target confirmed at" in dom


@pytest.mark.sitl
def test_fleet_and_search_views_and_the_fleet_recording(tmp_path):
    """`albatross fleet up --view` (the ground station's process serves its map) and
    `albatross search --view` (the operator's, from the station's status) on the tiny fleet:
    both pages show fw1 and the confirmed target; the station's recording RUN/mission.rrd is
    complete once the fleet is down."""
    from test_fleet import tiny_scenario
    from test_recording import _entities

    chromium = _chromium()
    scen = tmp_path / "tiny.toml"
    scen.write_text(dump_toml(tiny_scenario()))
    run = tmp_path / "run"
    up = subprocess.Popen([sys.executable, "-m", "albatross.cli", "fleet", "up", "--scenario",
                           str(scen), "--run", str(run), "--lockstep", "--camera", "--quiet",
                           "--view"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, start_new_session=True)
    search = None
    try:
        line = ""
        deadline = time.monotonic() + 120
        while "live view:" not in line and time.monotonic() < deadline:
            line = up.stdout.readline() if up.stdout else ""
            assert line or up.poll() is None, "fleet up ended"
        fleet_url = re.search(r"live view: (\S+)", line).group(1)
        err = tmp_path / "search.err"
        with open(err, "w") as ferr:
            search = subprocess.Popen(
                [sys.executable, "-m", "albatross.cli", "search", "--strategy", "parallel",
                 "--run", str(run), "--wall-timeout", "200", "--json", "--view",
                 "--view-hold", "60"],
                stdout=subprocess.PIPE, stderr=ferr, text=True)
        search_url = None
        while time.monotonic() < deadline + 200:
            m = re.search(r"live view: (\S+)", err.read_text())
            if m:
                search_url = m.group(1)
                sc = _get(search_url + "scene.json")
                if sc["confirmed"] is not None:
                    break
            assert search.poll() is None, err.read_text()[-3000:]
            time.sleep(0.5)
        assert search_url and sc["confirmed"] is not None
        img = _screenshot(chromium, search_url, ARTIFACTS / "search_view.png")
        fw = sc["vehicles"][0]
        assert fw["name"] == "fw1" and fw["est"] and not fw["truth"]
        px, py = project(sc["static"]["view"], *fw["est"][-1])
        assert _share_of_colour(img, px, py, FIXED_WING_COLOURS[0]) > 0.5
        # the station's own view: its plan's layers, estimates and the confirmation
        for _ in range(40):
            st = _get(fleet_url + "scene.json")
            if st["confirmed"] is not None:
                break
            time.sleep(0.5)
        assert st["confirmed"] is not None and st["phase"] == "confirmed"
        assert [v["name"] for v in st["vehicles"]] == ["fw1"] and st["relays"]
        img = _screenshot(chromium, fleet_url, ARTIFACTS / "fleet_view.png")
        search.terminate()  # (held: it ended with the confirmation)
        search.wait(timeout=30)
        fleet_down(run, up)
    finally:
        if search is not None:
            stop(search)
        stop_fleet_up(up)
    # the companions' tlogs are dated from their start, not from 1970
    raw = (run / "tlogs" / "fw1.tlog").read_bytes()
    assert int.from_bytes(raw[:8], "big") / 1e6 > 1.7e9
    rows, timelines = _entities(run / "mission.rrd")
    assert "mission_time" in timelines
    for path in ["/world/zone", "/world/vehicles/fw1/estimate", "/world/relays",
                 "/world/detections", "/world/confirmed", "/station/phase"]:
        assert rows[path] > 0, path


def test_status_follower_builds_the_scene_from_the_stations_status():
    """`albatross search --view`'s scene: each vehicle where the station hears it (its
    track built status by status), relays apart, the phase and the confirmed target."""
    from albatross.roles import Role
    from groundstation import local_wire as op
    from groundstation.live_view import StatusFollower

    scene = LiveScene()
    f = StatusFollower(scene)

    def status(t: float, x: float, confirmed: bool) -> op.StationStatus:
        vs = [op.VehicleView("fw1", 10, int(Role.FIXED_WING), 0, t, x, 200.0, 100.0, 3.0, 5),
              op.VehicleView("r1", 20, int(Role.RELAY), 0, t, 0.0, 400.0, 30.0, 1.0, 5)]
        return op.StationStatus(op.OPERATOR_VERSION, t, vs, phase=op.Phase.SEARCHING
                                if not confirmed else op.Phase.CONFIRMED, detections=4,
                                target_hits=3, confirmed=confirmed, target_x=50.0,
                                target_y=600.0, confirmed_t=t)

    f.on_status(status(1.0, 0.0, False))
    f.on_status(status(2.0, 25.0, True))
    sc = scene.snapshot()
    assert [v["name"] for v in sc["vehicles"]] == ["fw1"]
    assert sc["vehicles"][0]["est"] == [[0.0, 200.0], [25.0, 200.0]]
    assert sc["vehicles"][0]["truth"] == []  # an operator sees no truth
    assert sc["relays"] == [{"name": "r1", "x": 0.0, "y": 400.0}]
    assert sc["phase"] == "confirmed" and sc["confirmed"] == {"x": 50.0, "y": 600.0, "t": 2.0}
    assert sc["series"] == {"detections": 4, "target_detections": 3}


def test_a_figure_that_does_not_exist_is_null_in_the_scene_not_a_failed_page():
    """A plain NaN or infinity among the layers (an estimate not yet made, a time not yet
    reached) is written null: before, ``json.dumps(allow_nan=False)`` raised on a Python
    float (its ``default`` hook sees only what JSON cannot hold) and the page got nothing."""
    scene = LiveScene()
    scene.update(t=float("nan"), vehicles=[{"name": "fw1", "est": [[1.0, float("inf")]]}],
                 series={"p90": np.float32("nan"), "n": np.int64(3)})
    sc = json.loads(scene.json())
    assert sc["t"] is None and sc["vehicles"][0]["est"] == [[1.0, None]]
    assert sc["series"] == {"p90": None, "n": 3}
