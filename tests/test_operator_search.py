"""`albatross search` reaches the ground station by a bus configuration alone, as an operator
of real vehicles must: no SITL run folder, no fleet file."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

from albatross.cli import main
from companion.bus import ZenohBus
from groundstation import local_wire as op
from groundstation.cli.search import STATION_BUS_FILE, SearchFollower
from sitl.fleet.manifest import zenoh_config
from sitl.fleet.processes import free_ports


def test_search_finds_the_station_by_bus_alone(tmp_path):
    # A stand-in station on its own port; `search` runs where there is no runs/fleet at all.
    port, = free_ports(1, kind=socket.SOCK_STREAM)
    station = ZenohBus(zenoh_config([], listen=port), node_id=0)
    requests: list[op.SearchRequest] = []
    station.subscribe(op.SEARCH_KEY,
                      lambda _k, d: requests.append(op.decode(d, op.SearchRequest)))
    search = subprocess.Popen(
        [sys.executable, "-m", "albatross.cli", "search", "--strategy", "parallel",
         "--bus", "zenoh:" + zenoh_config([port]), "--stale-after", "10",
         "--wall-timeout", "30", "--json"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0, t = time.monotonic(), 100.0
        while search.poll() is None and time.monotonic() - t0 < 60:
            station.poll()
            if requests:
                t += 0.5
                confirmed = t >= 102.0
                station.publish(op.STATUS_KEY, op.encode(op.StationStatus(
                    op.OPERATOR_VERSION, t, [], requests[-1].request_id, "parallel",
                    "confirmed" if confirmed else "searching", confirmed=confirmed,
                    target_x=12.0, target_y=345.0, confirmed_t=t, target_seen_t=t - 1.0,
                    target_hits=3, detections=5)))
            time.sleep(0.2)
        out, err = search.communicate(timeout=30)
    finally:
        if search.poll() is None:
            search.kill()
        station.close()
    assert search.returncode == 0, out + err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["confirmed"] and (res["x"], res["y"]) == (12.0, 345.0), res
    assert res["hits"] == 3 and res["detections"] == 5
    assert not (tmp_path / "runs").exists()


def test_search_with_no_bus_and_no_fleet_says_how_to_reach_a_station(tmp_path, capsys):
    rc = main(["search", "--strategy", "parallel", "--run", str(tmp_path / "nothing")])
    assert rc == 1
    err = capsys.readouterr().err
    assert STATION_BUS_FILE in err and "--bus" in err and "fleet up" in err


def test_a_station_clock_that_never_moved_is_a_fleet_starting_not_stopped():
    f = SearchFollower(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"),
                       timeout_s=600.0, stale_after_s=3.0)
    assert f.should_ask(0.0) and not f.should_ask(0.5)  # once a second until taken
    assert f.check_link(2.0) is None
    assert f.check_link(3.5)[0] == "no ground station"
    status = op.StationStatus(op.OPERATOR_VERSION, 0.0, [], "r1", "parallel", "searching")
    for now in (4.0, 6.0, 8.0, 10.0):  # statuses keep coming, the clock stays at 0
        f.on_status(status, now)
        assert f.check_link(now + 0.1) is None
    assert not f.should_ask(10.5)  # the station took this request
    f.on_status(op.StationStatus(op.OPERATOR_VERSION, 0.2, [], "r1", "parallel",
                                 "searching"), 11.0)
    f.on_status(op.StationStatus(op.OPERATOR_VERSION, 0.2, [], "r1", "parallel",
                                 "searching"), 14.5)
    assert f.check_link(14.5)[0] == "fleet clock stopped"
    assert f.check_link(18.0)[0] == "ground station lost"
