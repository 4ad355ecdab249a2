"""The controller's decisions, free of ROS: which goal, whether the pose can be trusted, what to command.

The node feeds it poses, goals and the time; it answers with setpoints for every cell and the
reason when it refuses to move. Safety rule: whenever the pose is missing, stale, from the
future or not finite, every wheel is commanded to stop and every steering angle is held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fadm_control.config import ControllerConfig
from fadm_control.law import CellCommands, CommandMapper, Gains, pose_error

Pose = tuple[float, float, float]
# Once the goal is reached, it stays reached until the error exceeds this many tolerances.
REACHED_HYSTERESIS = 2.0


@dataclass(frozen=True)
class Decision:
    """What the controller commands now, and why."""

    commands: CellCommands
    tracking: bool  # True when commanding motion from a trusted pose
    reason: str  # why the wheels are stopped, or what the controller is doing
    error: Pose | None  # pose - goal (m, m, rad), when both are known
    goal_reached: bool  # an operator goal is set and the error is within tolerance
    pose_age: float | None  # s, age of the pose used, None before the first pose


class Controller:
    """Tracks one goal from a stream of pose estimates."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self._mapper = self._new_mapper(config, 0.0)
        self._pose: Pose | None = None
        self._pose_stamp = 0.0
        self._goal: Pose | None = None
        self._goal_from_operator = False
        self._pose_fault = "no pose received yet"
        self._reached = False

    @property
    def goal(self) -> Pose | None:
        return self._goal

    @property
    def pose(self) -> Pose | None:
        return self._pose

    def reconfigure(self, config: ControllerConfig) -> None:
        """Take new parameters; the cell layout may not change while running."""
        if config.shared.layout.count != self.config.shared.layout.count:
            raise ValueError("the number of cells cannot change while the controller runs")
        self.config = config
        self._mapper = self._new_mapper(config, self._mapper.steer_angle)

    @staticmethod
    def _new_mapper(config: ControllerConfig, steer: float | np.ndarray) -> CommandMapper:
        return CommandMapper(
            config.shared.layout.count,
            steer_hold_speed=config.steer_hold_speed,
            max_wheel_speed=config.max_wheel_speed,
            wheel_radius=config.shared.wheel_radius,
            initial_steer=steer,
        )

    def set_goal(self, goal: Pose) -> str | None:
        """Take a new goal; returns why it is refused, or None. A refused goal leaves the old one."""
        if not all(math.isfinite(v) for v in goal):
            return f"goal {goal} is not finite"
        if not self.config.shared.layout.contains(goal[0], goal[1]):
            layout = self.config.shared.layout
            return (
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is outside the table: "
                f"x in [{layout.x.min():g}, {layout.x.max():g}], "
                f"y in [{layout.y.min():g}, {layout.y.max():g}]"
            )
        self._goal = goal
        self._goal_from_operator = True
        self._reached = False
        return None

    def set_pose(self, pose: Pose, stamp: float, now: float) -> str | None:
        """Take a pose estimate measured at `stamp` (s); returns why it is refused, or None.

        A refused pose is not used, and the wheels stop until a good one arrives: an estimator
        that reports garbage is not to be trusted with its previous answer either.
        """
        fault = None
        if not all(math.isfinite(v) for v in pose):
            fault = f"pose {pose} is not finite"
        elif stamp - now > self.config.pose_timeout:
            fault = f"pose stamped {stamp - now:.3f} s in the future"
        if fault is not None:
            self._pose = None
            self._pose_fault = fault
            return fault
        self._pose = pose
        self._pose_stamp = stamp
        if self._goal is None:
            self._goal = pose
        return None

    def update(self, now: float) -> Decision:
        """The setpoints at time `now` (s, same clock as the pose stamps)."""
        pose, goal = self._pose, self._goal
        age = now - self._pose_stamp if pose is not None else None
        error = pose_error(pose, goal) if pose is not None and goal is not None else None
        reached = error is not None and self._goal_from_operator and self._within_tolerance(error)
        self._reached = reached
        if pose is None or goal is None:
            return self._stop(self._pose_fault, error, reached, age)
        if age is not None and age > self.config.pose_timeout:
            return self._stop(
                f"pose stale: {age:.3f} s old > pose_timeout {self.config.pose_timeout:g} s",
                error,
                reached,
                age,
            )
        config = self.config
        layout = config.shared.layout
        commands = self._mapper.from_motion(
            layout.x, layout.y, pose, goal, Gains(config.k1, config.k2, config.k3), config.law
        )
        if reached:
            reason = "goal reached"
        elif self._goal_from_operator:
            reason = "tracking goal"
        else:
            reason = "holding the object where it is (no goal yet)"
        return Decision(commands, True, reason, error, reached, age)

    def _within_tolerance(self, error: Pose) -> bool:
        """Within tolerance; once reached, within twice the tolerance, so noise does not flap it."""
        widen = REACHED_HYSTERESIS if self._reached else 1.0
        return (
            math.hypot(error[0], error[1]) <= widen * self.config.goal_tolerance_xy
            and abs(error[2]) <= widen * self.config.goal_tolerance_yaw
        )

    def _stop(self, reason: str, error: Pose | None, reached: bool, age: float | None) -> Decision:
        return Decision(self._mapper.hold(), False, f"stopped: {reason}", error, reached, age)
