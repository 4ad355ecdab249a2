"""Pose sensing like an overhead camera: frames at a fixed rate, published late, with noise.

Frame k is exposed at t0 + k / rate_hz, t0 being the time of the first observation. It shows
the true pose at that instant (interpolated between the observations around it, yaw along
the shorter arc), plus Gaussian noise: standard deviation `noise_xy` (m) on x and on y,
`noise_yaw` (rad) on yaw, which is then wrapped to (-pi, pi]. It is published `latency` s
after exposure, stamped with its exposure time. The noise comes from a numpy Generator seeded
with `seed`, three draws per frame in frame order, so the same seed and the same true
trajectory give the same measurements, however the observations are spaced.
Times within TIME_TOLERANCE of each other count as equal, so that a frame due at 0.04 s is
not missed because 8 steps of 0.005 s add up to 0.04000000000000001 s or 0.03999999999999999 s.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fadm_control.se2 import wrap_scalar

TIME_TOLERANCE = 1e-9  # s


class Camera:
    """Pose frames at `rate_hz` (Hz), published `latency` s after exposure, with noise (m, rad)."""

    def __init__(self, rate_hz: float, latency: float, noise_xy: float, noise_yaw: float, seed: int) -> None:
        for name, value, positive in (
            ("rate_hz", rate_hz, True),
            ("latency", latency, False),
            ("noise_xy", noise_xy, False),
            ("noise_yaw", noise_yaw, False),
        ):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            if value < 0.0 or (positive and value == 0.0):
                raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.rate_hz = float(rate_hz)
        self.latency = float(latency)
        self._sigma = np.array([noise_xy, noise_xy, noise_yaw], dtype=float)
        self._rng = np.random.default_rng(int(seed))
        self._start: float | None = None
        self._frame = 0  # index of the next frame to expose
        self._last_time = -math.inf
        self._last_pose = np.zeros(3)
        self._pending: deque[tuple[float, NDArray[np.float64]]] = deque()

    def observe(self, t: float, true_pose: ArrayLike) -> list[tuple[float, NDArray[np.float64]]]:
        """Tell the camera the true pose (x, y m, yaw rad) at time `t` (s, non-decreasing).

        Returns the frames that become due for publication by `t`, oldest first, each as
        (exposure time in s, noisy pose (3,)).
        """
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            raise ValueError(f"t must be a finite number of seconds, got {t!r}")
        pose = np.array(true_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"true_pose must be 3 finite numbers (x, y, yaw), got {true_pose!r}")
        if t < self._last_time:
            raise ValueError(f"time went backwards: {t} s after {self._last_time} s")
        if self._start is None:
            self._start = float(t)
            self._last_time, self._last_pose = float(t), pose
        while (exposure := self._start + self._frame / self.rate_hz) <= t + TIME_TOLERANCE:
            self._pending.append((exposure, self._noisy(self._pose_at(exposure, t, pose))))
            self._frame += 1
        self._last_time, self._last_pose = float(t), pose
        due: list[tuple[float, NDArray[np.float64]]] = []
        while self._pending and self._pending[0][0] + self.latency <= t + TIME_TOLERANCE:
            due.append(self._pending.popleft())
        return due

    def _pose_at(self, exposure: float, t: float, pose: NDArray) -> NDArray[np.float64]:
        """True pose at `exposure`, between the last observation and this one (at `t`)."""
        span = t - self._last_time
        share = 1.0 if span <= 0.0 else min(max((exposure - self._last_time) / span, 0.0), 1.0)
        last = self._last_pose
        turn = wrap_scalar(float(pose[2] - last[2]))
        return np.array(
            [
                last[0] + share * (pose[0] - last[0]),
                last[1] + share * (pose[1] - last[1]),
                wrap_scalar(float(last[2]) + share * turn),
            ]
        )

    def _noisy(self, pose: NDArray) -> NDArray[np.float64]:
        noisy = pose + self._sigma * self._rng.standard_normal(3)
        noisy[2] = wrap_scalar(float(noisy[2]))
        return noisy
