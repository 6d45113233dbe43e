"""Who the companion is on the MAVLink network, and what it listens to.

The companion is a component of its vehicle: the autopilot's system id with component 191
(MAV_COMP_ID_ONBOARD_COMPUTER), a HEARTBEAT of an onboard controller, never a ground
station's. It acts only on what its autopilot (the target system's component 1) sends to
everyone or to it, so a ground station sharing the link keeps its own answers. The shim
routes between its channels as ArduPilot and PX4 do (docs/autopilots.md, "Links").
"""

from __future__ import annotations

from typing import Any

import pytest

from albatross.clock import SimClock
from companion.commands import CommandSender
from companion.link import AutopilotLink
from companion.mavio import COMPANION_COMPONENT_ID, MavEndpoint, memory_pipe
from companion.mavio import mavlink2 as M
from companion.process import CompanionOptions, CompanionProcess
from sitl.autopilot.routing import Router
from sitl.autopilot.shim import AutopilotShim, ShimConfig


def wire(msg: Any, src: tuple[int, int] = (1, 1)) -> Any:
    """``msg`` as it arrives from ``src``: packed and parsed (its header ids set)."""
    buf = msg.pack(M.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))
    (out,) = M.MAVLink(None).parse_buffer(buf)
    return out


def _link() -> tuple[AutopilotLink, MavEndpoint, MavEndpoint]:
    a, b = memory_pipe()
    ap = MavEndpoint(a, 1, 1)
    ep = MavEndpoint(b, 1, COMPANION_COMPONENT_ID)
    return AutopilotLink(ep, SimClock(), target_system=1), ap, ep


def test_the_companion_is_the_autopilots_system_with_component_191_and_no_ground_station():
    link, ap, ep = _link()
    link.service()
    (hb,) = [m for m in ap.poll() if m.get_type() == "HEARTBEAT"]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, COMPANION_COMPONENT_ID)
    assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == M.MAV_AUTOPILOT_INVALID
    # 0 is broadcast, 255 is SYSID_MYGCS's default: the companion is neither.
    for bad in (0, 255, 300):
        with pytest.raises(ValueError) as e:
            CompanionProcess(CompanionOptions(system_id=bad))
        assert f"--system-id {bad}" in str(e.value)


def test_only_the_autopilots_traffic_for_the_companion_counts():
    link, _, _ = _link()
    ack = M.MAVLink_command_ack_message
    att = M.MAVLink_attitude_message(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    heard = {
        "autopilot telemetry": (wire(att), True),
        "an ACK for the companion": (wire(ack(176, 0, 0, 0, 1, 191)), True),
        "an ACK to anyone": (wire(ack(176, 0, 0, 0, 0, 0)), True),
        "an ACK for a ground station": (wire(ack(176, 0, 0, 0, 255, 190)), False),
        "an ACK for a MAVSDK": (wire(ack(176, 0, 0, 0, 245, 190)), False),
        "an ACK for another component of ours": (wire(ack(176, 0, 0, 0, 1, 250)), False),
        "a mission count for a ground station": (
            wire(M.MAVLink_mission_count_message(255, 190, 0, 0)), False),
        "another vehicle's ATTITUDE": (wire(att, (2, 1)), False),
        "a gimbal's ATTITUDE": (wire(att, (1, 154)), False),
        "a ground station's heartbeat": (wire(M.MAVLink_heartbeat_message(
            M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), (255, 190)), False),
        "a ground station's command for the companion": (wire(M.MAVLink_command_long_message(
            1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0), (255, 190)), False),
        "our own heartbeat, looped back": (wire(M.MAVLink_heartbeat_message(
            M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
            (1, 191)), False),
    }
    got = {what: link.accepts(m) for what, (m, _) in heard.items()}
    assert got == {what: want for what, (_, want) in heard.items()}


def test_an_ack_addressed_to_a_shared_ground_station_does_not_answer_the_companion():
    """A ground station and the companion on one channel (a router on the companion
    computer) ask the same command at once; the autopilot answers the ground station first."""
    clock = SimClock()
    a, b = memory_pipe()
    ap = MavEndpoint(a, 1, 1)
    ep = MavEndpoint(b, 1, COMPANION_COMPONENT_ID)
    link = AutopilotLink(ep, clock, target_system=1)
    got: list[int] = []
    link.commands.send(M.MAV_CMD_REQUEST_MESSAGE, (148,), on_result=got.append)
    ap.poll()
    ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_FAILED, 0, 0,
                                          255, 190))
    for m in ep.poll():
        link.handle(m)
    assert got == [] and link.commands.busy(M.MAV_CMD_REQUEST_MESSAGE)
    ap.send(M.MAVLink_command_ack_message(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED, 0,
                                          0, 1, COMPANION_COMPONENT_ID))
    for m in ep.poll():
        link.handle(m)
    assert got == [M.MAV_RESULT_ACCEPTED]
    assert isinstance(link.commands, CommandSender)


def test_a_mismatched_system_id_is_named_once(caplog):
    link, _, _ = _link()
    hb = wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING,
                                          M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3), (2, 1))
    with caplog.at_level("WARNING", logger="companion.link"):
        for _ in range(3):
            link.handle(hb)
    lines = [r.getMessage() for r in caplog.records if "system id 2" in r.getMessage()]
    assert len(lines) == 1 and "--system-id" in lines[0]
    assert link.profile is None and link.last_rx is None


# == the shim: who it takes for whom, and its routing ==============================================
def _hb(src: tuple[int, int], mav_type: int) -> Any:
    return wire(M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3), src)


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_the_shim_takes_the_companion_for_an_onboard_computer_never_the_ground_station(
        personality):
    shim = AutopilotShim(ShimConfig(personality=personality))
    shim.handle(_hb((1, 191), M.MAV_TYPE_ONBOARD_CONTROLLER))
    shim.handle(_hb((255, 190), M.MAV_TYPE_GCS))
    assert shim.heartbeats_heard == {("onboard", 1, 191): 1, ("gcs", 255, 190): 1}
    assert shim.heard_summary() == "ground station 255:190 x1, onboard computer 1:191 x1"
    # A companion under SYSID_MYGCS would be ArduPilot's ground station whatever its type:
    # its heartbeats would hide a lost GCS link from the failsafe.
    shim = AutopilotShim(ShimConfig(personality=personality))
    shim.handle(_hb((255, 191), M.MAV_TYPE_ONBOARD_CONTROLLER))
    role = "gcs" if personality == "ardupilot" else "other"
    assert shim.heartbeats_heard == {(role, 255, 191): 1}


def test_with_sysid_enforce_arduplane_hears_its_own_system_and_its_gcs_only():
    shim = AutopilotShim(ShimConfig(personality="ardupilot", start="airborne"))
    shim.params["SYSID_ENFORCE"] = 1.0  # (GCS_SYSID_ENFORCE; MAV_OPTIONS bit 0 in 4.7)
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                         M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    assert shim.handle(wire(cmd, (1, 191)))  # the companion, a component of the vehicle
    assert shim.handle(wire(cmd, (255, 190)))  # the ground station
    assert shim.handle(wire(cmd, (190, 191))) == []  # a companion under a stranger's id


def test_arduplane_routes_heartbeats_broadcasts_and_targeted_messages_between_channels():
    r = Router("ardupilot", 1)
    companion, gcs = 0, 1
    # Heartbeats go everywhere else: the ground station sees the companion and vice versa.
    assert r.route(_hb((1, 191), M.MAV_TYPE_ONBOARD_CONTROLLER), companion, 2) == (True, [gcs])
    assert r.route(_hb((255, 190), M.MAV_TYPE_GCS), gcs, 2) == (True, [companion])
    # For the autopilot itself: processed here, forwarded nowhere.
    target = M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert r.route(wire(target, (1, 191)), companion, 2) == (True, [])
    # A broadcast (LOCKSTEP, ODOMETRY have no target): here and to every known route.
    lock = M.MAVLink_named_value_int_message(40, b"LOCKSTEP", 0)
    assert r.route(wire(lock, (1, 191)), companion, 2) == (True, [gcs])
    # The ground station's command for the companion's component goes to the companion only;
    # one to every component of system 1 is processed here and goes on to the companion.
    cmd = M.MAVLink_command_long_message(1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert r.route(wire(cmd, (255, 190)), gcs, 2) == (False, [companion])
    cmd.target_component = 0
    assert r.route(wire(cmd, (255, 190)), gcs, 2) == (True, [companion])
    # Something for a system never heard of: processed nowhere, forwarded nowhere.
    ack = M.MAVLink_command_ack_message(176, 0, 0, 0, 7, 1)
    assert r.route(wire(ack, (255, 190)), gcs, 2) == (False, [])
    # One channel: nothing to route (the fleet, the in-process runs).
    assert Router("ardupilot", 1).route(wire(lock, (1, 191)), 0, 1) == (True, [])


def test_px4_forwards_all_but_its_own_messages_and_heartbeats():
    r = Router("px4", 1)
    companion, gcs = 0, 1
    assert r.route(_hb((255, 190), M.MAV_TYPE_GCS), gcs, 2) == (True, [])
    assert r.route(_hb((1, 191), M.MAV_TYPE_ONBOARD_CONTROLLER), companion, 2) == (True, [])
    target = M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)
    assert r.route(wire(target, (1, 191)), companion, 2) == (True, [])
    lock = M.MAVLink_named_value_int_message(40, b"LOCKSTEP", 0)
    assert r.route(wire(lock, (1, 191)), companion, 2) == (True, [gcs])
    cmd = M.MAVLink_command_long_message(1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert r.route(wire(cmd, (255, 190)), gcs, 2) == (True, [companion])


def test_px4_forwards_only_between_instances_whose_forwarding_is_on():
    # Stock PX4 (and the kit) forward on instance 0 (TELEM1) only: nothing crosses between
    # a companion on TELEM2 and a ground station on TELEM1 (Mavlink::handle_message,
    # forward_message). The shim's channel n is instance n, read from MAV_n_FORWARD.
    from sitl.autopilot.personality import personality

    stock = {k: p.value for k, p in personality("px4").params.items()}
    assert [stock[f"MAV_{n}_FORWARD"] for n in range(3)] == [1, 0, 0]
    r = Router("px4", 1, forwarding=lambda c: bool(stock.get(f"MAV_{c}_FORWARD", 0)))
    gcs, companion = 0, 1
    r.route(_hb((255, 190), M.MAV_TYPE_GCS), gcs, 2)
    r.route(_hb((1, 191), M.MAV_TYPE_ONBOARD_CONTROLLER), companion, 2)
    lock = M.MAVLink_named_value_int_message(40, b"LOCKSTEP", 0)
    assert r.route(wire(lock, (1, 191)), companion, 2) == (True, [])
    cmd = M.MAVLink_command_long_message(1, 191, 512, 0, 148, 0, 0, 0, 0, 0, 0)
    assert r.route(wire(cmd, (255, 190)), gcs, 2) == (True, [])
    # With MAV_1_FORWARD 1 both forward, and the broadcast crosses.
    r.forwarding = lambda c: c in (0, 1)
    assert r.route(wire(lock, (1, 191)), companion, 2) == (True, [gcs])
