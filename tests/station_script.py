"""A scripted mesh around one :class:`groundstation.station.GroundStation`, recording all
it sends and says: the regression trace of ``tests/test_pinned_plans.py``.

Two fixed-wings fly what the station sends them (straight at cruise speed from waypoint to
waypoint), acknowledge plans (fw2 only from the second copy: the resends are exercised),
ask for the relays past ``relay_after``, and report States each second; a disc camera
(``CAMERA_M``) reports every vessel near a flying fixed-wing twice a second; the base
radar's revolutions arrive as they end. The operator asks, in turn: an informed search
before the radar map (scan legs, then the routes, re-tasked on vessels told apart, relays,
confirmation), a parallel search flown to its end with the cameras off ("flown"), an
unknown strategy (failed), and an informed search from the latest map where the
fixed-wings are. Only the station's stable API is used, so the trace holds across
refactors of its insides.
"""

from __future__ import annotations

import hashlib
import json
import math

import msgspec
import numpy as np

from albatross.scenario import Anchor, default_scenario, place_vessels
from companion import wire
from companion.bus import MemoryHub
from companion.mesh import MeshNode, MeshRouter
from groundstation import local_wire as op
from groundstation.station import GroundStation
from sitl.world.radar import simulate_radar

R = msgspec.structs.replace
DT = 0.5
CAMERA_M = 220.0
SPEED = 25.0


def scenario():
    """The default scenario shrunk to a 1 km x 1.2 km zone, two fixed-wings, five vessels
    (free to sail out of the zone, as when the traffic was pinned: it pins the station)."""
    s = default_scenario()
    return R(s, name="trace",
             zone=R(s.zone, x_min=-500.0, x_max=500.0, y_min=100.0, y_max=1300.0,
                    split_y=700.0),
             coast=R(s.coast, polygon=[]), vessels=R(s.vessels, n_others=4, keep_in_zone=False),
             radar=R(s.radar, duration_s=10.0),
             fleet=R(s.fleet, fixed_wings=["fw1", "fw2"], relays=[f"r{i}" for i in range(1, 6)],
                     informed_fixed_wings=2,
                     anchors=[Anchor("a1", -25.0, -25.0, 2.0), Anchor("a2", 25.0, 25.0, 2.0)]),
             mission=R(s.mission, limit_s=1800.0))


class _Flyer:
    """One fixed-wing of the script."""

    def __init__(self, node: MeshNode, x: float) -> None:
        self.node = node
        self.pos = np.array([x, 0.0])
        self.vel = np.zeros(2)
        self.halves: dict[int, dict[int, wire.Plan]] = {}
        self.copies: dict[int, int] = {}
        self.acked: set[int] = set()
        self.route: list[np.ndarray] = []
        self.i = 0
        self.transit = False
        self.relay_after = 0
        self.asked = True
        self.flying = False
        self.next_state = 0.0

    def on_plan(self, m: wire.Plan) -> None:
        if m.target != self.node.node_id:
            return
        self.halves.setdefault(m.plan_id, {})[m.half] = m
        self.copies[m.plan_id] = self.copies.get(m.plan_id, 0) + 1

    def step(self, t: float) -> None:
        for pid, h in sorted(self.halves.items()):
            if len(h) < 2 or pid in self.acked:
                continue
            if self.node.node_id == 102 and self.copies[pid] < 3:
                continue  # fw2 misses the first copy (two messages) of each plan
            self.acked.add(pid)
            self.node.send(self.node.make(wire.Command, t=t, target=0,
                                          code=int(wire.CommandCode.PLAN_RECEIVED),
                                          params=[float(pid)]))
            wps = [np.array(w[:2]) for w in h[0].waypoints + h[1].waypoints]
            if len(wps) >= 2:
                self.route, self.i = wps, 0
                self.transit = h[0].transit
                self.relay_after = h[0].relay_after
                self.asked = self.transit
                self.flying = True
        if self.flying:
            left = SPEED * DT
            while left > 0 and self.i < len(self.route):
                d = self.route[self.i] - self.pos
                n = float(np.hypot(*d))
                if n <= left:
                    self.pos = self.route[self.i].copy()
                    left -= n
                    self.i += 1
                else:
                    self.vel = d / n * SPEED
                    self.pos = self.pos + d / n * left
                    left = 0
            if not self.asked and self.i >= max(self.relay_after, 1):
                self.asked = True
                self.node.send(self.node.make(
                    wire.Command, t=t, target=0,
                    code=int(wire.CommandCode.REQUEST_RELAY_CONFIG), params=[1.0]))
            if self.i >= len(self.route):
                self.flying = False
                self.vel = np.array([SPEED, 0.0])  # circling at the end
        if t + 1e-9 >= self.next_state:
            self.next_state = t + 1.0
            mode = (wire.Mode.TRANSIT if self.transit else wire.Mode.SEARCH) if self.flying \
                else wire.Mode.LOITER
            self.node.send(self.node.make(
                wire.State, t=t, role=int(wire.Role.FIXED_WING), mode=int(mode), armed=True,
                x=float(self.pos[0]), y=float(self.pos[1]), z=100.0, vx=float(self.vel[0]),
                vy=float(self.vel[1]), vz=0.0, pos_std=3.0, battery=1.0))


#: Status fields added after the trace was pinned, left out while at their defaults (the
#: vehicles lost and the re-plans, the mesh messages dropped): the trace stays comparable.
_LATER_FIELDS: dict = {"lost": [], "replans": 0, "dropped": {}}


def _as_pinned(st: dict) -> dict:
    """A status as the trace pinned it: the later fields left out while at their defaults,
    and each vehicle's ``lost`` (while False) and ``silent_s`` (its arrival times are in the
    trace already)."""
    out = {k: v for k, v in st.items() if not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])}
    out["vehicles"] = [{k: v for k, v in view.items()
                        if k != "silent_s" and not (k == "lost" and not v)}
                       for view in st["vehicles"]]
    return out


def drive(seed: int = 4, t_end: float = 1500.0) -> dict:
    """Run the script; returns ``{"digest": sha256 of every record, "events": [...]}``
    (the sends but detection acknowledgements, and each change of the status)."""
    s = scenario()
    hub = MemoryHub()
    node = MeshNode(hub.connect(0), MeshRouter(0, relay=False))
    h = hashlib.sha256()
    events: list = []

    plans_seen: set[tuple[int, int, int]] = set()

    def record(kind: str, body) -> None:
        line = json.dumps([kind, body], sort_keys=True)
        h.update(line.encode())
        if kind == "tick" or (kind == "send" and body[0] == "DetectionAck"):
            return
        if kind == "send" and body[0] == "Plan":
            m = body[1]
            key = (m["target"], m["plan_id"], m["half"])
            if key in plans_seen:  # a resend: when, not what again
                body = ["Plan resent", [m["t"], *key]]
            plans_seen.add(key)
        events.append([kind, body])

    real_send = node.send

    def send(msg: wire.Message) -> None:
        record("send", [type(msg).__name__, msgspec.to_builtins(msgspec.structs.asdict(msg))])
        real_send(msg)

    node.send = send  # type: ignore[method-assign]
    # One round, as pinned (a search's next rounds: tests/test_rounds.py, tests/test_fleet.py)
    gs = GroundStation(s, node, seed=seed, retask=True, flown_grace_s=20.0, rounds=False)
    flyers = [_Flyer(MeshNode(hub.connect(i), MeshRouter(i, relay=False)), x)
              for i, x in ((101, -20.0), (102, 20.0))]
    for f in flyers:
        f.node.on(wire.Plan, f.on_plan)
    rng = np.random.default_rng(seed)
    vessels = place_vessels(s, rng)
    scans, _ = simulate_radar(s, vessels, rng, duration_s=t_end)
    period = s.radar.scan_period_s
    camera_on = True
    requests = {4.0: ("r1", "informed")}
    last_status = None
    k = 0
    step = 0
    while step * DT <= t_end:
        t = step * DT
        step += 1
        gs.set_time(t)
        while k < len(scans) and scans[k].t0 + period <= t + 1e-9:
            sc = scans[k]
            gs.on_radar(op.RadarScanMsg(op.OPERATOR_VERSION, sc.t0, sc.t.tolist(),
                                        sc.xy[:, 0].tolist(), sc.xy[:, 1].tolist(),
                                        sc.sigma_m.tolist()))
            k += 1
        for f in flyers:
            f.step(t)
            if not (camera_on and f.flying):
                continue
            for n, v in enumerate(vessels):
                xy = np.array([v.x + v.speed * math.sin(v.heading) * t,
                               v.y + v.speed * math.cos(v.heading) * t])
                if float(np.hypot(*(xy - f.pos))) <= CAMERA_M:
                    f.node.send(f.node.make(
                        wire.Detection, t=t, vessel="ABCDEFG".index(v.letter),
                        confidence=0.8, x=float(xy[0] + 3.0 * math.sin(7 * t + n)),
                        y=float(xy[1] + 3.0 * math.cos(5 * t + n))))
        hub.poll_all()
        if t in requests:
            rid, strategy = requests.pop(t)
            gs.start_search(op.SearchRequest(op.OPERATOR_VERSION, rid, strategy), t)
            record("request", [t, rid, strategy, gs.phase, gs.message])
        gs.tick(t)
        hub.poll_all()
        st = msgspec.to_builtins(gs.status(t))
        record("tick", [t, _as_pinned(st), gs.plan_id, gs.visits_skipped,
                        gs.supervisor.issued_at if gs.supervisor is not None else None])
        brief = {k2: v2 for k2, v2 in st.items()
                 if k2 not in ("t", "vehicles", "detections", "target_hits", "radar_scans")
                 and not (k2 in _LATER_FIELDS and v2 == _LATER_FIELDS[k2])}
        if brief != last_status:
            last_status = brief
            events.append(["status", [t, brief]])
        # the operator's next moves
        if st["phase"] == "confirmed" and st["request_id"] == "r1" and not requests:
            camera_on = False
            requests[t + 20.0] = ("r2", "parallel")
        elif st["phase"] == "flown" and st["request_id"] == "r2" and not requests:
            requests[t + 5.0] = ("r2b", "zigzag")
            requests[t + 10.0] = ("r3", "informed")
            requests[t + 11.0] = ("r3", "informed")  # a repeat: nothing anew
            camera_on = True
        elif st["request_id"] == "r3" and st["phase"] in ("confirmed", "flown"):
            break
    return {"digest": h.hexdigest(), "events": events, "end_t": t,
            "plan": None if gs.plan is None else {
                "strategy": gs.plan.strategy,
                "vehicles": [[vp.id, [np.asarray(x).tolist() for x in vp.halves]]
                             for vp in gs.plan.vehicles]}}
