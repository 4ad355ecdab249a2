"""`fadm`: the operator's command line (bring-up, goals, tours, recording, plots, health).

Thin and compatible with the standard tools of a full ROS 2 install: `fadm bringup` starts
what the launch files in `launch/` start, `fadm goal` publishes what RViz's "2D Goal Pose" or
`ros2 topic pub` would, `fadm record` writes a rosbag2 MCAP folder that `ros2 bag` reads.
Every command exits 0 on success and with one of the statuses below otherwise.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from rclpy.qos import QoSProfile, ReliabilityPolicy

from fadm_core.probe import Probe

EXIT_OK = 0
EXIT_FAILED = 1  # timed out, or a node died
EXIT_USAGE = 2  # bad arguments, a missing or invalid file, an unknown parameter
EXIT_NO_GRAPH = 3  # no controller running, nothing heard
EXIT_REJECTED = 4  # the controller refused the goal

# Best effort: it matches any publisher of /diagnostics.
DIAGNOSTICS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)


class ToolError(Exception):
    """A failure to report in one line, with the exit status it ends the command with."""

    def __init__(self, message: str, status: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.status = status


def domain_id() -> int:
    """The ROS domain of this shell ($ROS_DOMAIN_ID, 0 when unset), as every ROS 2 tool uses it."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    if not text.isdigit():
        raise ToolError(f"ROS_DOMAIN_ID must be a number, got {text!r}")
    return int(text)


@contextmanager
def probe(name: str) -> Iterator[Probe]:
    """An observer node in this shell's ROS domain, spun in a background thread, closed afterwards."""
    node = Probe(domain_id(), name=f"{name}_{os.getpid()}")
    try:
        yield node
    finally:
        node.close()
