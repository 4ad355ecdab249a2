"""The controller for many objects on one grid of cells, vectorised over objects.

`plan` gives each object's target motion: that object's law (its twist about its centre),
braked so that it can stop at its goal, desaturated by one factor over the object's own live
cells (so each object keeps its rigid motion) and limited to the drives' acceleration. That is
the per-object command (`fadm_msgs/ObjectMotions`); `update` also maps it to every cell with
`fadm_core.object_cells.ObjectCells`, the code a driver or the simulator maps its own cells with.

No rclpy here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fadm_core.arrays import FloatArray
from fadm_core.config import Law
from fadm_core.law import CellSetpoints, Gains
from fadm_core.object_cells import Claim, ObjectCells
from fadm_core.se2 import wrap_angle


@dataclass(frozen=True)
class MultiDecision:
    """The setpoints for every cell, and what each object was given."""

    commands: CellSetpoints
    twists: NDArray[np.float64]  # (m, 3): each object's commanded centre velocity (m/s) and yaw rate (rad/s)
    owner: NDArray[np.int64]  # (n,): the object index commanding each cell, -1 for none
    presteered: int  # free cells turned towards an arriving object
    conflicts: int  # cells claimed by two objects (stopped)


class MultiObjectController:
    """Commands the objects on a grid of cells, each by its own law."""

    def __init__(
        self,
        cells: ObjectCells,
        gains: Gains,
        law: Law,
        *,
        accel_max: float = math.inf,
        period: float = 0.01,
        brake_accel: float = math.inf,
        waypoint_gain: float = 1.0,
    ) -> None:
        """`cells`: the table's cells and the objects' shape (`ObjectCells`), as each driver maps
        them; its top wheel speed is also each object's desaturation limit."""
        self.cells = cells
        self.gains, self.law = gains, law
        self.max_wheel_speed = cells.mapper.max_wheel_speed
        self.accel_max, self.period = accel_max, period
        self.brake_accel = brake_accel
        self.waypoint_gain = waypoint_gain
        # The last commanded twists (m, 3) and the ids of their objects.
        self._last: tuple[NDArray[np.int64], FloatArray] = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))

    def set_dead(self, dead: NDArray[np.bool_]) -> None:
        """The cells whose wheel does not turn (learnt from `cell_states`)."""
        self.cells.set_dead(dead)

    def plan(
        self,
        poses: FloatArray,
        goals: FloatArray,
        moving: NDArray[np.bool_],
        ids: Sequence[int] = (),
        waypoints: NDArray[np.bool_] | None = None,
        claim: Claim | None = None,
    ) -> NDArray[np.float64]:
        """Each object's commanded twist ((m, 3): centre velocity m/s, yaw rate rad/s) for objects
        at `poses` ((m, 3): x, y m, yaw rad) driven to `goals` ((m, 3)); zero for objects not
        `moving` ((m,) bool: lost, or with no goal). `ids`: the objects' ids, which the
        acceleration limit needs (`accel_max`). `waypoints` ((m,) bool): goals that are not the
        object's last (a corner of its route), approached with the translation gains times
        `waypoint_gain`: on the braking curve rather than the law's slower exponential tail.
        `claim`: `cells.claim(poses)`, if known.

        Only the objects whose motion could be too fast for some cell under them are checked cell
        by cell: the speed at a point r from the centre is at most |v| + |omega| r, and no claimed
        cell lies further than `cells.claim_radius`."""
        if not poses.shape[0]:
            return np.zeros((0, 3))
        twists = self._twists(poses, goals)
        if waypoints is not None:
            twists[waypoints, :2] *= self.waypoint_gain
        law_twists = self._braked(poses, goals, twists)
        bound = (
            np.hypot(law_twists[:, 0], law_twists[:, 1]) + np.abs(law_twists[:, 2]) * self.cells.claim_radius
        )
        scale = moving.astype(np.float64)
        fast = np.flatnonzero(moving & (bound > self.max_wheel_speed))
        if fast.size:
            some = self.cells.claim(poses[fast]) if claim is None else claim.rows(fast)
            vx, vy = self.cells.rigid(some.index, poses[fast], law_twists[fast])
            live = some.claimed & ~self.cells.dead[some.index]
            fastest = np.where(live, np.hypot(vx, vy), 0.0).max(axis=1)
            scale[fast] = np.where(
                fastest > self.max_wheel_speed, self.max_wheel_speed / np.maximum(fastest, 1e-300), 1.0
            )
        return self._limited(ids, law_twists * scale[:, None])

    def update(
        self,
        poses: FloatArray,
        goals: FloatArray,
        moving: NDArray[np.bool_],
        measured_steer: FloatArray | None = None,
        ids: Sequence[int] = (),
        waypoints: NDArray[np.bool_] | None = None,
    ) -> MultiDecision:
        """`plan`, and its twists mapped to setpoints for every cell (`ObjectCells.setpoints`,
        where `measured_steer` is explained)."""
        claim = self.cells.claim(poses) if poses.shape[0] else None
        twists = self.plan(poses, goals, moving, ids, waypoints, claim)
        mapped = self.cells.setpoints(poses, twists, moving, measured_steer, claim)
        return MultiDecision(mapped.commands, twists, mapped.owner, mapped.presteered, mapped.conflicts)

    def _twists(self, poses: FloatArray, goals: FloatArray) -> NDArray[np.float64]:
        """(m, 3): each object's target motion about its centre (`law.centre_twist`)."""
        e_x, e_y = poses[:, 0] - goals[:, 0], poses[:, 1] - goals[:, 1]
        turn = self.gains.k3 * wrap_angle(poses[:, 2] - goals[:, 2])
        if self.law == Law.OBJECT_CENTRED:
            vx, vy = -self.gains.k1 * e_x, -self.gains.k2 * e_y
        else:
            vx = turn * poses[:, 1] - self.gains.k1 * e_x
            vy = -turn * poses[:, 0] - self.gains.k2 * e_y
        return np.column_stack([vx, vy, -turn])

    def _braked(self, poses: FloatArray, goals: FloatArray, twists: FloatArray) -> NDArray[np.float64]:
        """`twists` with the centre's speed at most sqrt(2 `brake_accel` d), d the distance (m) to
        the goal: an object that can only decelerate at `brake_accel` (m/s^2) still stops at
        its goal instead of overshooting it. The yaw rate keeps its value."""
        if math.isinf(self.brake_accel):
            return twists
        distance = np.hypot(poses[:, 0] - goals[:, 0], poses[:, 1] - goals[:, 1])
        speed = np.hypot(twists[:, 0], twists[:, 1])
        allowed = np.sqrt(2.0 * self.brake_accel * distance)
        braked = twists.copy()
        braked[:, :2] *= np.minimum(1.0, allowed / np.maximum(speed, 1e-300))[:, None]
        return braked

    def _limited(self, ids: Sequence[int], twists: FloatArray) -> NDArray[np.float64]:
        """`twists` changed from each object's last by at most `accel_max` * `period` (centre
        velocity, m/s) and that over the reach (yaw rate): every wheel under an object then
        follows its ramp, none has to reverse faster than the drives can. The centre's change
        goes first to stopping its motion across the wanted direction (`ramp_towards`)."""
        if math.isinf(self.accel_max):
            return twists
        wanted = np.asarray(ids, dtype=np.int64)
        last_ids, last = self._last
        if np.array_equal(wanted, last_ids):  # the same objects as last cycle, as they mostly are
            previous = last
        else:
            previous = np.zeros_like(twists)
            if last_ids.size and wanted.size:
                order = np.argsort(last_ids)
                slot = order[np.minimum(np.searchsorted(last_ids, wanted, sorter=order), last_ids.size - 1)]
                known = last_ids[slot] == wanted
                previous[known] = last[slot[known]]
        step = self.accel_max * self.period
        change = twists - previous
        change[:, :2] = ramp_towards(previous[:, :2], twists[:, :2], step) - previous[:, :2]
        turn = step / self.cells.reach
        change[:, 2] = np.clip(change[:, 2], -turn, turn)
        limited = previous + change
        self._last = (wanted, limited)
        return limited


def ramp_towards(previous: FloatArray, wanted: FloatArray, step: float) -> NDArray[np.float64]:
    """Velocities ((m, 2), m/s) from `previous` towards `wanted`, each changed by at most `step`
    (m/s). Within reach, `wanted`. Else the change first stops the motion across the wanted
    direction, and what is left of `step` goes along it. Straight at `wanted` instead, an object
    turning a corner from speed v would drift on across its new lane for as long as it takes to
    speed up along it, (v / a) V / 2 for a new speed V, instead of the v^2 / (2 a) it takes to
    stop. Towards rest (`wanted` zero), straight at it."""
    change = wanted - previous
    norm = np.hypot(change[:, 0], change[:, 1])
    speed = np.hypot(wanted[:, 0], wanted[:, 1])
    safe = np.maximum(speed, 1e-300)
    ux, uy = wanted[:, 0] / safe, wanted[:, 1] / safe
    along = previous[:, 0] * ux + previous[:, 1] * uy
    across_x, across_y = previous[:, 0] - along * ux, previous[:, 1] - along * uy
    across = np.hypot(across_x, across_y)
    # Stopping the cross motion takes the whole step, or part of it and the rest goes along.
    kept = np.maximum(across - step, 0.0) / np.maximum(across, 1e-300)
    rest = np.sqrt(np.maximum(step**2 - np.minimum(across, step) ** 2, 0.0))
    along_new = along + np.clip(speed - along, -rest, rest)
    ramped = np.column_stack([along_new * ux + kept * across_x, along_new * uy + kept * across_y])
    straight = previous + change * np.minimum(1.0, step / np.maximum(norm, 1e-300))[:, None]
    ramped = np.where((speed == 0.0)[:, None], straight, ramped)
    return np.where((norm <= step)[:, None], wanted, ramped)
