"""`albatross keys init|issue|config`: the fleet's certificate authority and Zenoh configs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "DEFAULT_DIR"]

DEFAULT_DIR = Path("fleet-keys")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "keys", help="the fleet's certificate authority: make it, issue node certificates, "
        "write a node's Zenoh config with TLS and access control",
        description="Every Zenoh link of the fleet is mutual TLS from one fleet CA, and the "
        "station's access control grants each certificate's Common Name (<role>-<id>, e.g. "
        "fixedwing-101) its own keys only (docs/deploy.md, 'Authenticated bus'). Keep the CA's "
        "folder off the vehicles: a vehicle gets ca.pem and its own .pem and .key.")
    ksub = p.add_subparsers(dest="action", metavar="ACTION")
    ksub.required = True
    init = ksub.add_parser("init", help="make the fleet CA (EC P-256) in DIR",
                           description="Write DIR/ca.key (mode 0600) and DIR/ca.pem.")
    init.add_argument("dir", nargs="?", type=Path, default=DEFAULT_DIR, metavar="DIR",
                      help=f"the CA's folder (default: {DEFAULT_DIR})")
    init.add_argument("--days", type=int, default=3650, help="validity (default 3650)")
    init.add_argument("--force", action="store_true",
                      help="replace an existing CA (its certificates are then refused)")
    init.set_defaults(func=_init)
    iss = ksub.add_parser(
        "issue", help="issue NODE's certificate and key from the CA",
        description="Write DIR/<role>-<node>.pem and .key (mode 0600). NODE is a mesh id "
        "(0 the station, 1-20 anchors, 21-100 relays, 101- fixed-wings: the role follows "
        "unless --role says otherwise), a name with --role world|operator, or a whole "
        "Common Name (relay-21).")
    iss.add_argument("node", metavar="NODE")
    iss.add_argument("--role", choices=_roles(), help="the node's role (default: from its id)")
    iss.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="the CA's folder")
    iss.add_argument("--host", action="append", default=[], metavar="ADDR",
                     help="an address this node listens on (the station's 10.42.0.1): "
                     "clients check the certificate against the address they dial; repeat "
                     "for several")
    iss.add_argument("--days", type=int, default=825, help="validity (default 825)")
    iss.add_argument("--force", action="store_true", help="replace an existing certificate")
    iss.set_defaults(func=_issue)
    cfg = ksub.add_parser(
        "config", help="print a node's Zenoh config: TLS, and the access control of the "
        "certificates issued so far when it listens",
        description="A listener (the station's router) gets access control from every "
        "certificate in DIR: issue the fleet's certificates first, and write the station's "
        "config again after issuing more. The key paths are those under --install.")
    cfg.add_argument("node", metavar="NODE", help="whose config (as `issue`)")
    cfg.add_argument("--role", choices=_roles())
    cfg.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="the CA's folder")
    cfg.add_argument("--mode", choices=["router", "client", "peer"],
                     help="default: router for the station, client for the others")
    cfg.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                     help="tls/ADDR:PORT on the interface it serves (not 0.0.0.0)")
    cfg.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    cfg.add_argument("--install", type=Path, metavar="FOLDER",
                     help="the folder the node reads its keys from, as ca.pem, node.pem and "
                     "node.key (docs/deploy.md; default: DIR, under their own names)")
    cfg.set_defaults(func=_config)


def _roles() -> list[str]:
    from companion.zenoh_security import ROLES

    return list(ROLES)


def _init(args: argparse.Namespace) -> int:
    from companion import zenoh_security as zs

    paths = zs.init_ca(args.dir, days=args.days, force=args.force)
    print(f"fleet CA: {paths.ca} (certificate), {paths.key} (private key, mode 0600)")
    return 0


def _identity(args: argparse.Namespace):
    from companion.zenoh_security import Identity

    return Identity.of(args.node, args.role)


def _issue(args: argparse.Namespace) -> int:
    from companion import zenoh_security as zs

    ident = _identity(args)
    paths = zs.issue(args.dir, ident, hosts=args.host, days=args.days, force=args.force)
    print(f"{ident.cn}: {paths.cert}, {paths.key} (mode 0600); with {paths.ca}")
    return 0


def _config(args: argparse.Namespace) -> int:
    from companion import zenoh_security as zs

    ident = _identity(args)
    paths = zs.key_paths(args.dir, ident)
    paths.check()
    mode = args.mode or ("router" if ident.role == "station" else "client")
    tls = zs.tls_settings(paths, listen=bool(args.listen))
    if args.install is not None:
        # Installed under fixed names, so that one config file fits every vehicle.
        names = {str(paths.ca): zs.CA_CERT, str(paths.cert): "node.pem",
                 str(paths.key): "node.key"}
        tls = {k: str(args.install / names[v]) if isinstance(v, str) else v
               for k, v in tls.items()}
    acl = None
    if args.listen:
        acl = zs.access_control(zs.wire_grants(zs.issued_identities(args.dir)))
    sys.stdout.write(zs.zenoh_config(mode=mode, listen=args.listen, connect=args.connect,
                                     tls=tls, acl=acl) + "\n")
    return 0
