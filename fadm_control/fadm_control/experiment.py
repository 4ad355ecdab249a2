"""The paper's experiment, and any other start/goal run, with `sim` and `controller` as separate processes.

`python -m fadm_control.experiment` (what `make demo` runs) drives the object from (0.4 m, -0.4 m,
2.6 rad) to the origin with all steering starting at 0 and camera noise on, for both laws; it
prints a table next to the paper's result and writes, in a run folder, each trajectory (CSV)
and a PNG like the paper's Figure 5. Tests call `run_experiment` directly.

The graph is the one a user runs: `sim` with config/fadm.yaml, `controller` with
config/fadm.yaml and `use_sim_time: true`. The controller is given its goal before the sim
starts, and the sim starts paused until the recorder hears it, so that the whole run is
recorded and, in lockstep, the same seed gives the same trajectory.

Hardware in the loop (`hardware`: board emulators and serial drivers, see fadm_control.hil):
those nodes start first, the sim runs with `actuators: external` and the controller on wall
time, as the boards do; times in the Result then count from the moment the sim starts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from numpy.typing import ArrayLike, NDArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from fadm_control.tools.plots import figure5
from fadm_core.config import ControllerConfig, SharedConfig, node_defaults
from fadm_core.graph import Graph, NodeSpec, isolated_environment
from fadm_core.law import pose_error
from fadm_core.messages import JointCodec, pose_from_msg, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, LATCHED_QOS, STREAM_SUBSCRIBE_QOS
from fadm_core.probe import Probe

Pose = tuple[float, float, float]
PAPER_START: Pose = (0.4, -0.4, 2.6)
PAPER_GOAL: Pose = (0.0, 0.0, 0.0)
PAPER_FINAL_ERROR: Pose = (0.01, 0.01, 0.05)
RECORD_QOS = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
LOCKSTEP_NICE = 10  # niceness of the processes of a run in lockstep (CFS weight about a tenth)


@dataclass
class Result:
    """One run: the true and the measured trajectory, and what they show."""

    law: str
    start: Pose
    goal: Pose
    truth: NDArray[np.float64]  # (k, 4): sim time (s), x, y, yaw of the true pose
    measured: NDArray[np.float64]  # (m, 4): exposure time (s), x, y, yaw as the camera saw it
    # The speed: `timed_sim_time` s of sim time went by in `wall_time` s of wall time, from the
    # first true pose heard after the sim's clock started moving to the last. Start-up (the sim
    # waits for the controller's discovery before its clock starts, and repeats a first frame
    # the controller's subscription did not match in time) is `startup_time` s of wall time
    # before that: DDS discovery, not the sim's speed.
    wall_time: float
    timed_sim_time: float
    startup_time: float
    tolerance: tuple[float, float]  # (m, rad) used for the settling time
    # CPU s per node, from the start of sim time to the end; "recorder": this process, which
    # records the poses (the graph's third user of the two cores)
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    mode: str = "sim"  # or "HIL": hardware in the loop

    @property
    def sim_time(self) -> float:
        return float(self.truth[-1, 0] - self.truth[0, 0])

    @property
    def real_time_factor(self) -> float:
        return self.timed_sim_time / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def final_pose(self) -> Pose:
        x, y, yaw = self.truth[-1, 1:]
        return float(x), float(y), float(yaw)

    @property
    def final_error(self) -> Pose:
        """|pose - goal| per axis at the end (m, m, rad)."""
        e = pose_error(self.final_pose, self.goal)
        return abs(e[0]), abs(e[1]), abs(e[2])

    def errors(self) -> NDArray[np.float64]:
        """(k, 3): pose - goal over time, yaw wrapped."""
        return np.array([pose_error((x, y, yaw), self.goal) for _, x, y, yaw in self.truth])

    @property
    def settling_time(self) -> float | None:
        """Sim time (s) after which the true pose stays within tolerance of the goal; None if never."""
        inside = within(self.errors(), self.tolerance)
        if not inside[-1]:
            return None
        outside = np.flatnonzero(~inside)
        first_inside = 0 if outside.size == 0 else outside[-1] + 1
        return float(self.truth[first_inside, 0] - self.truth[0, 0])

    def summary(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "law": self.law,
            "start": self.start,
            "goal": self.goal,
            "final_pose": self.final_pose,
            "final_error": self.final_error,
            "settling_time_s": self.settling_time,
            "sim_time_s": self.sim_time,
            "wall_time_s": self.wall_time,
            "timed_sim_time_s": self.timed_sim_time,
            "startup_time_s": self.startup_time,
            "real_time_factor": self.real_time_factor,
            "cpu_seconds": self.cpu_seconds,
        }


def within(errors: ArrayLike, tolerance: tuple[float, float]) -> NDArray[np.bool_]:
    """Whether each pose error (..., 3: x, y m, yaw rad) is within (xy m, yaw rad) of the goal."""
    e = np.asarray(errors, dtype=float)
    return (np.hypot(e[..., 0], e[..., 1]) <= tolerance[0]) & (np.abs(e[..., 2]) <= tolerance[1])


def _poses(messages: Sequence[PoseStamped], origin: float = 0.0) -> NDArray[np.float64]:
    """(k, 4): time (s) since `origin`, x, y, yaw; poses from before `origin` left out, and one
    per stamp, the last (a paused sim repeats its pose, as often as the wall clock lets it)."""
    rows = [(stamp_to_seconds(m.header.stamp) - origin, *pose_from_msg(m)) for m in messages]
    poses = np.array(rows, dtype=float).reshape(-1, 4)
    poses = poses[poses[:, 0] >= 0.0]
    last_of_its_stamp = np.append(poses[1:, 0] != poses[:-1, 0], True)
    return poses[last_of_its_stamp[: len(poses)]]


def _start_hardware(graph: Graph, probe: Probe, hardware: Sequence[NodeSpec]) -> None:
    """Start `hardware` and wait until `cell_states` has reported every cell."""
    count = SharedConfig.from_params(node_defaults("sim")).layout.count
    codec = JointCodec(count)
    seen = np.zeros(count, dtype=bool)

    def on_states(msg: JointState) -> None:
        seen[:] |= codec.unpack(msg)[4]

    subscription = probe.node.create_subscription(JointState, "cell_states", on_states, STREAM_SUBSCRIBE_QOS)
    try:
        for spec in hardware:
            graph.start(spec)
        graph.wait(lambda: bool(seen.all()), 60.0, "cell_states of every cell from the hardware")
    finally:
        probe.node.destroy_subscription(subscription)


def lockstep_nice(starter: int) -> int:
    """How much nicer than its starter (of niceness `starter`) a run in lockstep makes its
    processes: to LOCKSTEP_NICE, not that much more than a starter niced already (the benchmark
    smoke beside the tests), whose run at 19 beside a busy machine missed its timeouts."""
    return max(LOCKSTEP_NICE - starter, 0)


def run_experiment(
    start: Pose = PAPER_START,
    goal: Pose = PAPER_GOAL,
    law: str = "object_centred",
    duration: float = 30.0,
    sim_overrides: Mapping[str, Any] | None = None,
    controller_overrides: Mapping[str, Any] | None = None,
    teleports: Sequence[tuple[float, Pose]] = (),
    echo: Any = None,
    log_path: Path | None = None,
    wall_timeout: float | None = None,
    hardware: Sequence[NodeSpec] = (),
    pose_source: Sequence[NodeSpec] = (),
    until_settled: float | None = None,
) -> Result:
    """Run `sim` + `controller` from `start` to `goal` for `duration` s of sim time, or, with
    `until_settled`, until the true pose has stayed that long (s) within the goal tolerance.

    `teleports`: (sim time, pose) disturbances, sent on `sim/set_object_pose` once the sim
    clock passes each time. `hardware`: nodes that publish `cell_states` for every cell (the
    hardware in the loop); the run is then in wall time. `pose_source`: nodes between the sim
    and the controller (the camera path: marker_pose, pose_filter), started before the
    controller, on the sim's clock. Every process is ended before this
    returns, whatever happens.
    """
    env = isolated_environment()
    wall_clock = bool(hardware)
    # In lockstep the run keeps its own pace: it yields the CPU to whatever runs in wall time.
    nice = 0 if wall_clock else lockstep_nice(os.getpriority(os.PRIO_PROCESS, 0))
    controller_params = {"law": law, **(controller_overrides or {})}
    sim_params: dict[str, Any] = {"initial_pose": list(start), "start_paused": True}
    if wall_clock:
        sim_params["actuators"] = "external"
    else:
        # Lockstep as fast as it goes: the file's default paces the sim for a person watching.
        sim_params["real_time_factor"] = 0.0
        controller_params = {"use_sim_time": True, **controller_params}
    sim_params.update(sim_overrides or {})
    pending = sorted(teleports)
    tolerance = _tolerance(controller_overrides)
    with Graph(env, echo=echo, log_path=log_path) as graph:
        probe = Probe(int(env["ROS_DOMAIN_ID"]), name="experiment")
        try:
            truth = probe.record(PoseStamped, "ground_truth/object_pose", RECORD_QOS)
            measured = probe.record(PoseStamped, "object_pose", RECORD_QOS)
            accepted = probe.subscribe(PoseStamped, "controller/goal", LATCHED_QOS)
            goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
            teleport_pub = probe.publisher(PoseStamped, "sim/set_object_pose", 10)
            if hardware:
                _start_hardware(graph, probe, hardware)
            for spec in pose_source:
                clocked = {} if wall_clock else {"use_sim_time": True}
                graph.start(NodeSpec(spec.package, spec.executable, {**clocked, **spec.overrides}, nice=nice))
            graph.start(NodeSpec("fadm_control", "controller", controller_params, nice=nice))
            goal_msg = pose_to_msg(goal, seconds_to_stamp(0.0))

            def goal_accepted() -> bool:
                if accepted.last() is not None:
                    return True
                goal_pub.publish(goal_msg)
                time.sleep(0.05)
                return False

            graph.wait(goal_accepted, 60.0, "the controller to accept the goal")
            graph.start(NodeSpec("fadm_sim", "sim", sim_params, nice=nice))
            # Recorded from t = 0: the sim stays paused until the probe hears it.
            graph.wait(lambda: len(truth) > 0, 60.0, "the first true pose from the paused sim")
            pause = probe.node.create_client(SetBool, "sim/pause")
            graph.wait(lambda: pause.wait_for_service(timeout_sec=0.1), 30.0, "the sim's pause service")
            # The measured poses recorded from t = 0 as well: their writer found first.
            graph.wait(
                lambda: probe.node.count_publishers("object_pose") > 0, 30.0, "the object_pose publisher"
            )
            # Sim time starts at 0; with hardware, stamps are wall time and count from here.
            origin = time.time() if wall_clock else 0.0
            started = pause.call_async(SetBool.Request(data=False))
            graph.wait(started.done, 30.0, "the sim to start")
            unpaused = time.monotonic()
            cpu_start = {name: node.cpu_seconds() for name, node in graph.nodes.items()}
            recorder_start = time.process_time()
            # (wall time, sim time) when the sim's clock was first seen moving, and at the end
            timed: list[tuple[float, float]] = []
            inside_since = math.inf  # sim time (s) since which the true pose is within tolerance

            def finished() -> bool:
                nonlocal inside_since
                last = truth.last()
                now = stamp_to_seconds(last.header.stamp) - origin
                if not timed and now > 0.0:
                    timed.append((time.monotonic(), now))
                while pending and now >= pending[0][0]:
                    teleport_pub.publish(pose_to_msg(pending.pop(0)[1], last.header.stamp))
                if pending or not within(pose_error(pose_from_msg(last), goal), tolerance):
                    inside_since = math.inf
                elif inside_since == math.inf:
                    inside_since = now
                settled = until_settled is not None and now - inside_since >= until_settled
                if now < duration and not settled:
                    return False
                timed.append((time.monotonic(), now))
                return True

            graph.wait(finished, wall_timeout or 60.0 + 2.0 * duration, f"{duration:g} s of sim time")
            (moving, sim_from), (end, sim_to) = timed[0], timed[-1]
            cpu_end = {name: node.cpu_seconds() for name, node in graph.nodes.items()}
            cpu_end["recorder"], cpu_start["recorder"] = time.process_time(), recorder_start
            cpu = {
                name: end - began
                for name, end in cpu_end.items()
                if end is not None and (began := cpu_start.get(name)) is not None
            }
        finally:
            probe.close()
    return Result(
        law,
        start,
        goal,
        _poses(truth.snapshot(), origin),
        _poses(measured.snapshot(), origin),
        end - moving,
        sim_to - sim_from,
        moving - unpaused,
        tolerance,
        cpu,
        "HIL" if wall_clock else "sim",
    )


def _tolerance(controller_overrides: Mapping[str, Any] | None) -> tuple[float, float]:
    config = ControllerConfig.from_params({**node_defaults("controller"), **(controller_overrides or {})})
    return config.goal_tolerance_xy, config.goal_tolerance_yaw


def write_trajectory(result: Result, path: Path) -> None:
    """CSV: t, x, y, yaw of the true pose, then the camera's x, y, yaw at the nearest frame."""
    header = "t_s,x_m,y_m,yaw_rad"
    np.savetxt(path, result.truth, delimiter=",", header=header, comments="", fmt="%.9g")
    np.savetxt(
        path.with_name(path.stem + "_camera.csv"),
        result.measured,
        delimiter=",",
        header=header,
        comments="",
        fmt="%.9g",
    )


def table(results: Sequence[Result]) -> str:
    def row(cells: Sequence[str]) -> str:
        return "| " + " | ".join(cells) + " |"

    lines = [
        row(
            [
                "run",
                "final x (m)",
                "final y (m)",
                "final yaw (rad)",
                "|error| x, y (mm)",
                "|error| yaw (mrad)",
                "settling (s)",
                "sim (s)",
                "wall (s)",
                "real-time factor",
                "start-up (s)",
            ]
        ),
        row(["---"] * 11),
        row(["paper (experiment)", "0.01", "0.01", "0.05", "10, 10", "50", "", "", "", "", ""]),
    ]
    for r in results:
        ex, ey, eyaw = r.final_error
        settle = "not settled" if r.settling_time is None else f"{r.settling_time:.2f}"
        lines.append(
            row(
                [
                    f"{r.mode}, law {r.law}",
                    f"{r.final_pose[0]:.5f}",
                    f"{r.final_pose[1]:.5f}",
                    f"{r.final_pose[2]:.5f}",
                    f"{ex * 1e3:.3f}, {ey * 1e3:.3f}",
                    f"{eyaw * 1e3:.3f}",
                    settle,
                    f"{r.timed_sim_time:.1f}",
                    f"{r.wall_time:.2f}",
                    f"{r.real_time_factor:.1f}",
                    f"{r.startup_time:.2f}",
                ]
            )
        )
    return "\n".join(lines)


def argument_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The options of `python -m fadm_control.experiment` (and of the hardware-in-the-loop run)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--law", choices=["both", "object_centred", "paper"], default="both")
    parser.add_argument("--start", type=float, nargs=3, default=PAPER_START, metavar=("X", "Y", "YAW"))
    parser.add_argument("--goal", type=float, nargs=3, default=PAPER_GOAL, metavar=("X", "Y", "YAW"))
    parser.add_argument("--duration", type=float, default=30.0, help="sim time to run, s (default 30)")
    parser.add_argument("--no-noise", action="store_true", help="a perfect camera: no pose noise")
    parser.add_argument(
        "--out", type=Path, default=Path("runs"), help="parent of the run folder (default runs/)"
    )
    parser.add_argument("--quiet", action="store_true", help="do not echo the nodes' output")
    return parser


def run_and_report(args: argparse.Namespace, hardware: Sequence[NodeSpec] = ()) -> int:
    """Run what `args` asks, print the table and write the run folder (CSV, PNG, results.md/json)."""
    laws = ["object_centred", "paper"] if args.law == "both" else [args.law]
    sim_overrides = {"pose_noise_xy": 0.0, "pose_noise_yaw": 0.0} if args.no_noise else {}
    run_dir = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for law in laws:
        print(f"--- law {law}: {tuple(args.start)} -> {tuple(args.goal)}, {args.duration:g} s", flush=True)
        result = run_experiment(
            tuple(args.start),
            tuple(args.goal),
            law,
            args.duration,
            sim_overrides,
            echo=None if args.quiet else sys.stdout,
            log_path=run_dir / f"{law}.log",
            hardware=hardware,
        )
        write_trajectory(result, run_dir / f"trajectory_{law}.csv")
        figure5(result, run_dir / f"figure5_{law}.png")
        results.append(result)
    text = table(results)
    (run_dir / "results.md").write_text(text + "\n")
    (run_dir / "results.json").write_text(json.dumps([r.summary() for r in results], indent=2) + "\n")
    print()
    print(text)
    print(f"\nrun folder: {run_dir}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argument_parser(
        "python -m fadm_control.experiment",
        "Run the paper's experiment (or another start/goal) in simulation, for one or both laws.",
    )
    return run_and_report(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
