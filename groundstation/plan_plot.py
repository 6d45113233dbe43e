"""PNG view of a plan: zone and halves, coast, radar map, relays and mesh links, routes.

matplotlib with the Agg backend (no display needed).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

from albatross.scenario import Scenario, VesselPlacement  # noqa: E402
from groundstation.candidates import Candidate  # noqa: E402
from groundstation.coverage import flown_path  # noqa: E402
from groundstation.planner import InformedPlan, Plan, relay_setup  # noqa: E402
from groundstation.radarmap import RadarMap  # noqa: E402
from groundstation.relays import RelayConfiguration  # noqa: E402

__all__ = ["plot_plan", "plot_radar_map", "fillet_polyline"]

_COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink"]


def fillet_polyline(waypoints: np.ndarray, radius: float, step: float = 5.0) -> np.ndarray:
    """Points along the filleted path (straights and arcs) for drawing."""
    fp = flown_path(waypoints, radius)
    if len(fp.straights) == 0:
        return np.asarray(waypoints, float)[:, :2]
    out = [fp.straights[0, 0][None, :]]
    for k, (a, b) in enumerate(fp.straights):
        out.append(np.stack([a, b]))
        if k < len(fp.turns) and fp.turns[k] > 1e-6:
            u0, u1 = fp.directions[k], fp.directions[k + 1]
            left = u0[0] * u1[1] - u0[1] * u1[0] > 0
            n0 = np.array([-u0[1], u0[0]]) if left else np.array([u0[1], -u0[0]])
            c = b + radius * n0
            a0 = np.arctan2(*(b - c)[::-1])
            sweep = fp.turns[k] if left else -fp.turns[k]
            m = max(int(abs(sweep) * radius / step), 2)
            ang = a0 + np.linspace(0, sweep, m)
            out.append(c + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    return np.vstack(out)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_plan(plan: Plan | None, path: str | Path, title: str | None = None,
              overlay: Callable[[Axes], None] | None = None,
              vessels: Sequence[VesselPlacement] = (),
              scenario: Scenario | None = None) -> Path:
    """Draw ``plan`` and write it to ``path`` (PNG); returns the path.

    ``overlay(ax)`` draws more on top (a mission report's flown tracks and detections).
    ``vessels``: the vessels' truth to mark (a simulation's; the plan holds none), when
    its routes begin: an informed plan's at its map time, a pattern's at the start.
    Without a plan (a search that ended before one was made) the ``scenario``'s zone,
    coast and relays are drawn, and whatever ``overlay`` adds.
    """
    if plan is None and scenario is None:
        raise ValueError("plot_plan needs a plan or a scenario")
    s = plan.scenario if plan is not None else scenario
    assert s is not None
    z = s.zone
    rad = s.fixed_wing.min_turn_radius
    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    # radar map underneath (informed)
    info = plan.informed if plan is not None else None
    if info is not None:
        rmap = info.radar_map
        x0, x1, y0, y1 = rmap.bounds
        ax.imshow(rmap.probability, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys",
                  vmin=0, vmax=1, alpha=0.85, zorder=0)
    poly = s.coast_polygon
    if len(poly):
        ax.add_patch(Polygon(poly, closed=True, fc="#d9c9a3", ec="#8a7a55", alpha=0.6,
                             zorder=1, label="coast"))
    ax.add_patch(Rectangle((z.x_min, z.y_min), z.x_max - z.x_min, z.y_max - z.y_min,
                           fill=False, ec="k", lw=1.5, zorder=2, label="search zone"))
    ax.plot([z.x_min, z.x_max], [z.split_y, z.split_y], "k--", lw=1, zorder=2)
    rw = s.runway
    ax.add_patch(Rectangle((rw.x - rw.size_m / 2, rw.y - rw.size_m / 2), rw.size_m, rw.size_m,
                           fc="0.4", ec="k", zorder=3, label="runway"))
    for a in s.fleet.anchors:
        ax.plot(a.x, a.y, "k^", ms=4, zorder=4)
    _draw_relays(ax, s, plan.relays if plan is not None else relay_setup(s)[0])
    for k, v in enumerate(plan.vehicles if plan is not None else []):  # the routes
        col = _COLOURS[k % len(_COLOURS)]
        line = fillet_polyline(v.waypoints, rad)
        ax.plot(line[:, 0], line[:, 1], "-", color=col, lw=1.1, zorder=6, label=v.id)
        wp = v.waypoints
        ax.plot(wp[:, 0], wp[:, 1], ".", color=col, ms=3, zorder=6)
    if info is not None:
        _draw_candidates(ax, info)
    when = "at the map time" if info is not None else "at the start"
    for ves in vessels:
        ax.plot(ves.x, ves.y, "r*" if ves.target else "rx", ms=9 if ves.target else 5,
                zorder=8)
    if vessels:  # they move on at up to 3 m/s: the labels say when they were there
        ax.plot([], [], "r*", label=f"target (truth {when})")
        ax.plot([], [], "rx", label=f"other vessels (truth {when})")
    if overlay is not None:
        overlay(ax)
    if title is None and plan is not None:
        m = plan.metrics
        title = (f"{plan.strategy}: coverage {m.coverage_pct:.1f} %, longest "
                 f"{m.longest_path_m / 1000:.2f} km, est. {m.est_time_s:.0f} s")
    ax.set_title(title or s.name)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_aspect("equal")
    pad = 250
    ax.set_xlim(min(z.x_min, poly[:, 0].min() if len(poly) else z.x_min) - pad,
                z.x_max + pad)
    ax.set_ylim(min(z.y_min, rw.y) - pad, z.y_max + pad)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
    return _save(fig, path)


def _draw_relays(ax: Axes, s: Scenario, relays: Sequence[RelayConfiguration]) -> None:
    """The relays: half 0 filled, half 1 hollow; mesh links ≤ range."""
    base = np.asarray(s.fleet.base_station, float)
    for cfg, style in zip(relays, [dict(mfc="tab:red"), dict(mfc="none")], strict=False):
        xyz = cfg.xyz()
        nodes = np.vstack([base[None, :], xyz])
        d = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1)
        for i, j in zip(*np.nonzero(np.triu(d <= s.relays.spacing_m * 1.05, 1)), strict=True):
            ax.plot(nodes[[i, j], 0], nodes[[i, j], 1], color="tab:red", lw=0.4, alpha=0.35,
                    zorder=3)
        ax.plot(xyz[:, 0], xyz[:, 1], "o", mec="tab:red", ms=6, zorder=5,
                label=f"relays, half {cfg.half}", **style)


def _draw_candidates(ax: Axes, info: InformedPlan) -> None:
    """An informed plan's candidates, and where each pass expects its candidate. Ranked
    candidates (``info.p_target``) are drawn larger and warmer the likelier each is the
    target, labelled with that probability in %; the clusters the plan leaves to the next
    round (``info.deferred``) are boxed."""
    if info.candidates:
        cxy = np.array([[c.x, c.y] for c in info.candidates])
        p = np.asarray(info.p_target, float)
        if len(p) != len(cxy):
            ax.plot(cxy[:, 0], cxy[:, 1], "o", mfc="none", mec="tab:cyan", ms=11, mew=1.5,
                    zorder=7, label="candidates")
        else:
            # marker area ∝ p (a uniform 1/9 gives the unranked marker's 11 pt)
            size = 121.0 * np.clip(p * 9.0, 0.15, 6.0)
            cmap = plt.get_cmap("cool")
            ax.scatter(cxy[:, 0], cxy[:, 1], s=size, facecolors="none",
                       edgecolors=cmap(np.clip(p / max(float(p.max()), 1e-9), 0, 1)),
                       linewidths=1.8, zorder=7,
                       label="candidates (size, colour, %: P(target))")
            for (x, y), pk in zip(cxy, p, strict=True):
                ax.annotate(f"{100 * pk:.0f}", (x, y), xytext=(7, 5),
                            textcoords="offset points", fontsize=7, color="tab:purple",
                            bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none",
                                      alpha=0.7), zorder=9)
    if info.deferred:  # clusters left to the next round: no pass this round
        d = info.centres[list(info.deferred)]
        ax.plot(d[:, 0], d[:, 1], "s", mfc="none", mec="0.35", ms=14, mew=1.2, ls="none",
                zorder=7, label="left to the next round")
    for k, (c, aim) in enumerate(info.aims):
        ax.plot([c[0], aim[0]], [c[1], aim[1]], "-", color="tab:cyan", lw=0.8, zorder=7)
        ax.plot(aim[0], aim[1], "+", color="tab:cyan", ms=9, mew=1.5, zorder=7,
                label="predicted on arrival" if k == 0 else None)


def plot_radar_map(rmap: RadarMap, path: str | Path, coast: np.ndarray | None = None,
                   zone: tuple[float, float, float, float] | None = None,
                   candidates: Sequence[Candidate] | None = None,
                   title: str | None = None) -> Path:
    """The probabilistic radar map alone (the paper's Fig. 4): P(vessel) per cell, darker is
    likelier, with the coast outline, the zone and the candidates."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    x0, x1, y0, y1 = rmap.bounds
    im = ax.imshow(rmap.probability, origin="lower", extent=(x0, x1, y0, y1), cmap="Greys",
                   vmin=0, vmax=1)
    fig.colorbar(im, ax=ax, shrink=0.8, label="P(vessel in cell)")
    if coast is not None and len(coast):
        ax.add_patch(Polygon(coast, closed=True, fill=False, ec="tab:brown", lw=1.2))
    if zone is not None:
        ax.add_patch(Rectangle((zone[0], zone[2]), zone[1] - zone[0], zone[3] - zone[2],
                               fill=False, ec="tab:blue", lw=1.2))
    if candidates:
        cxy = np.array([[c.x, c.y] for c in candidates])
        ax.plot(cxy[:, 0], cxy[:, 1], "o", mfc="none", mec="tab:cyan", ms=12, mew=1.5,
                label="candidates")
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(title or f"radar map after {rmap.n_updates} revolutions")
    return _save(fig, path)
