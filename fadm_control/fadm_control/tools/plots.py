"""Figures of a run: the paper's Figure 5 panels (x, y, theta against time; the x-y path over
the cells with the object's outline at start and end) and the tracking error on a log scale;
from a recorded bag also the controller's own tracking error and every cell's steering angle
and wheel rate, commanded against measured.

`plot(path, out)` (what `fadm plot` runs) takes a bag folder written by `fadm record` or
`ros2 bag record -s mcap` (a killed recording too), or a run folder of `make demo`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from fadm_control.tools import ToolError
from fadm_control.tools.bag import decode, read_bag
from fadm_core.arrays import FloatArray
from fadm_core.config import ControllerConfig, SharedConfig, node_defaults
from fadm_core.law import pose_error
from fadm_core.markers import outline
from fadm_core.messages import JointCodec, pose_from_msg, stamp_to_seconds

Pose = tuple[float, float, float]
MAX_TRACE_CELLS = 64  # cells with a trace panel of their own; beyond, the first ones only

__all__ = ["figure5", "outline", "plot"]


class Trajectory(Protocol):
    """What Figure 5 shows: an experiment's Result, or a Recording from a bag."""

    @property
    def law(self) -> str: ...
    @property
    def goal(self) -> Pose: ...  # the (last) goal
    @property
    def truth(self) -> FloatArray: ...  # (k, 4): t (s), x, y, yaw of the true pose
    @property
    def measured(self) -> FloatArray: ...  # (m, 4): t (s), x, y, yaw as the camera saw it
    @property
    def tolerance(self) -> tuple[float, float]: ...  # (m, rad)
    def errors(self) -> FloatArray: ...  # (k, 3): true pose - goal in force, yaw wrapped


def error_panel(ax: Axes, t: FloatArray, error: FloatArray, tolerance: tuple[float, float]) -> None:
    """|e_xy| and |e_theta| against t on a log scale, with the goal tolerances dotted."""
    e = np.abs(error)
    ax.semilogy(t, np.hypot(e[:, 0], e[:, 1]), label="|e_xy| (m)")
    ax.semilogy(t, e[:, 2], label="|e_theta| (rad)")
    ax.axhline(tolerance[0], color="tab:blue", lw=0.8, ls=":")
    ax.axhline(tolerance[1], color="tab:orange", lw=0.8, ls=":")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tracking error")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)


def figure5(result: Trajectory, path: Path, shared: SharedConfig | None = None) -> None:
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
    error_panel(fig.add_subplot(grid[2, 1:3]), t, result.errors(), result.tolerance)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tracking_error_figure(
    t: FloatArray, error: FloatArray, tolerance: tuple[float, float], title: str, path: Path
) -> None:
    fig, ax = plt.subplots(figsize=(9, 4), constrained_layout=True)
    error_panel(ax, t, error, tolerance)
    ax.set_title(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


@dataclass(frozen=True)
class Traces:
    """Per-cell values over time: t (k,), values (k, n)."""

    t: FloatArray
    values: FloatArray


def _panel_grid(shared: SharedConfig, count: int) -> tuple[int, int, list[tuple[int, int]]]:
    """Rows, columns and each cell's panel: as the cells sit on the table (seen from above, +y up)
    when they form a full grid, else in reading order."""
    xs, ys = np.unique(shared.layout.x), np.unique(shared.layout.y)
    if shared.layout.count == count == xs.size * ys.size:
        places = [
            (int(ys.size - 1 - np.searchsorted(ys, y)), int(np.searchsorted(xs, x)))
            for x, y in zip(shared.layout.x, shared.layout.y, strict=True)
        ]
        return int(ys.size), int(xs.size), places
    cols = math.ceil(math.sqrt(count))
    rows = math.ceil(count / cols)
    return rows, cols, [divmod(k, cols) for k in range(count)]


def cell_traces_figure(
    commanded: Traces, measured: Traces, shared: SharedConfig, ylabel: str, title: str, path: Path
) -> None:
    """One panel per cell: the commanded value dashed, the measured one solid."""
    count = min(max(commanded.values.shape[1], measured.values.shape[1]), MAX_TRACE_CELLS)
    rows, cols, places = _panel_grid(shared, count)
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols, 2.2 * rows), sharex=True, squeeze=False, constrained_layout=True
    )
    for k, (row, col) in enumerate(places):
        ax = axes[row, col]
        if k < measured.values.shape[1]:
            ax.plot(measured.t, measured.values[:, k], lw=1.2, label="measured")
        if k < commanded.values.shape[1]:
            ax.plot(commanded.t, commanded.values[:, k], "--", lw=1.0, label="commanded")
        ax.set_title(f"cell {k}", fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[-1, :]:
        ax.set_xlabel("t (s)")
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _tolerance() -> tuple[float, float]:
    config = ControllerConfig.from_params(node_defaults("controller"))
    return config.goal_tolerance_xy, config.goal_tolerance_yaw


@dataclass(frozen=True)
class Recording:
    """What a bag holds, as arrays; t in s from the first true pose (header stamps)."""

    law: str
    goal: Pose
    truth: FloatArray
    measured: FloatArray
    tolerance: tuple[float, float]
    goal_in_force: FloatArray  # (k, 3): the controller's goal at each true pose
    tracking_error: FloatArray  # (j, 4): t, e_x, e_y, e_yaw as the controller published it
    steer: tuple[Traces, Traces]  # commanded, measured (rad)
    wheel: tuple[Traces, Traces]  # commanded, measured (rad/s)

    def errors(self) -> FloatArray:
        return np.array(
            [pose_error(tuple(p[1:]), tuple(g)) for p, g in zip(self.truth, self.goal_in_force, strict=True)]
        ).reshape(-1, 3)


def _poses(messages: list[tuple[int, Any]], t0: float) -> FloatArray:
    rows = [(stamp_to_seconds(m.header.stamp) - t0, *pose_from_msg(m)) for _, m in messages]
    return np.array(rows, dtype=float).reshape(-1, 4)


def _joint_traces(messages: list[tuple[int, Any]], t0: float, commands: bool) -> tuple[Traces, Traces]:
    """(steer, wheel) traces of cell_commands (steer position, wheel velocity) or cell_states."""
    # Commands stamped zero came before the first pose: they answer no pose, and are left out.
    kept = [m for _, m in messages if not commands or stamp_to_seconds(m.header.stamp) > 0.0]
    if not kept:
        empty = Traces(np.zeros(0), np.zeros((0, 0)))
        return empty, empty
    codec = JointCodec(1 + max(int(name.split("_")[1]) for m in kept for name in m.name))
    t = np.array([stamp_to_seconds(m.header.stamp) - t0 for m in kept])
    rows = [codec.unpack(m) for m in kept]
    steer = np.array([r[0] for r in rows])
    wheel = np.array([r[3] for r in rows])
    return Traces(t, steer), Traces(t, wheel)


def recording(bag: Path) -> Recording:
    """Read a bag into arrays; ToolError when it holds no object pose."""
    by_topic: dict[str, list[tuple[int, Any]]] = {}
    for message in read_bag(bag):
        by_topic.setdefault(message.topic.lstrip("/"), []).append((message.log_time, decode(message)))
    measured_msgs = by_topic.get("object_pose", [])
    truth_msgs = by_topic.get("ground_truth/object_pose") or measured_msgs
    if not truth_msgs:
        raise ToolError(f"{bag}: no object_pose or ground_truth/object_pose messages to plot")
    t0 = stamp_to_seconds(truth_msgs[0][1].header.stamp)
    truth = _poses(truth_msgs, t0)
    goals = by_topic.get("controller/goal") or by_topic.get("goal_pose", [])
    # With no goal yet the controller holds the object where it first saw it.
    held = np.array(pose_from_msg((measured_msgs or truth_msgs)[0][1]))
    in_force = np.tile(held, (truth.shape[0], 1))
    if goals:
        # A goal is in force from its receipt on: receipt times share one clock, whatever the stamps.
        goal_times = np.array([log_time for log_time, _ in goals], dtype=np.int64)
        truth_times = np.array([log_time for log_time, _ in truth_msgs], dtype=np.int64)
        index = np.searchsorted(goal_times, truth_times, side="right") - 1
        poses = np.array([pose_from_msg(m) for _, m in goals])
        in_force = np.where((index >= 0)[:, None], poses[np.maximum(index, 0)], in_force)
    law = "unknown"
    for _, array in by_topic.get("diagnostics", []):
        for status in array.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == "controller" and "law" in values:
                law = values["law"]
    errors = [
        (stamp_to_seconds(m.header.stamp) - t0, m.vector.x, m.vector.y, m.vector.z)
        for _, m in by_topic.get("controller/tracking_error", [])
    ]
    commanded = _joint_traces(by_topic.get("cell_commands", []), t0, commands=True)
    states = _joint_traces(by_topic.get("cell_states", []), t0, commands=False)
    return Recording(
        law=law,
        goal=(float(in_force[-1, 0]), float(in_force[-1, 1]), float(in_force[-1, 2])),
        truth=truth,
        measured=_poses(measured_msgs, t0),
        tolerance=_tolerance(),
        goal_in_force=in_force,
        tracking_error=np.array(errors, dtype=float).reshape(-1, 4),
        steer=(commanded[0], states[0]),
        wheel=(commanded[1], states[1]),
    )


def plot_bag(bag: Path, out: Path) -> list[Path]:
    shared = SharedConfig.from_params(node_defaults("sim"))
    rec = recording(bag)
    written = [out / "figure5.png"]
    figure5(rec, written[0], shared)
    if rec.tracking_error.size:
        written.append(out / "tracking_error.png")
        tracking_error_figure(
            rec.tracking_error[:, 0],
            rec.tracking_error[:, 1:],
            rec.tolerance,
            f"controller/tracking_error (pose estimate - goal), law {rec.law}",
            written[-1],
        )
    for name, (commanded, measured), unit in (("steer", rec.steer, "rad"), ("wheel", rec.wheel, "rad/s")):
        if commanded.values.size or measured.values.size:
            written.append(out / f"cell_{name}.png")
            cell_traces_figure(
                commanded, measured, shared, f"{name} ({unit})", f"{name}: commanded vs measured", written[-1]
            )
    return written


@dataclass(frozen=True)
class RunTrajectory:
    """One law's run of a `make demo` run folder, as its CSV files and results.json hold it."""

    law: str
    goal: Pose
    truth: FloatArray
    measured: FloatArray
    tolerance: tuple[float, float]

    def errors(self) -> FloatArray:
        """(k, 3): pose - goal over time, yaw wrapped."""
        return np.array([pose_error((x, y, yaw), self.goal) for _, x, y, yaw in self.truth])


def plot_run_folder(run: Path, out: Path) -> list[Path]:
    """A `make demo` run folder: Figure 5 and the tracking error of every law in it."""
    summaries = json.loads((run / "results.json").read_text())
    written = []
    for summary in summaries:
        law = summary["law"]
        truth = np.loadtxt(run / f"trajectory_{law}.csv", delimiter=",", skiprows=1, ndmin=2)
        camera = np.loadtxt(run / f"trajectory_{law}_camera.csv", delimiter=",", skiprows=1, ndmin=2)
        goal = tuple(summary["goal"])
        result = RunTrajectory(law, (goal[0], goal[1], goal[2]), truth, camera, _tolerance())
        written += [out / f"figure5_{law}.png", out / f"tracking_error_{law}.png"]
        figure5(result, written[-2])
        tracking_error_figure(truth[:, 0], result.errors(), result.tolerance, f"law {law}", written[-1])
    return written


def plot(path: Path, out: Path) -> list[Path]:
    """PNGs of a bag (folder or .mcap file) or of a run folder, into `out`; the files written."""
    if not path.exists():
        raise ToolError(f"no such bag or run folder: {path}")
    out.mkdir(parents=True, exist_ok=True)
    if path.is_dir() and (path / "results.json").is_file():
        return plot_run_folder(path, out)
    return plot_bag(path, out)
