"""`conveyor_sim`: a cellular conveyor's table in simulation, for the graph of many objects.

Every 1 / rate_hz s of wall time: the cells under each object of the latest `objects/motions`
(fadm_msgs/ObjectMotions) are mapped from that object's motion with the controller's own code
(`fadm_core.object_cells`: the per-object, decentralised command), the drives move (rate- and
acceleration-limited; dead cells' wheels stuck at zero), and each object moves by its own
power-dissipation solve (`fadm_sim.conveyor_physics`). Published: `objects/poses` (the camera:
true poses with Gaussian noise), `ground_truth/objects/poses`, `cell_states` (every cell; a dead
cell's wheel at zero), all stamped with the sim's own time (steps of 1 / rate_hz from 0, behind
the wall clock when the machine is slow), and once a second `/diagnostics` (collisions, least gap).
Motions older than `pose_timeout` s stop every cell. Services `sim/add_object` and
`sim/remove_object` put objects on the table and take them off.
Parameters: the conveyor scenario (fadm_core.conveyor_setup.CONVEYOR_SCHEMA), and
`physics_processes` (fadm_sim.conveyor_table.CONVEYOR_SIM_SCHEMA).
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fadm_core.conveyor_setup import CONVEYOR_SCHEMA, ConveyorSetup
from fadm_core.diagnostics import Health, diagnostics
from fadm_core.footprints import posed
from fadm_core.messages import JointCodec, seconds_to_stamp
from fadm_core.node_runtime import (
    STREAM_PUBLISH_QOS,
    STREAM_SUBSCRIBE_QOS,
    declare_parameters,
    load_config,
    parameter_values,
    run,
)
from fadm_core.object_messages import motions_from_msg, poses_to_msg
from fadm_msgs.msg import ObjectMotions, ObjectPoses
from fadm_msgs.srv import AddObject, RemoveObject
from fadm_sim.conveyor_physics import footprint_gap
from fadm_sim.conveyor_table import CONVEYOR_SIM_DEFAULTS, CONVEYOR_SIM_SCHEMA, ConveyorTable

DIAGNOSTICS_PERIOD = 1.0  # s of wall time


class ConveyorSimNode(Node):
    def __init__(self) -> None:
        super().__init__("conveyor_sim")
        declare_parameters(self, CONVEYOR_SCHEMA, ConveyorSetup().parameters())
        declare_parameters(self, CONVEYOR_SIM_SCHEMA, CONVEYOR_SIM_DEFAULTS)
        self.setup = s = load_config(self, ConveyorSetup.from_params, lambda _: None)
        processes = CONVEYOR_SIM_SCHEMA.params["physics_processes"].read(parameter_values(self))
        self._rng = np.random.default_rng(s.seed)
        self.dead = s.dead_cells(self._rng)  # drawn first, as the one-process runner draws them
        layout = s.layout
        self.bounds = (layout.x.min(), layout.x.max(), layout.y.min(), layout.y.max())
        self.cells = s.object_cells()
        self.cells.set_dead(self.dead)
        self.table = ConveyorTable(s, self.dead, processes)
        self.physics = self.table.physics
        self._codec = JointCodec(layout.count)
        self._motions: tuple[list[int], np.ndarray, np.ndarray, np.ndarray] = (
            [],
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros(0, dtype=bool),
        )
        self._spawned: dict[int, tuple[float, float, float]] = {}  # id -> the pose it was put at
        self._motions_step = 0  # the step at which the latest motions came
        self.collisions = self.shared_cell_steps = self.steps = self.refused_motions = 0
        self.steps_closer_than_pitch = 0  # steps with two footprints less than a cell pitch apart
        self.min_gap = math.inf
        self._last_refusal = ""
        self._poses = self.create_publisher(ObjectPoses, "objects/poses", STREAM_PUBLISH_QOS)
        self._truth = self.create_publisher(ObjectPoses, "ground_truth/objects/poses", STREAM_PUBLISH_QOS)
        self._states = self.create_publisher(JointState, "cell_states", STREAM_PUBLISH_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(ObjectMotions, "objects/motions", self._on_motions, STREAM_SUBSCRIBE_QOS)
        self.create_service(AddObject, "sim/add_object", self._on_add)
        self.create_service(RemoveObject, "sim/remove_object", self._on_remove)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(s.period, self._step, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics, clock=steady)

    def destroy_node(self) -> None:
        self.table.close()  # the physics' other processes, if any
        super().destroy_node()

    def _on_motions(self, msg: ObjectMotions) -> None:
        try:
            self._motions = motions_from_msg(msg)
            self._motions_step = self.steps
        except ValueError as exc:
            self.refused_motions += 1
            self._last_refusal = str(exc)
            self.get_logger().warning(f"objects/motions refused: {exc}", throttle_duration_sec=1.0)

    def _on_add(self, request: AddObject.Request, response: AddObject.Response) -> AddObject.Response:
        pose = (request.x, request.y, request.yaw)
        if self._spawned.get(request.id) == pose and request.id in self.physics.bodies:
            response.accepted = True  # the same request again: its answer was lost
            return response
        response.reason = self._refuse_spawn(request.id, pose) or ""
        response.accepted = not response.reason
        if response.accepted:
            self.physics.spawn(request.id, pose)
            self._spawned[request.id] = pose
        return response

    def _refuse_spawn(self, ident: int, pose: tuple[float, float, float]) -> str | None:
        if ident in self.physics.bodies:
            return f"object {ident} is already on the table"
        if not all(math.isfinite(v) for v in pose):
            return f"pose {pose} is not finite"
        x_min, x_max, y_min, y_max = self.bounds
        if not (x_min <= pose[0] <= x_max and y_min <= pose[1] <= y_max):
            return f"({pose[0]:.4g}, {pose[1]:.4g}) m is off the table"
        corners = posed(self.physics.vertices, pose)
        for other, body in self.physics.bodies.items():
            if footprint_gap(corners, posed(self.physics.vertices, body.pose)) <= 0.0:
                return f"it would overlap object {other}"
        return None

    def _on_remove(
        self, request: RemoveObject.Request, response: RemoveObject.Response
    ) -> RemoveObject.Response:
        response.removed = request.id in self.physics.bodies
        if response.removed:
            self.physics.remove(request.id)
            del self._spawned[request.id]
        else:
            response.reason = f"no object {request.id} on the table"
        return response

    def _step(self) -> None:
        s = self.setup
        ids, poses, twists, moving = self._motions
        # Only objects still on the table; a motion's pose is the controller's estimate. Motions
        # older than pose_timeout stop every cell, as a driver's command watchdog does.
        fresh = (self.steps - self._motions_step) * s.period <= s.pose_timeout
        keep = [k for k, ident in enumerate(ids) if fresh and ident in self.physics.bodies]
        a = self.table.actuators
        mapped = self.cells.setpoints(poses[keep], twists[keep], moving[keep], a.steer_angle)
        step = self.table.step(mapped.commands.steer_angle, mapped.commands.wheel_rate)
        self.steps += 1
        self.collisions += step.new_collisions
        self.shared_cell_steps += int(step.shared_cells.size > 0)
        self.min_gap = min(self.min_gap, step.min_gap)
        self.steps_closer_than_pitch += int(step.min_gap < s.pitch)
        stamp = seconds_to_stamp(self.steps * s.period)
        truth = self.table.poses()
        self._truth.publish(poses_to_msg(stamp, truth))
        self._poses.publish(poses_to_msg(stamp, {i: s.seen(pose, self._rng) for i, pose in truth.items()}))
        self._states.publish(
            self._codec.states_bytes(
                stamp, a.steer_angle, a.steer_rate, a.wheel_angle, self.table.wheel_rate()
            )
        )

    def _publish_diagnostics(self) -> None:
        values = {
            "objects": str(len(self.physics.bodies)),
            "steps": str(self.steps),
            "collisions": str(self.collisions),
            "shared_cell_steps": str(self.shared_cell_steps),
            "steps_closer_than_pitch": str(self.steps_closer_than_pitch),
            "min_gap_m": "inf" if math.isinf(self.min_gap) else f"{self.min_gap:.5f}",
            "dead_cells": str(int(self.dead.sum())),
            "refused_motions": str(self.refused_motions),
            "last_refusal": self._last_refusal,
        }
        if self.collisions:
            level, message = DiagnosticStatus.ERROR, f"{self.collisions} collisions"
        else:
            level, message = DiagnosticStatus.OK, f"{len(self.physics.bodies)} objects, no collision"
        self._diagnostics.publish(
            diagnostics(self.get_clock().now().to_msg(), {"conveyor_sim": Health(level, message, values)})
        )


def main(args: list[str] | None = None) -> int:
    return run(ConveyorSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
