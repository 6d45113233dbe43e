"""PNG plots of flights (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.flight import Mission  # noqa: E402
from companion.pathmanager import FilletPathManager  # noqa: E402

__all__ = ["planned_path", "plot_ground_track"]


def planned_path(mission: Mission, radius: float, step: float = 5.0) -> np.ndarray:
    """Points along the planned lines and fillet arcs, for drawing (one lap)."""
    pm = FilletPathManager(mission.waypoints, radius, mission.closed)
    n = len(mission.waypoints)
    pts: list[np.ndarray] = []
    last = np.asarray(mission.waypoints[0][:2], float)
    idx = range(1, n + 1) if mission.closed else range(1, n - 1)
    for i in idx:
        f = pm.fillet(i)
        if f is None or f.straight:
            continue
        pts.append(np.linspace(last, f.z1[:2], max(2, int(np.linalg.norm(f.z1[:2] - last) / step))))
        a0 = np.arctan2(f.z1[0] - f.c[0], f.z1[1] - f.c[1])
        a1 = np.arctan2(f.z2[0] - f.c[0], f.z2[1] - f.c[1])
        da = (a1 - a0) % (2 * np.pi) if f.lam > 0 else -((a0 - a1) % (2 * np.pi))
        ang = a0 + np.linspace(0, da, 40)
        pts.append(np.c_[f.c[0] + radius * np.sin(ang), f.c[1] + radius * np.cos(ang)])
        last = f.z2[:2]
    end = np.asarray(mission.waypoints[0 if mission.closed else -1][:2], float)
    if mission.closed and pts:
        end = pts[0][0]
    pts.append(np.linspace(last, end, max(2, int(np.linalg.norm(end - last) / step))))
    return np.vstack(pts)


def plot_ground_track(path: str | Path, mission: Mission, radius: float, x: np.ndarray,
                      y: np.ndarray, title: str = "ground track") -> None:
    fig, ax = plt.subplots(figsize=(6, 9))
    plan = planned_path(mission, radius)
    w = np.asarray(mission.waypoints)
    ax.plot(plan[:, 0], plan[:, 1], "-", color="tab:blue", lw=2, alpha=0.6,
            label=f"planned (fillet R = {radius:.0f} m)")
    ax.plot(w[:, 0], w[:, 1], "s", color="tab:blue", ms=6, label="waypoints")
    ax.plot(x, y, "-", color="tab:red", lw=1, label="flown (truth)")
    ax.plot(x[:1], y[:1], "o", color="tab:red", ms=6, label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
