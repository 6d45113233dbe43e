"""MAVLink 2 signing: a key from a file, timestamps that survive a restart, and a receive check
that verifies a signature before it remembers anything about the packet.

What the MAVLink specification asks of a signing endpoint
(https://mavlink.io/en/guide/message_signing.html), and how this module does it:

* **The key**: 32 bytes, the same at both ends, from a file (:func:`load_key`): 64 hex digits
  (what ``openssl rand -hex 32`` writes, and :func:`write_key`), or the 32 raw bytes. A
  missing, unreadable, wrong-sized or all-zero file is a :class:`SigningError` naming the
  file; a file that group or others may read is a warning. MAVProxy's ``signing setup
  PASSPHRASE`` key is ``sha256(passphrase)`` (:func:`key_from_passphrase`), so
  ``printf %s PASSPHRASE | sha256sum | cut -d' ' -f1 > FILE`` gives the same key.
* **Timestamps**: 10 µs units since 2015-01-01 GMT, strictly increasing per stream (link id,
  system, component). The outgoing one starts at ``max(clock, stored + 60 s)`` -- ArduPilot
  boots at its stored value + 60 s (``GCS_Signing.cpp`` ``load_signing_key``) and we also have
  a clock -- and is stored beside the key (:func:`timestamp_path`) at start, at least every
  :data:`SAVE_EVERY_S` seconds and at exit; so a restart, even on a computer without a
  real-time clock whose clock came back behind, never sends a timestamp the receiver has
  already seen (it would be refused as a replay) and never reopens a replay window. It is
  raised to the clock every :data:`CLOCK_RAISE_S` (MAVProxy's ``idle_task``): pymavlink adds
  only 1 per packet sent, so an idle link would otherwise fall behind the clock and, after
  the receiver restarts, be refused as a stream more than a minute old.
* **The receive check** (:meth:`Signing.verify`, installed as the pymavlink object's
  ``check_signature``): the signature first, then the timestamp rules (a known stream must
  go forward; a new one may be at most 60 s behind our own timestamp; at most
  :data:`MAX_STREAMS` streams, as the C library's MAVLINK_MAX_SIGNING_STREAMS), then the
  bookkeeping. pymavlink 2.4.50's own ``check_signature`` stores the stream's timestamp
  *before* it checks the signature, so one forged packet with a far-future timestamp under a
  genuine stream's ids makes every later genuine packet of that stream look old: a denial
  of service from anyone who can send one packet. The C library (``mavlink_signature_check``)
  and ArduPilot check the signature first; so does this.
* **Unsigned packets** once a key is set: refused -- and so are badly signed and replayed
  ones -- except RADIO_STATUS and RADIO (a SiK radio's own, unsigned, packets), or on a link
  marked secure (ArduPilot's MAVLINK_COMM_0, its USB port), where everything is accepted, as
  ArduPilot's ``accept_unsigned_callback`` does. Refusals are counted per reason and logged
  at most once per :data:`LOG_EVERY_S` per reason, with the count.

One :class:`Signing` serves every MAVLink object of a process (:meth:`Signing.attach`, one per
link, each with its own link id): one key, one table of the streams heard (ArduPilot shares
``signing_streams`` between its channels), the largest outgoing timestamp stored.
:meth:`Signing.set_key` is SETUP_SIGNING's effect (the SITL autopilot's storage): a new key and
timestamp written to the files and applied to every attached link at once; all-zero disables.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "KEY_BYTES",
    "TICKS_PER_S",
    "BOOT_MARGIN_TICKS",
    "NEW_STREAM_WINDOW_TICKS",
    "MAX_STREAMS",
    "ACCEPTED_UNSIGNED",
    "SigningError",
    "Signing",
    "clock_ticks",
    "key_from_passphrase",
    "parse_key",
    "load_key",
    "write_key",
    "timestamp_path",
    "load_timestamp",
    "save_timestamp",
    "vehicle_keys",
    "judge_link",
    "REFUSED_REASON",
]

log = logging.getLogger(__name__)

KEY_BYTES = 32
#: Unix time of 2015-01-01 00:00:00 GMT, MAVLink signing's epoch.
EPOCH_2015 = 1420070400
#: Signing timestamps count 10 µs.
TICKS_PER_S = 100_000
#: A restart starts this far past the stored timestamp: ArduPilot's minute, which with a
#: store every 30 s covers whatever was sent after the last store.
BOOT_MARGIN_TICKS = 60 * TICKS_PER_S
#: A new stream may start at most this far behind our own timestamp (pymavlink, the C library).
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S
#: Streams remembered, as the C library's MAVLINK_MAX_SIGNING_STREAMS: only a sender holding
#: the key can add one, so a full table means a misconfiguration, not an attack.
MAX_STREAMS = 16
SAVE_EVERY_S = 30.0
CLOCK_RAISE_S = 10.0
LOG_EVERY_S = 10.0
#: Accepted unsigned on any link (ArduPilot's accept_list, MAVProxy's allow_unsigned):
#: RADIO_STATUS (109) and RADIO (166), which a telemetry radio inserts itself.
ACCEPTED_UNSIGNED = frozenset({109, 166})
#: The BAD_DATA reason pymavlink gives a refused packet (``decode``'s MAVError).
REFUSED_REASON = "Invalid signature"
#: Largest 48-bit timestamp: the field's width on the wire.
_MAX_TICKS = (1 << 48) - 1
_TIMESTAMP_VERSION = 1


class SigningError(ValueError):
    """A key or timestamp file that cannot be used; the message names the file."""


def clock_ticks(unix_time: float | None = None) -> int:
    """``unix_time`` (default: now) as a signing timestamp (0 before 2015)."""
    t = time.time() if unix_time is None else unix_time
    return max(0, int((t - EPOCH_2015) * TICKS_PER_S))


def key_from_passphrase(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` / ``signing key PASSPHRASE`` uses:
    SHA-256 of the ASCII passphrase (``mavproxy_signing.py`` ``passphrase_to_key``; its docs
    page says SHA-512, its code does not). ValueError for a non-ASCII passphrase, which
    MAVProxy cannot encode either."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def parse_key(data: bytes, where: str = "key") -> bytes:
    """A key file's content: 64 hex digits (surrounding white space allowed) or 32 raw
    bytes. SigningError naming ``where`` otherwise."""
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise SigningError(f"{where}: 64 characters but not hex digits (a key is 64 hex "
                               "digits, `openssl rand -hex 32`, or 32 raw bytes)") from None
    elif len(data) == KEY_BYTES:
        key = bytes(data)
    else:
        raise SigningError(f"{where}: {len(data)} bytes: a key is 64 hex digits "
                           "(`openssl rand -hex 32`) or 32 raw bytes")
    if not any(key):
        raise SigningError(f"{where}: an all-zero key is MAVLink's `signing off`, not a key")
    return key


def load_key(path: str | Path) -> bytes:
    """Read a key file (:func:`parse_key`); warn if group or others may read it."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except FileNotFoundError:
        raise SigningError(f"signing key {p}: no such file (make one: `openssl rand -hex 32 "
                           f"> {p}; chmod 600 {p}`, the same at both ends)") from None
    except OSError as exc:
        raise SigningError(f"signing key {p}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningError(f"signing key {p}: not a regular file")
    if st.st_mode & 0o077:
        log.warning("signing key %s: readable by %s (mode %o): chmod 600 %s", p,
                    "others" if st.st_mode & 0o007 else "its group", st.st_mode & 0o777, p)
    return parse_key(data, f"signing key {p}")


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a crash leaves the old or the new file), mode
    0600 from the start: a key is never readable by others, even for an instant."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Write ``key`` (default: 32 fresh random bytes) to ``path`` as 64 hex digits, mode 0600;
    return it. An all-zero ``key`` is written as is: SETUP_SIGNING's `signing off` in an
    autopilot's storage."""
    key = secrets.token_bytes(KEY_BYTES) if key is None else bytes(key)
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, not {len(key)}")
    _write_private(Path(path), key.hex().encode("ascii") + b"\n")
    return key


def timestamp_path(key_path: str | Path) -> Path:
    """Where the timestamp of the key at ``key_path`` is stored: beside it, ``KEY.timestamp``
    (so every program signing with one key on one computer -- the companion, the preflight --
    continues one sequence)."""
    p = Path(key_path)
    return p.with_name(p.name + ".timestamp")


def load_timestamp(path: str | Path) -> int | None:
    """The stored timestamp, None if there is none yet. A file that cannot be read as one is a
    warning naming it, and None: the clock alone then decides."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("signing timestamp %s: unreadable (%s): starting from the clock", p, exc)
        return None
    ts = doc.get("timestamp") if isinstance(doc, dict) else None
    if (not isinstance(doc, dict) or doc.get("version") != _TIMESTAMP_VERSION
            or not isinstance(ts, int) or isinstance(ts, bool) or not 0 <= ts <= _MAX_TICKS):
        log.warning("signing timestamp %s: not a version-%d timestamp file: starting from the "
                    "clock", p, _TIMESTAMP_VERSION)
        return None
    return ts


def save_timestamp(path: str | Path, ticks: int) -> None:
    """Store ``ticks`` at ``path`` (atomically, versioned JSON)."""
    doc = {"version": _TIMESTAMP_VERSION, "timestamp": int(ticks),
           "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                time.gmtime(EPOCH_2015 + ticks / TICKS_PER_S))}
    _write_private(Path(path), (json.dumps(doc) + "\n").encode("ascii"))


def vehicle_keys(folder: str | Path, name: str) -> tuple[Path, Path]:
    """One fresh key for one vehicle, written twice under ``folder`` (mode 0700): the
    autopilot's storage ``NAME.autopilot.key`` and the companion's ``NAME.companion.key`` --
    two files, as on a vehicle, so that each end stores its own timestamp beside its own
    copy. What ``albatross fleet up`` gives each shim and companion."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    autopilot, companion = d / f"{name}.autopilot.key", d / f"{name}.companion.key"
    write_key(companion, write_key(autopilot))
    return autopilot, companion


def judge_link(signing: Signing | None, heartbeat: Any | None) -> tuple[bool, str, str]:
    """What a preflight says of signing on the autopilot link: (go, detail, fix).
    ``signing``: the companion's (None: no --signing-key); ``heartbeat``: the autopilot's
    HEARTBEAT as received, None if none came. A keyed autopilot signs what it sends
    (ArduPilot on every channel once keyed), so its HEARTBEAT's signed flag says whether it
    has a key; whether it is *this* key, only the check of it (a refused HEARTBEAT) tells."""
    signed = heartbeat is not None and bool(heartbeat._header.incompat_flags & 1)
    setup = ("set the autopilot's key to the same one (MAVProxy `signing setup`, or "
             "SETUP_SIGNING over USB: docs/deploy.md)")
    if signing is None:
        if signed:
            return (False, "the autopilot signs (it has a key); the companion has none: its "
                    "commands and targets would be refused",
                    "give --signing-key FILE with the autopilot's key")
        if heartbeat is None:
            return True, "off (no --signing-key)", ""
        return True, "off: anyone who reaches the link can command the autopilot", ""
    c = signing.counts
    if heartbeat is None:
        if c["unsigned"]:
            return (False, f"{c['unsigned']} unsigned frames refused: the autopilot has no key",
                    setup)
        if c["bad_signature"]:
            return (False, f"{c['bad_signature']} frames signed with another key refused",
                    "the autopilot's key and --signing-key differ: " + setup)
        return False, "nothing heard to check", "see the autopilot link row"
    return True, f"on: the autopilot's frames verified with the key ({c['accepted']})", ""


class _Link:
    """One attached pymavlink MAVLink object and its policy."""

    __slots__ = ("mav", "secure", "name")

    def __init__(self, mav: Any, secure: bool, name: str) -> None:
        self.mav, self.secure, self.name = mav, secure, name


class Signing:
    """The signing state of one process: key, streams heard, outgoing timestamp, counters.

    ``key`` None: signing off (nothing signed, nothing refused) until :meth:`set_key`.
    ``timestamp_file`` None: timestamps are not stored (tests, in-memory runs).
    ``key_file``: where :meth:`set_key` writes a new key (an autopilot's storage); None
    keeps a new key in memory only. ``clock`` and ``monotonic`` are seams for tests.
    """

    def __init__(self, key: bytes | None = None, timestamp_file: str | Path | None = None,
                 key_file: str | Path | None = None, name: str = "mavlink",
                 clock: Callable[[], float] = time.time,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if key is not None and (len(key) != KEY_BYTES or not any(key)):
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, not all zero")
        self.key = key
        self.name = name
        self.timestamp_file = Path(timestamp_file) if timestamp_file is not None else None
        self.key_file = Path(key_file) if key_file is not None else None
        self._clock = clock
        self._mono = monotonic
        self._links: list[_Link] = []
        #: (link id, system, component) -> the last timestamp accepted from that stream
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = self._boot_timestamp()
        self.stored: int | None = None  #: the timestamp last written
        self.counts: dict[str, int] = {"accepted": 0, "unsigned": 0, "bad_signature": 0,
                                       "replayed": 0, "stale_stream": 0, "too_many_streams": 0,
                                       "exempt": 0}
        self._pending_reason: str | None = None
        self._last_log: dict[str, float] = {}
        self._since_log: dict[str, int] = {}
        self._next_save = self._mono() + SAVE_EVERY_S
        self._next_raise = self._mono() + CLOCK_RAISE_S
        self._save_warned = False
        if self.key is not None:
            self.save()  # the boot timestamp on disk at once: a crash soon after still moves on

    @classmethod
    def from_key_file(cls, path: str | Path, name: str = "mavlink", *, storage: bool = False,
                      **kw: Any) -> Signing:
        """Signing with the key in ``path`` and its timestamp beside it. ``storage``: the file
        is an autopilot's key storage, which :meth:`set_key` rewrites and which may hold the
        all-zero key SETUP_SIGNING leaves to say `signing off`."""
        p = Path(path)
        key: bytes | None
        if storage and p.exists():
            try:
                raw = bytes.fromhex(p.read_text().strip())
            except (OSError, ValueError):
                raw = b""
            key = None if len(raw) == KEY_BYTES and not any(raw) else load_key(p)
            if key is None:
                log.info("%s: %s holds the all-zero key: signing off", name, p)
        else:
            key = load_key(p)
        return cls(key, timestamp_path(p), key_file=p if storage else None, name=name, **kw)

    # -- state ----------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self.key is not None

    def _boot_timestamp(self) -> int:
        now = clock_ticks(self._clock())
        stored = load_timestamp(self.timestamp_file) if self.timestamp_file else None
        if stored is None:
            return now
        return min(max(now, stored + BOOT_MARGIN_TICKS), _MAX_TICKS)

    def _outgoing(self) -> int:
        """The largest timestamp any attached link would send next."""
        ts = self.timestamp
        for link in self._links:
            ts = max(ts, int(link.mav.signing.timestamp))
        return ts

    # -- links ----------------------------------------------------------------------------
    def attach(self, mav: Any, link_id: int = 0, secure: bool = False,
               name: str | None = None) -> None:
        """Sign what ``mav`` (a pymavlink ``MAVLink``) sends and check what it receives.
        ``link_id`` goes in every signature (ArduPilot uses its channel number); ``secure``:
        this link accepts unsigned packets (ArduPilot's channel 0, its USB port)."""
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id {link_id} is not in 0..255")
        link = _Link(mav, secure, name or f"{self.name}:{link_id}")
        self._links.append(link)
        mav.signing.link_id = link_id
        mav.signing.timestamp = self._outgoing()
        mav.signing.allow_unsigned_callback = (
            lambda _mav, msg_id, _link=link: self._allow_unsigned(_link, msg_id))
        # pymavlink's decode() calls self.check_signature: an instance attribute replaces the
        # method whose bookkeeping comes before the signature check (module docstring).
        mav.check_signature = (
            lambda msgbuf, src_system, src_component, _mav=mav:
            self.verify(_mav, msgbuf, src_system, src_component))
        self._apply(link)

    def _apply(self, link: _Link) -> None:
        s = link.mav.signing
        s.secret_key = self.key
        s.sign_outgoing = self.key is not None

    def set_key(self, key: bytes, timestamp: int = 0) -> bool:
        """SETUP_SIGNING's effect: ``key`` and ``timestamp`` stored (in :attr:`key_file` and the
        timestamp file, if any) and used on every link at once; an all-zero key with
        timestamp 0 turns signing off (ArduPilot's ``load_signing_key``). False if it could
        not be stored (the old state stays, as ArduPilot's "Failed to save signing key")."""
        key = bytes(key)
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, not {len(key)}")
        off = not any(key) and timestamp == 0
        try:
            if self.key_file is not None:
                write_key(self.key_file, key)
            if self.timestamp_file is not None:
                save_timestamp(self.timestamp_file, timestamp)
        except OSError as exc:
            log.error("%s: failed to save signing key: %s", self.name, exc)
            return False
        self.key = None if off else key
        self.streams.clear()  # streams signed with the old key say nothing of the new one
        # ArduPilot's load_signing_key starts at the stored timestamp + 60 s, after a
        # SETUP_SIGNING as after a boot; the clock (its GPS time) only ever raises it.
        start = min(max(int(timestamp) + BOOT_MARGIN_TICKS, clock_ticks(self._clock())),
                    _MAX_TICKS)
        self.timestamp = start
        for link in self._links:
            link.mav.signing.timestamp = start
            link.mav.signing.stream_timestamps.clear()
            self._apply(link)
        self.stored = timestamp
        log.warning("%s: MAVLink signing %s by SETUP_SIGNING", self.name,
                    "turned off" if off else "key set")
        return True

    # -- receive --------------------------------------------------------------------------
    def verify(self, mav: Any, msgbuf: bytes | bytearray, src_system: int,
               src_component: int) -> bool:
        """The signature of one received frame (the last 13 bytes: link id, 48-bit timestamp,
        48-bit signature), then its timestamp; only a frame that passes both updates the
        stream's timestamp and ours."""
        if self.key is None or len(msgbuf) < 13:
            self._pending_reason = "bad_signature"
            return False
        expected = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self._pending_reason = "bad_signature"
            return False
        link_id = msgbuf[-13]
        ts = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        local = int(mav.signing.timestamp)
        if last is not None:
            if ts <= last:
                self._pending_reason = "replayed"
                return False
        elif ts + NEW_STREAM_WINDOW_TICKS < local:
            self._pending_reason = "stale_stream"
            return False
        elif len(self.streams) >= MAX_STREAMS:
            self._pending_reason = "too_many_streams"
            return False
        self.streams[stream] = ts
        if ts > local:
            mav.signing.timestamp = ts
        self.counts["accepted"] += 1
        return True

    def _allow_unsigned(self, link: _Link, msg_id: int) -> bool:
        """pymavlink asks this of every unsigned packet and every one :meth:`verify` refused
        (``_pending_reason`` says which)."""
        reason = self._pending_reason or "unsigned"
        self._pending_reason = None
        if link.secure or msg_id in ACCEPTED_UNSIGNED:
            self.counts["exempt"] += 1
            return True
        self.counts[reason] += 1
        self._note_refused(link, reason, msg_id)
        return False

    def _note_refused(self, link: _Link, reason: str, msg_id: int) -> None:
        self._since_log[reason] = self._since_log.get(reason, 0) + 1
        now = self._mono()
        if now - self._last_log.get(reason, -1e9) < LOG_EVERY_S:
            return
        self._last_log[reason] = now
        n = self._since_log.pop(reason)
        why = {"unsigned": "unsigned (is signing set up at the other end, with this key?)",
               "bad_signature": "signed with another key",
               "replayed": "replayed (a timestamp already seen on its stream)",
               "stale_stream": "a new stream more than 60 s behind our timestamp",
               "too_many_streams": f"from a new stream beyond {MAX_STREAMS}"}[reason]
        log.warning("%s: refused %d MAVLink packet%s %s; last: %s", link.name, n,
                    "" if n == 1 else "s", why, _msg_name(msg_id))

    @property
    def refused(self) -> int:
        """Packets refused, all reasons."""
        c = self.counts
        return (c["unsigned"] + c["bad_signature"] + c["replayed"] + c["stale_stream"]
                + c["too_many_streams"])

    # -- time -----------------------------------------------------------------------------
    def tick(self) -> None:
        """Raise the outgoing timestamp to the clock every :data:`CLOCK_RAISE_S`, store it
        every :data:`SAVE_EVERY_S`; cheap when nothing is due (called on every poll)."""
        if self.key is None:
            return
        now = self._mono()
        if now >= self._next_raise:
            self._next_raise = now + CLOCK_RAISE_S
            clock = clock_ticks(self._clock())
            for link in self._links:
                if link.mav.signing.timestamp < clock:
                    link.mav.signing.timestamp = clock
        if now >= self._next_save:
            self._next_save = now + SAVE_EVERY_S
            self.save()

    def save(self) -> None:
        """Store the largest outgoing timestamp (if it moved on); a failure is one warning."""
        if self.timestamp_file is None or self.key is None:
            return
        ts = self._outgoing()
        self.timestamp = ts
        if self.stored is not None and ts <= self.stored:
            return
        try:
            save_timestamp(self.timestamp_file, ts)
        except OSError as exc:
            if not self._save_warned:
                self._save_warned = True
                log.warning("%s: cannot store the signing timestamp in %s (%s): a restart "
                            "may reuse timestamps and be refused until the clock passes them",
                            self.name, self.timestamp_file, exc.strerror or exc)
            return
        self.stored = ts

    def close(self) -> None:
        """Store the timestamp at exit."""
        self.save()

    def summary(self) -> str:
        """One line for a status: on/off and what was refused."""
        if self.key is None:
            return "signing off"
        c = self.counts
        return (f"signing on: {c['accepted']} accepted, {self.refused} refused "
                f"(unsigned {c['unsigned']}, bad signature {c['bad_signature']}, replayed "
                f"{c['replayed']}, stale {c['stale_stream']}), {c['exempt']} exempt")


def _msg_name(msg_id: int) -> str:
    # The v2 dialect module directly: companion.mavio imports this module (a cycle).
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    cls = mavlink2.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else f"message {msg_id}"
