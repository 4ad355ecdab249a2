"""The power dissipation principle: the object moves with the twist that minimises friction power.

Twist t = (vx, vy, omega): velocity (m/s) of the object's centre c and yaw rate (rad/s), in
`table`. Wheel i at p_i, rolling along phi_i with rim speed s_i (m/s) under normal force N_i (N)
sees the object's material velocity v_i = (vx - omega (p_iy - c_y), vy + omega (p_ix - c_x)).
It contributes two rows to the dissipation D(t) = sum_j w_j |a_j . t - b_j| (W):
rolling, u_i . v_i = s_i with u_i = (cos phi_i, sin phi_i), weight mu_roll N_i; and lateral,
n_i . v_i = 0 with n_i = (-sin phi_i, cos phi_i), weight mu_lateral N_i.

Minimising D is a weighted L1 regression in three unknowns. `weighted_l1` solves it exactly
with a specialised simplex (Barrodale-Roberts style): start at the least-squares solution; reach
a vertex (three independent rows exactly satisfied) by three exact line searches, each a 1-D
weighted median; then, while the dual certificate fails, leave the vertex along the edge whose
basic dual value exceeds its bound most, stepping to the exact minimum along that edge (again a
weighted median, passing every breakpoint at which D still falls). The dual certificate: u_j
in [-w_j, w_j], sum_j u_j a_j = 0, u_j = w_j sign(r_j) wherever the residual r_j != 0; then
-sum_j u_j b_j is a lower bound equal to D(t), so t is optimal. It is returned with the answer.

Degenerate cases, each with a deterministic rule:
- Rows of zero weight (wheels carrying nothing) are ignored.
- Fewer than three independent rows: no row resists motion along the remaining directions,
  and the twist has no component along them (e.g. mu_lateral = 0 with parallel wheels: no
  sideways drift).
- Compatible wheels (every least-squares residual within COMPATIBLE_TOLERANCE of the largest
  weighted speed): the least-squares twist is the exact rigid motion; dissipation 0.
- Ties and non-unique minimisers: the speeds b_j are shifted by a fixed, deterministic
  perturbation (PERTURBATION times the largest weighted speed, a golden-ratio sequence over
  the rows) while choosing the vertex, which makes every vertex non-degenerate and ties
  impossible; the twist is then recomputed from the unperturbed rows of that vertex, and the
  walk resumes on the unperturbed rows should the certificate not hold for them. When several
  twists are optimal the one returned is thus an optimal vertex fixed by the input alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Least-squares residuals below this fraction of the largest weighted speed mean "compatible".
COMPATIBLE_TOLERANCE = 1e-11
# Size of the tie-breaking shift of the speeds, as a fraction of the largest weighted speed.
PERTURBATION = 1e-10
# Residuals below this fraction of the largest weighted speed are zero (rounding is ~1e-16).
ZERO_RESIDUAL = 1e-13
# A basic dual value may exceed its bound by this fraction before the vertex is left.
DUAL_TOLERANCE = 1e-10
# Gram eigenvalues below this fraction of the largest mean a direction of motion no row constrains.
RANK_TOLERANCE = 1e-12
# Breakpoints of rows whose slope along a search line is this small relative to the largest
# are skipped: entering them would make the vertex ill-conditioned.
PIVOT_TOLERANCE = 1e-12
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class L1Solution:
    """Minimiser x of sum_j w_j |a_j . x - b_j| with its dual certificate."""

    x: NDArray[np.float64]  # (3,) minimiser; for wheels the twist vx, vy (m/s), omega (rad/s)
    value: float  # the minimum; for wheels the dissipated power (W)
    dual: NDArray[np.float64]  # (m,) u: |u_j| <= w_j, sum u_j a_j = 0, u_j = w_j sign(r_j) where r_j != 0
    gap: float  # value minus the dual lower bound -sum u_j b_j: >= 0, ~0 at the optimum
    compatible: bool  # the rows are satisfied exactly (least-squares fast path)
    iterations: int  # simplex pivots after the first vertex


def wheel_rows(
    points: ArrayLike, centre: ArrayLike, rolling_direction: ArrayLike, rim_speed: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rows (a, b) of the wheels: the k rolling rows, then the k lateral rows.

    `points` (k, 2) m, `centre` (2,) m, `rolling_direction` (k,) rad, `rim_speed` (k,) m/s;
    a is (2k, 3) (the third column in m), b is (2k,) m/s.
    """
    where = np.asarray(points, dtype=float)
    offset = where - np.asarray(centre, dtype=float)
    phi = np.asarray(rolling_direction, dtype=float)
    cos, sin = np.cos(phi), np.sin(phi)
    count = phi.size
    a = np.empty((2 * count, 3))
    a[:count, 0], a[:count, 1] = cos, sin
    a[count:, 0], a[count:, 1] = -sin, cos
    # omega times the lever arm: u . (-dy, dx) for rolling, n . (-dy, dx) for lateral.
    a[:count, 2] = offset[:, 0] * sin - offset[:, 1] * cos
    a[count:, 2] = offset[:, 0] * cos + offset[:, 1] * sin
    b = np.zeros(2 * count)
    b[:count] = rim_speed
    return a, b


def object_twist(
    points: ArrayLike,
    centre: ArrayLike,
    rolling_direction: ArrayLike,
    rim_speed: ArrayLike,
    normal_force: ArrayLike,
    mu_roll: float,
    mu_lateral: float,
) -> L1Solution:
    """The twist the power dissipation principle predicts, and the power it dissipates (W).

    Wheels at `points` ((k, 2), m) roll along `rolling_direction` ((k,), rad) at `rim_speed`
    ((k,), m/s) under `normal_force` ((k,), N); the object's centre is `centre` ((2,), m).
    """
    where = np.asarray(points, dtype=float)
    count = where.shape[0] if where.ndim == 2 else -1
    shapes = [np.shape(v) for v in (rolling_direction, rim_speed, normal_force)]
    if where.shape != (count, 2) or np.shape(centre) != (2,) or any(s != (count,) for s in shapes):
        raise ValueError(
            f"expected points (k, 2), centre (2,) and k rolling directions, rim speeds and normal "
            f"forces; got {where.shape}, {np.shape(centre)}, {shapes}"
        )
    if not (mu_roll >= 0.0 and mu_lateral >= 0.0 and math.isfinite(mu_roll + mu_lateral)):
        raise ValueError(f"friction coefficients must be finite and >= 0, got {mu_roll!r}, {mu_lateral!r}")
    force = np.asarray(normal_force, dtype=float)
    a, b = wheel_rows(where, centre, rolling_direction, rim_speed)
    return weighted_l1(a, b, np.concatenate([mu_roll * force, mu_lateral * force]))


def weighted_l1(a: ArrayLike, b: ArrayLike, w: ArrayLike) -> L1Solution:
    """Exact minimiser of sum_j w_j |a_j . x - b_j| over x in R^3; see the module docstring.

    `a` (m, 3), `b` (m,), `w` (m,) >= 0, all finite.
    """
    rows = np.asarray(a, dtype=float)
    target = np.asarray(b, dtype=float)
    weight = np.asarray(w, dtype=float)
    m = target.shape[0] if target.ndim == 1 else -1
    if rows.shape != (m, 3) or weight.shape != (m,):
        raise ValueError(
            f"expected a (m, 3), b (m,), w (m,); got {rows.shape}, {target.shape}, {weight.shape}"
        )
    if not (np.all(np.isfinite(rows)) and np.all(np.isfinite(target)) and np.all(np.isfinite(weight))):
        raise ValueError("a, b and w must be finite")
    if np.any(weight < 0.0):
        raise ValueError("weights must be >= 0")
    dual = np.zeros(m)
    kept = np.flatnonzero(weight > 0.0)
    if kept.size == 0:
        return L1Solution(np.zeros(3), 0.0, dual, 0.0, True, 0)
    # Scaling row j by w_j makes every weight 1: the dual bounds become |u_j| <= 1.
    scaled = rows[kept] * weight[kept, None]
    speeds = target[kept] * weight[kept]
    scale = float(np.max(np.abs(speeds)))
    # Pinning rows (b = 0) hold the free directions at zero, at no cost to D.
    scaled = _pin_free_directions(scaled)
    speeds = np.concatenate([speeds, np.zeros(scaled.shape[0] - kept.size)])
    x = np.linalg.solve(scaled.T @ scaled, scaled.T @ speeds)
    real = slice(0, kept.size)
    if float(np.max(np.abs(scaled[real] @ x - speeds[real]))) <= COMPATIBLE_TOLERANCE * scale:
        return L1Solution(x, 0.0, dual, 0.0, True, 0)

    shift = PERTURBATION * scale * (np.remainder(_GOLDEN * np.arange(1, speeds.size + 1), 1.0) - 0.5)
    basis, side = _first_vertex(scaled, speeds + shift, x, scale)
    basis, side, pivots = _walk(scaled, speeds + shift, basis, side, scale, 8 * speeds.size + 20)
    basis, side, extra = _walk(scaled, speeds, basis, side, scale, 2 * speeds.size + 10)

    inverse = np.linalg.inv(scaled[basis])
    x = inverse @ speeds[basis]
    residual = scaled @ x - speeds
    residual[basis] = 0.0
    side = np.where(np.abs(residual) > ZERO_RESIDUAL * scale, np.sign(residual), side)
    side[basis] = 0.0
    multiplier = side.copy()
    multiplier[basis] = np.clip(-(side @ (scaled @ inverse)), -1.0, 1.0)
    value = float(np.sum(np.abs(residual[real])))
    dual[kept] = multiplier[real] * weight[kept]
    gap = value + float(multiplier[real] @ speeds[real])
    return L1Solution(x, value, dual, gap, False, pivots + extra)


def _pin_free_directions(rows: NDArray) -> NDArray[np.float64]:
    """`rows`, plus one row per direction of x that no row constrains (that row asks x . n = 0)."""
    # Lever arms (m) to the scale of the unit columns, so that "free" means the same for
    # rotation as for translation, whatever the size of the object.
    lever = math.sqrt(float(np.mean(rows[:, 2] ** 2))) or 1.0
    units = np.array([1.0, 1.0, 1.0 / lever])
    gram = (rows.T @ rows) * np.outer(units, units)
    if _min_pivot(gram.tolist()) > 1e-8 * float(np.trace(gram)):
        return rows
    values, vectors = np.linalg.eigh(gram)
    free = vectors[:, values <= RANK_TOLERANCE * float(values[-1])].T * units
    if free.shape[0] == 0:
        return rows
    # The size of a pinning row does not change the minimum; a typical row's keeps it well scaled.
    size = math.sqrt(float(np.sum(rows**2)) / rows.shape[0])
    return np.vstack([rows, size * free / np.linalg.norm(free, axis=1, keepdims=True)])


def _min_pivot(g: list[list[float]]) -> float:
    """Smallest pivot of the Cholesky factorisation of a symmetric positive semi-definite 3x3 matrix."""
    if g[0][0] <= 0.0:
        return 0.0
    second = g[1][1] - g[0][1] * g[0][1] / g[0][0]
    if second <= 0.0:
        return 0.0
    det = (
        g[0][0] * (g[1][1] * g[2][2] - g[1][2] * g[1][2])
        - g[0][1] * (g[0][1] * g[2][2] - g[1][2] * g[0][2])
        + g[0][2] * (g[0][1] * g[1][2] - g[1][1] * g[0][2])
    )
    return min(g[0][0], second, det / (g[0][0] * second))


def _line_median(residual: NDArray, slope: NDArray) -> tuple[int, float]:
    """Exact argmin over s of sum_j |residual_j + s slope_j|: (row made zero, s).

    A weighted median of the breakpoints -residual_j / slope_j, weights |slope_j|; of a flat
    stretch of minima, its lower end.
    """
    size = np.abs(slope)
    moving = np.flatnonzero(size > PIVOT_TOLERANCE * float(size.max()))
    breaks = -residual[moving] / slope[moving]
    order = np.argsort(breaks, kind="stable")
    mass = np.cumsum(size[moving][order])
    median = int(np.searchsorted(mass, 0.5 * float(mass[-1])))
    return int(moving[order[median]]), float(breaks[order[median]])


def _first_vertex(rows: NDArray, target: NDArray, x: NDArray, scale: float) -> tuple[list[int], NDArray]:
    """From x, three exact line searches down D, each fixing one more row: (basis, residual signs)."""
    residual = rows @ x - target
    basis: list[int] = []
    for _ in range(3):
        side = np.sign(residual)
        side[basis] = 0.0
        # Steepest descent of D, kept off the rows already fixed; the line search is exact
        # whatever the direction, so a degenerate gradient only needs some valid fallback.
        gradient = side @ rows
        if len(basis) == 2:
            direction = _cross(rows[basis[0]], rows[basis[1]])
        elif basis:
            fixed = rows[basis[0]]
            direction = gradient - (gradient @ fixed) / (fixed @ fixed) * fixed
            if float(np.abs(direction).max()) <= 1e-12 * float(np.abs(gradient).max()):
                direction = _cross(fixed, np.eye(3)[int(np.argmin(np.abs(fixed)))])
        else:
            direction = gradient if np.any(gradient) else rows[0]
        slope = rows @ direction
        slope[basis] = 0.0
        row, step = _line_median(residual, slope)
        x = x + step * direction
        residual = residual + step * slope
        residual[row] = 0.0
        basis.append(row)
    side = np.where(np.abs(residual) > ZERO_RESIDUAL * scale, np.sign(residual), 1.0)
    side[basis] = 0.0
    return basis, side


def _walk(
    rows: NDArray, target: NDArray, basis: list[int], side: NDArray, scale: float, limit: int
) -> tuple[list[int], NDArray, int]:
    """Simplex pivots from the vertex `basis` until its dual certificate holds (or `limit` pivots).

    `side` holds, for every non-basic row, the sign its residual has or, where the residual is
    zero, the sign it is taken to have; basic rows hold 0.
    """
    basis = list(basis)
    side = side.copy()
    # Columns of `edges` are the vertex's edge directions: rows[basis] @ edges = identity.
    edges = np.linalg.inv(rows[basis])
    for pivot in range(limit):
        residual = rows @ (edges @ target[basis]) - target
        residual[basis] = 0.0
        side = np.where(np.abs(residual) > ZERO_RESIDUAL * scale, np.sign(residual), side)
        side[basis] = 0.0
        along = rows @ edges
        basic_dual = -(side @ along)
        excess = np.abs(basic_dual) - 1.0
        leaving = int(np.argmax(excess))
        if excess[leaving] <= DUAL_TOLERANCE:
            return basis, side, pivot
        # Row `leaving` goes to the side of its dual's sign, where D falls at rate `excess`.
        sign = 1.0 if basic_dual[leaving] > 0.0 else -1.0
        slope = sign * along[:, leaving]
        size = np.abs(slope)
        # Rows heading for zero: crossing one flips its sign and raises D's slope by 2 |slope_j|.
        ahead = np.flatnonzero((side * slope < 0.0) & (size > PIVOT_TOLERANCE * float(size.max())))
        distance = np.maximum(-residual[ahead] / slope[ahead], 0.0)
        order = np.argsort(distance, kind="stable")
        stop = int(np.searchsorted(np.cumsum(2.0 * size[ahead][order]), excess[leaving]))
        if stop >= ahead.size:
            # Only rounding can end here (D grows without bound along every edge): stay put.
            return basis, side, pivot
        entering = int(ahead[order[stop]])
        side[ahead[order[:stop]]] *= -1.0
        side[basis[leaving]] = sign
        side[entering] = 0.0
        # Swap row `leaving` of the basis for `entering`, updating the edge directions in place.
        change = along[entering].copy()
        change[leaving] -= 1.0
        edges -= np.outer(edges[:, leaving] / along[entering, leaving], change)
        basis[leaving] = entering
    return basis, side, limit


def _cross(first: NDArray, second: NDArray) -> NDArray[np.float64]:
    """Cross product of two 3-vectors (np.cross costs ten times more at this size)."""
    (a0, a1, a2), (b0, b1, b2) = first.tolist(), second.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
