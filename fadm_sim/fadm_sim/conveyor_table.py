"""A conveyor scenario's table as the simulator models it: every cell's drives (rate- and
acceleration-limited, `fadm_core.actuators`), the dead cells' wheels stuck at zero, and the
parcels' physics (`fadm_sim.conveyor_physics`). The one-process runner and `conveyor_sim` both
step it.

No rclpy here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fadm_core.actuators import CellActuators
from fadm_core.arrays import FloatArray
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_core.schema import Kind, Param, Schema
from fadm_sim.conveyor_physics import ConveyorPhysics, ConveyorStep
from fadm_sim.physics_shards import ShardedPhysics

Pose = tuple[float, float, float]

# conveyor_sim's own parameters, beyond the scenario's (CONVEYOR_SCHEMA), and their defaults.
CONVEYOR_SIM_SCHEMA = Schema(
    "conveyor_sim (beyond the scenario's parameters above)",
    {
        "physics_processes": Param(
            "physics_processes",
            Kind.INTEGER,
            "processes, the node's included, that share the parcels' physics (the same steps, sooner)",
            minimum=1,
            read_only=True,
        )
    },
)
CONVEYOR_SIM_DEFAULTS = {"physics_processes": 1}


class ConveyorTable:
    """The table of `setup` with the cells `dead` ((n,) bool) stuck."""

    def __init__(self, setup: ConveyorSetup, dead: NDArray[np.bool_], physics_processes: int = 1) -> None:
        """`physics_processes`: how many processes, this one included, share the parcels'
        solves (`fadm_sim.physics_shards`); the steps are the same whatever their number."""
        self.setup = setup
        self.dead = dead
        self.actuators = CellActuators(setup.limits, setup.rows * setup.cols)
        args = (setup.layout, setup.parcel, setup.mu_roll, setup.mu_lateral)
        self.physics = (
            ShardedPhysics(*args, watch_gap=setup.slot_size, shards=physics_processes)
            if physics_processes > 1
            else ConveyorPhysics(*args, watch_gap=setup.slot_size)
        )

    def step(self, steer_angle: FloatArray, wheel_rate: FloatArray) -> ConveyorStep:
        """One period: the drives follow the setpoints (rad, rad/s per cell), the parcels move."""
        s = self.setup
        self.actuators.checked_step(s.period, steer_angle, wheel_rate)
        rim = self.actuators.rim_speed(s.wheel_radius)
        rim[self.dead] = 0.0
        return self.physics.step(s.period, self.actuators.rolling_direction(), rim)

    def poses(self) -> dict[int, Pose]:
        """Every parcel's true pose (x, y m, yaw rad) by id."""
        return {
            i: (float(b.pose[0]), float(b.pose[1]), float(b.pose[2])) for i, b in self.physics.bodies.items()
        }

    def wheel_rate(self) -> FloatArray:
        """Every cell's wheel rate (rad/s) as its encoder reports it: a dead cell's at zero."""
        return np.where(self.dead, 0.0, self.actuators.wheel_rate)

    def close(self) -> None:
        """End the physics' other processes, if any."""
        self.physics.close()
