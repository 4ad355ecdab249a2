"""`fadm goal` and `fadm tour` against a running sim graph: goals are reached (the true object is
there), progress is shown, rejections, timeouts and a missing controller end with their own
exit status; tour files are checked."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import PoseStamped

from fadm_control.tools.goals import ACCEPT_TIMEOUT
from fadm_core.config import ControllerConfig, node_defaults
from fadm_core.law import pose_error
from fadm_core.messages import pose_from_msg
from fadm_core.node_runtime import STREAM_SUBSCRIBE_QOS
from fadm_core.probe import Probe
from tools.cli import Fadm

pytestmark = pytest.mark.graph

CONFIG = ControllerConfig.from_params(node_defaults("controller"))


def true_pose(fadm: Fadm) -> tuple[float, float, float]:
    probe = Probe(fadm.domain_id, "truth")
    try:
        truth = probe.subscribe(PoseStamped, "ground_truth/object_pose", STREAM_SUBSCRIBE_QOS)
        deadline = time.monotonic() + 10.0
        while truth.last() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        return pose_from_msg(truth.last())
    finally:
        probe.close()


def assert_at(fadm: Fadm, goal: tuple[float, float, float]) -> None:
    """The true object is at `goal`, within the tolerance and the camera noise."""
    ex, ey, eyaw = pose_error(true_pose(fadm), goal)
    assert math.hypot(ex, ey) < 2 * CONFIG.goal_tolerance_xy
    assert abs(eyaw) < 2 * CONFIG.goal_tolerance_yaw


def test_goal_wait_reaches_it_showing_progress(sim_graph: Fadm) -> None:
    # Across the table from where the sim puts the object (0.4, -0.4, 2.6): seconds of wall time
    # at the fixture's pace, so that progress lines (one a second) come before the goal is
    # reached. A goal next to the start was reached within the first second, before any.
    result = sim_graph.run("goal", "-0.3", "0.3", "0.5", "--wait", "--timeout", "60")
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert f"goal (-0.3 m, 0.3 m, {math.degrees(0.5):g} deg): accepted as (-0.3000, 0.3000, 0.5000)" in out
    assert "distance " in out and " deg to go" in out
    assert "reached in " in out
    assert_at(sim_graph, (-0.3, 0.3, 0.5))


def test_goal_in_degrees_and_without_wait(sim_graph: Fadm) -> None:
    result = sim_graph.run("goal", "0.3", "-0.3", "150", "--degrees")
    assert result.returncode == 0, result.stderr
    assert f"accepted as (0.3000, -0.3000, {math.radians(150):.4f})" in result.stdout
    assert "reached" not in result.stdout


def test_goal_in_another_frame_is_rejected_exit_4_with_the_controller_s_reason(sim_graph: Fadm) -> None:
    begin = time.monotonic()
    result = sim_graph.run("goal", "0.0", "0.0", "0.0", "--frame", "map", "--wait")
    took = time.monotonic() - begin
    assert result.returncode == 4, result.stdout + result.stderr
    assert "rejected by the controller: frame 'map' is not 'table'" in result.stderr
    assert "accepted" not in result.stdout
    # Told by the controller's diagnostics, not by waiting out the acceptance.
    assert took < ACCEPT_TIMEOUT, f"{took:.1f} s"


def test_goal_not_reached_in_time_exits_1(sim_graph: Fadm) -> None:
    result = sim_graph.run("goal", "-0.4", "0.4", "0.0", "--wait", "--timeout", "0.5")
    assert result.returncode == 1, result.stdout + result.stderr
    assert "not reached within 0.5 s" in result.stderr


def test_tour_reaches_every_goal_in_order(sim_graph: Fadm, tmp_path: Path) -> None:
    tour = tmp_path / "tour.yaml"
    tour.write_text(
        yaml.safe_dump(
            {
                "degrees": True,
                "timeout": 60,
                "goals": [
                    {"name": "pick", "x": 0.3, "y": -0.25, "yaw": 140},
                    {"name": "place", "x": 0.25, "y": -0.25, "yaw": 150, "timeout": 60},
                ],
            }
        )
    )
    result = sim_graph.run("tour", str(tour), timeout=150)
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert out.index("goal pick") < out.index("goal pick (0.3 m, -0.25 m, 140 deg): reached")
    assert out.index("goal pick (0.3 m, -0.25 m, 140 deg): reached") < out.index("goal place")
    assert "goal place (0.25 m, -0.25 m, 150 deg): reached" in out
    assert "every goal reached" in out
    assert_at(sim_graph, (0.25, -0.25, math.radians(150)))


def test_tour_stops_at_a_goal_off_the_table(sim_graph: Fadm, tmp_path: Path) -> None:
    tour = tmp_path / "tour.yaml"
    tour.write_text(
        "goals:\n  - {name: near, x: 0.25, y: -0.25, yaw: 2.6}\n  - {name: far, x: 5, y: 0, yaw: 0}\n"
    )
    result = sim_graph.run("tour", str(tour))
    assert result.returncode == 4, result.stdout + result.stderr
    assert "goal near" in result.stdout and "far" in result.stderr
    assert "rejected by the controller: goal (5, 0) m is outside the table" in result.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "tour file not found"),
        ("goals: [", "not valid YAML"),
        ("goals: []", "expected a mapping with a non-empty list 'goals'"),
        ("goals:\n  - {x: 0, y: 0}", "goal 1: 'yaw' must be a number, got None"),
        ("goals:\n  - {x: 0, y: 0, yaw: 0, speed: 2}", "goal 1: unknown keys ['speed']"),
        ("degrees: 1\ngoals:\n  - {x: 0, y: 0, yaw: 0}", "'degrees' must be true or false"),
        ("dwel: 1\ngoals:\n  - {x: 0, y: 0, yaw: 0}", "unknown keys ['dwel']"),
    ],
)
def test_bad_tour_files_are_refused(fadm: Fadm, tmp_path: Path, text: str | None, message: str) -> None:
    tour = tmp_path / "tour.yaml"
    if text is not None:
        tour.write_text(text)
    result = fadm.run("tour", str(tour))
    assert result.returncode == 2
    assert message in result.stderr


def test_no_controller_exits_3(fadm: Fadm) -> None:
    result = fadm.run("goal", "0", "0", "0", "--wait")
    assert result.returncode == 3
    assert f"no controller running in ROS domain {fadm.domain_id}" in result.stderr


def test_print_ros2_gives_the_equivalent_topic_pub_line(fadm: Fadm) -> None:
    result = fadm.run("goal", "0.1", "-0.05", "90", "--degrees", "--print-ros2")
    assert result.returncode == 0
    command, message = result.stdout.strip().split(' "', 1)
    assert command == "ros2 topic pub --once --keep-alive 3 goal_pose geometry_msgs/msg/PoseStamped"
    fields = yaml.safe_load(message.rstrip('"'))
    assert fields["header"]["frame_id"] == "table"
    assert fields["pose"]["position"] == {"x": 0.1, "y": -0.05, "z": 0.0}
    q = fields["pose"]["orientation"]
    assert (q["x"], q["y"]) == (0.0, 0.0)
    assert (q["z"], q["w"]) == pytest.approx((math.sin(math.pi / 4), math.cos(math.pi / 4)))
