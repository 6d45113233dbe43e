"""The control loop on telemetry as a real autopilot sends it.

A real ArduPlane stamps ATTITUDE and its IMU messages apart (at send time), jittered, often
without HIGHRES_IMU (RAW_IMU instead, in mG and mrad/s); a radio drops, repeats and
reorders. The loop must step once per new ATTITUDE on all of that, and still fly its
course: the unit tests drive :class:`companion.flight.FixedWingCompanion` message by
message through a recording link; the SITL tests put a filter between the lockstep
in-process shim and the companion that does to the stream what a real autopilot and link
do (:class:`Impairments`), and measure the cross-track error on the truth track.

The figures: ``.venv/bin/python -m pytest -q -s tests/test_telemetry_loop.py -k rectangle``
prints them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from companion.estimator import G, pressure_altitude
from companion.flight import FixedWingCompanion, HoverCompanion, Mission, rectangle_mission
from companion.mavio import mavlink2 as M
from companion.telemetry import AirData, AttitudeSteps, ImuStore, imu_sample
from companion.vehicle import load_vehicle_config
from sitl.autopilot.sensors import altitude_at_pressure
from sitl.missions.single_aircraft import build_flight
from sitl.missions.track_metrics import TrackMetrics, evaluate_track

# -- message-level harness ------------------------------------------------------------------

_TX = M.MAVLink(None, srcSystem=1, srcComponent=1)
_RX = M.MAVLink(None)


def wire(msg: Any) -> Any:
    """``msg`` as a companion receives it: packed and decoded (field types, int16 limits)."""
    out = _RX.parse_buffer(bytes(msg.pack(_TX)))
    assert out and len(out) == 1
    return out[0]


def attitude(ms: int, roll: float = 0.0, pitch: float = 0.05, yaw: float = 0.0) -> Any:
    return wire(M.MAVLink_attitude_message(ms, roll, pitch, yaw, 0.0, 0.0, 0.0))


def highres(usec: int, acc=(0.0, 0.0, -G), alt: float = 100.0) -> Any:
    return wire(M.MAVLink_highres_imu_message(usec, *acc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                              1000.0, 0.0, alt, 25.0, 0x3F | 0x800))


def raw_imu(usec: int, acc_mg=(0, 0, -1000)) -> Any:
    return wire(M.MAVLink_raw_imu_message(usec, *acc_mg, 0, 0, 0, 0, 0, 0, 0, 2500))


def scaled_pressure(ms: int, alt: float) -> Any:
    p = 1013.25 * (1.0 - 0.0065 * alt / 288.15) ** (G / (287.05287 * 0.0065))
    return wire(M.MAVLink_scaled_pressure_message(ms, p, 0.0, 2500))


def vfr_hud(airspeed: float, alt: float) -> Any:
    return wire(M.MAVLink_vfr_hud_message(airspeed, airspeed, 0, 60, alt, 0.0))


class RecordingLink:
    """What :class:`companion.flight.FixedWingCompanion` asks of its link, recorded.

    ``lockstep`` False: a link not in a lockstep SITL (``lockstep_ack`` sends nothing);
    airborne and armed, as the flights of these tests are."""

    def __init__(self, may_send: bool = True, lockstep: bool = True) -> None:
        self.may_send = may_send
        self.lockstep = lockstep
        self.in_air: bool | None = True
        self.armed = True
        self.targets: list[tuple] = []
        self.positions: list[tuple] = []
        self.acks: list[int] = []
        self.extnav: list[tuple] = []

    def lockstep_ack(self, stamp: int) -> bool:
        if self.lockstep:
            self.acks.append(stamp)
        return self.lockstep

    def external_nav_due(self, stamp_s=None) -> bool:
        return True

    def send_external_nav(self, position, velocity, attitude, pos_sigma_m,
                          stamp_s=None) -> bool:
        self.extnav.append((stamp_s, tuple(position)))
        return True

    def handle(self, msg: Any) -> bool:
        return True

    def service(self) -> None:
        pass

    def send_attitude_target(self, stamp: int, roll: float, pitch: float, yaw: float,
                             thrust: float) -> bool:
        self.targets.append((stamp, roll, pitch, yaw, thrust))
        return True

    def send_position_target(self, stamp: int, x: float, y: float, z: float) -> bool:
        self.positions.append((stamp, x, y, z))
        return True


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle_config()


def _companion(vehicle, link=None, mission=None) -> FixedWingCompanion:
    mission = mission or Mission.from_points([(0, 0, 100), (0, 5000, 100)])
    return FixedWingCompanion(vehicle, link or RecordingLink(), mission, (0.0, 0.0, 0.0))


# -- unit tests ---------------------------------------------------------------------------


def test_steps_once_per_new_attitude_repeats_and_older_stamps_ignored(vehicle):
    link = RecordingLink()
    c = _companion(vehicle, link)
    c.process([attitude(1000), highres(1_000_000)])
    c.process([attitude(1000), highres(1_000_000)])  # the same step again (a resend)
    c.process([attitude(1080), attitude(1040), highres(1_040_000), highres(1_080_000)])
    c.process([attitude(1080), attitude(1120), attitude(1120), attitude(1060)])
    stamps = [tg[0] for tg in link.targets]
    assert stamps == [1000, 1080, 1120]
    assert c.steps == 3 and [h.t for h in c.history] == [1.0, 1.08, 1.12]
    # Each processed ATTITUDE answered once; the resends of stepped ones answered again.
    assert link.acks == [1000, 1000, 1080, 1080, 1120]
    assert c.attitudes.repeats == 3 and c.attitudes.older == 2


def test_new_attitudes_of_one_batch_each_stepped_with_its_own_imu_sample(vehicle):
    c = _companion(vehicle)
    used = []
    step = c.step

    def spy(att, t=None):
        step(att, t)
        used.append((att.time_boot_ms, c.last_imu.t if c.last_imu else None))

    c.step = spy  # type: ignore[method-assign]
    c.process([highres(996_000), attitude(1000), highres(1_036_000), attitude(1040),
               attitude(1080)])
    # 1000 takes the sample 4 ms before it; 1040 the one 4 ms before; 1080 has none within
    # 60 ms but the 1036 one (44 ms): the nearest fresh one.
    assert used == [(1000, 0.996), (1040, 1.036), (1080, 1.036)]


def test_imu_messages_read_in_si_units():
    s = imu_sample(raw_imu(2_000_000, (100, -200, -1000)))
    assert s is not None and s.kind == "RAW_IMU" and s.t == 2.0 and s.pressure_alt is None
    assert s.acc == pytest.approx([0.1 * G, -0.2 * G, -G])
    sc = imu_sample(wire(M.MAVLink_scaled_imu_message(1500, 0, 0, -1000, 10, 0, -20, 0, 0, 0)))
    assert sc is not None and sc.t == 1.5 and sc.acc[2] == pytest.approx(-G)
    assert sc.gyro == pytest.approx([0.01, 0.0, -0.02])
    hi = imu_sample(highres(3_000_000, (0.5, 0.0, -9.0), alt=123.0))
    assert hi is not None and hi.pressure_alt == pytest.approx(123.0)
    # A second IMU's RAW_IMU is not the first IMU.
    assert imu_sample(wire(M.MAVLink_raw_imu_message(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0))) is None
    # A UNIX-time stamp counts as sent at the autopilot time of the newest ATTITUDE.
    unix = raw_imu(1_700_000_000_000_000)
    assert imu_sample(unix) is None and imu_sample(unix, 12.5).t == 12.5


def test_pressure_altitude_is_the_shims_barometric_formula():
    for h in (-50.0, 0.0, 100.0, 1500.0):
        p = 101325.0 * (1.0 - 0.0065 * h / 288.15) ** (G / (287.05287 * 0.0065))
        assert pressure_altitude(p / 100.0) == pytest.approx(altitude_at_pressure(p), abs=1e-6)


def test_imu_preference_and_freshness():
    store = ImuStore()
    store.add(imu_sample(raw_imu(1_000_000)))
    store.add(imu_sample(highres(900_000)))  # HIGHRES_IMU, but 100 ms off: stale
    assert store.for_step(1.0035).kind == "RAW_IMU"
    store.add(imu_sample(highres(1_010_000)))
    assert store.for_step(1.0035).kind == "HIGHRES_IMU"  # preferred while fresh
    assert store.for_step(1.2) is None


def test_without_imu_the_filter_takes_airspeed_along_the_heading(vehicle):
    c = _companion(vehicle)
    yaw = math.radians(60.0)  # flying ENE at 20 m/s; the filter started northward at 25
    for k in range(100):
        ms = 1000 + 40 * k
        c.process([vfr_hud(20.0, 100.0), attitude(ms, yaw=yaw), scaled_pressure(ms, 101.0)])
    assert c.imu_steps == 0 and c.steps == 100
    vx, vy = c.kf.velocity
    assert vx == pytest.approx(20 * math.sin(yaw), abs=0.5)
    assert vy == pytest.approx(20 * math.cos(yaw), abs=0.5)
    assert c.altitude == pytest.approx(101.0, abs=0.5)  # SCALED_PRESSURE before VFR_HUD.alt


def test_air_data_goes_stale():
    air = AirData()
    air.handle(vfr_hud(22.0, 80.0), now_s=10.0)
    assert air.airspeed(10.04) == 22.0 and air.altitude(10.04) == 80.0
    air.handle(scaled_pressure(10_000, 90.0), now_s=10.0)
    assert air.altitude(10.04) == pytest.approx(90.0, abs=1e-3)
    assert air.airspeed(12.0) is None and air.altitude(12.0) is None


def test_estimation_runs_while_the_link_forbids_sending(vehicle):
    link = RecordingLink(may_send=False)
    c = _companion(vehicle, link)
    for k in range(50):
        c.process([attitude(1000 + 40 * k), highres(1_000_000 + 40_000 * k)])
    assert c.steps == 50 and len(c.history) == 50 and link.targets == []
    assert len(link.acks) == 50  # the lockstep answer goes out regardless
    assert c.lateral._pid.integral == 0.0 and c.longitudinal._pid.integral == 0.0
    link.may_send = True
    c.process([attitude(3000), highres(3_000_000)])
    assert [tg[0] for tg in link.targets] == [3000]


def test_parked_and_disarmed_the_estimate_holds_still_and_goes_to_the_autopilot(vehicle):
    """A ground start: no velocity to begin with, a zero-velocity update while disarmed on
    the ground (the IMU's bias would walk it off), and the estimate sent as external
    navigation every step whoever flies; armed, the update stops (a catapult launch must
    not be held back)."""
    link = RecordingLink(may_send=False)
    link.in_air, link.armed = False, False
    c = FixedWingCompanion(vehicle, link, None, (10.0, 20.0, 0.0))  # the link says where
    biased = (0.05, -0.04, -G)  # a 5 mg accelerometer bias
    for k in range(250):  # 10 s
        c.process([attitude(40 * k, pitch=0.0), highres(40_000 * k, acc=biased, alt=0.0)])
    x, y = c.kf.position
    assert math.hypot(x - 10.0, y - 20.0) < 0.05 and math.hypot(*c.kf.velocity) < 0.01
    assert c.steps == 250 and len(link.extnav) == 250
    assert link.extnav[-1][0] == pytest.approx(9.96)
    link.armed = True
    for k in range(250, 500):
        c.process([attitude(40 * k, pitch=0.0), highres(40_000 * k, acc=biased, alt=0.0)])
    assert math.hypot(*c.kf.velocity) > 0.1  # armed: the filter follows its IMU again


def test_a_companion_not_told_waits_for_the_autopilot_to_say_whether_it_flies(vehicle):
    """Until the autopilot says whether it is on the ground (here after 1 s), nothing is
    estimated (a parked aircraft taken for flying would run off at 25 m/s) but every step
    is answered; unknown for START_WAIT_S, it is taken for flying."""
    link = RecordingLink(may_send=False)
    link.in_air, link.armed = None, False
    c = FixedWingCompanion(vehicle, link, None, (0.0, 0.0, 0.0))
    for k in range(50):
        if k == 25:
            link.in_air = False
        c.process([attitude(40 * k, pitch=0.0), highres(40_000 * k, alt=0.0)])
    assert c.steps == 25 and len(link.acks) == 50
    assert math.hypot(*c.kf.position) < 0.01 and math.hypot(*c.kf.velocity) < 0.01
    link2 = RecordingLink()
    link2.in_air = None
    c2 = FixedWingCompanion(vehicle, link2, None, (0.0, 0.0, 0.0))
    for k in range(100):
        c2.process([attitude(40 * k), highres(40_000 * k)])
    assert c2.steps == 100 - 75 and c2.kf.velocity[1] > 20.0  # after 3 s: flying north


def test_without_lockstep_ack_a_resent_step_gets_its_target_again(vehicle):
    link = RecordingLink(lockstep=False)
    c = _companion(vehicle, link)
    c.process([attitude(1000), highres(1_000_000)])
    c.process([attitude(1000), highres(1_000_000)])
    assert c.steps == 1 and len(link.targets) == 2 and link.targets[0] == link.targets[1]


def test_autopilot_restart_keeps_companion_time_going_forward(vehicle):
    c = _companion(vehicle)
    for k in range(10):
        c.process([attitude(600_000 + 40 * k), highres(600_000_000 + 40_000 * k)])
    for k in range(10):  # rebooted: its clock starts again
        c.process([attitude(500 + 40 * k), highres(500_000 + 40_000 * k)])
    t = np.array([h.t for h in c.history])
    assert c.steps == 20 and c.attitudes.restarts == 1
    assert np.all(np.diff(t) == pytest.approx(0.04))
    assert c.imu_steps == 20  # the restarted IMU stamps still meet their ATTITUDEs


def test_hover_companion_steps_once_per_new_attitude():
    link = RecordingLink()
    seen = []
    h = HoverCompanion(link, (10.0, 20.0, 40.0), on_step=seen.append)
    h.process([attitude(200), highres(200_000)])
    h.process([attitude(200), attitude(400), attitude(300), highres(400_000)])
    assert h.steps == 2 and seen == [0.2, 0.4] and h.t == 0.4
    assert [p[0] for p in link.positions] == [200, 400]
    assert link.acks == [200, 200, 400]


def test_attitude_steps_hold_one_until_the_batch_ends():
    steps = AttitudeSteps()
    due, rep = steps.offer(attitude(40))
    assert due is None and not rep
    due, rep = steps.offer(attitude(80))
    assert due is not None and due[0].time_boot_ms == 40 and due[1] == 0.04
    assert steps.take()[0].time_boot_ms == 80 and steps.take() is None
    assert steps.offer(attitude(80)) == (None, True)


# -- SITL: the rectangle on impaired telemetry ----------------------------------------------


#: What :class:`Impairments` makes from HIGHRES_IMU itself: a shim's own are not passed on.
_SUBSTITUTED = frozenset({"RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3",
                          "SCALED_PRESSURE", "VFR_HUD"})


class Impairments:
    """Between the shim and the companion: the stream as a real ArduPlane and radio send it.

    ATTITUDE is stamped ``offset_ms`` after its IMU sample, plus Gaussian jitter of
    ``jitter_ms`` (kept increasing, as ``millis()`` is); HIGHRES_IMU is replaced by RAW_IMU
    (mG, mrad/s, as ArduPilot's ``send_raw_imu``) and SCALED_PRESSURE from the same sample
    (``highres`` False), or by SCALED_PRESSURE alone (``imu`` False); VFR_HUD (airspeed,
    baro altitude, climb rate) goes at ``hud_hz``; a share ``drop`` of every message is
    lost; ``repeat`` of the ATTITUDEs are sent twice, ``reorder`` held back a step and
    delivered after the next one. The shim's own RAW_IMU, SCALED_IMU*, SCALED_PRESSURE and
    VFR_HUD are not passed on (these are made here). Everything passes through a MAVLink
    encoder and decoder, as on a wire.
    """

    def __init__(self, companion: Any, shim: Any, seed: int = 0, offset_ms: float = 3.5,
                 jitter_ms: float = 5.0, drop: float = 0.05, highres: bool = False,
                 imu: bool = True, hud_hz: float = 5.0, repeat: float = 0.0,
                 reorder: float = 0.0) -> None:
        self.companion, self.shim = companion, shim
        self.rng = np.random.default_rng(seed)
        self.offset_ms, self.jitter_ms, self.drop = offset_ms, jitter_ms, drop
        self.highres, self.imu, self.hud_every = highres, imu, max(1, round(25.0 / hud_hz))
        self.repeat, self.reorder = repeat, reorder
        self.tx = M.MAVLink(None, srcSystem=shim.config.system_id, srcComponent=1)
        self.rx = M.MAVLink(None)
        self._last_ms = -1
        self._held: list[Any] = []
        self.delivered_stamps: list[int] = []  #: ATTITUDE stamps in the order delivered

    @property
    def t(self) -> float:
        return self.companion.t

    def _wire(self, msg: Any) -> Any:
        return self.rx.parse_buffer(bytes(msg.pack(self.tx)))[0]

    def process(self, msgs: Sequence[Any]) -> None:
        out: list[Any] = []
        held, self._held = self._held, []
        for m in msgs:
            mtype = m.get_type()
            if mtype == "ATTITUDE":
                ms = int(round(m.time_boot_ms + self.offset_ms
                               + self.rng.normal(0.0, self.jitter_ms)))
                ms = max(ms, self._last_ms + 1)
                self._last_ms = ms
                new = [M.MAVLink_attitude_message(ms, m.roll, m.pitch, m.yaw, m.rollspeed,
                                                  m.pitchspeed, m.yawspeed)]
                if self.rng.random() < self.repeat:
                    new.append(new[0])
                if self.rng.random() < self.reorder:
                    self._held.extend(new)  # arrives after the next step's
                    continue
                out.extend(new)
                out.extend(held)
                held = []
            elif mtype == "HIGHRES_IMU":
                if self.shim.step_index % self.hud_every == 0:
                    tr = self.shim.truth()
                    out.append(M.MAVLink_vfr_hud_message(tr.airspeed, 0.0, 0, 60,
                                                         m.pressure_alt, tr.vz))
                if not self.imu:
                    out.append(M.MAVLink_scaled_pressure_message(
                        m.time_usec // 1000, m.abs_pressure, 0.0, 2500))
                elif self.highres:
                    out.append(m)
                else:
                    out.append(M.MAVLink_raw_imu_message(
                        m.time_usec, *(int(round(a * 1000.0 / G)) for a in
                                       (m.xacc, m.yacc, m.zacc)),
                        *(int(round(w * 1000.0)) for w in (m.xgyro, m.ygyro, m.zgyro)),
                        0, 0, 0, 0, 2500))
                    out.append(M.MAVLink_scaled_pressure_message(
                        m.time_usec // 1000, m.abs_pressure, 0.0, 2500))
            elif mtype not in _SUBSTITUTED:
                out.append(m)
        out.extend(held)
        kept = [self._wire(m) for m in out
                if m.get_type() == "COMMAND_ACK" or self.rng.random() >= self.drop]
        self.delivered_stamps += [m.time_boot_ms for m in kept if m.get_type() == "ATTITUDE"]
        self.companion.process(kept)


def fly_impaired(vehicle, mission: Mission, seed: int = 7, duration: float | None = None,
                 shim_config: Any = None, filtered: bool = True, **impair: Any
                 ) -> tuple[TrackMetrics | None, FixedWingCompanion, Impairments | None,
                            np.ndarray]:
    """Fly ``mission`` in lockstep in-process SITL, through :class:`Impairments` unless
    ``filtered`` is False (then only the shim's own options, ``shim_config``, impair)."""
    setup = build_flight(mission, vehicle, seed, shim_config=shim_config)
    comp = setup.companion
    filt = None
    if filtered:
        filt = Impairments(comp, setup.shim, seed=seed + 1, **impair)
        setup.member.companion = filt
    rows: list[tuple] = []
    w = np.asarray(mission.waypoints)
    legs = np.linalg.norm(np.diff(np.vstack([w, w[:1]]) if mission.closed else w, axis=0),
                          axis=1)
    limit = duration or 1.5 * legs.sum() * mission.laps / mission.speed + 60.0
    record = lambda t: rows.append(setup.shim.truth_row())  # noqa: E731
    setup.fleet.run(limit, until=(lambda: comp.finished) if duration is None else None,
                    on_step=record)
    if duration is None:  # the estimate may finish the lap a metre before the truth does
        setup.fleet.run(setup.fleet.clock.now() + 3.0, on_step=record)
    truth = np.array([[float(v) for v in r] for r in rows])
    metrics = None
    if duration is None:
        metrics = evaluate_track(truth[:, 1], truth[:, 2], truth[:, 3], truth[:, 10], mission,
                                 comp.radius, comp.path.lead if comp.path else 0.0)
    return metrics, comp, filt, truth


def _report(name: str, m: TrackMetrics, comp: FixedWingCompanion, shim_steps: int) -> None:
    print(f"\n{name}: cross-track RMS {m.cross_track_rms_m:.2f} m, max "
          f"{m.cross_track_max_m:.2f} m, altitude RMS {m.altitude_rms_m:.2f} m, speed RMS "
          f"{m.speed_rms_mps:.2f} m/s; steps {comp.steps}/{shim_steps} with IMU "
          f"{comp.imu_steps}")


def _shim_impairments() -> Any:
    """The shim's own telemetry options for the acceptance case, None if it has none."""
    try:
        from sitl.autopilot.shim import ShimConfig, TelemetryConfig
    except ImportError:
        return None
    return ShimConfig(telemetry=TelemetryConfig(att_imu_offset_ms=3.5, jitter_ms=5.0,
                                                drop_fraction=0.05, highres_imu=False))


@pytest.mark.sitl
def test_rectangle_on_the_shims_impaired_telemetry_meets_the_cross_track_bound(vehicle):
    """The acceptance case on the shim's own options: ATTITUDE stamped 3.5 ms after the IMU
    sample with 5 ms jitter, a build without HIGHRES_IMU (the companion falls back to
    RAW_IMU and SCALED_IMU), 5 % of the telemetry dropped."""
    cfg = _shim_impairments()
    if cfg is None:
        pytest.skip("this shim has no telemetry options")
    m, comp, _, truth = fly_impaired(vehicle, rectangle_mission(), shim_config=cfg,
                                     filtered=False)
    assert m is not None
    _report("rectangle, shim telemetry +3.5 ms ±5 ms, no HIGHRES_IMU, 5 % dropped", m, comp,
            len(truth))
    assert m.laps == 1 and m.line_samples > 1000
    assert m.cross_track_rms_m <= 3.0
    assert m.altitude_rms_m <= 2.0
    assert 0.9 * len(truth) < comp.steps < len(truth)
    assert comp.imu_steps >= 0.95 * comp.steps
    assert comp.last_imu is not None and comp.last_imu.kind in ("SCALED_IMU", "RAW_IMU")
    assert comp.attitudes.restarts == 0


@pytest.mark.sitl
def test_rectangle_on_impaired_telemetry_meets_the_cross_track_bound(vehicle):
    """The same through :class:`Impairments` (whatever the shim does): ATTITUDE 3.5 ms
    after its IMU sample, 5 ms jitter, RAW_IMU for HIGHRES_IMU, 5 % dropped."""
    m, comp, filt, truth = fly_impaired(vehicle, rectangle_mission())
    assert m is not None and filt is not None
    _report("rectangle, filter +3.5 ms ±5 ms, RAW_IMU, 5 % dropped", m, comp, len(truth))
    assert m.laps == 1 and m.line_samples > 1000
    assert m.cross_track_rms_m <= 3.0
    assert m.altitude_rms_m <= 2.0
    # Every delivered ATTITUDE stepped once; the RAW_IMU sample found for (nearly) all.
    assert comp.steps == len(set(filt.delivered_stamps))
    assert 0.9 * len(truth) < comp.steps < len(truth)
    assert comp.imu_steps >= 0.97 * comp.steps
    assert comp.last_imu is not None and comp.last_imu.kind == "RAW_IMU"
    assert comp.attitudes.restarts == 0


@pytest.mark.sitl
def test_rectangle_without_any_imu_on_attitude_and_airspeed(vehicle):
    """No IMU message at all: attitude, VFR_HUD (airspeed, climb rate), SCALED_PRESSURE and
    the range fixes."""
    m, comp, _, truth = fly_impaired(vehicle, rectangle_mission(), imu=False)
    assert m is not None
    _report("rectangle, no IMU (attitude + airspeed), 5 % dropped", m, comp, len(truth))
    assert comp.imu_steps == 0 and m.laps == 1
    assert m.cross_track_rms_m <= 3.0
    assert m.altitude_rms_m <= 2.0


@pytest.mark.sitl
def test_repeated_and_reordered_attitudes_never_stepped_twice_nor_backwards(vehicle):
    mission = Mission.from_points([(0, 100, 100), (0, 1500, 100)])
    _, comp, filt, truth = fly_impaired(vehicle, mission, duration=40.0, repeat=0.1,
                                        reorder=0.1)
    assert filt is not None
    t = np.array([h.t for h in comp.history])
    assert np.all(np.diff(t) > 0)  # no stamp twice, none older than one stepped
    delivered = np.array(filt.delivered_stamps)
    newer = delivered > np.maximum.accumulate(np.concatenate([[-1], delivered[:-1]]))
    assert comp.steps == int(newer.sum())
    assert comp.attitudes.repeats > 30 and comp.attitudes.older > 30
    # ... and it still flies its line.
    late = truth[:, 0] > 20.0
    assert np.abs(truth[late, 1]).max() < 5.0


@pytest.mark.sitl
def test_todays_shim_stream_steps_every_step_on_its_own_highres_sample(vehicle):
    """The shim's own stream (ATTITUDE and HIGHRES_IMU stamped alike, both every step from
    the first, as the in-process missions preset them): one step per shim step, ΔT 40 ms,
    each on the HIGHRES_IMU sample of its own step, as before."""
    try:
        from sitl.autopilot.shim import COMPANION_STREAMS, ShimConfig, TelemetryConfig
        cfg = ShimConfig(telemetry=TelemetryConfig(stream_hz=dict(COMPANION_STREAMS)))
    except ImportError:  # a shim that streams both every step regardless
        cfg = None
    setup = build_flight(Mission.from_points([(0, 100, 100), (0, 1500, 100)]), vehicle, 3,
                         shim_config=cfg)
    comp = setup.companion
    used = []
    step = comp.step

    def spy(att, t=None):
        step(att, t)
        used.append((att.time_boot_ms, comp.last_imu.kind, round(comp.last_imu.t * 1000)))

    comp.step = spy  # type: ignore[method-assign]
    setup.fleet.run(10.0)
    assert comp.steps == 250 and comp.imu_steps == 250
    assert all(k == "HIGHRES_IMU" and ms == imu_ms for ms, k, imu_ms in used)
    t = np.array([h.t for h in comp.history])
    assert np.diff(t) == pytest.approx(0.04)
