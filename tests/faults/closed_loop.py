"""Sim in the loop for the fault tests: the real `controller` and `sim` executables over DDS, started
as a user starts them (config/fadm.yaml, the controller on sim time), and a probe that records
every message, changes the sim's parameters while it runs, and can replace the sim by a new one.

Times: `received` lists hold wall receipt times (time.monotonic); `sim_time_at` turns one into
the sim time the probe had heard on `/clock` by then, the time the nodes on sim time went by.
"""

from __future__ import annotations

import bisect
import signal
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from fadm_control.experiment import RECORD_QOS
from fadm_core.config import ControllerConfig, node_defaults
from fadm_core.law import pose_error
from fadm_core.messages import JointCodec, pose_from_msg, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, LATCHED_QOS
from fadm_core.probe import Inbox
from fadm_sim.sim_config import SimConfig

from harness import RosGraph

Pose = tuple[float, float, float]
CONTROLLER = ControllerConfig.from_params(node_defaults("controller"))
SIM = SimConfig.from_params(node_defaults("sim"))
CODEC = JointCodec(CONTROLLER.shared.layout.count)
# What "converged" means here: the controller's goal tolerance, with the default camera noise.
TOLERANCE_XY, TOLERANCE_YAW = CONTROLLER.goal_tolerance_xy, CONTROLLER.goal_tolerance_yaw


def wheel_rates(msg: JointState) -> np.ndarray:
    """The `cell_<k>_wheel` velocities (rad/s) of a cell_commands or cell_states message."""
    return CODEC.unpack(msg)[3]


def stopped(msg: JointState) -> bool:
    """Every wheel of a cell_commands or cell_states message at 0."""
    return bool(np.all(wheel_rates(msg) == 0.0))


def stamp(msg: Any) -> float:
    return stamp_to_seconds(msg.header.stamp)


def received(inbox: Inbox) -> list[tuple[float, Any]]:
    """(wall receipt time, message) of everything `inbox` holds, in order of receipt."""
    with inbox.lock:
        return list(zip(inbox.received, inbox.messages, strict=True))


class ClosedLoop:
    """`controller` + `sim` (with the `sim` overrides) from `start` towards `goal`, every topic
    recorded by a reliable reader. The publishers keep only their last 10 messages, though: a
    probe that falls behind a sim at full speed may miss one, so pace the sim where that matters."""

    def __init__(
        self, rosgraph: RosGraph, start: Pose, goal: Pose, sim: dict[str, Any] | None = None
    ) -> None:
        self.g = rosgraph
        self.goal = goal
        probe = rosgraph.probe
        self.truth = probe.subscribe(PoseStamped, "ground_truth/object_pose", RECORD_QOS)
        self.poses = probe.subscribe(PoseStamped, "object_pose", RECORD_QOS)
        self.commands = probe.subscribe(JointState, "cell_commands", RECORD_QOS)
        self.states = probe.subscribe(JointState, "cell_states", RECORD_QOS)
        self.clock = probe.subscribe(Clock, "/clock", RECORD_QOS)
        self.diagnostics = probe.subscribe(DiagnosticArray, "/diagnostics", RECORD_QOS)
        self.goals_in_force = probe.subscribe(PoseStamped, "controller/goal", LATCHED_QOS)
        self.goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
        rosgraph.start("fadm_control", "controller", use_sim_time=True)
        goal_msg = pose_to_msg(goal, seconds_to_stamp(0.0))

        def goal_accepted() -> bool:
            if len(self.goals_in_force):
                return True
            self.goal_pub.publish(goal_msg)
            time.sleep(0.05)
            return False

        rosgraph.wait(goal_accepted, 30, "the controller to accept the goal")
        self.start_sim(start, **(sim or {}))
        self.run_sim()

    def start_sim(self, start: Pose, **overrides: Any) -> None:
        """Start a sim with the object at `start`, paused (its clock at 0) until `run_sim`."""
        heard = len(self.truth)
        self.g.start("fadm_sim", "sim", initial_pose=list(start), start_paused=True, **overrides)
        self.g.wait(lambda: len(self.truth) > heard, 30, "the first true pose of the new sim")

    def run_sim(self) -> None:
        answer = self.g.call(SetBool, "/sim/pause", SetBool.Request(data=False), idempotent=True)
        assert answer.success, answer.message

    def kill_sim(self) -> None:
        """End the sim with SIGKILL, as a crash would: no last words. The graph forgets it, so
        that a wait does not take its death for a failure."""
        sim = self.g.graph.nodes.pop("sim")
        sim.signal(signal.SIGKILL)
        sim.process.wait(timeout=10)

    def set_sim_parameters(self, **values: Any) -> tuple[bool, str]:
        """Set the sim's parameters in one call (so they change together); (successful, reason)."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]
        )
        result = self.g.call(SetParameters, "/sim/set_parameters", request, idempotent=True).results[0]
        return result.successful, result.reason

    def sim_time(self) -> float:
        """The latest sim time heard on /clock (s)."""
        last = self.clock.last()
        return -np.inf if last is None else stamp_to_seconds(last.clock)

    def wait_sim_time(self, seconds: float, timeout: float = 60.0) -> None:
        self.g.wait(lambda: self.sim_time() >= seconds, timeout, f"sim time {seconds:g} s")

    def sim_time_at(self, wall: float) -> float:
        """The sim time (s) the probe had heard on /clock by wall time `wall` (time.monotonic)."""
        heard = received(self.clock)
        index = bisect.bisect_right([w for w, _ in heard], wall) - 1
        return stamp_to_seconds(heard[index][1].clock) if index >= 0 else -np.inf

    def status(self, name: str) -> dict[str, str] | None:
        """The values of the latest /diagnostics status `name`, plus its `message`."""
        for array in reversed(self.diagnostics.snapshot()):
            for status in array.status:
                if status.name == name:
                    return {"message": status.message, **{kv.key: kv.value for kv in status.values}}
        return None

    def true_pose(self) -> Pose:
        return pose_from_msg(self.truth.last())

    def error(self) -> Pose:
        """|true pose - goal| per axis (m, m, rad), now."""
        e = pose_error(self.true_pose(), self.goal)
        return abs(e[0]), abs(e[1]), abs(e[2])

    def converged(self) -> bool:
        """Within the goal tolerance: distance <= goal_tolerance_xy and |yaw error| <= goal_tolerance_yaw."""
        ex, ey, eyaw = self.error()
        return bool(np.hypot(ex, ey) <= TOLERANCE_XY and eyaw <= TOLERANCE_YAW)

    def wait_converged(self, stay: float = 1.0, timeout: float = 60.0) -> tuple[float, Pose]:
        """Wait until the object is within tolerance, and still is `stay` s of sim time later.

        Returns (sim time it came within tolerance, s; final |error| per axis, m, m, rad).
        """
        self.g.wait(self.converged, timeout, f"the object within tolerance of {self.goal}")
        arrived = stamp(self.truth.last())
        self.wait_sim_time(arrived + stay, timeout)
        assert self.converged(), f"the object left the tolerance again: error {self.error()}"
        return arrived, self.error()


def convergence(arrived: float, final: Pose) -> str:
    """What `ClosedLoop.wait_converged` returned, for a test's report."""
    return (
        f"converged at {arrived:.2f} s, final error {final[0] * 1e3:.3f} mm, {final[1] * 1e3:.3f} mm, "
        f"{final[2] * 1e3:.2f} mrad"
    )
