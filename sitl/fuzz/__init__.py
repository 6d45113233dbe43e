"""The fuzz targets of the project's receive paths (see :mod:`albatross.fuzz`).

``TARGETS`` lists every path; ``tests/test_fuzz.py`` runs a short seeded pass over each in the
suite and ``bench/fuzz.py`` the long one. A module per side: :mod:`sitl.fuzz.mesh` (wire
messages, key expressions, radio frames, fixes, operator messages, the station's, companion's
and world's handlers) and :mod:`sitl.fuzz.mavlink` (the shim's and the companion's MAVLink).
"""

from __future__ import annotations

from albatross.fuzz import Target


def all_targets() -> list[Target]:
    """Every receive path's target, mesh side first."""
    from sitl.fuzz import mavlink, mesh

    return [*mesh.targets(), *mavlink.targets()]
