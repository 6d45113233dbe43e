"""``albatross preflight``: is this companion computer ready to fly? (docs/deploy.md)

It checks, on the real links, what the companion will rely on once it flies:

* the **autopilot link**: a HEARTBEAT within the timeout, the autopilot's kind (its
  profile, :mod:`companion.autopilots`) and version; the companion speaks as it will, with
  the autopilot's system id and component 191;
* the **parameters** of the deployment kit (``deploy/ardupilot/albatross.parm``,
  ``deploy/px4/albatross.params``), each read back by name and compared;
* the **telemetry streams**, asked for exactly as the companion asks
  (:class:`~companion.link.AutopilotLink`) and measured over a few seconds;
* **time sync**: the TIMESYNC round trip and clock offset the link works out;
* with ``--vehicle-config``, that the autopilot's roll limit lets the course loop bank as
  far as the config says;
* with ``--camera``, that the source opens and yields a frame in the config's pinhole, and
  that the detector loads and runs on that frame;
* with ``--bus``, that the mesh opens and the ground station's status reaches this vehicle;
* with ``--epoch``, that the mission epoch leaves the mesh's times in range for the day.

Each check gives :class:`CheckResult` rows: GO, NO-GO (with the fix, e.g. ``param set
SERIAL2_BAUD 921``) or SKIPPED ("not asked" when its option is absent; "not run" when a
check it needs failed). The verdict is go only when some check ran and none is NO-GO.

The judgements are pure functions of what was read (:func:`compare_params`,
:func:`judge_streams`, :func:`judge_timesync`, :func:`judge_bank_limit`,
:func:`judge_station`, :func:`read_station_status`); :class:`Preflight` does the I/O and
:func:`render` prints the table. Nothing here imports the simulator or the ground station:
the station's status is read by its documented key and fields (a test holds them to
``groundstation.local_wire``).
"""

from __future__ import annotations

import enum
import logging
import math
import struct
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from companion.autopilots import PX4_FW, AutopilotProfile, StreamRequest
from companion.detector_config import TRAINED_FRAME_WIDTH
from companion.mavio import mavlink2 as M
from companion.param_file import INT_TYPES, ParamFile, load_kit, load_param_file

__all__ = ["Status", "CheckResult", "Report", "PreflightOptions", "Preflight",
           "compare_params", "judge_streams", "judge_timesync", "judge_bank_limit",
           "read_station_status", "judge_station", "judge_epoch", "render", "STATION_STATUS_KEY",
           "MIN_VERSIONS", "MAX_RTT_S", "Progress"]

log = logging.getLogger(__name__)

#: Where the ground station publishes its status for operators, twice a second
#: (``groundstation.local_wire.STATUS_KEY``; a test keeps the two equal).
STATION_STATUS_KEY = "albatross/operator/status"
#: The station status's version this reads (``groundstation.local_wire.OPERATOR_VERSION``).
STATION_STATUS_VERSION = 1
#: The oldest firmware the companion flies with (docs/autopilots.md).
MIN_VERSIONS = {"ardupilot": (4, 5), "px4": (1, 15)}
#: A TIMESYNC round trip above this is no companion link (the link drops samples above
#: 1 s; a wired UART at 921600 baud answers in milliseconds, a radio in hundreds).
MAX_RTT_S = 0.25
#: A stream passes at this share of the rate asked for (the autopilot's scheduler and the
#: measuring window's ends cost a little).
RATE_SHARE = 0.8
#: Streams that only feed the operator's display: measured and shown, never a no-go
#: (GLOBAL_POSITION_INT is the autopilot's estimate, none before a position exists).
DISPLAY_ONLY = frozenset({"GLOBAL_POSITION_INT"})
PARAM_RETRY_S = 0.5
PARAM_TRIES = 4
#: After the first HEARTBEAT: how long the stream requests may take before measuring, the
#: measuring window, and the whole MAVLink phase at most.
STREAM_SETTLE_S = 3.0
STREAM_WINDOW_S = 2.5
MAVLINK_PHASE_S = 10.0
CAMERA_WAIT_S = 5.0
#: The latest mesh time a message may carry (``companion.wire.Time``: at most 1e7 s, 115
#: days after the mission epoch); an epoch must leave a day's flying below it.
MAX_MESH_TIME_S = 1.0e7
#: MAV_PARAM_TYPE REAL32.
_REAL32 = 9


class Status(enum.Enum):
    GO = "go"
    NO_GO = "no-go"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class CheckResult:
    """One row of the table: what was checked, how it came out, what was seen, the fix."""

    name: str
    status: Status
    detail: str
    fix: str = ""


def go(name: str, detail: str) -> CheckResult:
    return CheckResult(name, Status.GO, detail)


def no_go(name: str, detail: str, fix: str) -> CheckResult:
    return CheckResult(name, Status.NO_GO, detail, fix)


def skipped(name: str, why: str) -> CheckResult:
    return CheckResult(name, Status.SKIPPED, why)


@dataclass
class Report:
    """Every row, and the verdict."""

    results: list[CheckResult] = field(default_factory=list)

    @property
    def failed(self) -> list[CheckResult]:
        return [r for r in self.results if r.status is Status.NO_GO]

    @property
    def go(self) -> bool:
        """Go: some check ran, and none is NO-GO."""
        return not self.failed and any(r.status is Status.GO for r in self.results)

    @property
    def exit_code(self) -> int:
        return 0 if self.go else 1


# == the judgements (pure) ======================================================================
def fmt(v: float) -> str:
    """A parameter value as an operator types it: ``921``, ``0.5``."""
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def _same(read: float, want: float, ptype: int | None) -> bool:
    if ptype is not None and ptype in INT_TYPES:
        return float(read).is_integer() and int(read) == int(round(want))
    # REAL32 carries about 7 significant digits.
    return abs(read - want) <= max(1e-6, 1e-5 * abs(want))


def param_fix(name: str, value: float, reboot: bool) -> str:
    """The command that sets it (MAVProxy's, which QGroundControl's console and PX4's
    shell share) and, where the autopilot needs one, the reboot."""
    return f"param set {name} {fmt(value)}" + ("; reboot the autopilot" if reboot else "")


def compare_params(kit: ParamFile, read: Mapping[str, tuple[float, int]]) -> list[CheckResult]:
    """The kit's parameters against what the autopilot answered (``name -> (value,
    MAV_PARAM_TYPE)``; an unanswered one is absent). One row per parameter that differs or
    did not answer, then a summary row; integers must match exactly, floats to REAL32
    precision. An optional parameter that does not answer is no fault (the row says why)."""
    out: list[CheckResult] = []
    same, absent_ok = 0, []
    for p in kit.params.values():
        got = read.get(p.name)
        if got is None:
            if p.optional is not None:
                absent_ok.append(f"{p.name} absent ({p.optional})")
                continue
            out.append(no_go(f"param {p.name}", f"no answer; the kit sets {fmt(p.value)}",
                             "the autopilot has no such parameter: firmware older than "
                             "ArduPlane 4.5 / PX4 1.15, or another vehicle type"))
            continue
        value, ptype = got
        if _same(value, p.value, ptype if ptype is not None else p.ptype):
            same += 1
            continue
        out.append(no_go(f"param {p.name}", f"{fmt(value)}, kit {fmt(p.value)}",
                         param_fix(p.name, p.value, p.reboot)))
    n = len(kit.params)
    detail = f"{same} of {n} as {kit.path.name}" + "".join(f"; {a}" for a in absent_ok)
    if out:
        differ = f"{len(out)} differ" + ("s" if len(out) == 1 else "")
        out.append(no_go("parameters", f"{detail}; {differ}",
                         f"load {kit.path.name} (docs/deploy.md) or set the rows above"))
    else:
        out.append(go("parameters", detail))
    return out


def judge_streams(streams: Sequence[StreamRequest], states: Mapping[str, str],
                  rates: Mapping[str, float], autopilot: str) -> list[CheckResult]:
    """The companion's telemetry as it arrived: each stream it asks for at
    :data:`RATE_SHARE` of its rate or more (a refused one through its fallbacks). ``states``
    are the link's stream states (``StreamState.state``), ``rates`` the measured Hz."""
    fix = ("the link is too slow or the port busy: SERIAL2_BAUD 921, nothing else on "
           "TELEM2" if autopilot != "px4" else
           "MAV_1_MODE 2 (Onboard), SER_TEL2_BAUD 921600, MAV_1_RATE 0 (baud/20)")
    bad: list[CheckResult] = []

    def one(req: StreamRequest) -> str:
        state = states.get(req.name, "not asked")
        if state == "refused" and req.fallback:
            return (f"{req.name} refused (instead "
                    + ", ".join(one(f) for f in req.fallback) + ")")
        hz = rates.get(req.name, 0.0)
        shown = f"{req.name} {hz:.1f}/{req.hz:g} Hz"
        if req.name in DISPLAY_ONLY:
            return shown + " (display only)"
        if hz < RATE_SHARE * req.hz:
            why = {"refused": "refused", "gave_up": "not granted after 3 requests",
                   "pending": "request unanswered"}.get(state, "asked, too slow" if hz else
                                                        "asked, none arrived")
            bad.append(no_go(f"stream {req.name}", f"{hz:.1f} Hz, the companion asks "
                             f"{req.hz:g} Hz ({why})", fix))
        return shown

    summary = ", ".join(one(req) for req in streams)
    if bad:
        return [*bad, no_go("streams", summary, "see the stream rows above")]
    return [go("streams", summary)]


def judge_timesync(rtt_s: float | None, offset_s: float | None,
                   max_rtt_s: float = MAX_RTT_S) -> CheckResult:
    """The link's TIMESYNC estimate: an answer came, with a round trip a companion link
    has."""
    if rtt_s is None or offset_s is None:
        return no_go("time sync", "no TIMESYNC answer",
                     "the autopilot answers TIMESYNC on every MAVLink port: check the "
                     "companion's TX wire (a one-way link hears but is not heard)")
    detail = f"RTT {rtt_s * 1e3:.1f} ms, offset {offset_s:+.3f} s (autopilot boot clock)"
    if rtt_s > max_rtt_s:
        return no_go("time sync", detail + f": RTT above {max_rtt_s * 1e3:.0f} ms",
                     "the link is slow or congested: a wired UART at 921600 baud, not a radio")
    return go("time sync", detail)


def judge_bank_limit(bank_limit_deg: float, name: str, roll_limit_deg: float | None,
                     source: str) -> CheckResult:
    """The autopilot's roll limit must let the course loop bank as far as the vehicle
    config's ``lateral.bank_limit_deg``, or it clips the companion's targets."""
    label = "bank limit"
    if roll_limit_deg is None:
        return skipped(label, f"not run: {name} not read")
    detail = (f"{name} {fmt(roll_limit_deg)}°, {source} lateral.bank_limit_deg "
              f"{fmt(bank_limit_deg)}°")
    if roll_limit_deg + 1e-6 < bank_limit_deg:
        return no_go(label, detail + ": the autopilot clips the companion's bank",
                     param_fix(name, bank_limit_deg, False))
    return go(label, detail)


def read_station_status(payload: bytes) -> dict[str, Any] | None:
    """The fields of a station status (``groundstation.local_wire.StationStatus``, a
    MessagePack map) this needs, or None for anything else: ``t``, ``phase``,
    ``vehicles`` (node ids and names)."""
    try:
        doc = msgspec.msgpack.decode(payload)
    except msgspec.DecodeError:
        return None
    if not isinstance(doc, dict) or doc.get("version") != STATION_STATUS_VERSION:
        return None
    t, vehicles = doc.get("t"), doc.get("vehicles", [])
    if not isinstance(t, int | float) or not isinstance(vehicles, list):
        return None
    heard = {int(v["node_id"]): str(v.get("name", "")) for v in vehicles
             if isinstance(v, dict) and isinstance(v.get("node_id"), int)}
    return {"t": float(t), "phase": str(doc.get("phase", "")), "vehicles": heard}


def judge_station(status: dict[str, Any] | None, waited_s: float, node_id: int,
                  name: str | None) -> CheckResult:
    """The station's status reached this vehicle over the mesh (and whether it hears this
    vehicle: only while the companion runs, so never a no-go)."""
    if status is None:
        return no_go("ground station", f"no status within {waited_s:g} s",
                     "start `albatross groundstation` (albatross-groundstation.service) on the "
                     "base; check the radio and the Zenoh connect endpoints "
                     "(deploy/zenoh/*.json5)")
    heard = status["vehicles"]
    who = name or f"node {node_id}"
    us = (f"hears {who}" if node_id in heard
          else f"does not hear {who} yet (it will once the companion runs)")
    return go("ground station", f"status at t={status['t']:.1f} s, phase {status['phase'] or '?'}, "
              f"{len(heard)} vehicles heard; {us}")


def judge_epoch(epoch: float, now: float) -> CheckResult:
    """The mission epoch (``--epoch``, the same on every vehicle): mesh times count from it,
    so it must be past and leave the day's flying below :data:`MAX_MESH_TIME_S` (beyond,
    every receiver drops the messages as malformed)."""
    age = now - epoch
    detail = f"{epoch:.0f}: mesh time now {age:.0f} s"
    fix = ("set ALBATROSS_EPOCH (--epoch) to the mission's start, `date +%s`, the same on "
           "every vehicle")
    if age < 0:
        return no_go("mission epoch", detail + ": in the future (or this clock is behind)",
                     fix + "; check the clock (chronyc tracking)")
    if age > MAX_MESH_TIME_S - 86400.0:
        return no_go("mission epoch", detail + f", the mesh's times end at {MAX_MESH_TIME_S:g} s",
                     fix)
    return go("mission epoch", detail)


# == the I/O ======================================================================================
@dataclass(frozen=True)
class PreflightOptions:
    """What ``albatross preflight`` was asked (its ``--help`` says each)."""

    mavlink: str
    baud: int | None = None
    system_id: int | None = None
    autopilot: str | None = None
    vehicle: str | None = None
    vehicle_config: Path | None = None
    scenario: Path | None = None
    camera: str | None = None
    detector_backend: str = "auto"
    bus: str | None = None
    params: Path | None = None
    epoch: float | None = None
    timeout: float = 10.0
    signing_key: Path | None = None


class Progress:
    """What the check waits for: a spinner on a terminal, one line per stage otherwise."""

    def __init__(self, console: Any) -> None:
        self.console = console
        self._status: Any = None

    def __call__(self, text: str) -> None:
        if self.console.is_terminal:
            if self._status is None:
                self._status = self.console.status(text)
                self._status.start()
            else:
                self._status.update(text)
        else:
            print(f"preflight: {text}", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self._status is not None:
            self._status.stop()
            self._status = None


class Preflight:
    """Runs each check in turn (:meth:`run`); ``say`` shows what it waits for."""

    def __init__(self, opts: PreflightOptions, say: Callable[[str], None] | None = None) -> None:
        if opts.timeout <= 0:
            raise ValueError(f"--timeout {opts.timeout:g}: must be positive")
        self.opts = opts
        self.say = say or (lambda text: None)
        self.report = Report()
        #: this vehicle's mesh id (a name not in the fleet is a usage error, before any I/O)
        self.node_id = self._node_id()
        self.vehicle_config: Any = None
        #: the frame the camera gave (the detector runs on it)
        self.frame: Any = None

    def _add(self, *rows: CheckResult) -> None:
        self.report.results.extend(rows)

    def run(self) -> Report:
        self._vehicle_config()
        self._mavlink()
        self._camera_and_detector()
        self._bus()
        self._add(judge_epoch(self.opts.epoch, time.time()) if self.opts.epoch is not None
                  else skipped("mission epoch", "not asked (--epoch)"))
        return self.report

    # -- vehicle config -----------------------------------------------------------------------
    def _vehicle_config(self) -> None:
        from albatross.config import ConfigError
        from companion.vehicle import load_vehicle_config

        path = self.opts.vehicle_config
        if path is None:
            self._add(skipped("vehicle config", "not asked (--vehicle-config)"))
            return
        try:
            self.vehicle_config = load_vehicle_config(path)
        except (ConfigError, FileNotFoundError, OSError) as exc:
            self._add(no_go("vehicle config", str(exc), f"fix {path} (deploy/vehicle.example."
                            "toml has every section)"))
            return
        self._add(go("vehicle config", f"{path}: {self.vehicle_config.name}, autopilot "
                     f"{self.vehicle_config.link.autopilot}"))

    def _autopilot_setting(self) -> str:
        if self.opts.autopilot is not None:
            return self.opts.autopilot
        if self.vehicle_config is not None:
            return str(self.vehicle_config.link.autopilot)
        return "auto"

    # -- the autopilot ------------------------------------------------------------------------
    def _not_run(self, why: str, bank: bool) -> None:
        rows = [skipped(n, f"not run: {why}") for n in ("parameters", "streams", "time sync")]
        if bank:
            rows.append(skipped("bank limit", f"not run: {why}"))
        self._add(*rows)

    def _mavlink(self) -> None:
        from albatross.clock import WallClock
        from companion.mavio import (
            COMPANION_COMPONENT_ID,
            MavEndpoint,
            open_transport,
            parse_connection,
        )
        from companion.signing import Signing

        o = self.opts
        bank = self.vehicle_config is not None
        spec = parse_connection(o.mavlink, o.baud)
        label = spec.label
        try:
            transport = open_transport(o.mavlink, o.baud)
        except (ValueError, OSError) as exc:
            self._add(no_go("autopilot link", str(exc), _link_fix(spec.kind)))
            self._not_run("no autopilot link", bank)
            return
        # Silent until the HEARTBEAT names the autopilot's system id, which the companion
        # then speaks as (with component 191).
        signing = (Signing.from_key_file(o.signing_key, "preflight")
                   if o.signing_key is not None else None)
        endpoint = MavEndpoint(transport, 0, COMPANION_COMPONENT_ID, name="preflight",
                               signing=signing)
        clock = WallClock()
        try:
            self._with_link(endpoint, clock, label, spec.kind, bank)
        finally:
            endpoint.close()

    def _wait_heartbeat(self, endpoint: Any, clock: Any, label: str
                        ) -> tuple[Any, set[int]]:
        o = self.opts
        others: set[int] = set()
        self.say(f"waiting for the autopilot's HEARTBEAT on {label} ({o.timeout:g} s)")
        while clock.now() < o.timeout:
            for msg in endpoint.poll():
                if (msg.get_type() != "HEARTBEAT" or msg.get_srcComponent() != 1
                        or msg.autopilot == M.MAV_AUTOPILOT_INVALID
                        or msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER)):
                    continue
                if o.system_id is None or msg.get_srcSystem() == o.system_id:
                    return msg, others
                others.add(msg.get_srcSystem())
            endpoint.transport.wait(0.05)
        return None, others

    def _signing_row(self, endpoint: Any, hb: Any) -> None:
        from companion.signing import judge_link

        ok, detail, fix = judge_link(endpoint.signing, hb)
        self._add(go("MAVLink signing", detail) if ok else no_go("MAVLink signing", detail, fix))

    def _with_link(self, endpoint: Any, clock: Any, label: str, kind: str, bank: bool) -> None:
        from companion.link import AutopilotLink

        o = self.opts
        hb, others = self._wait_heartbeat(endpoint, clock, label)
        self._signing_row(endpoint, hb)
        if hb is None:
            why = f"no autopilot HEARTBEAT on {label} within {o.timeout:g} s"
            if others:
                why += (f" from system {o.system_id}; an autopilot answers as system "
                        f"{', '.join(str(s) for s in sorted(others))}")
                fix = "give that --system-id, or set SYSID_THISMAV / MAV_SYS_ID"
            else:
                fix = _link_fix(kind)
            self._add(no_go("autopilot link", why, fix))
            self._not_run("no autopilot link", bank)
            return
        t_hb = clock.now()
        sysid = hb.get_srcSystem()
        endpoint.mav.srcSystem = sysid
        link = AutopilotLink(endpoint, clock, target_system=sysid,
                             autopilot=self._autopilot_setting(), name="preflight")
        link.handle(hb)
        profile = link.profile
        if profile is None:
            self._add(no_go("autopilot link", f"HEARTBEAT of system {sysid} on {label}, "
                            f"autopilot {hb.autopilot}, type {hb.type}: no profile for it with "
                            f"--autopilot / link.autopilot {self._autopilot_setting()!r}",
                            "give the right --autopilot (or `auto`): the companion would not "
                            "take control"))
            self._not_run("no autopilot profile", bank)
            return
        run = _MavlinkRun(endpoint, clock, link, profile, sysid, t_hb, self.say)
        kit = self._kit(profile)
        run.go(kit)
        version = run.version_text()
        mode = link.mode_name or "?"
        detail = (f"{profile.label} {version or '(version not told)'}, system {sysid} on "
                  f"{label}: HEARTBEAT after {t_hb:.1f} s, {mode}, "
                  f"{'armed' if link.armed else 'disarmed'}")
        too_old = run.too_old()
        if too_old:
            self._add(no_go("autopilot link", detail, f"update the firmware: the companion "
                            f"flies {too_old} and later"))
        else:
            self._add(go("autopilot link", detail))
        if isinstance(kit, CheckResult):
            self._add(kit)
        else:
            self._add(*compare_params(kit, run.params))
        states = {name: st.state for name, st in link.streams.items()}
        self._add(*judge_streams(profile.streams, states, run.rates(), profile.name))
        self._add(judge_timesync(link.timesync_rtt_s, link.clock_offset_s))
        if bank:
            name = "FW_R_LIM" if profile is PX4_FW else "ROLL_LIMIT_DEG"
            got = run.params.get(name)
            src = str(self.opts.vehicle_config)
            self._add(judge_bank_limit(self.vehicle_config.lateral.bank_limit_deg, name,
                                       got[0] if got else None, src))

    def _kit(self, profile: AutopilotProfile) -> ParamFile | CheckResult:
        from albatross.config import ConfigError

        if self.opts.params is not None:
            path = self.opts.params
            try:
                return load_param_file(path)
            except (ConfigError, FileNotFoundError) as exc:
                return no_go("parameters", str(exc), "give a readable --params file")
        if profile.name not in ("ardupilot", "px4"):
            return skipped("parameters", f"no kit for {profile.label} (relays and anchors)")
        try:
            return load_kit(profile.name)
        except (ConfigError, FileNotFoundError) as exc:
            return no_go("parameters", str(exc), "run from a checkout of the repository "
                         "(docs/deploy.md), or give --params FILE")

    # -- camera and detector --------------------------------------------------------------------
    def _camera_and_detector(self) -> None:
        if self.opts.camera is None:
            self._add(skipped("camera", "not asked (--camera)"),
                      skipped("detector", "not asked (--camera)"))
            return
        self._camera()
        self._detector()

    def _spec(self) -> Any:
        from companion.camera_model import CameraSpec

        return self.vehicle_config.camera if self.vehicle_config is not None else CameraSpec()

    def _camera(self) -> None:
        from albatross.clock import WallClock
        from companion.camera import CameraContext, camera_factory

        o = self.opts
        spec = self._spec()
        clock = WallClock()
        self.say(f"opening the camera {o.camera!r}")
        try:
            source = camera_factory(o.camera)(CameraContext(clock=clock.now, vehicle=o.vehicle,
                                                            camera=spec))
        except (ValueError, OSError) as exc:
            self._add(no_go("camera", str(exc), "check the device (v4l2-ctl --list-devices), "
                            "the file or the URL, and the `video` group"))
            return
        try:
            got = None
            while got is None and clock.now() < CAMERA_WAIT_S:
                got = source.read()
                if got is None:
                    time.sleep(0.02)
        except (ValueError, OSError) as exc:
            # The first frame builds the rectification: a calibration measured at another
            # resolution is refused there, and is this check's finding, not a usage error.
            self._add(no_go("camera", str(exc), "calibrate the camera at the resolution it "
                            "delivers ([camera] matrix, distortion; docs/detector.md)"))
            return
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()
        if got is None:
            self._add(no_go("camera", f"{o.camera!r} opened but gave no frame within "
                            f"{CAMERA_WAIT_S:g} s", "check the camera's cable and format "
                            "(v4l2-ctl --list-formats-ext)"))
            return
        img = got[1]
        h, w = img.shape[:2]
        self.frame = img
        detail = f"{o.camera!r}: a {w}×{h} frame after {clock.now():.1f} s"
        if (w, h) != (spec.width, spec.height):
            self._add(no_go("camera", detail + f", the pinhole is {spec.width}×{spec.height}",
                            "set [camera] width/height to the frames the detector sees"))
            return
        if abs(w / TRAINED_FRAME_WIDTH - 1.0) > 0.25:  # as the companion warns, no fault
            detail += (f" (the detector was trained on {TRAINED_FRAME_WIDTH} px frames: "
                       "vessels of another apparent size)")
        self._add(go("camera", detail + (", rectified" if spec.calibrated else "")))

    def _detector(self) -> None:
        import numpy as np

        from companion.detector_runtime import open_detector

        spec = self._spec()
        self.say("loading the detector")
        try:
            det = open_detector(backend=self.opts.detector_backend, threads=1)
        except (ValueError, OSError, ImportError) as exc:
            self._add(no_go("detector", str(exc), "pip install -e '.[onnx]' (ONNX Runtime), "
                            "or `albatross detector export` for the .onnx"))
            return
        frame = self.frame if self.frame is not None else np.zeros(
            (spec.height, spec.width, 3), np.uint8)
        ms = []
        try:
            # Twice: the first run pays the runtime's warm-up, the second is what flight sees.
            for _ in range(2):
                t0 = time.perf_counter()
                boxes = det.detect(frame)
                ms.append((time.perf_counter() - t0) * 1e3)
        except Exception as exc:  # a runtime's own errors: the row names them
            self._add(no_go("detector", f"{det.backend} ({Path(det.weights).name}) failed on "
                            f"a frame: {exc}", "re-export the model: albatross detector export"))
            return
        what = "the camera's frame" if self.frame is not None else "a blank frame"
        self._add(go("detector", f"{det.backend} ({Path(det.weights).name}): {what} in "
                     f"{ms[1]:.0f} ms ({ms[0]:.0f} ms the first time), {len(boxes)} boxes"))

    # -- the mesh --------------------------------------------------------------------------------
    def _node_id(self) -> int:
        from albatross.nodes import node_ids
        from albatross.scenario import default_scenario, load_scenario

        if self.opts.vehicle is None:
            return 101  # companion.process.DEFAULT_NODE_ID: the first fixed-wing's
        scenario = (load_scenario(self.opts.scenario) if self.opts.scenario
                    else default_scenario())
        ids = node_ids(scenario)
        if self.opts.vehicle not in ids:
            raise ValueError(f"--vehicle {self.opts.vehicle}: not in the scenario's fleet "
                             f"({', '.join(sorted(ids))})")
        return ids[self.opts.vehicle]

    def _bus(self) -> None:
        from companion.bus import open_bus

        o = self.opts
        if o.bus is None:
            self._add(skipped("mesh", "not asked (--bus)"),
                      skipped("ground station", "not asked (--bus)"))
            return
        node = self.node_id
        self.say(f"joining the mesh ({o.bus}) as node {node}")
        try:
            bus = open_bus(o.bus, node)
        except Exception as exc:  # Zenoh raises its own types for a bad config or endpoint
            self._add(no_go("mesh", f"{o.bus}: {exc}", "check the Zenoh config "
                            "(deploy/zenoh/vehicle.json5) and the radio's IP address"),
                      skipped("ground station", "not run: no mesh"))
            return
        self._add(go("mesh", f"{o.bus}: open as node {node}"))
        found: list[dict[str, Any]] = []

        def on_status(_key: str, payload: bytes) -> None:
            st = read_station_status(payload)
            if st is not None:
                found.append(st)

        t0 = time.monotonic()
        try:
            bus.subscribe(STATION_STATUS_KEY, on_status)
            self.say(f"waiting for the ground station's status ({o.timeout:g} s)")
            while not found and time.monotonic() - t0 < o.timeout:
                bus.poll()
                time.sleep(0.05)
        finally:
            bus.close()
        self._add(judge_station(found[-1] if found else None, o.timeout, node, o.vehicle))


def _link_fix(kind: str) -> str:
    if kind == "serial":
        return ("check the wiring (TX to RX crossed, GND), the baud (ArduPilot SERIAL2_BAUD "
                "921, PX4 SER_TEL2_BAUD 921600) and the port's protocol (SERIAL2_PROTOCOL 2 / "
                "MAV_1_CONFIG 102); stop albatross-companion if it holds the port")
    return "check the address and port, and that the autopilot (or its router) sends there"


class _MavlinkRun:
    """The checks on a live link after the first HEARTBEAT: the kit's parameters read by
    name, the streams asked for by :class:`AutopilotLink` and measured, TIMESYNC, the
    autopilot's version; all in one loop, bounded by :data:`MAVLINK_PHASE_S`."""

    def __init__(self, endpoint: Any, clock: Any, link: Any, profile: AutopilotProfile,
                 sysid: int, t_hb: float, say: Callable[[str], None]) -> None:
        self.endpoint, self.clock, self.link, self.profile = endpoint, clock, link, profile
        self.sysid, self.t_hb, self.say = sysid, t_hb, say
        #: name -> (value, MAV_PARAM_TYPE) as answered
        self.params: dict[str, tuple[float, int]] = {}
        self._tries: dict[str, int] = {}
        self._next_ask: dict[str, float] = {}
        self._arrivals: dict[str, list[float]] = {}
        self._window: tuple[float, float] | None = None
        self.version: int | None = None

    # -- what was seen
    def rates(self) -> dict[str, float]:
        """Each stream's rate over the measuring window [Hz]: from the spacing of its
        arrivals (a 1 Hz stream has two or three in the window), 0 for none."""
        if self._window is None:
            return {}
        a, b = self._window
        out: dict[str, float] = {}
        for name, ts in self._arrivals.items():
            inside = [t for t in ts if a <= t <= b]
            if len(inside) >= 2 and inside[-1] > inside[0]:
                out[name] = (len(inside) - 1) / (inside[-1] - inside[0])
            else:
                out[name] = len(inside) / (b - a)
        return out

    def _version_tuple(self) -> tuple[int, int, int] | None:
        if self.version is None:
            return None
        v = self.version
        return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF

    def version_text(self) -> str | None:
        v = self._version_tuple()
        return None if v is None else f"{v[0]}.{v[1]}.{v[2]}"

    def too_old(self) -> str | None:
        """The oldest supported version, if the autopilot's is older."""
        v = self._version_tuple()
        floor = MIN_VERSIONS.get(self.profile.name)
        if v is None or floor is None or v[:2] >= floor:
            return None
        return f"{self.profile.label} {floor[0]}.{floor[1]}"

    # -- the loop
    def go(self, kit: ParamFile | CheckResult) -> None:
        names = list(kit.params) if isinstance(kit, ParamFile) else []
        self.link.commands.send(M.MAV_CMD_REQUEST_MESSAGE,
                                (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                                quiet=(M.MAV_RESULT_FAILED, M.MAV_RESULT_UNSUPPORTED))
        self.say(f"reading {len(names)} parameters, measuring the streams and time sync")
        deadline = self.t_hb + MAVLINK_PHASE_S
        while self.clock.now() < deadline:
            now = self.clock.now()
            for msg in self.endpoint.poll():
                self._take(msg, now)
                self.link.handle(msg)
            self.link.service()
            asked_all = self._ask(names, now)
            self._measure(now)
            if (asked_all and self._window is not None and now > self._window[1]
                    and (self.link.timesync_rtt_s is not None or now > self.t_hb + 3.0)):
                break
            self.endpoint.transport.wait(0.01)

    def _from_autopilot(self, msg: Any) -> bool:
        return msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == 1

    def _take(self, msg: Any, now: float) -> None:
        if not self._from_autopilot(msg):
            return
        mtype = msg.get_type()
        self._arrivals.setdefault(mtype, []).append(now)
        if mtype == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(
                errors="replace")
            name = name.rstrip("\x00")
            self.params[name] = (self._decode(msg.param_value, int(msg.param_type)),
                                 int(msg.param_type))
        elif mtype == "AUTOPILOT_VERSION":
            self.version = int(msg.flight_sw_version)

    def _decode(self, wire: float, ptype: int) -> float:
        # ArduPilot sends an integer as the float of its value (PARAM_ENCODE_C_CAST); PX4
        # puts the int32's bytes in the float's place (PARAM_ENCODE_BYTEWISE).
        if ptype == _REAL32 or ptype not in INT_TYPES or self.profile is not PX4_FW:
            return float(wire)
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    def _ask(self, names: Sequence[str], now: float) -> bool:
        """Ask for the unanswered ones due again; True once every one is answered or has
        had its tries (and the last wait)."""
        done = True
        for name in names:
            if name in self.params:
                continue
            tries = self._tries.get(name, 0)
            if now < self._next_ask.get(name, -math.inf):
                done = False
                continue
            if tries >= PARAM_TRIES:
                continue
            self._tries[name] = tries + 1
            self._next_ask[name] = now + PARAM_RETRY_S
            self.endpoint.send(M.MAVLink_param_request_read_message(
                self.sysid, 1, name.encode(), -1))
            done = False
        return done

    def _measure(self, now: float) -> None:
        if self._window is not None:
            return
        settled = self.link.streams and all(
            st.state != "pending" for st in self.link.streams.values())
        if settled or now > self.t_hb + STREAM_SETTLE_S:
            self._window = (now, now + STREAM_WINDOW_S)


# == the table ==================================================================================
_STYLE = {Status.GO: "bold green", Status.NO_GO: "bold red", Status.SKIPPED: "dim"}


def render(report: Report, console: Any) -> None:
    """The go / no-go table, then the verdict naming each failed check."""
    from rich.table import Table

    table = Table(title="albatross preflight", show_lines=False)
    for col in ("check", "result", "detail", "fix"):
        table.add_column(col, overflow="fold")
    for r in report.results:
        table.add_row(r.name, f"[{_STYLE[r.status]}]{r.status.value.upper()}[/]", r.detail,
                      r.fix)
    console.print(table)
    if report.go:
        console.print("[bold green]GO[/]: every check asked for passed")
    else:
        failed = ", ".join(r.name for r in report.failed) or "nothing was checked"
        console.print(f"[bold red]NO-GO[/]: {failed}")
