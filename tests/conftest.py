"""Fixtures shared by every test folder."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import cpu_report
import pacing
import shm_zombies
from harness import RosGraph, ros_graph

# SIGTERM (a CI job cancelled, `timeout`) ends a test run as Ctrl-C does: the tests' `finally`
# blocks and fixtures still end every process they started, instead of leaving graphs running.
signal.signal(signal.SIGTERM, signal.default_int_handler)
# A run started in the background (`make test &`, some CI runners) has SIGINT ignored, and every
# node it starts would inherit that: a node then ignores the SIGINT that ends it until its own
# handler is in place, and a stop that comes before waits for the SIGKILL. The nodes meet SIGINT
# as a terminal gives it.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if "PYTEST_XDIST_WORKER" in os.environ:
    pacing.lead_own_session(os.environ["PYTEST_XDIST_WORKER"])

# The folders by the length of their longest modules, longest first (with `--no-loadscope-reorder`,
# xdist hands out modules in this order, tests/pacing.py the paced and the unpaced ones each in
# it): a long module started last would run alone at the end.
LONGEST_FIRST = ("hil", "ros2cli", "loop", "faults", "tools", "conveyor", "dxl", "sim", "control", "drivers")
TESTS = Path(__file__).parent


def pytest_addoption(parser: pytest.Parser) -> None:
    cpu_report.add_option(parser)


def pytest_configure(config: pytest.Config) -> None:
    cpu_report.configure(config)


def pytest_sessionfinish(session: pytest.Session) -> None:
    # Once, in the main process, when every worker and the nodes it started have ended: the
    # shared memory of the processes killed on the way (tests/shm_zombies.py).
    if not hasattr(session.config, "workerinput"):
        shm_zombies.remove_zombies()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        folder = item.path.relative_to(TESTS).parts[0]
        return LONGEST_FIRST.index(folder) if folder in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)
    pacing.check_unpaced(items)


@pytest.hookimpl(optionalhook=True)  # a hook of pytest-xdist: not there under `-p no:xdist`
def pytest_xdist_make_scheduler(config: pytest.Config, log: Any) -> Any:
    """With more workers than `pacing.PACED_WORKERS`, those beyond take only the scopes that keep
    no pace with the wall clock (tests/pacing.py); else xdist's own loadscope, in the collection's
    order."""
    workers = config.getoption("numprocesses")
    if (
        config.getoption("dist") == "loadscope"
        and isinstance(workers, int)
        and workers > pacing.PACED_WORKERS
    ):
        return pacing.PacedScopeScheduling(config, log)
    return None


@pytest.fixture
def rosgraph() -> Iterator[RosGraph]:
    """Real executables over real DDS in a ROS domain of their own; every process ends afterwards."""
    yield from ros_graph()
