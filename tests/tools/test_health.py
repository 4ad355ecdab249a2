"""`fadm health` for real: one line per node of a running graph with its level, reason, pose age and
tracking error; the live view redraws until stopped; nothing heard is exit status 3."""

from __future__ import annotations

import re
import signal

import pytest

from tools.cli import Fadm

pytestmark = pytest.mark.graph


def test_once_lists_every_node_with_level_reason_pose_age_and_error(sim_graph: Fadm) -> None:
    result = sim_graph.run("health", "--once")
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["NAME", "LEVEL", "HEARD", "STATUS"]
    rows = {line.split()[0]: line for line in lines[1:]}
    assert set(rows) == {"controller", "sim"}, result.stdout
    assert re.search(r"^sim +OK +\d+\.\d s ago +running$", rows["sim"])
    assert re.search(
        r"^controller +OK +\d+\.\d s ago +holding the object where it is \(no goal yet\) +"
        r"pose age 0\.0\d\d s +error \d+\.\d\d mm, \d+\.\d\d deg$",
        rows["controller"],
    ), rows["controller"]


def test_live_view_redraws_until_interrupted(sim_graph: Fadm) -> None:
    view = sim_graph.start("health")
    view.wait_for("controller ", 20.0)
    view.wait_for("sim ", 20.0)
    view.wait_for("NAME", 20.0, count=3)
    view.signal(signal.SIGINT)
    assert view.finish() == 0


def test_nothing_heard_exits_3(fadm: Fadm) -> None:
    result = fadm.run("health", "--once", "--timeout", "1")
    assert result.returncode == 3
    assert f"nothing heard on /diagnostics within 1 s in ROS domain {fadm.domain_id}" in result.stderr
