"""The SE(2) pose filter: fusion, latency compensation by the commands, replays, the gate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fadm_control.pose_filter import FilterSettings, PoseFilter
from fadm_core.config import Law
from fadm_core.law import Gains, cell_velocities, centre_twist

SMALL = np.diag([1e-8, 1e-8, 1e-8])  # (0.1 mm)^2, (0.1 mrad)^2


def test_no_estimate_before_a_measurement() -> None:
    assert PoseFilter().estimate(1.0) is None


def test_a_still_object_s_noise_is_averaged_when_the_commands_are_trusted() -> None:
    rng = np.random.default_rng(0)
    pose_filter = PoseFilter(FilterSettings(accel_xy=0.05, accel_yaw=0.1))
    sigma = 3e-4
    for k in range(60):
        pose_filter.measure(k / 30.0, tuple(rng.normal(0.0, sigma, 3)), np.eye(3) * sigma**2)
    estimate = pose_filter.estimate(2.0)
    assert estimate is not None
    assert max(abs(v) for v in estimate[0]) < sigma / 2.0


def test_the_commands_carry_the_estimate_to_the_time_it_is_asked_for() -> None:
    pose_filter = PoseFilter()
    pose_filter.command(0.0, (0.2, -0.1, 0.5))
    pose_filter.measure(1.0, (0.5, 0.5, 3.0), SMALL)
    estimate = pose_filter.estimate(1.1)
    assert estimate is not None
    assert estimate[0] == pytest.approx((0.52, 0.49, math.remainder(3.05, 2 * math.pi)), abs=1e-6)
    assert estimate[1][0, 0] > SMALL[0, 0] * 0.5  # the prediction is less sure than the fit


def test_a_command_acts_from_its_time_only() -> None:
    pose_filter = PoseFilter()
    pose_filter.measure(0.0, (0.0, 0.0, 0.0), SMALL)
    pose_filter.command(0.5, (1.0, 0.0, 0.0))
    assert pose_filter.estimate(0.4)[0][0] == pytest.approx(0.0)  # type: ignore[index]
    assert pose_filter.estimate(0.7)[0][0] == pytest.approx(0.2)  # type: ignore[index]


def motion(t: float) -> tuple[float, float, float]:
    return 0.1 * t, 0.05 * t, 0.2 * t


def test_a_late_measurement_is_fused_at_its_stamp_as_if_it_had_come_in_order() -> None:
    stamps = [0.0, 0.1, 0.2, 0.3, 0.4]
    rng = np.random.default_rng(2)
    noisy = {t: tuple(np.array(motion(t)) + rng.normal(0.0, 1e-4, 3)) for t in stamps}
    in_order, late = PoseFilter(), PoseFilter()
    for pose_filter in (in_order, late):
        pose_filter.command(-1.0, (0.1, 0.05, 0.2))
    for t in stamps:
        in_order.measure(t, noisy[t], SMALL)
    for t in [0.0, 0.1, 0.3, 0.4, 0.2]:  # the frame of 0.2 s comes last
        late.measure(t, noisy[t], SMALL)
    assert late.stats.replays == 1
    a, b = in_order.estimate(0.5), late.estimate(0.5)
    assert a is not None and b is not None
    assert a[0] == pytest.approx(b[0], abs=1e-12)


def test_a_command_that_acted_before_fused_measurements_replays_them() -> None:
    pose_filter = PoseFilter()
    for k in range(5):
        pose_filter.measure(0.1 * k, (0.0, 0.0, 0.0), SMALL)
    pose_filter.command(0.25, (1.0, 0.0, 0.0))
    assert pose_filter.stats.replays == 1


def test_a_jump_is_refused_with_a_count_and_a_reason() -> None:
    pose_filter = PoseFilter()
    for k in range(3):
        assert pose_filter.measure(0.1 * k, (0.0, 0.0, 0.0), SMALL) is None
    reason = pose_filter.measure(0.3, (0.3, 0.0, 0.0), SMALL)
    assert reason is not None and reason.startswith("jump")
    assert pose_filter.stats.refused["jump"] == 1 and pose_filter.stats.last_refusal == reason
    assert pose_filter.estimate(0.3)[0][0] == pytest.approx(0.0, abs=1e-6)  # type: ignore[index]


def test_a_pose_off_the_table_is_refused() -> None:
    pose_filter = PoseFilter(FilterSettings(bounds=(-1.0, 1.0, -1.0, 1.0)))
    reason = pose_filter.measure(0.0, (3.0, 0.0, 0.0), SMALL)
    assert reason is not None and reason.startswith("off the table")
    assert not pose_filter.initialised
    assert pose_filter.measure(0.0, (float("nan"), 0.0, 0.0), SMALL) == "not finite"


def test_after_enough_refusals_in_a_row_the_filter_restarts_from_the_measurements() -> None:
    pose_filter = PoseFilter(FilterSettings(reset_after=3))
    pose_filter.measure(0.0, (0.0, 0.0, 0.0), SMALL)
    results = [pose_filter.measure(0.1 * k, (1.5, 0.0, 0.0), SMALL) for k in range(1, 4)]
    assert results[0] is not None and results[1] is not None and results[2] is None
    assert pose_filter.stats.resets == 1
    assert pose_filter.estimate(0.3)[0][0] == pytest.approx(1.5)  # type: ignore[index]


def test_a_measurement_older_than_the_history_is_refused() -> None:
    pose_filter = PoseFilter(FilterSettings(history=0.5))
    for k in range(20):
        pose_filter.measure(0.1 * k, (0.0, 0.0, 0.0), SMALL)
    reason = pose_filter.measure(0.2, (0.0, 0.0, 0.0), SMALL)
    assert reason is not None and reason.startswith("older than the history")


def test_latency_is_compensated_along_a_curve() -> None:
    """30 Hz, 40 ms late, 0.2 m/s: the estimate at the time of use is near the truth."""
    pose_filter = PoseFilter()
    speed, radius = 0.2, 0.5
    errors = []
    for k in range(90):
        exposure = k / 30.0
        now = exposure + 0.04
        angle = speed * now / radius
        pose_filter.command(now, (-speed * math.sin(angle), speed * math.cos(angle), speed / radius))
        seen = speed * exposure / radius
        pose_filter.measure(exposure, (radius * math.cos(seen), radius * math.sin(seen), seen), SMALL)
        estimate = pose_filter.estimate(now)
        assert estimate is not None
        if k > 10:
            errors.append(
                math.hypot(
                    estimate[0][0] - radius * math.cos(angle), estimate[0][1] - radius * math.sin(angle)
                )
            )
    assert max(errors) < 1e-3  # the held pose is 8 mm off


@pytest.mark.parametrize("law", list(Law))
def test_the_centre_twist_is_the_law_s_motion_at_the_centre(law: Law) -> None:
    pose, goal, gains = (0.4, -0.3, 2.0), (0.0, 0.1, 0.0), Gains(0.6, 0.5, 0.4)
    vx, vy, yaw_rate = centre_twist(pose, goal, gains, law)
    at_centre = cell_velocities(np.array([pose[0]]), np.array([pose[1]]), pose, goal, gains, law)
    assert (vx, vy) == pytest.approx((float(at_centre[0][0]), float(at_centre[1][0])))
    assert yaw_rate == pytest.approx(-0.4 * 2.0)
