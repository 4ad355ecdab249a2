"""The multi-object controller: each object's cells from that object's law, free cells stopped."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fadm_control.multi_controller import MultiObjectController, ramp_towards
from fadm_core.config import CellLayout, Law
from fadm_core.law import Gains, cell_velocities
from fadm_core.object_cells import ObjectCells

SQUARE = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]])
LAYOUT = CellLayout.grid(16, 16, 0.15)
GAINS = Gains(1.0, 2.0, 3.0)


CELL_OPTIONS = ("max_wheel_speed", "presteer_distance", "spin_ahead")


def controller(law: Law = Law.OBJECT_CENTRED, **kwargs: Any) -> MultiObjectController:
    """A controller on LAYOUT for SQUARE objects; `kwargs` for it or (CELL_OPTIONS) for its cells."""
    cells = {"max_wheel_speed": 100.0, **{k: v for k, v in kwargs.items() if k in CELL_OPTIONS}}
    own = {k: v for k, v in kwargs.items() if k not in CELL_OPTIONS}
    mapping = ObjectCells(
        LAYOUT, SQUARE, steer_hold_speed=1e-6, wheel_radius=0.03, claim_margin=0.01, **cells
    )
    return MultiObjectController(mapping, GAINS, law, **own)


@pytest.mark.parametrize("law", list(Law))
def test_each_objects_cells_get_that_objects_law(law: Law) -> None:
    poses = np.array([[-0.6, -0.5, 0.2], [0.5, 0.6, -1.0]])
    goals = np.array([[-0.5, -0.4, 0.0], [0.4, 0.7, -0.8]])
    control = controller(law)
    decision = control.update(poses, goals, np.array([True, True]))
    for k in range(2):
        cells = np.flatnonzero(decision.owner == k)
        assert cells.size >= 4
        vx, vy = cell_velocities(
            LAYOUT.x[cells], LAYOUT.y[cells], tuple(poses[k]), tuple(goals[k]), GAINS, law
        )
        steer = decision.commands.steer_angle[cells]
        rate = decision.commands.wheel_rate[cells] * 0.03
        assert np.allclose(rate * np.cos(steer), vx) and np.allclose(rate * np.sin(steer), vy)
    free = decision.owner < 0
    assert np.all(decision.commands.wheel_rate[free] == 0.0)
    assert decision.conflicts == 0


def test_desaturation_per_object_dead_cells_and_stopped_objects() -> None:
    poses = np.array([[-0.6, -0.5, 0.0], [0.5, 0.6, 0.0]])
    goals = np.array([[0.6, -0.5, 0.0], [0.5, 0.61, 0.0]])  # far: saturates; near: does not
    control = controller(max_wheel_speed=0.5)
    dead = np.zeros(LAYOUT.count, dtype=bool)
    first = np.flatnonzero(control.update(poses, goals, np.array([True, True])).owner == 0)
    dead[first[0]] = True
    control.set_dead(dead)
    decision = control.update(poses, goals, np.array([True, True]))
    rim = np.abs(decision.commands.wheel_rate) * 0.03
    assert rim[decision.owner == 0].max() == pytest.approx(0.5)
    assert rim[decision.owner == 1].max() == pytest.approx(2.0 * 0.01)  # k2 e_y, not scaled
    assert decision.commands.wheel_rate[first[0]] == 0.0
    stopped = control.update(poses, goals, np.array([False, True]))
    assert np.all(stopped.commands.wheel_rate[stopped.owner == 0] == 0.0)


def test_claimed_cells_lie_within_the_claim_radius_and_only_cells_decide_the_desaturation() -> None:
    control = controller(max_wheel_speed=0.5)
    cells = control.cells
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-0.9, 0.9, (50, 2)), rng.uniform(-np.pi, np.pi, 50)])
    claim = cells.claim(poses)
    distance = np.hypot(LAYOUT.x[claim.index] - poses[:, :1], LAYOUT.y[claim.index] - poses[:, 1:2])
    assert np.all(distance[claim.claimed] <= cells.claim_radius)
    assert cells.claim_radius == pytest.approx(np.hypot(0.21, 0.21))  # the corner grown by 0.01 both ways
    # A turn on the spot between four cells 0.106 m from the centre: the bound (the yaw rate times
    # the claim radius) passes the 0.5 m/s limit at 3 rad/s, the cells only at 4.7 rad/s.
    centre = np.array([[0.0, 0.0, 0.0]])
    turn = control.plan(centre, np.array([[0.0, 0.0, 1.0]]), np.array([True]))
    assert turn[0] == pytest.approx([0.0, 0.0, 3.0])
    faster = control.plan(centre, np.array([[0.0, 0.0, 2.5]]), np.array([True]))
    assert faster[0, 2] * np.hypot(0.075, 0.075) == pytest.approx(0.5)


def test_overlapping_objects_stop_their_shared_cells_and_count_them() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]])
    decision = controller().update(poses, poses + np.array([0.1, 0.0, 0.0]), np.array([True, True]))
    shared = (LAYOUT.x > 0.04) & (LAYOUT.x < 0.21) & (np.abs(LAYOUT.y) < 0.21)
    assert decision.conflicts == int(shared.sum()) > 0
    assert np.all(decision.owner[shared] == -1) and np.all(decision.commands.wheel_rate[shared] == 0.0)


def test_presteer_turns_free_cells_ahead_without_driving_them() -> None:
    poses = np.array([[-0.5, 0.0, 0.0]])
    goals = np.array([[0.5, 0.0, 0.0]])
    ahead = (LAYOUT.x > -0.2) & (LAYOUT.x < 0.2) & (np.abs(LAYOUT.y) < 0.15)
    control = controller(presteer_distance=0.5)
    start = np.pi / 2
    control.cells.mapper.steer_angle[:] = start
    decision = control.update(poses, goals, np.array([True]))
    assert decision.presteered > 0
    turned = ahead & (decision.owner < 0) & (np.abs(np.sin(decision.commands.steer_angle)) < 1e-9)
    assert turned.any() and np.all(decision.commands.wheel_rate[ahead & (decision.owner < 0)] == 0.0)
    spinning = controller(presteer_distance=0.5, spin_ahead=True).update(poses, goals, np.array([True]))
    free_ahead = ahead & (spinning.owner < 0)
    assert np.all(np.abs(spinning.commands.wheel_rate[free_ahead]) > 0.0)


def test_acceleration_and_braking_limits() -> None:
    poses = np.array([[-0.6, 0.0, 0.0]])
    goals = np.array([[0.6, 0.0, 0.0]])
    control = controller(accel_max=2.5, period=0.01, brake_accel=1.0)
    first = control.update(poses, goals, np.array([True]), ids=[7])
    assert np.hypot(*first.twists[0, :2]) == pytest.approx(0.025)
    second = control.update(poses, goals, np.array([True]), ids=[7])
    assert np.hypot(*second.twists[0, :2]) == pytest.approx(0.05)
    # Near its goal an object may go no faster than it can stop: sqrt(2 a d).
    near = controller(brake_accel=0.01).update(np.array([[0.4, 0.0, 0.0]]), goals, np.array([True]))
    assert near.twists[0, 0] == pytest.approx(np.sqrt(2.0 * 0.01 * 0.2))  # below the law's k1 e = 0.2


def test_a_corner_from_speed_stops_the_motion_across_the_new_lane_first() -> None:
    """East at 0.19 m/s, then wanted north at 1.15 m/s, 2.5 m/s^2 in 10 ms cycles: the east motion
    stops as it would braking alone, its drift v^2 / (2 a) plus a cycle's travel, not the 4 cm of
    a ramp straight at the wanted velocity."""
    step, period = 0.025, 0.01
    velocity, drift = np.array([[0.19, 0.0]]), 0.0
    for _ in range(100):
        ramped = ramp_towards(velocity, np.array([[0.0, 1.15]]), step)
        assert np.hypot(*(ramped - velocity)[0]) <= step + 1e-12
        velocity = ramped
        drift += velocity[0, 0] * period
    assert velocity == pytest.approx(np.array([[0.0, 1.15]]))
    assert drift <= 0.19**2 / (2 * 2.5) + 0.19 * period
    assert drift > 0.0


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    st.floats(0.001, 0.1),
)
def test_a_ramp_changes_a_velocity_by_at_most_its_step_and_only_towards_the_wanted_one(
    values: list[float], step: float
) -> None:
    previous, wanted = np.array([values[:2]]), np.array([values[2:]])
    ramped = ramp_towards(previous, wanted, step)
    assert np.hypot(*(ramped - previous)[0]) <= step * (1 + 1e-9) + 1e-12
    if np.hypot(*(wanted - previous)[0]) <= step:
        assert np.array_equal(ramped, wanted)
    else:
        assert np.hypot(*(ramped - wanted)[0]) < np.hypot(*(previous - wanted)[0])


def test_a_driver_mapping_its_own_cells_from_per_object_motions_commands_what_the_controller_does() -> None:
    """The decentralised command: the twists `plan` gives (what `fadm_msgs/ObjectMotions`
    carries), mapped by another process's ObjectCells, set every cell as `update` does."""
    central, planner = (
        controller(presteer_distance=0.5, spin_ahead=True, accel_max=2.5, brake_accel=1.75) for _ in range(2)
    )
    driver = ObjectCells(
        LAYOUT,
        SQUARE,
        max_wheel_speed=100.0,
        steer_hold_speed=1e-6,
        wheel_radius=0.03,
        claim_margin=0.01,
        presteer_distance=0.5,
        spin_ahead=True,
    )
    dead = np.zeros(LAYOUT.count, dtype=bool)
    dead[[40, 41, 120]] = True
    for part in (central, planner.cells, driver):
        part.set_dead(dead)
    poses = np.array([[-0.6, -0.5, 0.2], [0.5, 0.6, -1.0], [0.0, -0.8, 0.0]])
    goals = np.array([[-0.5, -0.4, 0.0], [0.4, 0.7, -0.8], [0.3, -0.8, 0.0]])
    moving = np.array([True, True, False])
    steer = np.linspace(-1.0, 1.0, LAYOUT.count)
    for cycle in range(3):
        expected = central.update(poses, goals, moving, steer, ids=[1, 2, 3])
        twists = planner.plan(poses, goals, moving, ids=[1, 2, 3])
        mapped = driver.setpoints(poses, twists, moving, steer)
        assert np.array_equal(twists, expected.twists)
        assert np.array_equal(mapped.commands.steer_angle, expected.commands.steer_angle)
        assert np.array_equal(mapped.commands.wheel_rate, expected.commands.wheel_rate)
        assert np.array_equal(mapped.owner, expected.owner)
        assert cycle > 0 or np.count_nonzero(mapped.commands.wheel_rate) > 10
        poses = poses + twists * 0.01


def test_a_corner_of_the_route_is_approached_faster_than_the_last_goal_and_still_braked() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    goals = poses + np.array([0.05, 0.0, 0.0])
    control = controller(waypoint_gain=4.0, brake_accel=1.75)
    twists = control.plan(poses, goals, np.array([True, True]), waypoints=np.array([True, False]))
    assert twists[1, 0] == pytest.approx(GAINS.k1 * 0.05)  # the law's own speed at the last goal
    assert twists[0, 0] == pytest.approx(min(4.0 * GAINS.k1 * 0.05, np.sqrt(2.0 * 1.75 * 0.05)))


def test_with_measured_steering_no_wheel_is_turned_more_than_90_degrees_from_where_it_points() -> None:
    control = controller()
    poses, goals, moving = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, -0.3, 0.0]]), np.array([True])
    # Every wheel last commanded along +y, and the object now driven along -y: turned round
    # from the command, they roll backwards along +y (pi/2), whatever their steering really is.
    control.cells.mapper.steering_at(np.full(LAYOUT.count, np.pi / 2))
    control.update(poses, np.array([[0.0, 0.3, 0.0]]), moving)
    unmeasured = control.update(poses, goals, moving)
    under = unmeasured.owner == 0
    assert np.allclose(unmeasured.commands.steer_angle[under], np.pi / 2, atol=0.2)
    assert np.all(unmeasured.commands.wheel_rate[under] < 0.0)
    # Measured near -pi/2 (they had not followed the last command yet): they keep pointing there
    # and roll forwards, instead of swinging through half a turn.
    control.update(poses, np.array([[0.0, 0.3, 0.0]]), moving)
    measured = np.full(LAYOUT.count, -np.pi / 2 + 0.3)
    decision = control.update(poses, goals, moving, measured)
    assert np.allclose(decision.commands.steer_angle[under], -np.pi / 2, atol=0.2)
    assert np.all(decision.commands.wheel_rate[under] > 0.0)
