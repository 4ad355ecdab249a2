"""`controller`: pose estimate + goal in, per-cell steering angles and wheel rates out.

Subscribes `object_pose` (best effort) and `goal_pose` (reliable, depth 5, as RViz sends it);
publishes `cell_commands` on every pose and, when poses come slower, at `rate_hz`, stamped
with the stamp of the pose they come from; `~/tracking_error` (Vector3Stamped: x, y in m,
z = yaw in rad, pose - goal),
`~/target_twist` (TwistStamped, `table`: the commanded motion about the object's centre, after
desaturation; zero while stopped; stamped as the commands, only while someone reads it),
`~/goal_reached` (Bool, latched), `~/goal` (PoseStamped, latched: the goal in force),
`/diagnostics` once a second and on every change of state (and on every rejected goal).

Bad input (see fadm_control.controller for the rules): a refused pose is answered at once by a
stop, a refused goal leaves the previous one; each is counted in `/diagnostics`
(`rejected_poses`, `rejected_goals`, with the last reason of each) and logged as a warning, at
most once a second for poses (a broken estimator sends 50 a second), every time for goals.
A quaternion need not be normalised: any finite, non-zero one gives the yaw of its direction;
a zero or non-finite one is refused. A command answering a refused pose carries that pose's
stamp (so that the sim's lockstep takes it as the answer), except a stamp more than
`pose_timeout` ahead of the clock, which comes from another clock: such commands are stamped
zero, and so are those after the clock went back by more than that (a restarted sim), until
a new pose comes.
"""

from __future__ import annotations

import math
import time
from collections import Counter

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import MarkerArray

from fadm_control.controller import Controller, CycleMonitor, Decision
from fadm_core.config import CONTROLLER_SCHEMA, ControllerConfig
from fadm_core.diagnostics import Health, diagnostics
from fadm_core.law import Gains, centre_twist
from fadm_core.markers import MARKERS_PERIOD, controller_view
from fadm_core.messages import (
    JointCodec,
    pose_from_bytes,
    pose_from_msg,
    pose_to_msg,
    stamp_from_bytes,
    stamp_to_seconds,
)
from fadm_core.node_runtime import (
    GOAL_QOS,
    LATCHED_QOS,
    STREAM_PUBLISH_QOS,
    STREAM_SUBSCRIBE_QOS,
    GraphCount,
    declare_parameters,
    load_config,
    now_seconds,
    run,
)


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        declare_parameters(self, CONTROLLER_SCHEMA)
        config = load_config(self, ControllerConfig.from_params, self._reconfigure)
        self._controller = Controller(config)
        self._codec = JointCodec(config.shared.layout.count)
        self._rejected: Counter[str] = Counter()
        self._last_rejection: dict[str, str] = {}
        self._pose_stamp: TimeMsg | None = None
        self._last: Decision | None = None
        self._commands = self.create_publisher(JointState, "cell_commands", STREAM_PUBLISH_QOS)
        self._tracking_error = self.create_publisher(Vector3Stamped, "~/tracking_error", STREAM_PUBLISH_QOS)
        self._tracking_error_readers = GraphCount(self._tracking_error.get_subscription_count)
        self._target_twist = self.create_publisher(TwistStamped, "~/target_twist", STREAM_PUBLISH_QOS)
        self._target_twist_readers = GraphCount(self._target_twist.get_subscription_count)
        self._goal_reached = self.create_publisher(Bool, "~/goal_reached", LATCHED_QOS)
        self._active_goal = self.create_publisher(PoseStamped, "~/goal", LATCHED_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Raw: a pose read from its bytes instead of five Python objects, on the critical path.
        self.create_subscription(PoseStamped, "object_pose", self._on_pose, STREAM_SUBSCRIBE_QOS, raw=True)
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, GOAL_QOS)
        self._timer = self.create_timer(1.0 / config.rate_hz, self._on_timer)
        self._cycles = CycleMonitor(1.0 / config.rate_hz)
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
            self._cycles.restart(1.0 / config.rate_hz)
        self.get_logger().info(
            f"parameters changed: law {config.law}, k = ({config.k1:g}, {config.k2:g}, {config.k3:g})"
        )

    def _reject(self, what: str, reason: str) -> None:
        self._rejected[what] += 1
        self._last_rejection[what] = reason
        message = f"{what} rejected ({self._rejected[what]} so far): {reason}"
        # rclpy ties the throttle to each call site, so the two policies need two calls.
        if what == "pose":
            self.get_logger().warning(message, throttle_duration_sec=1.0)
        else:
            self.get_logger().warning(message)

    def _on_pose(self, data: bytes) -> None:
        begin = time.perf_counter()
        now = now_seconds(self)
        stamp = stamp_from_bytes(data)
        fault: str | None
        try:
            pose = pose_from_bytes(data)
        except ValueError as exc:
            fault = str(exc)
            self._controller.refuse_pose(fault)
        else:
            fault = self._controller.set_pose(pose, stamp_to_seconds(stamp), now)
        if fault is not None:
            self._reject("pose", fault)
        self._pose_stamp = stamp
        self._last_pose_answer = now
        self._publish(begin, now)

    def _on_goal(self, msg: PoseStamped) -> None:
        try:
            reason = self._controller.set_goal(pose_from_msg(msg))
        except ValueError as exc:
            reason = str(exc)
        if reason is not None:
            self._reject("goal", f"{reason}; keeping the previous goal {self._controller.goal}")
            self._publish_diagnostics()
            return
        goal = self._controller.goal
        assert goal is not None
        self.get_logger().info(f"new goal {tuple(round(v, 4) for v in goal)}")
        self._active_goal.publish(pose_to_msg(goal, msg.header.stamp))
        self._publish()

    def _on_timer(self) -> None:
        # The timer fills the gaps between poses: while they come at rate_hz or faster, each
        # was answered already and a second command would only double the traffic. A clock
        # that went back (a restarted sim) leaves the last answer in its future: no gap to wait for.
        begin = time.perf_counter()
        now = now_seconds(self)
        since_answer = now - self._last_pose_answer
        if since_answer < 0.0:
            self._cycles.restart(self._cycles.period)
        if not 0.0 <= since_answer < 1.5 / self._controller.config.rate_hz:
            self._publish(begin, now)

    def _publish(self, begin: float | None = None, now: float | None = None) -> None:
        """Compute and publish the command at `now` (s, default: the clock's time); a control
        cycle when `begin` (time.perf_counter() at the start of the pose or timer callback) is given."""
        if now is None:
            now = now_seconds(self)
        decision = self._controller.update(now)
        # Stamped with the pose the command comes from; zero before any pose, so that nothing
        # (a latency probe, the sim's lockstep) takes a stop command for an answer to a pose,
        # and zero for a stamp from another clock, which the sim would hold the command back for.
        pose_stamp = self._pose_stamp
        if pose_stamp is None or self._controller.from_the_future(stamp_to_seconds(pose_stamp), now):
            stamp = TimeMsg()
        else:
            stamp = pose_stamp
        commands = decision.commands
        # Before the commands: a pose filter must know the command before the sim, in lockstep,
        # steps on and exposes the next frame.
        if self._target_twist_readers():
            self._publish_target_twist(decision, stamp)
        self._commands.publish(self._codec.commands_bytes(stamp, commands.steer_angle, commands.wheel_rate))
        if begin is not None:
            self._cycles.record(time.perf_counter() - begin, now)
        # Nobody listening (a latency benchmark, a bare graph): skip building what no one would read.
        if decision.error is not None and self._tracking_error_readers():
            error = Vector3Stamped()
            error.header.stamp = stamp
            error.header.frame_id = "table"
            error.vector.x, error.vector.y, error.vector.z = decision.error
            self._tracking_error.publish(error)
        previous, self._last = self._last, decision
        if previous is None or previous.goal_reached != decision.goal_reached:
            self._goal_reached.publish(Bool(data=decision.goal_reached))
        if previous is None or previous.situation != decision.situation:
            # rclpy ties a severity to each call site, so the two levels need two calls.
            if decision.tracking:
                self.get_logger().info(decision.reason)
            else:
                self.get_logger().warning(decision.reason)
            self._publish_diagnostics()

    def _publish_target_twist(self, decision: Decision, stamp: TimeMsg) -> None:
        twist = TwistStamped()
        twist.header.stamp = stamp
        twist.header.frame_id = "table"
        pose, goal, config = self._controller.pose, self._controller.goal, self._controller.config
        if decision.tracking and pose is not None and goal is not None:
            vx, vy, yaw_rate = centre_twist(pose, goal, Gains(config.k1, config.k2, config.k3), config.law)
            scale = decision.commands.scale
            twist.twist.linear.x, twist.twist.linear.y, twist.twist.angular.z = (
                scale * vx,
                scale * vy,
                scale * yaw_rate,
            )
        self._target_twist.publish(twist)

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
            "last_rejected_pose": self._last_rejection.get("pose", "none"),
            "last_rejected_goal": self._last_rejection.get("goal", "none"),
            "clock_jumps_back": str(self._controller.clock_jumps),
            "cycles": str(self._cycles.cycles),
            "late_cycles": str(self._cycles.late),
            "last_late_cycle": self._cycles.last_late,
            "longest_cycle_ms": f"{1e3 * self._cycles.longest:.3f}",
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
        # Building the view takes about a millisecond: never while no RViz looks (at 1 kHz,
        # those milliseconds made most of the late cycles).
        if self._last is not None and self._markers.get_subscription_count():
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
