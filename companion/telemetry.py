"""What a control step runs on: the autopilot's telemetry as a real autopilot sends it.

A real ArduPlane or PX4 stamps each message on its own: ArduPilot at send time
(ATTITUDE ``time_boot_ms`` = ``millis()``, RAW_IMU/HIGHRES_IMU ``time_usec`` =
``micros64()``), PX4 ATTITUDE at the estimator sample; many ArduPlane builds have no
HIGHRES_IMU at all (RAW_IMU, in the mg / mrad/s of SCALED_IMU, instead); a radio link drops,
repeats and reorders. So a step cannot wait for an ATTITUDE and an IMU sample with the
same stamp (it would never come). Instead:

* :class:`AttitudeSteps` makes each ATTITUDE with a newer stamp than any before one step
  (repeats and older stamps ignored, counted), on a companion time that only goes forward
  (an autopilot restart or a ``time_boot_ms`` wrap re-bases it);
* :class:`ImuStore` keeps the last few samples of each IMU message, in SI units, and hands
  a step the one nearest its ATTITUDE stamp if that lies within :data:`IMU_FRESH_S`
  (HIGHRES_IMU first, then SCALED_IMU, then RAW_IMU);
* :class:`AirData` keeps VFR_HUD (airspeed, altitude, climb rate) and SCALED_PRESSURE, what
  a step falls back on without an IMU (and takes its altitude from without HIGHRES_IMU).

All times here are autopilot stamps in seconds, never the companion's wall clock.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.estimator import G, pressure_altitude

__all__ = ["IMU_FRESH_S", "AIR_DATA_FRESH_S", "REBOOT_S", "IMU_KINDS", "STALE_TELEMETRY_S",
           "ImuSample", "imu_sample", "drain_stale", "AttitudeSteps", "ImuStore", "AirData"]

log = logging.getLogger(__name__)

#: An IMU sample serves a step if stamped this close to its ATTITUDE [s]: more than the
#: ArduPilot send-time spread of two messages of one loop, less than two steps at 25 Hz.
IMU_FRESH_S = 0.06
#: VFR_HUD / SCALED_PRESSURE serve a step this long after they were sent [s]: ArduPlane
#: sends them at 1 Hz by default (SR EXTRA2 / RAW_SENS), the companion asks for more.
AIR_DATA_FRESH_S = 1.5
#: A stamp this much older than the newest is a restart (or the uint32 ms wrap), not
#: reordering: no link holds a message back for 10 s.
REBOOT_S = 10.0
#: The IMU messages a step may use, in the order preferred.
IMU_KINDS = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
#: Telemetry this much older than the newest ATTITUDE of the same batch is not stepped on
#: (:func:`drain_stale`): half the shorter of the autopilots' own timeouts of a companion's
#: targets (PX4 COM_OF_LOSS_T 1 s; ArduPlane GUIDED_TIMEOUT 3 s), so that a target from the
#: oldest telemetry kept still reaches the autopilot within its timeout, latency and all.
STALE_TELEMETRY_S = 0.5

_MG = G / 1000.0  # one milli-g [m/s²]
# MAVLink: time_usec is boot time or UNIX time, "inferred by the magnitude of the number".
_UNIX_USEC = 10**15  # 31 years after boot


@dataclass(frozen=True)
class ImuSample:
    """One IMU message in SI units: specific force and rates in the body FRD frame."""

    t: float  #: autopilot time of the sample [s]
    acc: np.ndarray  #: specific force [m/s²]
    gyro: np.ndarray  #: body rates [rad/s]
    pressure_alt: float | None  #: barometric altitude [m] (HIGHRES_IMU only)
    kind: str  #: the MAVLink message it came from


def imu_sample(msg: Any, now_s: float | None = None) -> ImuSample | None:
    """The :class:`ImuSample` of a HIGHRES_IMU, SCALED_IMU or RAW_IMU message; None for
    another message, another IMU's RAW_IMU (``id`` > 0), or a UNIX-time stamp while the
    autopilot time ``now_s`` (of the newest ATTITUDE) is not known yet.

    SCALED_IMU is in mG and mrad/s (MAVLink common.xml). RAW_IMU is "raw" by the
    standard, but ArduPilot sends it in the same units (``GCS_MAVLINK::send_raw_imu``:
    ``accel * 1000 / GRAVITY_MSS``, ``gyro * 1000``, id 0, the other IMUs as
    SCALED_IMU2/3), and PX4 sends HIGHRES_IMU: read in those units. A UNIX-time stamp
    cannot be set against ``time_boot_ms``: such a sample counts as sent at ``now_s``.
    """
    mtype = msg.get_type()
    if mtype == "HIGHRES_IMU":
        t = _usec(msg.time_usec, now_s)
        if t is None:
            return None
        # ArduPilot and PX4 fill pressure_alt with the last baro value whether or not
        # fields_updated flags it; an unflagged 0 is a build without a barometer.
        alt = float(msg.pressure_alt)
        has_alt = math.isfinite(alt) and (bool(msg.fields_updated & 0x800) or alt != 0.0)
        return ImuSample(t, np.array([msg.xacc, msg.yacc, msg.zacc], float),
                         np.array([msg.xgyro, msg.ygyro, msg.zgyro], float),
                         alt if has_alt else None, mtype)
    if mtype == "RAW_IMU":
        if getattr(msg, "id", 0):
            return None
        t = _usec(msg.time_usec, now_s)
    elif mtype == "SCALED_IMU":
        t = msg.time_boot_ms / 1000.0
    else:
        return None
    if t is None:
        return None
    return ImuSample(t, np.array([msg.xacc, msg.yacc, msg.zacc], float) * _MG,
                     np.array([msg.xgyro, msg.ygyro, msg.zgyro], float) / 1000.0, None, mtype)


def _stamp_s(msg: Any) -> float | None:
    """The autopilot time [s] a telemetry message is stamped with, None if it has none
    (or a UNIX-time one)."""
    ms = getattr(msg, "time_boot_ms", None)
    if ms is not None:
        return ms / 1000.0
    us = getattr(msg, "time_usec", None)
    if us is not None and us < _UNIX_USEC:
        return us / 1e6
    return None


def drain_stale(msgs: Sequence[Any], max_age_s: float = STALE_TELEMETRY_S) -> list[Any]:
    """``msgs`` without the stamped telemetry older than ``max_age_s`` before the last
    ATTITUDE of the same sender in the batch.

    A companion frozen (SIGSTOP, a stalled disk, a debugger) finds seconds of telemetry
    buffered when it runs again; stepping on each would send seconds of targets computed
    from the past, and neither ArduPlane nor PX4 checks a target's stamp: they would fly
    them. The batch is drained to its newest instead (the estimator predicts across the
    gap). Unstamped messages (HEARTBEAT, COMMAND_ACK, VFR_HUD, ...) all stay: they carry
    state, not a time to fly on. The reference is the last ATTITUDE in arrival order, not
    the largest stamp, so that an autopilot that restarted within the batch is not
    drained of everything after its restart."""
    newest: dict[tuple[int, int], float] = {}
    for m in msgs:
        if m.get_type() == "ATTITUDE":
            newest[(m.get_srcSystem(), m.get_srcComponent())] = m.time_boot_ms / 1000.0
    if not newest:
        return list(msgs)
    out = []
    for m in msgs:
        ref = newest.get((m.get_srcSystem(), m.get_srcComponent()))
        if ref is not None:
            t = _stamp_s(m)
            if t is not None and ref - t > max_age_s:
                continue
        out.append(m)
    return out


def _usec(time_usec: int, now_s: float | None) -> float | None:
    if time_usec >= _UNIX_USEC:
        return now_s
    return time_usec / 1e6


class AttitudeSteps:
    """Which ATTITUDE messages become control steps, and the companion time of each.

    :meth:`offer` each ATTITUDE as it arrives; a new one (stamp newer than any before) is
    held until :meth:`take` at the end of the batch, or until the next new one arrives,
    so that the IMU sample sent with it in the same batch (before or after it) is there
    for its step. Repeats and older stamps are dropped and counted. The companion time
    of a stamp is ``time_boot_ms / 1000`` (bit for bit), re-based after a restart so that
    it never goes back.
    """

    def __init__(self, reboot_s: float = REBOOT_S) -> None:
        self.reboot_s = reboot_s
        self.newest_ms: int | None = None  #: stamp of the newest ATTITUDE admitted
        self.t: float | None = None  #: companion time of that stamp [s]
        self.base_s = 0.0  #: added to stamps after a restart [s]
        self.repeats = 0
        self.older = 0
        self.restarts = 0
        self._period = 0.04  #: the last step interval, for the first step after a restart
        self._pending: tuple[Any, float] | None = None
        self._stepped_ms: int | None = None

    @property
    def now_s(self) -> float | None:
        """Autopilot time of the newest ATTITUDE [s] (its own clock, not re-based)."""
        return None if self.newest_ms is None else self.newest_ms / 1000.0

    def offer(self, att: Any) -> tuple[tuple[Any, float] | None, bool]:
        """``(step_now, repeat_of_stepped)``: the ATTITUDE held so far with its time when
        ``att`` is newer (step it before this one), and whether ``att`` repeats the stamp
        of the last one stepped (a lockstep autopilot resends a step it got no answer to)."""
        ms = int(att.time_boot_ms)
        if self.newest_ms is not None and ms <= self.newest_ms:
            if ms == self.newest_ms:
                self.repeats += 1
                return None, self._pending is None and ms == self._stepped_ms
            if self.newest_ms - ms < self.reboot_s * 1000.0:
                self.older += 1
                return None, False
            self.restarts += 1
            assert self.t is not None
            log.warning("autopilot time went back from %d to %d ms: restarted; "
                        "companion time goes on", self.newest_ms, ms)
            self.base_s = self.t + self._period - ms / 1000.0
        t = ms / 1000.0 + self.base_s
        if self.t is not None and t > self.t:
            self._period = t - self.t
        self.newest_ms, self.t = ms, t
        due, self._pending = self._pending, (att, t)
        if due is not None:
            self._stepped_ms = int(due[0].time_boot_ms)
        return due, False

    def take(self) -> tuple[Any, float] | None:
        """The ATTITUDE held (and its companion time), to step now; None if none."""
        due, self._pending = self._pending, None
        if due is not None:
            self._stepped_ms = int(due[0].time_boot_ms)
        return due


class ImuStore:
    """The last ``keep`` samples of each IMU message kind."""

    def __init__(self, fresh_s: float = IMU_FRESH_S, keep: int = 4) -> None:
        self.fresh_s = fresh_s
        self._samples: dict[str, deque[ImuSample]] = {k: deque(maxlen=keep) for k in IMU_KINDS}

    def add(self, sample: ImuSample) -> None:
        self._samples[sample.kind].append(sample)

    def for_step(self, t_att: float) -> ImuSample | None:
        """The sample of the most preferred kind nearest ``t_att`` (the step's ATTITUDE
        stamp [s]) within ``fresh_s``; None if no kind has one."""
        for kind in IMU_KINDS:
            best: ImuSample | None = None
            for s in self._samples[kind]:
                if abs(s.t - t_att) <= self.fresh_s + 1e-9 and (
                        best is None or abs(s.t - t_att) < abs(best.t - t_att)):
                    best = s
            if best is not None:
                return best
        return None


class AirData:
    """VFR_HUD and SCALED_PRESSURE: airspeed and altitude without (or beside) an IMU.

    VFR_HUD has no stamp: it counts as sent at the autopilot time of the newest ATTITUDE
    when it arrived (``now_s``). Its ``alt`` is ArduPilot's AHRS altitude (AMSL); the
    barometer of SCALED_PRESSURE is preferred, read with the same ISA formula as
    HIGHRES_IMU's ``pressure_alt``.
    """

    def __init__(self, fresh_s: float = AIR_DATA_FRESH_S) -> None:
        self.fresh_s = fresh_s
        self._airspeed: tuple[float, float] | None = None
        self._hud_alt: tuple[float, float] | None = None
        self._climb: tuple[float, float] | None = None
        self._baro_alt: tuple[float, float] | None = None

    def handle(self, msg: Any, now_s: float | None) -> None:
        mtype = msg.get_type()
        if mtype == "VFR_HUD":
            if now_s is None:
                return  # before the first ATTITUDE: no time to give it
            if math.isfinite(msg.airspeed):
                self._airspeed = (now_s, float(msg.airspeed))
            if math.isfinite(msg.alt):
                self._hud_alt = (now_s, float(msg.alt))
            if math.isfinite(msg.climb):
                self._climb = (now_s, float(msg.climb))
        elif mtype == "SCALED_PRESSURE":
            if math.isfinite(msg.press_abs) and msg.press_abs > 0:
                self._baro_alt = (msg.time_boot_ms / 1000.0, pressure_altitude(msg.press_abs))

    def _fresh(self, v: tuple[float, float] | None, t: float) -> float | None:
        if v is None or not -self.fresh_s <= t - v[0] <= self.fresh_s:
            return None
        return v[1]

    def airspeed(self, t: float) -> float | None:
        """Airspeed [m/s] fresh at autopilot time ``t``, or None."""
        return self._fresh(self._airspeed, t)

    def climb(self, t: float) -> float | None:
        """The autopilot's climb rate [m/s] (VFR_HUD, from its own IMU) fresh at ``t``."""
        return self._fresh(self._climb, t)

    def altitude(self, t: float) -> float | None:
        """Barometric altitude [m] fresh at ``t`` (SCALED_PRESSURE, else VFR_HUD), or None."""
        h = self._fresh(self._baro_alt, t)
        return h if h is not None else self._fresh(self._hud_alt, t)
