"""MAVLink routing between a shim's channels, as ArduPilot and PX4 route between their ports.

A real autopilot with a companion on TELEM2 and a ground station on TELEM1 (or a second UDP
output) passes messages from one port to the other, so the two see each other without
sharing a wire; the companion, a component of the vehicle under the autopilot's own system
id, is reached the same way. :class:`Router` decides, for each message a channel received,
whether the autopilot processes it itself and on which other channels it goes out again
(unchanged: the sender's ids, sequence and CRC). The autopilot's own messages (its
COMMAND_ACKs included) go only where the shim sends them: ACKs to the channel the command
came on, as both autopilots answer.

* **ArduPilot** (``MAVLink_routing::check_and_forward``, ``libraries/GCS_MAVLink/
  MAVLink_routing.cpp``): every sender (system, component) is learned on the channel it was
  heard on. A HEARTBEAT goes to every other channel except those the sender is known on; a
  message without target or with target_system 0 goes to every channel a route was learned
  on; one for another system, or for another component of this system, goes to the
  channels that system/component was heard on. It is processed locally when it has no
  target, targets 0, or this system and component 0 or 1, or targets this system but was
  forwarded nowhere. RADIO / RADIO_STATUS and ADSB_VEHICLE are never forwarded.
* **PX4** (``Mavlink::handle_message``, ``Mavlink::forward_message``,
  ``src/modules/mavlink/mavlink_main.cpp``): everything is processed locally (the handlers
  check targets). A message received on an instance with forwarding on (``MAV_n_FORWARD``;
  stock only instance 0, TELEM1) goes on to the other instances with forwarding on on which
  its target (any, for a broadcast) was seen, except a message targeted at exactly this
  system and component, and heartbeats (not forwarded unless ``MAV_HB_FORW_EN``). The
  shim's channel n is instance n: with the stock values nothing crosses between a companion
  on one channel and a ground station on another, as nothing crosses TELEM2 and TELEM1.

In-process runs have one channel per shim and route nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Router"]

_NOT_FORWARDED_AP = ("RADIO", "RADIO_STATUS", "ADSB_VEHICLE")


def _targets(msg: Any) -> tuple[int, int]:
    """(target_system, target_component), -1 where the message has no such field."""
    return (int(getattr(msg, "target_system", -1)), int(getattr(msg, "target_component", -1)))


class Router:
    """One autopilot's routing table and rules (see the module docstring)."""

    def __init__(self, personality: str, system_id: int, component_id: int = 1,
                 forward_heartbeats: bool = False,
                 forwarding: Callable[[int], bool] | None = None) -> None:
        self.personality = personality
        self.system_id = system_id
        self.component_id = component_id
        self.forward_heartbeats = forward_heartbeats  #: PX4 MAV_HB_FORW_EN
        #: PX4: whether channel n forwards (MAV_n_FORWARD, read when a message comes);
        #: None: every channel does
        self.forwarding = forwarding
        #: (system, component) -> the channels it was heard on
        self.routes: dict[tuple[int, int], set[int]] = {}
        self.forwarded = 0

    def _learn(self, msg: Any, channel: int) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == 0 or src == (self.system_id, self.component_id):
            return
        self.routes.setdefault(src, set()).add(channel)

    def route(self, msg: Any, channel: int, channels: int) -> tuple[bool, list[int]]:
        """(process locally, the other channels to send ``msg`` on) for a message received
        on ``channel`` of ``channels``."""
        if channels <= 1:
            self._learn(msg, channel)
            return True, []
        if self.personality == "px4":
            out = self._route_px4(msg, channel, channels)
            self.forwarded += len(out)
            return True, out
        local, out = self._route_ardupilot(msg, channel, channels)
        self.forwarded += len(out)
        return local, out

    def _route_ardupilot(self, msg: Any, channel: int, channels: int) -> tuple[bool, list[int]]:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.system_id, self.component_id):
            return True, []  # a loopback of our own messages (a mis-wired port)
        self._learn(msg, channel)
        mtype = msg.get_type()
        if mtype in _NOT_FORWARDED_AP:
            return True, []
        if mtype == "HEARTBEAT":
            known = self.routes.get(src, set())
            return True, [c for c in range(channels) if c != channel and c not in known]
        ts, tc = _targets(msg)
        broadcast_system = ts in (0, -1)
        broadcast_component = tc in (0, -1)
        match_system = broadcast_system or ts == self.system_id
        local = match_system and (broadcast_component or tc == self.component_id)
        if local and not broadcast_system and not broadcast_component:
            return True, []
        out: set[int] = set()
        for (rs, rc), chans in self.routes.items():
            if broadcast_system or (ts == rs and (broadcast_component or tc == rc
                                                  or not match_system)):
                out.update(c for c in chans if c != channel)
        if not out and match_system:
            local = True
        return local, sorted(out)

    def _route_px4(self, msg: Any, channel: int, channels: int) -> list[int]:
        self._learn(msg, channel)
        ts, tc = (max(v, 0) for v in _targets(msg))
        if ts == self.system_id and tc == self.component_id:
            return []
        if msg.get_type() == "HEARTBEAT" and not self.forward_heartbeats:
            return []
        fwd = self.forwarding or (lambda _c: True)
        if not fwd(channel):
            return []
        out = []
        for c in range(channels):
            if c == channel or not fwd(c):
                continue
            seen = [(s, k) for (s, k), chans in self.routes.items() if c in chans]
            if ts == 0 and seen or any(s == ts and tc in (0, k) for s, k in seen):
                out.append(c)
        return out
