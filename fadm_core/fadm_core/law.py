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

`CommandMapper` then maps each cell's velocity to what a steerable wheel can do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fadm_core.arrays import FloatArray
from fadm_core.config import Law
from fadm_core.se2 import wrap_angle, wrap_scalar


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


def rotation_centre(pose: tuple[float, float, float], law: str) -> tuple[float, float]:
    """The point the target yaw rate turns about: the `table` origin (`paper`) or the object's centre.

    `law`: a Law, or its value as a string."""
    if law == Law.PAPER:
        return 0.0, 0.0
    if law == Law.OBJECT_CENTRED:
        return pose[0], pose[1]
    raise ValueError(f"unknown law {law!r}: expected one of {', '.join(Law)}")


def centre_twist(
    pose: tuple[float, float, float], goal: tuple[float, float, float], gains: Gains, law: str
) -> tuple[float, float, float]:
    """The target motion as a twist about the object's centre: the centre's velocity (m/s,
    `table`), what `cell_velocities` gives at the centre, and the yaw rate (rad/s)."""
    e_x, e_y, e_theta = pose_error(pose, goal)
    centre_x, centre_y = rotation_centre(pose, law)
    turn = gains.k3 * e_theta
    return turn * (pose[1] - centre_y) - gains.k1 * e_x, -turn * (pose[0] - centre_x) - gains.k2 * e_y, -turn


def cell_velocities(
    cell_x: FloatArray,
    cell_y: FloatArray,
    pose: tuple[float, float, float],
    goal: tuple[float, float, float],
    gains: Gains,
    law: str,
    out: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Planar velocity (m/s, `table` frame) the target motion gives at every cell centre.

    vx_k = k3 (y_k - c_y) e_theta - k1 e_x,  vy_k = -k3 (x_k - c_x) e_theta - k2 e_y,
    with c the rotation centre (see `rotation_centre`). `out` takes preallocated arrays.
    """
    e_x, e_y, e_theta = pose_error(pose, goal)
    centre_x, centre_y = rotation_centre(pose, law)
    turn = gains.k3 * e_theta
    vx, vy = out if out is not None else (np.empty_like(cell_x), np.empty_like(cell_y))
    # In place: at 10^6 cells every temporary array costs as much as the arithmetic.
    np.subtract(cell_y, centre_y, out=vx)
    vx *= turn
    vx -= gains.k1 * e_x
    np.subtract(cell_x, centre_x, out=vy)
    vy *= -turn
    vy -= gains.k2 * e_y
    return vx, vy


def steer_and_speed(
    vx: FloatArray, vy: FloatArray, out: tuple[FloatArray, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray]:
    """Equations III.1 and III.2: rolling direction (rad, by atan2, all four quadrants) and speed (m/s)."""
    steer, speed = out if out is not None else (np.empty_like(vx), np.empty_like(vx))
    np.arctan2(vy, vx, out=steer)
    _norm(vx, vy, speed, np.empty_like(vx))
    return steer, speed


def _norm(vx: FloatArray, vy: FloatArray, out: FloatArray, scratch: FloatArray) -> FloatArray:
    # sqrt(vx^2 + vy^2), cheaper than np.hypot, which guards against overflow
    # that speeds in m/s never reach.
    np.multiply(vx, vx, out=out)
    np.multiply(vy, vy, out=scratch)
    out += scratch
    return np.sqrt(out, out=out)


@dataclass(frozen=True)
class CellSetpoints:
    """Setpoints for every cell."""

    steer_angle: FloatArray  # rad in `table`, wrapped to (-pi, pi]
    wheel_rate: FloatArray  # rad/s, positive drives the contact point along steer_angle
    scale: float  # common desaturation factor applied to every cell, in (0, 1]


# Cells per block: the dozen scratch arrays of a block stay in the CPU's L2 cache, so that
# at 10^6 cells the work is arithmetic, not memory traffic.
BLOCK = 8192
# Up to this many cells the mapping runs on plain floats (`_map_cells`): numpy's fixed cost per
# call is then most of the work, and more so when the process has been idle (bench/cold_cpu.py).
# A 3x3 table maps in half the time; at 16 cells the two are even, beyond it numpy is faster.
FEW_CELLS = 16


class CommandMapper:
    """Maps per-cell velocities to steer angles and wheel rates, as steerable-wheel drives do.

    - A wheel turns by at most 90 degrees: when the velocity points more than pi/2 away from
      the previous steer angle, the wheel takes the opposite direction and spins backwards.
    - Below `steer_hold_speed` (m/s, > 0) a cell keeps its previous steer angle and drives the
      velocity's component along it, instead of chasing atan2 of noise near the goal.
    - When any rim speed exceeds `max_wheel_speed` (m/s), every cell is scaled by one common
      factor, so the commanded rigid motion keeps its direction and centre of rotation.
    - Rim speed becomes wheel rate through `wheel_radius` (m).

    It keeps each cell's last steer angle and its unit vector (the flip test is then a dot
    product, with no angle wrap), and works through the cells in cache-sized blocks.
    """

    def __init__(
        self,
        count: int,
        *,
        steer_hold_speed: float,
        max_wheel_speed: float,
        wheel_radius: float,
        initial_steer: float | FloatArray = 0.0,
    ) -> None:
        if not 0.0 < steer_hold_speed < max_wheel_speed:
            raise ValueError("need 0 < steer_hold_speed < max_wheel_speed")
        self.steer_hold_speed = steer_hold_speed
        self.max_wheel_speed = max_wheel_speed
        self.wheel_radius = wheel_radius
        self.steering_at(np.broadcast_to(initial_steer, (count,)))
        size = min(count, BLOCK)
        self._vx, self._vy, self._ux, self._uy, self._dot, self._speed, self._scratch, self._sign = (
            np.empty(size) for _ in range(8)
        )
        self._flip, self._held, self._moving = (np.empty(size, dtype=bool) for _ in range(3))

    def steering_at(self, steer_angle: FloatArray) -> None:
        """Take `steer_angle` ((count,) rad, as measured) as every cell's previous steer angle: the
        next mapping then turns no wheel by more than 90 degrees from where it really points,
        whatever was commanded before (a command it has not reached yet, or one given for
        another object's motion)."""
        self.steer_angle = wrap_angle(steer_angle)
        self._cos = np.cos(self.steer_angle)
        self._sin = np.sin(self.steer_angle)

    def hold(self) -> CellSetpoints:
        """Every wheel stopped, steering held."""
        return CellSetpoints(self.steer_angle.copy(), np.zeros_like(self.steer_angle), 1.0)

    def from_motion(
        self,
        cell_x: FloatArray,
        cell_y: FloatArray,
        pose: tuple[float, float, float],
        goal: tuple[float, float, float],
        gains: Gains,
        law: str,
    ) -> CellSetpoints:
        """Setpoints for the target motion of `law` (see `cell_velocities`)."""
        if cell_x.size <= FEW_CELLS:
            return self.from_velocities(*cell_velocities(cell_x, cell_y, pose, goal, gains, law))
        steer = np.empty_like(cell_x)
        rim = np.empty_like(cell_x)
        fastest = 0.0
        for lo in range(0, cell_x.size, BLOCK):
            hi = min(lo + BLOCK, cell_x.size)
            width = hi - lo
            vx, vy = cell_velocities(
                cell_x[lo:hi], cell_y[lo:hi], pose, goal, gains, law, out=(self._vx[:width], self._vy[:width])
            )
            fastest = max(fastest, self._map_block(lo, hi, vx, vy, steer, rim))
        return self._finish(steer, rim, fastest)

    def from_velocities(self, vx: FloatArray, vy: FloatArray) -> CellSetpoints:
        """Setpoints for given per-cell velocities (m/s)."""
        if vx.size <= FEW_CELLS:
            return self._map_cells(vx.tolist(), vy.tolist())
        steer = np.empty_like(vx)
        rim = np.empty_like(vx)
        fastest = 0.0
        for lo in range(0, vx.size, BLOCK):
            hi = min(lo + BLOCK, vx.size)
            fastest = max(fastest, self._map_block(lo, hi, vx[lo:hi], vy[lo:hi], steer, rim))
        return self._finish(steer, rim, fastest)

    def _map_block(
        self, lo: int, hi: int, vx: FloatArray, vy: FloatArray, steer: FloatArray, rim: FloatArray
    ) -> float:
        """Steer angle and signed rim speed of cells lo..hi into `steer`, `rim`; their top speed."""
        width = hi - lo
        dot, speed, scratch = self._dot[:width], self._speed[:width], self._scratch[:width]
        sign, flip, held, moving = (
            self._sign[:width],
            self._flip[:width],
            self._held[:width],
            self._moving[:width],
        )
        ux, uy = self._ux[:width], self._uy[:width]
        cos, sin = self._cos[lo:hi], self._sin[lo:hi]
        np.multiply(vx, cos, out=dot)
        np.multiply(vy, sin, out=scratch)
        dot += scratch
        _norm(vx, vy, speed, scratch)
        np.less(dot, 0.0, out=flip)
        sign.fill(1.0)
        sign[flip] = -1.0
        np.multiply(vx, sign, out=ux)
        np.multiply(vy, sign, out=uy)
        block_steer, block_rim = steer[lo:hi], rim[lo:hi]
        np.arctan2(uy, ux, out=block_steer)
        # atan2 rounds to -pi for uy in [-1e-16 |ux|, -0.0]; REP 103 wants +pi there.
        np.less_equal(block_steer, -np.pi, out=flip)
        block_steer[flip] = np.pi
        np.multiply(speed, sign, out=block_rim)
        np.less(speed, self.steer_hold_speed, out=held)
        np.logical_not(held, out=moving)
        if held.any():
            block_steer[held] = self.steer_angle[lo:hi][held]
            block_rim[held] = dot[held]
        # The new unit vectors; held cells keep theirs.
        np.divide(ux, speed, out=cos, where=moving)
        np.divide(uy, speed, out=sin, where=moving)
        return float(speed.max()) if width else 0.0

    def _map_cells(self, vx: list[float], vy: list[float]) -> CellSetpoints:
        """`_map_block`'s rules for every cell, one at a time on floats (for up to FEW_CELLS cells):
        the same operations in the same order, so the same results but for atan2, which numpy
        computes with vectorised code of its own (they may differ in the last bit)."""
        previous, cos, sin = self.steer_angle.tolist(), self._cos.tolist(), self._sin.tolist()
        steer, rim = previous.copy(), [0.0] * len(vx)
        fastest = 0.0
        for k, (x, y) in enumerate(zip(vx, vy, strict=True)):
            dot = x * cos[k] + y * sin[k]
            speed = math.sqrt(x * x + y * y)
            fastest = max(fastest, speed)
            if speed < self.steer_hold_speed:
                rim[k] = dot
                continue
            sign = -1.0 if dot < 0.0 else 1.0
            ux, uy = x * sign, y * sign
            angle = math.atan2(uy, ux)
            steer[k] = math.pi if angle <= -math.pi else angle
            rim[k] = speed * sign
            cos[k], sin[k] = ux / speed, uy / speed
        self._cos, self._sin = np.array(cos), np.array(sin)
        return self._finish(np.array(steer), np.array(rim), fastest)

    def _finish(self, steer: FloatArray, rim: FloatArray, fastest: float) -> CellSetpoints:
        self.steer_angle = steer
        scale = self.max_wheel_speed / fastest if fastest > self.max_wheel_speed else 1.0
        rim *= scale / self.wheel_radius
        return CellSetpoints(steer_angle=steer, wheel_rate=rim, scale=scale)
