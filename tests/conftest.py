"""Fixtures shared by every test folder."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness import RosGraph, ros_graph


@pytest.fixture
def rosgraph() -> Iterator[RosGraph]:
    """Real executables over real DDS in a ROS domain of their own; every process ends afterwards."""
    yield from ros_graph()
