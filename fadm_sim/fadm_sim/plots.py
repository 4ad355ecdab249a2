"""Figures of a run: the paper's Figure 5 panels (x, y, theta against time; the x-y path over
the cells with the object's outline at start and end) and the tracking error on a log scale."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from fadm_control.config import SharedConfig, node_defaults

if TYPE_CHECKING:
    from fadm_sim.experiment import Result


def outline(vertices: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """The footprint's vertices posed at (x, y, yaw), closed (first vertex repeated)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    world = vertices @ np.array([[c, s], [-s, c]]) + pose[:2]
    return np.vstack([world, world[:1]])


def figure5(result: Result, path: Path, shared: SharedConfig | None = None) -> None:
    shared = shared or SharedConfig.from_params(node_defaults("sim"))
    t = result.truth[:, 0]
    fig = plt.figure(figsize=(12, 8), constrained_layout=True)
    grid = fig.add_gridspec(3, 3)
    labels = ("x (m)", "y (m)", "theta (rad)")
    for axis in range(3):
        ax = fig.add_subplot(grid[axis, 0])
        ax.plot(result.measured[:, 0], result.measured[:, axis + 1], ".", ms=1.5, color="0.6", label="camera")
        ax.plot(t, result.truth[:, axis + 1], lw=1.5, label="true")
        ax.axhline(result.goal[axis], color="k", lw=0.8, ls="--")
        ax.set_ylabel(labels[axis])
        ax.grid(alpha=0.3)
        if axis == 0:
            ax.set_title(f"law {result.law}")
            ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("t (s)")
    path_ax = fig.add_subplot(grid[0:2, 1:3])
    layout = shared.layout
    path_ax.plot(layout.x, layout.y, "s", ms=12, mfc="none", color="0.4", label="cells")
    for pose, style, name in ((result.truth[0, 1:], "--", "start"), (result.truth[-1, 1:], "-", "end")):
        ring = outline(shared.object.vertices, pose)
        path_ax.plot(ring[:, 0], ring[:, 1], style, color="tab:orange", lw=1, label=f"object at {name}")
    path_ax.plot(result.truth[:, 1], result.truth[:, 2], lw=1.5, color="tab:blue", label="centre path")
    path_ax.plot(*result.goal[:2], "k+", ms=12, label="goal")
    path_ax.set_aspect("equal")
    path_ax.set_xlabel("x (m)")
    path_ax.set_ylabel("y (m)")
    path_ax.grid(alpha=0.3)
    path_ax.legend(loc="upper left", fontsize=8)
    error_ax = fig.add_subplot(grid[2, 1:3])
    e = np.abs(result.errors())
    error_ax.semilogy(t, np.hypot(e[:, 0], e[:, 1]), label="|e_xy| (m)")
    error_ax.semilogy(t, e[:, 2], label="|e_theta| (rad)")
    error_ax.axhline(result.tolerance[0], color="tab:blue", lw=0.8, ls=":")
    error_ax.axhline(result.tolerance[1], color="tab:orange", lw=0.8, ls=":")
    error_ax.set_xlabel("t (s)")
    error_ax.set_ylabel("tracking error")
    error_ax.grid(alpha=0.3, which="both")
    error_ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
