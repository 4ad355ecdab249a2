"""The RViz view: the MarkerArrays' geometry against the arrays they come from, the nodes' markers
against what they command and simulate, and the RViz config that shows them."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from fadm_core.config import SharedConfig, node_defaults
from fadm_core.markers import (
    ARROW_TIME,
    CELL_MARKERS_MAX,
    HEAD_ANGLE,
    HEAD_FRACTION,
    body,
    cells,
    contacts,
    controller_view,
    sim_view,
)
from fadm_core.messages import JointCodec, pose_from_msg, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, STREAM_PUBLISH_QOS, STREAM_SUBSCRIBE_QOS
from fadm_sim.contact import ContactModel

from harness import RosGraph

SHARED = SharedConfig.from_params(node_defaults("sim"))
N = SHARED.layout.count
CENTRES = np.column_stack([SHARED.layout.x, SHARED.layout.y])
RVIZ = Path(__file__).resolve().parents[2] / "fadm_control" / "rviz" / "fadm.rviz"


def xy(marker: Marker) -> np.ndarray:
    return np.array([[p.x, p.y] for p in marker.points]).reshape(-1, 2)


def by_ns(array: MarkerArray) -> dict[str, Marker]:
    markers = {m.ns: m for m in array.markers}
    assert len(markers) == len(array.markers), "one marker per namespace"
    return markers


def rotate(vectors: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return vectors @ np.array([[c, s], [-s, c]])


def check_cells(markers: dict[str, Marker], ns: str, direction: np.ndarray, rim_speed: np.ndarray) -> None:
    """Wheels along `direction`, one wheel diameter long; arrows from the centres, as long as the rim
    travels in ARROW_TIME, pointing along the rim's motion, with both head strokes."""
    wheels, speeds = xy(markers[f"{ns}/wheels"]), xy(markers[f"{ns}/speeds"])
    assert (
        markers[f"{ns}/wheels"].type == Marker.LINE_LIST and markers[f"{ns}/speeds"].type == Marker.LINE_LIST
    )
    unit = np.column_stack([np.cos(direction), np.sin(direction)])
    np.testing.assert_allclose((wheels[0::2] + wheels[1::2]) / 2, CENTRES, atol=1e-12)
    np.testing.assert_allclose(wheels[1::2] - wheels[0::2], 2 * SHARED.wheel_radius * unit, atol=1e-12)
    shafts, left, right = speeds[: 2 * N], speeds[2 * N : 4 * N], speeds[4 * N :]
    np.testing.assert_allclose(shafts[0::2], CENTRES, atol=1e-12)
    vector = shafts[1::2] - shafts[0::2]
    np.testing.assert_allclose(vector, (ARROW_TIME * rim_speed)[:, None] * unit, atol=1e-12)
    for strokes, angle in ((left, HEAD_ANGLE), (right, -HEAD_ANGLE)):
        np.testing.assert_allclose(strokes[0::2], shafts[1::2], atol=1e-12)
        np.testing.assert_allclose(
            strokes[1::2] - strokes[0::2], HEAD_FRACTION * rotate(-vector, angle), atol=1e-12
        )


def outline_pose(marker: Marker) -> tuple[float, float, float]:
    """(x, y, yaw) of a posed outline of the default object: its vertices' mean and its first edge."""
    ring = xy(marker)
    assert np.allclose(ring[0], ring[-1]), "the outline is closed"
    corners = ring[:-1]
    centre = corners.mean(axis=0)
    local = SHARED.object.vertices
    edge, local_edge = corners[1] - corners[0], local[1] - local[0]
    yaw = math.atan2(edge[1], edge[0]) - math.atan2(local_edge[1], local_edge[0])
    return float(centre[0]), float(centre[1]), math.remainder(yaw, 2 * math.pi)


def check_body(markers: dict[str, Marker], ns: str, pose: tuple[float, float, float]) -> None:
    """Outline = the object's vertices rotated by yaw and moved to (x, y); heading along yaw."""
    ring = xy(markers[f"{ns}/outline"])
    want = rotate(SHARED.object.vertices, pose[2]) + np.array(pose[:2])
    np.testing.assert_allclose(ring, np.vstack([want, want[:1]]), atol=1e-9)
    heading = xy(markers[f"{ns}/heading"])
    assert markers[f"{ns}/heading"].type == Marker.ARROW
    np.testing.assert_allclose(heading[0], pose[:2], atol=1e-12)
    step = heading[1] - heading[0]
    assert math.atan2(step[1], step[0]) == pytest.approx(math.remainder(pose[2], 2 * math.pi), abs=1e-9)
    assert np.hypot(*step) == pytest.approx(0.5 * np.ptp(SHARED.object.vertices[:, 0]))


def test_cell_markers_follow_steer_and_speed() -> None:
    rng = np.random.default_rng(3)
    direction = rng.uniform(-math.pi, math.pi, N)
    speed = rng.uniform(-0.3, 0.3, N)
    speed[0] = 0.0
    check_cells(
        by_ns(MarkerArray(markers=cells("t", SHARED, direction, speed, Marker().color))),
        "t",
        direction,
        speed,
    )


def test_a_large_table_shows_every_kth_cell() -> None:
    large = SharedConfig.from_params(
        {**node_defaults("sim"), "grid.rows": 40, "grid.cols": 40, "grid.spacing": 0.05, "wheel_radius": 0.02}
    )
    count = large.layout.count
    k = math.ceil(count / CELL_MARKERS_MAX)
    direction, speed = np.linspace(-3.0, 3.0, count), np.linspace(-0.2, 0.2, count)
    markers = by_ns(MarkerArray(markers=cells("t", large, direction, speed, Marker().color)))
    wheels = xy(markers["t/wheels"])
    centres = np.column_stack([large.layout.x, large.layout.y])[::k]
    assert len(centres) <= CELL_MARKERS_MAX < count
    np.testing.assert_allclose((wheels[0::2] + wheels[1::2]) / 2, centres, atol=1e-12)
    shafts = xy(markers["t/speeds"])[: 2 * len(centres)]
    np.testing.assert_allclose(np.hypot(*(shafts[1::2] - shafts[0::2]).T), ARROW_TIME * np.abs(speed[::k]))
    touching = np.arange(count) % 2 == 0
    np.testing.assert_allclose(xy(contacts("sim", large, touching)), centres[touching[::k]])


def test_body_markers_follow_the_pose_and_vanish_without_one() -> None:
    pose = (0.3, -0.2, 2.9)
    check_body(by_ns(MarkerArray(markers=body("o", SHARED.object.vertices, pose, Marker().color))), "o", pose)
    gone = body("o", SHARED.object.vertices, None, Marker().color)
    assert {(m.ns, m.id, m.action) for m in gone} == {
        ("o/outline", 0, Marker.DELETE),
        ("o/heading", 0, Marker.DELETE),
    }


def test_contacts_mark_the_touching_cells() -> None:
    touching = np.zeros(N, dtype=bool)
    touching[[0, 4, 5]] = True
    marker = contacts("sim", SHARED, touching)
    assert marker.type == Marker.SPHERE_LIST
    np.testing.assert_allclose(xy(marker), CENTRES[[0, 4, 5]])


def test_views_are_stamped_in_frame_table_with_the_namespaces_of_the_rviz_config() -> None:
    stamp = seconds_to_stamp(12.5)
    zeros = np.zeros(N)
    ctrl = controller_view(stamp, SHARED, zeros, zeros, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
    sim = sim_view(stamp, SHARED, np.zeros(3), np.ones(N, dtype=bool), (zeros, zeros))
    names = set()
    for array in (ctrl, sim):
        for marker in array.markers:
            assert marker.header.frame_id == "table" and marker.header.stamp == stamp
            names.add(marker.ns)
    config = yaml.safe_load(RVIZ.read_text())
    manager = config["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "table"
    (display,) = [d for d in manager["Displays"] if d["Class"] == "rviz_default_plugins/MarkerArray"]
    assert display["Topic"]["Value"] == "markers" and set(display["Namespaces"]) == names
    (goal_tool,) = [t for t in manager["Tools"] if t["Class"] == "rviz_default_plugins/SetGoal"]
    assert goal_tool["Topic"]["Value"] == "goal_pose"
    assert goal_tool["Topic"]["Reliability Policy"] == "Reliable"


@pytest.mark.graph
def test_controller_markers_show_its_commands_pose_and_goal(rosgraph: RosGraph) -> None:
    probe = rosgraph.probe
    markers = probe.subscribe(MarkerArray, "markers", 10)
    commands = probe.subscribe(JointState, "cell_commands", STREAM_SUBSCRIBE_QOS)
    pose_pub = probe.publisher(PoseStamped, "object_pose", STREAM_PUBLISH_QOS)
    goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
    rosgraph.start("fadm_control", "controller")
    rosgraph.wait_for_subscribers(goal_pub)
    goal, pose = (0.05, -0.1, 0.3), (0.2, 0.1, -0.4)
    goal_pub.publish(pose_to_msg(goal, seconds_to_stamp(0.0)))
    # The same pose again and again: every command is the same, and so are the markers.
    steady = time.monotonic() + 1.0
    deadline = steady + 20.0
    while True:
        pose_pub.publish(pose_to_msg(pose, seconds_to_stamp(time.time())))
        fresh = [a for a in markers.snapshot()[-3:] if "controller/goal/outline" in by_ns(a)]
        if time.monotonic() > steady and fresh and commands.last() is not None:
            shown = by_ns(fresh[-1])
            steer, _, _, wheel_rate, _ = JointCodec(N).unpack(commands.last())
            break
        assert time.monotonic() < deadline, "no markers with the goal"
        time.sleep(0.02)
    assert np.any(wheel_rate != 0.0)
    check_cells(shown, "controller/commands", steer, wheel_rate * SHARED.wheel_radius)
    check_body(shown, "controller/pose", pose)
    check_body(shown, "controller/goal", goal)


@pytest.mark.graph
def test_sim_markers_show_its_wheels_object_and_contacts(rosgraph: RosGraph) -> None:
    probe = rosgraph.probe
    markers = probe.subscribe(MarkerArray, "markers", 10)
    truth = probe.subscribe(PoseStamped, "ground_truth/object_pose", STREAM_SUBSCRIBE_QOS)
    commands = probe.publisher(JointState, "cell_commands", STREAM_PUBLISH_QOS)
    rosgraph.start("fadm_sim", "sim", lockstep=False, real_time_factor=1.0)
    rosgraph.wait_for_subscribers(commands)
    steer, wheel_rate = 0.3, 2.0
    codec = JointCodec(N)
    # The steering slews to 0.3 rad in 0.05 s and the wheels spin up in 0.03 s: steady after 1 s.
    steady = time.monotonic() + 1.0
    deadline = steady + 20.0
    steady_stamp = math.inf  # the sim's time (s) once commanded for 1 s
    while True:
        commands.publish(codec.commands(seconds_to_stamp(0.0), np.full(N, steer), np.full(N, wheel_rate)))
        time.sleep(0.02)
        times = np.array([stamp_to_seconds(m.header.stamp) for m in truth.snapshot()])
        if math.isinf(steady_stamp) and time.monotonic() > steady and times.size:
            steady_stamp = times[-1]
        views = [a for a in markers.snapshot()[-3:] if "sim/object/outline" in by_ns(a)]
        # A view from the steady state (not one sent before it), between two true poses.
        at = stamp_to_seconds(views[0].markers[0].header.stamp) if views else -1.0
        if at >= steady_stamp and times[0] <= at <= times[-1]:
            break
        assert time.monotonic() < deadline, "no sim markers"
    shown = by_ns(views[0])
    check_cells(shown, "sim/cells", np.full(N, steer), np.full(N, wheel_rate * SHARED.wheel_radius))
    # The outline is where the true pose was at the markers' stamp (the object moves meanwhile).
    poses = np.array([pose_from_msg(m) for m in truth.snapshot()])[: times.size]
    x, y, yaw = outline_pose(shown["sim/object/outline"])
    assert x == pytest.approx(np.interp(at, times, poses[:, 0]), abs=1e-3)
    assert y == pytest.approx(np.interp(at, times, poses[:, 1]), abs=1e-3)
    assert yaw == pytest.approx(np.interp(at, times, poses[:, 2]), abs=1e-3)
    check_body(shown, "sim/object", (x, y, yaw))
    touching = ContactModel(SHARED.layout, SHARED.object).touching((x, y, yaw))
    assert 0 < touching.sum() < N
    np.testing.assert_allclose(xy(shown["sim/contacts"]), CENTRES[touching])
