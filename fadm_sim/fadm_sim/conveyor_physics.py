"""Many objects on one table of cells: each its own power-dissipation solve, collisions counted.

Every object is the single object of `fadm_sim.physics` (contacts and normal forces by
`fadm_sim.contact`, twist by `fadm_sim.dissipation`, exact SE(2) step), solved over the cells
near it only (a spatial hash of the cells), so a step costs O(objects), not O(objects x cells).

A collision is a cell under two footprints, or two footprints touching or overlapping (gap
<= 0). Both are counted, never resolved: the objects go on moving as their own cells drive them
(the physics of two pressing objects is not modelled; the counter says it happened). Objects
enter with `spawn` and leave with `remove` (in-feeds and out-feeds are the caller's).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fadm_core.arrays import FloatArray
from fadm_core.config import CellLayout, ObjectSpec
from fadm_core.footprints import posed
from fadm_sim.contact import Footprint, as_pose, support_forces
from fadm_sim.dissipation import checked_object_twist
from fadm_sim.physics import _wrapped, integrate_twist


def _separations(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """(p,): largest separation of convex polygons `a`[i], `b`[i] ((p, k, 2), counter-clockwise)
    along a's edge normals."""
    edges = np.roll(a, -1, axis=1) - a
    normals = np.stack([edges[..., 1], -edges[..., 0]], axis=-1)
    normals /= np.hypot(normals[..., 0], normals[..., 1])[..., None]
    projected = np.einsum("pvj,pkj->pvk", b, normals).min(axis=1)  # (p, k): b's least along each normal
    return np.max(projected - np.einsum("pkj,pkj->pk", a, normals), axis=1)


def _point_segment_distances(points: NDArray, polygons: NDArray) -> NDArray[np.float64]:
    """(p,): least distance (m) from any of `points`[i] ((p, v, 2)) to any edge of `polygons`[i]
    ((p, k, 2))."""
    edge = np.roll(polygons, -1, axis=1) - polygons
    offset = points[:, :, None, :] - polygons[:, None, :, :]  # (p, v, k, 2)
    along = np.einsum("pvkj,pkj->pvk", offset, edge) / np.einsum("pkj,pkj->pk", edge, edge)[:, None, :]
    away = offset - np.clip(along, 0.0, 1.0)[..., None] * edge[:, None, :, :]
    return np.hypot(away[..., 0], away[..., 1]).min(axis=(1, 2))


def footprint_gaps(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """(p,): the gap (m) between convex polygons `a`[i] and `b`[i] ((p, k, 2), counter-clockwise, `table`).

    Positive: the Euclidean distance between them. Zero or negative: they touch or overlap (the
    negative value is the separating-axis overlap, a lower bound on the penetration depth).
    """
    separation = np.maximum(_separations(a, b), _separations(b, a))
    distance = np.minimum(_point_segment_distances(a, b), _point_segment_distances(b, a))
    return np.where(separation <= 0.0, separation, distance)


def footprint_gap(a: NDArray, b: NDArray) -> float:
    """`footprint_gaps` of one pair of polygons ((k, 2) each)."""
    return float(footprint_gaps(a[None], b[None])[0])


@dataclass
class _Body:
    """One object: its pose and the warm start of its last solve (as `ObjectPhysics` keeps it)."""

    pose: NDArray[np.float64]
    resting: tuple[bytes, bool, str] | None = None  # (pose, supported, reason) at rest
    touched: tuple[bytes, NDArray[np.intp]] | None = None  # (pose, the cells under it there)
    contacts: bytes = b""
    basis: tuple[int, ...] = ()
    dual: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class ObjectStep:
    """One object over one step."""

    twist: NDArray[np.float64]  # (3,) vx, vy (m/s), omega (rad/s), `table`
    cells: NDArray[np.intp]  # indices of the cells touching it
    supported: bool
    reason: str  # why unsupported, "" when supported


@dataclass(frozen=True)
class ConveyorStep:
    """What one step of every object produced."""

    objects: dict[int, ObjectStep]
    shared_cells: NDArray[np.intp]  # cells under two or more footprints
    touching_pairs: list[tuple[int, int]]  # object ids (lower first) whose footprints touch or overlap
    min_gap: float  # m, least gap between two footprints (inf with fewer than two objects near)
    new_collisions: int  # pairs that collide now and did not in the previous step


class ConveyorPhysics:
    """Objects of shape `spec` on the cells of `layout`, each moved by the wheels under it.

    `mu_roll`, `mu_lateral` as in `ObjectPhysics`; `watch_gap` (m): pairs of objects closer than
    this are measured exactly for `min_gap` (farther pairs cannot matter to it).
    """

    def __init__(
        self,
        layout: CellLayout,
        spec: ObjectSpec,
        mu_roll: float,
        mu_lateral: float,
        gravity: float = 9.81,
        watch_gap: float = 1.0,
    ) -> None:
        self.cells = np.column_stack([layout.x, layout.y]).astype(float)
        self.footprint = Footprint(spec.vertices)
        self.vertices = self.footprint.vertices
        self.weight = float(spec.mass) * gravity
        self.mu_roll, self.mu_lateral = float(mu_roll), float(mu_lateral)
        self.reach = float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))
        # Radius of the largest circle round the centre inside the footprint: its least distance
        # to an edge's line (0 when the centre is not inside, and then of no use as a bound).
        edges = np.roll(self.vertices, -1, axis=0) - self.vertices
        lines = (self.vertices[:, 0] * edges[:, 1] - self.vertices[:, 1] * edges[:, 0]) / np.hypot(
            edges[:, 0], edges[:, 1]
        )
        self.inner = max(float(lines.min()), 0.0)
        self.watch_gap = watch_gap
        # Spatial hash: square bins of side `reach`; an object's cells lie in the 3x3 bins round its centre.
        self._bin = self.reach
        keys = np.floor(self.cells / self._bin).astype(np.int64)
        order = np.lexsort((keys[:, 1], keys[:, 0]))
        starts = np.flatnonzero(np.any(np.diff(keys[order], axis=0) != 0, axis=1)) + 1
        self._bins = {
            (int(keys[chunk[0], 0]), int(keys[chunk[0], 1])): np.sort(chunk)
            for chunk in np.split(order, starts)
        }
        self.bodies: dict[int, _Body] = {}
        self._colliding: set[tuple[int, int]] = set()

    def spawn(self, ident: int, pose: ArrayLike) -> None:
        """A new object `ident` at `pose` (x, y m, yaw rad)."""
        if ident in self.bodies:
            raise ValueError(f"object {ident} is already on the table")
        where = as_pose(pose)
        where[2] = _wrapped(float(where[2]))
        self.bodies[ident] = _Body(where)

    def remove(self, ident: int) -> None:
        """Object `ident` leaves the table."""
        del self.bodies[ident]
        self._colliding = {pair for pair in self._colliding if ident not in pair}

    def pose(self, ident: int) -> NDArray[np.float64]:
        return self.bodies[ident].pose.copy()

    def near_cells(self, pose: NDArray) -> NDArray[np.intp]:
        """Indices of the cells within `reach` of the centre of `pose` (a superset of those it can touch)."""
        col, row = (math.floor(float(v) / self._bin) for v in pose[:2])
        found = [
            self._bins[(c, r)]
            for c in (col - 1, col, col + 1)
            for r in (row - 1, row, row + 1)
            if (c, r) in self._bins
        ]
        return np.concatenate(found) if found else np.zeros(0, dtype=np.intp)

    def touching(self, pose: NDArray) -> NDArray[np.intp]:
        """Indices of the cells whose centre lies in the footprint at `pose`."""
        near = self.near_cells(pose)
        return near[self.footprint.covers(self.cells[near], pose)]

    def step(self, dt: float, rolling_direction: FloatArray, rim_speed: FloatArray) -> ConveyorStep:
        """Advance every object `dt` s under the wheels rolling along `rolling_direction` ((n,), rad)
        at `rim_speed` ((n,), m/s). An unsupported object does not move."""
        return self.collected(self.step_objects(self.bodies, dt, rolling_direction, rim_speed))

    def step_objects(
        self, idents: Iterable[int], dt: float, rolling_direction: FloatArray, rim_speed: FloatArray
    ) -> dict[int, ObjectStep]:
        """`step` of the objects `idents` alone: each one's motion is its own cells' doing."""
        return {
            ident: self._step_body(self.bodies[ident], dt, rolling_direction, rim_speed) for ident in idents
        }

    def collected(self, results: Mapping[int, ObjectStep]) -> ConveyorStep:
        """The step of every object, from each one's `results` (by id, in `bodies` order): the cells
        under two of them, the pairs touching, the least gap and the new collisions."""
        owners = np.zeros(self.cells.shape[0], dtype=np.int64)
        for result in results.values():
            owners[result.cells] += 1
        pairs, min_gap = self.gaps()
        touching_now = set(pairs)
        new = len(touching_now - self._colliding)
        self._colliding = touching_now
        return ConveyorStep(dict(results), np.flatnonzero(owners > 1), pairs, min_gap, new)

    def close(self) -> None:
        """Release what stepping holds: nothing here (`ShardedPhysics` ends its processes)."""

    def _step_body(self, body: _Body, dt: float, direction: FloatArray, speed: FloatArray) -> ObjectStep:
        # An object at rest stays where it was, and so do the cells under it.
        where = body.pose.tobytes()
        if body.touched is None or body.touched[0] != where:
            touching = self.touching(body.pose)
            touching.setflags(write=False)  # kept, and handed out in every step from here
            body.touched = (where, touching)
        touching = body.touched[1]
        if not np.any(speed[touching]):
            # Every wheel under it stopped: zero friction power at zero twist, the unique minimum
            # when it is supported (three wheels not in a line resist every motion); the pose
            # stays, and so does its support, found once.
            if body.resting is None or body.resting[0] != where:
                support = support_forces(self.cells[touching], body.pose[:2], self.weight)
                body.resting = (where, support.supported, support.reason)
            return ObjectStep(np.zeros(3), touching, body.resting[1], body.resting[2])
        body.resting = None
        support = support_forces(self.cells[touching], body.pose[:2], self.weight)
        if not support.supported:
            body.basis = ()
            return ObjectStep(np.zeros(3), touching, False, support.reason)
        contacts = touching.tobytes()
        warm = bool(body.basis) and contacts == body.contacts
        solution = checked_object_twist(
            self.cells[touching],
            body.pose[:2],
            direction[touching],
            speed[touching],
            support.forces,
            self.mu_roll,
            self.mu_lateral,
            body.basis if warm else None,
            body.dual if warm else None,
        )
        body.contacts, body.basis, body.dual = contacts, solution.basis, solution.dual
        body.pose = integrate_twist(body.pose, solution.x, dt)
        return ObjectStep(solution.x, touching, True, "")

    def gaps(self) -> tuple[list[tuple[int, int]], float]:
        """The pairs of objects whose footprints touch or overlap, and the least gap (m) of all pairs."""
        idents = sorted(self.bodies)
        if len(idents) < 2:
            return [], math.inf
        centres = np.array([self.bodies[i].pose[:2] for i in idents])
        distance = np.hypot(*(centres[:, None, :] - centres[None, :, :]).transpose(2, 0, 1))
        first, second = np.nonzero(np.triu(distance < 2.0 * self.reach + self.watch_gap, k=1))
        if not first.size:
            return [], math.inf
        if self.inner > 0.0:
            # A footprint lies between the circles of radius `inner` and `reach` round its centre,
            # which bound each pair's gap from below and above: only the pairs that may be the
            # closest, or touch, are measured.
            apart = distance[first, second]
            upper = np.maximum(apart - 2.0 * self.inner, 0.0)
            near = apart - 2.0 * self.reach <= upper.min()
            first, second = first[near], second[near]
        measured = np.unique(np.concatenate([first, second]))
        corners = np.zeros((len(idents), *self.vertices.shape))
        corners[measured] = [posed(self.vertices, self.bodies[idents[k]].pose) for k in measured.tolist()]
        gaps = footprint_gaps(corners[first], corners[second])
        touching = gaps <= 0.0
        pairs = [
            (idents[a], idents[b])
            for a, b in zip(first[touching].tolist(), second[touching].tolist(), strict=True)
        ]
        return pairs, float(gaps.min())
