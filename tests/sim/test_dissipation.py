"""The power dissipation principle: an exact weighted-L1 minimiser with a dual certificate."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import linprog

from fadm_sim.dissipation import L1Solution, object_twist, weighted_l1, wheel_rows


def material_velocity(points: NDArray, centre: NDArray, twist: NDArray) -> NDArray:
    """(k, 2) m/s: velocity of the object's material above each point, for twist (vx, vy, omega)."""
    arm = points - centre
    return np.column_stack([twist[0] - twist[2] * arm[:, 1], twist[1] + twist[2] * arm[:, 0]])


def dissipation(a: NDArray, b: NDArray, w: NDArray, x: NDArray) -> float:
    return float(np.sum(w * np.abs(a @ x - b)))


def linprog_minimum(a: NDArray, b: NDArray, w: NDArray) -> float:
    """D at HiGHS's minimiser of the LP: min w.e subject to -e <= a x - b <= e.

    D is evaluated at HiGHS's x rather than taken from its objective: HiGHS meets its constraints
    only to its feasibility tolerance, so its objective can undercut the true minimum slightly.
    """
    m = b.size
    eye = np.eye(m)
    result = linprog(
        np.concatenate([np.zeros(3), w]),
        A_ub=np.block([[a, -eye], [-a, -eye]]),
        b_ub=np.concatenate([b, -b]),
        bounds=[(None, None)] * 3 + [(0.0, None)] * m,
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    assert result.status == 0
    return dissipation(a, b, w, result.x[:3])


def assert_certified(a: NDArray, b: NDArray, w: NDArray, solution: L1Solution, scale: float) -> None:
    """The dual certificate: |u| <= w, sum u_j a_j = 0, u_j = w_j sign(r_j) where r_j != 0, no gap."""
    u = solution.dual
    residual = a @ solution.x - b
    assert np.all(np.abs(u) <= w * (1 + 1e-9) + 1e-300)
    np.testing.assert_allclose(u @ a, 0.0, atol=1e-9 * max(float(np.abs(w).max()), 1e-300) * len(b))
    clear = np.abs(residual) * w > 1e-9 * scale
    np.testing.assert_allclose(u[clear], (w * np.sign(residual))[clear], rtol=1e-9)
    assert abs(solution.gap) <= 1e-9 * scale
    assert solution.value == pytest.approx(dissipation(a, b, w, solution.x), abs=1e-9 * scale)
    # Weak duality: -u . b is a lower bound on every D; here it meets the value.
    assert -float(u @ b) == pytest.approx(solution.value, abs=1e-9 * scale)


def random_wheels(rng: np.random.Generator, kind: str) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """points, centre, rolling directions, rim speeds, normal forces of a random configuration."""
    k = int(rng.integers(3, 30))
    points = rng.uniform(-2.0, 2.0, (k, 2))
    centre = rng.uniform(-1.0, 1.0, 2)
    if kind == "random":
        phi = rng.uniform(-math.pi, math.pi, k)
        speed = rng.uniform(-0.5, 0.5, k)
    else:
        velocity = material_velocity(points, centre, rng.normal(size=3))
        phi = np.arctan2(velocity[:, 1], velocity[:, 0])
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        if kind == "near_compatible":
            phi = phi + rng.normal(scale=10.0 ** rng.uniform(-9, -4), size=k)
        elif kind == "one_off":
            phi[rng.integers(k)] += rng.uniform(-2.0, 2.0)
        elif kind == "grid":
            # Rounded positions, directions and speeds: ties and degenerate vertices abound.
            points = np.round(points * 2.0) / 2.0
            points = np.unique(points, axis=0)
            k = len(points)
            phi = rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4], k)
            speed = rng.choice([0.0, 0.1, 0.2], k)
            centre = np.round(centre * 2.0) / 2.0
    force: NDArray = np.asarray(rng.uniform(0.1, 10.0, points.shape[0]))
    if kind == "grid":
        force = np.asarray(rng.choice([0.0, 1.0, 2.0], points.shape[0]), dtype=float)
    return points, centre, phi, speed, force


@pytest.mark.parametrize("kind", ["random", "near_compatible", "one_off", "grid"])
def test_agrees_with_linprog_on_random_configurations(kind: str) -> None:
    rng = np.random.default_rng(["random", "near_compatible", "one_off", "grid"].index(kind))
    for _ in range(600):
        points, centre, phi, speed, force = random_wheels(rng, kind)
        mu_roll, mu_lateral = rng.uniform(0.1, 1.0, 2)
        solution = object_twist(points, centre, phi, speed, force, mu_roll, mu_lateral)
        a, b = wheel_rows(points, centre, phi, speed)
        w = np.concatenate([mu_roll * force, mu_lateral * force])
        scale = float(np.sum(w * np.abs(b))) + 1e-12
        assert np.all(np.isfinite(solution.x))
        assert solution.value == pytest.approx(linprog_minimum(a, b, w), abs=1e-9 * scale)
        if not solution.compatible:
            assert_certified(a, b, w, solution, scale)


def brute_force_minimum(a: NDArray, b: NDArray, w: NDArray) -> float:
    """min D over every vertex (three independent rows met exactly): the L1 optimum when rank is 3."""
    best = math.inf
    for rows in itertools.combinations(range(len(b)), 3):
        vertex = a[list(rows)]
        if abs(np.linalg.det(vertex)) > 1e-9:
            best = min(best, dissipation(a, b, w, np.linalg.solve(vertex, b[list(rows)])))
    return best


def physical(low: float, high: float) -> st.SearchStrategy[float]:
    """Zero or a float of magnitude >= 1e-6 in [low, high]: what physical rows can hold."""
    return st.floats(low, high).filter(lambda v: v == 0.0 or abs(v) >= 1e-6)


@settings(max_examples=150, deadline=None)
@given(
    a=st.lists(st.tuples(*[physical(-2.0, 2.0)] * 3), min_size=3, max_size=9),
    data=st.data(),
)
def test_equals_the_best_vertex(a: list[tuple[float, float, float]], data: st.DataObject) -> None:
    rows = np.array(a)
    m = len(rows)
    b = np.array(data.draw(st.lists(physical(-3.0, 3.0), min_size=m, max_size=m)))
    w = np.array(data.draw(st.lists(physical(0.0, 5.0), min_size=m, max_size=m)))
    solution = weighted_l1(rows, b, w)
    scale = float(np.sum(w * np.abs(b))) + 1e-12
    assert solution.value <= dissipation(rows, b, w, np.zeros(3)) + 1e-9 * scale
    kept = w > 0.0
    if np.linalg.matrix_rank(rows[kept], tol=1e-6) == 3:
        best = brute_force_minimum(rows[kept], b[kept], w[kept])
        assert solution.value == pytest.approx(best, abs=1e-9 * scale)
    assert solution.value == pytest.approx(dissipation(rows, b, w, solution.x), abs=1e-9 * scale)


def test_compatible_wheels_give_the_exact_rigid_motion_without_dissipation() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        points = rng.uniform(-2.0, 2.0, (int(rng.integers(2, 40)), 2))
        centre = rng.uniform(-1.0, 1.0, 2)
        twist = rng.normal(size=3)
        velocity = material_velocity(points, centre, twist)
        phi = np.arctan2(velocity[:, 1], velocity[:, 0])
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        # Reversing a wheel and its speed describes the same drive.
        flip = rng.random(len(phi)) < 0.5
        phi[flip] += math.pi
        speed[flip] *= -1.0
        solution = object_twist(points, centre, phi, speed, rng.uniform(0.1, 5.0, len(phi)), 0.8, 0.5)
        assert solution.compatible
        assert solution.value == 0.0
        np.testing.assert_allclose(solution.x, twist, rtol=1e-12, atol=1e-12)


def test_wheels_at_rest_hold_the_object() -> None:
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    solution = object_twist(points, np.zeros(2), [0.3, 1.0, -2.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 0.8, 0.8)
    assert solution.compatible and solution.value == 0.0
    np.testing.assert_array_equal(solution.x, 0.0)


def test_one_wheel_against_many_loses() -> None:
    # Eight wheels drive +x at 0.1 m/s, one (lightly loaded) at -x: the object follows the eight;
    # the odd wheel slips at 0.2 m/s under mu N = 0.8 * 1 N.
    points = np.array([[x, y] for x in (-0.5, 0.0, 0.5) for y in (-0.5, 0.0, 0.5)])
    speed = np.full(9, 0.1)
    speed[4] = -0.1
    force = np.full(9, 5.0)
    force[4] = 1.0
    solution = object_twist(points, np.zeros(2), np.zeros(9), speed, force, 0.8, 0.8)
    np.testing.assert_allclose(solution.x, [0.1, 0.0, 0.0], atol=1e-12)
    assert solution.value == pytest.approx(0.8 * 1.0 * 0.2, rel=1e-12)


def test_wheels_stuck_at_zero_under_fewer_than_half_the_load_do_not_change_the_motion() -> None:
    # A parcel on four equally loaded wheels driven +x at 1.15 m/s: one stuck wheel only slips
    # (the three others' friction outweighs its drag); with two stuck it no longer moves as driven.
    points = np.array([[x, y] for x in (-0.075, 0.075) for y in (-0.075, 0.075)])
    force = np.full(4, 2.0 * 9.81 / 4)
    one = object_twist(points, np.zeros(2), np.zeros(4), [1.15, 1.15, 1.15, 0.0], force, 0.8, 0.8)
    np.testing.assert_allclose(one.x, [1.15, 0.0, 0.0], atol=1e-12)
    assert one.value == pytest.approx(0.8 * force[3] * 1.15, rel=1e-12)
    for speeds in ([0.0, 1.15, 0.0, 1.15], [1.15, 0.0, 0.0, 1.15]):  # stuck on one side, or diagonally
        two = object_twist(points, np.zeros(2), np.zeros(4), speeds, force, 0.8, 0.8)
        assert np.abs(two.x - [1.15, 0.0, 0.0]).max() > 0.5


def test_degenerate_inputs_give_the_same_answer_every_time() -> None:
    rng = np.random.default_rng(11)
    for _ in range(100):
        points, centre, phi, speed, force = random_wheels(rng, "grid")
        first = object_twist(points, centre, phi, speed, force, 0.8, 0.8)
        for _ in range(3):
            again = object_twist(
                points.copy(), centre.copy(), phi.copy(), speed.copy(), force.copy(), 0.8, 0.8
            )
            np.testing.assert_array_equal(again.x, first.x)
            assert again.value == first.value
            assert again.basis == first.basis


def test_unconstrained_directions_get_no_motion() -> None:
    # No lateral friction and every wheel along x: nothing drives or resists y, so vy = 0.
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    solution = object_twist(points, np.zeros(2), np.zeros(4), [0.1, 0.1, 0.3, 0.1], np.ones(4), 0.8, 0.0)
    assert solution.x[1] == 0.0
    a, b = wheel_rows(points, np.zeros(2), np.zeros(4), [0.1, 0.1, 0.3, 0.1])
    w = np.concatenate([0.8 * np.ones(4), np.zeros(4)])
    assert solution.value == pytest.approx(linprog_minimum(a, b, w), abs=1e-12)
    # A single weighted row: only its direction is set.
    single = weighted_l1(
        np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]), np.array([2.0, 5.0]), np.array([1.0, 0.0])
    )
    np.testing.assert_allclose(single.x, [1.0, 1.0, 0.0], atol=1e-12)


def test_no_weight_means_no_motion() -> None:
    solution = weighted_l1(np.ones((4, 3)), np.ones(4), np.zeros(4))
    np.testing.assert_array_equal(solution.x, 0.0)
    assert solution.value == 0.0


def test_a_warm_start_reaches_the_same_minimum() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        points, centre, phi, speed, force = random_wheels(rng, "random")
        cold = object_twist(points, centre, phi, speed, force, 0.8, 0.6)
        nudged = phi + rng.normal(scale=0.01, size=phi.size)
        warm = object_twist(points, centre, nudged, speed, force, 0.8, 0.6, cold.basis, cold.dual)
        fresh = object_twist(points, centre, nudged, speed, force, 0.8, 0.6)
        assert warm.value == pytest.approx(fresh.value, rel=1e-9, abs=1e-12)
        # Any start is accepted or ignored, never trusted blindly.
        for start in ([0, 0, 1], [0, 1, 10**6], [-1, 0, 1]):
            assert object_twist(points, centre, nudged, speed, force, 0.8, 0.6, start).value == pytest.approx(
                fresh.value, rel=1e-9, abs=1e-12
            )


def test_rows_follow_the_rigid_body_velocity() -> None:
    rng = np.random.default_rng(2)
    points, centre, phi = rng.normal(size=(5, 2)), rng.normal(size=2), rng.uniform(-3, 3, 5)
    twist = rng.normal(size=3)
    a, b = wheel_rows(points, centre, phi, np.arange(5.0))
    velocity = material_velocity(points, centre, twist)
    rolling = velocity[:, 0] * np.cos(phi) + velocity[:, 1] * np.sin(phi)
    lateral = -velocity[:, 0] * np.sin(phi) + velocity[:, 1] * np.cos(phi)
    np.testing.assert_allclose(a @ twist, np.concatenate([rolling, lateral]), atol=1e-12)
    np.testing.assert_array_equal(b, np.concatenate([np.arange(5.0), np.zeros(5)]))


def test_bad_inputs_are_refused() -> None:
    points = np.zeros((3, 2))
    with pytest.raises(ValueError):
        object_twist(points, np.zeros(2), np.zeros(2), np.zeros(3), np.ones(3), 0.8, 0.8)
    with pytest.raises(ValueError):
        object_twist(points, np.zeros(2), np.zeros(3), np.zeros(3), -np.ones(3), 0.8, 0.8)
    with pytest.raises(ValueError):
        object_twist(points, np.zeros(2), np.zeros(3), np.zeros(3), np.ones(3), -0.1, 0.8)
    with pytest.raises(ValueError):
        object_twist(points, np.zeros(2), [0.0, np.nan, 0.0], np.zeros(3), np.ones(3), 0.8, 0.8)
    with pytest.raises(ValueError):
        weighted_l1(np.ones((3, 2)), np.ones(3), np.ones(3))
    with pytest.raises(ValueError):
        weighted_l1(np.ones((3, 3)), np.ones(3), -np.ones(3))
    with pytest.raises(ValueError):
        weighted_l1(np.ones((3, 3)), np.array([1.0, np.inf, 0.0]), np.ones(3))
