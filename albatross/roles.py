"""The role of an agent on the mesh: the one role type of the project.

A scenario lists its fleet by role (anchors, relays, fixed-wings), the mesh carries the
role in every ``wire.State``, and operators type it on the command line
(``albatross companion --role fixedwing``). All three use :class:`Role`:
``companion.wire`` re-exports it as ``wire.Role``, :func:`albatross.nodes.role_of` returns
it, and :meth:`Role.from_label` / :attr:`Role.label` are the command line's spelling.

It lives here, beside the scenario, rather than in ``companion.wire``: ``albatross/`` is the
shared floor every package stands on (config, scenario, clock) and imports none of them, so the
fleet's description can name a role without depending on the flight package.
"""

from __future__ import annotations

import enum

__all__ = ["Role", "ROLE_LABELS"]


class Role(enum.IntEnum):
    """An agent's role. The numbers are the wire's (``wire.State.role``, docs/protocol.md):
    never renumber or reuse one."""

    BASE = 0
    ANCHOR = 1
    RELAY = 2
    FIXED_WING = 3

    @property
    def label(self) -> str:
        """The command line's and the logs' name of the role (``fixedwing``, ``relay``...)."""
        return _LABEL[self]

    @classmethod
    def from_label(cls, text: str) -> Role:
        """The role named ``text`` (:data:`ROLE_LABELS`); ValueError naming the choices."""
        try:
            return ROLE_LABELS[text]
        except KeyError:
            raise ValueError(f"unknown role `{text}` (one of "
                             f"{', '.join(ROLE_LABELS)})") from None


#: The roles by their command-line names.
ROLE_LABELS: dict[str, Role] = {"base": Role.BASE, "anchor": Role.ANCHOR, "relay": Role.RELAY,
                                "fixedwing": Role.FIXED_WING}
_LABEL = {r: k for k, r in ROLE_LABELS.items()}
