"""The companion's side of its MAVLink link to one autopilot.

What the link keeps: the autopilot's telemetry state (mode, armed, in the air, healthy,
airspeed, home), the clock offset to the autopilot (TIMESYNC), the telemetry streams it
asked for (SET_MESSAGE_INTERVAL; a timed-out, temporarily refused or silent stream is asked
again within bounds, a refused one falls back, and one the control loop steps on that
arrives at under half its rate -- another client set it down -- is asked again, within
bounds too), and loss detection (``lost`` once nothing
has arrived for ``loss_timeout_s`` on the link's clock). Only the autopilot itself (the
target system's component 1) is listened to, and only what it sends to everyone or to the
companion (:meth:`AutopilotLink.accepts`): a gimbal or camera of the same system, another
vehicle or a ground station on a shared link, an answer to a ground station's command, say
nothing of the vehicle or of the companion's requests. After a loss or a restart of the
autopilot (its ATTITUDE time going back) the streams and the clock offset are set up
again: both are forgotten by a reboot.

What it decides: whether the companion is in control. A pilot must be able to trust it,
so control is taken only when told (:meth:`AutopilotLink.engage`) and only from an
autopilot that is armed, in the air and healthy; it is given up for good -- until told
again -- the moment the pilot or the autopilot changes the mode, or the vehicle is
disarmed. Told while the autopilot says it is on the ground, or while anyone changes the
mode before the switch, or not ready in time, it gives up at once: it never waits to take
a vehicle from its pilot at launch. The link never arms in flight and never disarms. The
autopilot-specific parts (mode numbers, the offboard switch, PX4's setpoint warm-up, the
streams) come from the autopilot's profile (:mod:`companion.autopilots`);
``docs/autopilots.md`` has the facts and their sources.

Control states::

    IDLE --engage()--> ENGAGING --(armed, in air, healthy; PX4: >= 1 s of setpoints;
                                   the offboard mode confirmed)--> ENGAGED
    ENGAGING --(on the ground, another mode, not ready within ENGAGE_WAIT_S + warm-up,
                switch refused or unanswered)--> RELEASED
    ENGAGED --(another mode, disarmed, release())--> RELEASED
    ENGAGING, ENGAGED --(silent for loss_timeout_s; release_on_loss, not lockstep)--> RELEASED
    RELEASED --engage()--> ENGAGING

Each release carries a :class:`Release`: a typed :class:`ReleaseCause` and a text for
people. The flight code asks :attr:`AutopilotLink.may_send` (the send_* methods do, and send
nothing otherwise -- nor anything not finite).

"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from albatross.clock import Clock
from albatross.ratelog import DropLog
from companion.autopilots import (
    AUTOPILOT_SETTINGS,
    AutopilotProfile,
    StreamRequest,
    select_profile,
)
from companion.commands import TIMEOUT, CommandSender, result_name
from companion.extnav import ExternalNav, euler_to_quaternion  # (re-exported)
from companion.mavio import AUTOPILOT_COMPONENT_ID, MavEndpoint, addressed_to, mavlink2

__all__ = ["AutopilotLink", "ControlState", "ReleaseCause", "Release", "StreamState",
           "DEFAULT_ORIGIN", "AUTOPILOT_COMPONENT", "ENGAGE_WAIT_S", "euler_to_quaternion",
           "telemetry_invalid"]

log = logging.getLogger(__name__)
M = mavlink2

#: Latitude, longitude [deg] and altitude AMSL [m] of the SITL's ENU origin
#: (``sitl.autopilot.fixedwing.FixedWingConfig``): the EKF origin told to the autopilot.
DEFAULT_ORIGIN = (24.4, 54.4, 0.0)

#: Requests of one stream at most (first ask + re-asks after a timeout, a temporary
#: refusal or an accepted stream that never arrives).
MAX_STREAM_REQUESTS = 3
STREAM_RETRY_S = 2.0  #: wait before re-asking a timed-out or temporarily refused stream
STREAM_SEEN_WAIT_S = 3.0  #: an accepted stream must show up within this (or 3 periods)
#: The streams the control loop steps on (ATTITUDE, the IMU's: asked at 10 Hz or more) are
#: watched once they arrive: a ground station or router sharing the channel may set their
#: rates down (ArduPilot's REQUEST_DATA_STREAM sets every SR group of the channel, ATTITUDE
#: with them; MAVProxy sends one at 4 Hz on connecting), and the companion would then fly on
#: a 4 Hz loop. Below RATE_LOW_FRACTION of the rate asked over RATE_WINDOW_S of link time,
#: the stream is asked for again, at most RATE_REASKS times per set-up.
RATE_WATCH_MIN_HZ = 10.0
RATE_WINDOW_S = 5.0
RATE_LOW_FRACTION = 0.5
RATE_REASKS = 3
HOME_RETRY_S = 5.0
HOME_MAX_REQUESTS = 12
#: EXTENDED_SYS_STATE older than this no longer says whether the vehicle flies.
LANDED_STATE_FRESH_S = 3.0
#: PX4 ACCEPTs a mode it then does not enter: the heartbeat must show it within this.
OFFBOARD_CONFIRM_S = 3.0
#: Setpoints further apart than this break PX4's warm-up stream (it wants >= 2 Hz).
SETPOINT_GAP_S = 0.5
TIMESYNC_SAMPLES = 8
TIMESYNC_MAX_RTT_S = 1.0
#: MAV_COMP_ID_AUTOPILOT1: the only component whose messages describe the vehicle.
AUTOPILOT_COMPONENT = AUTOPILOT_COMPONENT_ID
#: How long ENGAGING waits for an armed, airborne, healthy autopilot (plus the profile's
#: warm-up) before it gives up: an order told long ago must not take a vehicle later.
ENGAGE_WAIT_S = 5.0
#: The offboard switch goes out only on a heartbeat this recent: the mode it replaces must
#: still be the one remembered (a pilot's change may be in a heartbeat not yet heard).
HEARTBEAT_FRESH_S = 1.5
#: ATTITUDE time going back by more than this is a restart of the autopilot, not reordering.
RESTART_BACK_S = 3.0
#: The autopilots' own timeouts of companion targets with stock parameters (ArduPlane
#: GUIDED_TIMEOUT, PX4 COM_OF_LOSS_T): a target older than this is not sent.
ARDUPILOT_GUIDED_TIMEOUT_S = 3.0
PX4_OFFBOARD_LOSS_S = 1.0
#: Bounds of what an autopilot's telemetry can hold (beyond: a corrupted or forged field).
MAX_RATE_RAD_S = 100.0  #: body rate (ArduPilot's gyros saturate at 2000 deg/s, 35 rad/s)
MAX_ACCEL_MPS2 = 1000.0  #: specific force (about 100 g; IMUs saturate at 16-32 g)
MAX_SPEED_MPS = 1000.0  #: airspeed, groundspeed, climb rate
MAX_ALT_M = 1e5  #: altitude above sea level or home, either sign
STATUS_TEXTS_KEPT = 100

_REQUIRED_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                     | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_REFUSED = (M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_FAILED)


def telemetry_invalid(msg: Any) -> str | None:
    """Why a message from the autopilot cannot be used (a field not finite or out of what
    the autopilot can send), or None. Integer fields are bounded by the wire; the float
    ones are checked where a step, the estimator or the link state uses them."""
    mtype = msg.get_type()
    if mtype == "ATTITUDE":
        angles = (msg.roll, msg.pitch, msg.yaw)
        if not all(math.isfinite(v) and abs(v) <= 2 * math.pi + 1e-3 for v in angles):
            return "attitude not finite or out of range"
        if not all(math.isfinite(v) and abs(v) <= MAX_RATE_RAD_S
                   for v in (msg.rollspeed, msg.pitchspeed, msg.yawspeed)):
            return "body rates not finite or out of range"
    elif mtype == "HIGHRES_IMU":
        if not all(math.isfinite(v) and abs(v) <= MAX_ACCEL_MPS2
                   for v in (msg.xacc, msg.yacc, msg.zacc)):
            return "acceleration not finite or out of range"
        if not all(math.isfinite(v) and abs(v) <= MAX_RATE_RAD_S
                   for v in (msg.xgyro, msg.ygyro, msg.zgyro)):
            return "body rates not finite or out of range"
        if math.isinf(msg.pressure_alt) or abs(msg.pressure_alt) > MAX_ALT_M:
            return "pressure altitude out of range"  # NaN: none (imu_sample)
    elif mtype == "SCALED_PRESSURE":
        if not (math.isfinite(msg.press_abs) and 0.0 <= msg.press_abs <= 2000.0):
            return "pressure not finite or out of range"
    elif mtype == "VFR_HUD":
        if not all(math.isfinite(v) and abs(v) <= MAX_SPEED_MPS
                   for v in (msg.airspeed, msg.groundspeed, msg.climb)):
            return "speeds not finite or out of range"
        if not (math.isfinite(msg.alt) and abs(msg.alt) <= MAX_ALT_M):
            return "altitude not finite or out of range"
    elif mtype in ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
        lat = msg.lat if mtype == "GLOBAL_POSITION_INT" else msg.latitude
        lon = msg.lon if mtype == "GLOBAL_POSITION_INT" else msg.longitude
        if abs(lat) > 900_000_000 or abs(lon) > 1_800_000_000:
            return "position out of range"
    return None


def _autopilot_name(autopilot: int) -> str:
    entry = M.enums["MAV_AUTOPILOT"].get(autopilot)
    name = entry.name.removeprefix("MAV_AUTOPILOT_") if entry is not None else "?"
    return f"{autopilot} ({name})"


class ControlState(enum.Enum):
    IDLE = "idle"
    ENGAGING = "engaging"
    ENGAGED = "engaged"
    RELEASED = "released"


class ReleaseCause(enum.Enum):
    """Why the link let go (or refused to take control): what a program acts on; the
    :class:`Release` text is for people."""

    MODE_CHANGE = "mode_change"  #: the pilot or the autopilot changed the mode
    DISARMED = "disarmed"
    NOT_AIRBORNE = "not_airborne"  #: told to engage while the autopilot says on the ground
    REFUSED = "refused"  #: the autopilot refused the offboard switch, or did not enter it
    NO_ANSWER = "no_answer"  #: no COMMAND_ACK to the offboard switch
    NOT_READY = "not_ready"  #: not armed, airborne and healthy in time; no profile
    OPERATOR = "operator"  #: :meth:`AutopilotLink.release` (an operator's return, landing)
    LINK_LOST = "link_lost"  #: nothing heard of the autopilot for ``loss_timeout_s``


@dataclass(frozen=True)
class Release:
    """One release: its cause and a short text (``"mode FBWA"``); ``str()`` is the text."""

    cause: ReleaseCause
    text: str

    def __str__(self) -> str:
        return self.text


class _Elapsed:
    """Seconds since a start, on the autopilot's clock (its newest ATTITUDE stamp) once
    there is one, the link's before. A lockstep SITL runs faster or slower than the
    link's wall clock: waits the autopilot should see are timed on its own time."""

    def __init__(self, link_now: float, ap_now: float | None) -> None:
        self.link0, self.ap0 = link_now, ap_now

    def __call__(self, link_now: float, ap_now: float | None) -> float:
        if ap_now is None:
            return link_now - self.link0
        if self.ap0 is None or ap_now < self.ap0:
            # The first stamp (or a restarted autopilot's): go on from the link's count.
            self.ap0 = ap_now - (link_now - self.link0)
        return ap_now - self.ap0


@dataclass
class StreamState:
    """One requested stream: ``state`` is pending (asked, no answer yet or re-asking),
    accepted (ACK ACCEPTED, none seen yet), seen, refused (FAILED/DENIED/UNSUPPORTED) or
    gave_up (bounded re-asks spent)."""

    request: StreamRequest
    state: str = "pending"
    requests: int = 0
    accepted_at: float | None = None
    retry_at: float | None = None
    seen: int = 0  #: messages of this kind since the last request
    #: rate watch (RATE_WINDOW_S): start of the window and its count, re-asks made
    window_start: float | None = None
    window_count: int = 0
    rate_reasks: int = 0


class AutopilotLink:
    """Telemetry state, stream requests, TIMESYNC and control of one autopilot.

    ``autopilot``: ``"auto"`` (the profile from the first HEARTBEAT's ``autopilot`` field),
    ``"ardupilot"`` or ``"px4"`` (forced). ``lockstep``: acknowledge each ATTITUDE with a
    NAMED_VALUE_INT "LOCKSTEP" (:meth:`lockstep_ack`), for the SITL's lockstep runner.
    ``release_on_loss``: a lost link releases control (a fixed-wing's; a relay holding its
    position takes it up again when the link is back, as it took it at start).
    ``origin``: the geodetic origin of the companion's ENU frame, for external navigation.
    """

    def __init__(
        self,
        endpoint: MavEndpoint,
        clock: Clock,
        target_system: int = 1,
        loss_timeout_s: float = 2.0,
        heartbeat_hz: float = 1.0,
        *,
        autopilot: str = "auto",
        name: str = "companion",
        lockstep: bool = False,
        release_on_loss: bool = True,
        origin: tuple[float, float, float] = DEFAULT_ORIGIN,
        extnav_hz: float = 10.0,
        command_timeout_s: float = 1.0,
        command_tries: int = 3,
        timesync_hz: float = 1.0,
    ) -> None:
        if autopilot not in AUTOPILOT_SETTINGS:
            raise ValueError(f"autopilot {autopilot!r} is none of "
                             f"{', '.join(AUTOPILOT_SETTINGS)}")
        self.endpoint = endpoint
        self.clock = clock
        self.target_system = target_system
        self.loss_timeout_s = loss_timeout_s
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.autopilot_setting = autopilot
        self.name = name
        self.lockstep = lockstep
        self.release_on_loss = release_on_loss
        self.origin = origin
        self.extnav_hz = extnav_hz
        self.timesync_period = 1.0 / timesync_hz
        self.commands = CommandSender(endpoint, clock, target_system, 1, command_timeout_s,
                                      command_tries, name=name)
        #: The autopilot's profile; forced ones from the start, "auto" from the HEARTBEAT.
        self.profile: AutopilotProfile | None = select_profile(autopilot)
        # -- telemetry state
        self.last_rx: float | None = None
        self.lost = False
        self.loss_events = 0
        self.mode: int | None = None
        self.armed = False
        self.system_status: int | None = None
        self.vehicle_type: int | None = None
        self.autopilot_type: int | None = None
        self.landed_state: int | None = None
        self.airspeed: float | None = None
        self.groundspeed: float | None = None
        self.vfr_alt: float | None = None
        self.climb: float | None = None
        self.relative_alt: float | None = None  #: GLOBAL_POSITION_INT, above home [m]
        self.home: tuple[float, float, float] | None = None
        self.status_texts: deque[tuple[float, str]] = deque(maxlen=STATUS_TEXTS_KEPT)
        self.streams: dict[str, StreamState] = {}
        self._landed_at = -math.inf
        self._sys_status_seen = False
        self._sensors_ok = False
        self._home_requests = 0
        self._home_next = math.inf
        self._att_s: float | None = None  #: the newest ATTITUDE stamp [s, autopilot clock]
        self._hb_age: _Elapsed | None = None  #: since the last autopilot HEARTBEAT
        self._autopilot_heard = False  #: an autopilot HEARTBEAT came (profile or not)
        self._nonfinite_warned: set[str] = set()
        #: What the link refused of its autopilot's messages (fields not finite or out of
        #: range: never handed to the flight loop) or failed on (``rx_faults``), by reason
        #: in :attr:`rx_drops`; and the
        #: targets it did not send: not finite (``targets_not_finite``) or computed from
        #: telemetry older than the autopilot's command timeout (``stale_targets``).
        self.rx_rejected = 0
        self.rx_faults = 0
        self.rx_drops = DropLog(log, "autopilot message")
        self.targets_not_finite = 0
        self.stale_targets = 0
        self.tx_drops = DropLog(log, "target")
        # -- clock offset
        self.clock_offset_s: float | None = None
        self.timesync_rtt_s: float | None = None
        self._ts_out: dict[int, float] = {}
        self._ts_samples: deque[tuple[float, float]] = deque(maxlen=TIMESYNC_SAMPLES)
        self._next_timesync = -math.inf
        # -- control
        self.control = ControlState.IDLE
        self.release_reason: str | None = None
        self.release_cause: ReleaseCause | None = None
        self.on_release: Callable[[Release], None] | None = None
        self._switch_sent = False
        self._mode_at_engage: int | None = None
        self._engage_wait: _Elapsed | None = None
        self._switch_accepted_at: float | None = None
        self._sp_run_start: float | None = None
        self._sp_last: float | None = None
        self._sp_last_link = -math.inf
        self._extnav: ExternalNav | None = None
        self._next_heartbeat = -math.inf
        self._warned_autopilot = False
        self._warned_contradiction = False
        self._warned_sysids: set[int] = set()

    # == receiving ========================================================================
    def accepts(self, msg: Any) -> bool:
        """Whether ``msg`` is the companion's to act on: sent by its autopilot (the target
        system's component 1) and addressed to everyone or to the companion's own system
        and component (when the message has target fields, 0 = broadcast). Everything
        else on a shared link -- a ground station's and a MAVSDK's traffic, their
        COMMAND_ACKs and PARAM/MISSION answers, another vehicle's telemetry, a camera's or a
        gimbal's -- is not (the flight code steps on nothing else either)."""
        if (msg.get_srcSystem() != self.target_system
                or msg.get_srcComponent() != AUTOPILOT_COMPONENT):
            self._note_stranger(msg)
            return False
        mav = self.endpoint.mav
        return addressed_to(msg, mav.srcSystem, mav.srcComponent)

    def _note_stranger(self, msg: Any) -> None:
        # An autopilot on the link under another system id, while ours is silent, is most
        # likely ours with SYSID_THISMAV / MAV_SYS_ID not what --system-id says: say so once.
        sysid = msg.get_srcSystem()
        if (self.last_rx is not None or sysid in self._warned_sysids
                or msg.get_type() != "HEARTBEAT" or msg.get_srcComponent() != AUTOPILOT_COMPONENT
                or msg.autopilot == M.MAV_AUTOPILOT_INVALID
                or msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER)):
            return
        self._warned_sysids.add(sysid)
        log.warning("%s: an autopilot with system id %d is on the link, but the companion "
                    "listens to system id %d only (--system-id)", self.name, sysid,
                    self.target_system)

    def handle(self, msg: Any) -> bool:
        """Take one message from the endpoint (every one: the link filters, see
        :meth:`accepts`); whether it was the companion's (the flight code steps on nothing
        else). Never raises: a message the link's own handling fails on is dropped (False)
        and counted in :attr:`rx_faults`, with one rate-limited line, and the loop goes on."""
        try:
            return self._handle(msg)
        except Exception as exc:  # noqa: BLE001 - one message must not end the companion
            self.rx_faults += 1
            self.rx_drops.drop("handler fault", f"{msg.get_type()}: {type(exc).__name__}: "
                               f"{exc}", where=self.name)
            return False

    def _handle(self, msg: Any) -> bool:
        if not self.accepts(msg):
            return False
        why = telemetry_invalid(msg)
        if why is not None:
            self.rx_rejected += 1
            self.rx_drops.drop(why, msg.get_type(), where=self.name)
            return False
        now = self.clock.now()
        self.last_rx = now
        if self.control is ControlState.ENGAGING and self._engage_wait is None:
            self._engage_wait = _Elapsed(now, self._att_s)  # told before anything was heard
        if self.lost:
            self.lost = False
            log.warning("%s: autopilot link restored", self.name)
            self._att_s = None  # the next ATTITUDE may come from a rebooted autopilot
            self._set_up_again("link restored", reboot=False)
        mtype = msg.get_type()
        st = self.streams.get(mtype)
        if st is not None:
            st.seen += 1
            st.window_count += 1
            if st.state == "accepted":
                st.state = "seen"
        if mtype == "ATTITUDE":
            self._on_attitude(msg)
        elif mtype == "HEARTBEAT":
            self._on_heartbeat(msg)
        elif mtype == "SYS_STATUS":
            self._sys_status_seen = True
            req = _REQUIRED_SENSORS
            self._sensors_ok = (msg.onboard_control_sensors_present & req == req
                                and msg.onboard_control_sensors_enabled & req == req
                                and msg.onboard_control_sensors_health & req == req)
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
            self._landed_at = now
        elif mtype == "VFR_HUD":
            self.airspeed, self.groundspeed = float(msg.airspeed), float(msg.groundspeed)
            self.vfr_alt, self.climb = float(msg.alt), float(msg.climb)
        elif mtype == "GLOBAL_POSITION_INT":
            self.relative_alt = msg.relative_alt / 1000.0
        elif mtype == "HOME_POSITION":
            self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif mtype == "COMMAND_ACK":
            self.commands.handle(msg)
        elif mtype == "TIMESYNC":
            self._on_timesync(msg, now)
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.status_texts.append((now, text))
            log.info("%s: autopilot says: %s", self.name, text)
        if mtype in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "COMMAND_ACK"):
            self._update_control()
        return True

    def _on_attitude(self, msg: Any) -> None:
        t = msg.time_boot_ms / 1000.0
        if self._att_s is not None and t < self._att_s - RESTART_BACK_S:
            self._att_s = t
            self._set_up_again(f"the autopilot restarted (ATTITUDE time back to {t:.1f} s)",
                               reboot=True)
        elif self._att_s is None or t > self._att_s:
            self._att_s = t

    def _set_up_again(self, why: str, reboot: bool) -> None:
        """Streams, TIMESYNC (and after a reboot, home and the EKF origin) afresh: message
        intervals and the boot clock do not survive an autopilot's restart, and a link
        that was lost may have been lost to one."""
        log.warning("%s: %s: asking for the telemetry streams and the clock offset again",
                    self.name, why)
        self.commands.cancel(M.MAV_CMD_SET_MESSAGE_INTERVAL)
        self.streams = {}
        self._ts_out.clear()
        self._ts_samples.clear()
        self.clock_offset_s = self.timesync_rtt_s = None
        self._next_timesync = -math.inf
        if reboot:
            self.home = None
            self._home_requests = 0
            self._extnav = None  # SET_GPS_GLOBAL_ORIGIN again with the next estimate
        if self.profile is not None and self._autopilot_heard:
            for req in self.profile.streams:
                self._request_stream(req)
            if self.home is None:
                self.commands.cancel(M.MAV_CMD_REQUEST_MESSAGE)
                self._request_home()

    def _on_heartbeat(self, msg: Any) -> None:
        # Ground stations, other companions and MAVSDK/MAVProxy sharing the link say
        # MAV_AUTOPILOT_INVALID; only the autopilot's own heartbeat describes the vehicle.
        if (msg.autopilot == M.MAV_AUTOPILOT_INVALID or msg.type == M.MAV_TYPE_GCS
                or msg.type == M.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        first = self.vehicle_type is None
        if (not first and self.profile is not None
                and msg.autopilot != self.profile.autopilot):
            return  # not the autopilot the profile was chosen from
        self._autopilot_heard = True
        self._hb_age = _Elapsed(self.clock.now(), self._att_s)
        was_armed = self.armed
        self.vehicle_type = int(msg.type)
        self.autopilot_type = int(msg.autopilot)
        self.mode = int(msg.custom_mode)
        self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        self.system_status = int(msg.system_status)
        if first:
            self._on_first_heartbeat(msg)
        elif self.armed and not was_armed and self.profile is not None:
            self._request_home()  # arming sets home: ask for the new one
        self._check_release()

    def _on_first_heartbeat(self, msg: Any) -> None:
        profile = select_profile(self.autopilot_setting, msg.autopilot, msg.type)
        if (self.autopilot_setting != "auto" and profile is not None
                and profile.autopilot != msg.autopilot):
            # A forced profile only settles what the HEARTBEAT leaves open; against it,
            # its mode numbers would command another mode (PX4's 6 is ArduPlane's FBWB).
            if not self._warned_contradiction:
                self._warned_contradiction = True
                log.error("%s: link.autopilot = %r (%s) but the autopilot's HEARTBEAT says "
                          "autopilot %s: no profile, the companion will not take control",
                          self.name, self.autopilot_setting, profile.label,
                          _autopilot_name(msg.autopilot))
            self.profile = None
            self.vehicle_type = None
            return
        if profile is None:
            if not self._warned_autopilot:
                self._warned_autopilot = True
                log.warning("%s: HEARTBEAT autopilot %d (type %d) has no profile: "
                            "set link.autopilot; the companion will not take control",
                            self.name, msg.autopilot, msg.type)
            self.vehicle_type = None  # try again on the next heartbeat
            return
        self.profile = profile
        log.info("%s: %s, mode %s, %s", self.name, profile.label, self.mode_name,
                 "armed" if self.armed else "disarmed")
        for req in profile.streams:
            self._request_stream(req)
        self._request_home()

    @property
    def connected(self) -> bool:
        return self.last_rx is not None and not self.lost

    @property
    def mode_name(self) -> str | None:
        return self.profile.mode_name(self.mode) if self.profile is not None else None

    @property
    def guided(self) -> bool:
        """Whether the autopilot is in the profile's offboard mode (GUIDED/OFFBOARD)."""
        return self.profile is not None and self.profile.is_offboard(self.mode)

    @property
    def altitude(self) -> float | None:
        """Altitude [m] for display: GLOBAL_POSITION_INT's relative_alt (above home), else
        VFR_HUD.alt (AMSL on ArduPilot: not a height above home); None before either."""
        return self.relative_alt if self.relative_alt is not None else self.vfr_alt

    @property
    def autopilot_failsafe(self) -> bool:
        return self.system_status == M.MAV_STATE_CRITICAL

    @property
    def in_air(self) -> bool | None:
        """Whether the vehicle flies: EXTENDED_SYS_STATE's landed state while fresh; else
        (ArduPilot) the HEARTBEAT's system_status, ACTIVE only while flying; else None
        (unknown)."""
        if (self.landed_state is not None
                and self.clock.now() - self._landed_at <= LANDED_STATE_FRESH_S):
            if self.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
                return False
            if self.landed_state in (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF,
                                     M.MAV_LANDED_STATE_LANDING):
                return True
        if self.profile is not None and self.profile.status_active_means_flying:
            if self.system_status == M.MAV_STATE_ACTIVE:
                return True
            if self.system_status == M.MAV_STATE_STANDBY:
                return False
        return None

    @property
    def healthy(self) -> bool:
        """HEARTBEAT neither CRITICAL nor EMERGENCY, and the last SYS_STATUS has gyro,
        accelerometer and barometer present, enabled and healthy."""
        if self.system_status is None or self.system_status in (M.MAV_STATE_CRITICAL,
                                                                 M.MAV_STATE_EMERGENCY):
            return False
        return self._sys_status_seen and self._sensors_ok

    @property
    def ready(self) -> bool:
        """Armed, in the air and healthy: when control may be taken."""
        return self.armed and self.in_air is True and self.healthy

    # == periodic service ==================================================================
    def service(self) -> None:
        """Heartbeat, TIMESYNC, command retries, stream checks, loss check, engagement;
        call every step or wait cycle."""
        now = self.clock.now()
        if now >= self._next_heartbeat:
            self.endpoint.send(M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                M.MAV_STATE_ACTIVE, 3))
            self._next_heartbeat = now + self.heartbeat_period
        if self.last_rx is not None and not self.lost and now - self.last_rx > self.loss_timeout_s:
            self.lost = True
            self.loss_events += 1
            log.warning("%s: autopilot link lost (silent for %.1f s)%s", self.name,
                        now - self.last_rx, _signing_note(self.endpoint))
            # What the autopilot does meanwhile is its own (GUIDED timeout, offboard-loss
            # action); back, it is not taken again until told. A lockstep SITL's autopilot
            # is silent whenever the fleet's clock waits, as a real one never is.
            if self.release_on_loss and not self.lockstep:
                self.release("autopilot link lost", ReleaseCause.LINK_LOST)
        self.commands.service()
        if self.connected:
            if now >= self._next_timesync:
                self._send_timesync(now)
            self._service_streams(now)
            if (self.home is None and self._home_requests < HOME_MAX_REQUESTS
                    and now >= self._home_next):
                self._request_home()
        self._update_control()

    # == streams ===========================================================================
    def _request_stream(self, req: StreamRequest) -> None:
        st = self.streams.get(req.name)
        if st is None:
            st = self.streams[req.name] = StreamState(req)
        st.requests += 1
        st.state, st.seen, st.retry_at, st.accepted_at = "pending", 0, None, None
        st.window_start = None
        quiet = _REFUSED if req.fallback else ()
        self.commands.send(M.MAV_CMD_SET_MESSAGE_INTERVAL, (req.msg_id, 1e6 / req.hz),
                           on_result=lambda r, s=st: self._on_stream_result(s, r),
                           quiet=quiet)

    def _on_stream_result(self, st: StreamState, result: int) -> None:
        now = self.clock.now()
        req = st.request
        if result == M.MAV_RESULT_ACCEPTED:
            st.state, st.accepted_at = ("seen" if st.seen else "accepted"), now
        elif result in (M.MAV_RESULT_TEMPORARILY_REJECTED, TIMEOUT):
            st.state, st.retry_at = "pending", now + STREAM_RETRY_S
        else:
            st.state = "refused"
            if req.fallback:
                log.info("%s: %s refused (%s): asking for %s instead", self.name, req.name,
                         result_name(result), ", ".join(f.name for f in req.fallback))
                for f in req.fallback:
                    self._request_stream(f)

    def _service_streams(self, now: float) -> None:
        for st in self.streams.values():
            req = st.request
            if st.state == "pending" and st.retry_at is not None and now >= st.retry_at:
                if st.requests >= MAX_STREAM_REQUESTS:
                    st.state = "gave_up"
                    log.warning("%s: %s at %g Hz not granted after %d requests", self.name,
                                req.name, req.hz, st.requests)
                else:
                    self._request_stream(req)
            elif (st.state == "seen" and req.hz >= RATE_WATCH_MIN_HZ and not self.lost
                  and self.profile is not None and self.profile.watch_stream_rates):
                self._watch_rate(st, now)
            elif (st.state == "accepted" and st.accepted_at is not None
                  and now - st.accepted_at > max(STREAM_SEEN_WAIT_S, 3.0 / req.hz)):
                if st.requests >= MAX_STREAM_REQUESTS:
                    st.state = "gave_up"
                    log.warning("%s: %s accepted at %g Hz but none arrived after %d "
                                "requests", self.name, req.name, req.hz, st.requests)
                else:
                    self._request_stream(req)

    def _watch_rate(self, st: StreamState, now: float) -> None:
        """Ask again for a control-loop stream that arrives at well under its rate (see
        RATE_WINDOW_S): another client on the channel has set it down."""
        if st.window_start is None:
            st.window_start, st.window_count = now, 0
            return
        elapsed = now - st.window_start
        if elapsed < RATE_WINDOW_S:
            return
        rate = st.window_count / elapsed
        st.window_start, st.window_count = now, 0
        req = st.request
        if rate >= RATE_LOW_FRACTION * req.hz:
            return
        if st.rate_reasks >= RATE_REASKS:
            if st.rate_reasks == RATE_REASKS:
                st.rate_reasks += 1
                log.error("%s: %s still at %.1f Hz after %d requests for %g Hz: not asking "
                          "again, the control loop steps at that rate (another client keeps "
                          "setting the stream rates: stop it)", self.name, req.name, rate,
                          RATE_REASKS, req.hz)
            return
        st.rate_reasks += 1
        log.warning("%s: %s arrives at %.1f Hz, asked for %g Hz: asking again (a ground "
                    "station or router on the link set the stream rates? MAVProxy: "
                    "--streamrate -1 leaves them alone)", self.name, req.name, rate, req.hz)
        st.requests = 0  # a fresh request: its own bounded retries
        self._request_stream(req)

    def _request_home(self) -> None:
        self._home_requests += 1
        self._home_next = self.clock.now() + HOME_RETRY_S
        # FAILED means no home yet (before the first arming): asked again later.
        self.commands.send(M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,),
                           quiet=(M.MAV_RESULT_FAILED,))

    # == TIMESYNC ==========================================================================
    def _send_timesync(self, now: float) -> None:
        ts1 = int(round(now * 1e9)) + 1  # tc1 = 0 marks a request; ts1 must not be 0 too
        self._ts_out[ts1] = now
        while len(self._ts_out) > TIMESYNC_SAMPLES:
            self._ts_out.pop(next(iter(self._ts_out)))
        self.endpoint.send(M.MAVLink_timesync_message(0, ts1))
        self._next_timesync = now + self.timesync_period

    def _on_timesync(self, msg: Any, now: float) -> None:
        if msg.tc1 == 0:
            # The autopilot asks (PX4 does, to stamp our external navigation): answer.
            self.endpoint.send(M.MAVLink_timesync_message(int(round(now * 1e9)) + 1, msg.ts1))
            return
        sent = self._ts_out.pop(int(msg.ts1), None)
        if sent is None:
            return
        rtt = now - sent
        if rtt < 0 or rtt > TIMESYNC_MAX_RTT_S:
            return
        # The autopilot stamped tc1 about half a round trip after we sent ts1; the
        # shortest round trip of the last few bounds that guess best.
        self._ts_samples.append((rtt, msg.tc1 / 1e9 - (sent + now) / 2.0))
        self.timesync_rtt_s, self.clock_offset_s = min(self._ts_samples)

    def autopilot_time(self, t_link: float) -> float | None:
        """The autopilot's boot-clock time [s] at link time ``t_link``; None before a
        TIMESYNC answer."""
        return None if self.clock_offset_s is None else t_link + self.clock_offset_s

    def link_time(self, t_autopilot: float) -> float | None:
        """The link clock's time at the autopilot's boot-clock time ``t_autopilot``."""
        return None if self.clock_offset_s is None else t_autopilot - self.clock_offset_s

    # == control ===========================================================================
    @property
    def may_send(self) -> bool:
        """Whether the flight code may send setpoints now: ENGAGED, or ENGAGING on PX4
        once ready (its offboard switch needs setpoints streaming before it)."""
        if self.control is ControlState.ENGAGED:
            return True
        return (self.control is ControlState.ENGAGING and self.profile is not None
                and self.profile.warmup_s > 0 and self.ready)

    def engage(self) -> bool:
        """Take control when the autopilot is ready (see the module docstring); True while
        that is under way or done. Refused at once (RELEASED, ``on_release`` called, False)
        when the autopilot says it is on the ground or has no profile. Told before anything
        was heard of the autopilot, it decides on the autopilot's first messages. A no-op
        while ENGAGING or ENGAGED."""
        if self.control in (ControlState.ENGAGING, ControlState.ENGAGED):
            return True
        self.control = ControlState.ENGAGING
        self.release_reason = self.release_cause = None
        self._switch_sent = False
        self._switch_accepted_at = None
        self._sp_run_start = self._sp_last = None
        self._mode_at_engage = self.mode if self.connected else None
        self._engage_wait = (_Elapsed(self.clock.now(), self._att_s) if self.connected
                             else None)
        log.info("%s: engage: waiting for armed, in the air and healthy", self.name)
        self._update_control()
        return self.control is not ControlState.RELEASED

    def release(self, reason: str, cause: ReleaseCause = ReleaseCause.OPERATOR) -> None:
        """Give up control now (may_send False at once); ``on_release(Release(cause,
        reason))`` is called. A no-op unless ENGAGING or ENGAGED."""
        if self.control not in (ControlState.ENGAGING, ControlState.ENGAGED):
            return
        self.control = ControlState.RELEASED
        self.release_reason, self.release_cause = reason, cause
        if self._switch_sent:
            # A late answer to our offboard switch must not take control back.
            self.commands.cancel(M.MAV_CMD_DO_SET_MODE)
        self._switch_sent = False
        log.warning("%s: released control: %s", self.name, reason)
        if self.on_release is not None:
            self.on_release(Release(cause, reason))

    def _set_engaged(self) -> None:
        self.control = ControlState.ENGAGED
        if self._switch_sent:
            self.commands.cancel(M.MAV_CMD_DO_SET_MODE)  # confirmed: a late ACK is moot
        self._switch_sent = False
        log.info("%s: engaged (%s)", self.name, self.mode_name)

    def _check_release(self) -> None:
        """On each autopilot HEARTBEAT: has someone else taken over?"""
        p = self.profile
        if p is None:
            return
        if self.control is ControlState.ENGAGED:
            if not self.armed:
                self.release("disarmed", ReleaseCause.DISARMED)
            elif not p.is_offboard(self.mode):
                self.release(f"mode {self.mode_name}", ReleaseCause.MODE_CHANGE)
        elif self.control is ControlState.ENGAGING:
            if self._mode_at_engage is None:
                self._mode_at_engage = self.mode  # told before the first heartbeat
            elif self._switch_sent and not self.armed:
                self.release("disarmed", ReleaseCause.DISARMED)
            elif not p.is_offboard(self.mode) and self.mode != self._mode_at_engage:
                # The pilot's or the autopilot's (a failsafe RTL) choice, made while we
                # waited: theirs stands.
                self.release(f"mode {self.mode_name} before the switch",
                             ReleaseCause.MODE_CHANGE)

    def _update_control(self) -> None:
        if self.control is not ControlState.ENGAGING or self._engage_wait is None:
            return  # not engaging, or nothing heard of the autopilot yet
        p = self.profile
        now = self.clock.now()
        if p is None and self._autopilot_heard:
            self.release("no autopilot profile (see the log)", ReleaseCause.NOT_READY)
            return
        if self._switch_sent:
            assert p is not None
            if p.is_offboard(self.mode):
                self._set_engaged()
            elif (self._switch_accepted_at is not None
                  and now - self._switch_accepted_at > OFFBOARD_CONFIRM_S):
                self.release(f"{p.offboard_mode} accepted but not entered "
                             f"(mode {self.mode_name})", ReleaseCause.REFUSED)
            return
        if self.in_air is False:
            self.release("not airborne: the autopilot says it is on the ground",
                         ReleaseCause.NOT_AIRBORNE)
            return
        wait = ENGAGE_WAIT_S + (p.warmup_s if p is not None else 0.0)
        if self._engage_wait(now, self._att_s) > wait:
            self.release(f"not ready within {wait:g} s ({self._not_ready_why()})",
                         ReleaseCause.NOT_READY)
            return
        if p is None or self.mode is None or not self.ready:
            return
        if p.is_offboard(self.mode):
            self._set_engaged()
            return
        if p.warmup_s > 0 and not self._warmed_up(now, p.warmup_s):
            return
        if self._hb_age is None or self._hb_age(now, self._att_s) > HEARTBEAT_FRESH_S:
            return  # the mode we would replace may have changed unheard
        self._switch_sent = True
        self._switch_accepted_at = None
        log.info("%s: %s -> %s", self.name, self.mode_name, p.offboard_mode)
        # Once: a re-send could override a pilot's mode change whose heartbeat was lost.
        self.commands.send(M.MAV_CMD_DO_SET_MODE, p.set_mode_params(p.offboard_mode),
                           on_result=self._on_switch_result, tries=1)

    def _not_ready_why(self) -> str:
        if self.profile is None:
            return "no HEARTBEAT"
        missing = [what for what, ok in (("armed", self.armed),
                                         ("in the air", self.in_air is True),
                                         ("healthy", self.healthy)) if not ok]
        if missing:
            return "not " + ", ".join(missing)
        return "no setpoint warm-up" if self.profile.warmup_s > 0 else "no fresh HEARTBEAT"

    def _on_switch_result(self, result: int) -> None:
        p = self.profile
        if self.control is not ControlState.ENGAGING or not self._switch_sent or p is None:
            return
        if result == M.MAV_RESULT_ACCEPTED:
            if p.ack_confirms_mode:
                self._set_engaged()
            else:
                self._switch_accepted_at = self.clock.now()
        elif result == TIMEOUT:
            if p.is_offboard(self.mode):
                self._set_engaged()  # the ACK was lost, the heartbeat says it is done
            else:
                self.release(f"no answer to the {p.offboard_mode} switch",
                             ReleaseCause.NO_ANSWER)
        else:
            self.release(f"mode change to {p.offboard_mode} refused: {result_name(result)}",
                         ReleaseCause.REFUSED)

    def _note_setpoint(self, time_boot_ms: int) -> None:
        # The run of setpoints is timed on the autopilot's clock (the stamps they answer),
        # as PX4 times its proof of life: in a lockstep SITL faster or slower than real
        # time, the link's wall clock would switch early (refused) or late.
        t_ap = time_boot_ms / 1000.0
        if self._sp_last is None or not 0.0 <= t_ap - self._sp_last <= SETPOINT_GAP_S:
            self._sp_run_start = t_ap
        self._sp_last = t_ap
        self._sp_last_link = self.clock.now()

    def _warmed_up(self, now: float, warmup_s: float) -> bool:
        return (self._sp_run_start is not None and self._sp_last is not None
                and self._sp_last - self._sp_run_start >= warmup_s - 1e-9
                and now - self._sp_last_link <= SETPOINT_GAP_S)

    # == operator commands =================================================================
    def command(self, command: int, *params: float,
                on_result: Callable[[int], None] | None = None) -> bool:
        """Send a COMMAND_LONG through the command sender. Refused here (False, logged):
        any DISARM, and ARM unless the vehicle is known to be on the ground."""
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not params or params[0] < 0.5:
                log.warning("%s: refusing to send DISARM: the companion never disarms",
                            self.name)
                return False
            if self.in_air is not False:
                log.warning("%s: refusing to send ARM: the vehicle is not known to be on "
                            "the ground (in_air %s)", self.name, self.in_air)
                return False
        self.commands.send(command, params, on_result=on_result)
        return True

    def arm(self) -> bool:
        """Operator ARM: only on the ground (in_air False) and not armed already."""
        if self.armed:
            log.info("%s: arm: already armed", self.name)
            return False
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def takeoff(self, altitude_m: float | None = None) -> bool:
        """Operator takeoff (ArduPlane TAKEOFF mode, PX4 NAV_TAKEOFF); arming is separate."""
        return self._operator("takeoff", lambda p: p.takeoff_commands(altitude_m))

    def return_to_launch(self) -> bool:
        """Operator return (ArduPlane RTL mode, PX4 NAV_RETURN_TO_LAUNCH)."""
        return self._operator("return", lambda p: p.return_commands())

    def land(self) -> bool:
        """Operator landing (ArduPlane DO_LAND_START, PX4 NAV_LAND)."""
        return self._operator("land", lambda p: p.land_commands())

    def _operator(self, what: str, specs: Callable[[AutopilotProfile], list[Any]]) -> bool:
        p = self.profile
        if p is None:
            log.warning("%s: %s: no autopilot profile yet (no HEARTBEAT)", self.name, what)
            return False
        self.release(f"operator {what}")
        for spec in specs(p):
            self.commands.send(spec.command, spec.padded())
        return True

    # == out: targets, lockstep, external navigation =======================================
    def send_attitude_target(self, time_boot_ms: int, roll: float, pitch: float, yaw: float,
                             thrust: float) -> bool:
        """SET_ATTITUDE_TARGET (attitude + thrust, rates ignored) stamped with the autopilot
        time it answers; nothing is sent (False) unless :attr:`may_send`, nor a target that
        is not finite or is stale (:meth:`_fresh`)."""
        if (not self.may_send or not self._finite("attitude target", roll, pitch, yaw, thrust)
                or not self._fresh(time_boot_ms)):
            return False
        mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        self.endpoint.send(M.MAVLink_set_attitude_target_message(
            time_boot_ms, self.target_system, 1, mask, euler_to_quaternion(roll, pitch, yaw),
            0.0, 0.0, 0.0, min(max(thrust, 0.0), 1.0)))
        self._note_setpoint(time_boot_ms)
        return True

    def send_position_target(self, time_boot_ms: int, x: float, y: float, z: float,
                             yaw: float = math.nan) -> bool:
        """Position set-point in ENU metres (sent as MAVLink local NED); nothing is sent
        (False) unless :attr:`may_send`. A yaw that is not finite is left out."""
        if (not self.may_send or not self._finite("position target", x, y, z)
                or not self._fresh(time_boot_ms)):
            return False
        mask = 0x9F8  # ignore velocity, acceleration and yaw rate: position (+ yaw) only
        if not math.isfinite(yaw):
            mask |= 0x400  # ignore yaw too
            yaw = 0.0
        self.endpoint.send(M.MAVLink_set_position_target_local_ned_message(
            time_boot_ms, self.target_system, 1, M.MAV_FRAME_LOCAL_NED, mask & 0xFFFF,
            y, x, -z, 0, 0, 0, 0, 0, 0, yaw, 0))
        self._note_setpoint(time_boot_ms)
        return True

    def _finite(self, kind: str, *values: float) -> bool:
        """The last guard before the autopilot: ArduPlane writes a thrust straight to the
        throttle, and a NaN there or in a quaternion is nobody's command. Counted
        (:attr:`targets_not_finite`), one log line per kind (an error: the companion's own
        computation failed)."""
        if all(math.isfinite(v) for v in values):
            return True
        self.targets_not_finite += 1
        if kind not in self._nonfinite_warned:
            self._nonfinite_warned.add(kind)
            log.error("%s: %s not finite (%s): not sent", self.name, kind,
                      ", ".join(f"{v:g}" for v in values))
        return False

    @property
    def command_timeout_s(self) -> float:
        """How long the autopilot flies on a companion target before its own timeout takes
        over, with the stock parameters: ArduPlane GUIDED_TIMEOUT 3 s, PX4 COM_OF_LOSS_T
        1 s (the shorter where the autopilot is not known yet)."""
        if self.profile is not None and self.profile.name in ("ardupilot", "arducopter"):
            return ARDUPILOT_GUIDED_TIMEOUT_S
        return PX4_OFFBOARD_LOSS_S

    def _fresh(self, time_boot_ms: int) -> bool:
        """Whether a target answering the ATTITUDE stamped ``time_boot_ms`` is still the
        autopilot's present: its stamp no older than :attr:`command_timeout_s` before the
        newest autopilot time the link has seen, the ATTITUDEs that arrived since the last
        read included (:meth:`MavEndpoint.read_ahead`: a process stopped between reading an
        ATTITUDE and answering it finds the newer ones in its socket). Neither autopilot
        checks a target's time_boot_ms (ArduPlane and PX4 fly whatever comes), so a
        companion that was frozen must not send what it computed from the telemetry it
        finds buffered, nor what it computed just before it was stopped."""
        newest = self._att_s
        for m in self.endpoint.read_ahead():
            if (m.get_type() == "ATTITUDE" and m.get_srcSystem() == self.target_system
                    and m.get_srcComponent() == AUTOPILOT_COMPONENT
                    and telemetry_invalid(m) is None):
                t = m.time_boot_ms / 1000.0
                # (a stamp further back is a restart, which the next poll handles)
                if newest is None or t > newest:
                    newest = t
        if newest is None:
            return True
        age_s = newest - time_boot_ms / 1000.0
        if age_s <= self.command_timeout_s:
            return True
        self.stale_targets += 1
        self.tx_drops.drop("stale target", f"computed from telemetry {age_s:.1f} s older "
                           "than the autopilot's latest: not sent", where=self.name)
        return False

    def _positive(self, kind: str, *values: float) -> bool:
        if all(v > 0.0 for v in values):
            return True
        if kind not in self._nonfinite_warned:
            self._nonfinite_warned.add(kind)
            log.error("%s: %s not positive (%s): not sent", self.name, kind,
                      ", ".join(f"{v:g}" for v in values))
        return False

    def lockstep_ack(self, stamp_ms: int) -> bool:
        """Tell the lockstep SITL the step stamped ``stamp_ms`` (the ATTITUDE's
        time_boot_ms) is processed: NAMED_VALUE_INT "LOCKSTEP". Only with lockstep=True."""
        if not self.lockstep:
            return False
        self.endpoint.send(M.MAVLink_named_value_int_message(
            int(stamp_ms) & 0xFFFFFFFF, b"LOCKSTEP", 0))
        return True

    def external_nav_due(self, stamp_s: float | None = None) -> bool:
        """Whether :meth:`send_external_nav` would send now (a profile known, its slot due
        on the autopilot's time ``stamp_s``, else the link's): the caller may skip working
        out an estimate's uncertainty on the other steps."""
        if self.profile is None:
            return False
        pace = stamp_s if stamp_s is not None else self.clock.now()
        return self._extnav is None or self._extnav.due(pace)

    def send_external_nav(self, position: Sequence[float], velocity: Sequence[float],
                          attitude: Sequence[float], pos_sigma_m: float,
                          vel_sigma_mps: float = 1.0, stamp_s: float | None = None,
                          reset_counter: int = 0) -> bool:
        """The companion's estimate to the autopilot (:mod:`companion.extnav`), at most at
        ``extnav_hz``: True when sent now. ``position``/``velocity`` ENU [m, m/s],
        ``attitude`` roll, pitch, yaw [rad]; ``stamp_s``: the autopilot time the estimate
        holds for (an ATTITUDE stamp), turned into link time with the TIMESYNC offset
        (the link's now without one). Independent of control: the autopilot's own
        fallbacks need it most when the companion is not flying it."""
        p = self.profile
        if p is None:
            return False
        if (not self._finite("external navigation", *position, *velocity, *attitude,
                             pos_sigma_m, vel_sigma_mps)
                or not self._positive("external navigation sigma", pos_sigma_m,
                                      vel_sigma_mps)):
            return False
        if self._extnav is None or self._extnav.kind != p.extnav:
            self._extnav = ExternalNav(p.extnav, self.target_system, self.origin,
                                       self.extnav_hz)
        now = self.clock.now()
        t = now
        if stamp_s is not None and self.clock_offset_s is not None:
            t = stamp_s - self.clock_offset_s
        # Paced on the autopilot's time when the estimate carries it, so a lockstep SITL
        # faster than the wall clock still gets extnav_hz of its own time.
        pace = stamp_s if stamp_s is not None else now
        msgs = self._extnav.messages(pace, int(round(max(t, 0.0) * 1e6)), position, velocity,
                                     attitude, pos_sigma_m, vel_sigma_mps, reset_counter)
        for m in msgs:
            self.endpoint.send(m)
        return bool(msgs)


def _signing_note(endpoint: Any) -> str:
    """What signing refused on the link, for a loss line: an autopilot keyed with another key
    (or none) falls silent to a signing companion, and the line should say why."""
    signing = getattr(endpoint, "signing", None)
    if signing is None or not signing.refused:
        return ""
    return f"; MAVLink {signing.summary()}"
