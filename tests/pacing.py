"""Which tests keep pace with the wall clock, and how pytest-xdist hands them out.

A paced test (hardware in the loop, a graph paced to real time, a timeout to be met) fails when
the machine cannot keep its pace; an unpaced one only takes longer. With `-n N`, xdist's
loadscope hands a whole scope (a module, or a class) to whichever worker asks next. Here the
first `PACED_WORKERS` workers take the paced scopes first, then any, and the workers beyond them
only unpaced scopes: the extra workers use the CPU the paced tests leave idle
while they wait, and the paced tests never run more than `PACED_WORKERS` at a time, as they
would with `-n PACED_WORKERS`. The extra workers are niced, and with them the nodes they start:
whatever else they run yields the CPU to the paced tests.

Every worker leads a session of its own, as every node does (`fadm_core.graph`). Where the kernel
groups sessions for scheduling (autogroup), a worker, and the emulated boards in it, then get the
CPU as a node does, instead of sharing one group with whatever else the shell that ran `make test`
runs there. A worker still ends its tests when the main pytest process goes: execnet interrupts
them once it loses the connection.

A scope is paced unless `UNPACED` names it; `check_unpaced` holds that list to the markers: a
test there that starts a graph (`graph`) must be marked `unpaced`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import pytest
from xdist.scheduler import LoadScopeScheduling

from fadm_core.graph import set_niceness

PACED_WORKERS = 2
UNPACED_NICE = 10  # niceness of the workers beyond them, and so of the nodes they start
# The scopes without a test that keeps pace with the wall clock, by folder ("sim/"), module (all its
# scopes) or a module's functions outside its classes ("x.py::"), relative to tests/.
UNPACED = (
    "control/test_config.py",
    "control/test_controller.py",
    "control/test_domains.py",
    "control/test_experiment_poses.py",
    "control/test_given_parameters.py",
    "control/test_graph_count.py",
    "control/test_law.py",
    "control/test_messages.py",
    "control/test_node_runtime.py",
    "control/test_pose_filter.py",
    "control/test_schema.py",
    "control/test_se2.py",
    "control/test_wire.py",
    "conveyor/test_conveyor_control.py",
    "conveyor/test_conveyor_physics.py",
    "conveyor/test_multi_controller.py",
    "conveyor/test_physics_shards.py",
    "conveyor/test_runner.py",
    "conveyor/test_traffic.py",
    "drivers/test_board.py",
    "drivers/test_bus_master.py",
    "drivers/test_fuzz.py",
    "drivers/test_protocol.py",
    "dxl/test_dxl_profiles.py",
    "dxl/test_dxl_protocol.py",
    "dxl/test_dxl_sdk.py",
    "faults/test_bad_config.py::",
    "loop/test_closed_loop.py",
    "loop/test_vision_loop.py",
    "sim/",
    "vision/",
    "test_layout.py",
    "test_pacing.py",
    "test_cpu_report.py",
    "test_env.py",
    "test_shm_zombies.py",
)


def takes_only_unpaced(worker: str) -> bool:
    """Whether xdist worker `worker` ("gw3") is one of those beyond the first `PACED_WORKERS`."""
    return int(worker.removeprefix("gw")) >= PACED_WORKERS


def lead_own_session(worker: str) -> None:
    """Make xdist worker `worker` the leader of a new session, niced by `UNPACED_NICE` if it takes
    only unpaced scopes, its session's scheduling group too, as a node's (`fadm_core.graph`)."""
    os.setsid()
    set_niceness(os.getpid(), UNPACED_NICE if takes_only_unpaced(worker) else 0)


def scope_of(nodeid: str) -> str:
    """The scope of a test, as loadscope groups them: its module, or its class."""
    return nodeid.rsplit("::", 1)[0]


def _names(entry: str, scope: str) -> bool:
    if entry.endswith("/"):
        return scope.startswith(entry)
    if entry.endswith("::"):
        return scope == entry.removesuffix("::")
    return scope.split("::", 1)[0] == entry


def is_paced(scope: str) -> bool:
    """Whether the tests of `scope` ("tests/…/test_x.py", or "…::Class") may keep pace with the wall clock."""
    return not any(_names(entry, scope.removeprefix("tests/")) for entry in UNPACED)


def check_unpaced(items: Sequence[pytest.Item]) -> None:
    """A test that starts a graph in a scope listed as unpaced must be marked so."""
    wrong = [
        item.nodeid
        for item in items
        if not is_paced(scope_of(item.nodeid))
        and item.get_closest_marker("graph")
        and not item.get_closest_marker("unpaced")
    ]
    if wrong:
        raise pytest.UsageError(
            "tests in tests/pacing.py's UNPACED modules start graphs but are not marked unpaced: "
            + ", ".join(wrong)
        )


class PacedScopeScheduling(LoadScopeScheduling):
    """loadscope, where the first `PACED_WORKERS` workers take the paced scopes before the others
    and the workers beyond them only unpaced scopes; one with none left to take ends once its
    own are done."""

    def _assign_work_unit(self, node: Any) -> None:
        only_unpaced = takes_only_unpaced(node.gateway.id)
        scope = next((s for s in self.workqueue if is_paced(s) != only_unpaced), None)
        if scope is None and only_unpaced:
            if not node.shutting_down:
                node.shutdown()
            return
        if scope is not None:
            self.workqueue.move_to_end(scope, last=False)
        super()._assign_work_unit(node)
