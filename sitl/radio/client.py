"""A companion's bus when the radio is simulated by a separate world process.

In a multi-process SITL fleet (``albatross fleet up``) the companions never talk to
each other directly. :class:`SimRadioBus` is the :class:`~companion.bus.Bus` of one
agent: everything it publishes goes, wrapped in a :class:`TxFrame`, to the world on
``albatross/radio/tx/<id>``; the world draws the radio channel from the truth positions
(:mod:`sitl.radio.bridge`) and hands each delivery to its receiver on
``albatross/radio/rx/<id>`` as an :class:`RxFrame`. The mesh layer above
(:class:`companion.mesh.MeshNode`) does not know the difference; on hardware the
companion uses :class:`companion.bus.ZenohBus` over the real radio instead.

The companion never imports this module: :class:`SimRadioBus` is registered as the bus
wrapper ``sim-radio`` (entry-point group ``albatross.bus_wrappers`` in ``pyproject.toml``,
:mod:`companion.registry`), which ``albatross companion --sim-radio`` resolves by name.

Frames are versioned MessagePack arrays and validated on receipt: a bad frame is one
log line and is dropped. This module imports nothing from ``sitl/``.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

import msgspec

from albatross.ratelog import DropLog
from companion.bus import Bus, Callback, Subscription, key_matches

__all__ = ["RADIO_VERSION", "TX_PREFIX", "RX_PREFIX", "TxFrame", "RxFrame", "SimRadioBus",
           "tx_key", "rx_key", "encode_tx", "decode_tx", "encode_rx", "decode_rx",
           "RadioFrameError"]

log = logging.getLogger(__name__)

RADIO_VERSION = 1
TX_PREFIX = "albatross/radio/tx"
RX_PREFIX = "albatross/radio/rx"
MAX_PAYLOAD = 65536

_Key = Annotated[str, msgspec.Meta(min_length=1, max_length=256)]
_Payload = Annotated[bytes, msgspec.Meta(max_length=MAX_PAYLOAD)]
_Id = Annotated[int, msgspec.Meta(ge=0, le=0xFFFF)]


class TxFrame(msgspec.Struct, array_like=True, frozen=True):
    """What an agent puts on the air: the bus key and payload of one publication."""

    version: int
    key: _Key
    payload: _Payload


class RxFrame(msgspec.Struct, array_like=True, frozen=True):
    """One delivery to one receiver: who transmitted it, the key and the payload."""

    version: int
    tx: _Id
    key: _Key
    payload: _Payload


class RadioFrameError(ValueError):
    """A radio frame that does not decode or breaks a rule."""


_ENC = msgspec.msgpack.Encoder()
_DEC_TX = msgspec.msgpack.Decoder(TxFrame)
_DEC_RX = msgspec.msgpack.Decoder(RxFrame)


def tx_key(node_id: int) -> str:
    return f"{TX_PREFIX}/{node_id}"


def rx_key(node_id: int) -> str:
    return f"{RX_PREFIX}/{node_id}"


def encode_tx(key: str, payload: bytes) -> bytes:
    return _ENC.encode(TxFrame(RADIO_VERSION, key, bytes(payload)))


def encode_rx(tx: int, key: str, payload: bytes) -> bytes:
    return _ENC.encode(RxFrame(RADIO_VERSION, tx, key, bytes(payload)))


def _check(frame: TxFrame | RxFrame) -> None:
    if frame.version != RADIO_VERSION:
        raise RadioFrameError(f"radio frame version {frame.version} != {RADIO_VERSION}")
    if "*" in frame.key or frame.key.startswith("/") or frame.key.endswith("/"):
        raise RadioFrameError(f"bad key {frame.key!r}")


def _decode(data: bytes, decoder: msgspec.msgpack.Decoder) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise RadioFrameError(f"frame is {type(data).__name__}, not bytes")
    if len(data) > MAX_PAYLOAD + 512:
        raise RadioFrameError(f"frame of {len(data)} bytes is too long")
    try:
        frame = decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise RadioFrameError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - a frame's decoder must not raise anything else
        raise RadioFrameError(f"{type(exc).__name__}: {exc}") from None
    _check(frame)
    return frame


def decode_tx(data: bytes) -> TxFrame:
    """Decode and validate a :class:`TxFrame`; :class:`RadioFrameError` if bad."""
    return _decode(data, _DEC_TX)


def decode_rx(data: bytes) -> RxFrame:
    """Decode and validate an :class:`RxFrame`; :class:`RadioFrameError` if bad."""
    return _decode(data, _DEC_RX)


class SimRadioBus(Bus):
    """One agent's bus over the world's simulated radio (see the module docstring); a
    :class:`companion.registry.BusWrapper`.

    Parameters
    ----------
    inner : Bus
        The bus that reaches the world process (Zenoh).
    node_id : int
        This agent's mesh id (default: ``inner.node_id``).
    """

    def __init__(self, inner: Bus, node_id: int | None = None) -> None:
        self.inner = inner
        self.node_id = inner.node_id if node_id is None else node_id
        self._tx_key = tx_key(self.node_id)
        self._subs: list[Subscription] = []
        self.sent = 0
        self.received = 0
        self.bad_frames = 0
        #: frames dropped, by reason (one rate-limited line each)
        self.drops = DropLog(log, "radio frame")
        self._rx_sub = inner.subscribe(rx_key(self.node_id), self._on_rx)

    def publish(self, key: str, payload: bytes) -> None:
        self.sent += 1
        self.inner.publish(self._tx_key, encode_tx(key, payload))

    def _on_rx(self, key: str, data: bytes) -> None:
        try:
            frame = decode_rx(data)
        except RadioFrameError as exc:
            self.bad_frames += 1
            self.drops.drop("bad frame", exc, where=str(key)[:80])
            return
        if frame.tx == self.node_id:
            return  # a node never receives its own publications
        self.received += 1
        for sub in list(self._subs):
            if key_matches(sub.key_expr, frame.key):
                sub.callback(frame.key, frame.payload)

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        sub = Subscription(key_expr, callback, lambda: None)
        sub._on_close = lambda: self._subs.remove(sub)
        self._subs.append(sub)
        return sub

    def poll(self) -> int:
        return self.inner.poll()

    def close(self) -> None:
        self._subs.clear()
        self._rx_sub.close()
        self.inner.close()
