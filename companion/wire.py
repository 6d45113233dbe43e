"""Wire protocol: typed, versioned, compact binary messages (docs/protocol.md).

Every message is a ``msgspec.Struct`` encoded as a MessagePack *array* (field names
are not sent). All share a header, in this order:

==========  =========================================================
``version`` protocol version, :data:`WIRE_VERSION`
``kind``    message type (:class:`Kind`)
``sender``  id of the originating agent (0..65535)
``seq``     per-sender sequence number (duplicate suppression)
``hops``    radio hops travelled so far (0 when first sent)
``t``       origin time [s] of the sender's clock
==========  =========================================================

followed by the fields of the type. Decoding validates the version, the type and
every field's type and range (and cross-field rules such as equal list lengths);
:func:`decode` logs one line and returns ``None`` for a bad message, it never
raises. :func:`decode_strict` raises :class:`WireError` instead.

Key expressions (Zenoh) are ``albatross/v2/<topic>/<sender>``; see :func:`key_for`.
"""

from __future__ import annotations

import enum
import logging
from functools import lru_cache
from typing import Annotated, ClassVar, TypeAlias

import msgspec

from albatross.ratelog import DropLog

# The one role type of the project, defined beside the scenario's fleet (albatross/roles.py).
from albatross.roles import Role

__all__ = [
    "WIRE_VERSION",
    "KEY_PREFIX",
    "BROADCAST",
    "Kind",
    "Role",
    "Mode",
    "CommandCode",
    "ReleaseReason",
    "ORDER_CODES",
    "MAX_CUSTOM_MODE",
    "Message",
    "State",
    "RangeSet",
    "PositionEstimate",
    "Detection",
    "Plan",
    "Command",
    "RelayReposition",
    "DetectionAck",
    "DETECTION_ACK_MAX_SEQS",
    "AnyMessage",
    "WireError",
    "encode",
    "decode",
    "decode_strict",
    "key_for",
    "topic_of",
    "parse_key",
    "SeqCounter",
    "TOPICS",
]

log = logging.getLogger(__name__)
#: Messages :func:`decode` dropped, by reason (one rate-limited line per reason).
drops = DropLog(log, "message")

#: Protocol version carried by every message; a receiver drops any other.
WIRE_VERSION = 2
#: Root of every key expression.
KEY_PREFIX = f"albatross/v{WIRE_VERSION}"
#: ``target`` value addressing every agent.
BROADCAST = 0xFFFF

# Field types with their admissible ranges; msgspec checks them while decoding.
# A bounded float also rejects NaN and +-inf.
AgentId = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]
Seq = Annotated[int, msgspec.Meta(ge=0, le=0xFFFFFFFF)]
Hops = Annotated[int, msgspec.Meta(ge=0, le=255)]
Time = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e7)]
Coord = Annotated[float, msgspec.Meta(ge=-1.0e6, le=1.0e6)]
Speed = Annotated[float, msgspec.Meta(ge=-300.0, le=300.0)]
Range = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e5)]
Std = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e5)]
Var = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e10)]
CovOff = Annotated[float, msgspec.Meta(ge=-1.0e10, le=1.0e10)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Small = Annotated[int, msgspec.Meta(ge=0, le=255)]
#: The largest MAVLink ``custom_mode`` (a uint32): a RELEASED command carries one, and a
#: PX4 mode word (main << 16 | sub << 24) is far above any coordinate.
MAX_CUSTOM_MODE = 0xFFFFFFFF
Param = Annotated[float, msgspec.Meta(ge=-float(MAX_CUSTOM_MODE), le=float(MAX_CUSTOM_MODE))]
Waypoint = tuple[Coord, Coord, Coord]


class Kind(enum.IntEnum):
    """Message type numbers (never reuse a number)."""

    STATE = 1
    RANGE_SET = 2
    POSITION_ESTIMATE = 3
    DETECTION = 4
    PLAN = 5
    COMMAND = 6
    RELAY_REPOSITION = 7
    DETECTION_ACK = 8


class Mode(enum.IntEnum):
    """What a vehicle is doing, as its ``State`` says (a fixed-wing's flight phase,
    :mod:`companion.phases`, and its plan's progress)."""

    IDLE = 0  #: on the ground (disarmed, or armed before a takeoff)
    TAKEOFF = 1
    SEARCH = 2
    TRANSIT = 3
    LOITER = 4  #: airborne, not (yet) flying a plan: the autopilot's own loiter, or a plan's end
    RETURN = 5
    LANDED = 6
    #: the companion hears nothing from its autopilot (link lost): it has let go
    FAILSAFE = 7
    #: airborne, the companion has let go (``Command RELEASED``): the pilot's or the
    #: autopilot's until the ground station engages it again
    RELEASED = 8
    LANDING = 9


class CommandCode(enum.IntEnum):
    ARM = 1
    DISARM = 2
    START_SEARCH = 3
    STOP = 4
    RETURN = 5
    #: Ask the relays to move to configuration ``params[0]`` (0 or 1, one per half).
    REQUEST_RELAY_CONFIG = 6
    #: Target confirmed at ``params[0:2]`` (x, y): the search ends.
    TARGET_CONFIRMED = 7
    #: To the ground station: the sender flies plan ``params[0]`` (its ``plan_id``), sent
    #: for every copy of its halves received.
    PLAN_RECEIVED = 8
    #: Ground station -> vehicle: take control (the search's start, an operator's re-engage).
    #: ``params`` = [the order's id] (required): the station sends each order a few times
    #: over the lossy mesh, and a vehicle remembers the ids it acted on (the last few per
    #: code, not only the newest, since relays may reorder copies), so a late copy does not
    #: re-engage a vehicle the pilot has taken back meanwhile.
    ENGAGE = 9
    #: Vehicle -> ground station: the companion has let go of the autopilot, sent once per
    #: release: ``params`` = [:class:`ReleaseReason`, the autopilot's ``custom_mode`` then].
    RELEASED = 10
    #: Ground station -> vehicle (operator): take off (the autopilot's own takeoff).
    TAKEOFF = 11
    #: Ground station -> vehicle (operator): land (the autopilot's own landing).
    LAND = 12


#: The operator's orders to a vehicle: ``params`` is [order id], the copies of one order
#: sharing its id (acted on once; see ENGAGE). ENGAGE without an id is malformed; a
#: companion ignores the others without one too (an id-less ARM is a valid message, not an
#: order it acts on). DISARM is no order: no companion acts on it (it never disarms) and
#: the station never sends it.
ORDER_CODES = frozenset({CommandCode.ARM, CommandCode.ENGAGE, CommandCode.TAKEOFF,
                         CommandCode.RETURN, CommandCode.LAND})


class ReleaseReason(enum.IntEnum):
    """Why a companion let go of its autopilot (``Command RELEASED`` ``params[0]``)."""

    UNKNOWN = 0
    MODE_CHANGE = 1  #: the pilot or the autopilot changed the mode (its failsafe RTL, ...)
    DISARMED = 2
    LANDED = 3  #: (not sent by this version's companion)
    LINK_LOST = 4  #: the autopilot went silent for the link's ``loss_timeout_s``
    FAILSAFE = 5  #: the autopilot reports itself unhealthy (not sent by this version)
    #: told to engage while the autopilot says it is on the ground, or while its flight
    #: phase is not free flight (taking off, landing): refused
    NOT_AIRBORNE = 6
    OPERATOR = 7  #: told to let go (an operator's return or landing)
    REFUSED = 8  #: the autopilot refused the offboard switch, or accepted it and stayed out
    NO_ANSWER = 9  #: no COMMAND_ACK to the offboard switch (sent once, never re-sent)
    #: not armed, airborne and healthy within the engage wait, or no autopilot profile
    NOT_READY = 10


def _whole(v: float, lo: float, hi: float) -> bool:
    return float(v).is_integer() and lo <= v <= hi


def _check_params(code: int, params: list[float]) -> None:
    """The rules on a command's ``params`` beyond their range (ValueError)."""
    if code == CommandCode.ENGAGE:
        if len(params) != 1 or not _whole(params[0], 0, MAX_CUSTOM_MODE):
            raise ValueError(f"ENGAGE params {params}: expected [order id] (a whole number)")
    elif code in ORDER_CODES:
        if len(params) > 1 or (params and not _whole(params[0], 0, MAX_CUSTOM_MODE)):
            raise ValueError(f"{CommandCode(code).name} params {params}: at most one order "
                             "id (a whole number)")
    elif code == CommandCode.RELEASED:
        if (len(params) != 2 or not _whole(params[0], 0, 255)
                or int(params[0]) not in ReleaseReason._value2member_map_
                or not _whole(params[1], 0, MAX_CUSTOM_MODE)):
            raise ValueError(f"RELEASED params {params}: expected [reason code, custom_mode]")


class WireError(ValueError):
    """A received message is malformed, of an unknown type or another version.

    ``reason`` is a short fixed phrase (``"bad header"``, ``"bad Plan"``, ``"key"``...):
    receivers count drops by it, so it must not carry received data.
    """

    def __init__(self, message: str, reason: str = "malformed") -> None:
        super().__init__(message)
        self.reason = reason


class Message(
    msgspec.Struct, array_like=True, frozen=True, kw_only=True, forbid_unknown_fields=True
):
    """Common header; not sent on its own (see the module docstring)."""

    KIND: ClassVar[int] = 0
    TOPIC: ClassVar[str] = ""

    version: int = WIRE_VERSION
    kind: int = 0
    sender: AgentId
    seq: Seq
    hops: Hops = 0
    t: Time = 0.0

    def __post_init__(self) -> None:
        if self.kind != self.KIND:
            raise ValueError(f"kind {self.kind} does not match {type(self).__name__}")

    def forwarded(self) -> Message:
        """This message with its hop count incremented, for a relay to re-send."""
        return msgspec.structs.replace(self, hops=self.hops + 1)


class State(Message, kw_only=True):
    """Heartbeat and state of an agent, sent at ~1 Hz (supervision, relay map)."""

    KIND: ClassVar[int] = Kind.STATE
    TOPIC: ClassVar[str] = "state"
    kind: int = Kind.STATE
    role: Small
    mode: Small = Mode.IDLE
    armed: bool = False
    x: Coord = 0.0
    y: Coord = 0.0
    z: Coord = 0.0
    vx: Speed = 0.0
    vy: Speed = 0.0
    vz: Speed = 0.0
    pos_std: Std = 0.0
    battery: Unit = 1.0
    #: A fixed-wing's progress through its plans (MAVLink's MISSION_CURRENT for our own):
    #: the id of the plan it flies or last flew (0: none yet), and the index of that
    #: plan's waypoint it flies towards, its two halves taken as one route (the number of
    #: waypoints once the plan is flown to its end; where it left off, for a plan it left). The
    #: station follows a route by them through the stretches where it heard nothing.
    plan_id: Seq = 0
    wp: Annotated[int, msgspec.Meta(ge=0, le=2048)] = 0


class RangeSet(Message, kw_only=True):
    """Ranges measured by ``sender`` to ``peers`` at time ``t`` (1 Hz tick).

    ``z`` is the sender's altitude (barometer), so a receiver can project slant
    ranges to the horizontal plane. ``stds`` is the ranging standard deviation per
    range, or empty when the receiver should assume its default model.
    """

    KIND: ClassVar[int] = Kind.RANGE_SET
    TOPIC: ClassVar[str] = "ranges"
    kind: int = Kind.RANGE_SET
    z: Coord = 0.0
    peers: Annotated[list[AgentId], msgspec.Meta(max_length=128)] = []
    ranges: Annotated[list[Range], msgspec.Meta(max_length=128)] = []
    stds: Annotated[list[Std], msgspec.Meta(max_length=128)] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.peers) != len(self.ranges):
            raise ValueError("peers and ranges differ in length")
        if self.stds and len(self.stds) != len(self.ranges):
            raise ValueError("stds and ranges differ in length")
        if self.sender in self.peers:
            raise ValueError("a range from the sender to itself")


class PositionEstimate(Message, kw_only=True):
    """Horizontal position estimate of ``agent`` with its 2x2 covariance [m^2].

    ``tier`` is the anchor tier the agent can serve as (1 known exactly, 2 and 3
    hovering relays localized from lower tiers, 0 not an anchor).
    """

    KIND: ClassVar[int] = Kind.POSITION_ESTIMATE
    TOPIC: ClassVar[str] = "estimate"
    kind: int = Kind.POSITION_ESTIMATE
    agent: AgentId
    tier: Annotated[int, msgspec.Meta(ge=0, le=3)] = 0
    x: Coord
    y: Coord
    z: Coord = 0.0
    cov_xx: Var
    cov_xy: CovOff = 0.0
    cov_yy: Var

    def __post_init__(self) -> None:
        super().__post_init__()
        # Each agent announces only itself: an estimate "of" another id is forged, and
        # would grow every receiver's table of estimates by an id nobody flies.
        if self.agent != self.sender:
            raise ValueError(f"an estimate of agent {self.agent} sent by {self.sender}")


class Detection(Message, kw_only=True):
    """A vessel seen by the sender's camera, placed in the world frame."""

    KIND: ClassVar[int] = Kind.DETECTION
    TOPIC: ClassVar[str] = "detection"
    kind: int = Kind.DETECTION
    vessel: Annotated[int, msgspec.Meta(ge=0, le=6)]  # 0..6 = types A..G
    confidence: Unit
    x: Coord
    y: Coord
    std: Std = 0.0
    #: the frame was taken banked beyond the detector's envelope (a less reliable call)
    banked: bool = False


class Plan(Message, kw_only=True):
    """A path for ``target`` (waypoints x, y, z in the local ENU frame)."""

    KIND: ClassVar[int] = Kind.PLAN
    TOPIC: ClassVar[str] = "plan"
    kind: int = Kind.PLAN
    target: AgentId
    plan_id: Seq
    half: Annotated[int, msgspec.Meta(ge=0, le=1)] = 0
    speed: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 25.0
    waypoints: Annotated[list[Waypoint], msgspec.Meta(max_length=1024)] = []
    #: Half 0 only: ask for the second relay configuration once this many of the mission's
    #: waypoints are passed (the plan's lead time: relays arrive as half 0 ends). 0: not
    #: given, from the second-to-last waypoint of half 0.
    relay_after: Annotated[int, msgspec.Meta(ge=0, le=1024)] = 0
    #: Not the search itself but a leg to fly while it is planned (the informed search's
    #: scan leg, flown while the radar scans): the vehicle says TRANSIT, holds at its end
    #: and asks for no relays.
    transit: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.relay_after > len(self.waypoints) or (self.half == 1 and self.relay_after):
            raise ValueError(f"relay_after {self.relay_after} is not a waypoint count of half 0")


class Command(Message, kw_only=True):
    """A command to ``target`` (or :data:`BROADCAST`)."""

    KIND: ClassVar[int] = Kind.COMMAND
    TOPIC: ClassVar[str] = "cmd"
    kind: int = Kind.COMMAND
    target: AgentId
    code: Annotated[int, msgspec.Meta(ge=1, le=255)]
    params: Annotated[list[Param], msgspec.Meta(max_length=8)] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.code not in CommandCode._value2member_map_:
            raise ValueError(f"unknown command code {self.code}")
        _check_params(self.code, self.params)


class RelayReposition(Message, kw_only=True):
    """Move relay ``target`` to (x, y, z) as part of relay configuration ``config``."""

    KIND: ClassVar[int] = Kind.RELAY_REPOSITION
    TOPIC: ClassVar[str] = "relay"
    kind: int = Kind.RELAY_REPOSITION
    target: AgentId
    config: Annotated[int, msgspec.Meta(ge=0, le=255)] = 0
    x: Coord
    y: Coord
    z: Coord


#: Sequence numbers one ``DetectionAck`` holds at most.
DETECTION_ACK_MAX_SEQS = 64


class DetectionAck(Message, kw_only=True):
    """The ground station has ``target``'s detections sent with these sequence numbers."""

    KIND: ClassVar[int] = Kind.DETECTION_ACK
    TOPIC: ClassVar[str] = "detack"
    kind: int = Kind.DETECTION_ACK
    target: AgentId
    seqs: Annotated[list[Seq], msgspec.Meta(min_length=1, max_length=DETECTION_ACK_MAX_SEQS)]


AnyMessage: TypeAlias = (
    State | RangeSet | PositionEstimate | Detection | Plan | Command | RelayReposition
    | DetectionAck
)

_TYPES: dict[int, type[Message]] = {
    cls.KIND: cls
    for cls in (State, RangeSet, PositionEstimate, Detection, Plan, Command, RelayReposition,
                DetectionAck)
}
#: Topic name of each message type, as used in key expressions.
TOPICS: dict[str, type[Message]] = {cls.TOPIC: cls for cls in _TYPES.values()}
_DECODERS = {k: msgspec.msgpack.Decoder(cls) for k, cls in _TYPES.items()}


def _enc_hook(obj: object) -> object:
    # numpy scalars and arrays (e.g. a position from the solver) as plain numbers.
    item = getattr(obj, "tolist", None)
    if item is not None and type(obj).__module__ == "numpy":
        return item()
    # Anything else is not a wire type: encode() turns this into a WireError.
    raise TypeError(f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


class _Header(msgspec.Struct, array_like=True):
    # Decoded first, alone: extra trailing fields are ignored, so a message of
    # another version or type is identified before its body is interpreted.
    version: int
    kind: int


_HEADER = msgspec.msgpack.Decoder(_Header)
_MAX_SIZE = 64 * 1024


def encode(msg: Message, *, validate: bool = True) -> bytes:
    """Encode a message to bytes (MessagePack array).

    numpy scalars and arrays in fields are accepted. With ``validate`` (default)
    the bytes are decoded again with the receiver's rules, so a message a
    receiver would drop (a value out of range, lists of different lengths) raises
    :class:`WireError` here, at its source.
    """
    try:
        data = _ENCODER.encode(msg)
    except TypeError as exc:
        raise WireError(f"cannot encode {type(msg).__name__}: {exc}") from None
    if validate:
        dec = _DECODERS.get(msg.KIND)
        if dec is None:
            raise WireError(f"{type(msg).__name__} is not a message type")
        try:
            dec.decode(data)
        except msgspec.DecodeError as exc:
            raise WireError(f"invalid {type(msg).__name__}: {exc}") from None
    return data


def decode_strict(data: bytes, key: str | None = None) -> AnyMessage:
    """Decode and validate ``data``; raise :class:`WireError` if it is bad.

    When ``key`` is given it must be the message's own key expression
    (topic of its type, sender id), so a message published on the wrong key is
    rejected too. Valid results are memoized (messages are immutable): on a flooded
    mesh every agent receives the same bytes, often several times.
    """
    if isinstance(data, bytes):
        return _decode_cached(data, key)
    return _decode_uncached(data, key)


@lru_cache(maxsize=4096)
def _decode_cached(data: bytes, key: str | None) -> AnyMessage:
    return _decode_uncached(data, key)


def _decode_uncached(data: bytes, key: str | None = None) -> AnyMessage:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"payload is {type(data).__name__}, not bytes", "not bytes")
    if len(data) > _MAX_SIZE:
        raise WireError(f"payload of {len(data)} bytes exceeds {_MAX_SIZE}", "too large")
    # The key first: it is cheap, and a payload on a key that is not a message key is
    # nobody's message whatever it holds.
    topic, sender = parse_key(key) if key is not None else ("", -1)
    try:
        head = _HEADER.decode(data)
    except msgspec.DecodeError as exc:
        raise WireError(f"bad header: {exc}", "bad header") from None
    if head.version != WIRE_VERSION:
        raise WireError(f"version {head.version}, expected {WIRE_VERSION}", "version")
    dec = _DECODERS.get(head.kind)
    if dec is None:
        raise WireError(f"unknown message kind {head.kind}", "unknown kind")
    name = _TYPES[head.kind].__name__
    try:
        msg = dec.decode(data)
    except msgspec.DecodeError as exc:
        raise WireError(f"bad {name}: {exc}", f"bad {name}") from None
    if key is not None and (topic != msg.TOPIC or sender != msg.sender):
        # A node publishes only under its own id (and the access control of the bus
        # enforces it where it is on): a claimed sender that is not the key's is forged.
        raise WireError(f"{name} from {msg.sender} on key {key}", "sender is not the key's")
    return msg  # type: ignore[return-value]


def decode(data: bytes, key: str | None = None) -> AnyMessage | None:
    """Decode and validate ``data``; on any error log one (rate-limited) line and return
    ``None``. It never raises: an error this module did not foresee is a drop too."""
    try:
        # decode_strict(), without one call level: this runs for every copy heard.
        if isinstance(data, bytes) and (key is None or isinstance(key, str)):
            return _decode_cached(data, key)
        return _decode_uncached(data, key)
    except WireError as exc:
        drops.drop(exc.reason, exc, where=f"{key:.80}" if isinstance(key, str) else "?")
    except Exception as exc:  # noqa: BLE001 - the contract: a bad message is only a drop
        drops.drop("decoder error", f"{type(exc).__name__}: {exc}",
                   where=f"{key:.80}" if isinstance(key, str) else "?")
    return None


def topic_of(msg: Message | type[Message]) -> str:
    return msg.TOPIC


def key_for(msg: Message) -> str:
    """Key expression of a message: ``albatross/v2/<topic>/<sender>``."""
    return f"{KEY_PREFIX}/{msg.TOPIC}/{msg.sender}"


_ASCII_DIGITS = frozenset("0123456789")


def parse_key(key: str) -> tuple[str, int]:
    """Split ``albatross/v2/<topic>/<sender>`` into (topic, sender); WireError if bad.

    The sender must be plain ASCII digits, 0..65535: ``str.isdigit`` also accepts other
    scripts' digits and superscripts, some of which ``int`` refuses (a crash), others it
    reads as a number the key was never written with.
    """
    if not isinstance(key, str) or len(key) > 128:
        raise WireError(f"not a message key: {key!r:.80}", "bad key")
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "albatross" or parts[1] != f"v{WIRE_VERSION}" \
            or parts[2] not in TOPICS:
        raise WireError(f"not a message key: {key!r:.80}", "bad key")
    sid = parts[3]
    if not sid or len(sid) > 5 or not _ASCII_DIGITS.issuperset(sid) or int(sid) > 0xFFFF:
        raise WireError(f"bad sender id in key {key!r:.80}", "bad key")
    return parts[2], int(sid)


class SeqCounter:
    """Per-sender sequence numbers, wrapping at 2**32."""

    def __init__(self, start: int = 0) -> None:
        self._next = start & 0xFFFFFFFF

    def __call__(self) -> int:
        s = self._next
        self._next = (s + 1) & 0xFFFFFFFF
        return s
