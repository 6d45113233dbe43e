"""The SITL fleet's Zenoh with mutual TLS and access control (``albatross fleet up``'s default).

The fleet's Zenoh is a star of peers with no scouting and no gossip: the **world** listens
(every companion and the station connect to it; the simulated radio is the world's, which
hears each agent on ``albatross/radio/tx/<id>`` and hands each delivery to its receiver on
``albatross/radio/rx/<id>``), and the **station** listens for the operators' terminals
(``albatross search``, ``albatross vehicle``) and connects to the world. No companion or
operator listens, so the only links are those to the two listeners, and the access control
sits on both (:mod:`companion.zenoh_security`):

* a fresh fleet CA in ``RUN/keys/zenoh`` and a certificate per process, Common Name
  ``<role>-<id>`` (``fixedwing-101``, ``relay-21``, ``station-0``, ``world-sim``,
  ``operator-sim``); the world's and the station's name 127.0.0.1, the address dialled;
* on the world: a vehicle or the station may put only on its own ``albatross/radio/tx/<id>``
  (its id is its certificate's, not the one it declares); nothing else comes in;
* on the station: the world may put its radio deliveries to the station, the radar map and
  the clock; an operator only its search requests and vehicle commands.

The world re-publishes every agent's frames to their receivers: that is the simulated radio,
which carries whatever an agent put on the air. Within a frame the key is the sender's
(a relay forwards others' messages under their keys, as on the real radio), so the world's
access control stops an agent from putting on another's transmitter key, and a frame's
origin (the ``tx`` the world writes in each delivery) is the certificate's id.
"""

from __future__ import annotations

from pathlib import Path

from companion import zenoh_security as zs
from companion.zenoh_security import Identity
from groundstation import local_wire as op
from sitl.fleet.manifest import ProcSpec, VehicleSpec
from sitl.radio.client import RX_PREFIX, TX_PREFIX

__all__ = ["WORLD", "OPERATOR", "HOST", "secure_fleet", "identity_of_vehicle"]

WORLD = Identity("world", "sim")
OPERATOR = Identity("operator", "sim")
STATION = Identity("station", str(zs.STATION_ID))
#: The one interface the SITL's processes share.
HOST = "127.0.0.1"


def identity_of_vehicle(v: VehicleSpec) -> Identity:
    return Identity(v.role.label, str(v.node_id))


def secure_fleet(run: Path, specs: list[ProcSpec], vs: list[VehicleSpec],
                 ports: dict[str, int]) -> str:
    """Make the fleet's keys and configs in ``run`` and point each process's ``--bus`` at its
    config; return the operator's bus config (``RUN/station_bus.json5``'s text).

    ``specs`` are :func:`sitl.fleet.manifest.layout`'s, changed in place: every ``--bus``
    becomes ``zenoh:RUN/zenoh/<process>.json5``.
    """
    # Absolute paths: an operator reads station_bus.json5 from wherever it runs.
    keys, cfg_dir = run.resolve() / "keys" / "zenoh", run.resolve() / "zenoh"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    # A new CA per fleet: certificates of an earlier run (or another fleet) are refused.
    zs.init_ca(keys, force=True)
    by_vehicle = {v.name: identity_of_vehicle(v) for v in vs}
    for ident, hosts in ((WORLD, [HOST]), (STATION, [HOST]), (OPERATOR, [])):
        zs.issue(keys, ident, hosts=hosts, force=True)
    for ident in by_vehicle.values():
        zs.issue(keys, ident, force=True)
    world_ep = f"tls/{HOST}:{ports['world_zenoh']}"
    station_ep = f"tls/{HOST}:{ports['station_zenoh']}"

    def tls(ident: Identity, listen: bool) -> dict:
        return zs.tls_settings(zs.key_paths(keys, ident), listen=listen)

    world_grants = {STATION.cn: [f"{TX_PREFIX}/{zs.STATION_ID}"]}
    world_grants.update({i.cn: [f"{TX_PREFIX}/{i.node_id}"] for i in by_vehicle.values()})
    station_grants = {WORLD.cn: [f"{RX_PREFIX}/{zs.STATION_ID}", op.RADAR_KEY, op.CLOCK_KEY],
                      OPERATOR.cn: [op.SEARCH_KEY, op.COMMAND_KEY]}
    configs = {
        "world": zs.zenoh_config(mode="peer", listen=[world_ep], tls=tls(WORLD, True),
                                 acl=zs.access_control(world_grants)),
        "groundstation": zs.zenoh_config(mode="peer", listen=[station_ep], connect=[world_ep],
                                         tls=tls(STATION, True),
                                         acl=zs.access_control(station_grants)),
    }
    for spec in specs:
        if spec.kind == "companion":
            vname = spec.name.rsplit(".", 1)[0]
            configs[spec.name] = zs.zenoh_config(mode="peer", connect=[world_ep],
                                                 tls=tls(by_vehicle[vname], False))
    for spec in specs:
        text = configs.get(spec.name)
        if text is None:
            continue
        path = cfg_dir / f"{spec.name}.json5"
        path.write_text(text)
        i = spec.argv.index("--bus")
        spec.argv[i + 1] = f"zenoh:{path.resolve()}"
    return zs.zenoh_config(mode="peer", connect=[station_ep], tls=tls(OPERATOR, False))
