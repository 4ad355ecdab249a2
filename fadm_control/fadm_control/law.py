"""The smooth feedback law of a fully actuated distributed manipulator, vectorised over cells.

The Lyapunov function V = k1 e_x^2 + k2 e_y^2 + k3 e_theta^2 (e = pose - goal, e_theta wrapped)
gives the target rigid motion of the object: centre velocity (-k1 e_x, -k2 e_y), yaw rate
-k3 e_theta. Every cell under the object is asked for the velocity that motion gives at its
centre (equations III.1 and III.2 of the paper), so all cells agree on one rigid twist and
no wheel has to slip. Cost: a handful of flops per cell, O(n).

Two choices of the point the yaw rate turns about:
- `paper`: the `table` origin, as printed in the paper. The object's centre then also moves by
  the rotation, -k3 e_theta x (0 - centre), which is not along -dV/dq: an object far from the
  origin sweeps round it and V need not decrease monotonically.
- `object_centred`: the object's current centre. The centre moves straight to the goal and
  dV/dt = -2 (k1^2 e_x^2 + k2^2 e_y^2 + k3^2 e_theta^2) exactly, for any pose.
The two agree when the object's centre is at the `table` origin or e_theta = 0.

`actuator_commands` then maps each cell's velocity to what a steerable wheel can do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fadm_control.se2 import wrap_angle, wrap_scalar

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Gains:
    """k1, k2, k3 (1/s) of V = k1 e_x^2 + k2 e_y^2 + k3 e_theta^2, all > 0."""

    k1: float
    k2: float
    k3: float


def pose_error(
    pose: tuple[float, float, float], goal: tuple[float, float, float]
) -> tuple[float, float, float]:
    """e = pose - goal: (m, m, rad), the yaw error wrapped to (-pi, pi]."""
    return pose[0] - goal[0], pose[1] - goal[1], wrap_scalar(pose[2] - goal[2])


def target_twist(error: tuple[float, float, float], gains: Gains) -> tuple[float, float, float]:
    """The object's target motion -dV/dq / 2: centre velocity (m/s) and yaw rate (rad/s)."""
    return -gains.k1 * error[0], -gains.k2 * error[1], -gains.k3 * error[2]


def cell_velocities(
    cell_x: FloatArray,
    cell_y: FloatArray,
    pose: tuple[float, float, float],
    goal: tuple[float, float, float],
    gains: Gains,
    law: str,
) -> tuple[FloatArray, FloatArray]:
    """Planar velocity (m/s, `table` frame) the target motion gives at every cell centre.

    vx_k = k3 (y_k - c_y) e_theta - k1 e_x,  vy_k = -k3 (x_k - c_x) e_theta - k2 e_y,
    with c the rotation centre: the `table` origin (`paper`) or the object centre (`object_centred`).
    """
    e_x, e_y, e_theta = pose_error(pose, goal)
    if law == "paper":
        centre_x, centre_y = 0.0, 0.0
    elif law == "object_centred":
        centre_x, centre_y = pose[0], pose[1]
    else:
        raise ValueError(f"unknown law {law!r}: expected 'paper' or 'object_centred'")
    turn = gains.k3 * e_theta
    vx = turn * (cell_y - centre_y) - gains.k1 * e_x
    vy = -turn * (cell_x - centre_x) - gains.k2 * e_y
    return vx, vy


def steer_and_speed(vx: FloatArray, vy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Equations III.1 and III.2: rolling direction (rad, by atan2, all four quadrants) and speed (m/s)."""
    return np.arctan2(vy, vx), np.sqrt(vx * vx + vy * vy)


@dataclass(frozen=True)
class CellCommands:
    """Setpoints for every cell."""

    steer_angle: FloatArray  # rad in `table`, wrapped to (-pi, pi]
    wheel_rate: FloatArray  # rad/s, positive drives the contact point along steer_angle
    scale: float  # common desaturation factor applied to every cell, in (0, 1]


def actuator_commands(
    vx: FloatArray,
    vy: FloatArray,
    previous_steer: FloatArray,
    *,
    steer_hold_speed: float,
    max_wheel_speed: float,
    wheel_radius: float,
) -> CellCommands:
    """Map per-cell velocities (m/s) to steer angles and wheel rates, as steerable-wheel drives do.

    - A wheel turns by at most 90 degrees: when the velocity's direction is more than pi/2 from
      the previous steer angle, the wheel takes the opposite direction and spins backwards.
    - Below `steer_hold_speed` (m/s) a cell keeps its previous steer angle and drives the
      velocity's component along it, instead of chasing atan2 of noise near the goal.
    - When any rim speed exceeds `max_wheel_speed` (m/s), every cell is scaled by one common
      factor, so the commanded rigid motion keeps its direction and centre of rotation.
    - Rim speed becomes wheel rate through `wheel_radius` (m).
    """
    heading, speed = steer_and_speed(vx, vy)
    flip = np.abs(wrap_angle(heading - previous_steer)) > np.pi / 2.0
    # The wrap also maps atan2's -pi (from vy = -0.0) into (-pi, pi].
    steer = wrap_angle(np.where(flip, heading + np.pi, heading))
    rim_speed = np.where(flip, -speed, speed)
    hold = speed < steer_hold_speed
    if np.any(hold):
        steer = np.where(hold, wrap_angle(previous_steer), steer)
        along_held = vx * np.cos(previous_steer) + vy * np.sin(previous_steer)
        rim_speed = np.where(hold, along_held, rim_speed)
    fastest = float(np.max(np.abs(rim_speed))) if rim_speed.size else 0.0
    scale = max_wheel_speed / fastest if fastest > max_wheel_speed else 1.0
    return CellCommands(steer_angle=steer, wheel_rate=rim_speed * (scale / wheel_radius), scale=scale)
