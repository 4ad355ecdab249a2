"""The experiment's recorded trajectories: one pose per stamp, whatever the wall clock did."""

from __future__ import annotations

import numpy as np

from fadm_control.experiment import LOCKSTEP_NICE, _poses, lockstep_nice
from fadm_core.messages import pose_to_msg, seconds_to_stamp


def test_a_paused_sim_s_repeats_count_once_the_last_one_kept() -> None:
    stamps_and_x = [(4.9, 0.0), (5.0, 0.1), (5.0, 0.1), (5.0, 0.2), (5.01, 0.3), (5.02, 0.4)]
    messages = [pose_to_msg((x, 0.0, 0.0), seconds_to_stamp(t)) for t, x in stamps_and_x]
    poses = _poses(messages, origin=5.0)
    np.testing.assert_allclose(poses[:, 0], [0.0, 0.01, 0.02], atol=1e-9)
    np.testing.assert_allclose(poses[:, 1], [0.2, 0.3, 0.4])


def test_no_poses_no_rows() -> None:
    assert _poses([]).shape == (0, 4)


def test_a_lockstep_run_is_niced_to_its_level_not_beyond_a_niced_starter() -> None:
    assert lockstep_nice(0) == LOCKSTEP_NICE
    assert lockstep_nice(4) == LOCKSTEP_NICE - 4
    assert lockstep_nice(LOCKSTEP_NICE) == 0 and lockstep_nice(15) == 0
