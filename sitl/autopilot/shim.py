"""The SITL autopilot shim: one simulated vehicle behind a MAVLink 2 interface.

A fixed-wing shim imitates ArduPlane (4.5+) or PX4 fixed-wing (1.15+) at the MAVLink
level (``ShimConfig.personality``; the differences are data in
:mod:`sitl.autopilot.personality`, with the source files they were read in):

* HEARTBEAT (autopilot ARDUPILOTMEGA / PX4, custom_mode and base_mode as each encodes
  them, one extra heartbeat on every mode change), and every telemetry message at its
  own interval per channel: defaults per personality (ArduPlane's SRn groups at 1 Hz,
  PX4's onboard rates), changed by SET_MESSAGE_INTERVAL (quantised to the step, then
  really sent), REQUEST_DATA_STREAM (ArduPilot) and the SRn_* parameters;
  GET_MESSAGE_INTERVAL answered. ATTITUDE, HIGHRES_IMU (if the build has it, else
  RAW_IMU / SCALED_IMU / SCALED_IMU2 / SCALED_PRESSURE), VFR_HUD, SYS_STATUS,
  EXTENDED_SYS_STATE, HOME_POSITION and GLOBAL_POSITION_INT -- the latter from the
  autopilot's own estimate, never sent without one;
* impairments (``ShimConfig.telemetry``): ATTITUDE stamped apart from the IMU by an
  offset plus jitter (kept monotonic), a share of telemetry dropped;
* COMMAND_LONG / COMMAND_INT with a COMMAND_ACK for every command: arming rules
  (disarm in flight refused unless param2 = 21196), DO_SET_MODE and SET_MODE per
  personality, NAV_TAKEOFF / NAV_RETURN_TO_LAUNCH / NAV_LAND / DO_LAND_START /
  DO_REPOSITION, REQUEST_MESSAGE and the legacy requests (AUTOPILOT_VERSION,
  HOME_POSITION actually sent), the parameter protocol, TIMESYNC replies;
* fixed-wing flight: SET_ATTITUDE_TARGET in GUIDED / OFFBOARD, the autopilot's own modes
  (loiter, RTL, takeoff, landing) and its position estimate (external navigation or dead
  reckoning) come from the flight layer behind :class:`FlightSeam`;
* multirotor (relays and anchors): ArduCopter in GUIDED, SET_POSITION_TARGET_LOCAL_NED,
  ATTITUDE + HIGHRES_IMU every step, as it always was;
* MAVLink 2 signing as ArduPilot has it (``GCS_Signing.cpp``), when the runner gives the shim
  a :class:`~companion.signing.Signing` (:attr:`AutopilotShim.signing`, the endpoints attached
  to it): SETUP_SIGNING stores the key and timestamp (all-zero: off) and applies them to
  every channel at once, refused while armed ("ERROR: Won't setup signing when armed", as
  ArduPilot 4.5 and PX4 1.18 do); with a key, unsigned, badly signed and replayed packets
  never reach :meth:`AutopilotShim.handle` -- the endpoints refuse them, except RADIO_STATUS
  and RADIO, and everything on a channel the runner marks as the USB port (ArduPilot's
  channel 0; ``albatross sitl --usb-channel``; none by default: the companion's channel is a
  TELEM port).

The shim is transport- and clock-agnostic: a runner (:mod:`sitl.autopilot.runner`) calls
:meth:`AutopilotShim.outgoing` for each channel (endpoint), feeds
:meth:`AutopilotShim.handle` and calls :meth:`AutopilotShim.advance`. Lockstep: a step
whose ATTITUDE went out on channel 0 is acknowledged by NAMED_VALUE_INT "LOCKSTEP" with
``time_boot_ms`` = that ATTITUDE's stamp, or by a target echoing it
(:attr:`AutopilotShim.awaiting_ack`).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from albatross.ratelog import DropLog
from companion.mavio import mavlink2
from companion.signing import Signing
from sitl.autopilot.fixedwing import FixedWing, FixedWingConfig
from sitl.autopilot.multirotor import Multirotor, MultirotorConfig
from sitl.autopilot.nav_estimate import NavEstimate
from sitl.autopilot.navigation import FlightStack, Navigator
from sitl.autopilot.personality import (
    AP_DATA_STREAMS,
    AP_STREAM_GROUP,
    ARDUCOPTER,
    Personality,
    personality,
)
from sitl.autopilot.sensors import (
    BaroModel,
    BaroNoise,
    ImuModel,
    ImuNoise,
    altitude_at_pressure,
    pressure_at_altitude,
)
from sitl.autopilot.truth import VehicleTruth

__all__ = ["ShimConfig", "TelemetryConfig", "AutopilotShim", "TruthLog", "PLANE_MODES",
           "COPTER_MODES", "COMPANION_STREAMS", "MISSION_TELEMETRY", "STREAM_IDS"]

log = logging.getLogger(__name__)
M = mavlink2

PLANE_MODES = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "AUTO": 10, "RTL": 11,
               "LOITER": 12, "TAKEOFF": 13, "GUIDED": 15}
COPTER_MODES = dict(ARDUCOPTER.modes)
G0 = 9.80665

#: Telemetry the shim can stream (message name -> MAVLink id).
STREAM_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "GLOBAL_POSITION_INT": 33,
              "VFR_HUD": 74, "RAW_IMU": 27, "SCALED_IMU": 26, "SCALED_IMU2": 116,
              "SCALED_PRESSURE": 29, "HIGHRES_IMU": 105, "EXTENDED_SYS_STATE": 245,
              "HOME_POSITION": 242}
_ID_STREAMS = {v: k for k, v in STREAM_IDS.items()}
#: What a companion asks for before it flies (companion/autopilots.py requests these):
#: the in-process missions start with them set, as if asked before t = 0, so their
#: figures do not depend on the request's round trip.
COMPANION_STREAMS = {"ATTITUDE": 25.0, "HIGHRES_IMU": 25.0}
_NOT_DROPPED = {"COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT", "AUTOPILOT_VERSION",
                "MESSAGE_INTERVAL", "TIMESYNC", "GPS_GLOBAL_ORIGIN", "MISSION_COUNT"}


class TelemetryConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """How the autopilot's telemetry differs from an ideal one (tests/test_telemetry_loop.py
    flies it)."""

    #: ATTITUDE.time_boot_ms minus the IMU stamp of the same step [ms] (a real autopilot
    #: stamps each message when it is sent: ArduPilot GCS_Common.cpp ``millis()``).
    att_imu_offset_ms: float = 0.0
    jitter_ms: float = 0.0  #: std of a normal jitter added to the ATTITUDE stamp [ms]
    drop_fraction: float = 0.0  #: share of outgoing telemetry lost (never COMMAND_ACK)
    #: False: the build has no HIGHRES_IMU (ArduPilot boards <= 1 MB flash): requests for
    #: it fail; RAW_IMU / SCALED_IMU2 / SCALED_PRESSURE stream in their group instead.
    highres_imu: bool = True
    #: message name -> rate [Hz] on every channel at boot, over the personality's default
    #: (what SRn_* parameters or a PX4 startup ``mavlink stream`` line would set).
    stream_hz: dict[str, float] = {}


#: The in-process missions' telemetry: the companion's streams already set at boot.
MISSION_TELEMETRY = TelemetryConfig(stream_hz=COMPANION_STREAMS)


class ShimConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    vehicle_id: str = "fw1"
    system_id: int = 1
    kind: Literal["fixedwing", "multirotor"] = "fixedwing"
    rate_hz: float = 25.0  #: physics step rate; no message is sent faster
    #: ArduPlane's GUIDED timeout per axis unless params set GUIDED_TIMEOUT.
    command_timeout_s: float = 3.0
    seed: int = 0
    loiter_throttle: float = 0.62  #: propeller command of the wings-level flight
    attitude_noise_rad: float = 0.002
    #: Which autopilot a fixed-wing imitates (a multirotor is always ArduCopter).
    personality: Literal["ardupilot", "px4"] = "ardupilot"
    #: ground: disarmed on the runway at the init x, y, no position until external nav.
    #: airborne: armed, in the personality's loiter around the init point at the init
    #: altitude, its estimate initialised there (the experiments and missions).
    start: Literal["ground", "airborne"] = "ground"
    telemetry: TelemetryConfig = TelemetryConfig()
    #: Overrides of the personality's parameter table (name -> value).
    params: dict[str, float] = {}
    fixedwing: FixedWingConfig = FixedWingConfig()
    multirotor: MultirotorConfig = MultirotorConfig()
    imu: ImuNoise = ImuNoise()
    baro: BaroNoise = BaroNoise()


class TruthLog:
    """World-truth CSV of one vehicle (never sent to the companion); est_x, est_y are the
    autopilot's own position estimate (nan without one)."""

    COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "speed",
               "throttle", "mode", "failsafe", "est_x", "est_y", "armed", "landed")

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w")  # noqa: SIM115 - closed in close()
        self._f.write(",".join(self.COLUMNS) + "\n")

    def write(self, row: tuple[Any, ...]) -> None:
        self._f.write(",".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row)
                      + "\n")

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def quaternion_to_euler(q: list[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass
class _Channel:
    """One MAVLink channel (endpoint): its stream schedule and queued replies."""

    interval: dict[str, int]  #: message -> steps between sends (0: off)
    next_due: dict[str, int]
    rate_hz: dict[str, float]  #: as asked (for GET_MESSAGE_INTERVAL)
    params_queue: list[str] = field(default_factory=list)
    pending: list[Any] = field(default_factory=list)


class AutopilotShim:
    """One vehicle's autopilot: physics, sensors and the MAVLink state machine."""

    #: PARAM_VALUE messages sent per step and channel while a list is being streamed.
    PARAMS_PER_STEP = 20

    def __init__(self, config: ShimConfig, truth_log: TruthLog | None = None) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        self._rng = rng
        # Telemetry impairments draw from their own stream so that they never change
        # the vehicle's noise (the figures of unimpaired runs stay bit for bit).
        self._trng = np.random.default_rng([config.seed, 25])
        self.period = 1.0 / config.rate_hz
        self.truth_log = truth_log
        self.is_plane = config.kind == "fixedwing"
        #: a multirotor sends EXTENDED_SYS_STATE every this many steps once asked (0: not)
        self._copter_ess_every = 0
        tel = config.telemetry
        if not 0.0 <= tel.drop_fraction < 1.0:
            raise ValueError(f"{config.vehicle_id}: telemetry.drop_fraction "
                             f"{tel.drop_fraction} is not in [0, 1)")
        if tel.jitter_ms < 0:
            raise ValueError(f"{config.vehicle_id}: telemetry.jitter_ms is negative")
        self.pers: Personality = personality(config.personality) if self.is_plane else ARDUCOPTER
        self.params: dict[str, float] = {k: p.value for k, p in self.pers.params.items()}
        if self.is_plane and not self.pers.name == "px4":
            self.params["GUIDED_TIMEOUT"] = config.command_timeout_s
        for k, v in config.params.items():
            if k not in self.params:
                raise ValueError(f"{config.vehicle_id}: params.{k}: no such "
                                 f"{self.pers.name} parameter")
            self.params[k] = float(v)
        self._param_names = list(self.params)
        if self.is_plane:
            self.params["SYSID_THISMAV" if self.pers.name == "ardupilot" else "MAV_SYS_ID"] = \
                float(config.system_id)
        self.streams = {"HEARTBEAT": 1.0, **self.pers.streams}
        if not tel.highres_imu:
            self.streams.pop("HIGHRES_IMU", None)
        for k, hz in tel.stream_hz.items():
            if k not in STREAM_IDS or (k == "HIGHRES_IMU" and not tel.highres_imu):
                raise ValueError(f"{config.vehicle_id}: telemetry.stream_hz.{k}: no such "
                                 "stream in this build")
            self.streams[k] = float(hz)
        self._channels: dict[int, _Channel] = {}
        if self.is_plane:
            self.fw: FixedWing | None = FixedWing(config.fixedwing, rng)
            self.mr: Multirotor | None = None
            self.dt = config.fixedwing.dt
            self.modes = dict(self.pers.modes)
        else:
            self.fw = None
            self.mr = Multirotor(config.multirotor)
            self.dt = config.multirotor.dt
            self.modes = COPTER_MODES
        self.substeps = max(1, int(round(self.period / self.dt)))
        if abs(self.substeps * self.dt - self.period) > 1e-9:
            raise ValueError(
                f"{config.vehicle_id}: rate_hz {config.rate_hz} is not a whole number of "
                f"physics steps of {self.dt} s"
            )
        self.imu = ImuModel(config.imu, rng)
        self.baro = BaroModel(config.baro, rng)
        self.step_index = 0
        self.last_target_t = -math.inf
        self.failsafe = False  #: GUIDED targets timed out / PX4 offboard lost
        self._broadcast_next: list[Any] = []
        self._broadcast: list[Any] = []
        self._f_avg = np.zeros(3)
        self._w_avg = np.zeros(3)
        init = config.fixedwing.init
        self._baro_alt = init.altitude_m if (not self.is_plane or config.start == "airborne") \
            else 0.0
        self.acked_step = -1
        self.rx_commands = 0
        self.att_stamp_ms = -1  #: this step's ATTITUDE.time_boot_ms
        self._last_att_ms = -1
        self.att_sent = False  #: this step's ATTITUDE went out on channel 0
        self._sampled_step = -1
        self._sample: dict[str, Any] = {}
        self.home: tuple[float, float, float] | None = None
        self.origin: tuple[float, float, float] | None = None  #: EKF origin (lat, lon, alt)
        self.landed = False
        self._auto_land = False
        self._sp_last = -math.inf
        self._entered = "guided"  #: the flight layer's behaviour as last entered
        self._landed_state = M.MAV_LANDED_STATE_IN_AIR
        self._sp_since = -math.inf
        #: Stamps of the ATTITUDEs last sent on channel 0, and how many acknowledgements of
        #: any of them arrived (the lockstep runner's sign that the companion keeps up).
        self._recent_att: deque[int] = deque(maxlen=64)
        self.ack_count = 0
        #: Received messages refused as invalid (non-finite or out-of-range fields), those
        #: whose handler failed (dropped), and attitude / position targets received although
        #: their stamp was older than the command timeout (taken where the mode takes
        #: targets, as ArduPlane and PX4 take them: neither checks time_boot_ms; counted so
        #: that tests can see a stale companion). By reason: :attr:`rx_drops`.
        self.rx_rejected = 0
        self.rx_faults = 0
        self.stale_targets = 0
        self.rx_drops = DropLog(log, "MAVLink message")
        #: The autopilot's signing storage and state (companion/signing.py); None: a build
        #: without signing (the in-process runs), SETUP_SIGNING ignored.
        self.signing: Signing | None = None
        #: (role, system, component) -> heartbeats received; role "gcs" (what the autopilot
        #: takes for its ground station), "onboard" (PX4: an onboard controller of this
        #: system) or "other"
        self.heartbeats_heard: dict[tuple[str, int, int], int] = {}
        self.gcs_seen_t: float | None = None  #: the shim's time of the last GCS heartbeat
        if self.is_plane:
            self._init_plane()
        else:
            self.mode_name = "GUIDED"  # hovering on station
            self.armed = True
        self._statustext(f"{config.vehicle_id}: SITL ready", M.MAV_SEVERITY_INFO)
        if self.is_plane and "banner" in self.pers.texts:
            self._statustext(self.pers.texts["banner"], M.MAV_SEVERITY_INFO)
        self._sample_inertial()

    # -- set-up -----------------------------------------------------------------------------
    def _init_plane(self) -> None:
        """The flight layer (sitl/autopilot/navigation.py, nav_estimate.py) and the start."""
        assert self.fw is not None
        cfg = self.config
        init = cfg.fixedwing.init
        # The estimate's sensor errors draw from their own stream (the IMU noise stays).
        self.est = NavEstimate(self.pers.name, self.params, self.fw.frame,  # type: ignore[arg-type]
                               np.random.default_rng([cfg.seed, 26]))
        self.nav = Navigator(self.pers.name, self.params)  # type: ignore[arg-type]
        self.stack = FlightStack(self.fw, self.est, self.nav)
        hdg = math.radians(init.heading_deg)
        if cfg.start == "airborne":
            self.armed = True
            self.mode_name = self.pers.loiter
            self.est.init_at(0.0, init.x, init.y)
            self._set_home(init.x, init.y, 0.0)
            self._entered = "loiter"
            self.nav.enter("loiter", 0.0, self.est, init.altitude_m, hdg)
        else:
            self.armed = False
            self.landed = True
            # ArduPlane boots into INITIAL_MODE (MANUAL); PX4 without RC into Hold.
            self.mode_name = "MANUAL" if self.pers.name == "ardupilot" else "AUTO.LOITER"
            self.fw.park()
            self._landed_state = M.MAV_LANDED_STATE_ON_GROUND
            self._entered = "ground"
            self.nav.enter("ground", 0.0, self.est, 0.0, hdg)

    # -- time -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step_index * self.period

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t * 1000.0))

    @property
    def mode(self) -> int:
        """HEARTBEAT.custom_mode of the current mode."""
        return self.modes[self.mode_name]

    @property
    def awaiting_ack(self) -> bool:
        """Lockstep: this step's ATTITUDE went to the companion and it has not answered."""
        return self.att_sent and self.acked_step != self.step_index

    @property
    def in_air(self) -> bool:
        return not self.landed

    # -- MAVLink out ------------------------------------------------------------------------
    def _statustext(self, text: str, severity: int) -> None:
        self._broadcast_next.append(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _channel(self, n: int) -> _Channel:
        ch = self._channels.get(n)
        if ch is None:
            rates = dict(self.streams)
            if self.pers.name == "ardupilot":
                for name, group in AP_STREAM_GROUP.items():
                    key = f"SR{n}_{group}"
                    if key in self.params and name not in self.config.telemetry.stream_hz:
                        rates[name] = self.params[key]
            ch = _Channel({}, {}, {})
            for name, hz in rates.items():
                self._set_rate(ch, name, hz)
            self._channels[n] = ch
        return ch

    def _set_rate(self, ch: _Channel, name: str, hz: float) -> None:
        ch.rate_hz[name] = hz
        if hz <= 0:
            ch.interval[name] = 0
        else:
            ch.interval[name] = max(1, int(round(self.config.rate_hz / hz)))
        ch.next_due[name] = self.step_index

    def heartbeat(self) -> Any:
        if not self.is_plane:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self.armed:
                base |= M.MAV_MODE_FLAG_SAFETY_ARMED
            if self.mode_name == "GUIDED":
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
            state = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR,
                                               M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                                               state, 3)
        base = self.pers.base_mode(self.mode_name, self.armed)
        # ArduPlane send_heartbeat: CRITICAL only for a failsafe (a GUIDED timeout is
        # none), ACTIVE while flying, else STANDBY. PX4 (streams/HEARTBEAT.hpp): armed ->
        # CRITICAL while a failsafe holds, else ACTIVE; disarmed STANDBY; TERMINATION
        # overrides with FLIGHT_TERMINATION.
        if self.pers.name == "px4":
            if self.mode_name == "TERMINATION":
                state = M.MAV_STATE_FLIGHT_TERMINATION
            elif self.armed:
                state = M.MAV_STATE_CRITICAL if self.failsafe else M.MAV_STATE_ACTIVE
            else:
                state = M.MAV_STATE_STANDBY
        elif self.in_air:
            state = M.MAV_STATE_ACTIVE
        else:
            state = M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, self.pers.autopilot, base,
                                           self.mode, state, 3)

    def _prearm_ok(self) -> bool:
        return bool(self.est.has_position) if self.is_plane else True

    def sys_status(self, rx_errors: int = 0) -> Any:
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
        health = sensors
        if self.is_plane:
            sensors |= (M.MAV_SYS_STATUS_SENSOR_3D_MAG
                        | M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
                        | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
            if self.est.has_position and self.est.ext_fresh(self.t):
                sensors |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION  # external navigation in use
            health = sensors
            if self._prearm_ok():
                sensors |= M.MAV_SYS_STATUS_PREARM_CHECK
                health |= M.MAV_SYS_STATUS_PREARM_CHECK
        return M.MAVLink_sys_status_message(sensors, sensors, health, 100, 22200, 5000, 80,
                                            0, min(rx_errors, 65535), 0, 0, 0, 0)

    def _sample_step(self) -> None:
        """Sensors of this step, drawn once whatever is sent (same draws every run)."""
        if self._sampled_step == self.step_index:
            return
        self._sampled_step = self.step_index
        self._broadcast = self._broadcast_next
        self._broadcast_next = []
        roll, pitch, yaw, p, q, r = self._attitude()
        n = self.config.attitude_noise_rad
        e = self._rng.normal(0.0, n, 3)
        acc, gyro = self.imu.measure(self._f_avg, self._w_avg, self.period)
        h_true = self._altitude()
        pa = self.baro.measure(pressure_at_altitude(h_true), self.period)
        self._baro_alt = altitude_at_pressure(pa)
        tel = self.config.telemetry
        stamp = self.t * 1000.0 + tel.att_imu_offset_ms
        if tel.jitter_ms > 0:
            stamp += float(self._trng.normal(0.0, tel.jitter_ms))
        att_ms = int(round(stamp))
        if att_ms <= self._last_att_ms:
            att_ms = self._last_att_ms + 1
        self.att_stamp_ms = att_ms
        self._sample = {"att": (roll + e[0], pitch + e[1], _wrap(yaw + e[2]), p, q, r),
                        "acc": acc, "gyro": gyro, "pa": pa}
        self.att_sent = False

    def outgoing(self, rx_errors: int = 0, channel: int = 0) -> list[Any]:
        """Messages to send on ``channel`` at the current step."""
        self._sample_step()
        ch = self._channel(channel)
        out = list(self._broadcast) + ch.pending
        ch.pending = []
        if not self.is_plane:
            return out + self._multirotor_streams(rx_errors, channel)
        k = self.step_index
        due = []
        for name, every in ch.interval.items():
            if every > 0 and k >= ch.next_due[name]:
                due.append(name)
                ch.next_due[name] = k + every
        drop = self.config.telemetry.drop_fraction
        for name in _ORDER:
            if name not in due:
                continue
            msg = self._build(name, rx_errors)
            if msg is None:
                continue
            if drop > 0 and self._trng.random() < drop:
                continue
            if name == "ATTITUDE" and channel == 0:
                self.att_sent = True
                self._recent_att.append(self.att_stamp_ms)
            out.append(msg)
        for _ in range(min(self.PARAMS_PER_STEP, len(ch.params_queue))):
            out.append(self._param_value(ch.params_queue.pop(0)))
        return out

    def _multirotor_streams(self, rx_errors: int, channel: int) -> list[Any]:
        out = []
        if self.step_index % int(round(self.config.rate_hz)) == 0:
            out.append(self.heartbeat())
            out.append(self.sys_status(rx_errors))
        out.append(self._build("ATTITUDE", rx_errors))
        out.append(self._build("HIGHRES_IMU", rx_errors))
        if self._copter_ess_every and self.step_index % self._copter_ess_every == 0:
            # A relay or anchor is on station in the air from the start.
            out.append(M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR))
        if channel == 0:
            self.att_sent = True
            self._recent_att.append(self.att_stamp_ms)
        return out

    def _build(self, name: str, rx_errors: int = 0) -> Any:
        s = self._sample
        t_ms = self.time_boot_ms
        t_us = int(round(self.t * 1e6))
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "SYS_STATUS":
            return self.sys_status(rx_errors)
        if name == "ATTITUDE":
            return M.MAVLink_attitude_message(self.att_stamp_ms, *s["att"])
        if name == "HIGHRES_IMU":
            fields = 0x3F | 0x200 | 0x800 | 0x1000  # acc, gyro, abs pressure, alt, temp
            return M.MAVLink_highres_imu_message(
                t_us, *s["acc"], *s["gyro"], 0.0, 0.0, 0.0, s["pa"] / 100.0, 0.0,
                self._baro_alt, 25.0, fields)
        if name in ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2"):
            # ArduPilot fills RAW_IMU with scaled values too: mG, mrad/s, mGauss.
            acc = [_i16(a * 1000.0 / G0) for a in s["acc"]]
            gyro = [_i16(w * 1000.0) for w in s["gyro"]]
            mag = [_i16(m) for m in self._mag_body()]
            if name == "RAW_IMU":
                return M.MAVLink_raw_imu_message(t_us, *acc, *gyro, *mag, 0, 2500)
            cls = (M.MAVLink_scaled_imu_message if name == "SCALED_IMU"
                   else M.MAVLink_scaled_imu2_message)
            return cls(t_ms, *acc, *gyro, *mag, 2500)
        if name == "SCALED_PRESSURE":
            tr = self.truth()
            q_dyn = 0.5 * 1.2 * tr.airspeed ** 2
            return M.MAVLink_scaled_pressure_message(t_ms, s["pa"] / 100.0, q_dyn / 100.0,
                                                     2500)
        if not self.is_plane:
            return None
        if name == "VFR_HUD":
            tr = self.truth()
            est = self.est
            gs = math.hypot(est.vx, est.vy) if est.has_position else tr.airspeed
            hdg = int(math.degrees(s["att"][2]) % 360)
            return M.MAVLink_vfr_hud_message(tr.airspeed, gs, hdg,
                                             int(round(tr.throttle * 100)), self._baro_alt,
                                             est.vz)
        if name == "GLOBAL_POSITION_INT":
            est = self.est
            if not est.has_position:
                return None  # no position, no message (not zeros)
            lat, lon = est.lat_lon_deg()
            home_alt = self.home[2] if self.home else 0.0
            return M.MAVLink_global_position_int_message(
                t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(est.z * 1000)),
                int(round((est.z - home_alt) * 1000)), _i16(est.vy * 100), _i16(est.vx * 100),
                _i16(-est.vz * 100), int(math.degrees(s["att"][2]) % 360 * 100) % 36000)
        if name == "EXTENDED_SYS_STATE":
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED,
                                                        self._landed_state_now())
        if name == "HOME_POSITION":
            return self._home_position()
        return None

    def _landed_state_now(self) -> int:
        # ArduPlane 4.5 reports ON_GROUND / IN_AIR only (TAKEOFF / LANDING from 4.7);
        # PX4 also TAKEOFF / LANDING in its auto modes (fact sheet §5, §11).
        st = self._landed_state
        if self.pers.name == "ardupilot" and st not in (M.MAV_LANDED_STATE_ON_GROUND,
                                                        M.MAV_LANDED_STATE_IN_AIR):
            return M.MAV_LANDED_STATE_IN_AIR
        return st

    def _home_position(self) -> Any:
        if self.home is None:
            return None
        assert self.fw is not None
        x, y, alt = self.home
        lat, lon = self.fw.frame.to_geodetic_deg(x, y)
        return M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), y, x, -alt,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(round(self.t * 1e6)))

    def _mag_body(self) -> tuple[float, float, float]:
        # A 500 mGauss field, 50° down, pointing north, seen in body axes.
        roll, pitch, yaw = self._sample["att"][:3]
        n, d = 500 * math.cos(math.radians(50)), 500 * math.sin(math.radians(50))
        cy, sy = math.cos(yaw), math.sin(yaw)
        x1, y1 = cy * n, -sy * n  # rotate by yaw
        cp, sp = math.cos(pitch), math.sin(pitch)
        x2, z2 = cp * x1 - sp * d, sp * x1 + cp * d
        cr, sr = math.cos(roll), math.sin(roll)
        return x2, cr * y1 + sr * z2, -sr * y1 + cr * z2

    def _autopilot_version(self) -> Any:
        p = self.pers
        custom = list(b"a1b2c3d4")
        return M.MAVLink_autopilot_version_message(
            p.capabilities, p.flight_sw_version, 0, 0, 0, custom, [0] * 8, [0] * 8, 0, 0,
            1000 + self.config.system_id)

    def _param_value(self, name: str) -> Any:
        ptype = self.pers.params[name].type if name in self.pers.params else 9
        wire = self.pers.encode_param(self.params[name], ptype)
        return M.MAVLink_param_value_message(name.encode(), wire, ptype,
                                             len(self._param_names),
                                             self._param_names.index(name))

    # -- MAVLink in -------------------------------------------------------------------------
    def handle(self, msg: Any, channel: int = 0) -> list[Any]:
        """Process one received message; return the replies for its channel.

        Never raises: a message whose fields are not finite or out of range is refused as
        the autopilots refuse it (:meth:`_invalid`; counted in :attr:`rx_rejected`, one
        rate-limited line per reason), and one whose handler fails all the same is dropped
        and counted in :attr:`rx_faults` -- a bug in one handler must not stop the vehicle's
        autopilot, which a real one never does for a message."""
        try:
            return self._handle(msg, channel)
        except Exception as exc:  # noqa: BLE001 - the loop goes on, the fault is counted
            self.rx_faults += 1
            self.rx_drops.drop("handler fault", f"{msg.get_type()}: {type(exc).__name__}: "
                               f"{exc}", where=self.config.vehicle_id)
            return []

    def rx_summary(self) -> str:
        """What the shim refused or dropped of what it received, and the stale targets it
        accepted, by reason ('' if none)."""
        return self.rx_drops.summary()

    def _handle(self, msg: Any, channel: int) -> list[Any]:
        """:meth:`handle`'s work. Who may talk to it, as the autopilots check (nothing else is
        checked of the sender: the targets decide): ArduPilot's ``GCS_MAVLINK::accept_packet``
        takes everything from its own system id (its components: a companion computer), from
        SYSID_MYGCS, RADIO_STATUS from anyone, and the rest only while SYSID_ENFORCE is 0 (the
        default); PX4 takes every sender. A HEARTBEAT only counts who is there
        (:attr:`heartbeats_heard`): ArduPilot's ground station is whoever has the SYSID_MYGCS
        system id (its GCS failsafe watches that), PX4's whoever says MAV_TYPE_GCS, and PX4 notes
        an onboard controller only under its own system id
        (``MavlinkReceiver::handle_message_heartbeat``)."""
        mtype = msg.get_type()
        sysid = self.config.system_id
        src = msg.get_srcSystem()
        if (src != sysid and self.pers.name != "px4"
                and self.params.get("SYSID_ENFORCE", 0) >= 1
                and src != int(self.params.get("SYSID_MYGCS", 255))
                and mtype not in ("RADIO", "RADIO_STATUS")):
            return []
        if mtype == "HEARTBEAT":
            self._heartbeat_heard(msg)
            return []
        if mtype == "SET_ATTITUDE_TARGET" and self.is_plane:
            if msg.target_system not in (0, sysid):
                return []
            self._mark_ack(msg.time_boot_ms)
            self._attitude_target(msg)
            return []
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, sysid):
                return []
            self._mark_ack(msg.time_boot_ms)
            if not self.is_plane and not _position_ok(msg.x, msg.y, msg.z):
                # ArduCopter's handle_set_position_target_local_ned: a position it cannot
                # use is no target (the vehicle holds the last one).
                self._refuse("position target not finite or out of range",
                             f"x {msg.x:g}, y {msg.y:g}, z {msg.z:g}")
                return []
            self._note_stamp(msg.time_boot_ms)
            if not self.is_plane and self.mode_name == "GUIDED" and self.armed:
                assert self.mr is not None
                # MAVLink local NED: x north, y east, z down; ENU internally.
                self.mr.set_target(msg.y, msg.x, -msg.z, _ned_yaw_to_heading(msg.yaw))
                self.last_target_t = self.t
                self.rx_commands += 1
            elif self.is_plane:
                self._setpoint_seen()
            return []
        if mtype == "NAMED_VALUE_INT":
            name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
            if name.rstrip("\x00") == "LOCKSTEP":
                self._mark_ack(msg.time_boot_ms)
            return []
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, sysid) or msg.target_component not in (0, 1):
                return []
            return self._command(msg, channel)
        if mtype == "SET_MODE":
            if msg.target_system != sysid:
                return []
            return self._set_mode_message(msg)
        if mtype == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our own clock [ns]
                return [M.MAVLink_timesync_message(int(round(self.t * 1e9)), msg.ts1)]
            return []
        if mtype == "SETUP_SIGNING":
            if msg.target_system in (0, sysid):
                self._setup_signing(msg)
            return []  # no acknowledgement: SETUP_SIGNING is a message, not a command
        if not self.is_plane:
            return []
        if mtype == "PARAM_REQUEST_LIST":
            if msg.target_system in (0, sysid):
                self._channel(channel).params_queue = list(self._param_names)
            return []
        if mtype == "PARAM_REQUEST_READ":
            if msg.target_system not in (0, sysid):
                return []
            name = _param_id(msg.param_id)
            if msg.param_index >= 0 and msg.param_index < len(self._param_names):
                name = self._param_names[msg.param_index]
            return [self._param_value(name)] if name in self.params else []
        if mtype == "PARAM_SET":
            if msg.target_system not in (0, sysid):
                return []
            name = _param_id(msg.param_id)
            if name not in self.params:
                return []  # both autopilots stay silent on an unknown name
            ptype = self.pers.params[name].type if name in self.pers.params else msg.param_type
            value = self.pers.decode_param(msg.param_value, ptype)
            if not math.isfinite(value):
                # AP_Param::set_float returns on NaN and inf, and the current value is
                # reported back; PX4's param_set refuses a non-finite float likewise.
                self._refuse("parameter value not finite", f"{name} = {value:g}")
                return [self._param_value(name)]
            self.params[name] = _param_clamp(value, ptype)
            self._param_changed(name)
            return [self._param_value(name)]
        if mtype == "REQUEST_DATA_STREAM" and self.pers.name == "ardupilot":
            if msg.target_system in (0, sysid):
                self._request_data_stream(msg, channel)
            return []
        if mtype == "AUTOPILOT_VERSION_REQUEST" and self.pers.name == "ardupilot":
            return [self._autopilot_version()]
        if mtype == "SET_GPS_GLOBAL_ORIGIN":
            if msg.target_system in (0, sysid):
                origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
                if not _latlon_ok(*origin[:2]):
                    # ArduPilot's handle_set_gps_global_origin: check_latlng or ignored.
                    self._refuse("origin out of range", f"{origin[0]:g}, {origin[1]:g}")
                    return []
                if self.est.set_origin(*origin):
                    self.origin = origin
                    self._broadcast_next.append(M.MAVLink_gps_global_origin_message(
                        msg.latitude, msg.longitude, msg.altitude, int(self.t * 1e6)))
            return []
        if mtype == "ODOMETRY":
            q = list(msg.q)
            if not _extnav_ok(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz) or not (
                    _quaternion_ok(q) or all(math.isnan(v) for v in q)):
                self._refuse("external navigation not finite or out of range",
                             f"ODOMETRY {msg.x:g}, {msg.y:g}, {msg.z:g}, q {q}")
                return []
            self._extnav(self.est.odometry(self.t, msg))
            return []
        if mtype == "VISION_POSITION_ESTIMATE":
            if not _extnav_ok(msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw):
                self._refuse("external navigation not finite or out of range",
                             f"VISION_POSITION_ESTIMATE {msg.x:g}, {msg.y:g}, {msg.z:g}")
                return []
            self._extnav(self.est.vision_position(self.t, msg))
            return []
        if mtype == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system not in (0, sysid):
                return []
            # No MAVLink FTP here: a NAK (FileNotFound) at once, so that a ground station
            # fetching @PARAM/param.pck (MAVProxy) falls back to PARAM_REQUEST_LIST now
            # instead of after its retries (mavsdk_findings §0.6).
            req = bytes(msg.payload)
            seq = (int.from_bytes(req[0:2], "little") + 1) % 65536
            nak = (seq.to_bytes(2, "little") + bytes([req[2], 129, 1, req[3], 0, 0])
                   + bytes(4) + bytes([10]))
            return [M.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(nak.ljust(251, b"\0")))]
        if mtype == "MISSION_REQUEST_LIST":
            # No mission is stored: an empty list, so that ground stations stop asking.
            return [M.MAVLink_mission_count_message(msg.get_srcSystem(),
                                                    msg.get_srcComponent(), 0,
                                                    getattr(msg, "mission_type", 0))]
        return []

    def _setup_signing(self, msg: Any) -> None:
        """Store and apply a signing key (``handle_setup_signing``). Whoever may send it is
        decided before: once a key is set only a packet signed with it (or one on the USB
        channel) gets here; before that anyone may, as on ArduPilot (its issue #10298)."""
        if self.signing is None:
            log.warning("%s: SETUP_SIGNING ignored: this shim has no signing storage",
                        self.config.vehicle_id)
            return
        if self.armed:
            self._statustext("ERROR: Won't setup signing when armed", M.MAV_SEVERITY_WARNING)
            return
        if not self.signing.set_key(bytes(msg.secret_key), int(msg.initial_timestamp)):
            self._statustext("ERROR: Failed to save signing key", M.MAV_SEVERITY_WARNING)

    def _heartbeat_heard(self, msg: Any) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.pers.name != "px4":
            role = "gcs" if src[0] == int(self.params.get("SYSID_MYGCS", 255)) else None
        else:
            role = "gcs" if msg.type == M.MAV_TYPE_GCS else None
        if role is None and src[0] == self.config.system_id and (
                msg.type == M.MAV_TYPE_ONBOARD_CONTROLLER):
            role = "onboard"
        if role is None:
            role = "other"
        key = (role, *src)
        self.heartbeats_heard[key] = self.heartbeats_heard.get(key, 0) + 1
        if role == "gcs":
            self.gcs_seen_t = self.t

    def heard_summary(self) -> str:
        """Who sent heartbeats, as the autopilot classes them: ``ground station 255:190 x12,
        onboard computer 1:191 x30``."""
        names = {"gcs": "ground station", "onboard": "onboard computer", "other": "other"}
        return ", ".join(f"{names[role]} {s}:{c} x{n}" for (role, s, c), n
                         in sorted(self.heartbeats_heard.items())) or "no heartbeats"

    def _extnav(self, used: bool) -> None:
        if used and self.home is None and self.est.has_position:
            # ArduPilot sets home at the first position (and again on arming).
            self._set_home(self.est.x, self.est.y, self._baro_alt if self.landed else 0.0)

    def _mark_ack(self, time_boot_ms: int) -> None:
        if time_boot_ms == self.att_stamp_ms or time_boot_ms == self.time_boot_ms:
            self.acked_step = self.step_index
            self.ack_count += 1
        elif time_boot_ms in self._recent_att:
            self.ack_count += 1  # a late one: the companion is there, behind

    def _refuse(self, reason: str, detail: str) -> None:
        """Count a received message refused as invalid, with its rate-limited line."""
        self.rx_rejected += 1
        self.rx_drops.drop(reason, detail, where=self.config.vehicle_id)

    def _note_stamp(self, time_boot_ms: int) -> None:
        """Count a target computed from telemetry older than the command timeout (by its own
        stamp, the ATTITUDE time it answers). It is taken all the same where the mode takes
        targets, as ArduPlane's handle_set_attitude_target and PX4's offboard handlers take
        it: neither reads time_boot_ms; a companion must not send such a target
        (companion/link.py, companion/telemetry.py ``drain_stale``)."""
        age_s = self.t - time_boot_ms / 1000.0
        if age_s > self._command_timeout_s():
            self.stale_targets += 1
            self.rx_drops.drop("stale target received", f"{age_s:.1f} s old",
                               where=self.config.vehicle_id)

    def _command_timeout_s(self) -> float:
        """The autopilot's own loss timeout of companion targets: ArduPlane GUIDED_TIMEOUT,
        PX4 COM_OF_LOSS_T, the relay's the config's."""
        if self.is_plane:
            key = "COM_OF_LOSS_T" if self.pers.name == "px4" else "GUIDED_TIMEOUT"
            return float(self.params.get(key, self.config.command_timeout_s))
        return self.config.command_timeout_s

    def _setpoint_seen(self) -> None:
        """PX4's offboard proof of life: a setpoint stream of >= 2 Hz (fact sheet §10)."""
        if self.t - self._sp_last > 0.5:
            self._sp_since = self.t
        self._sp_last = self.t

    def _offboard_available(self) -> bool:
        return self.t - self._sp_last <= 0.5 and self._sp_last - self._sp_since >= 1.0

    def _attitude_target(self, msg: Any) -> None:
        mask = int(msg.type_mask)
        att_ignored = bool(mask & 0x80)
        q = list(msg.q)
        q_used = (not att_ignored or (self.pers.name == "ardupilot" and mask & 0x03 != 0x03))
        thrust_used = not mask & 0x40
        if (q_used and not _quaternion_ok(q)) or (thrust_used and not math.isfinite(msg.thrust)):
            # ArduCopter's handle_set_attitude_target drops a quaternion that is not of
            # unit length (a NaN is not); ArduPlane would take Euler angles of anything and
            # fly NaN: refused here, as no target (the GUIDED / offboard timeouts go on).
            self._refuse("attitude target not finite or not a unit quaternion",
                         f"q {q}, thrust {msg.thrust:g}")
            return
        self._note_stamp(msg.time_boot_ms)
        self._setpoint_seen()
        if self._behaviour() not in ("guided", "offboard") or not self.armed:
            return  # ArduPlane: ignored outside GUIDED (no ack: it is a message)
        roll_q, pitch_q, _ = quaternion_to_euler(q)
        # ArduPlane (GCS_MAVLINK_Plane::handle_set_attitude_target): with the attitude
        # ignored, a cleared rate bit still takes that axis's angle from q; thrust only
        # if not ignored (and TRIM_THROTTLE > 1). PX4 flies q when not ignored (rates
        # otherwise, which this shim does not model).
        if self.pers.name == "ardupilot":
            roll = roll_q if (not att_ignored or not mask & 0x01) else None
            pitch = pitch_q if (not att_ignored or not mask & 0x02) else None
            thr_ok = self.params.get("TRIM_THROTTLE", 45) > 1
        else:
            roll = None if att_ignored else roll_q
            pitch = None if att_ignored else pitch_q
            thr_ok = True
        # Both constrain the throttle to its range (ArduPlane 0..100 %).
        thrust = min(max(float(msg.thrust), 0.0), 1.0) if (thr_ok and thrust_used) else None
        self.nav.attitude_target(self.t, roll, pitch, thrust)
        self.last_target_t = self.t
        self.rx_commands += 1
        if self.failsafe and self.pers.name == "ardupilot":
            self.failsafe = False

    # -- commands ---------------------------------------------------------------------------
    def _ack(self, msg: Any, cmd: int, result: int) -> Any:
        return M.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(),
                                             msg.get_srcComponent())

    def _command(self, msg: Any, channel: int) -> list[Any]:
        cmd = msg.command
        why = _command_invalid(msg)
        if why is not None:
            # NaN is a command's "unused" (MAVSDK sends it so, PX4 reads it so) and stays
            # that; an infinity, a message id or mode number that is not one, is refused.
            self._refuse("command with parameters it cannot use", f"command {cmd}: {why}")
            return [self._ack(msg, cmd, M.MAV_RESULT_DENIED if self.pers.name == "px4"
                              else M.MAV_RESULT_FAILED)]
        if not self.is_plane:
            return [self._ack(msg, cmd, self._copter_command(msg))]
        extra: list[Any] = []
        try:
            result = self._plane_command(msg, channel, extra)
        except (ValueError, OverflowError) as e:  # odd params answer FAILED, never crash
            log.warning("%s: command %d with params it cannot use: %s",
                        self.config.vehicle_id, cmd, e)
            result, extra = M.MAV_RESULT_FAILED, []
        return [self._ack(msg, cmd, result)] + extra

    def _copter_command(self, msg: Any) -> int:
        cmd = msg.command
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(msg.param1):
                return M.MAV_RESULT_UNSUPPORTED  # neither 1 (arm) nor 0 (disarm)
            want = msg.param1 > 0.5
            if want != self.armed:
                self.armed = want
                self._statustext("armed" if want else "disarmed", M.MAV_SEVERITY_INFO)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            mode = int(_num(msg.param2))
            name = next((k for k, v in self.modes.items() if v == mode), None)
            if name is None:
                return M.MAV_RESULT_DENIED
            self.mode_name = name
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(_num(msg.param1)), _num(msg.param2)
            if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                # Sent from now on, as ArduCopter does once asked (it is in no SR group).
                hz = 1e6 / interval_us if interval_us > 0 else 0.0
                self._copter_ess_every = (max(1, int(round(self.config.rate_hz / hz)))
                                          if hz > 0 else 0)
                return M.MAV_RESULT_ACCEPTED
            if msg_id in (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HIGHRES_IMU,
                          M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_HEARTBEAT):
                return M.MAV_RESULT_ACCEPTED  # streamed at the step rate regardless
            return M.MAV_RESULT_FAILED  # nothing else is ever sent: say so
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_UNSUPPORTED

    def _plane_command(self, msg: Any, channel: int, extra: list[Any]) -> int:
        cmd = msg.command
        px4 = self.pers.name == "px4"
        # MAVSDK sends the params it does not use as NaN to PX4 (mavsdk_findings §0.1).
        p = [_num(msg.param1), _num(msg.param2), _num(msg.param3), _num(msg.param4)]
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(msg.param1):
                # ArduPilot: neither 1 nor 0, UNSUPPORTED; PX4 Commander: "Unsupported
                # ARM_DISARM param", DENIED. Read as 0 it would be a disarm.
                return M.MAV_RESULT_DENIED if px4 else M.MAV_RESULT_UNSUPPORTED
            return self._arm_disarm(p[0], p[1])
        if cmd == M.MAV_CMD_DO_SET_MODE:
            name, result = self.pers.set_mode_request(p[0], p[1], p[2])
            if name is None:
                return result
            return self._request_mode(name)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(int(p[0]), p[1], channel)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = _ID_STREAMS.get(int(p[0]))
            ch = self._channel(channel)
            if name is None or name not in ch.interval or (
                    name == "HIGHRES_IMU" and not self.config.telemetry.highres_imu):
                extra.append(M.MAVLink_message_interval_message(int(p[0]), 0))
            else:
                every = ch.interval[name]
                us = -1 if every == 0 else int(round(every * self.period * 1e6))
                extra.append(M.MAVLink_message_interval_message(int(p[0]), us))
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]), extra)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            # GCS_Common.cpp: param1 must be 1.
            if not px4 and abs(p[0] - 1.0) > 1e-6:
                return M.MAV_RESULT_FAILED
            extra.append(self._autopilot_version())
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(STREAM_IDS["HOME_POSITION"], extra)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._request_mode(self.pers.rtl)
            if px4 and result == M.MAV_RESULT_ACCEPTED:
                self._statustext("Returning to launch", M.MAV_SEVERITY_INFO)
            # ArduPlane: ACCEPTED even if the mode change fails (fact sheet §4).
            return result if px4 else M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not px4:
                return M.MAV_RESULT_FAILED  # QuadPlane only (GCS_MAVLink_Plane.cpp)
            # Commander.cpp (1.15): only the mode change, in the air too (it then climbs
            # and holds). A finite param7 (takeoff altitude AMSL) is not modelled: the
            # climb goes to MIS_TAKEOFF_ALT (MAVSDK sends NaN, which means just that).
            return self._request_mode("AUTO.TAKEOFF")
        if cmd == M.MAV_CMD_NAV_LAND:
            if not px4:
                return M.MAV_RESULT_UNSUPPORTED  # no handler in ArduPlane (fact sheet §4)
            result = self._request_mode("AUTO.LAND")
            if result == M.MAV_RESULT_ACCEPTED:  # Commander.cpp's words
                self._statustext("Landing at current position", M.MAV_SEVERITY_INFO)
            return result
        if cmd == M.MAV_CMD_DO_LAND_START and not px4:
            # The shim's stored landing sequence: into the takeoff heading at home.
            if self.home is None:
                return M.MAV_RESULT_FAILED
            self._auto_land = True
            self._change_mode("AUTO", force_enter=True)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(msg)
        if cmd == M.MAV_CMD_RUN_PREARM_CHECKS and not px4:
            if self.armed:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            if not self._prearm_ok():
                self._statustext(self.pers.texts["no_position"], M.MAV_SEVERITY_CRITICAL)
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, p1: float, p2: float) -> int:
        px4 = self.pers.name == "px4"
        # MAVSDK sends its unused params as NaN to PX4 (ARM: param2 NaN).
        forced = math.isfinite(p2) and int(round(p2)) == 21196
        if abs(p1 - 1.0) < 1e-6:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            skip = (not px4 and ((math.isfinite(p2) and int(round(p2)) == 2989)
                                 or self.params.get("ARMING_CHECK", 1) == 0))
            if not skip and not self._prearm_ok():
                self._statustext(self.pers.texts["no_position"], M.MAV_SEVERITY_CRITICAL)
                return M.MAV_RESULT_TEMPORARILY_REJECTED if px4 else M.MAV_RESULT_FAILED
            self.armed = True
            if self.est.has_position:  # home is (re)set on arming
                self._set_home(self.est.x, self.est.y,
                               self._baro_alt if self.landed else (self.home or (0, 0, 0))[2])
            self._statustext(self.pers.texts["armed"], M.MAV_SEVERITY_INFO)
            self._enter_behaviour()
            return M.MAV_RESULT_ACCEPTED
        if abs(p1) < 1e-6:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.in_air and not forced:
                # ArduPlane AP_Arming_Plane::disarm: no GCS disarm while flying (no text);
                # PX4 Commander: "Disarming denied: not landed".
                if px4:
                    self._statustext(self.pers.texts["disarm_in_air"], M.MAV_SEVERITY_CRITICAL)
                    return M.MAV_RESULT_TEMPORARILY_REJECTED
                return M.MAV_RESULT_FAILED
            self._disarm()
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _disarm(self) -> None:
        self.armed = False
        self._statustext(self.pers.texts["disarmed"], M.MAV_SEVERITY_INFO)
        self._enter_behaviour()

    def _set_message_interval(self, msg_id: int, interval_us: float, channel: int) -> int:
        """GCS_Common.cpp ``set_message_interval``: 0 default, -1 stop, < 1 ms -> 1 ms,
        > 60 s -> 60 s; an unknown message FAILED with "No ap_message for mavlink id"."""
        name = _ID_STREAMS.get(msg_id)
        ch = self._channel(channel)
        if name is None or (name == "HIGHRES_IMU" and not self.config.telemetry.highres_imu):
            if self.pers.name == "ardupilot":
                self._statustext(f"No ap_message for mavlink id ({msg_id})",
                                 M.MAV_SEVERITY_INFO)
            return M.MAV_RESULT_FAILED
        us = int(interval_us)
        if us == 0:
            hz = self.streams.get(name, 0.0)
        elif us == -1:
            hz = 0.0
        elif us < 0:
            return M.MAV_RESULT_DENIED
        else:
            hz = 1e6 / min(max(us, 1000), 60_000_000)
        self._set_rate(ch, name, hz)
        return M.MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int, extra: list[Any]) -> int:
        if msg_id == 148:  # AUTOPILOT_VERSION
            extra.append(self._autopilot_version())
            return M.MAV_RESULT_ACCEPTED
        if msg_id == STREAM_IDS["HOME_POSITION"]:
            if self.home is None:
                return M.MAV_RESULT_FAILED
            extra.append(self._home_position())
            if self.pers.name == "ardupilot" and self.origin is not None:
                lat, lon, alt = self.origin
                extra.append(M.MAVLink_gps_global_origin_message(
                    int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(self.t * 1e6)))
            return M.MAV_RESULT_ACCEPTED
        name = _ID_STREAMS.get(msg_id)
        if name is None or (name == "HIGHRES_IMU" and not self.config.telemetry.highres_imu):
            return M.MAV_RESULT_FAILED
        self._sample_step()
        m = self._build(name)
        if m is None:
            return M.MAV_RESULT_FAILED
        extra.append(m)
        return M.MAV_RESULT_ACCEPTED

    def _request_data_stream(self, msg: Any, channel: int) -> None:
        groups = AP_DATA_STREAMS.get(int(msg.req_stream_id), ())
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        ch = self._channel(channel)
        for name, group in AP_STREAM_GROUP.items():
            if group in groups:
                self._set_rate(ch, name, hz)
                key = f"SR{channel}_{group}"
                if key in self.params:
                    self.params[key] = hz

    def _param_changed(self, name: str) -> None:
        if name.startswith("SR") and "_" in name and self.pers.name == "ardupilot":
            chan, group = name[2:].split("_", 1)
            if chan.isdigit() and int(chan) in self._channels:
                ch = self._channels[int(chan)]
                for stream, g in AP_STREAM_GROUP.items():
                    if g == group:
                        self._set_rate(ch, stream, self.params[name])

    def _reposition(self, msg: Any) -> int:
        """DO_REPOSITION: ArduPlane (COMMAND_INT, or a COMMAND_LONG it converts) sets the
        guided waypoint and enters GUIDED when param2 bit 0 asks or it is in GUIDED
        already; PX4 needs param2 bit 0 (else UNSUPPORTED) and loiters there."""
        assert self.fw is not None
        change = int(_num(msg.param2)) & 1
        if msg.get_type() == "COMMAND_INT":
            lat, lon, alt = msg.x / 1e7, msg.y / 1e7, msg.z
        else:
            lat, lon, alt = msg.param5, msg.param6, msg.param7
        if self.pers.name == "px4" and not change:
            return M.MAV_RESULT_UNSUPPORTED
        if self.pers.name == "ardupilot" and not change and self.mode_name != "GUIDED":
            return M.MAV_RESULT_FAILED
        if not self.est.has_position:
            return M.MAV_RESULT_TEMPORARILY_REJECTED if self.pers.name == "px4" \
                else M.MAV_RESULT_FAILED
        if math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0):
            x, y = _to_enu(self.fw.frame, lat, lon)
        else:
            x, y = self.est.x, self.est.y
        home_alt = self.home[2] if self.home else 0.0
        alt = float(alt) + home_alt if math.isfinite(alt) else self._baro_alt
        radius = float(msg.param3) if math.isfinite(msg.param3) and msg.param3 > 0 else None
        direction = -1 if (math.isfinite(msg.param4) and msg.param4 != 0) else 1
        target = "GUIDED" if self.pers.name == "ardupilot" else "AUTO.LOITER"
        if self.mode_name != target:
            self._change_mode(target)
        self.nav.reposition(self.t, x, y, alt, radius=radius, direction=direction)
        return M.MAV_RESULT_ACCEPTED

    def _set_mode_message(self, msg: Any) -> list[Any]:
        name, result = self.pers.set_mode_message(int(msg.custom_mode))
        if name is not None:
            result = self._request_mode(name)
        # ArduPilot acks SET_MODE with command = 11 (the message id); PX4 turns it into
        # a DO_SET_MODE vehicle command and acks that (mavlink_receiver.cpp).
        cmd = M.MAV_CMD_DO_SET_MODE if self.pers.name == "px4" else 11
        return [self._ack(msg, cmd, result)]

    # -- modes ------------------------------------------------------------------------------
    def _behaviour(self) -> str:
        """The flight layer's behaviour for the current mode and arming state.

        Manual and stabilised modes (ArduPlane MANUAL/FBWA/..., PX4 STABILIZED/POSCTL/...)
        fly as a loiter: the shim has no pilot whose sticks would fly them."""
        if not self.is_plane:
            return "guided"
        if not self.armed:
            return "ground"
        if self.mode_name == "AUTO" and self._auto_land:
            return "land"
        beh = self.pers.behaviour_of(self.mode_name)
        if beh == "attitude":
            return "offboard" if self.pers.name == "px4" else "guided"
        if beh in ("wings_level", "disarmed"):
            return "loiter"
        return beh

    def _request_mode(self, name: str) -> int:
        """A mode change asked over MAVLink: the personality's checks, then the change."""
        if self.pers.name == "px4":
            beh = self.pers.behaviour_of(name)
            if name == "OFFBOARD" and not self._offboard_available():
                self._statustext(self.pers.texts["offboard_unavailable"],
                                 M.MAV_SEVERITY_CRITICAL)
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            if beh in ("loiter", "rtl", "takeoff", "land") or name == "POSCTL":
                if not self.est.has_position or (beh == "rtl" and self.home is None):
                    # Commander printRejectMode, with PX4's user-facing mode names.
                    label = _PX4_LABELS.get(name, name)
                    self._statustext(f"Switching to {label} is currently not available",
                                     M.MAV_SEVERITY_CRITICAL)
                    return M.MAV_RESULT_TEMPORARILY_REJECTED
        if name == "RTL" and self.params.get("RTL_AUTOLAND", 0) in (1, 2) and self.home:
            # RTL_AUTOLAND 2: straight to the landing sequence (DO_LAND_START). 1 (RTL
            # first, then the sequence) is flown the same here: the shim's sequence starts
            # with its own approach to home.
            self._auto_land = True
            self._change_mode("AUTO", force_enter=True)
            return M.MAV_RESULT_ACCEPTED
        self._change_mode(name)
        return M.MAV_RESULT_ACCEPTED

    def _change_mode(self, name: str, force_enter: bool = False) -> None:
        if name != "AUTO" or not force_enter:
            self._auto_land = self._auto_land and name == "AUTO"
        if name == self.mode_name and not force_enter:
            return
        self.mode_name = name
        self.failsafe = False
        # Neither autopilot says a mode change in text; both send a heartbeat at once.
        self._broadcast_next.append(self.heartbeat())
        self.last_target_t = self.t
        self._enter_behaviour()

    def _enter_behaviour(self) -> None:
        if not self.is_plane:
            return
        beh = self._behaviour()
        self._entered = beh
        self.nav.enter(beh, self.t, self.est, self._baro_alt, self._attitude()[2])

    def _set_home(self, x: float, y: float, alt: float) -> None:
        self.home = (float(x), float(y), float(alt))
        yaw = self.config.fixedwing.init.heading_deg
        self.nav.set_home(self.home[0], self.home[1], self.home[2], math.radians(yaw))

    # -- physics ----------------------------------------------------------------------------
    def advance(self) -> None:
        """Run the flight layer and physics to the next control step."""
        if self.is_plane:
            self._control()
        f_sum = np.zeros(3)
        w_sum = np.zeros(3)
        for _ in range(self.substeps):
            if self.fw is not None:
                self.fw.step()
                f_sum += self.fw.specific_force_body()
                w_sum += self.fw.attitude_state()[3:]
            else:
                assert self.mr is not None
                self.mr.step()
                f_sum += self.mr.specific_force_body()
        self._f_avg = f_sum / self.substeps
        self._w_avg = w_sum / self.substeps
        self.step_index += 1
        if self.truth_log is not None:
            self.truth_log.write(self.truth_row())

    def _control(self) -> None:
        out = self.stack.control(self.t, self._baro_alt, self.armed)
        for text in out.events:
            self._statustext(text, M.MAV_SEVERITY_CRITICAL if text.startswith("Failsafe")
                             else M.MAV_SEVERITY_INFO)
        self.landed = bool(out.landed)
        self._landed_state = int(out.landed_state)
        if self.pers.name == "ardupilot" and self._entered == "guided" and self.armed:
            if self.nav.guided_timed_out and not self.failsafe:
                self.failsafe = True
                log.warning("%s: no attitude target for %.1f s: loiter at the guided waypoint",
                            self.config.vehicle_id, self.t - self.last_target_t)
        if out.behaviour != self._entered and self.armed:
            self._nav_switched(out.behaviour)
        if out.disarm and self.armed:
            self._disarm()

    def _nav_switched(self, behaviour: str) -> None:
        """The flight layer changed behaviour by itself: show it in the mode."""
        before, self._entered = self._entered, behaviour
        if self.pers.name != "px4":
            return
        name = {"loiter": "AUTO.LOITER", "rtl": "AUTO.RTL", "land": "AUTO.LAND",
                "terminate": "TERMINATION", "position": "POSCTL", "altitude": "ALTCTL",
                "stabilized": "STABILIZED"}.get(behaviour)
        if before == "rtl" and behaviour == "land":
            return  # PX4's RTL lands in AUTO.RTL
        if name is None or name == self.mode_name:
            return
        self.mode_name = name
        # Offboard loss is a failsafe (CRITICAL until the pilot changes mode); the end of
        # a take-off (-> Hold) is not.
        self.failsafe = before == "offboard"
        self._broadcast_next.append(self.heartbeat())

    def _sample_inertial(self) -> None:
        if self.fw is not None:
            self._f_avg = self.fw.specific_force_body()
            self._w_avg = np.array(self.fw.attitude_state()[3:])
        else:
            assert self.mr is not None
            self._f_avg = self.mr.specific_force_body()

    def _attitude(self) -> tuple[float, float, float, float, float, float]:
        if self.fw is not None:
            return self.fw.attitude_state()
        assert self.mr is not None
        roll, pitch = self.mr.tilt()
        return roll, pitch, self.mr.yaw, 0.0, 0.0, 0.0

    def _altitude(self) -> float:
        if self.fw is not None:
            return self.fw.altitude
        assert self.mr is not None
        return float(self.mr.p[2])

    def truth(self) -> VehicleTruth:
        if self.fw is not None:
            return self.fw.truth()
        assert self.mr is not None
        return self.mr.truth()

    def truth_row(self) -> tuple[Any, ...]:
        tr = self.truth()
        if self.is_plane and self.est.has_position:
            ex, ey = float(self.est.x), float(self.est.y)
        else:
            ex = ey = math.nan
        return (self.t, tr.x, tr.y, tr.z, tr.vx, tr.vy, tr.vz, tr.roll, tr.pitch, tr.yaw,
                tr.airspeed, tr.throttle, self.mode, int(self.failsafe), ex, ey,
                int(self.armed), int(self.landed))


#: Order of the streamed messages within a step: ATTITUDE before the IMU samples of the
#: same step (a companion pairs them in arrival order).
_ORDER = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "HIGHRES_IMU",
          "RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_PRESSURE", "VFR_HUD",
          "GLOBAL_POSITION_INT", "HOME_POSITION")


_PX4_LABELS = {"AUTO.LOITER": "Hold", "AUTO.RTL": "Return", "AUTO.TAKEOFF": "Takeoff",
               "AUTO.LAND": "Land", "AUTO.MISSION": "Mission", "POSCTL": "Position"}


#: Largest local position [m] an intake takes (external navigation, a relay's target): a
#: thousand kilometres from the origin is no position of this system's vehicles.
MAX_LOCAL_M = 1e6
#: Commands whose param1 is a MAVLink message id (a uint16 on the wire of the answer).
_MSG_ID_COMMANDS = (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
                    M.MAV_CMD_REQUEST_MESSAGE)
_INT_PARAM_RANGES = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767),
                     5: (0, 2**32 - 1), 6: (-(2**31), 2**31 - 1)}


def _command_invalid(msg: Any) -> str | None:
    """Why a COMMAND_LONG / COMMAND_INT cannot be carried out, or None."""
    params = [msg.param1, msg.param2, msg.param3, msg.param4]
    if msg.get_type() == "COMMAND_LONG":
        params += [msg.param5, msg.param6, msg.param7]
    else:
        params.append(msg.z)
    if any(math.isinf(v) for v in params):
        return "an infinite parameter"
    cmd = msg.command
    if cmd in _MSG_ID_COMMANDS and not (math.isfinite(msg.param1)
                                        and 0 <= msg.param1 <= 65535):
        return f"param1 {msg.param1:g} is no message id"
    if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL and not (
            math.isnan(msg.param2) or -1 <= msg.param2 <= 2**31 - 1):
        return f"param2 {msg.param2:g} is no interval"
    if cmd == M.MAV_CMD_DO_SET_MODE and not (math.isfinite(msg.param1)
                                             and math.isfinite(msg.param2)):
        # A NaN read as 0 would be ArduPlane's MANUAL.
        return "no mode number"
    if cmd == M.MAV_CMD_DO_REPOSITION:
        if msg.get_type() == "COMMAND_INT":
            lat, lon = msg.x / 1e7, msg.y / 1e7
        else:
            lat, lon = msg.param5, msg.param6
        if (math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0)
                and not _latlon_ok(lat, lon)):
            return f"no location ({lat:g}, {lon:g})"
        if math.isfinite(params[-1]) and abs(params[-1]) > 1e5:
            return f"altitude {params[-1]:g}"
    return None


def _quaternion_ok(q: list[float]) -> bool:
    """Finite and of unit length (ArduPilot's Quaternion::is_unit_length tolerance)."""
    if not all(math.isfinite(v) for v in q):
        return False
    return abs(sum(v * v for v in q) - 1.0) < 1e-3


def _position_ok(*xyz: float) -> bool:
    return all(math.isfinite(v) and abs(v) <= MAX_LOCAL_M for v in xyz)


def _extnav_ok(*values: float) -> bool:
    """NaN is "not known" in external navigation (the estimate's gate drops it); an
    infinity or a position beyond :data:`MAX_LOCAL_M` is refused."""
    return all(math.isnan(v) or abs(v) <= MAX_LOCAL_M for v in values)


def _latlon_ok(lat: float, lon: float) -> bool:
    """ArduPilot's check_latlng."""
    return math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180


def _param_clamp(value: float, ptype: int) -> float:
    """An integer parameter holds what its type holds (AP_Param casts, PX4 stores int32)."""
    lim = _INT_PARAM_RANGES.get(int(ptype))
    if lim is None:
        return value
    return float(min(max(round(value), lim[0]), lim[1]))


def _num(v: float, default: float = 0.0) -> float:
    """A command param as a number: NaN (unused) and infinities read as ``default``."""
    return float(v) if math.isfinite(v) else default


def _param_id(raw: Any) -> str:
    s = raw if isinstance(raw, str) else raw.decode(errors="replace")
    return s.split("\x00", 1)[0]


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _to_enu(frame: Any, lat: float, lon: float) -> tuple[float, float]:
    return frame.to_enu(math.radians(lat), math.radians(lon))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ned_yaw_to_heading(yaw: float) -> float | None:
    # In MAVLink local NED, yaw is already clockwise from north: same as our heading.
    return yaw if math.isfinite(yaw) else None
