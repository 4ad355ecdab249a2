"""The controller's decisions, free of ROS: which goal, whether the pose can be trusted, what to command.

The node feeds it poses, goals and the time; it answers with setpoints for every cell and the
reason when it refuses to move. Safety rule: whenever the pose is missing, stale, from the
future or not finite, every wheel is commanded to stop and every steering angle is held.

A pose is refused, and the wheels stop until a good one comes, when it is not finite, when it
lies so far off the table that the object could touch no cell (such as 1e300 m: no estimate
of an object on the table), when it is stamped more than `pose_timeout` ahead of the clock
(another time base) or is already older than `pose_timeout`, or when the node could not read
it at all (`refuse_pose`). When the clock goes back (a restarted sim starts again from 0), the
pose from before belongs to a world that is gone: it is forgotten, and so is a goal taken
from it rather than from an operator. A goal is refused when it is not finite or outside the
table; its stamp does not matter (a goal holds until the next one, and operators and tools
stamp goals with 0 or with a clock other than the controller's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fadm_core.config import ControllerConfig
from fadm_core.law import CellSetpoints, CommandMapper, Gains, pose_error

Pose = tuple[float, float, float]
# Once the goal is reached, it stays reached until the error exceeds this many tolerances.
REACHED_HYSTERESIS = 2.0


@dataclass(frozen=True)
class Decision:
    """What the controller commands now, and why."""

    commands: CellSetpoints
    tracking: bool  # True when commanding motion from a trusted pose
    reason: str  # why the wheels are stopped, or what the controller is doing
    # The reason without its figures (a pose's age, a refused pose's values): what the node
    # logs a change of, once, where the reason itself may change every cycle.
    situation: str
    error: Pose | None  # pose - goal (m, m, rad), when both are known
    goal_reached: bool  # an operator goal is set and the error is within tolerance
    pose_age: float | None  # s, age of the pose used, None before the first pose


class Controller:
    """Tracks one goal from a stream of pose estimates."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self._table = _TableBounds(config)
        self._mapper = self._new_mapper(config, 0.0)
        self._pose: Pose | None = None
        self._pose_stamp = 0.0
        self._goal: Pose | None = None
        self._goal_from_operator = False
        self._pose_fault = ("no pose", "no pose received yet")  # (situation, reason)
        self._reached = False
        self._clock = -math.inf  # s, the latest time seen
        self.clock_jumps = 0  # times the clock went back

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
        self._table = _TableBounds(config)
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
        table = self._table
        if table.distance_off(goal[0], goal[1]) > 0.0:
            return (
                f"goal ({goal[0]:.4g}, {goal[1]:.4g}) m is outside the table: "
                f"x in [{table.x_min:g}, {table.x_max:g}], y in [{table.y_min:g}, {table.y_max:g}]"
            )
        self._goal = goal
        self._goal_from_operator = True
        self._reached = False
        return None

    def from_the_future(self, stamp: float, now: float) -> bool:
        """Whether `stamp` (s) lies more than `pose_timeout` ahead of `now` (s): from another clock."""
        return stamp - now > self.config.pose_timeout

    def set_pose(self, pose: Pose, stamp: float, now: float) -> str | None:
        """Take a pose estimate measured at `stamp` (s); returns why it is refused, or None.

        A refused pose is not used, and the wheels stop until a good one arrives: an estimator
        that reports garbage is not to be trusted with its previous answer either.
        """
        self._follow_clock(now)
        fault = None
        if not all(math.isfinite(v) for v in pose):
            fault = f"pose {pose} is not finite"
        elif (off := self._table.distance_off(pose[0], pose[1])) > self._table.object_reach:
            fault = (
                f"pose ({pose[0]:.4g}, {pose[1]:.4g}) m is {off:.4g} m off the table: an object reaching "
                f"{self._table.object_reach:.3g} m from its centre would touch no cell"
            )
        elif self.from_the_future(stamp, now):
            fault = f"pose stamped {stamp - now:.3f} s in the future (another clock?)"
        elif (age := now - stamp) > self.config.pose_timeout:
            fault = f"pose stamped {age:.3f} s ago, older than pose_timeout {self.config.pose_timeout:g} s"
        if fault is not None:
            self.refuse_pose(fault)
            return fault
        self._pose = pose
        self._pose_stamp = stamp
        if self._goal is None:
            self._goal = pose
        return None

    def refuse_pose(self, reason: str) -> None:
        """A pose message that could not be used, for `reason`: stop until a good one comes."""
        self._pose = None
        self._pose_fault = ("pose refused", reason)

    def _follow_clock(self, now: float) -> None:
        """Forget the pose (and a goal taken from it) when `now` (s) is before a time seen already."""
        if now < self._clock:
            self.clock_jumps += 1
            if self._pose is not None:
                self.refuse_pose(
                    f"the clock went back by {self._clock - now:.3f} s (a restarted sim?): "
                    "the pose from before it is forgotten"
                )
            if not self._goal_from_operator:
                self._goal = None
        self._clock = now

    def update(self, now: float) -> Decision:
        """The setpoints at time `now` (s, same clock as the pose stamps)."""
        self._follow_clock(now)
        pose, goal = self._pose, self._goal
        age = now - self._pose_stamp if pose is not None else None
        error = pose_error(pose, goal) if pose is not None and goal is not None else None
        reached = error is not None and self._goal_from_operator and self._within_tolerance(error)
        self._reached = reached
        if pose is None or goal is None:
            return self._stop(*self._pose_fault, error, reached, age)
        if age is not None and age > self.config.pose_timeout:
            return self._stop(
                "pose stale",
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
        return Decision(commands, True, reason, reason, error, reached, age)

    def _within_tolerance(self, error: Pose) -> bool:
        """Within tolerance; once reached, within twice the tolerance, so noise does not flap it."""
        widen = REACHED_HYSTERESIS if self._reached else 1.0
        return (
            math.hypot(error[0], error[1]) <= widen * self.config.goal_tolerance_xy
            and abs(error[2]) <= widen * self.config.goal_tolerance_yaw
        )

    def _stop(
        self, situation: str, reason: str, error: Pose | None, reached: bool, age: float | None
    ) -> Decision:
        return Decision(
            self._mapper.hold(), False, f"stopped: {reason}", f"stopped: {situation}", error, reached, age
        )


class _TableBounds:
    """Where a pose can plausibly be: the cells' bounding box (m) and the object's reach (m)."""

    def __init__(self, config: ControllerConfig) -> None:
        layout = config.shared.layout
        # Once per configuration: at 10^6 cells four reductions per pose would cost milliseconds.
        self.x_min, self.x_max = float(layout.x.min()), float(layout.x.max())
        self.y_min, self.y_max = float(layout.y.min()), float(layout.y.max())
        vertices = config.shared.object.vertices
        self.object_reach = float(np.max(np.hypot(vertices[:, 0], vertices[:, 1])))

    def distance_off(self, x: float, y: float) -> float:
        """How far (m) the point (x, y) lies outside the cells' bounding box; 0 inside it."""
        return math.hypot(max(self.x_min - x, 0.0, x - self.x_max), max(self.y_min - y, 0.0, y - self.y_max))


class CycleMonitor:
    """Counts the controller's late cycles, so that it can say which were.

    A cycle is one command computed and published. It is late when it took longer than one
    control period (wall time, from the callback's start to the command's publication: the
    controller's own share), or when it came more than two periods after the previous
    command on the node's clock (the executor stalled, or nothing was there to answer:
    poses and the gap timer both stopped). `period` in s.
    """

    def __init__(self, period: float) -> None:
        self.period = period
        self.cycles = 0
        self.late = 0
        self.longest = 0.0  # s, the longest cycle
        self.last_late = "none"  # when and why the last late cycle was late
        self._previous: float | None = None  # s on the node's clock, the last command

    def record(self, took: float, at: float) -> None:
        """A cycle that took `took` s of wall time, published at `at` s on the node's clock."""
        self.cycles += 1
        self.longest = max(self.longest, took)
        gap = None if self._previous is None else at - self._previous
        self._previous = at
        if took > self.period:
            self.late += 1
            self.last_late = f"cycle {self.cycles} at t = {at:.3f} s took {1e3 * took:.2f} ms"
        elif gap is not None and gap > 2.0 * self.period:
            self.late += 1
            self.last_late = f"cycle {self.cycles} at t = {at:.3f} s came {1e3 * gap:.1f} ms after the last"

    def restart(self, period: float) -> None:
        """A new period (rate_hz changed) or a clock that went back: no gap to the last command."""
        self.period = period
        self._previous = None
