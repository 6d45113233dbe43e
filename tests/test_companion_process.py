"""The companion process as an object: its seams resolved by name, its roles one enum, its
plans flown through PlanFollower (no autopilot, no fleet: memory buses, a silent UDP port)."""

import socket

import msgspec
import pytest

from albatross import cli
from albatross.nodes import role_of
from albatross.roles import Role
from albatross.scenario import default_scenario
from companion import registry, wire
from companion.bus import MemoryHub, open_bus, send, subscribe_messages
from companion.camera import CameraContext, FrameSource, camera_factory
from companion.phases import Phase
from companion.process import CompanionOptions, CompanionProcess

R = msgspec.structs.replace


def _silent_udp() -> str:
    """A MAVLink connection string to a port nobody answers on (the link just waits)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"udpout:127.0.0.1:{s.getsockname()[1]}"


def test_one_role_type_from_the_fleet_the_wire_and_the_command_line():
    s = default_scenario()
    assert wire.Role is Role
    assert role_of(s, s.fleet.fixed_wings[0]) is Role.FIXED_WING
    assert role_of(s, s.fleet.relays[0]) is Role.RELAY
    assert role_of(s, s.fleet.anchors[0].id) is Role.ANCHOR
    assert role_of(s, "base") is Role.BASE
    assert Role.from_label("fixedwing") is Role.FIXED_WING and Role.RELAY.label == "relay"
    with pytest.raises(ValueError, match="zz9"):
        role_of(s, "zz9")
    with pytest.raises(ValueError, match="fixedwing"):
        Role.from_label("plane")


def test_the_sim_camera_and_the_sim_radio_resolve_through_their_entry_points():
    from sitl.radio.client import SimRadioBus
    from sitl.vision.scene_camera import SceneCamera, open_scene_camera

    assert "sim" in registry.registered(registry.CAMERAS)
    assert "sim-radio" in registry.registered(registry.BUS_WRAPPERS)
    assert camera_factory("sim") is open_scene_camera
    hub = MemoryHub()
    inner = hub.connect(101)
    radio = registry.wrap_bus("sim-radio", inner, 101, "--sim-radio")
    assert isinstance(radio, SimRadioBus) and radio.inner is inner and radio.node_id == 101
    cam = open_scene_camera(CameraContext(clock=lambda: 0.0, vehicle="fw2", bus=inner,
                                          bus_wrappers=("sim-radio",)))
    assert isinstance(cam, SceneCamera) and isinstance(cam, FrameSource)
    assert cam.name == "fw2" and cam.read() is None  # no scene from a world yet
    with pytest.raises(ValueError, match="--sim-radio"):
        open_scene_camera(CameraContext(clock=lambda: 0.0, bus=inner))
    # The process resolves both by name before it opens anything.
    proc = CompanionProcess(CompanionOptions(bus="memory://x", sim_radio=True, camera="sim"))
    assert proc.camera is open_scene_camera and proc._wrap == [SimRadioBus]
    assert proc.endpoint is None and proc.mesh is None


def test_a_camera_spec_is_an_index_a_url_or_a_registered_name():
    for spec in ("0", "rtsp://10.0.0.2/cam", "video.mp4"):
        f = camera_factory(spec)
        assert f.func.__name__ == "_video_capture" and f.args == (int(spec) if spec == "0"
                                                                  else spec,)
    with pytest.raises(ValueError) as e:
        camera_factory("simm")
    assert "--camera `simm`" in str(e.value) and "registered: sim" in str(e.value)


def test_an_unregistered_camera_is_a_clear_error_naming_the_option_and_the_cameras(capsys):
    assert cli.main(["companion", "--camera", "nosuch", "--bus", "memory://",
                     "--mavlink", _silent_udp()]) == 2
    err = capsys.readouterr().err
    assert "--camera `nosuch`" in err and "albatross.cameras" in err
    assert "registered: sim" in err and "Traceback" not in err


def test_the_base_is_not_a_vehicle(capsys):
    assert cli.main(["companion", "--vehicle", "base"]) == 2
    assert "ground station" in capsys.readouterr().err


def test_the_process_flies_a_plan_heard_on_the_mesh_and_acknowledges_every_copy(capsys):
    bus = "memory://test-companion-process-plan"  # a hub of this test's own
    station = open_bus(bus, 0)
    heard: list[wire.Message] = []
    subscribe_messages(station, heard.append)
    opts = CompanionOptions(vehicle="fw1", bus=bus, mavlink=_silent_udp(), await_plan=True,
                            sim_time=True, duration=1.0)
    proc = CompanionProcess(opts)
    assert (proc.role, proc.node_id, proc.hold) == (Role.FIXED_WING, 101, None)
    proc.build()
    try:
        assert proc.follower is not None and proc.mesh is not None and proc.phases is not None
        # Nothing heard of the autopilot: on the ground as far as anyone knows, not engaged.
        assert proc._own_state().mode == wire.Mode.IDLE
        h0 = wire.Plan(sender=0, seq=1, t=0.0, target=101, plan_id=1, half=0,
                       waypoints=[(0.0, 0.0, 100.0), (0.0, 500.0, 100.0)])
        h1 = R(h0, seq=2, half=1, waypoints=[(100.0, 500.0, 100.0)])
        for m in (h0, h1, R(h1, seq=3)):  # both halves, then a repeat
            send(station, m)
            assert proc.step()
        station.poll()
        assert proc.companion is not None and proc.companion.mission is not None
        assert len(proc.companion.mission.waypoints) == 3
        assert proc._own_state().mode == wire.Mode.IDLE  # the plan is had, not flown
        proc.phases.phase = Phase.ENGAGED  # (what an engaged link's telemetry makes it)
        assert proc._own_state().mode == wire.Mode.SEARCH
        acks = [m for m in heard if isinstance(m, wire.Command)
                and m.code == wire.CommandCode.PLAN_RECEIVED]
        assert [a.params for a in acks] == [[1.0], [1.0]]  # the plan and its repeat
    finally:
        proc.shutdown()
        station.close()
    out = capsys.readouterr().out
    assert "companion: flying plan 1 (3 waypoints)" in out
    assert proc.summary() == ["companion: done at t=0.0 s, finished=False"]


def test_a_hover_vehicle_needs_a_position_unless_it_is_a_surveyed_anchor():
    s = default_scenario()
    a = s.fleet.anchors[0]
    proc = CompanionProcess(CompanionOptions(vehicle=a.id), s)
    assert proc.role is Role.ANCHOR and proc.hold == (a.x, a.y, a.z)
    with pytest.raises(ValueError, match="a relay needs --position"):
        CompanionProcess(CompanionOptions(vehicle=s.fleet.relays[0]), s)
    with pytest.raises(ValueError, match="an? anchor needs --position"):
        CompanionProcess(CompanionOptions(role=Role.ANCHOR), s)
