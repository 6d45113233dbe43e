"""The fleet's authenticated Zenoh: a certificate authority, identities and access control.

Anyone who reaches an open Zenoh network can publish a Plan or an acknowledgement, or speak
under another vehicle's id (sender ids are self-declared on the wire). This module closes
that at the transport:

* **A fleet CA** (:func:`init_ca`, :func:`issue`; ``albatross keys init|issue``): an EC P-256
  authority whose certificate every node trusts, and one certificate per node whose Common
  Name says who the node is (:class:`Identity`: ``<role>-<id>``, e.g. ``fixedwing-101``,
  ``relay-21``, ``station-0``). Private keys are written 0600.
* **Mutual TLS** (:func:`tls_settings`): every link is ``tls/``; a listener trusts only the
  fleet CA for the certificates its clients must present (Zenoh's ``enable_mtls``), and a
  connecting node checks the listener's certificate against the address it dials (an IP or
  DNS name in the listener's certificate, :func:`issue`'s ``hosts``).
* **Access control** (:func:`access_control`): on the node that holds the links (the base's
  router; the SITL's world and station), default deny; every fleet certificate may declare
  subscriptions and receive; each Common Name may put only on the keys :func:`wire_grants`
  (or a SITL's own mapping) gives it: the station everything under id 0 (plans, relay
  orders, acknowledgements are its alone), a vehicle only the topics a vehicle originates,
  under its own id, the operator only its requests.

Zenoh matches a rule's key expression against a message's key; a subscription's expression
(``albatross/v2/*/*``) is a superset of any single key and would match no narrower rule, so
subscriptions are allowed on ``**`` (Zenoh's manual, "Guidelines for configuring ACL").

This module imports nothing from the ground station or the simulator: the keys of their
local links are spelt here (:data:`OPERATOR_REQUEST_KEYS` and the others), and a test holds
them equal to :mod:`groundstation.local_wire`'s.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import json
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion import wire

__all__ = [
    "ROLES",
    "STATION_ID",
    "VEHICLE_TOPICS",
    "STATION_TOPICS",
    "OPERATOR_REQUEST_KEYS",
    "STATION_LOCAL_KEYS",
    "WORLD_KEYS",
    "CA_CERT",
    "CA_KEY",
    "KeyFileError",
    "Identity",
    "default_role",
    "KeyPaths",
    "key_paths",
    "init_ca",
    "issue",
    "issued_identities",
    "tls_settings",
    "wire_grants",
    "access_control",
    "zenoh_config",
    "check_listen_endpoints",
    "certificate_identity",
    "check_node_certificate",
]

#: The roles a certificate may name. ``world`` is the SITL world process or the base radar
#: (they feed the station its radar map and, in the SITL, its clock); ``operator`` is an
#: operator's terminal at the base (``albatross search``, ``albatross vehicle``).
ROLES = ("station", "fixedwing", "relay", "anchor", "world", "operator")
#: The ground station's mesh id (:data:`albatross.nodes.BASE_ID`).
STATION_ID = 0
#: Topics a vehicle originates under its own id: its state, ranges, position estimates,
#: detections, and its commands to the station (PLAN_RECEIVED, RELEASED,
#: REQUEST_RELAY_CONFIG, TARGET_CONFIRMED). ``plan``, ``relay`` and ``detack`` are not here:
#: only the station sends them.
VEHICLE_TOPICS = ("state", "ranges", "estimate", "detection", "cmd")
#: Topics only the station publishes.
STATION_TOPICS = ("plan", "relay", "detack")
#: What an operator's terminal sends the station (groundstation.local_wire SEARCH_KEY,
#: COMMAND_KEY).
OPERATOR_REQUEST_KEYS = ("albatross/operator/search", "albatross/operator/command")
#: What the station tells operators (STATUS_KEY, CONTROL_KEY).
STATION_LOCAL_KEYS = ("albatross/operator/status", "albatross/operator/control")
#: What the base radar (the SITL world) sends the station (RADAR_KEY, CLOCK_KEY).
WORLD_KEYS = ("albatross/operator/radar", "albatross/sim/clock")

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
#: Node ids a vehicle certificate may carry (BROADCAST 0xFFFF and the operator's 0xFFFE are
#: no vehicle's).
_MAX_VEHICLE_ID = 0xFFFD
_NAME = re.compile(r"[a-z0-9][a-z0-9_]{0,30}")
_NUMERIC_ROLES = ("station", "fixedwing", "relay", "anchor")


class KeyFileError(ValueError):
    """A key or certificate that cannot be made or used; the message names the file."""


@dataclass(frozen=True)
class Identity:
    """Who a certificate says its holder is: a role and a node.

    ``node`` is the mesh id for the station (0), fixed-wings, relays and anchors, and a short
    name (``[a-z0-9_]``) for the world and operators. The certificate's Common Name is
    ``<role>-<node>``: the ACL's subject, so the id the access control grants keys to is the
    one the CA signed, not one the node declares.
    """

    role: str
    node: str

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"unknown role {self.role!r}; known: {', '.join(ROLES)}")
        if self.role in _NUMERIC_ROLES:
            if not (self.node.isascii() and self.node.isdigit()) or str(int(self.node)) != \
                    self.node:
                raise ValueError(f"a {self.role}'s node must be its mesh id (a number), "
                                 f"got {self.node!r}")
            nid = int(self.node)
            if self.role == "station" and nid != STATION_ID:
                raise ValueError(f"the station's id is {STATION_ID}, got {nid}")
            if self.role != "station" and not 1 <= nid <= _MAX_VEHICLE_ID:
                raise ValueError(f"a {self.role}'s id must be 1..{_MAX_VEHICLE_ID}, got {nid}")
        elif not _NAME.fullmatch(self.node):
            raise ValueError(f"a {self.role}'s name must be 1-31 of [a-z0-9_], got {self.node!r}")

    @property
    def cn(self) -> str:
        return f"{self.role}-{self.node}"

    @property
    def node_id(self) -> int | None:
        """The mesh id (None for the world and operators)."""
        return int(self.node) if self.role in _NUMERIC_ROLES else None

    @classmethod
    def parse(cls, cn: str) -> Identity:
        """The identity of a Common Name ``<role>-<node>``; ValueError if it is none."""
        role, sep, node = cn.partition("-")
        if not sep:
            raise ValueError(f"{cn!r} is not a fleet Common Name (<role>-<node>)")
        return cls(role, node)

    @classmethod
    def of(cls, node: str, role: str | None = None) -> Identity:
        """From the CLI's NODE (an id, a name, or a whole ``<role>-<node>``) and ``--role``."""
        if role is None and "-" in node:
            return cls.parse(node)
        if role is None:
            if not (node.isascii() and node.isdigit()):
                raise ValueError(f"{node!r}: give --role for a node that is not a mesh id")
            role = default_role(int(node))
        return cls(role, node)


def default_role(node_id: int) -> str:
    """The role of a mesh id in the fleet's numbering (:func:`albatross.nodes.node_ids`: the
    base 0, anchors 1..20, relays 21..100, fixed-wings 101..)."""
    if node_id == STATION_ID:
        return "station"
    if node_id <= 20:
        return "anchor"
    if node_id <= 100:
        return "relay"
    return "fixedwing"


@dataclass(frozen=True)
class KeyPaths:
    """A node's files in a keys folder: the CA's certificate, its own certificate and key."""

    ca: Path
    cert: Path
    key: Path

    def check(self) -> None:
        """KeyFileError naming the first file that is missing."""
        for p in (self.ca, self.cert, self.key):
            if not p.is_file():
                raise KeyFileError(f"{p}: no such file (make it with `albatross keys init` and "
                                "`albatross keys issue`)")


def key_paths(keys_dir: Path, identity: Identity) -> KeyPaths:
    d = Path(keys_dir)
    return KeyPaths(d / CA_CERT, d / f"{identity.cn}.pem", d / f"{identity.cn}.key")


# -------------------------------------------------------------------------- the CA


def _write_private(path: Path, data: bytes) -> None:
    """Write a private key readable by its owner only, from the first byte on (no window
    in which it is world-readable, as a write then chmod would leave)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


def init_ca(keys_dir: Path, *, days: int = 3650, force: bool = False) -> KeyPaths:
    """Make the fleet CA in ``keys_dir``: ``ca.key`` (0600) and ``ca.pem``.

    Refuses to overwrite an existing CA unless ``force``: every certificate it issued would
    stop being trusted.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    d = Path(keys_dir)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    ca_key, ca_cert = d / CA_KEY, d / CA_CERT
    if not force and (ca_key.exists() or ca_cert.exists()):
        raise KeyFileError(f"{ca_key}: a fleet CA is already there; --force replaces it (every "
                        "certificate it issued is then refused)")
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "albatross fleet"),
                      x509.NameAttribute(NameOID.COMMON_NAME, "albatross fleet CA")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name).issuer_name(name).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(
            now + _dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                     key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, key_cert_sign=True, crl_sign=True,
                                     encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    _write_private(ca_key, key.private_bytes(serialization.Encoding.PEM,
                                             serialization.PrivateFormat.PKCS8,
                                             serialization.NoEncryption()))
    ca_cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return KeyPaths(ca_cert, ca_cert, ca_key)


def _load_ca(d: Path) -> tuple[Any, Any]:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    ca_key, ca_cert = d / CA_KEY, d / CA_CERT
    for p in (ca_key, ca_cert):
        if not p.is_file():
            raise KeyFileError(f"{p}: no fleet CA here; make one with `albatross keys init {d}`")
    try:
        key = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
        cert = x509.load_pem_x509_certificate(ca_cert.read_bytes())
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{d}: the CA's key or certificate does not load ({exc})") from None
    return key, cert


def issue(keys_dir: Path, identity: Identity, *, hosts: Sequence[str] = (), days: int = 825,
          force: bool = False) -> KeyPaths:
    """Issue ``identity``'s certificate and key (0600) from the CA in ``keys_dir``.

    Parameters
    ----------
    hosts : sequence of str
        The IP addresses or DNS names this node *listens* on (the station's 10.42.0.1, the
        SITL's 127.0.0.1): a connecting node checks the listener's certificate against the
        address it dials. A node that only connects needs none.
    force : bool
        Replace an existing certificate of the same Common Name.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(keys_dir)
    ca_key, ca_cert = _load_ca(d)
    paths = key_paths(d, identity)
    if not force and (paths.cert.exists() or paths.key.exists()):
        raise KeyFileError(f"{paths.cert}: {identity.cn} already has a certificate; --force "
                        "replaces it")
    sans: list[x509.GeneralName] = [x509.DNSName(identity.cn.replace("_", "-"))]
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            if not re.fullmatch(r"[A-Za-z0-9.-]{1,253}", h):
                raise KeyFileError(f"--host {h!r} is neither an IP address nor a DNS "
                                   "name") from None
            sans.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "albatross fleet"),
            x509.NameAttribute(NameOID.COMMON_NAME, identity.cn)]))
        .issuer_name(ca_cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _dt.timedelta(minutes=5))
        .not_valid_after(min(now + _dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                     key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, key_cert_sign=False, crl_sign=False,
                                     encipher_only=False, decipher_only=False), critical=True)
        # Both: every node is a TLS client of the station, and the station and the SITL's
        # world are servers as well.
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                              ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                       critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(paths.key, key.private_bytes(serialization.Encoding.PEM,
                                                serialization.PrivateFormat.PKCS8,
                                                serialization.NoEncryption()))
    paths.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return paths


def issued_identities(keys_dir: Path) -> list[Identity]:
    """The identities of the certificates in ``keys_dir`` (the fleet roster the station's
    access control is made from), sorted by Common Name. Files that are not fleet
    certificates are skipped."""
    out = []
    for p in sorted(Path(keys_dir).glob("*.pem")):
        if p.name == CA_CERT:
            continue
        try:
            out.append(Identity.parse(p.stem))
        except ValueError:
            continue
    return out


# ------------------------------------------------------------- config and access control


def tls_settings(paths: KeyPaths, *, listen: bool) -> dict[str, Any]:
    """``transport.link.tls`` of a node: its certificate for the links it opens (sent only
    with ``enable_mtls``), and, for a listener, the same certificate for the links it
    accepts, whose clients must show one the fleet CA signed."""
    paths.check()
    tls: dict[str, Any] = {
        "root_ca_certificate": str(paths.ca),
        "enable_mtls": True,
        "connect_certificate": str(paths.cert),
        "connect_private_key": str(paths.key),
        # The listener's certificate must name the address dialled: a stolen vehicle
        # certificate cannot stand in for the station.
        "verify_name_on_connect": True,
        # A certificate that expires ends its links, not only the next handshake.
        "close_link_on_expiration": True,
    }
    if listen:
        tls["listen_certificate"] = str(paths.cert)
        tls["listen_private_key"] = str(paths.key)
    return tls


def wire_grants(identities: Iterable[Identity]) -> dict[str, list[str]]:
    """The keys each identity may put on the fleet's own bus (vehicles on the station's
    router, keys of :mod:`companion.wire`): Common Name -> key expressions.

    The station: every topic under id 0 and what it tells operators. A fixed-wing, relay
    or anchor N: :data:`VEHICLE_TOPICS` under N only. The world (base radar): the radar map
    and the clock. An operator: its requests to the station.
    """
    out: dict[str, list[str]] = {}
    for ident in identities:
        if ident.role == "station":
            keys = [f"{wire.KEY_PREFIX}/*/{STATION_ID}", *STATION_LOCAL_KEYS]
        elif ident.role in ("fixedwing", "relay", "anchor"):
            keys = [f"{wire.KEY_PREFIX}/{t}/{ident.node_id}" for t in VEHICLE_TOPICS]
        elif ident.role == "world":
            keys = list(WORLD_KEYS)
        else:
            keys = list(OPERATOR_REQUEST_KEYS)
        out[ident.cn] = keys
    return out


def access_control(grants: Mapping[str, Sequence[str]]) -> dict[str, Any]:
    """``access_control`` of the node that holds the links, from Common Name -> the key
    expressions that Common Name may put.

    Default deny: a certificate of the CA that is not in ``grants`` can do nothing. Every
    subject in ``grants`` may declare subscriptions (both ways) and be sent any sample
    (egress); a put it sends is let in only on its own keys.
    """
    if not grants:
        raise ValueError("access control needs at least one subject")
    cns = sorted(grants)
    rules: list[dict[str, Any]] = [
        {"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber"], "key_exprs": ["**"]},
        {"id": "receive", "permission": "allow", "flows": ["egress"],
         "messages": ["put"], "key_exprs": ["**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "fleet", "cert_common_names": cns}]
    policies: list[dict[str, Any]] = [{"id": "fleet", "rules": ["subscribe", "receive"],
                                       "subjects": ["fleet"]}]
    for cn in cns:
        keys = list(grants[cn])
        if not keys:
            continue  # receives only
        rules.append({"id": f"put:{cn}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put"], "key_exprs": keys})
        subjects.append({"id": f"cn:{cn}", "cert_common_names": [cn]})
        policies.append({"id": f"put:{cn}", "rules": [f"put:{cn}"], "subjects": [f"cn:{cn}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def zenoh_config(*, mode: str, listen: Sequence[str] = (), connect: Sequence[str] = (),
                 tls: Mapping[str, Any] | None = None,
                 acl: Mapping[str, Any] | None = None) -> str:
    """JSON text of a Zenoh config: no multicast scouting and no gossip (the links are the
    ones listed, so no node can reach another around the access control), only the
    ``tls`` protocol when ``tls`` is given."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"unknown Zenoh mode {mode!r}")
    if tls is not None:
        for ep in (*listen, *connect):
            if not ep.startswith("tls/"):
                raise ValueError(f"endpoint {ep!r} is not tls/ in a TLS config")
    check_listen_endpoints(listen)
    cfg: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if tls is not None:
        cfg["transport"] = {"link": {"protocols": ["tls"], "tls": dict(tls)}}
    if acl is not None:
        cfg["access_control"] = dict(acl)
    return json.dumps(cfg, indent=1)


def check_listen_endpoints(endpoints: Iterable[str]) -> None:
    """ValueError for a listen endpoint on every interface (0.0.0.0, [::]): a node listens on
    the address of the network it serves (the radio's subnet, the loopback), so that a
    network it also sits on (a ship's LAN, the internet) cannot reach its bus."""
    for ep in endpoints:
        _, _, addr = ep.partition("/")
        host = addr.partition("#")[0].rsplit(":", 1)[0].strip("[]")
        try:
            unspecified = ipaddress.ip_address(host).is_unspecified
        except ValueError:
            unspecified = False  # a DNS name: one interface's address
        if unspecified:
            raise ValueError(f"listen endpoint {ep!r} is every interface; name the address "
                             "of the network the node serves")


def certificate_identity(cert_pem: Path) -> Identity:
    """The identity a certificate file names (its Common Name); KeyFileError naming the file
    if it does not load or is no fleet certificate."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        cert = x509.load_pem_x509_certificate(Path(cert_pem).read_bytes())
        cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        return Identity.parse(str(cns[0].value))
    except (OSError, ValueError, IndexError) as exc:
        raise KeyFileError(f"{cert_pem}: not a fleet certificate ({exc})") from None


def check_node_certificate(config: Any, node_id: int) -> None:
    """KeyFileError if a Zenoh config's certificate names another mesh id than ``node_id``.

    A node publishes under its own id (``wire.key_for``), and the station's access control
    lets it put only under its certificate's: a companion started with another vehicle's
    certificate would be silenced message by message; this says so once, at start.
    ``config`` is a ``zenoh.Config``; one without a certificate passes.
    """
    path = json.loads(config.get_json("transport/link/tls/connect_certificate"))
    if not path:
        return
    ident = certificate_identity(Path(path))
    if ident.node_id is not None and ident.node_id != node_id:
        raise KeyFileError(f"{path}: the certificate is {ident.cn}'s, but this node is "
                           f"{node_id}: give it its own certificate (albatross keys issue "
                           f"{node_id})")
