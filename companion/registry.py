"""Implementations of the companion's seams, registered from outside the flight package.

The companion defines its interfaces and never imports who implements them: a camera
(:class:`companion.camera.FrameSource`, built by a :class:`companion.camera.CameraFactory`)
and a bus wrapper (:class:`BusWrapper`: a :class:`~companion.bus.Bus` around another, as the
SITL fleet's simulated radio wraps the companion's Zenoh session). Whoever implements one
registers it as a Python entry point of its distribution, by name, in a group of this
module; the companion resolves the name at run time (``importlib.metadata``), as
crazyflie-lib picks its link drivers. This distribution registers the SITL's in
``pyproject.toml``::

    [project.entry-points."albatross.cameras"]
    sim = "sitl.vision.scene_camera:open_scene_camera"      # albatross companion --camera sim

    [project.entry-points."albatross.bus_wrappers"]
    sim-radio = "sitl.radio.client:SimRadioBus"       # albatross companion --sim-radio

so the flight package runs on hardware without ``sitl/`` (a linter contract holds it), and a
site's own camera driver is one entry point away. Entry points are read from the installed
metadata: after editing them, reinstall (``pip install -e .``).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from companion.bus import Bus

__all__ = ["CAMERAS", "BUS_WRAPPERS", "BusWrapper", "registered", "load", "wrap_bus"]

#: Entry-point group of the cameras (:class:`companion.camera.CameraFactory`).
CAMERAS = "albatross.cameras"
#: Entry-point group of the bus wrappers (:class:`BusWrapper`).
BUS_WRAPPERS = "albatross.bus_wrappers"


class BusWrapper(Protocol):
    """Makes the bus the mesh runs on from the process's own bus session: ``wrapper(inner,
    node_id) -> Bus``. The wrapper owns ``inner`` from then on (closing it closes both)."""

    def __call__(self, inner: Bus, node_id: int) -> Bus: ...


def _entries(group: str) -> dict[str, list[EntryPoint]]:
    found: dict[str, list[EntryPoint]] = {}
    for ep in entry_points(group=group):
        found.setdefault(ep.name, []).append(ep)
    return found


def registered(group: str) -> list[str]:
    """The names registered in ``group``, sorted."""
    return sorted(_entries(group))


def load(group: str, name: str, option: str) -> Any:
    """The object registered as ``name`` in ``group``.

    ValueError naming ``option`` (the command-line option or config key that asked for it)
    and the registered names when ``name`` is not registered, or registered twice by
    different objects (two distributions claiming one name: neither is chosen silently).
    """
    entries = _entries(group)
    eps = entries.get(name, [])
    if not eps:
        names = ", ".join(sorted(entries)) or "none: is albatross-uav installed (pip install -e .)?"
        raise ValueError(f"{option} `{name}`: no such name registered in entry-point group "
                         f"`{group}` (registered: {names})")
    if len({ep.value for ep in eps}) > 1:
        raise ValueError(f"{option} `{name}`: registered more than once in `{group}` "
                         f"({', '.join(sorted({ep.value for ep in eps}))})")
    return eps[0].load()


def wrap_bus(name: str, inner: Bus, node_id: int, option: str) -> Bus:
    """``inner`` wrapped by the bus wrapper registered as ``name`` (:data:`BUS_WRAPPERS`)."""
    wrapper: BusWrapper = load(BUS_WRAPPERS, name, option)
    return wrapper(inner, node_id)
