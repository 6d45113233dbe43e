"""Control a pilot can trust: the companion takes control only when told, reports each
release once, is never re-engaged unasked; the flight phases; never an ARM in flight.

The vehicle is the real companion process (``CompanionProcess``) on a memory mesh with the
real ``GroundStation``; its autopilot link is a recording stand-in (the telemetry it shows
set by the test), so these tests pin the process's and the station's side whatever the
link's own engagement logic does (that has its own tests)."""

from __future__ import annotations

import socket
import uuid

import msgspec
import pytest

from albatross.scenario import default_scenario
from companion import process as process_module
from companion import wire
from companion.bus import open_bus
from companion.link import AutopilotLink, ControlState, Release, ReleaseCause
from companion.mesh import MeshNode, MeshRouter
from companion.phases import FlightPhases, Order, Phase, Telemetry, reason_code
from companion.process import CompanionOptions, CompanionProcess
from groundstation import local_wire as op
from groundstation.cli.groundstation import StationProcess
from groundstation.cli.vehicle import CommandClient
from groundstation.control import VehicleControl
from groundstation.station import GroundStation

FW1 = 101


def _silent_udp() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"udpout:127.0.0.1:{s.getsockname()[1]}"


class FakeLink(AutopilotLink):
    """The real link on the process's endpoint, its control and operator calls recorded and
    its telemetry what the test says."""

    armed = False
    in_air: bool | None = None
    mode_name: str | None = None
    mode: int | None = None
    connected = True
    landed_state = None
    relative_alt = None

    def __init__(self, endpoint, clock, **kw) -> None:
        super().__init__(endpoint, clock, target_system=kw.get("target_system", 1))
        self.calls: list[str] = []
        self.on_release = None

    def fly(self, *, armed: bool, in_air: bool | None, mode_name: str | None = None,
            mode: int | None = None, control: ControlState = ControlState.IDLE) -> None:
        self.armed, self.in_air, self.mode_name, self.mode = armed, in_air, mode_name, mode
        self.control = control

    def engage(self) -> bool:
        self.calls.append("engage")
        return True

    def release(self, reason: str, cause: ReleaseCause = ReleaseCause.OPERATOR) -> None:
        self.calls.append("release")
        self.control = ControlState.RELEASED
        if self.on_release is not None:
            self.on_release(Release(cause, reason))

    def arm(self) -> bool:
        self.calls.append("arm")
        return True

    def takeoff(self, altitude_m: float | None = None) -> bool:
        self.calls.append("takeoff")
        return True

    def return_to_launch(self) -> bool:
        self.calls.append("return")
        return True

    def land(self) -> bool:
        self.calls.append("land")
        return True

    def command(self, command: int, *params: float, **kw) -> bool:  # type: ignore[override]
        self.calls.append(f"command {command}")
        return True


@pytest.fixture
def fake_links(monkeypatch):
    made: list[FakeLink] = []

    def new_link(endpoint, clock, **kw):
        made.append(FakeLink(endpoint, clock, **kw))
        return made[-1]

    monkeypatch.setattr(process_module, "AutopilotLink", new_link)
    return made


class Mesh:
    """A real ground station (node 0, ``engage`` on) and fixed-wing fw1's companion process
    on one memory hub; ``run`` steps both on the station's time."""

    def __init__(self, fake_links: list[FakeLink], **opts) -> None:
        bus = f"memory://test-phases-{uuid.uuid4().hex}"
        self.node = MeshNode(open_bus(bus, 0), MeshRouter(0, relay=False))
        self.gs = GroundStation(default_scenario(), self.node, engage=True)
        self.sent: list[wire.Command] = []  # the station's commands
        real_send = self.node.send

        def send(msg):
            if isinstance(msg, wire.Command):
                self.sent.append(msg)
            real_send(msg)

        self.node.send = send  # type: ignore[method-assign]
        self.heard: list[wire.Command] = []  # commands the station heard
        self.node.on(wire.Command, self.heard.append)
        self.proc = CompanionProcess(CompanionOptions(
            vehicle="fw1", bus=bus, mavlink=_silent_udp(), await_plan=True, sim_time=True,
            **opts))
        self.proc.build()
        self.link = fake_links[-1]
        self.t = 0.0

    def run(self, seconds: float, dt: float = 0.5) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.gs.set_time(self.t)
            self.node.poll()
            self.gs.tick(self.t)
            self.proc.step()
            self.t += dt
        self.node.poll()

    def close(self) -> None:
        self.proc.shutdown()
        self.node.close()

    def released(self) -> list[wire.Command]:
        return [m for m in self.heard if m.code == wire.CommandCode.RELEASED]

    def engages(self) -> list[wire.Command]:
        return [m for m in self.sent if m.code == wire.CommandCode.ENGAGE and m.target == FW1]


# -- the wire ---------------------------------------------------------------------------------
def test_engage_and_released_are_checked_on_receipt():
    ok = [wire.Command(sender=0, seq=1, target=FW1, code=wire.CommandCode.ENGAGE,
                       params=[7.0]),
          wire.Command(sender=FW1, seq=2, target=0, code=wire.CommandCode.RELEASED,
                       params=[float(wire.ReleaseReason.MODE_CHANGE), float(6 << 16)])]
    for m in ok:
        assert wire.decode_strict(wire.encode(m), wire.key_for(m)) == m
    # PX4's AUTO.LOITER word (4 << 16 | 3 << 24) is a valid custom_mode.
    wire.Command(sender=FW1, seq=3, target=0, code=wire.CommandCode.RELEASED,
                 params=[1.0, float(4 << 16 | 3 << 24)])
    bad = [(wire.CommandCode.RELEASED, [99.0, 0.0]),  # no such reason
           (wire.CommandCode.RELEASED, [1.0]),  # no mode
           (wire.CommandCode.RELEASED, [1.0, 2.5]),
           (wire.CommandCode.RELEASED, [1.0, -1.0]),
           (wire.CommandCode.ENGAGE, [1.0, 2.0]),
           (wire.CommandCode.ENGAGE, []),  # an order without its id
           (wire.CommandCode.RELEASED, [11.0, 0.0]),
           (wire.CommandCode.ARM, [0.5])]
    for code, params in bad:
        with pytest.raises(ValueError):
            wire.Command(sender=0, seq=4, target=FW1, code=code, params=params)
        # and a receiver drops the bytes a bad sender would put on the air
        raw = msgspec.msgpack.encode([wire.WIRE_VERSION, int(wire.Kind.COMMAND), 0, 4, 0, 0.0,
                                      FW1, int(code), params])
        assert wire.decode(raw) is None


def test_release_reasons_from_the_links_typed_cause():
    cases = {ReleaseCause.MODE_CHANGE: wire.ReleaseReason.MODE_CHANGE,
             ReleaseCause.DISARMED: wire.ReleaseReason.DISARMED,
             ReleaseCause.NOT_AIRBORNE: wire.ReleaseReason.NOT_AIRBORNE,
             ReleaseCause.REFUSED: wire.ReleaseReason.REFUSED,
             ReleaseCause.NO_ANSWER: wire.ReleaseReason.NO_ANSWER,
             ReleaseCause.NOT_READY: wire.ReleaseReason.NOT_READY,
             ReleaseCause.OPERATOR: wire.ReleaseReason.OPERATOR,
             ReleaseCause.LINK_LOST: wire.ReleaseReason.LINK_LOST}
    assert set(cases) == set(ReleaseCause)
    for cause, code in cases.items():
        assert reason_code(cause) is code
    # The text is not read: a refused switch is not told as the pilot's mode change, an
    # unanswered one not as a lost link.
    assert reason_code(Release(ReleaseCause.REFUSED, "mode change to GUIDED refused: "
                                                     "FAILED")) is wire.ReleaseReason.REFUSED
    assert reason_code(Release(ReleaseCause.NO_ANSWER, "no answer to the GUIDED switch "
                                                       "(link timeout)")) is \
        wire.ReleaseReason.NO_ANSWER
    # The wire keeps its numbers; the new reasons come after them.
    assert [int(r) for r in wire.ReleaseReason] == list(range(11))


# -- the phases -------------------------------------------------------------------------------
def _tel(armed=True, in_air=True, mode=None, control="IDLE", **kw) -> Telemetry:
    return Telemetry(armed=armed, in_air=in_air, mode_name=mode, control=control, **kw)


@pytest.mark.parametrize("names", [
    # ArduPlane: TAKEOFF mode, GUIDED, RTL, a landing flown in AUTO
    ("FBWA", "TAKEOFF", "LOITER", "GUIDED", "RTL", "AUTO"),
    # PX4: AUTO.TAKEOFF, OFFBOARD, AUTO.RTL, AUTO.LAND
    ("AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD", "AUTO.RTL", "AUTO.LAND"),
])
def test_a_flight_goes_through_every_phase(names):
    ground, takeoff, loiter, offboard, rtl, land = names
    p = FlightPhases(takeoff_altitude_m=50.0)
    seen = [p.phase]

    def step(tel, order=None):
        if order is not None:
            assert p.allows(order, tel)[0], order
            p.ordered(order)
        if p.update(tel) is not None:
            seen.append(p.phase)
        return p.phase

    assert step(_tel(armed=False, in_air=None, mode=ground)) is Phase.ON_GROUND  # unknown
    assert step(_tel(armed=False, in_air=False, mode=ground)) is Phase.ON_GROUND
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.IDLE
    step(_tel(armed=False, in_air=False, mode=ground), Order.ARM)
    assert step(_tel(armed=True, in_air=False, mode=takeoff), Order.TAKEOFF) is Phase.TAKEOFF
    assert step(_tel(in_air=True, mode=takeoff, altitude_m=20.0)) is Phase.TAKEOFF
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.TAKEOFF
    assert step(_tel(in_air=True, mode=loiter, altitude_m=50.0)) is Phase.AIRBORNE
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.LOITER
    assert step(_tel(mode=loiter, control="ENGAGING"), Order.ENGAGE) is Phase.AIRBORNE
    assert step(_tel(mode=offboard, control="ENGAGED")) is Phase.ENGAGED
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.SEARCH  # the plan's
    assert p.wire_mode(wire.Mode.TRANSIT) is wire.Mode.TRANSIT
    p.released()
    assert step(_tel(mode=rtl, control="RELEASED"), Order.RETURN) is Phase.RETURN
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.RETURN
    assert step(_tel(mode=land, control="RELEASED"), Order.LAND) is Phase.LANDING
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.LANDING
    assert step(_tel(in_air=False, mode=land, control="RELEASED")) is Phase.LANDED
    assert step(_tel(armed=False, in_air=False, mode=land)) is Phase.LANDED  # disarmed itself
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.LANDED
    assert seen == [Phase.ON_GROUND, Phase.TAKEOFF, Phase.AIRBORNE, Phase.ENGAGED,
                    Phase.RETURN, Phase.LANDING, Phase.LANDED]
    # Armed again on the runway: on the ground, not landed.
    step(_tel(armed=False, in_air=False), Order.ARM)
    assert step(_tel(armed=True, in_air=False)) is Phase.ON_GROUND


def test_arduplanes_takeoff_loiter_dipping_below_the_mark_is_not_a_second_takeoff():
    """ArduPlane's TAKEOFF mode loiters on at TKOFF_ALT once it gets there; a dip below
    the 2 m margin in that loiter stays airborne."""
    p = FlightPhases(takeoff_altitude_m=50.0)
    p.ordered(Order.TAKEOFF)
    for alt in (10.0, 30.0, 48.5, 47.0, 49.0, 46.5):
        p.update(_tel(mode="TAKEOFF", altitude_m=alt))
    assert p.history == [Phase.ON_GROUND, Phase.TAKEOFF, Phase.AIRBORNE]


def test_a_pilot_taking_over_leaves_the_vehicle_airborne_and_released():
    p = FlightPhases()
    p.update(_tel(mode="GUIDED", control="ENGAGED"))
    assert p.phase is Phase.ENGAGED
    p.released()
    assert p.update(_tel(mode="FBWA", control="RELEASED")) is Phase.AIRBORNE
    assert p.wire_mode(wire.Mode.SEARCH) is wire.Mode.RELEASED  # not LOITER: not a plan's end
    p.ordered(Order.ENGAGE)  # told again
    assert p.wire_mode(wire.Mode.SEARCH, _tel(mode="FBWA", control="ENGAGING")) is \
        wire.Mode.LOITER
    # A return the autopilot refused: the mode says so, not the order.
    p.ordered(Order.RETURN)
    assert p.update(_tel(mode="LOITER")) is None and p.phase is Phase.AIRBORNE


def test_never_arm_in_flight_nor_when_it_is_not_known_to_be_on_the_ground():
    p = FlightPhases()
    assert p.allows(Order.ARM, _tel(armed=False, in_air=False)) == (True, "")
    for tel in (_tel(armed=True, in_air=True), _tel(armed=False, in_air=True),
                _tel(armed=False, in_air=None), _tel(armed=True, in_air=False)):
        ok, why = p.allows(Order.ARM, tel)
        assert not ok and why
    assert not p.allows(Order.TAKEOFF, _tel(in_air=True))[0]
    assert not p.allows(Order.LAND, _tel(in_air=False))[0]


def test_engage_only_in_free_flight():
    p = FlightPhases(takeoff_altitude_m=50.0)
    # Nothing heard yet: the link decides on the autopilot's first word.
    assert p.allows(Order.ENGAGE, _tel(armed=False, in_air=None)) == (True, "")
    p.update(_tel(armed=False, in_air=False))
    assert p.allows(Order.ENGAGE, _tel(armed=False, in_air=False))[1].startswith(
        "not airborne")
    p.ordered(Order.TAKEOFF)
    p.update(_tel(in_air=True, mode="TAKEOFF", altitude_m=20.0))
    assert p.phase is Phase.TAKEOFF
    ok, why = p.allows(Order.ENGAGE, _tel(in_air=True, mode="TAKEOFF", altitude_m=20.0))
    assert not ok and "climb" in why
    p.update(_tel(in_air=True, mode="TAKEOFF", altitude_m=50.0))  # loitering at TKOFF_ALT
    assert p.allows(Order.ENGAGE, _tel(in_air=True, mode="TAKEOFF")) == (True, "")
    p.update(_tel(in_air=True, mode="RTL"))
    assert p.phase is Phase.RETURN
    assert p.allows(Order.ENGAGE, _tel(in_air=True, mode="RTL")) == (True, "")  # explicit
    p.update(_tel(in_air=True, mode="LAND"))
    assert not p.allows(Order.ENGAGE, _tel(in_air=True, mode="LAND"))[0]
    p.update(_tel(in_air=False, mode="LAND"))
    assert p.phase is Phase.LANDED
    assert not p.allows(Order.ENGAGE, _tel(in_air=False, mode="LAND"))[0]


# -- the companion process and the ground station -----------------------------------------------
def test_engage_from_the_station_reaches_the_link_once_per_order(fake_links, capsys):
    m = Mesh(fake_links)
    try:
        assert m.link.calls == []  # not told: it does not take control
        m.run(3.0)
        assert m.link.calls == [] and m.engages() == []  # no search, no engage
        m.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"), m.t)
        m.run(10.0)
        # Three copies of one order (the lossy mesh), one engage.
        assert len(m.engages()) == 3 and len({c.params[0] for c in m.engages()}) == 1
        assert m.link.calls == ["engage"]
        assert m.proc.companion is not None and m.proc.companion.mission is not None
        # A repeat of the search request engages nothing anew.
        m.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"), m.t)
        m.run(10.0)
        assert len(m.engages()) == 3 and m.link.calls == ["engage"]
    finally:
        m.close()
    assert "companion: engage from the ground station" in capsys.readouterr().out


def test_a_release_is_one_released_the_station_records_and_does_not_undo(fake_links, capsys):
    m = Mesh(fake_links)
    try:
        m.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"), m.t)
        m.run(1.0)  # the first ENGAGE copy is out, two are still to come
        assert m.link.calls == ["engage"]
        m.link.fly(armed=True, in_air=True, mode_name="GUIDED", mode=15,
                   control=ControlState.ENGAGED)
        m.run(1.0)
        assert m.proc.phases is not None and m.proc.phases.phase is Phase.ENGAGED
        assert m.proc._own_state().mode == wire.Mode.SEARCH
        # The pilot switches to FBWA: the link lets go.
        m.link.fly(armed=True, in_air=True, mode_name="FBWA", mode=5,
                   control=ControlState.RELEASED)
        m.link.on_release(Release(ReleaseCause.MODE_CHANGE, "mode FBWA"))
        m.run(30.0)
        rel = m.released()
        assert len(rel) == 1
        assert rel[0].sender == FW1 and rel[0].params == [
            float(wire.ReleaseReason.MODE_CHANGE), 5.0]
        assert [(r.vehicle, r.reason, r.custom_mode) for r in m.gs.control.releases] == [
            ("fw1", "mode_change", 5)]
        assert m.proc.phases.phase is Phase.AIRBORNE
        assert m.proc._own_state().mode == wire.Mode.RELEASED  # its State, as operators see it
        # Not engaged again: the ENGAGE copies still due were dropped, none sent since.
        assert m.link.calls == ["engage"]
        n = len(m.engages())
        assert n < 3
        # Until the operator asks.
        ans = m.gs.vehicle_command(op.VehicleCommand(op.OPERATOR_VERSION, "c1", "fw1",
                                                     "engage"), m.t)
        assert ans.ok and "engage sent to fw1" in ans.message
        m.run(10.0)
        assert m.link.calls == ["engage", "engage"] and len(m.engages()) == n + 3
        assert len(m.released()) == 1
    finally:
        m.close()
    out = capsys.readouterr().out
    assert out.count("companion: released control") == 1 and "mode FBWA" in out


def test_operator_orders_go_to_the_link_arm_only_on_the_ground_never_a_disarm(fake_links,
                                                                              capsys):
    m = Mesh(fake_links)

    def order(command: str, rid: str) -> None:
        assert m.gs.vehicle_command(op.VehicleCommand(op.OPERATOR_VERSION, rid, "fw1",
                                                      command), m.t).ok
        m.run(6.0)

    try:
        m.link.fly(armed=True, in_air=True, mode_name="LOITER", mode=12)
        order("arm", "a1")
        assert m.link.calls == []  # in flight: never armed
        m.link.fly(armed=False, in_air=False, mode_name="FBWA", mode=5)
        m.run(1.0)
        assert m.proc.phases is not None and m.proc.phases.phase is Phase.LANDED
        order("arm", "a2")
        assert m.link.calls == ["arm"]
        order("takeoff", "t1")
        assert m.link.calls == ["arm", "takeoff"]
        m.link.fly(armed=True, in_air=True, mode_name="LOITER", mode=12)
        order("return", "r1")
        order("land", "l1")
        assert m.link.calls == ["arm", "takeoff", "return", "land"]
        # A DISARM on the mesh is refused by the companion: nothing reaches the link.
        m.node.send(m.node.make(wire.Command, t=m.t, target=FW1,
                                code=int(wire.CommandCode.DISARM)))
        m.run(1.0)
        assert m.link.calls == ["arm", "takeoff", "return", "land"]
        bad = m.gs.vehicle_command(op.VehicleCommand(op.OPERATOR_VERSION, "x", "zz9",
                                                     "engage"), m.t)
        assert not bad.ok and "zz9" in bad.message
    finally:
        m.close()
    out = capsys.readouterr().out
    assert "arm refused: in flight" in out and "never disarms" in out


def test_an_engage_refused_on_the_ground_is_a_released_not_airborne(fake_links, capsys):
    m = Mesh(fake_links)
    try:
        m.link.fly(armed=True, in_air=False, mode_name="TAKEOFF", mode=13)
        m.run(1.0)
        m.gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"), m.t)
        m.run(10.0)
        assert "engage" not in m.link.calls
        rel = m.released()
        assert len(rel) == 1 and rel[0].params == [float(wire.ReleaseReason.NOT_AIRBORNE),
                                                   13.0]
        assert len(m.engages()) < 3  # the station stopped sending its copies
    finally:
        m.close()
    assert "engage refused: not airborne" in capsys.readouterr().out


def test_orders_need_an_id_and_late_copies_of_older_orders_are_not_carried_out(fake_links,
                                                                              capsys):
    m = Mesh(fake_links)

    def send(code: wire.CommandCode, *params: float) -> None:
        m.node.send(m.node.make(wire.Command, t=m.t, target=FW1, code=int(code),
                                params=list(params)))
        m.run(0.5)

    try:
        m.link.fly(armed=True, in_air=True, mode_name="LOITER", mode=12)
        m.run(1.0)
        send(wire.CommandCode.RETURN)  # no id: its copies could not be told apart
        assert m.link.calls == []
        send(wire.CommandCode.ENGAGE, 7.0)
        send(wire.CommandCode.ENGAGE, 8.0)
        send(wire.CommandCode.ENGAGE, 7.0)  # a late copy of order 7, after 8
        send(wire.CommandCode.ENGAGE, 8.0)
        assert m.link.calls == ["engage", "engage"]
    finally:
        m.close()
    assert "without an order id ignored" in capsys.readouterr().out


def test_engage_at_start_when_told_and_only_then(fake_links):
    for engage, calls in ((False, []), (True, ["engage"])):
        proc = CompanionProcess(CompanionOptions(vehicle="fw1", mavlink=_silent_udp(),
                                                 engage=engage, duration=0.0))
        proc.build()
        try:
            assert fake_links[-1].calls == calls
        finally:
            proc.shutdown()


def test_the_station_drops_engage_copies_after_a_release_and_never_re_engages():
    c = VehicleControl({FW1: "fw1", 102: "fw2"}, copies=3, period_s=2.0, first_id=5)
    assert c.order([FW1, 102], wire.CommandCode.ENGAGE, 0.0) == 5
    assert [(d["target"], d["params"]) for d in c.due(0.0)] == [(FW1, [5.0]), (102, [5.0])]
    assert c.due(1.0) == []
    rel = wire.Command(sender=FW1, seq=9, t=1.5, target=0, code=wire.CommandCode.RELEASED,
                       params=[float(wire.ReleaseReason.DISARMED), 0.0])
    r = c.on_released(rel, 1.5)
    assert (r.vehicle, r.reason, r.t, r.vehicle_t) == ("fw1", "disarmed", 1.5, 1.5)
    for t in (2.0, 4.0, 6.0, 8.0):
        assert all(d["target"] == 102 for d in c.due(t))
    assert c.pending(FW1) == [] and c.released == 1
    st = c.status(9.0)
    assert [x.vehicle for x in st.releases] == ["fw1"]


def test_the_station_process_answers_operators_and_shows_releases(capsys):
    hub_bus = f"memory://test-phases-station-{uuid.uuid4().hex}"
    inner = open_bus(hub_bus, 0)
    node = MeshNode(inner, MeshRouter(0, relay=False))
    gs = GroundStation(default_scenario(), node, engage=True)
    proc = StationProcess(gs, node, inner, sim=True)
    operator = open_bus(hub_bus, 0xFFFE)
    fw = MeshNode(open_bus(hub_bus, FW1), MeshRouter(FW1, relay=False))
    got: list[wire.Command] = []
    fw.on(wire.Command, got.append)
    client = CommandClient(op.VehicleCommand(op.OPERATOR_VERSION, "q1", "fw1", "engage"))
    operator.subscribe(op.CONTROL_KEY,
                       lambda _k, d: client.on_control(op.decode(d, op.ControlStatus)))
    try:
        assert client.should_ask(0.0)
        operator.publish(op.COMMAND_KEY, op.encode(client.request))
        operator.publish(op.COMMAND_KEY, op.encode(client.request))  # a repeat
        proc.round()
        fw.poll()
        operator.poll()
        lines, rc = client.outcome()
        assert rc == 0 and lines == [gs.control.answers[0].message]
        assert [m.code for m in got] == [wire.CommandCode.ENGAGE]
        fw.send(fw.make(wire.Command, t=3.0, target=0, code=int(wire.CommandCode.RELEASED),
                        params=[float(wire.ReleaseReason.MODE_CHANGE), 5.0]))
        proc._next_status = 0.0
        proc.round()
        operator.poll()
        assert [r.reason for r in client.releases()] == ["mode_change"]
    finally:
        operator.close()
        fw.close()
        node.close()
    out = capsys.readouterr().out
    assert out.count("operator: engage fw1") == 1
    assert "fw1 released control: mode_change" in out
    assert "albatross vehicle fw1 engage" in out


def test_the_operators_search_shows_each_release_once():
    from groundstation.cli.search import SearchFollower

    f = SearchFollower(op.SearchRequest(op.OPERATOR_VERSION, "r1", "parallel"), 100.0, 30.0)
    rel = op.Release("fw2", 102, 12.0, 11.9, "mode_change", 5)
    st = op.ControlStatus(op.OPERATOR_VERSION, 12.5, [rel])
    lines = f.on_control(st)
    assert len(lines) == 1 and "fw2 released control at t=12.0 s: mode_change" in lines[0]
    assert f.on_control(st) == []  # the next status repeats it: not shown again
    assert f.result["releases"] == [{"vehicle": "fw2", "t": 12.0, "reason": "mode_change"}]


def test_in_process_missions_engage_every_vehicle_at_t0():
    from companion.vehicle import load_vehicle_config
    from sitl.world.mesh_world import MeshWorld

    world = MeshWorld(seed=0)
    fw = world.add_fixed_wing(FW1, None, load_vehicle_config(), (0.0, 0.0, 0.0))
    relay = world.add_relay(3, (0.0, 500.0, 30.0))
    assert fw.member.shim.config.start == "airborne"
    links = (fw.companion.link, relay.companion.link)
    assert all(link.control is not ControlState.IDLE for link in links)  # told at t=0
    world.run(3.0)
    assert [link.control for link in links] == [ControlState.ENGAGED] * 2
    assert fw.companion.steps > 0 and world.agents[FW1].mesh.stats.ticks > 0
