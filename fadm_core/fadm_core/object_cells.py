"""Many objects' rigid motions mapped to the cells of one grid: the cell half of the multi-object
controller, and all a driver or the simulator needs to map its own cells from per-object
commands (`fadm_msgs/ObjectMotions`), with the same code.

Each object claims the cells under its footprint grown by `claim_margin` (m: the pose's error
and one cycle's travel); a claimed cell takes the velocity the object's twist has at it (for the
law's own twist exactly `law.cell_velocities`), mapped to a steer angle and a wheel rate by
`law.CommandMapper`. A cell claimed by two objects is stopped and counted (`conflicts`): traffic's
gap makes that not happen. Free cells stop their wheel and hold their steering or, with
`presteer_distance`, turn towards the velocity an object about to arrive will need there (and
with `spin_ahead` also spin at that speed). Dead cells (wheel stuck) are never driven.

No rclpy here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fadm_core.arrays import FloatArray
from fadm_core.config import CellLayout
from fadm_core.law import CellSetpoints, CommandMapper

# Positions ahead of an object, as shares of `presteer_distance`, whose cells are pre-steered: two
# footprints half a slot apart overlap, so together they sweep the way ahead.
PRESTEER_SHARES = (0.5, 1.0)


@dataclass(frozen=True)
class GridIndex:
    """A `CellLayout.grid`: cell k = row * cols + col at (x0 + col pitch, y0 + row pitch) (m)."""

    x0: float
    y0: float
    pitch: float
    cols: int
    rows: int

    @classmethod
    def of(cls, layout: CellLayout) -> GridIndex:
        xs, ys = np.unique(layout.x), np.unique(layout.y)
        if xs.size * ys.size != layout.count or xs.size < 2:
            raise ValueError("mapping many objects needs a full grid of cells (CellLayout.grid)")
        pitch = float(xs[1] - xs[0])
        grid = cls(float(xs[0]), float(ys[0]), pitch, int(xs.size), int(ys.size))
        expected = CellLayout.grid(grid.rows, grid.cols, pitch)
        if not (
            np.allclose(expected.x - expected.x[0] + grid.x0, layout.x)
            and np.allclose(expected.y - expected.y[0] + grid.y0, layout.y)
        ):
            raise ValueError("cells must be numbered as CellLayout.grid numbers them")
        return grid


@dataclass(frozen=True)
class Claim:
    """Each object's window of cells round its centre: (m, w) cell indices and which of them lie
    in its grown footprint (and are real cells)."""

    index: NDArray[np.intp]
    claimed: NDArray[np.bool_]

    def rows(self, objects: NDArray[np.intp]) -> Claim:
        """The claim of the objects `objects` (indices) alone."""
        return Claim(self.index[objects], self.claimed[objects])


@dataclass(frozen=True)
class MappedCells:
    """The setpoints for every cell, and who commands each."""

    commands: CellSetpoints
    owner: NDArray[np.int64]  # (n,): the object index commanding each cell, -1 for none
    presteered: int  # free cells turned towards an arriving object
    conflicts: int  # cells claimed by two objects (stopped)


class ObjectCells:
    """Maps rigid motions of objects of body-frame footprint `vertices` ((k, 2) m) to the cells of
    grid `layout`; lengths in m, speeds in m/s."""

    def __init__(
        self,
        layout: CellLayout,
        vertices: NDArray,
        *,
        max_wheel_speed: float,
        steer_hold_speed: float,
        wheel_radius: float,
        claim_margin: float,
        presteer_distance: float = 0.0,
        spin_ahead: bool = False,
    ) -> None:
        self.grid = GridIndex.of(layout)
        self.x, self.y = layout.x, layout.y
        self.count = layout.count
        self.steer_hold_speed = steer_hold_speed
        self.presteer_distance = presteer_distance
        self.spin_ahead = spin_ahead
        corners = np.asarray(vertices, dtype=float)
        edges = np.roll(corners, -1, axis=0) - corners
        self._normals = np.column_stack([edges[:, 1], -edges[:, 0]])  # outward, (k, 2)
        offsets = np.einsum("ij,ij->i", self._normals, corners)
        self._grown = offsets + claim_margin * np.hypot(self._normals[:, 0], self._normals[:, 1])
        self.reach = float(np.max(np.hypot(corners[:, 0], corners[:, 1])))
        # How far from the centre a claimed cell can be (m): the grown footprint's furthest corner,
        # where each two neighbouring grown edges meet.
        grown_corners = [
            np.linalg.solve(np.array([self._normals[k - 1], self._normals[k]]), self._grown[[k - 1, k]])
            for k in range(corners.shape[0])
        ]
        self.claim_radius = float(max(np.hypot(*corner) for corner in grown_corners))
        half = math.ceil((self.reach + claim_margin) / self.grid.pitch)
        span = np.arange(-half, half + 1)
        self._d_col = np.repeat(span, span.size)
        self._d_row = np.tile(span, span.size)
        self.dead = np.zeros(self.count, dtype=bool)
        self.mapper = CommandMapper(
            self.count,
            steer_hold_speed=steer_hold_speed,
            max_wheel_speed=max_wheel_speed,
            wheel_radius=wheel_radius,
        )

    def set_dead(self, dead: NDArray[np.bool_]) -> None:
        """The cells whose wheel does not turn (learnt from `cell_states`)."""
        self.dead = np.asarray(dead, dtype=bool).copy()

    def claim(self, poses: FloatArray) -> Claim:
        """The cells each object at `poses` ((m, 3): x, y m, yaw rad) claims."""
        index, real = self._window(poses[:, 0], poses[:, 1])
        return Claim(index, real & self._under(index, poses[:, 0], poses[:, 1], poses[:, 2]))

    def rigid(
        self, index: NDArray[np.intp], poses: FloatArray, twists: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """(m, w): the velocity (m/s) at each window cell of each object's rigid motion `twists`
        ((m, 3): centre velocity m/s, yaw rate rad/s, about the centres `poses`)."""
        omega = twists[:, 2:3]
        vx = twists[:, 0:1] - omega * (self.y[index] - poses[:, 1:2])
        vy = twists[:, 1:2] + omega * (self.x[index] - poses[:, 0:1])
        return vx, vy

    def setpoints(
        self,
        poses: FloatArray,
        twists: FloatArray,
        moving: NDArray[np.bool_],
        measured_steer: FloatArray | None = None,
        claim: Claim | None = None,
    ) -> MappedCells:
        """Setpoints for every cell from the objects at `poses` ((m, 3)) moving by `twists` ((m, 3));
        the cells of objects not `moving` ((m,) bool) stop. `claim`: `claim(poses)`, if known.

        With `measured_steer` ((n,) rad, from `cell_states`), each wheel is steered at most 90
        degrees from where it points (turning the other way and spinning backwards otherwise, as
        swerve modules are optimised against their measured angle), and a wheel whose steering
        has not yet reached its command drives only the commanded velocity's component along
        where it points: it then agrees with the object's rigid motion along its rolling
        direction instead of pushing it sideways (cells entering under a moving object turn
        while it passes)."""
        vx_all, vy_all = np.zeros(self.count), np.zeros(self.count)
        owner = np.full(self.count, -1, dtype=np.int64)
        spun = np.zeros(self.count, dtype=bool)
        conflicts = presteered = 0
        if poses.shape[0]:
            claim = claim or self.claim(poses)
            index, claimed = claim.index, claim.claimed
            vx, vy = self.rigid(index, poses, twists)
            live = claimed & ~self.dead[index] & moving[:, None]
            objects = np.broadcast_to(np.arange(poses.shape[0])[:, None], index.shape)
            cells, by = index[claimed], objects[claimed]
            claims = np.bincount(cells, minlength=self.count)
            owner[cells] = by
            shared = claims > 1
            conflicts = int(shared.sum())
            owner[shared] = -1
            drive = live[claimed] & ~shared[cells]
            vx_all[cells[drive]] = vx[claimed][drive]
            vy_all[cells[drive]] = vy[claimed][drive]
            if self.presteer_distance > 0.0 and moving.any():
                presteered = self._presteer(poses[moving], twists[moving], owner, vx_all, vy_all, spun)
        if measured_steer is not None:
            self.mapper.steering_at(measured_steer)
        commands = self.mapper.from_velocities(vx_all, vy_all)
        stopped = ((owner < 0) & ~spun) | self.dead
        commands.wheel_rate[stopped] = 0.0
        if measured_steer is not None:
            commands.wheel_rate[:] *= np.cos(commands.steer_angle - measured_steer)
        return MappedCells(commands, owner, presteered, conflicts)

    def _window(self, x: FloatArray, y: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """(m, w) cell indices round each centre (x, y) and whether each is a real cell."""
        grid = self.grid
        col = np.rint((x - grid.x0) / grid.pitch).astype(np.intp)[:, None] + self._d_col
        row = np.rint((y - grid.y0) / grid.pitch).astype(np.intp)[:, None] + self._d_row
        real = (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
        return np.where(real, row * grid.cols + col, 0), real

    def _under(
        self, index: NDArray[np.intp], x: FloatArray, y: FloatArray, yaw: FloatArray
    ) -> NDArray[np.bool_]:
        """(m, w): whether each window cell lies in the grown footprint at (x, y, yaw)."""
        dx, dy = self.x[index] - x[:, None], self.y[index] - y[:, None]
        cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        bx, by = cos * dx + sin * dy, cos * dy - sin * dx
        inside = np.ones(index.shape, dtype=bool)
        for (nx, ny), limit in zip(self._normals.tolist(), self._grown.tolist(), strict=True):
            inside &= nx * bx + ny * by <= limit
        return inside

    def _presteer(
        self,
        poses: FloatArray,
        twists: FloatArray,
        owner: NDArray[np.int64],
        vx_all: FloatArray,
        vy_all: FloatArray,
        spun: NDArray[np.bool_],
    ) -> int:
        """Give the free live cells ahead of each moving object the velocity of the object's
        motion there: the mapper steers them along it; with `spin_ahead` their wheels also
        turn at that speed (marked in `spun`: they touch nothing yet, and an arriving object
        then meets wheels already at its speed instead of stopped ones braking its leading
        edge), else the velocity is scaled to just above steer_hold_speed and the wheels stop
        afterwards. Returns how many cells."""
        speed = np.hypot(twists[:, 0], twists[:, 1])
        going = speed > self.steer_hold_speed
        if not going.any():
            return 0
        poses, twists, speed = poses[going], twists[going], speed[going]
        repeat = len(PRESTEER_SHARES)
        shares = np.repeat(np.asarray(PRESTEER_SHARES) * self.presteer_distance, poses.shape[0])
        ahead = np.tile(poses, (repeat, 1))
        ahead[:, 0] += np.tile(twists[:, 0] / speed, repeat) * shares
        ahead[:, 1] += np.tile(twists[:, 1] / speed, repeat) * shares
        index, real = self._window(ahead[:, 0], ahead[:, 1])
        under = real & self._under(index, ahead[:, 0], ahead[:, 1], ahead[:, 2])
        vx, vy = self.rigid(index, np.tile(poses, (repeat, 1)), np.tile(twists, (repeat, 1)))
        norm = np.hypot(vx, vy)
        free = under & (owner[index] < 0) & ~self.dead[index] & (norm > 0.0)
        cells = index[free]
        gain = 1.0 if self.spin_ahead else 2.0 * self.steer_hold_speed / norm[free]
        # A cell ahead of two objects takes the last one's velocity.
        vx_all[cells] = vx[free] * gain
        vy_all[cells] = vy[free] * gain
        turned = np.zeros(self.count, dtype=bool)
        turned[cells] = True
        if self.spin_ahead:
            spun |= turned
        return int(turned.sum())
