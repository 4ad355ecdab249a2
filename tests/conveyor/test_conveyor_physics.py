"""Multi-object physics: footprint gaps, collisions counted, each object moved by its own wheels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from fadm_core.config import CellLayout, ObjectSpec
from fadm_core.footprints import posed
from fadm_sim.conveyor_physics import ConveyorPhysics, footprint_gap, footprint_gaps

SQUARE = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]])


def physics() -> ConveyorPhysics:
    return ConveyorPhysics(CellLayout.grid(12, 12, 0.15), ObjectSpec(SQUARE, 2.0), 0.8, 0.8)


def test_gap_between_footprints() -> None:
    a = posed(SQUARE, (0.0, 0.0, 0.0))
    assert footprint_gap(a, posed(SQUARE, (0.55, 0.0, 0.0))) == pytest.approx(0.15)
    assert footprint_gap(a, posed(SQUARE, (0.4, 0.0, 0.0))) == pytest.approx(0.0)
    assert footprint_gap(a, posed(SQUARE, (0.3, 0.1, 0.3))) < 0.0
    # Corner to corner along the diagonal.
    assert footprint_gap(a, posed(SQUARE, (0.5, 0.5, 0.0))) == pytest.approx(math.hypot(0.1, 0.1))
    # A square turned by 45 degrees: its corner is sqrt(2) * 0.2 from its centre.
    turned = posed(SQUARE, (0.7, 0.0, math.pi / 4))
    assert footprint_gap(a, turned) == pytest.approx(0.7 - 0.2 - math.sqrt(2) * 0.2)


def test_each_object_moves_with_its_own_wheels_and_overlaps_are_counted() -> None:
    world = physics()
    world.spawn(1, (-0.4, 0.0, 0.0))
    world.spawn(2, (0.4, 0.0, 0.0))
    count = world.cells.shape[0]
    direction = np.zeros(count)
    speed = np.where(world.cells[:, 0] < 0.0, 0.2, 0.0)  # only the left half rolls, along +x
    step = world.step(0.1, direction, speed)
    assert step.objects[1].supported and step.objects[2].supported
    assert step.objects[1].twist[0] == pytest.approx(0.2)
    assert np.allclose(step.objects[2].twist, 0.0)
    assert world.pose(1)[0] == pytest.approx(-0.38)
    assert step.min_gap == pytest.approx(0.38 - 0.2 - 0.2 + 0.4)
    assert step.new_collisions == 0 and step.shared_cells.size == 0
    with pytest.raises(ValueError, match="already"):
        world.spawn(2, (0.0, 0.0, 0.0))
    world.spawn(3, (0.25, 0.0, 0.0))  # overlaps object 2
    step = world.step(0.1, direction, speed)
    assert step.new_collisions == 1
    assert step.touching_pairs == [(2, 3)] and step.shared_cells.size > 0
    assert step.min_gap < 0.0
    step = world.step(0.1, direction, speed)
    assert step.new_collisions == 0  # the same collisions, not counted again
    world.remove(3)
    assert world.step(0.1, direction, speed).touching_pairs == []


def test_an_object_on_stopped_wheels_stays_and_one_off_the_cells_is_unsupported() -> None:
    world = physics()
    world.spawn(1, (0.1, 0.05, 0.3))
    world.spawn(2, (5.0, 5.0, 0.0))
    count = world.cells.shape[0]
    step = world.step(0.01, np.zeros(count), np.zeros(count))
    assert step.objects[1].supported and np.array_equal(world.pose(1), [0.1, 0.05, 0.3])
    assert not step.objects[2].supported and "wheel" in step.objects[2].reason


IRREGULAR = np.array([[0.3, -0.1], [0.1, 0.2], [-0.25, 0.05], [-0.1, -0.2]])  # its centre inside
OFF_CENTRE = np.array([[0.1, 0.05], [0.4, 0.05], [0.4, 0.3], [0.1, 0.3]])  # its centre outside


@pytest.mark.parametrize("vertices", [SQUARE, IRREGULAR, OFF_CENTRE])
def test_the_least_gap_and_the_touching_pairs_are_those_of_every_pair_measured(vertices: NDArray) -> None:
    # Crowded random tables, with overlaps and without.
    world = ConveyorPhysics(CellLayout.grid(12, 12, 0.15), ObjectSpec(vertices, 2.0), 0.8, 0.8)
    assert (world.inner > 0.0) == (vertices is not OFF_CENTRE)
    rng = np.random.default_rng(7)
    seen_touching = seen_apart = 0
    for _ in range(60):
        world.bodies.clear()
        count = int(rng.integers(2, 14))
        for ident in range(count):
            world.spawn(ident, (*rng.uniform(-1.2, 1.2, 2), rng.uniform(-np.pi, np.pi)))
        corners = np.stack([posed(world.vertices, world.pose(i)) for i in range(count)])
        first, second = np.triu_indices(count, k=1)
        every = footprint_gaps(corners[first], corners[second])
        centres = np.array([world.pose(i)[:2] for i in range(count)])
        apart = centres[first] - centres[second]
        watched = np.hypot(apart[:, 0], apart[:, 1]) < 2.0 * world.reach + world.watch_gap
        pairs, least = world.gaps()
        assert least == (every[watched].min() if watched.any() else math.inf)
        assert pairs == [
            (int(a), int(b)) for a, b, gap in zip(first, second, every, strict=True) if gap <= 0.0
        ]
        seen_touching += bool(pairs)
        seen_apart += 0.0 < least < math.inf
    assert seen_touching >= 5 and seen_apart >= 5
