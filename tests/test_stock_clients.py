"""Stock MAVLink clients against the SITL autopilot personalities.

MAVSDK-Python 4.x (the native binding; its wheel bundles the MAVSDK C library) and MAVProxy
are clients nobody here wrote. Each test starts ``albatross sitl --personality X`` as its
own process, in real time sped up, and drives it the way an operator would. What the
clients send was read in their source (MAVSDK ``cpp/src/mavsdk/plugins/action/action_impl.cpp``,
``core/flight_mode.cpp``; MAVProxy ``modules/mavproxy_mode.py``) and logged against a fake
autopilot; what ArduPlane and PX4 answer is in docs/autopilots.md and the shim's sources.

* One MAVLink endpoint per client. A pymavlink ``udpin`` link answers only the last address
  it heard from, and a real autopilot gives each client its own serial port or UDP output.
  So the shim sends to each client (``--mavlink udpout:``) and the client listens.
* The ground start has no GNSS. The autopilot has no position until it is told one, and
  without a position ArduPlane will not arm and PX4 will not take off. The test tells it,
  as the companion would: the shim's SITL truth fixes (``--fix-feed``, truth plus noise)
  go to the autopilot through MAVSDK's Mocap plugin as VISION_POSITION_ESTIMATE, after
  the external-vision parameters are set with MAVSDK's Param plugin (ArduPilot
  VISO_TYPE and EK3_SRC1_POSXY/VELXY = ExternalNav, PX4 EKF2_EV_CTRL, whose default 0
  ignores vision) and the EKF origin with SET_GPS_GLOBAL_ORIGIN.
* The tests take the same actions on both personalities, and the real autopilots answer
  some of them differently. ArduPlane refuses MAVSDK's ``action.takeoff()``: MAVSDK first
  switches to GUIDED, then sends MAV_CMD_NAV_TAKEOFF, which ArduPlane takes only for a
  QuadPlane (FAILED). It has no handler for ``action.land()``'s MAV_CMD_NAV_LAND
  (UNSUPPORTED). A fixed-wing ArduPlane takes off in TAKEOFF mode and lands through its
  landing sequence (DO_LAND_START). MAVSDK has no call for either, so its MavlinkDirect
  plugin sends those commands. PX4 takes all four actions as they are.
* MAVSDK reads ``in_air`` only from EXTENDED_SYS_STATE, which it asks for at 1 Hz when an
  Action plugin exists (ArduPlane sends it only when asked). Its Python FlightMode has
  no FBWA, FBWB or GUIDED: ArduPlane's GUIDED shows as UNKNOWN.
* MAVProxy on PX4: in MAVProxy 1.8.75 with pymavlink 2.4.50, ``mode POSCTL`` and its
  siblings fail ("required argument is not a float"), because the PX4 mode map holds
  (base, main, sub) tuples. ``long DO_SET_MODE 1 <main> <sub>`` is the working way.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import math
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mavsdk.asyncio import (
    Autopilot,
    ComponentType,
    Configuration,
    Mavsdk,
    System,
)
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.action import ActionError, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mocap import (
    AngleBody,
    Covariance,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.plugins.telemetry import FlightMode
from sitl_procs import ENV, EXE, free_udp_ports

from companion.fixes import decode_fix
from sitl.autopilot.fixedwing import FixedWingConfig
from sitl.autopilot.geodesy import LocalFrame

pytestmark = pytest.mark.sitl

#: Simulated seconds per wall second: a takeoff, return and landing fit in about a minute.
SPEEDUP = 6.0
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_LAND_START = 189
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_RESULT_ACCEPTED = 0


@dataclass(frozen=True)
class Expect:
    """What each personality is and how an operator flies it with stock clients."""

    autopilot: Autopilot
    version_major: int
    version_min_minor: int
    float_param: str  #: a REAL32 parameter and its default
    float_default: float
    int_param: str  #: an integer parameter and its default
    int_default: int
    takeoff_alt_param: str
    rtl_alt_param: str
    #: the integer parameters that make the EKF fuse external vision
    vision_params: dict[str, int]
    disarm_refused: ActionResult  #: MAVSDK's result for a disarm in flight
    #: MAVProxy: the mode an airborne start is in, the pilot's take-over command and
    #: the mode that shows, the return command and its mode.
    mp_loiter: str
    mp_takeover: str
    mp_takeover_mode: str
    takeover_custom_mode: int  #: its HEARTBEAT.custom_mode (the truth log's mode column)
    mp_return: str
    mp_return_mode: str
    #: MAVProxy's text for a disarm refused in flight.
    mp_disarm_refused: str


EXPECT = {
    "ardupilot": Expect(
        autopilot=Autopilot.ARDUPILOT, version_major=4, version_min_minor=5,
        float_param="TKOFF_ALT", float_default=50.0, int_param="SYSID_MYGCS", int_default=255,
        takeoff_alt_param="TKOFF_ALT", rtl_alt_param="RTL_ALTITUDE",
        # ardupilot.org/dev/docs/mavlink-nongps-position-estimation.html (a real one
        # needs a reboot after VISO_TYPE; the shim takes it at once)
        vision_params={"VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_VELXY": 6},
        disarm_refused=ActionResult.FAILED,
        mp_loiter="LOITER", mp_takeover="mode FBWA", mp_takeover_mode="FBWA",
        takeover_custom_mode=5,
        mp_return="rtl", mp_return_mode="RTL",
        mp_disarm_refused="COMPONENT_ARM_DISARM: FAILED"),
    "px4": Expect(
        autopilot=Autopilot.PX4, version_major=1, version_min_minor=15,
        # COM_OBL_RC_ACT as the airframe's parameter file sets it (deploy/px4/albatross.params:
        # Return; PX4's own default is 0).
        float_param="COM_OF_LOSS_T", float_default=1.0, int_param="COM_OBL_RC_ACT",
        int_default=3, takeoff_alt_param="MIS_TAKEOFF_ALT", rtl_alt_param="RTL_RETURN_ALT",
        vision_params={"EKF2_EV_CTRL": 1},  # bit 0: horizontal position
        disarm_refused=ActionResult.COMMAND_DENIED,
        mp_loiter="LOITER", mp_takeover="long DO_SET_MODE 1 3 0", mp_takeover_mode="POSCTL",
        takeover_custom_mode=3 << 16,
        mp_return="long DO_SET_MODE 1 4 5", mp_return_mode="RTL",
        mp_disarm_refused="COMPONENT_ARM_DISARM: TEMPORARILY_REJECTED"),
}


# -- the SITL process ----------------------------------------------------------------------------


def _sitl_help() -> str:
    out = subprocess.run(EXE + ["sitl", "--help"], env=ENV, capture_output=True, text=True,
                         timeout=60)
    return out.stdout


class Sitl:
    """``albatross sitl`` as a subprocess: one personality, real time sped up."""

    def __init__(self, tmp_path: Path, personality: str, ports: list[int], *,
                 start: str = "ground", fix_port: int | None = None,
                 duration_s: float = 600.0, speedup: float = SPEEDUP) -> None:
        help_text = _sitl_help()
        if "--personality" not in help_text:
            pytest.skip("albatross sitl has no --personality yet")
        self.truth_path = tmp_path / f"truth_{personality}.csv"
        cmd = EXE + ["sitl", "--personality", personality, "--realtime",
                     "--duration", str(duration_s), "--truth-log", str(self.truth_path)]
        if "--speedup" in help_text:
            cmd += ["--speedup", str(speedup)]
        if start == "airborne":
            cmd += ["--airborne"]
        for p in ports:
            cmd += ["--mavlink", f"udpout:127.0.0.1:{p}"]
        if fix_port is not None:
            cmd += ["--fix-feed", f"127.0.0.1:{fix_port}", "--fix-sigma", "1.0"]
        self.speedup = speedup if "--speedup" in help_text else 1.0
        self.proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith("sitl "):
                return
        self.stop()
        raise AssertionError(f"sitl did not start: {self.proc.stderr.read()[-3000:]}")

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)

    def sim_s(self, seconds: float) -> float:
        """Wall seconds that ``seconds`` of simulated time take."""
        return seconds / self.speedup

    def stop(self) -> str:
        """Stop it (SIGTERM: it closes the truth log); its stderr, once."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr is None or self.proc.stderr.closed:
            return ""
        err = self.proc.stderr.read()
        self.proc.stderr.close()
        return err

    def truth(self) -> list[dict[str, str]]:
        with open(self.truth_path) as f:
            return list(csv.DictReader(f))


# -- MAVSDK helpers ------------------------------------------------------------------------------
async def wait_value(subscribe: Callable[[], AsyncIterator[Any]], ok: Callable[[Any], bool],
                     timeout_s: float, what: str,
                     context: Callable[[], str] = lambda: "") -> Any:
    """The first value of a MAVSDK subscription for which ``ok`` holds."""
    agen = subscribe()
    last: Any = "nothing"
    try:
        async with asyncio.timeout(timeout_s):
            async for v in agen:
                last = v
                if ok(v):
                    return v
    except TimeoutError:
        pass
    finally:
        await agen.aclose()
    raise AssertionError(f"{what}: not within {timeout_s:.1f} s (last: {last!r}) {context()}")


async def retry(call: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """A MAVSDK getter that raises until the autopilot has answered (e.g. the version)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return await call()
        except Exception as exc:  # noqa: BLE001 - MAVSDK's per-plugin errors
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: {exc}") from exc
            await asyncio.sleep(0.2)


async def command_long(md: MavlinkDirectAsync, command: int, *params: float) -> int:
    """Send a COMMAND_LONG through MavlinkDirect; its COMMAND_ACK result."""
    p = list(params) + [0.0] * (7 - len(params))
    fields = {"target_system": 1, "target_component": 1, "command": command,
              "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
    ack = await md.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(fields)))
    return int(json.loads(ack.fields_json)["result"])


class ExternalNav:
    """The shim's truth fixes relayed to the autopilot as VISION_POSITION_ESTIMATE (MAVSDK
    Mocap), local NED from the EKF origin, which the test sets at the simulation's frame
    origin (so sim ENU east/north are the NED east/north)."""

    def __init__(self, port: int, mocap: MocapAsync) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mocap = mocap
        self.sent = 0
        self.last_xy: tuple[float, float] | None = None
        self.task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self.task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            data = await loop.sock_recv(self.sock, 2048)
            fix = decode_fix(data)
            self.last_xy = (fix.x, fix.y)
            # Covariance NaN: unknown, the autopilot uses its own default.
            await self.mocap.set_vision_position_estimate(VisionPositionEstimate(
                int(time.monotonic() * 1e6), PositionBody(fix.y, fix.x, 0.0),
                AngleBody(0.0, 0.0, 0.0), Covariance([math.nan])))
            self.sent += 1

    async def close(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        self.sock.close()


async def connect(port: int) -> tuple[Mavsdk, System, float]:
    """A MAVSDK ground station listening on ``port``; the system and the discovery time."""
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    t0 = time.monotonic()
    await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await sdk.first_autopilot(timeout_s=10.0)
    if system is None:
        sdk.destroy()
        raise AssertionError("MAVSDK found no autopilot in 10 s")
    return sdk, system, time.monotonic() - t0


def _origin() -> tuple[float, float]:
    cfg = FixedWingConfig()
    return cfg.origin_lat_deg, cfg.origin_lon_deg


def _enu(lat: float, lon: float) -> tuple[float, float]:
    lat0, lon0 = _origin()
    return LocalFrame(lat0, lon0).to_enu(math.radians(lat), math.radians(lon))


# -- MAVSDK in real time: discovery and the first telemetry ---------------------------------------
async def _first_telemetry(personality: str, port: int) -> dict[str, float]:
    """Seconds from adding the connection to discovery and to each first value."""
    sdk, system, discovery_s = await connect(port)
    t0 = time.monotonic() - discovery_s
    try:
        assert await system.autopilot_type() == EXPECT[personality].autopilot
        tel, info = TelemetryAsync(system), InfoAsync(system)
        ActionAsync(system)  # its plugin asks for EXTENDED_SYS_STATE, as any MAVSDK app's does
        firsts = {"discovery": discovery_s}

        async def first(name: str, subscribe: Callable[[], AsyncIterator[Any]]) -> None:
            await wait_value(subscribe, lambda v: True, 5.0, name)
            firsts[name] = time.monotonic() - t0

        async def version() -> None:
            await retry(info.get_version, 5.0, "version")
            firsts["version"] = time.monotonic() - t0

        await asyncio.gather(
            first("position", tel.subscribe_position), first("in_air", tel.subscribe_in_air),
            first("armed", tel.subscribe_armed), first("flight_mode", tel.subscribe_flight_mode),
            first("attitude", tel.subscribe_attitude_euler), version())
        assert await wait_value(tel.subscribe_in_air, lambda v: True, 3, "in_air") is True
        assert await wait_value(tel.subscribe_armed, lambda v: True, 3, "armed") is True
        assert await wait_value(tel.subscribe_flight_mode, lambda v: True, 3,
                                "mode") == FlightMode.HOLD  # LOITER / AUTO.LOITER
        return firsts
    finally:
        sdk.destroy()


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.timeout(120)
def test_mavsdk_discovers_within_2s_and_gets_the_first_telemetry_in_real_time(
        tmp_path: Path, personality: str) -> None:
    (port,) = free_udp_ports(1)
    sitl = Sitl(tmp_path, personality, [port], start="airborne", speedup=1.0)
    try:
        firsts = asyncio.run(_first_telemetry(personality, port))
    finally:
        sitl.stop()
    print(personality, {k: round(v, 2) for k, v in firsts.items()})
    assert firsts["discovery"] < 2.0
    # ArduPlane's SR groups send at 1 Hz, and EXTENDED_SYS_STATE at the 1 Hz MAVSDK asked for.
    assert max(firsts.values()) < 3.0, firsts


# -- MAVSDK: discovery, telemetry, parameters, arm, takeoff, return, land -----------------------
async def _fly_with_mavsdk(sitl: Sitl, personality: str, port: int, nav_port: int) -> dict:
    e = EXPECT[personality]
    report: dict[str, Any] = {}
    sdk, system, discovery_s = await connect(port)
    nav: ExternalNav | None = None
    try:
        report["discovery_s"] = discovery_s
        assert discovery_s < 2.0, f"discovery took {discovery_s:.2f} s"
        assert await system.autopilot_type() == e.autopilot
        tel, act, info = TelemetryAsync(system), ActionAsync(system), InfoAsync(system)
        par, mocap, md = ParamAsync(system), MocapAsync(system), MavlinkDirectAsync(system)

        # What any ground station shows first.
        version = await retry(info.get_version, 5.0, "AUTOPILOT_VERSION")
        assert version.flight_sw_major == e.version_major
        assert version.flight_sw_minor >= e.version_min_minor
        report["version"] = (version.flight_sw_major, version.flight_sw_minor,
                             version.flight_sw_patch)
        assert await wait_value(tel.subscribe_armed, lambda a: True, 5, "armed") is False
        # in_air comes only from EXTENDED_SYS_STATE, which MAVSDK's Action plugin asked for.
        assert await wait_value(tel.subscribe_in_air, lambda a: True, 5, "in_air") is False
        report["ground_mode"] = await wait_value(tel.subscribe_flight_mode, lambda m: True, 5,
                                                 "flight mode")

        # Parameters: read one of each type, then set what this flight needs.
        assert await par.get_param_float(e.float_param) == pytest.approx(e.float_default)
        assert await par.get_param_int(e.int_param) == e.int_default
        await par.set_param_float(e.takeoff_alt_param, 30.0)
        await par.set_param_float(e.rtl_alt_param, 40.0)
        for name, value in e.vision_params.items():
            await par.set_param_int(name, value)
        assert await par.get_param_float(e.takeoff_alt_param) == pytest.approx(30.0)
        for name, value in e.vision_params.items():
            assert await par.get_param_int(name) == value

        # Tell the autopilot where it is: the EKF origin, then vision fixes.
        lat0, lon0 = _origin()
        origin = MavlinkMessage("SET_GPS_GLOBAL_ORIGIN", 0, 0, 1, 0, json.dumps(
            {"target_system": 1, "latitude": int(lat0 * 1e7), "longitude": int(lon0 * 1e7),
             "altitude": 0, "time_usec": 0}))
        await md.send_message(origin)
        nav = ExternalNav(nav_port, mocap)
        nav.start()
        pos = await wait_value(tel.subscribe_position, lambda p: True, sitl.sim_s(10) + 3,
                               "GLOBAL_POSITION_INT", lambda: f"{nav.sent} fixes relayed")
        assert nav.last_xy is not None
        ex, ey = _enu(pos.latitude_deg, pos.longitude_deg)
        assert math.hypot(ex - nav.last_xy[0], ey - nav.last_xy[1]) < 15.0
        report["first_position_enu"] = (ex, ey)

        # Arm on the ground (an operator's command; never in flight).
        await act.arm()
        await wait_value(tel.subscribe_armed, bool, 3, "armed after arm()")

        # Take off.
        if personality == "ardupilot":
            with pytest.raises(ActionError) as refused:
                await act.takeoff()
            assert refused.value.result == ActionResult.FAILED
            # MAVSDK left it in GUIDED (UNKNOWN in MAVSDK-Python's enum), on the ground.
            await wait_value(tel.subscribe_flight_mode, lambda m: m == FlightMode.UNKNOWN, 3,
                             "GUIDED after the refused takeoff")
            assert await wait_value(tel.subscribe_in_air, lambda a: True, 3, "in_air") is False
            result = await command_long(md, MAV_CMD_DO_SET_MODE,
                                        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 13)  # TAKEOFF
            assert result == MAV_RESULT_ACCEPTED
        else:
            await act.takeoff()
        await wait_value(tel.subscribe_flight_mode, lambda m: m == FlightMode.TAKEOFF, 3,
                         "TAKEOFF mode")
        await wait_value(tel.subscribe_in_air, bool, sitl.sim_s(10) + 3, "in_air after takeoff")
        climbed = await wait_value(tel.subscribe_position, lambda p: p.relative_altitude_m > 20,
                                   sitl.sim_s(60) + 5, "climb above 20 m")
        report["climbed_m"] = climbed.relative_altitude_m
        # A disarm in flight is refused (ArduPlane FAILED, PX4 TEMPORARILY_REJECTED).
        with pytest.raises(ActionError) as no_disarm:
            await act.disarm()
        assert no_disarm.value.result == e.disarm_refused

        # Return.
        await act.return_to_launch()
        await wait_value(tel.subscribe_flight_mode,
                         lambda m: m == FlightMode.RETURN_TO_LAUNCH, 3, "RTL mode")
        await asyncio.sleep(sitl.sim_s(10))
        assert await wait_value(tel.subscribe_in_air, lambda a: True, 3, "in_air") is True

        # Land.
        if personality == "ardupilot":
            with pytest.raises(ActionError) as unsupported:
                await act.land()
            assert unsupported.value.result == ActionResult.UNSUPPORTED
            assert await command_long(md, MAV_CMD_DO_LAND_START) == MAV_RESULT_ACCEPTED
            await wait_value(tel.subscribe_flight_mode, lambda m: m == FlightMode.MISSION, 3,
                             "AUTO (landing sequence)")
        else:
            await act.land()
            await wait_value(tel.subscribe_flight_mode, lambda m: m == FlightMode.LAND, 3,
                             "LAND mode")
        await wait_value(tel.subscribe_in_air, lambda a: not a, sitl.sim_s(240) + 5,
                         "on the ground")
        # Both disarm by themselves once landed (LAND_DISARMDELAY / COM_DISARM_LAND).
        await wait_value(tel.subscribe_armed, lambda a: not a, sitl.sim_s(30) + 3,
                         "disarmed after landing")
        report["fixes_sent"] = nav.sent
        return report
    finally:
        if nav is not None:
            await nav.close()
        sdk.destroy()


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.timeout(240)
def test_mavsdk_discovers_reads_arms_takes_off_returns_and_lands(tmp_path: Path,
                                                                  personality: str) -> None:
    port, nav_port = free_udp_ports(2)
    sitl = Sitl(tmp_path, personality, [port], fix_port=nav_port)
    try:
        report = asyncio.run(_fly_with_mavsdk(sitl, personality, port, nav_port))
    except BaseException:
        print("sitl stderr:", sitl.stop()[-3000:])
        raise
    finally:
        sitl.stop()
    print(personality, report)
    rows = sitl.truth()
    z = [float(r["z"]) for r in rows]
    assert max(z) > 20.0
    assert z[-1] < 1.0 and float(rows[-1]["speed"]) < 2.0
    assert rows[-1]["armed"] == "0" and rows[-1]["landed"] == "1"
    # The autopilot flew on what it was told: its estimate stayed near the truth.
    err = [math.hypot(float(r["x"]) - float(r["est_x"]), float(r["y"]) - float(r["est_y"]))
           for r in rows if r["est_x"] != "nan"]
    assert err and max(err) < 20.0


# -- MAVProxy: sees the mode, the pilot takes over, returns; a disarm in flight is refused -----
class MavProxy:
    """MAVProxy as an operator runs it, with its commands typed on stdin."""

    def __init__(self, tmp_path: Path, port: int) -> None:
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        cmd = ([sys.executable, exe] if exe else [sys.executable, "-m", "MAVProxy.mavproxy"])
        env = dict(ENV, HOME=str(tmp_path))  # no ~/.mavinit.scr of the machine's user
        self.proc = subprocess.Popen(
            cmd + [f"--master=udpin:127.0.0.1:{port}", "--no-state",
                   f"--state-basedir={tmp_path}"],
            cwd=tmp_path, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.out: list[str] = []
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.out.append(line)
            self._lines.put(line)

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; its output:\n"
                             + "".join(self.out[-40:]))

    def close(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self.send("exit")
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.timeout(180)
def test_mavproxy_sees_the_mode_takes_over_and_cannot_disarm_in_flight(
        tmp_path: Path, personality: str) -> None:
    e = EXPECT[personality]
    (port,) = free_udp_ports(1)
    sitl = Sitl(tmp_path, personality, [port], start="airborne")
    mp = MavProxy(tmp_path, port)
    try:
        mp.expect("Detected vehicle 1:1", 20)
        mp.expect(f"Mode {e.mp_loiter}", 10)
        # The pilot takes over: the mode change that releases the companion.
        mp.send(e.mp_takeover)
        mp.expect("DO_SET_MODE: ACCEPTED", 5)
        mp.expect(f"Mode {e.mp_takeover_mode}", 5)
        # Disarm in flight: refused by both autopilots unless forced.
        mp.send("disarm")
        mp.expect(e.mp_disarm_refused, 5)
        mp.send(e.mp_return)
        mp.expect(f"Mode {e.mp_return_mode}", 5)
        time.sleep(sitl.sim_s(2))
    finally:
        sitl.stop()  # first: MAVProxy takes seconds to unload its modules
        mp.close()
    rows = sitl.truth()
    modes = [int(float(r["mode"])) for r in rows]
    assert e.takeover_custom_mode in modes, sorted(set(modes))
    # From the take-over to the end, armed and flying: the disarm was refused.
    after = rows[modes.index(e.takeover_custom_mode):]
    assert all(r["armed"] == "1" and r["landed"] == "0" for r in after)
    assert min(float(r["z"]) for r in after) > 20.0
