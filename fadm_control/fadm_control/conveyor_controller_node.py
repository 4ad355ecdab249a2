"""`conveyor_controller`: traffic and the multi-object controller of a cellular conveyor.

Subscribes `objects/poses` (fadm_msgs/ObjectPoses, every object the pose source sees, with its
id) and `cell_states` (sensor_msgs/JointState: dead cells are learnt from wheels that do not turn
when commanded). For every `objects/poses` message, one control cycle (fadm_control.conveyor_control):
publishes `objects/motions` (fadm_msgs/ObjectMotions: per object its pose and commanded twist,
from which each driver or the simulator maps its own cells) and `objects/states`
(fadm_msgs/ObjectStates: status, goal and destination of every object), both stamped with the
poses' stamp; `/diagnostics` once a second. Services: `objects/add` (fadm_msgs/AddObject: an
object and its destination, refused with the reason) and `objects/remove` (fadm_msgs/RemoveObject).
An object seen but never added is tracked as unannounced and kept clear of; a known object with
no pose for `pose_timeout` s is lost: its cells stop and its slots stay held.
Parameters: the conveyor scenario (fadm_core.conveyor_setup.CONVEYOR_SCHEMA).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fadm_control.conveyor_control import ConveyorControl, Status
from fadm_core.conveyor_setup import CONVEYOR_SCHEMA, ConveyorSetup
from fadm_core.diagnostics import Health, diagnostics
from fadm_core.messages import FRAME, JointCodec, stamp_to_seconds
from fadm_core.node_runtime import (
    STREAM_PUBLISH_QOS,
    STREAM_SUBSCRIBE_QOS,
    declare_parameters,
    load_config,
    run,
)
from fadm_core.object_messages import motions_to_msg, poses_from_msg
from fadm_msgs.msg import ObjectMotions, ObjectPoses, ObjectState, ObjectStates
from fadm_msgs.srv import AddObject, RemoveObject

DIAGNOSTICS_PERIOD = 1.0  # s of wall time
TIMINGS_KEPT = 1000  # cycles whose controller time the diagnostics' p99 is over


class ConveyorControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("conveyor_controller")
        declare_parameters(self, CONVEYOR_SCHEMA, ConveyorSetup().parameters())
        self.setup = s = load_config(self, ConveyorSetup.from_params, lambda _: None)
        self.control = ConveyorControl(s)
        count = s.rows * s.cols
        self._codec = JointCodec(count)
        self._measured_steer = np.zeros(count)
        self._commanded = np.zeros(count)
        self._now = 0.0  # s, the latest poses' stamp
        self._cycles = self._refused_poses = self._conflicts = 0
        self._last_refusal = ""
        self._controller_ms: deque[float] = deque(maxlen=TIMINGS_KEPT)
        self._motions = self.create_publisher(ObjectMotions, "objects/motions", STREAM_PUBLISH_QOS)
        self._states = self.create_publisher(ObjectStates, "objects/states", STREAM_PUBLISH_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Taken serialized: decoding a JointState of every cell the general way costs milliseconds.
        self.create_subscription(
            JointState, "cell_states", self._on_cell_states, STREAM_SUBSCRIBE_QOS, raw=True
        )
        self.create_subscription(ObjectPoses, "objects/poses", self._on_poses, STREAM_SUBSCRIBE_QOS)
        self.create_service(AddObject, "objects/add", self._on_add)
        self.create_service(RemoveObject, "objects/remove", self._on_remove)
        self.create_timer(
            DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def _on_add(self, request: AddObject.Request, response: AddObject.Response) -> AddObject.Response:
        pose = (request.x, request.y, request.yaw)
        destination = (request.destination_x, request.destination_y, request.destination_yaw)
        if not all(np.isfinite(pose)):
            reason: str | None = f"pose {pose} is not finite"
        else:
            reason = self.control.add(request.id, pose, destination)
        response.accepted = reason is None
        response.reason = reason or ""
        if reason is not None:
            self.get_logger().info(f"object {request.id} refused: {reason}")
        return response

    def _on_remove(
        self, request: RemoveObject.Request, response: RemoveObject.Response
    ) -> RemoveObject.Response:
        reason = self.control.remove(request.id)
        response.removed = reason is None
        response.reason = reason or ""
        return response

    def _on_cell_states(self, data: bytes) -> None:
        try:
            stamp, steer, _, _, wheel_rate, present = self._codec.unpack_bytes(data)
        except ValueError as exc:
            self.get_logger().warning(f"cell_states refused: {exc}", throttle_duration_sec=1.0)
            return
        self._measured_steer[present] = steer[present]
        heard = present & np.isfinite(wheel_rate)
        commanded = np.where(heard, self._commanded, 0.0)
        self.control.learn(stamp, commanded, np.where(heard, wheel_rate, 0.0))

    def _on_poses(self, msg: ObjectPoses) -> None:
        try:
            poses = poses_from_msg(msg)
        except ValueError as exc:
            self._refused_poses += 1
            self._last_refusal = str(exc)
            self.get_logger().warning(f"objects/poses refused: {exc}", throttle_duration_sec=1.0)
            return
        self._now = now = stamp_to_seconds(msg.header.stamp)
        cycle = self.control.cycle(now, poses, self._measured_steer)
        assert cycle.decision is not None
        self._commanded = cycle.decision.commands.wheel_rate
        self._conflicts += cycle.decision.conflicts
        self._controller_ms.append(cycle.cycle_ms)
        self._cycles += 1
        self._motions.publish(
            motions_to_msg(msg.header.stamp, cycle.ids, cycle.poses, cycle.twists, cycle.moving)
        )
        self._states.publish(self._object_states(msg, cycle.goals))

    def _object_states(
        self, poses: ObjectPoses, goals: dict[int, tuple[float, float, float]]
    ) -> ObjectStates:
        control = self.control
        msg = ObjectStates()
        msg.header.stamp = poses.header.stamp
        msg.header.frame_id = FRAME
        for ident in sorted({*control.known, *control.unannounced}):
            known = control.known.get(ident)
            estimate = known.estimate if known is not None else control.unannounced[ident]
            state = ObjectState(id=ident, status=int(control.status(ident, self._now)))
            if estimate is not None:
                state.x, state.y, state.yaw = estimate
            goal = goals.get(ident, estimate)
            if goal is not None:
                state.goal_x, state.goal_y, state.goal_yaw = goal
            if known is not None:
                state.destination_x, state.destination_y, state.destination_yaw = control.destination(ident)
            msg.objects.append(state)
        return msg

    def on_shutdown(self) -> None:
        """Every object's cells stop."""
        known = sorted(self.control.known)
        poses = np.array(
            [self.control.known[i].estimate or (0.0, 0.0, 0.0) for i in known], dtype=float
        ).reshape(-1, 3)
        stop = motions_to_msg(
            self.get_clock().now().to_msg(),
            known,
            poses,
            np.zeros_like(poses),
            np.zeros(len(known), dtype=bool),
        )
        self._motions.publish(stop)

    def _publish_diagnostics(self) -> None:
        control = self.control
        statuses = [control.status(i, self._now) for i in control.known]
        timings = np.array(self._controller_ms)
        values = {
            "objects": str(len(control.known)),
            "lost": str(statuses.count(Status.LOST)),
            "unannounced": str(len(control.unannounced)),
            "cycles": str(self._cycles),
            "deadlocks": str(control.traffic.deadlocks),
            "diverted": str(control.traffic.diverted),
            "dead_cells": str(int(control.stuck.stuck.sum())),
            "blocked_slots": str(len(control.traffic.blocked)),
            "cell_conflicts": str(self._conflicts),
            "controller_ms_p99": f"{np.quantile(timings, 0.99):.3f}" if timings.size else "",
            "refused_poses": str(self._refused_poses),
            "last_refusal": self._last_refusal,
        }
        if control.traffic.deadlocks or self._conflicts:
            level, message = DiagnosticStatus.ERROR, "deadlocks or cells claimed by two objects"
        elif Status.LOST in statuses:
            level, message = DiagnosticStatus.WARN, f"{statuses.count(Status.LOST)} objects lost"
        else:
            level, message = DiagnosticStatus.OK, f"{len(control.known)} objects"
        self._diagnostics.publish(
            diagnostics(
                self.get_clock().now().to_msg(), {"conveyor_controller": Health(level, message, values)}
            )
        )


def main(args: list[str] | None = None) -> int:
    return run(ConveyorControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
