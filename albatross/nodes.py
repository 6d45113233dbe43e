"""Agent names of a scenario's fleet and their numeric mesh ids.

The mesh carries 16-bit agent ids; scenarios and operators use names. The mapping
is fixed by the fleet list: the base station is 0, anchors 1…, relays 21…, and
fixed-wings 101…, in the order the scenario lists them.
"""

from __future__ import annotations

from albatross.roles import Role
from albatross.scenario import Scenario

__all__ = ["BASE_ID", "Role", "node_ids", "role_of"]

BASE_ID = 0


def node_ids(scenario: Scenario) -> dict[str, int]:
    fleet = scenario.fleet
    ids = {"base": BASE_ID}
    ids.update({a.id: 1 + k for k, a in enumerate(fleet.anchors)})
    ids.update({r: 21 + k for k, r in enumerate(fleet.relays)})
    ids.update({f: 101 + k for k, f in enumerate(fleet.fixed_wings)})
    return ids


def role_of(scenario: Scenario, name: str) -> Role:
    """The role of agent ``name`` in the scenario's fleet (``base`` is the ground station);
    ValueError for a name not in it."""
    fleet = scenario.fleet
    if name == "base":
        return Role.BASE
    if name in {a.id for a in fleet.anchors}:
        return Role.ANCHOR
    if name in fleet.relays:
        return Role.RELAY
    if name in fleet.fixed_wings:
        return Role.FIXED_WING
    raise ValueError(f"`{name}` is not in the scenario's fleet "
                     f"(anchors, relays, fixed_wings of scenario `{scenario.name}`)")
