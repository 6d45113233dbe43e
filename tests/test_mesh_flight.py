"""A fixed-wing flying on its own estimate: SMACOF fixes from RF ranges over the mesh."""

import numpy as np
import pytest

from companion.flight import Mission
from companion.vehicle import load_vehicle_config
from sitl.missions.track_metrics import evaluate_track
from sitl.world.mesh_world import MeshWorld

FW = 101
LEG = Mission.from_points([(0, 100, 100), (0, 2100, 100), (250, 2100, 100), (250, 100, 100)])


def build(seed: int) -> MeshWorld:
    w = MeshWorld(seed=seed)
    for i, (x, y) in enumerate([(-25, -25), (25, -25), (25, 25), (-25, 25)]):
        w.add_anchor(1 + i, (x, y, 10.0))
    k = 11
    for y in (350, 750, 1150, 1550, 1950):
        for x in (-150, 400):
            w.add_relay(k, (x, y, 40.0))
            k += 1
    w.add_fixed_wing(FW, LEG, load_vehicle_config(), (0.0, 0.0, 0.0))
    return w


def fly(w: MeshWorld, outage: tuple[float, float] | None = None) -> np.ndarray:
    fw = w.agents[FW]
    rows = []

    def on_step(t: float) -> None:
        tr = fw.member.shim.truth()
        rows.append((t, tr.x, tr.y, tr.z, tr.airspeed))
        if outage is not None and outage[0] <= t < outage[1]:
            w.ranging_off.add(FW)
        else:
            w.ranging_off.discard(FW)

    w.run(240.0, until=lambda: fw.companion.finished, on_step=on_step)
    return np.asarray(rows)


@pytest.fixture(scope="module")
def clean_flight():
    w = build(seed=5)
    return w, fly(w)


@pytest.mark.sitl
def test_flies_straight_and_back_on_its_own_estimate(clean_flight):
    w, truth = clean_flight
    fw = w.agents[FW]
    assert fw.companion.finished
    # Nothing but SMACOF fixes reach the filter: no truth in the loop.
    assert fw.companion.fix_source is fw.mesh
    m = w.metrics(fw)
    assert m.fixes > 100
    assert m.loc_rmse_m <= 10.0
    track = evaluate_track(truth[:, 1], truth[:, 2], truth[:, 3], truth[:, 4], LEG,
                           fw.companion.radius, fw.companion.path.lead)
    assert track.cross_track_max_m <= 20.0
    assert track.turn_overshoot_max_m <= 20.0
    assert 0.0 < m.in_range_pct <= 100.0


@pytest.mark.sitl
def test_dead_reckoning_grows_without_ranges_and_recovers():
    w = build(seed=6)
    off, on = 60.0, 90.0
    fly(w, outage=(off, on))
    err = np.asarray(w.agents[FW].err)
    t, e = err[:, 0], err[:, 1]
    before = e[(t > off - 20) & (t < off)].max()
    during = e[(t > off) & (t < on)].max()
    assert during > 2.0 * before and during > 10.0  # dead reckoning drifts
    after = e[(t > on + 30) & (t < on + 60)]
    assert after.max() <= 10.0  # back within 30 s of the ranges returning


@pytest.mark.sitl
def test_world_log_reports_link_statistics(clean_flight, tmp_path):
    w, _ = clean_flight
    rep = w.write_report(tmp_path / "world.json")
    m = rep["fixed_wings"]["fw101"]
    for key in ("in_range_pct", "delivered_pct", "gt5_relays_pct", "gt5_in_range_pct",
                "loc_rmse_m"):
        assert 0.0 <= m[key] <= 100.0 or key == "loc_rmse_m"
    # The leg stays inside relay coverage: connected nearly all the time, and the lossy
    # channel delivers less than the geometry allows.
    assert m["in_range_pct"] >= 90.0
    assert m["delivered_pct"] <= m["in_range_pct"] + 1e-9
    assert (tmp_path / "world.json").stat().st_size > 100
    assert rep["radio"]["fw101"]["sent"] > 0


def test_moving_relay_announces_its_predicted_position_as_a_tier3_reference():
    """A relay ordered to move keeps announcing where its straight-line transit puts it
    (Tier 3, TRANSIT_STD_M); the simulated quadrotor is within that of it all the way."""
    from companion import wire
    from companion.agent import TRANSIT_STD_M

    w = MeshWorld(seed=3)
    for i, (x, y) in enumerate([(-25, -25), (25, -25), (25, 25), (-25, 25)]):
        w.add_anchor(1 + i, (x, y, 10.0))
    relay = w.add_relay(11, (0.0, 300.0, 40.0), speed_mps=10.0)
    heard: list[wire.PositionEstimate] = []
    w.base.on(wire.PositionEstimate, lambda m: heard.append(m) if m.agent == 11 else None)
    truth: dict[float, tuple[float, float]] = {}

    def on_step(t: float) -> None:
        if abs(t - 10.0) < 1e-6:
            w.base.send(w.base.make(wire.RelayReposition, t=t, target=11, config=1,
                                    x=300.0, y=300.0, z=40.0))
        tr = relay.member.shim.truth()
        truth[round(t, 2)] = (tr.x, tr.y)

    w.run(60.0, on_step=on_step)
    moving = [m for m in heard if 11.0 <= m.t <= 40.0]
    assert len(moving) >= 20
    assert all(m.tier == 3 and m.cov_xx == TRANSIT_STD_M**2 for m in moving)
    errs = [np.hypot(m.x - truth[round(m.t, 2)][0], m.y - truth[round(m.t, 2)][1])
            for m in moving]
    assert max(errs) < TRANSIT_STD_M, max(errs)
    assert max(m.x for m in moving) > 250.0  # it did move along the way
    settled = [m for m in heard if m.t >= 50.0]
    assert settled and all(m.tier in (2, 3) and abs(m.x - 300.0) < 1e-6 for m in settled)


@pytest.mark.sitl
def test_filter_knocked_off_by_a_wrong_velocity_recovers_through_the_gate():
    """A wrong velocity makes every later fix look like an outlier to the innovation gate;
    a run of rejected fixes that agree with each other restarts the filter instead of
    locking it out for good."""
    w = build(seed=2)
    fw = w.agents[FW]
    errs = []

    def on_step(t: float) -> None:
        c = fw.companion
        if abs(t - 20.0) < 1e-6:
            c.kf.kf.x[1] += 8.0  # 8 m/s of velocity error, east
        if t >= 20.0 and abs(t - round(t)) < 1e-6:
            tr = fw.member.shim.truth()
            x, y = c.kf.position
            errs.append(np.hypot(x - tr.x, y - tr.y))

    w.run(60.0, on_step=on_step)
    assert max(errs[:8]) > 20.0                      # it was knocked off...
    assert fw.mesh.stats.filter_resets >= 1
    assert max(errs[-15:]) < 10.0                    # ...and is back on its fixes


#: Where the fixed-wing of the ground-station loss test circles first: its circle within
#: radio range of the base (500 m).
START_Y = 250.0


class _BeatingStation:
    """A ground station that only sends its heartbeat, once a second until ``until``."""

    def __init__(self, world: MeshWorld, until: float) -> None:
        self.world, self.until, self.next_t = world, until, 0.0
        self.received: list = []

    def set_time(self, t: float) -> None:
        pass

    def on_radar(self, scan) -> None:
        pass

    def tick(self, t: float) -> None:
        from companion import wire

        if t < self.until and t >= self.next_t:
            self.next_t = t + 1.0
            node = self.world.base
            node.send(node.make(wire.State, t=t, role=int(wire.Role.BASE), x=0.0, y=0.0, z=2.0))


@pytest.mark.parametrize("beats_until", [10.0, 0.0])
def test_an_in_process_fixed_wing_the_station_falls_silent_on_goes_to_loiter_over_the_base(
        beats_until):
    """As the companion process does (``failsafe.gcs_loss_s``, ``finish``): with no plan
    being flown, a fixed-wing whose station's heartbeat stops goes to loiter over the base
    once the silence has lasted ``gcs_loss_s``; one that never heard a heartbeat has
    nothing to lose and circles on where it is."""
    import msgspec

    from companion.gcs_watch import FailsafeConfig

    loss_s = 5.0
    vehicle = msgspec.structs.replace(load_vehicle_config(),
                                      failsafe=FailsafeConfig(gcs_loss_s=loss_s))
    w = MeshWorld(seed=4)
    for i, (x, y) in enumerate([(-25, -25), (25, -25), (25, 25), (-25, 25)]):
        w.add_anchor(1 + i, (x, y, 10.0))
    fw = w.add_fixed_wing(FW, None, vehicle, (0.0, START_Y, 0.0), plan_radius=80.0)
    w.attach_station(_BeatingStation(w, beats_until))
    lost_at: list[float] = []

    def on_step(t: float) -> None:
        if fw.plans is not None and fw.plans.at_base and not lost_at:
            lost_at.append(t)

    w.run(60.0, on_step=on_step)
    mission = fw.companion.mission
    if beats_until == 0.0:
        assert not lost_at and fw.gcs is not None and fw.gcs.losses == 0
        assert mission is None  # circling where it started, as it was
        return
    centre = np.asarray(mission.waypoints)[:, :2].mean(axis=0)
    assert fw.gcs is not None and fw.gcs.losses == 1
    # The last heartbeat at t = 9 s: lost 5 s later (within a step of the world).
    assert lost_at and lost_at[0] == pytest.approx(9.0 + loss_s, abs=0.1)
    assert np.allclose(centre, (0.0, 0.0), atol=1.0)  # the base's loiter
    tr = fw.member.shim.truth()
    assert np.hypot(tr.x, tr.y) < 2.5 * 80.0 * np.sqrt(2) + 30.0, (tr.x, tr.y)
