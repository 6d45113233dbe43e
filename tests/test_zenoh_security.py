"""The fleet's Zenoh with mutual TLS from a fleet CA and access control.

Real Zenoh sessions on 127.0.0.1: the station is the router that holds every link, with the
access control :mod:`companion.zenoh_security` makes from the issued certificates; foreign
processes and a relay's certificate try what the issue's acceptance says they must not do.
"""

from __future__ import annotations

import json
import socket
import stat
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from companion import wire
from companion import zenoh_security as zs
from companion.bus import ZenohBus
from companion.zenoh_security import Identity
from groundstation import local_wire as op

ROSTER = ("station-0", "relay-21", "fixedwing-101", "operator-base")
#: Long enough for a routed sample on the loopback; a denied one never comes.
DELIVERY_S = 3.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fleet-keys")
    zs.init_ca(d)
    for cn in ROSTER:
        zs.issue(d, Identity.parse(cn), hosts=["127.0.0.1"] if cn == "station-0" else [])
    return d


@pytest.fixture(scope="module")
def foreign_keys(tmp_path_factory) -> Path:
    """Another CA with a certificate of the same Common Name as a fleet relay's."""
    d = tmp_path_factory.mktemp("foreign-keys")
    zs.init_ca(d)
    zs.issue(d, Identity.parse("relay-21"))
    return d


@pytest.fixture
def station(keys):
    """The station: a router listening on 127.0.0.1 with mTLS and the fleet's ACL."""
    port = _free_port()
    cfg = zs.zenoh_config(
        mode="router", listen=[f"tls/127.0.0.1:{port}"],
        tls=zs.tls_settings(zs.key_paths(keys, Identity.parse("station-0")), listen=True),
        acl=zs.access_control(zs.wire_grants(zs.issued_identities(keys))))
    bus = ZenohBus(cfg, node_id=0)
    bus.port = port  # type: ignore[attr-defined]
    yield bus
    bus.close()


def _client_cfg(keys: Path, cn: str, port: int, mode: str = "client") -> str:
    return zs.zenoh_config(
        mode=mode, connect=[f"tls/127.0.0.1:{port}"],
        tls=zs.tls_settings(zs.key_paths(keys, Identity.parse(cn)), listen=False))


def _collect(bus: ZenohBus, expr: str = "albatross/**") -> list[str]:
    got: list[str] = []
    bus.subscribe(expr, lambda key, _payload: got.append(key))
    return got


def _wait_for(buses, got: list[str], key: str, timeout_s: float = DELIVERY_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for b in buses:
            b.poll()
        if key in got:
            return True
        time.sleep(0.02)
    return False


def _key(topic: str, sender: int) -> str:
    return f"{wire.KEY_PREFIX}/{topic}/{sender}"


# ------------------------------------------------------------------ who may join


def test_a_client_without_a_certificate_cannot_join(keys, station):
    port = station.port
    got = _collect(station)
    # TLS to the right CA but no certificate of its own; and plain TCP to the TLS port.
    no_cert = json.dumps({
        "mode": "client", "connect": {"endpoints": [f"tls/127.0.0.1:{port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {"root_ca_certificate": str(keys / zs.CA_CERT)}}}})
    plain = zs.zenoh_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    for cfg in (no_cert, plain):
        with pytest.raises(zenoh.ZError):
            ZenohBus(cfg, node_id=21)
    # A peer opens without a link; what it puts reaches no one.
    peer = ZenohBus(no_cert.replace('"client"', '"peer"'), node_id=21)
    try:
        peer.publish(_key("state", 21), b"x")
        assert not _wait_for([station, peer], got, _key("state", 21), timeout_s=1.0)
    finally:
        peer.close()


def test_a_certificate_of_another_ca_cannot_join(foreign_keys, keys, station):
    # The foreign certificate trusts the fleet's CA (so the station's certificate passes)
    # and has a relay's Common Name: the station refuses it for its issuer.
    cfg = json.loads(_client_cfg(foreign_keys, "relay-21", station.port))
    cfg["transport"]["link"]["tls"]["root_ca_certificate"] = str(keys / zs.CA_CERT)
    with pytest.raises(zenoh.ZError):
        ZenohBus(json.dumps(cfg), node_id=21)


def test_a_fleet_certificate_joins(keys, station):
    fw = ZenohBus(_client_cfg(keys, "fixedwing-101", station.port), node_id=101)
    try:
        got = _collect(station)
        time.sleep(0.2)  # the station's subscription reaches the client
        fw.publish(_key("state", 101), b"x")
        assert _wait_for([station, fw], got, _key("state", 101))
    finally:
        fw.close()


# --------------------------------------------------------- what a relay may publish


def test_a_relay_publishes_only_its_own_vehicle_topics(keys, station):
    relay = ZenohBus(_client_cfg(keys, "relay-21", station.port), node_id=21)
    fw = ZenohBus(_client_cfg(keys, "fixedwing-101", station.port), node_id=101)
    operator = ZenohBus(_client_cfg(keys, "operator-base", station.port), node_id=0xFFFE)
    try:
        at_station, at_fw = _collect(station), _collect(fw)
        time.sleep(0.3)  # subscriptions propagate to the router and the clients
        forbidden = [
            _key(wire.Plan.TOPIC, 0), _key(wire.Plan.TOPIC, 21),  # as the station, as itself
            _key(wire.RelayReposition.TOPIC, 0), _key(wire.RelayReposition.TOPIC, 21),
            _key(wire.DetectionAck.TOPIC, 0), _key(wire.DetectionAck.TOPIC, 21),
            op.SEARCH_KEY, op.COMMAND_KEY,
            _key(wire.State.TOPIC, 22), _key(wire.State.TOPIC, 101),  # another's id
            _key(wire.Detection.TOPIC, 101), _key(wire.Command.TOPIC, 0),
        ]
        for key in forbidden:
            relay.publish(key, b"forged")
        # Its own State, sent last on the same link: once it is in, every forged one that
        # was let through would be in too.
        relay.publish(_key(wire.State.TOPIC, 21), b"own")
        assert _wait_for([station, fw, relay], at_station, _key(wire.State.TOPIC, 21))
        assert _wait_for([station, fw, relay], at_fw, _key(wire.State.TOPIC, 21))
        assert set(at_station) == set(at_fw) == {_key(wire.State.TOPIC, 21)}
        # The station's Plan and the operator's SearchRequest do pass.
        station.publish(_key(wire.Plan.TOPIC, 0), b"plan")
        assert _wait_for([station, fw], at_fw, _key(wire.Plan.TOPIC, 0))
        operator.publish(op.SEARCH_KEY, b"search")
        assert _wait_for([station, fw], at_station, op.SEARCH_KEY)
    finally:
        for b in (relay, fw, operator):
            b.close()


def test_a_node_refuses_another_ids_certificate(keys):
    cfg = _client_cfg(keys, "relay-21", _free_port())
    with pytest.raises(zs.KeyFileError, match="relay-21"):
        ZenohBus(cfg, node_id=22)


# ----------------------------------------------------------------- configs and keys


def test_the_fleet_listens_on_the_configured_interface_only(tmp_path):
    from albatross.scenario import default_scenario
    from sitl.fleet.manifest import layout, vehicles
    from sitl.fleet.secure_bus import secure_fleet

    scen = default_scenario()
    vs = vehicles(scen)
    ports = {"world_udp": 1, "world_zenoh": 17001, "station_zenoh": 17002}
    for k, v in enumerate(vs):
        ports[f"{v.name}.mavlink"] = 20000 + 2 * k
        ports[f"{v.name}.ranging"] = 20001 + 2 * k
    specs = layout(scen, tmp_path / "scenario.toml", tmp_path, "lockstep", 1.0, ports)
    operator = secure_fleet(tmp_path, specs, vs, ports)
    configs = {}
    for spec in specs:
        if "--bus" in spec.argv:
            bus = spec.argv[spec.argv.index("--bus") + 1]
            assert bus.startswith("zenoh:")
            configs[spec.name] = json.loads(Path(bus[len("zenoh:"):]).read_text())
    configs["operator"] = json.loads(operator)
    assert {"world", "groundstation"} <= set(configs)
    assert sum(s.kind == "companion" for s in specs) == len(configs) - 3
    for name, cfg in configs.items():
        eps = cfg["listen"]["endpoints"] + cfg["connect"]["endpoints"]
        assert eps and all(e.startswith("tls/127.0.0.1:") for e in eps), (name, eps)
        assert cfg["scouting"]["multicast"]["enabled"] is False
        assert cfg["scouting"]["gossip"]["enabled"] is False
        assert cfg["transport"]["link"]["tls"]["enable_mtls"] is True
        zenoh.Config.from_json5(json.dumps(cfg))  # Zenoh takes every key
        listens = cfg["listen"]["endpoints"]
        assert bool(listens) == (name in ("world", "groundstation")), name
        assert ("access_control" in cfg) == bool(listens), name
    assert configs["world"]["listen"]["endpoints"] == ["tls/127.0.0.1:17001"]
    # The world lets a vehicle put on its own radio transmitter only.
    acl = configs["world"]["access_control"]
    assert acl["default_permission"] == "deny"
    fw = next(v for v in vs if v.role.label == "fixedwing")
    rule = next(r for r in acl["rules"] if r["id"] == f"put:fixedwing-{fw.node_id}")
    assert rule["key_exprs"] == [f"albatross/radio/tx/{fw.node_id}"]
    key = tmp_path / "keys" / "zenoh" / f"fixedwing-{fw.node_id}.key"
    assert stat.S_IMODE(key.stat().st_mode) == 0o600


def test_deploy_configs_name_an_interface_and_use_tls():
    root = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
    files = sorted(root.glob("*.json5"))
    assert files
    for f in files:
        cfg = zenoh.Config.from_file(str(f))
        listen = json.loads(cfg.get_json("listen/endpoints"))
        connect = json.loads(cfg.get_json("connect/endpoints"))
        zs.check_listen_endpoints(listen)
        assert all(e.startswith("tls/") for e in listen + connect), f
        assert json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is True, f
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False, f
    station = zenoh.Config.from_file(str(root / "station.json5"))
    assert json.loads(station.get_json("access_control/default_permission")) == "deny"


def test_listening_on_every_interface_is_refused():
    for ep in ("tls/0.0.0.0:7447", "tcp/[::]:7447"):
        with pytest.raises(ValueError, match="every interface"):
            zs.check_listen_endpoints([ep])
    zs.check_listen_endpoints(["tls/10.42.0.1:7447", "tls/station.local:7447"])


def test_the_local_keys_are_the_ground_stations():
    assert zs.OPERATOR_REQUEST_KEYS == (op.SEARCH_KEY, op.COMMAND_KEY)
    assert zs.STATION_LOCAL_KEYS == (op.STATUS_KEY, op.CONTROL_KEY)
    assert zs.WORLD_KEYS == (op.RADAR_KEY, op.CLOCK_KEY)


def test_identities():
    assert Identity.of("101").cn == "fixedwing-101"
    assert Identity.of("21").cn == "relay-21"
    assert Identity.of("3").cn == "anchor-3"
    assert Identity.of("0").cn == "station-0"
    assert Identity.of("relay-22").node_id == 22
    assert Identity.of("base", "operator").node_id is None
    for bad in (("7", "station"), ("٣", "anchor"), ("007", "relay"), ("0", "relay"),
                ("x", None), ("x y", "world"), ("65535", "fixedwing")):
        with pytest.raises(ValueError):
            Identity.of(*bad)


def test_keys_cli(tmp_path, capsys):
    from albatross.cli import main

    def run(*argv: str) -> subprocess.CompletedProcess:
        rc = main(["keys", *argv])
        out = capsys.readouterr()
        return subprocess.CompletedProcess(argv, rc, out.out, out.err)

    d = tmp_path / "k"
    assert run("init", str(d)).returncode == 0
    assert stat.S_IMODE((d / zs.CA_KEY).stat().st_mode) == 0o600
    again = run("init", str(d))
    assert again.returncode == 2 and "already" in again.stderr
    assert run("issue", "0", "--dir", str(d), "--host", "10.42.0.1").returncode == 0
    assert run("issue", "101", "--dir", str(d)).returncode == 0
    assert stat.S_IMODE((d / "fixedwing-101.key").stat().st_mode) == 0o600
    assert zs.certificate_identity(d / "fixedwing-101.pem") == Identity("fixedwing", "101")
    no_ca = run("issue", "21", "--dir", str(tmp_path / "none"))
    assert no_ca.returncode == 2 and "albatross keys init" in no_ca.stderr
    bad = run("issue", "boat", "--dir", str(d))
    assert bad.returncode == 2 and "--role" in bad.stderr
    out = run("config", "0", "--dir", str(d), "--listen", "tls/10.42.0.1:7447",
              "--install", "/etc/albatross/keys")
    assert out.returncode == 0, out.stderr
    cfg = json.loads(out.stdout)
    assert cfg["mode"] == "router"
    assert cfg["transport"]["link"]["tls"]["listen_private_key"] == \
        "/etc/albatross/keys/node.key"
    grants = {r["id"]: r["key_exprs"] for r in cfg["access_control"]["rules"]}
    assert grants["put:fixedwing-101"] == [_key(t, 101) for t in zs.VEHICLE_TOPICS]
    every = run("config", "0", "--dir", str(d), "--listen", "tls/0.0.0.0:7447")
    assert every.returncode == 2 and "every interface" in every.stderr


def test_the_sitl_world_lets_a_vehicle_transmit_as_itself_only(tmp_path):
    from albatross.scenario import default_scenario
    from sitl.fleet.manifest import layout, vehicles
    from sitl.fleet.secure_bus import secure_fleet
    from sitl.radio.client import tx_key

    scen = default_scenario()
    vs = vehicles(scen)
    ports = {"world_udp": 1, "world_zenoh": _free_port(), "station_zenoh": _free_port()}
    for k, v in enumerate(vs):
        ports[f"{v.name}.mavlink"] = 20000 + 2 * k
        ports[f"{v.name}.ranging"] = 20001 + 2 * k
    specs = layout(scen, tmp_path / "scenario.toml", tmp_path, "lockstep", 1.0, ports)
    secure_fleet(tmp_path, specs, vs, ports)
    cfg = {s.name: s.argv[s.argv.index("--bus") + 1][len("zenoh:"):] for s in specs
           if "--bus" in s.argv}
    relay = next(v for v in vs if v.role.label == "relay")
    other = next(v for v in vs if v.role.label == "fixedwing")
    world = ZenohBus(cfg["world"], node_id=0xFFFF)
    try:
        got = _collect(world, "albatross/radio/tx/*")
        # Plain TCP to the world's port is no link at all.
        with pytest.raises(zenoh.ZError):
            ZenohBus(zs.zenoh_config(mode="client",
                                     connect=[f"tcp/127.0.0.1:{ports['world_zenoh']}"]), 9)
        comp = ZenohBus(cfg[f"{relay.name}.companion"], node_id=relay.node_id)
        try:
            time.sleep(0.3)
            comp.publish(tx_key(other.node_id), b"forged")
            comp.publish(tx_key(0), b"forged")
            comp.publish(tx_key(relay.node_id), b"own")
            assert _wait_for([world, comp], got, tx_key(relay.node_id))
            assert got == [tx_key(relay.node_id)]
        finally:
            comp.close()
    finally:
        world.close()


def test_the_deploy_station_config_is_the_generators_for_the_built_in_fleet():
    from albatross.nodes import node_ids
    from albatross.scenario import default_scenario

    ids = [Identity(zs.default_role(n), str(n)) for n in node_ids(default_scenario()).values()]
    ids += [Identity("operator", "base"), Identity("world", "radar")]
    path = Path(__file__).resolve().parents[1] / "deploy" / "zenoh" / "station.json5"
    acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control"))
    want = zs.access_control(zs.wire_grants(ids))
    for part in ("rules", "subjects", "policies"):
        # Zenoh reads back the fields left out as null.
        got = [{k: v for k, v in item.items() if v is not None} for item in acl[part]]
        assert got == want[part], part
