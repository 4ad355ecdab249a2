"""Which tests keep pace with the wall clock, and how pytest-xdist hands them out.

A paced test (hardware in the loop, a graph paced to real time, a timeout to be met) fails when
the machine cannot keep its pace; an unpaced one only takes longer. With `-n N`, xdist's
loadscope hands a whole scope (a module, or a class) to whichever worker asks next. Here the
first `PACED_WORKERS` workers take any scope, the paced first (the collection order), and the
workers beyond them only unpaced scopes: the extra workers use the CPU the paced tests leave idle
while they wait, and the paced tests never run more than `PACED_WORKERS` at a time, as they
would with `-n PACED_WORKERS`.

A scope is paced unless its module is in `UNPACED`; `check_unpaced` holds that list to the
markers: a test there that starts a graph (`graph`) must be marked `unpaced`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
from xdist.scheduler import LoadScopeScheduling

PACED_WORKERS = 2
# Modules without a test that keeps pace with the wall clock (tests/ relative).
UNPACED = (
    "control/test_config.py",
    "control/test_controller.py",
    "control/test_experiment_poses.py",
    "control/test_given_parameters.py",
    "control/test_graph_count.py",
    "control/test_law.py",
    "control/test_messages.py",
    "control/test_pose_filter.py",
    "control/test_schema.py",
    "control/test_se2.py",
    "control/test_wire.py",
    "conveyor/test_conveyor_control.py",
    "conveyor/test_conveyor_physics.py",
    "conveyor/test_multi_controller.py",
    "conveyor/test_runner.py",
    "conveyor/test_traffic.py",
    "drivers/test_board.py",
    "drivers/test_bus_master.py",
    "drivers/test_fuzz.py",
    "drivers/test_protocol.py",
    "dxl/test_dxl_profiles.py",
    "dxl/test_dxl_protocol.py",
    "dxl/test_dxl_sdk.py",
    "loop/test_closed_loop.py",
    "loop/test_vision_loop.py",
    "sim/",
    "vision/",
    "test_layout.py",
)


def is_paced(nodeid: str) -> bool:
    """Whether the test or scope `nodeid` ("tests/…/test_x.py::…") may keep pace with the wall clock."""
    path = nodeid.split("::", 1)[0].removeprefix("tests/")
    return not path.startswith(UNPACED)


def check_unpaced(items: Sequence[pytest.Item]) -> None:
    """A test that starts a graph in a module listed as unpaced must be marked so."""
    wrong = [
        item.nodeid
        for item in items
        if not is_paced(item.nodeid)
        and item.get_closest_marker("graph")
        and not item.get_closest_marker("unpaced")
    ]
    if wrong:
        raise pytest.UsageError(
            "tests in tests/pacing.py's UNPACED modules start graphs but are not marked unpaced: "
            + ", ".join(wrong)
        )


class PacedScopeScheduling(LoadScopeScheduling):
    """loadscope, where the workers beyond the first `PACED_WORKERS` take only unpaced scopes;
    one with none left to take ends once its own are done."""

    def _assign_work_unit(self, node: Any) -> None:
        if int(node.gateway.id.removeprefix("gw")) >= PACED_WORKERS:
            scope = next((s for s in self.workqueue if not is_paced(s)), None)
            if scope is None:
                node.shutdown()
                return
            self.workqueue.move_to_end(scope, last=False)
        super()._assign_work_unit(node)
