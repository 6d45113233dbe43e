"""Fuzz targets of the MAVLink receive paths: the SITL shim's and the companion's.

Each target takes bytes as they come off a link, decodes them with pymavlink as the
receiver's :class:`~companion.mavio.MavEndpoint` does (bad CRC, truncated and garbage
frames are counted there and dropped), and hands every message to the receiver's handler:

* ``shim.ardupilot.handle``, ``shim.px4.handle``: a fixed-wing shim in the air, in GUIDED /
  OFFBOARD (so attitude targets act), two channels routed as the personality routes
  (:class:`~sitl.autopilot.routing.Router`); replies are encoded as they would be sent;
* ``shim.arducopter.handle``: the relay's ArduCopter shim, in GUIDED;
* ``preflight.ardupilot.params``, ``preflight.px4.params``: ``albatross preflight`` reading
  the parameters and version back beside its link, and judging them against the kit;
* ``companion.ardupilot.process``, ``companion.px4.process``: a fixed-wing companion
  engaged in flight (its :class:`~companion.link.AutopilotLink` and flight loop: telemetry,
  COMMAND_ACK, TIMESYNC, STATUSTEXT, its estimator and controller), every message it sends
  back checked: a SET_ATTITUDE_TARGET or external-navigation message that is not finite is
  a crash of the path.

No feed steps the physics (JSBSim runs only while a target is set up): a feed is the
receiver's work on one input. Seeds are valid encodings of every message each receiver
takes; the structured generator sends those messages with NaN, inf and extreme fields, from
the receiver's own peer ids most often and forged ones otherwise.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

from albatross.fuzz import Target
from companion.mavio import MavEndpoint, mavlink2, memory_pipe

__all__ = ["targets", "shim_seeds", "companion_seeds"]

M = mavlink2

#: The companion's ids (component 191, the autopilot's system) and a ground station's.
_COMPANION = (1, 191)
_GCS = (255, 190)
_AUTOPILOT = (1, 1)


def _encode(msg: Any, src: tuple[int, int], seq: int = 0) -> bytes:
    mav = M.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq % 256
    return bytes(msg.pack(mav))


# -- messages -------------------------------------------------------------------------------

def _shim_messages(t_ms: int) -> list[Any]:
    """One valid message of every kind a shim takes (and some it ignores)."""
    q = [0.9987503, 0.0499792, 0.0, 0.0]
    cmd = M.MAVLink_command_long_message
    nan = math.nan
    return [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                    0, 0, M.MAV_STATE_ACTIVE, 3),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_set_attitude_target_message(t_ms, 1, 1, 0x07, q, 0, 0, 0, 0.6),
        M.MAVLink_set_attitude_target_message(t_ms, 1, 1, 0x80 | 0x04, q, 0.1, 0, 0, 0.5),
        M.MAVLink_set_position_target_local_ned_message(t_ms, 1, 1, 1, 0x9F8, 100.0, 50.0,
                                                        -30.0, 0, 0, 0, 0, 0, 0, 0.5, 0),
        M.MAVLink_set_position_target_global_int_message(t_ms, 1, 1, 6, 0xDF8, 244000000,
                                                         544000000, 100.0, 0, 0, 0, 0, 0,
                                                         0, 0, 0),
        M.MAVLink_named_value_int_message(t_ms, b"LOCKSTEP", 0),
        cmd(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 15, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, nan, nan, nan, nan),
        cmd(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 40000, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 105, -1, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 245, 1e6, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 30, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan, nan),
        cmd(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, nan, nan, nan, nan),
        cmd(1, 1, M.MAV_CMD_DO_LAND_START, 0, 0, 0, 0, 0, 0, 0, 0),
        cmd(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 0, 24.401, 54.401, 120),
        cmd(1, 1, M.MAV_CMD_RUN_PREARM_CHECKS, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_int_message(1, 1, 6, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 80, 0,
                                      244010000, 544010000, 120.0),
        M.MAVLink_set_mode_message(1, 1, 15),
        M.MAVLink_timesync_message(0, 123456789),
        M.MAVLink_timesync_message(5, 6),
        M.MAVLink_param_request_list_message(1, 1),
        M.MAVLink_param_request_read_message(1, 1, b"GUIDED_TIMEOUT", -1),
        M.MAVLink_param_request_read_message(1, 1, b"", 3),
        M.MAVLink_param_set_message(1, 1, b"SR0_EXTRA1", 10.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_set_message(1, 1, b"TRIM_THROTTLE", 45.0, M.MAV_PARAM_TYPE_INT8),
        M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 1.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_request_data_stream_message(1, 1, 0, 4, 1),
        M.MAVLink_request_data_stream_message(1, 1, 10, 25, 1),
        M.MAVLink_autopilot_version_request_message(1, 1),
        M.MAVLink_set_gps_global_origin_message(1, 244000000, 544000000, 0, 0),
        M.MAVLink_odometry_message(t_ms * 1000, 20, 12, 10.0, 20.0, -100.0, q, 25.0, 0.0,
                                   0.0, nan, nan, nan, [nan] * 21, [nan] * 21, 0, 0, 50),
        M.MAVLink_vision_position_estimate_message(t_ms * 1000, 10.0, 20.0, -100.0, 0.0,
                                                   0.05, 1.0, [0.0] * 21, 0),
        M.MAVLink_file_transfer_protocol_message(0, 1, 1, [0] * 251),
        M.MAVLink_mission_request_list_message(1, 1, 0),
        M.MAVLink_mission_count_message(1, 1, 2, 0),
        M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 244000000,
                                           544000000, 100.0, 0),
        M.MAVLink_mission_clear_all_message(1, 1, 0),
        M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0),
        M.MAVLink_rc_channels_override_message(1, 1, *([1500] * 8)),
        M.MAVLink_radio_status_message(200, 190, 100, 20, 10, 0, 0),
    ]


def _companion_messages(t_ms: int) -> list[Any]:
    """One valid message of every kind a companion takes from its autopilot."""
    g = 9.80665
    return [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                    | M.MAV_MODE_FLAG_SAFETY_ARMED, 15, M.MAV_STATE_ACTIVE, 3),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 0x81 | 0x08,
                                    6 << 16, M.MAV_STATE_ACTIVE, 3),
        M.MAVLink_attitude_message(t_ms, 0.05, 0.02, 1.0, 0.0, 0.0, 0.01),
        M.MAVLink_highres_imu_message(t_ms * 1000, 0.1, 0.0, -g, 0.0, 0.0, 0.01, 0.0, 0.0,
                                      0.0, 1001.0, 0.0, 100.0, 25.0, 0x3F | 0x800),
        M.MAVLink_raw_imu_message(t_ms * 1000, 10, 0, -1000, 0, 0, 10, 300, 0, 400, 0, 2500),
        M.MAVLink_scaled_imu_message(t_ms, 10, 0, -1000, 0, 0, 10, 300, 0, 400, 2500),
        M.MAVLink_scaled_pressure_message(t_ms, 1001.0, 3.7, 2500),
        M.MAVLink_vfr_hud_message(25.0, 25.0, 57, 60, 100.0, 0.1),
        M.MAVLink_sys_status_message(0x2F, 0x2F, 0x2F, 100, 22200, 5000, 80, 0, 0, 0, 0, 0,
                                     0),
        M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR),
        M.MAVLink_global_position_int_message(t_ms, 244000000, 544000000, 100000, 100000,
                                              100, 2500, 0, 5700),
        M.MAVLink_home_position_message(244000000, 544000000, 0, 0, 0, 0, [1, 0, 0, 0], 0,
                                        0, 0, t_ms * 1000),
        M.MAVLink_command_ack_message(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, *_COMPANION),
        M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 0, 0, 0, *_COMPANION),
        M.MAVLink_command_ack_message(M.MAV_CMD_REQUEST_MESSAGE, 4, 0, 0, *_COMPANION),
        M.MAVLink_timesync_message(t_ms * 1_000_000, 1_000_000_000),
        M.MAVLink_timesync_message(0, 5),
        M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"Throttle armed"),
        M.MAVLink_param_value_message(b"GUIDED_TIMEOUT", 3.0, M.MAV_PARAM_TYPE_REAL32, 400,
                                      12),
        M.MAVLink_message_interval_message(30, 40000),
        M.MAVLink_gps_global_origin_message(244000000, 544000000, 0, t_ms * 1000),
    ]


def shim_seeds(rng: random.Random) -> list[bytes]:
    """Valid encodings of every message a shim takes: from its companion, a ground station
    and (a few) other systems."""
    out = []
    for i, msg in enumerate(_shim_messages(rng.randrange(1000, 10**6))):
        out.append(_encode(msg, _COMPANION, i))
        out.append(_encode(msg, _GCS, i))
    return out


def companion_seeds(rng: random.Random) -> list[bytes]:
    """Valid encodings of every message a companion takes from its autopilot."""
    return [_encode(m, _AUTOPILOT, i)
            for i, m in enumerate(_companion_messages(rng.randrange(1000, 10**6)))]


# -- structured: extreme fields -------------------------------------------------------------

_F32 = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0, 1.0, -1.0, 1e9,
        -1e9, 2.0 ** 31, 0.5)
_INT_RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535),
               "i": (-(2 ** 31), 2 ** 31 - 1), "I": (0, 2 ** 32 - 1),
               "q": (-(2 ** 63), 2 ** 63 - 1), "Q": (0, 2 ** 64 - 1)}


def _extreme(rng: random.Random, fmt: str, length: int, current: Any) -> Any:
    """An extreme value of one field of wire format ``fmt`` (struct letter), array length
    ``length`` (0: a scalar)."""
    if fmt == "c":  # char[n]
        n = max(length, 1)
        return rng.choice((b"", b"\xff" * n, rng.randbytes(n), b"GUIDED_TIMEOUT",
                           b"SR0_EXTRA1", b"SR9_EXTRA1", b"SR99999999_POSITION",
                           "é".encode() * (n // 2), b"LOCKSTEP"))[:n]
    def pick() -> Any:
        if fmt in ("f", "d"):
            return rng.choice(_F32) if rng.random() < 0.8 else rng.uniform(-1e6, 1e6)
        lo, hi = _INT_RANGES[fmt]
        return rng.choice((lo, hi, 0, 1, -1 if lo < 0 else 0, rng.randint(lo, hi)))

    if length:
        if rng.random() < 0.5 and isinstance(current, list):
            vals = list(current)
            vals[rng.randrange(len(vals))] = pick()
            return vals
        return [pick() for _ in range(length)]
    return pick()


def _attitude_in_range(rng: random.Random, t_ms: int) -> Any:
    """An ATTITUDE anywhere in what an autopilot sends: angles to ±2π, rates to ±100 rad/s
    (companion/link.py ``telemetry_invalid``), the bounds most often."""

    def v(lim: float) -> float:
        return rng.choice((lim, -lim, 0.0, rng.uniform(-lim, lim), rng.uniform(-0.3, 0.3)))

    return M.MAVLink_attitude_message(t_ms, v(2 * math.pi), v(math.pi / 2), v(2 * math.pi),
                                      v(100.0), v(100.0), v(100.0))


def _structured(messages: Callable[[int], list[Any]], peers: tuple[tuple[int, int], ...],
                clock: list[int], step_on: Callable[[random.Random, int], Any] | None = None
                ) -> Callable[[random.Random], bytes]:
    """A generator of valid messages with one to three fields extreme, from a peer (80 %)
    or a forged sender. ``clock[0]`` goes on by a step per call, so that stamped messages
    keep being new to a receiver that steps on them; ``step_on``, if given, makes a quarter
    of the inputs the in-range message a receiver steps on (with the peer's ids)."""

    def gen(rng: random.Random) -> bytes:
        clock[0] += 40
        t_ms = clock[0] if rng.random() < 0.97 else rng.choice((0, 2**32 - 1, clock[0] - 10_000))
        batch = messages(t_ms)
        if step_on is not None and rng.random() < 0.25:
            # A step: a fresh in-range stamp and values anywhere in the range a receiver
            # takes (its bounds included), so that whatever steps on it runs on them.
            return _encode(step_on(rng, t_ms), peers[0], rng.randrange(256))
        msg = rng.choice(batch)
        names, types = msg.fieldnames, msg.fieldtypes
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(names))
            current = getattr(msg, names[i])
            fmt = _TYPE_LETTERS[types[i]]
            length = msg.lengths[msg.ordered_fieldnames.index(names[i])]
            if fmt != "c" and not isinstance(current, list):
                length = 0
            setattr(msg, names[i], _extreme(rng, fmt, length, current))
        src = rng.choice(peers) if rng.random() < 0.8 else (rng.randrange(256),
                                                            rng.randrange(256))
        try:
            return _encode(msg, src, rng.randrange(256))
        except Exception:  # noqa: BLE001 - a value the wire cannot carry: send it as is
            return _encode(messages(t_ms)[0], src)

    return gen


_TYPE_LETTERS = {"char": "c", "float": "f", "double": "d", "int8_t": "b", "uint8_t": "B",
                 "uint8_t_mavlink_version": "B", "int16_t": "h", "uint16_t": "H",
                 "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q"}


# -- receivers ------------------------------------------------------------------------------

class _Wire:
    """A receiver's end of a link: bytes in, decoded messages out, as its endpoint does."""

    def __init__(self, system_id: int, component_id: int, name: str) -> None:
        self.near, self.far = memory_pipe()
        self.ep = MavEndpoint(self.near, system_id, component_id, name=name)

    def decode(self, data: bytes) -> list[Any]:
        self.far.write(data)
        return self.ep.poll()

    def sent(self) -> list[Any]:
        """What the receiver sent back since the last call, decoded (its own encodings)."""
        out = []
        mav = M.MAVLink(None)
        mav.robust_parsing = True
        data = self.far.recv()
        while data:
            out.extend(m for m in mav.parse_buffer(data) or () if m.get_type() != "BAD_DATA")
            data = self.far.recv()
        return out


def _shim_setup(personality: str, kind: str = "fixedwing") -> Callable[[], Callable[[Any], bool]]:
    def setup() -> Callable[[Any], bool]:
        from sitl.autopilot.routing import Router
        from sitl.autopilot.shim import AutopilotShim, ShimConfig

        shim = AutopilotShim(ShimConfig(personality=personality, kind=kind,  # type: ignore[arg-type]
                                        start="airborne"))
        router = Router(shim.pers.name if shim.is_plane else "ardupilot", 1)
        wire = _Wire(1, 1, f"fuzz/{kind}/{personality}")
        if shim.is_plane:
            # In the companion's mode: attitude targets act. PX4 takes OFFBOARD only after
            # a second of setpoints; the shim's clock is moved on by hand for it.
            q = [1.0, 0.0, 0.0, 0.0]
            for _ in range(30):
                shim.handle(M.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0, 0, 0, .6))
                shim.step_index += 2
            mode = (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1,
                                                   6 if personality == "px4" else 15,
                                                   0, 0, 0, 0, 0))
            shim.handle(mode)

        def feed(data: Any) -> bool:
            rejected = shim.rx_rejected
            took = 0
            for msg in wire.decode(data):
                local, _ = router.route(msg, 0, 2)
                if local:
                    # The handler itself, not handle(): its guard would hide a fault
                    # (tests/test_mavlink_totality.py shows the guard).
                    for reply in shim._handle(msg, 0):
                        wire.ep.send(reply)
                    took += 1
            # What the shim sends next from the state the input left (no physics step).
            wire.ep.send_batch(shim.outgoing(0, 0))
            wire.far.recv()
            return took > 0 and shim.rx_rejected == rejected

        return feed

    return setup


def _companion_setup(personality: str) -> Callable[[], Callable[[Any], bool]]:
    def setup() -> Callable[[Any], bool]:
        from companion.flight import rectangle_mission
        from companion.vehicle import load_vehicle_config
        from sitl.autopilot.shim import ShimConfig
        from sitl.missions.single_aircraft import build_flight

        vehicle = load_vehicle_config()
        flight = build_flight(rectangle_mission(), vehicle,
                              shim_config=ShimConfig(personality=personality))  # type: ignore[arg-type]
        flight.fleet.run(4.0)
        comp, link = flight.companion, flight.companion.link
        if not link.may_send:
            raise RuntimeError(f"fuzz set-up: the {personality} companion did not engage")
        ep = flight.member.companion_ep
        out = flight.member.shim_ep  # the shim's end: what the companion sent
        comp.fix_source = None  # the fixes are the mesh side's path (sitl/fuzz/mesh.py)
        # What puts a released link back in control: the autopilot in the offboard mode,
        # armed, flying and healthy, and the companion told again (the controller and the
        # target path are what a fuzzed HEARTBEAT would otherwise switch off for good).
        offboard = 15 if personality == "ardupilot" else 6 << 16
        autopilot = (M.MAV_AUTOPILOT_ARDUPILOTMEGA if personality == "ardupilot"
                     else M.MAV_AUTOPILOT_PX4)
        back = b"".join(_encode(m, _AUTOPILOT, i) for i, m in enumerate((
            M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, autopilot, 0x81 | 0x08,
                                        offboard, M.MAV_STATE_ACTIVE, 3),
            M.MAVLink_sys_status_message(0x2F, 0x2F, 0x2F, 100, 22200, 5000, 80, 0, 0, 0, 0,
                                         0, 0),
            M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR))))
        count = [0]

        def feed(data: Any) -> bool:
            count[0] += 1
            if not link.may_send and count[0] % 200 == 0:
                out.transport.write(back)
                comp.process(ep.poll())
                link.engage()
            rejected, faults = link.rx_rejected, link.rx_faults
            out.transport.write(data)
            msgs = ep.poll()
            comp.process(msgs)
            for m in out.poll():
                _check_sent(m)
            if link.rx_faults != faults:  # guarded in flight, a crash of the path here
                raise AssertionError(f"the link failed on a message: {link.rx_drops.summary()}")
            return bool(msgs) and link.rx_rejected == rejected

        return feed

    return setup


def _check_sent(m: Any) -> None:
    """What a companion sends its autopilot must be finite: a NaN target is a crash of the
    path (the autopilot would fly it)."""
    mtype = m.get_type()
    if mtype == "SET_ATTITUDE_TARGET":
        vals = [*m.q, m.thrust]
    elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
        vals = [m.x, m.y, m.z]
    elif mtype == "VISION_POSITION_ESTIMATE":
        vals = [m.x, m.y, m.z, m.roll, m.pitch, m.yaw]
    elif mtype == "ODOMETRY":
        vals = [m.x, m.y, m.z, *m.q, m.vx, m.vy, m.vz]
    else:
        return
    if not all(math.isfinite(v) for v in vals):
        raise AssertionError(f"the companion sent a non-finite {mtype}: {vals}")


def _preflight_setup(personality: str) -> Callable[[], Callable[[Any], bool]]:
    """``albatross preflight``'s reading of the autopilot: its PARAM_VALUE / AUTOPILOT_VERSION
    intake beside the link's, and the judgement of what was read against the kit."""

    def setup() -> Callable[[Any], bool]:
        from albatross.clock import SimClock
        from companion.autopilots import select_profile
        from companion.link import AutopilotLink
        from companion.param_file import load_kit
        from companion.preflight import _MavlinkRun, compare_params

        wire = _Wire(1, 191, f"fuzz/preflight/{personality}")
        clock = SimClock()
        link = AutopilotLink(wire.ep, clock, target_system=1, autopilot=personality)
        profile = select_profile(personality)
        assert profile is not None
        run = _MavlinkRun(wire.ep, clock, link, profile, 1, 0.0, lambda text: None)
        kit = load_kit(personality)

        def feed(data: Any) -> bool:
            rejected, before = link.rx_rejected, len(run.params)
            msgs = wire.decode(data)
            for msg in msgs:
                run._take(msg, clock.now())
                link._handle(msg)  # not handle(): its guard would hide a fault
            if len(run.params) != before or not msgs:
                compare_params(kit, run.params)
            run.too_old()
            run.version_text()
            if len(run.params) > 4096:  # a preflight reads the kit's few hundred names
                run.params.clear()
            wire.sent()
            clock.advance(0.01)
            return bool(msgs) and link.rx_rejected == rejected

        return feed

    return setup


def targets() -> list[Target]:
    """The MAVLink side's receive paths."""
    shim_peers = (_COMPANION, _GCS)
    comp_peers = (_AUTOPILOT,)
    out = []
    for pers in ("ardupilot", "px4"):
        out.append(Target(f"shim.{pers}.handle", _shim_setup(pers), shim_seeds,
                          _structured(_shim_messages, shim_peers, [10_000]),
                          reset_every=20_000))
    out.append(Target("shim.arducopter.handle", _shim_setup("ardupilot", "multirotor"),
                      shim_seeds, _structured(_shim_messages, shim_peers, [10_000]),
                      reset_every=20_000))
    for pers in ("ardupilot", "px4"):
        out.append(Target(f"companion.{pers}.process", _companion_setup(pers),
                          companion_seeds,
                          _structured(_companion_messages, comp_peers, [10_000],
                                      _attitude_in_range),
                          reset_every=20_000))
    for pers in ("ardupilot", "px4"):
        out.append(Target(f"preflight.{pers}.params", _preflight_setup(pers), companion_seeds,
                          _structured(_companion_messages, comp_peers, [10_000]),
                          reset_every=20_000))
    return out
