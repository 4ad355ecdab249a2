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
from fadm_sim.conveyor_physics import ConveyorPhysics, ConveyorStep

Pose = tuple[float, float, float]


class ConveyorTable:
    """The table of `setup` with the cells `dead` ((n,) bool) stuck."""

    def __init__(self, setup: ConveyorSetup, dead: NDArray[np.bool_]) -> None:
        self.setup = setup
        self.dead = dead
        self.actuators = CellActuators(setup.limits, setup.rows * setup.cols)
        self.physics = ConveyorPhysics(
            setup.layout, setup.parcel, setup.mu_roll, setup.mu_lateral, watch_gap=setup.slot_size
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
