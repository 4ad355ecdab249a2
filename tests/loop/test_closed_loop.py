"""Sim in the loop: the real `sim` and `controller` executables over DDS, in lockstep.

Tolerances are those the issue asks for: the paper's experiment within (2 mm, 2 mm, 0.01 rad)
with the default camera noise and within (0.1 mm, 0.1 mm, 0.001 rad) without noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from fadm_control.experiment import PAPER_GOAL, PAPER_START, Result, run_experiment

pytestmark = [pytest.mark.graph, pytest.mark.unpaced]

NO_NOISE = {"pose_noise_xy": 0.0, "pose_noise_yaw": 0.0}


def assert_within(result: Result, xy: float, yaw: float) -> None:
    ex, ey, eyaw = result.final_error
    assert ex <= xy and ey <= xy and eyaw <= yaw, (
        f"law {result.law}: final error ({ex:.2e} m, {ey:.2e} m, {eyaw:.2e} rad) "
        f"exceeds ({xy} m, {xy} m, {yaw} rad); final pose {result.final_pose}"
    )


# Classes: each one a scope of its own for the workers (loadscope), so that the module's runs,
# the longest of the suite together, are spread over them.
class TestPaperExperiment:
    @pytest.mark.parametrize("law", ["object_centred", "paper"])
    def test_paper_experiment_with_camera_noise(self, law: str) -> None:
        result = run_experiment(PAPER_START, PAPER_GOAL, law, duration=30.0, until_settled=1.0)
        assert_within(result, 0.002, 0.01)
        assert result.settling_time is not None

    @pytest.mark.parametrize("law", ["object_centred", "paper"])
    def test_paper_experiment_without_noise(self, law: str) -> None:
        result = run_experiment(PAPER_START, PAPER_GOAL, law, duration=30.0, sim_overrides=NO_NOISE)
        assert_within(result, 1e-4, 1e-3)


class TestOtherStartGoalPairs:
    @pytest.mark.parametrize(
        ("start", "goal"),
        [
            ((-0.3, 0.2, -1.0), (0.1, -0.1, 0.5)),
            ((0.2, 0.3, 3.0), (-0.2, -0.2, -2.8)),  # the short way round crosses +-pi
            ((0.0, 0.0, 0.0), (0.25, 0.0, 1.5)),
        ],
    )
    @pytest.mark.parametrize("law", ["object_centred", "paper"])
    def test_other_start_goal_pairs(self, start, goal, law: str) -> None:
        result = run_experiment(start, goal, law, duration=30.0, sim_overrides=NO_NOISE)
        assert_within(result, 1e-4, 1e-3)


def test_teleport_disturbance_is_rejected() -> None:
    kick = (-0.3, 0.25, 1.2)
    result = run_experiment(
        PAPER_START, PAPER_GOAL, duration=40.0, sim_overrides=NO_NOISE, teleports=[(15.0, kick)]
    )
    after = result.truth[result.truth[:, 0] >= 15.0]
    moved = np.hypot(after[:, 1] - kick[0], after[:, 2] - kick[1])
    assert moved.min() < 0.01, "the teleport did not happen"
    assert_within(result, 1e-4, 1e-3)


def test_incompatible_initial_steering_still_converges() -> None:
    # Theorem III.1: steering that starts far from the motion, and a fixed misalignment delta.
    result = run_experiment(
        PAPER_START,
        PAPER_GOAL,
        duration=30.0,
        sim_overrides={**NO_NOISE, "initial_steer": 1.5, "steer_offset_std": 0.01},
    )
    assert_within(result, 0.002, 0.01)


def test_same_seed_gives_the_same_trajectory() -> None:
    first = run_experiment(PAPER_START, PAPER_GOAL, duration=10.0)
    second = run_experiment(PAPER_START, PAPER_GOAL, duration=10.0)
    n = min(len(first.truth), len(second.truth))
    assert n > 400
    np.testing.assert_array_equal(first.truth[:n], second.truth[:n])
