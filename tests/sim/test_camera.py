"""The camera: its own frame rate, a latency, seeded Gaussian noise, the true pose at exposure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from fadm_sim.camera import Camera


def trajectory(t: float) -> NDArray:
    """A true pose moving linearly (so interpolation between observations is exact), yaw past pi."""
    return np.array([0.1 + 0.2 * t, -0.3 * t, 3.0 + 0.5 * t])


def record(camera: Camera, duration: float, dt: float) -> list[tuple[float, float, NDArray]]:
    """(publication time, exposure stamp, pose) of every frame over `duration` s of steps `dt`."""
    frames = []
    for step in range(round(duration / dt) + 1):
        t = step * dt
        frames += [(t, stamp, pose) for stamp, pose in camera.observe(t, trajectory(t))]
    return frames


def test_same_seed_same_measurements() -> None:
    first = record(Camera(50.0, 0.02, 0.001, 0.01, seed=4), 1.0, 0.005)
    second = record(Camera(50.0, 0.02, 0.001, 0.01, seed=4), 1.0, 0.005)
    other = record(Camera(50.0, 0.02, 0.001, 0.01, seed=5), 1.0, 0.005)
    assert len(first) == len(second) > 0
    for (t1, s1, p1), (t2, s2, p2) in zip(first, second, strict=True):
        assert t1 == t2 and s1 == s2
        np.testing.assert_array_equal(p1, p2)
    assert not np.array_equal(first[0][2], other[0][2])


def test_measurements_do_not_depend_on_the_step_size() -> None:
    # Same trajectory, observed at 200 Hz or 1 kHz: the same frames, stamps and noise.
    coarse = record(Camera(50.0, 0.02, 0.001, 0.01, seed=2), 1.0, 0.005)
    fine = record(Camera(50.0, 0.02, 0.001, 0.01, seed=2), 1.0, 0.001)
    assert [s for _, s, _ in coarse] == pytest.approx([s for _, s, _ in fine], abs=1e-12)
    for (_, _, a), (_, _, b) in zip(coarse, fine, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_rate_and_latency_are_honoured() -> None:
    frames = record(Camera(50.0, 0.02, 0.0, 0.0, seed=0), 1.0, 0.005)
    stamps = np.array([stamp for _, stamp, _ in frames])
    published = np.array([t for t, _, _ in frames])
    # Exposures every 20 ms from t = 0; the last one published by t = 1 s is the one of 0.98 s.
    np.testing.assert_allclose(stamps, np.arange(50) * 0.02, atol=1e-12)
    # Each frame comes out at the first step at or after exposure + latency: never early, never late.
    np.testing.assert_allclose(published, stamps + 0.02, atol=1e-9)


def test_latency_between_steps_publishes_at_the_next_step() -> None:
    frames = record(Camera(30.0, 0.013, 0.0, 0.0, seed=0), 1.0, 0.005)
    for published, stamp, _ in frames:
        assert stamp + 0.013 <= published + 1e-9 < stamp + 0.013 + 0.005


def test_frames_show_the_true_pose_at_exposure() -> None:
    # 30 Hz frames fall between the 200 Hz observations: the pose is interpolated to the exposure.
    for published, stamp, pose in record(Camera(30.0, 0.0, 0.0, 0.0, seed=0), 1.0, 0.005):
        assert published >= stamp
        truth = trajectory(stamp)
        np.testing.assert_allclose(pose[:2], truth[:2], atol=1e-12)
        assert math.remainder(pose[2] - truth[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        assert -math.pi < pose[2] <= math.pi


def test_noise_statistics() -> None:
    camera = Camera(1000.0, 0.0, 0.002, 0.01, seed=9)
    truth = np.array([0.5, -0.5, math.pi - 0.001])
    frames = [pose for t in range(20000) for _, pose in camera.observe(t * 1e-3, truth)]
    poses = np.array(frames)
    errors = poses - truth
    errors[:, 2] = np.remainder(errors[:, 2] + math.pi, 2 * math.pi) - math.pi
    assert len(frames) == 20000
    np.testing.assert_allclose(errors.std(axis=0), [0.002, 0.002, 0.01], rtol=0.03)
    # Means within 3 standard errors of zero.
    assert np.all(np.abs(errors.mean(axis=0)) < 3 * np.array([0.002, 0.002, 0.01]) / math.sqrt(20000))
    # Yaw noise across pi is re-wrapped.
    assert np.all((poses[:, 2] > -math.pi) & (poses[:, 2] <= math.pi))
    assert np.any(poses[:, 2] < 0.0)
    # Axes are independent.
    assert abs(np.corrcoef(errors[:, 0], errors[:, 1])[0, 1]) < 0.03


@pytest.mark.parametrize(
    "arguments",
    [
        (0.0, 0.02, 0.001, 0.01, 1),
        (-5.0, 0.02, 0.001, 0.01, 1),
        (50.0, -0.01, 0.001, 0.01, 1),
        (50.0, 0.02, -0.001, 0.01, 1),
        (50.0, 0.02, 0.001, math.nan, 1),
        (math.inf, 0.02, 0.001, 0.01, 1),
        (50.0, 0.02, 0.001, 0.01, -1),
        (50.0, 0.02, 0.001, 0.01, 1.5),
    ],
)
def test_bad_arguments_are_refused(arguments: tuple) -> None:
    with pytest.raises(ValueError):
        Camera(*arguments)


def test_bad_observations_are_refused() -> None:
    camera = Camera(50.0, 0.02, 0.001, 0.01, seed=1)
    camera.observe(1.0, np.zeros(3))
    with pytest.raises(ValueError, match="backwards"):
        camera.observe(0.5, np.zeros(3))
    with pytest.raises(ValueError):
        camera.observe(2.0, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        camera.observe(math.nan, np.zeros(3))
