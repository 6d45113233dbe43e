"""The SITL autopilot's own flight: catapult take-off, loiter, GUIDED timeout, RTL, landing,
PX4 offboard loss and dead reckoning, flown on the real FixedWing/JSBSim (no MAVLink link).

The harness below stands in for the shim: it steps the physics at 100 Hz and the autopilot
at 25 Hz, feeds the barometer model and, when asked, external navigation built from the
truth plus noise (what a companion's estimate would send), as real MAVLink messages.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.mavio import mavlink2 as M
from sitl.autopilot.fixedwing import FixedWing, FixedWingConfig, FixedWingInit
from sitl.autopilot.nav_estimate import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_FRD,
    MAV_FRAME_LOCAL_NED,
    NavEstimate,
)
from sitl.autopilot.navigation import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    FlightStack,
    Navigator,
    NavOutput,
)
from sitl.autopilot.sensors import BaroModel, BaroNoise, altitude_at_pressure

PERIOD = 0.04
WIND = (4.0, -3.0, 0.0)


class Flight:
    """A minimal shim loop around FlightStack (time, baro, external navigation, arming)."""

    def __init__(self, personality: str = "ardupilot", start: str = "airborne",
                 init: FixedWingInit | None = None, wind: tuple[float, float, float] = WIND,
                 seed: int = 3, params: dict[str, float] | None = None,
                 extnav: bool = True) -> None:
        self.rng = np.random.default_rng(seed)
        self.init = init or FixedWingInit()
        self.fw = FixedWing(FixedWingConfig(wind_enu_mps=wind, init=self.init), self.rng)
        self.params: dict[str, float] = dict(params or {})
        self.est = NavEstimate(personality, self.params, self.fw.frame, self.rng)  # type: ignore[arg-type]
        self.nav = Navigator(personality, self.params)  # type: ignore[arg-type]
        self.stack = FlightStack(self.fw, self.est, self.nav)
        self.baro = BaroModel(BaroNoise(), self.rng)
        self.t = 0.0
        self.step_i = 0
        self.extnav = extnav
        self.armed = start == "airborne"
        heading = math.radians(self.init.heading_deg)
        if start == "ground":
            self.fw.park()
        else:
            self.est.init_at(0.0, self.init.x, self.init.y)
        self.nav.set_home(self.init.x, self.init.y, 0.0, heading)
        self.est.set_origin(self.fw.frame.lat0_deg, self.fw.frame.lon0_deg, 0.0)
        self.events: list[tuple[float, str]] = []
        self.baro_alt = altitude_at_pressure(self.baro.measure(self.fw.static_pressure_pa(),
                                                               PERIOD))

    def enter(self, behaviour: str, **kw: object) -> None:
        self.nav.enter(behaviour, self.t, self.est, self.baro_alt, self.fw.truth().yaw,
                       **kw)  # type: ignore[arg-type]

    def send_extnav(self) -> None:
        tr = self.fw.truth()
        n = self.rng.normal(0.0, 1.0, 2)
        msg = M.MAVLink_vision_position_estimate_message(
            int(self.t * 1e6), tr.y + n[0], tr.x + n[1], -tr.z, tr.roll, tr.pitch, tr.yaw)
        self.est.vision_position(self.t, msg)

    def step(self) -> NavOutput:
        if self.extnav and self.step_i % 4 == 0:  # 6.25 Hz
            self.send_extnav()
        self.baro_alt = altitude_at_pressure(self.baro.measure(self.fw.static_pressure_pa(),
                                                               PERIOD))
        out = self.stack.control(self.t, self.baro_alt, self.armed)
        if out.disarm:
            self.armed = False
        self.events += [(self.t, e) for e in out.events]
        for _ in range(4):
            self.fw.step()
        self.step_i += 1
        self.t = self.step_i * PERIOD
        return out

    def run(self, seconds: float) -> list[tuple[float, object, NavOutput]]:
        rows = []
        self.est_track: list[tuple[float, float]] = []
        for _ in range(int(round(seconds / PERIOD))):
            out = self.step()
            rows.append((self.t, self.fw.truth(), out))
            self.est_track.append((self.est.x, self.est.y))
        return rows


def _dist(tr: object, c: tuple[float, float]) -> float:
    return math.hypot(tr.x - c[0], tr.y - c[1])  # type: ignore[attr-defined]


# -- ground, launch, take-off -------------------------------------------------------------
def test_ground_start_is_parked_and_catapult_takeoff_reaches_tkoff_alt() -> None:
    f = Flight(start="ground", init=FixedWingInit(x=100.0, y=-50.0, heading_deg=30.0))
    f.enter("takeoff")
    for _t, tr, out in f.run(5.0):  # disarmed on the runway: nothing moves
        assert (tr.x, tr.y, tr.z, tr.vx, tr.vy) == (100.0, -50.0, 0.0, 0.0, 0.0)
        assert out.landed and out.landed_state == MAV_LANDED_STATE_ON_GROUND
        assert out.throttle == 0.0 and not out.launch
    assert f.est.has_position  # from external navigation, on the ground
    f.armed = True
    rows = f.run(40.0)
    assert any(out.launch for _, _, out in rows)
    assert f.events[0][1].startswith("Takeoff to 50m for 200.0m heading")
    done = [t for t, e in f.events if e == "Takeoff complete"]
    assert done and done[0] < 20.0
    # climbs holding the launch heading while below TKOFF_LVL_ALT
    low = [tr for _, tr, _ in rows if 3.0 < tr.z < 10.0]
    assert low and all(abs(math.degrees(tr.roll)) < 6.0 for tr in low)
    tail = f.run(60.0)
    alts = [tr.z for _, tr, _ in tail]
    assert abs(np.mean(alts) - 50.0) < 3.0 and max(abs(a - 50.0) for a in alts) < 8.0
    # then it loiters round the point TKOFF_DIST ahead on the bearing flown from the start
    # (the launch heading, plus the crosswind's drift)
    h = math.radians(30.0)
    nominal = (100.0 + 200.0 * math.sin(h), -50.0 + 200.0 * math.cos(h))
    c = f.nav.center
    assert c is not None and math.dist(c, nominal) < 40.0
    d = [_dist(tr, c) for _, tr, _ in tail[-1000:]]
    assert max(abs(x - 60.0) for x in d) < 15.0
    assert f.nav.behaviour == "takeoff" and tail[-1][2].landed_state == MAV_LANDED_STATE_IN_AIR


def test_takeoff_without_position_keeps_throttle_at_zero() -> None:
    f = Flight(start="ground", extnav=False)
    f.enter("takeoff")
    f.armed = True
    rows = f.run(5.0)
    assert not f.est.has_position and f.est.source(f.t) == "none"
    assert all(out.throttle == 0.0 and not out.launch for _, _, out in rows)
    assert f.fw.ground_state == "parked"
    assert ("Takeoff: waiting for position" in [e for _, e in f.events])


def test_px4_takeoff_ends_in_hold_at_mis_takeoff_alt() -> None:
    f = Flight("px4", start="ground", params={"MIS_TAKEOFF_ALT": 40.0, "EKF2_EV_CTRL": 1})
    f.enter("takeoff")
    f.armed = True
    f.run(30.0)
    assert f.nav.behaviour == "loiter"  # AUTO.TAKEOFF -> AUTO.LOITER (Hold)
    tail = f.run(40.0)
    assert abs(np.mean([tr.z for _, tr, _ in tail]) - 40.0) < 4.0


# -- loiter, guided, RTL ------------------------------------------------------------------
def test_loiter_circle_stays_within_radius() -> None:
    f = Flight(init=FixedWingInit(x=0.0, y=0.0, altitude_m=100.0))
    c = (150.0, 100.0)
    f.enter("loiter", center=c)
    f.run(40.0)  # capture
    rows = f.run(90.0)
    d = [_dist(tr, c) for _, tr, _ in rows]
    assert max(abs(x - 60.0) for x in d) < 15.0, (min(d), max(d))
    assert max(abs(tr.z - 100.0) for _, tr, _ in rows) < 10.0
    # the direction: WP_LOITER_RAD > 0 is clockwise seen from above
    tr = rows[-1][1]
    radial = (tr.x - c[0], tr.y - c[1])
    assert radial[0] * tr.vy - radial[1] * tr.vx < 0.0


def test_guided_timeout_turns_back_to_loiter_round_the_guided_waypoint() -> None:
    f = Flight(init=FixedWingInit(x=0.0, y=0.0, altitude_m=90.0))
    f.enter("loiter")
    f.run(20.0)
    f.enter("guided")
    wp = f.nav.guided_wp
    assert wp is not None and abs(wp[2] - 90.0) < 5.0
    t_last = 0.0
    for _ in range(int(15.0 / PERIOD)):  # the companion flies it away, banked left
        f.nav.attitude_target(f.t, roll=math.radians(-15.0), pitch=0.07, throttle=0.6)
        t_last = f.t
        f.step()
    before = f.run(2.8)
    assert all(abs(out.roll - math.radians(-15.0)) < 1e-9 for _, _, out in before)
    f.run(0.4)  # 3 s after the last target (ArduPlane 4.5/4.6: hard-coded 3 s)
    assert f.t - t_last > 3.0 and f.nav.guided_timed_out
    f.run(40.0)
    rows = f.run(60.0)
    d = [_dist(tr, wp[:2]) for _, tr, _ in rows]
    assert max(abs(x - 60.0) for x in d) < 15.0, (min(d), max(d))
    assert max(abs(tr.z - wp[2]) for _, tr, _ in rows) < 10.0


def test_guided_axes_time_out_one_by_one_and_reposition_moves_the_waypoint() -> None:
    f = Flight()
    f.enter("guided")
    f.nav.attitude_target(f.t, roll=0.2)
    f.run(2.0)
    f.nav.attitude_target(f.t, pitch=0.05)
    f.run(1.5)
    fresh = f.nav.guided_axes_fresh(f.t)
    assert fresh == {"roll": False, "pitch": True, "throttle": False}
    f.params["GUIDED_TIMEOUT"] = 10.0  # 4.7's parameter
    assert f.nav.guided_axes_fresh(f.t)["roll"]
    f.nav.reposition(f.t, 500.0, 400.0, 120.0)
    assert f.nav.guided_wp == (500.0, 400.0, 120.0) and f.nav.center == (500.0, 400.0)


def test_rtl_reaches_home_and_loiters_at_rtl_altitude() -> None:
    f = Flight(init=FixedWingInit(x=700.0, y=500.0, altitude_m=70.0, heading_deg=90.0))
    f.nav.set_home(0.0, 0.0, 0.0, 0.0)
    f.enter("rtl")
    f.run(90.0)
    rows = f.run(60.0)
    d = [_dist(tr, (0.0, 0.0)) for _, tr, _ in rows]
    assert max(abs(x - 60.0) for x in d) < 15.0, (min(d), max(d))
    assert abs(np.mean([tr.z for _, tr, _ in rows]) - 100.0) < 5.0  # RTL_ALTITUDE


def test_px4_rtl_descends_over_home_and_lands_in_a_corkscrew() -> None:
    f = Flight("px4", init=FixedWingInit(x=700.0, y=500.0, altitude_m=70.0, heading_deg=90.0),
               params={"EKF2_EV_CTRL": 1})
    f.nav.set_home(0.0, 0.0, 0.0, 0.0)
    f.enter("rtl")
    touchdown = None
    for _ in range(int(300.0 / PERIOD)):
        f.step()
        if touchdown is None and f.fw.on_ground:
            touchdown = f.fw.truth()
        if not f.armed:
            break
    assert f.nav.behaviour == "land" and touchdown is not None
    # off the NAV_LOITER_RAD circle along the flare's tangent, then the belly slide
    assert _dist(touchdown, (0.0, 0.0)) < 150.0
    assert _dist(f.fw.truth(), (0.0, 0.0)) < 200.0 and f.fw.ground_state == "parked"
    landed_t = [t for t, e in f.events if e == "Landed"][0]
    disarm_t = [t for t, e in f.events if e == "Auto disarmed"][0]
    assert abs(disarm_t - landed_t - 2.0) < 0.1  # COM_DISARM_LAND


def test_px4_offboard_loss_takes_the_configured_action() -> None:
    # 0-2 are the manual modes even without RC (PX4 1.15/1.16, navigation.py's doc).
    for act, want in ((0, "position"), (1, "altitude"), (3, "rtl"), (5, "loiter"),
                      (4, "land")):
        f = Flight("px4", params={"COM_OBL_RC_ACT": float(act), "EKF2_EV_CTRL": 1})
        f.enter("offboard")
        for _ in range(int(3.0 / PERIOD)):
            f.nav.attitude_target(f.t, roll=0.1, pitch=0.05, throttle=0.55)
            f.step()
        f.run(0.9)
        assert f.nav.behaviour == "offboard"
        f.run(0.3)  # COM_OF_LOSS_T 1 s
        assert f.nav.behaviour == want, act
        assert any(e.startswith("Failsafe activated: offboard lost") for _, e in f.events)


def test_px4_position_after_offboard_loss_flies_the_heading_on_at_its_altitude() -> None:
    """COM_OBL_RC_ACT 0 without RC: FW Position mode with the sticks centred holds the
    heading it had on a straight line and the altitude: it flies on, away."""
    f = Flight("px4", init=FixedWingInit(x=0.0, y=0.0, altitude_m=100.0, heading_deg=60.0),
               params={"EKF2_EV_CTRL": 1})
    f.enter("offboard")
    for _ in range(int(3.0 / PERIOD)):  # wings level, the trim pitch and throttle
        f.nav.attitude_target(f.t, roll=0.0, pitch=0.05, throttle=0.6)
        f.step()
    yaw_lost = f.fw.truth().yaw
    f.run(1.2)
    assert f.nav.behaviour == "position" and f.nav.hold_line is not None
    x0, y0, psi = f.nav.hold_line
    assert abs(math.degrees(math.remainder(psi - yaw_lost, math.tau))) < 3.0  # locked at once
    rows = f.run(60.0)
    ex, ny = math.sin(psi), math.cos(psi)
    cross = [abs((tr.x - x0) * ny - (tr.y - y0) * ex) for _, tr, _ in rows[-1000:]]
    along = [(tr.x - x0) * ex + (tr.y - y0) * ny for _, tr, _ in rows]
    # The line is tracked on the estimate (dead reckoning in the wind after the last fix
    # counts in); the truth stays near it and keeps going.
    assert max(cross) < 30.0, max(cross)
    assert along[-1] > 60.0 * 15.0 and all(b > a for a, b in zip(along[::25], along[25::25],
                                                                  strict=False))
    assert max(abs(tr.z - 100.0) for _, tr, _ in rows) < 10.0
    assert any(e == "Failsafe activated: offboard lost, Position" for _, e in f.events)


# -- landing ------------------------------------------------------------------------------
def test_landing_touches_down_near_the_runway_and_stops_then_disarms() -> None:
    f = Flight(init=FixedWingInit(x=0.0, y=0.0, altitude_m=60.0, heading_deg=0.0),
               params={"LAND_DISARMDELAY": 5.0})
    f.enter("loiter", center=(250.0, 250.0))
    f.run(20.0)
    f.enter("land")
    touchdown = None
    stopped = None
    for _ in range(int(200.0 / PERIOD)):
        out = f.step()
        tr = f.fw.truth()
        if touchdown is None and f.fw.on_ground:
            touchdown = (tr.x, tr.y, f.t)
        if touchdown is not None and out.landed and stopped is None:
            stopped = (tr.x, tr.y, f.t)
        if not f.armed:
            break
    assert touchdown is not None and stopped is not None
    # along the take-off heading (north) through home, on the runway line
    assert abs(touchdown[0]) < 15.0 and -60.0 < touchdown[1] < 120.0, touchdown
    assert abs(stopped[0]) < 15.0 and stopped[1] < touchdown[1] + 60.0, stopped
    assert f.fw.ground_state == "parked" and f.fw.truth().z == 0.0
    disarm_t = [t for t, e in f.events if e == "Auto disarmed"]
    landed_t = [t for t, e in f.events if e == "Landed"]
    assert disarm_t and abs(disarm_t[0] - landed_t[0] - 5.0) < 0.1
    assert not f.armed


# -- the estimate -------------------------------------------------------------------------
def test_dead_reckoning_after_external_nav_stays_within_10_m() -> None:
    """Loitering in 5 m/s of wind: the turns let the estimate learn the wind, the pitot
    scale and the compass error apart (nav_estimate.py). Over seeds 0-19 the worst error
    of the minute is 1.8-4.5 m (median 2.7 m; before the joint model, which learnt the
    sensor errors as wind, 4.8-20.7 m over seeds 0-7); asserted at seeds 0-5."""
    for seed in range(6):
        f = Flight(init=FixedWingInit(x=0.0, y=0.0, altitude_m=100.0), seed=seed)
        f.enter("loiter")
        f.run(60.0)
        assert f.est.source(f.t) == "extnav"
        we, wn = f.est.wind
        assert math.hypot(we - WIND[0], wn - WIND[1]) < 1.0  # it learnt the wind
        f.extnav = False
        rows = f.run(60.0)
        assert f.est.source(f.t) == "dead_reckoning"
        err = [math.hypot(tr.x - ex, tr.y - ey)
               for (_, tr, _), (ex, ey) in zip(rows, f.est_track, strict=True)]
        assert max(err) < 10.0, (seed, max(err))
        assert max(err) > 0.5  # honest: it does drift


def test_dead_reckoning_without_wind_knowledge_drifts_with_the_wind() -> None:
    f = Flight(init=FixedWingInit(x=0.0, y=0.0, altitude_m=100.0), extnav=False)
    f.enter("loiter")
    rows = f.run(60.0)
    tr = rows[-1][1]
    # 5 m/s of unknown wind for 60 s: the estimate is some 300 m off
    assert math.hypot(tr.x - f.est.x, tr.y - f.est.y) > 150.0


def _odometry(frame: int, child: int, n: float = 10.0, e: float = 20.0) -> object:
    nan = float("nan")
    return M.MAVLink_odometry_message(0, frame, child, n, e, -50.0, [1.0, 0.0, 0.0, 0.0],
                                      20.0, 0.0, 0.0, 0.0, 0.0, 0.0, [nan] * 21, [nan] * 21)


def test_ardupilot_extnav_rules_frames_and_origin() -> None:
    fw = FixedWing(FixedWingConfig(), np.random.default_rng(0))
    est = NavEstimate("ardupilot", {}, fw.frame, np.random.default_rng(1))
    assert not est.has_position and est.source(0.0) == "none"
    # no EKF origin yet: dropped
    assert not est.odometry(0.0, _odometry(MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD))
    assert not est.vision_position(0.0, M.MAVLink_vision_position_estimate_message(
        0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    assert est.set_origin(fw.frame.lat0_deg, fw.frame.lon0_deg, 0.0)
    assert not est.set_origin(0.0, 0.0, 0.0)  # ignored once an origin exists
    assert not est.odometry(0.0, _odometry(MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD))
    assert not est.has_position
    assert est.odometry(0.0, _odometry(MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD))
    assert est.has_position and (est.x, est.y) == pytest.approx((20.0, 10.0))
    lat, lon = est.lat_lon_deg()
    assert lat > fw.frame.lat0_deg and lon > fw.frame.lon0_deg
    # an origin elsewhere shifts the fixes by the origins' offset
    est2 = NavEstimate("ardupilot", {}, fw.frame, np.random.default_rng(1))
    lat1, lon1 = fw.frame.to_geodetic_deg(100.0, -200.0)
    est2.set_origin(lat1, lon1, 0.0)
    est2.odometry(0.0, _odometry(MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD))
    assert (est2.x, est2.y) == pytest.approx((120.0, -190.0), abs=1e-3)
    # stock VISO_TYPE 0 (backend off) or EK3_SRC1_POSXY 3 (GPS): not used
    for stock in ({"VISO_TYPE": 0.0}, {"VISO_TYPE": 1.0, "EK3_SRC1_POSXY": 3.0,
                                       "EK3_SRC1_VELXY": 3.0}):
        est3 = NavEstimate("ardupilot", stock, fw.frame, np.random.default_rng(1))
        est3.set_origin(fw.frame.lat0_deg, fw.frame.lon0_deg, 0.0)
        assert not est3.odometry(0.0, _odometry(MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD))
        assert not est3.has_position
    set_up = {"VISO_TYPE": 1.0, "EK3_SRC1_POSXY": 6.0, "EK3_SRC1_VELXY": 6.0}
    est4 = NavEstimate("ardupilot", set_up, fw.frame, np.random.default_rng(1))
    est4.set_origin(fw.frame.lat0_deg, fw.frame.lon0_deg, 0.0)
    assert est4.odometry(0.0, _odometry(MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD))


def test_px4_external_vision_needs_ekf2_ev_ctrl() -> None:
    fw = FixedWing(FixedWingConfig(), np.random.default_rng(0))
    params: dict[str, float] = {}
    est = NavEstimate("px4", params, fw.frame, np.random.default_rng(1))
    vpe = M.MAVLink_vision_position_estimate_message(0, 5.0, 6.0, -3.0, 0.0, 0.0, 0.0)
    assert not est.vision_position(0.0, vpe)  # EKF2_EV_CTRL default 0: ignored
    assert not est.odometry(0.0, _odometry(MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD))
    params["EKF2_EV_CTRL"] = 1  # a PARAM_SET on the live table takes effect
    assert est.vision_position(0.0, vpe)
    assert (est.x, est.y) == pytest.approx((6.0, 5.0))
    assert est.odometry(0.1, _odometry(MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD))


def test_airborne_start_is_unchanged_by_the_ground_states() -> None:
    """Without park()/launch() the vehicle is the same JSBSim flight as before."""
    a = FixedWing(FixedWingConfig(), np.random.default_rng(0))
    assert a.ground_state == "air" and not a.on_ground
    for _ in range(500):
        a.step()
    tr = a.truth()
    assert tr.t == pytest.approx(5.0) and 85.0 < tr.z < 105.0 and tr.airspeed > 18.0
