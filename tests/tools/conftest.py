"""Fixtures of the tools' tests: `fadm` in a ROS domain of its own, with or without a running sim graph."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tools.cli import Fadm

# The sim graph runs this many times faster than real time, so that goals come quickly
# without the sim taking a whole core as it does unpaced.
REAL_TIME_FACTOR = 5


def _closed(tool: Fadm) -> None:
    tool.close()
    assert not tool.leftovers(), "processes left running"


@pytest.fixture
def fadm() -> Iterator[Fadm]:
    """`fadm` commands in an empty ROS domain."""
    tool = Fadm()
    try:
        yield tool
    finally:
        _closed(tool)


@pytest.fixture(scope="module")
def sim_graph() -> Iterator[Fadm]:
    """`fadm bringup sim` running, the controller holding the object where the sim put it."""
    tool = Fadm()
    try:
        bringup = tool.start("bringup", "sim", "--set", f"sim:real_time_factor={REAL_TIME_FACTOR}")
        bringup.wait_for("holding the object where it is", 60.0)
        yield tool
    finally:
        _closed(tool)
