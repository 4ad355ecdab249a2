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


def test_lost_frames_are_seeded_and_leave_the_others_as_they_were() -> None:
    clean = record(Camera(50.0, 0.02, 0.001, 0.01, seed=3), 20.0, 0.005)
    lossy_camera = Camera(50.0, 0.02, 0.001, 0.01, seed=3, drop_fraction=0.1)
    lossy = record(lossy_camera, 20.0, 0.005)
    again = record(Camera(50.0, 0.02, 0.001, 0.01, seed=3, drop_fraction=0.1), 20.0, 0.005)
    lossier = record(Camera(50.0, 0.02, 0.001, 0.01, seed=3, drop_fraction=0.3), 20.0, 0.005)
    assert [s for _, s, _ in lossy] == [s for _, s, _ in again], "same seed, same frames lost"
    kept = {stamp: pose for _, stamp, pose in clean}
    for _, stamp, pose in lossy:
        np.testing.assert_array_equal(pose, kept[stamp], err_msg="a kept frame is the one without losses")
    n = len(clean)
    # One more frame exposed than published by t = 20 s: it is in flight, or lost.
    assert lossy_camera.frames_exposed == n + 1
    assert lossy_camera.frames_lost - (n - len(lossy)) in (0, 1)
    for frames, fraction in ((lossy, 0.1), (lossier, 0.3)):
        # Binomial: within 4 standard deviations of the expected share.
        assert abs((n - len(frames)) / n - fraction) < 4 * math.sqrt(fraction * (1 - fraction) / n)
    assert {s for _, s, _ in lossier} <= {s for _, s, _ in lossy}, "a larger fraction loses those and more"


def test_an_outage_delivers_nothing_then_the_frames_it_would_have() -> None:
    camera = Camera(50.0, 0.02, 0.001, 0.01, seed=6)
    clean = {stamp: pose for _, stamp, pose in record(Camera(50.0, 0.02, 0.001, 0.01, seed=6), 3.0, 0.005)}
    frames = []
    for step in range(601):
        t = step * 0.005
        camera.enabled = not 1.0 <= t < 2.0
        frames += [(t, stamp, pose) for stamp, pose in camera.observe(t, trajectory(t))]
    during = [f for f in frames if 1.0 <= f[0] < 2.0]
    assert not during, "nothing comes while disabled"
    # Frames in flight when it went off (exposed after 1.0 - latency) are lost with it.
    before = [stamp for t, stamp, _ in frames if t < 1.0]
    assert max(before) == pytest.approx(0.98 - 0.02, abs=1e-9)
    after = [(stamp, pose) for t, stamp, pose in frames if t >= 2.0]
    assert after[0][0] == pytest.approx(2.0, abs=1e-9), "the first frame exposed once it is back"
    for stamp, pose in after:
        np.testing.assert_array_equal(pose, clean[stamp])


def test_a_latency_change_applies_to_the_frames_not_yet_published() -> None:
    camera = Camera(50.0, 0.02, 0.0, 0.0, seed=0)
    frames = []
    for step in range(401):
        t = step * 0.005
        if step == 100:
            camera.latency = 0.2
        if step == 300:
            camera.latency = 0.01
        frames += [(t, stamp) for stamp, _ in camera.observe(t, trajectory(t))]
    published = np.array([t for t, _ in frames])
    stamps = np.array([stamp for _, stamp in frames])
    np.testing.assert_allclose(np.diff(stamps), 0.02, atol=1e-9, err_msg="in exposure order, none lost")
    first, second = published < 0.5, (published >= 0.5) & (published < 1.5 - 1e-9)
    burst, third = np.isclose(published, 1.5, atol=1e-9), published > 1.5 + 1e-9
    np.testing.assert_allclose(published[first] - stamps[first], 0.02, atol=1e-9)
    np.testing.assert_allclose(published[second] - stamps[second], 0.2, atol=1e-9)
    # At the change to 0.01 s the 0.2 s of frames in flight are overdue: out at once.
    assert burst.sum() == 10 and np.all(published[burst] - stamps[burst] >= 0.01 - 1e-9)
    np.testing.assert_allclose(published[third] - stamps[third], 0.01, atol=1e-9)


@pytest.mark.parametrize(
    ("knob", "value"),
    [("latency", -0.1), ("latency", math.inf), ("drop_fraction", 1.5), ("drop_fraction", math.nan)],
)
def test_bad_fault_values_are_refused(knob: str, value: float) -> None:
    camera = Camera(50.0, 0.02, 0.001, 0.01, seed=1)
    with pytest.raises(ValueError, match=knob):
        setattr(camera, knob, value)
    with pytest.raises(ValueError, match="enabled"):
        camera.enabled = 1  # type: ignore[assignment]
