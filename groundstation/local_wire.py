"""Local (non-radio) links of the ground station: operator CLI, base radar, SITL clock.

These travel over Zenoh on ``albatross/operator/...`` and ``albatross/sim/...`` keys,
never through the simulated radio: the operator's terminal, the ground station and the
radar on the USV docked at the base are wired together at the base.

==============================  ===================  ======================================
key                             from -> to           payload
==============================  ===================  ======================================
``albatross/operator/search``   ``albatross search``  :class:`SearchRequest`
                                -> ground station
``albatross/operator/status``   ground station ->     :class:`StationStatus` (2 Hz wall)
                                operators
``albatross/operator/radar``    base radar (SITL:     :class:`RadarScanMsg`, one revolution
                                world) -> station
``albatross/operator/command``  ``albatross vehicle`` :class:`VehicleCommand` (engage, arm,
                                -> ground station     takeoff, return, land one vehicle)
``albatross/operator/control``  ground station ->     :class:`ControlStatus` (2 Hz wall): the
                                operators             vehicles' releases, commands answered
``albatross/sim/clock``         SITL world ->         :class:`SimClockMsg` every world tick
                                ground station
==============================  ===================  ======================================

All are versioned MessagePack; :func:`decode` validates and returns None (one log line)
for a malformed payload.
"""

from __future__ import annotations

import logging
from enum import StrEnum
from typing import Annotated, TypeVar

import msgspec

from albatross.ratelog import DropLog

__all__ = ["OPERATOR_VERSION", "SEARCH_KEY", "STATUS_KEY", "RADAR_KEY", "CLOCK_KEY",
           "COMMAND_KEY", "CONTROL_KEY", "Phase", "SearchRequest", "VehicleView",
           "StationStatus", "RadarScanMsg", "SimClockMsg", "VEHICLE_COMMANDS", "VehicleCommand",
           "Release", "CommandAnswer", "ControlStatus", "encode", "decode"]

log = logging.getLogger(__name__)

OPERATOR_VERSION = 1
SEARCH_KEY = "albatross/operator/search"
STATUS_KEY = "albatross/operator/status"
RADAR_KEY = "albatross/operator/radar"
CLOCK_KEY = "albatross/sim/clock"
COMMAND_KEY = "albatross/operator/command"
CONTROL_KEY = "albatross/operator/control"

_F = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
_T = Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]


class Phase(StrEnum):
    """Where the ground station's search stands (a string on the wire and in comparisons)."""

    IDLE = "idle"  #: no search asked for yet
    PLANNING = "planning"  #: an informed search waits for the radar map (scan legs flown)
    SENDING = "sending"  #: the plan is out; not every fixed-wing has acknowledged it
    SEARCHING = "searching"  #: every fixed-wing flies its plan
    CONFIRMED = "confirmed"  #: the target is confirmed
    FAILED = "failed"  #: no plan could be made (the message says why)
    FLOWN = "flown"  #: every fixed-wing has flown its plan, none confirmed the target


class SearchRequest(msgspec.Struct, frozen=True):
    version: int
    request_id: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    strategy: Annotated[str, msgspec.Meta(max_length=32)]


class VehicleView(msgspec.Struct, frozen=True):
    """One vehicle as the ground station sees it from its heartbeats (``State``)."""

    name: str
    node_id: int
    role: int
    mode: int
    t: _T  #: origin time of the latest State heard
    x: _F
    y: _F
    z: _F
    pos_std: float
    heard: int  #: States heard so far
    #: the station has lost it: silent for ``mission.vehicle_lost_s`` (its position is the
    #: last it said, ``silent_s`` ago)
    lost: bool = False
    silent_s: float = 0.0  #: seconds since the station last heard it


class StationStatus(msgspec.Struct, frozen=True):
    version: int
    t: _T  #: the ground station's time (SITL: the world's simulated time)
    vehicles: list[VehicleView]
    request_id: str = ""
    strategy: str = ""
    phase: Phase = Phase.IDLE
    message: str = ""
    plan_acked: list[str] = []
    detections: int = 0
    target_hits: int = 0
    confirmed: bool = False
    target_x: float = 0.0
    target_y: float = 0.0
    confirmed_t: float = 0.0
    relays_repositioned_t: float = -1.0
    radar_scans: int = 0
    plan_vehicles: list[str] = []  #: the fixed-wings the current plan uses
    #: frame time at which the target was at (target_x, target_y): a detection can reach
    #: the station long after its frame, and the target moves on meanwhile
    target_seen_t: float = 0.0
    lost: list[str] = []  #: the vehicles lost (silent for ``mission.vehicle_lost_s``)
    replans: int = 0  #: plans re-made for a fixed-wing lost or back
    #: mesh messages the station dropped, by reason (malformed, forged, dated ahead...)
    dropped: dict[str, int] = {}


#: Returns one revolution may hold (the default scenario's: ~40; land clutter adds a few
#: hundred at most).
RADAR_MAX_RETURNS = 20_000
_Returns = Annotated[list[_F], msgspec.Meta(max_length=RADAR_MAX_RETURNS)]


class RadarScanMsg(msgspec.Struct, frozen=True, array_like=True):
    """One radar revolution's returns, as the radar outputs them (no truth): per return
    its time, position and spread, every one finite and bounded, the four lists of one
    length (a payload that breaks either is dropped by :func:`decode`)."""

    version: int
    t0: _T
    t: Annotated[list[_T], msgspec.Meta(max_length=RADAR_MAX_RETURNS)]
    x: _Returns
    y: _Returns
    sigma: Annotated[list[Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]],
                     msgspec.Meta(max_length=RADAR_MAX_RETURNS)]

    def __post_init__(self) -> None:
        n = len(self.t)
        if not len(self.x) == len(self.y) == len(self.sigma) == n:
            raise ValueError(f"returns of unequal lengths: t {n}, x {len(self.x)}, "
                             f"y {len(self.y)}, sigma {len(self.sigma)}")


class SimClockMsg(msgspec.Struct, frozen=True, array_like=True):
    version: int
    t: _T


#: What an operator may ask of one vehicle (:class:`VehicleCommand`).
VEHICLE_COMMANDS = ("engage", "arm", "takeoff", "return", "land")


class VehicleCommand(msgspec.Struct, frozen=True):
    """An operator's order to one vehicle, which the station sends it over the mesh:
    ``engage`` (its companion takes control again), ``arm`` (on the ground only), ``takeoff``,
    ``return``, ``land``. Re-sent by the operator until answered (:class:`ControlStatus`);
    a repeat of ``request_id`` is answered, not carried out again."""

    version: int
    request_id: Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
    vehicle: Annotated[str, msgspec.Meta(min_length=1, max_length=32)]
    command: Annotated[str, msgspec.Meta(max_length=16)]


class Release(msgspec.Struct, frozen=True):
    """A vehicle's companion let go of its autopilot (its ``Command RELEASED``)."""

    vehicle: str
    node_id: int
    t: _T  #: the station's time it was heard
    vehicle_t: _T  #: the vehicle's time it was sent
    reason: str  #: ``wire.ReleaseReason`` name, lower case (``mode_change``, ...)
    custom_mode: Annotated[int, msgspec.Meta(ge=0, le=0xFFFFFFFF)]


class CommandAnswer(msgspec.Struct, frozen=True):
    """What the station made of a :class:`VehicleCommand`."""

    request_id: str
    ok: bool
    message: str


class ControlStatus(msgspec.Struct, frozen=True):
    """Who has let go, and the operators' latest commands answered."""

    version: int
    t: _T
    releases: list[Release] = []
    answers: list[CommandAnswer] = []


_ENC = msgspec.msgpack.Encoder()
M = TypeVar("M", SearchRequest, StationStatus, RadarScanMsg, SimClockMsg, VehicleCommand,
            ControlStatus)


def encode(msg: msgspec.Struct) -> bytes:
    return _ENC.encode(msg)


#: Payloads :func:`decode` dropped, by reason (one rate-limited line per reason).
drops = DropLog(log, "operator payload")
_DECODERS: dict[type, msgspec.msgpack.Decoder] = {}
#: Longest payload taken (a status of a large fleet is a few kB; a radar revolution of
#: RADAR_MAX_RETURNS returns ~720 kB).
MAX_PAYLOAD = 1 << 20


def _printable(text: str) -> bool:
    return text.isascii() and text.isprintable()


def decode(data: bytes, cls: type[M]) -> M | None:
    """The ``cls`` in ``data``, or None (one rate-limited line) if it is malformed, of
    another version, or an operator's request whose ids are not printable ASCII (they go
    into log lines and file names). Never raises."""
    name = getattr(cls, "__name__", "?")
    try:
        if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) > MAX_PAYLOAD:
            drops.drop(f"bad {name}", "not bytes, or too long")
            return None
        dec = _DECODERS.get(cls)
        if dec is None:
            dec = _DECODERS[cls] = msgspec.msgpack.Decoder(cls)
        msg = dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        drops.drop(f"bad {name}", exc)
        return None
    except Exception as exc:  # noqa: BLE001 - a payload is only ever a drop
        drops.drop(f"bad {name}", f"{type(exc).__name__}: {exc}")
        return None
    if msg.version != OPERATOR_VERSION:
        drops.drop(f"{name} version", f"version {msg.version}")
        return None
    if isinstance(msg, SearchRequest | VehicleCommand) and not all(
            _printable(v) for v in msgspec.structs.astuple(msg)[1:]):
        drops.drop(f"bad {name}", "a field is not printable ASCII")
        return None
    return msg
