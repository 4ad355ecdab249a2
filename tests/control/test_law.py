"""The feedback law of the paper (equations III.1, III.2) and its actuator mapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fadm_core.config import CellLayout
from fadm_core.law import (
    BLOCK,
    FEW_CELLS,
    CommandMapper,
    Gains,
    cell_velocities,
    pose_error,
    steer_and_speed,
    target_twist,
)

GRID = CellLayout.grid(3, 3, 0.5)
GAINS = Gains(0.6, 0.8, 1.2)
angles = st.floats(-10.0, 10.0)
coords = st.floats(-2.0, 2.0)
poses = st.tuples(coords, coords, angles)


def test_paper_formula_hand_worked() -> None:
    # e = (0.4, -0.4, 2.6); cell at (0.5, -0.5); k = (1, 2, 3)
    # vx = k3 y e_th - k1 e_x = 3 * -0.5 * 2.6 - 0.4 = -4.3
    # vy = -k3 x e_th - k2 e_y = -3 * 0.5 * 2.6 + 0.8 = -3.1
    vx, vy = cell_velocities(
        np.array([0.5]), np.array([-0.5]), (0.4, -0.4, 2.6), (0.0, 0.0, 0.0), Gains(1.0, 2.0, 3.0), "paper"
    )
    assert vx[0] == pytest.approx(-4.3)
    assert vy[0] == pytest.approx(-3.1)
    steer, speed = steer_and_speed(vx, vy)
    assert steer[0] == pytest.approx(math.atan2(-3.1, -4.3))  # third quadrant: tan^-1 alone would lose it
    assert speed[0] == pytest.approx(math.hypot(4.3, 3.1))


def test_object_centred_rotates_about_the_object() -> None:
    # A cell exactly under the object's centre gets only the translation.
    pose, goal = (0.5, -0.5, 1.0), (0.0, 0.0, 0.0)
    vx, vy = cell_velocities(np.array([0.5]), np.array([-0.5]), pose, goal, GAINS, "object_centred")
    assert (vx[0], vy[0]) == pytest.approx((-GAINS.k1 * 0.5, GAINS.k2 * 0.5))


def test_laws_agree_with_object_at_origin() -> None:
    pose, goal = (0.0, 0.0, 2.0), (0.3, -0.1, -1.0)
    paper = cell_velocities(GRID.x, GRID.y, pose, goal, GAINS, "paper")
    centred = cell_velocities(GRID.x, GRID.y, pose, goal, GAINS, "object_centred")
    np.testing.assert_allclose(paper, centred)


def test_unknown_law_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown law"):
        cell_velocities(GRID.x, GRID.y, (0, 0, 0), (0, 0, 0), GAINS, "pff")


@pytest.mark.parametrize("yaw", [math.pi - 1e-9, -math.pi + 1e-9, math.pi, 3 * math.pi - 0.1])
def test_yaw_error_wraps(yaw: float) -> None:
    e_theta = pose_error((0, 0, yaw), (0, 0, 0))[2]
    assert -math.pi < e_theta <= math.pi
    assert math.cos(e_theta) == pytest.approx(math.cos(yaw))


def test_goal_across_pi_turns_the_short_way() -> None:
    # From yaw 3.1 to goal -3.1 is 0.083 rad the positive way, not 6.2 rad back.
    e_theta = pose_error((0, 0, 3.1), (0, 0, -3.1))[2]
    assert e_theta == pytest.approx(6.2 - 2 * math.pi)
    assert target_twist((0, 0, e_theta), GAINS)[2] > 0


def _twist_from_cells(cx: np.ndarray, cy: np.ndarray, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """Least-squares rigid twist (vx0, vy0, omega) about the table origin, and its residual."""
    rows = np.zeros((2 * cx.size, 3))
    rows[0::2, 0], rows[0::2, 2] = 1.0, -cy
    rows[1::2, 1], rows[1::2, 2] = 1.0, cx
    rhs = np.empty(2 * cx.size)
    rhs[0::2], rhs[1::2] = vx, vy
    twist, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
    assert np.allclose(rows @ twist, rhs, atol=1e-12), "cell velocities are not one rigid motion"
    return twist


@given(poses, poses, st.sampled_from(["paper", "object_centred"]))
def test_field_is_one_rigid_motion(pose, goal, law) -> None:
    layout = CellLayout(
        np.random.default_rng(0).uniform(-1, 1, 12), np.random.default_rng(1).uniform(-1, 1, 12)
    )
    vx, vy = cell_velocities(layout.x, layout.y, pose, goal, GAINS, law)
    twist = _twist_from_cells(layout.x, layout.y, vx, vy)
    assert twist[2] == pytest.approx(-GAINS.k3 * pose_error(pose, goal)[2], abs=1e-12)


@given(poses, poses)
def test_object_centred_lyapunov_derivative_is_exact(pose, goal) -> None:
    # The object's centre moves with the velocity the field gives at the centre; yaw rate -k3 e_theta.
    e = np.array(pose_error(pose, goal))
    vx, vy = cell_velocities(np.array([pose[0]]), np.array([pose[1]]), pose, goal, GAINS, "object_centred")
    twist = _twist_from_cells(
        GRID.x, GRID.y, *cell_velocities(GRID.x, GRID.y, pose, goal, GAINS, "object_centred")
    )
    omega = twist[2]
    k = np.array([GAINS.k1, GAINS.k2, GAINS.k3])
    v_dot = 2 * k[0] * e[0] * vx[0] + 2 * k[1] * e[1] * vy[0] + 2 * k[2] * e[2] * omega
    assert v_dot == pytest.approx(-2 * np.sum(k**2 * e**2), rel=1e-9, abs=1e-12)


def test_paper_law_centre_motion_is_not_the_gradient() -> None:
    # Far from the origin, rotation about the origin drags the centre sideways: dV/dt differs.
    pose, goal = (0.4, -0.4, 2.6), (0.0, 0.0, 0.0)
    vx, vy = cell_velocities(np.array([0.4]), np.array([-0.4]), pose, goal, GAINS, "paper")
    assert (vx[0], vy[0]) != pytest.approx((-GAINS.k1 * 0.4, GAINS.k2 * 0.4))


def _commands(vx, vy, previous, hold=1e-12, limit=10.0, radius=0.03):
    previous = np.asarray(previous, float)
    mapper = CommandMapper(
        previous.size,
        steer_hold_speed=hold,
        max_wheel_speed=limit,
        wheel_radius=radius,
        initial_steer=previous,
    )
    return mapper.from_velocities(np.asarray(vx, float), np.asarray(vy, float))


def test_wheel_reverses_instead_of_turning_more_than_90_degrees() -> None:
    out = _commands([-1.0], [0.0], [0.1])  # wanted direction pi, wheel at 0.1 rad
    assert out.steer_angle[0] == pytest.approx(0.0)
    assert out.wheel_rate[0] == pytest.approx(-1.0 / 0.03)


def test_wheel_turns_when_nearer() -> None:
    out = _commands([0.0], [1.0], [0.1])
    assert out.steer_angle[0] == pytest.approx(math.pi / 2)
    assert out.wheel_rate[0] == pytest.approx(1.0 / 0.03)


def test_flip_across_pi_boundary() -> None:
    out = _commands([math.cos(-3.0)], [math.sin(-3.0)], [3.0])  # -3.0 is 0.28 rad from 3.0 across pi
    assert out.steer_angle[0] == pytest.approx(-3.0)
    assert out.wheel_rate[0] > 0


def test_slow_cell_keeps_its_steer_angle() -> None:
    out = _commands([1e-4, 1.0], [1e-4, 0.0], [0.7, 0.0], hold=1e-3)
    assert out.steer_angle[0] == pytest.approx(0.7)
    assert out.wheel_rate[0] * 0.03 == pytest.approx(1e-4 * (math.cos(0.7) + math.sin(0.7)))
    assert out.steer_angle[1] == 0.0


def test_desaturation_scales_every_cell_alike() -> None:
    out = _commands([2.0, 0.5], [0.0, 0.5], [0.0, 0.0], limit=0.5)
    assert out.scale == pytest.approx(0.25)
    np.testing.assert_allclose(np.abs(out.wheel_rate) * 0.03, [0.5, 0.25 * math.hypot(0.5, 0.5)])


@settings(max_examples=300)
@given(
    st.lists(
        st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi)), min_size=1, max_size=20
    ),
    st.floats(0.05, 2.0),
)
def test_mapping_invariants(cells, limit) -> None:
    vx, vy, previous = (np.array(c, float) for c in zip(*cells, strict=True))
    out = _commands(vx, vy, previous, hold=1e-3, limit=limit)
    rim = out.wheel_rate * 0.03
    assert np.all(np.isfinite(out.steer_angle)) and np.all(np.isfinite(out.wheel_rate))
    assert np.all(np.abs(rim) <= limit * (1 + 1e-12))
    assert 0 < out.scale <= 1
    assert np.all((out.steer_angle > -math.pi) & (out.steer_angle <= math.pi))
    moving = np.hypot(vx, vy) >= 1e-3
    turn = np.angle(np.exp(1j * (out.steer_angle - previous)))
    assert np.all(np.abs(turn[moving]) <= math.pi / 2 + 1e-12)
    # The wheel's velocity is the wanted velocity times the common factor.
    np.testing.assert_allclose(
        rim[moving] * np.cos(out.steer_angle[moving]), out.scale * vx[moving], atol=1e-9
    )
    np.testing.assert_allclose(
        rim[moving] * np.sin(out.steer_angle[moving]), out.scale * vy[moving], atol=1e-9
    )


def test_blocks_of_a_large_table_agree_with_the_formula() -> None:
    # More cells than one cache block: the blocked path must equal the plain formulas.
    n = 2 * BLOCK + 123
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)
    previous = rng.uniform(-math.pi, math.pi, n)
    pose, goal = (1.0, -2.0, 2.0), (0.0, 0.5, -0.3)

    def mapper() -> CommandMapper:
        return CommandMapper(
            n, steer_hold_speed=1e-3, max_wheel_speed=0.5, wheel_radius=0.03, initial_steer=previous
        )

    fast = mapper().from_motion(x, y, pose, goal, GAINS, "object_centred")
    reference = mapper().from_velocities(*cell_velocities(x, y, pose, goal, GAINS, "object_centred"))
    np.testing.assert_array_equal(fast.steer_angle, reference.steer_angle)
    np.testing.assert_array_equal(fast.wheel_rate, reference.wheel_rate)
    assert fast.scale == reference.scale < 1.0


@settings(max_examples=200)
@given(
    st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=3, max_size=3),
    st.floats(-math.pi, math.pi),
    st.sampled_from([0.0, 1e-3, 0.5]),
)
def test_a_few_cells_map_on_floats_exactly_as_in_blocks(
    velocities: list[tuple[float, float]], steer: float, shrink: float
) -> None:
    # A small table maps one cell at a time on floats, a larger one in numpy blocks: over three
    # updates, cells with the same velocities get the same setpoints from both. Speeds near
    # zero (`shrink`) exercise the hold, the extra cells stand still and leave the scale alone.
    small, large = FEW_CELLS, FEW_CELLS + 5

    def mapper(count: int) -> CommandMapper:
        return CommandMapper(
            count, steer_hold_speed=1e-3, max_wheel_speed=0.8, wheel_radius=0.03, initial_steer=steer
        )

    floats, blocks = mapper(small), mapper(large)
    rng = np.random.default_rng(len(velocities))
    for vx, vy in velocities:
        vx_small = rng.uniform(-1.0, 1.0, small) * vx * shrink + vx
        vy_small = rng.uniform(-1.0, 1.0, small) * vy * shrink + vy
        pad = np.zeros(large - small)
        a = floats.from_velocities(vx_small, vy_small)
        b = blocks.from_velocities(np.concatenate([vx_small, pad]), np.concatenate([vy_small, pad]))
        # numpy's atan2 is its own vectorised code, math.atan2 the C library's: they may differ
        # in the last bit (4.4e-16 near pi); everything else is the same arithmetic.
        np.testing.assert_allclose(a.steer_angle, b.steer_angle[:small], rtol=0.0, atol=1e-15)
        np.testing.assert_array_equal(a.wheel_rate, b.wheel_rate[:small])
        assert a.scale == b.scale


def test_state_carries_over_between_updates() -> None:
    # The second call flips relative to the first call's output, not the initial steer.
    mapper = CommandMapper(1, steer_hold_speed=1e-6, max_wheel_speed=10.0, wheel_radius=1.0)
    first = mapper.from_velocities(np.array([0.0]), np.array([1.0]))
    assert first.steer_angle[0] == pytest.approx(math.pi / 2)
    second = mapper.from_velocities(np.array([-1.0]), np.array([-0.1]))  # 96 degrees from +y
    assert second.steer_angle[0] == pytest.approx(math.atan2(0.1, 1.0))
    assert second.wheel_rate[0] < 0
