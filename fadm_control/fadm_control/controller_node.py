"""`controller`: pose estimate + goal in, per-cell steering angles and wheel rates out.

Subscribes `object_pose` (best effort) and `goal_pose` (reliable, depth 5, as RViz sends it);
publishes `cell_commands` on every pose and, when poses come slower, at `rate_hz`, stamped
with the stamp of the pose they come from; `~/tracking_error` (Vector3Stamped: x, y in m,
z = yaw in rad, pose - goal),
`~/goal_reached` (Bool, latched), `~/goal` (PoseStamped, latched: the goal in force),
`/diagnostics` once a second and on every change of state.
"""

from __future__ import annotations

import math
from collections import Counter

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from fadm_control.config import ControllerConfig
from fadm_control.controller import Controller, Decision
from fadm_control.markers import MARKERS_PERIOD, controller_view
from fadm_control.messages import (
    Health,
    JointCodec,
    diagnostics,
    pose_from_msg,
    pose_to_msg,
    stamp_to_seconds,
)
from fadm_control.node_runtime import (
    GOAL_QOS,
    LATCHED_QOS,
    STREAM_PUBLISH_QOS,
    STREAM_SUBSCRIBE_QOS,
    declare_parameters,
    load_config,
    now_seconds,
    run,
)


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        declare_parameters(self)
        config = load_config(self, ControllerConfig.from_params, self._reconfigure)
        self._controller = Controller(config)
        self._codec = JointCodec(config.shared.layout.count)
        self._rejected: Counter[str] = Counter()
        self._pose_stamp: TimeMsg | None = None
        self._last: Decision | None = None
        self._commands = self.create_publisher(JointState, "cell_commands", STREAM_PUBLISH_QOS)
        self._tracking_error = self.create_publisher(Vector3Stamped, "~/tracking_error", STREAM_PUBLISH_QOS)
        self._goal_reached = self.create_publisher(Bool, "~/goal_reached", LATCHED_QOS)
        self._active_goal = self.create_publisher(PoseStamped, "~/goal", LATCHED_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(PoseStamped, "object_pose", self._on_pose, STREAM_SUBSCRIBE_QOS)
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, GOAL_QOS)
        self._timer = self.create_timer(1.0 / config.rate_hz, self._on_timer)
        self._last_pose_answer = -math.inf
        # Wall time: health must keep coming while the sim is paused or slow.
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._markers = self.create_publisher(MarkerArray, "markers", 5)
        self.create_timer(
            MARKERS_PERIOD, self._publish_markers, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.get_logger().info(
            f"{config.shared.layout.count} cells, law {config.law}, "
            f"k = ({config.k1:g}, {config.k2:g}, {config.k3:g}), {config.rate_hz:g} Hz"
        )

    def _reconfigure(self, config: ControllerConfig) -> None:
        rate_changed = config.rate_hz != self._controller.config.rate_hz
        self._controller.reconfigure(config)
        if rate_changed:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / config.rate_hz, self._on_timer)
        self.get_logger().info(
            f"parameters changed: law {config.law}, k = ({config.k1:g}, {config.k2:g}, {config.k3:g})"
        )

    def _reject(self, what: str, reason: str) -> None:
        self._rejected[what] += 1
        self.get_logger().warning(
            f"{what} rejected ({self._rejected[what]} so far): {reason}", throttle_duration_sec=1.0
        )

    def _on_pose(self, msg: PoseStamped) -> None:
        try:
            pose = pose_from_msg(msg)
        except ValueError as exc:
            self._reject("pose", str(exc))
            return
        fault = self._controller.set_pose(pose, stamp_to_seconds(msg.header.stamp), now_seconds(self))
        if fault is not None:
            self._reject("pose", fault)
        self._pose_stamp = msg.header.stamp
        self._last_pose_answer = now_seconds(self)
        self._publish()

    def _on_goal(self, msg: PoseStamped) -> None:
        try:
            reason = self._controller.set_goal(pose_from_msg(msg))
        except ValueError as exc:
            reason = str(exc)
        if reason is not None:
            self._reject("goal", f"{reason}; keeping the previous goal {self._controller.goal}")
            return
        goal = self._controller.goal
        assert goal is not None
        self.get_logger().info(f"new goal {tuple(round(v, 4) for v in goal)}")
        self._active_goal.publish(pose_to_msg(goal, msg.header.stamp))
        self._publish()

    def _on_timer(self) -> None:
        # The timer fills the gaps between poses: while they come at rate_hz or faster, each
        # was answered already and a second command would only double the traffic.
        if now_seconds(self) - self._last_pose_answer >= 1.5 / self._controller.config.rate_hz:
            self._publish()

    def _publish(self) -> None:
        decision = self._controller.update(now_seconds(self))
        # Stamped with the pose the command comes from; zero before any pose, so that nothing
        # (a latency probe, the sim's lockstep) takes a stop command for an answer to a pose.
        stamp = self._pose_stamp if self._pose_stamp is not None else TimeMsg()
        commands = decision.commands
        self._commands.publish(self._codec.commands(stamp, commands.steer_angle, commands.wheel_rate))
        if decision.error is not None:
            error = Vector3Stamped()
            error.header.stamp = stamp
            error.header.frame_id = "table"
            error.vector.x, error.vector.y, error.vector.z = decision.error
            self._tracking_error.publish(error)
        previous, self._last = self._last, decision
        if previous is None or previous.goal_reached != decision.goal_reached:
            self._goal_reached.publish(Bool(data=decision.goal_reached))
        if previous is None or previous.reason != decision.reason:
            # rclpy ties a severity to each call site, so the two levels need two calls.
            if decision.tracking:
                self.get_logger().info(decision.reason)
            else:
                self.get_logger().warning(decision.reason)
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        decision = self._last
        if decision is None:
            return
        values = {
            "law": self._controller.config.law,
            "goal": str(self._controller.goal),
            "goal_reached": str(decision.goal_reached),
            "pose_age_s": "none" if decision.pose_age is None else f"{decision.pose_age:.4f}",
            "desaturation_scale": f"{decision.commands.scale:.4f}",
            "rejected_poses": str(self._rejected["pose"]),
            "rejected_goals": str(self._rejected["goal"]),
        }
        if decision.error is not None:
            values.update(
                error_x=f"{decision.error[0]:.6f}",
                error_y=f"{decision.error[1]:.6f}",
                error_yaw=f"{decision.error[2]:.6f}",
            )
        level = DiagnosticStatus.OK if decision.tracking else DiagnosticStatus.WARN
        self._diagnostics.publish(
            diagnostics(
                self.get_clock().now().to_msg(), {"controller": Health(level, decision.reason, values)}
            )
        )

    def _publish_markers(self) -> None:
        if self._last is not None:
            commands, shared = self._last.commands, self._controller.config.shared
            self._markers.publish(
                controller_view(
                    self.get_clock().now().to_msg(),
                    shared,
                    commands.steer_angle,
                    commands.wheel_rate,
                    self._controller.pose,
                    self._controller.goal,
                )
            )

    def on_shutdown(self) -> None:
        """Leave every wheel commanded to stop, steering held."""
        last = self._last
        if last is not None:
            stopped = last.commands.wheel_rate * 0.0
            self._commands.publish(
                self._codec.commands(self.get_clock().now().to_msg(), last.commands.steer_angle, stopped)
            )


def main(args: list[str] | None = None) -> int:
    return run(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
