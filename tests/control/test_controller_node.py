"""The built `controller` executable over real DDS: commands follow the law, stale poses stop it,
bad goals and bad parameters are refused, sim time is honoured, and the process ends cleanly."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from fadm_core.config import ControllerConfig, node_defaults
from fadm_core.law import Gains, cell_velocities
from fadm_core.messages import JointCodec, pose_to_msg, seconds_to_stamp
from fadm_core.node_runtime import GOAL_QOS, LATCHED_QOS, STREAM_PUBLISH_QOS, STREAM_SUBSCRIBE_QOS

from harness import RosGraph

pytestmark = pytest.mark.graph

CONFIG = ControllerConfig.from_params(node_defaults("controller"))
LAYOUT = CONFIG.shared.layout
CODEC = JointCodec(LAYOUT.count)


class Bench:
    """The controller and a probe that plays camera and operator."""

    def __init__(self, rosgraph: RosGraph, sim_time_start: float | None = None, **overrides) -> None:
        self.g = rosgraph
        probe = rosgraph.probe
        self.pose_pub = probe.publisher(PoseStamped, "object_pose", STREAM_PUBLISH_QOS)
        self.goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
        self.clock_pub = probe.publisher(Clock, "/clock", 10)
        self.commands = probe.subscribe(JointState, "cell_commands", STREAM_SUBSCRIBE_QOS)
        self.reached = probe.subscribe(Bool, "controller/goal_reached", LATCHED_QOS)
        self.diagnostics = probe.subscribe(DiagnosticArray, "/diagnostics", 10)
        rosgraph.start("fadm_control", "controller", **overrides)
        rosgraph.wait_for_subscribers(self.pose_pub)
        rosgraph.wait_for_subscribers(self.goal_pub)
        if sim_time_start is None:
            rosgraph.wait(lambda: len(self.commands) > 0, 20, "a first command")
            return
        rosgraph.wait_for_subscribers(self.clock_pub)
        # Under sim time the command timer runs on /clock; tick it on, 1 ms at a time, until a
        # command comes. A clock that stood still would fire the timer once, on its jump to
        # `sim_time_start`, maybe before the probe's subscription has matched the publisher.
        self.sim_now = sim_time_start

        def ticked() -> bool:
            self.sim_now = round(self.sim_now + 0.001, 6)
            self.clock_pub.publish(Clock(clock=seconds_to_stamp(self.sim_now)))
            return len(self.commands) > 0

        rosgraph.wait(ticked, 20, "a first command on sim time")

    def send_goal(self, goal, frame: str = "table") -> None:
        msg = pose_to_msg(goal, seconds_to_stamp(0.0))
        msg.header.frame_id = frame
        self.goal_pub.publish(msg)

    def send_pose(self, pose, stamp: float) -> None:
        self.pose_pub.publish(pose_to_msg(pose, seconds_to_stamp(stamp)))

    def commands_after(self, condition, timeout: float = 10.0) -> JointState:
        """The first command from now on that satisfies `condition`."""
        seen = len(self.commands)
        found: list[JointState] = []

        def arrived() -> bool:
            found[:] = [m for m in self.commands.snapshot()[seen:] if condition(m)]
            return bool(found)

        self.g.wait(arrived, timeout, "a matching command")
        return found[0]

    def command_for(self, stamp: float, timeout: float = 10.0) -> JointState:
        """The first command carrying `stamp`."""
        wanted = seconds_to_stamp(stamp)
        found: list[JointState] = []

        def arrived() -> bool:
            found[:] = [m for m in self.commands.snapshot() if m.header.stamp == wanted]
            return bool(found)

        self.g.wait(arrived, timeout, f"a command stamped {stamp}")
        return found[0]


def velocities(msg: JointState) -> tuple[np.ndarray, np.ndarray]:
    steer, _, _, wheel_rate, present = CODEC.unpack(msg)
    assert present.all()
    rim = wheel_rate * CONFIG.shared.wheel_radius
    return rim * np.cos(steer), rim * np.sin(steer)


def assert_follows_law(
    msg: JointState, pose, goal, law: str = CONFIG.law, gains: Gains | None = None
) -> None:
    gains = gains or Gains(CONFIG.k1, CONFIG.k2, CONFIG.k3)
    want_x, want_y = cell_velocities(LAYOUT.x, LAYOUT.y, pose, goal, gains, law)
    got_x, got_y = velocities(msg)
    # Equal up to one common desaturation factor in (0, 1].
    scale = np.max(np.hypot(got_x, got_y)) / np.max(np.hypot(want_x, want_y))
    assert 0 < scale <= 1 + 1e-9
    assert np.max(np.abs(np.hypot(got_x, got_y))) <= CONFIG.max_wheel_speed * (1 + 1e-9)
    np.testing.assert_allclose(got_x, scale * want_x, atol=1e-9)
    np.testing.assert_allclose(got_y, scale * want_y, atol=1e-9)


def now() -> float:
    return time.time()


def test_commands_follow_the_law_and_carry_the_pose_stamp(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    assert bench.commands.last().name == LAYOUT.joint_names
    _, _, _, wheel_rate, _ = CODEC.unpack(bench.commands.last())
    assert np.all(wheel_rate == 0.0), "no pose yet: wheels must be stopped"
    assert bench.commands.last().header.stamp == seconds_to_stamp(0.0), "no pose yet: no pose stamp"
    goal = (0.05, -0.1, 0.3)
    bench.send_goal(goal)
    time.sleep(0.3)
    for pose in [(0.4, -0.4, 2.6), (0.1, 0.2, -3.0), (0.0, 0.0, 0.31)]:
        stamp = round(now(), 3)
        bench.send_pose(pose, stamp)
        msg = bench.command_for(stamp)
        assert_follows_law(msg, pose, goal)
        position = np.frombuffer(msg.position)
        velocity = np.frombuffer(msg.velocity)
        assert np.all(np.isnan(position[1::2])) and np.all(np.isnan(velocity[0::2]))
        assert np.all(np.isfinite(position[0::2])) and np.all(np.isfinite(velocity[1::2]))


def test_stale_pose_stops_every_wheel(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    bench.send_goal((0.0, 0.0, 0.0))
    time.sleep(0.3)
    stamp = round(now(), 3)
    bench.send_pose((0.3, 0.1, 0.5), stamp)
    moving = bench.command_for(stamp)
    assert np.any(CODEC.unpack(moving)[3] != 0.0)
    time.sleep(CONFIG.pose_timeout + 3.0 / CONFIG.rate_hz)
    latest = bench.commands.last()
    steer, _, _, wheel_rate, _ = CODEC.unpack(latest)
    assert latest.header.stamp == moving.header.stamp
    assert np.all(wheel_rate == 0.0)
    np.testing.assert_allclose(steer, CODEC.unpack(moving)[0], err_msg="steering must be held")


def test_bad_goals_are_rejected_and_the_previous_goal_stays(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    goal = (0.1, 0.1, 0.0)
    bench.send_goal(goal)
    time.sleep(0.3)
    bench.send_goal((0.0, 0.0, 1.0), frame="map")
    bench.send_goal((3.0, 0.0, 0.0))
    bench.send_goal((math.nan, 0.0, 0.0))
    time.sleep(0.3)
    stamp = round(now(), 3)
    pose = (-0.2, 0.3, 1.0)
    bench.send_pose(pose, stamp)
    assert_follows_law(bench.command_for(stamp), pose, goal)
    assert "goal rejected (1 so far)" in rosgraph.graph.output()

    def three_counted() -> bool:
        for array in bench.diagnostics.snapshot():
            for status in array.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == "controller" and values.get("rejected_goals") == "3":
                    return True
        return False

    rosgraph.wait(three_counted, 5, "diagnostics counting 3 rejected goals")


def test_non_finite_pose_stops_the_wheels(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    bench.send_goal((0.0, 0.0, 0.0))
    time.sleep(0.3)
    stamp = round(now(), 3)
    bench.send_pose((math.nan, 0.0, 0.0), stamp)
    msg = bench.command_for(stamp)
    wheel_rate = CODEC.unpack(msg)[3]
    assert np.all(wheel_rate == 0.0)


def _set_parameter(rosgraph: RosGraph, name: str, value: float) -> tuple[bool, str]:
    request = SetParameters.Request()
    request.parameters = [
        Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
    ]
    result = rosgraph.call(SetParameters, "/controller/set_parameters", request, idempotent=True).results[0]
    return result.successful, result.reason


def test_parameter_changes_are_validated(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    ok, reason = _set_parameter(rosgraph, "k1", -1.0)  # outside the descriptor's range: rclpy refuses it
    assert not ok and "Parameter k1 out of range" in reason, reason
    ok, reason = _set_parameter(rosgraph, "k1", 0.0)  # within [0, 100], refused by the validator
    assert not ok and "'k1' must be > 0" in reason, reason
    ok, reason = _set_parameter(rosgraph, "k1", 2.0)
    assert ok, reason
    bench.send_goal((0.0, 0.0, 0.0))
    time.sleep(0.3)
    stamp = round(now(), 3)
    pose = (0.05, 0.0, 0.0)
    bench.send_pose(pose, stamp)
    assert_follows_law(
        bench.command_for(stamp), pose, (0.0, 0.0, 0.0), gains=Gains(2.0, CONFIG.k2, CONFIG.k3)
    )


def test_runs_on_sim_time(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph, sim_time_start=100.0, use_sim_time=True)
    now = bench.sim_now
    bench.send_goal((0.0, 0.0, 0.0))
    time.sleep(0.3)
    bench.send_pose((0.0, 0.0, 0.0005), now)
    rosgraph.wait(lambda: bool(bench.reached.last() and bench.reached.last().data), 10, "goal reached")
    # Stamped at sim time ~100 s, this pose is ~57 years old by the wall clock: fresh only on sim time.
    bench.send_pose((0.2, 0.0, 0.0), now)
    moving = bench.commands_after(lambda m: bool(np.any(CODEC.unpack(m)[3] != 0.0)))
    assert moving.header.stamp == seconds_to_stamp(now)
    bench.clock_pub.publish(Clock(clock=seconds_to_stamp(now + CONFIG.pose_timeout + 0.1)))
    rosgraph.wait(
        lambda: bool(np.all(CODEC.unpack(bench.commands.last())[3] == 0.0)),
        10,
        "a stop once sim time moves on",
    )


def test_process_ends_on_sigint_with_a_stop_command(rosgraph: RosGraph) -> None:
    bench = Bench(rosgraph)
    bench.send_goal((0.0, 0.0, 0.0))
    time.sleep(0.3)
    bench.send_pose((0.3, 0.1, 0.5), round(now(), 3))
    rosgraph.wait(lambda: np.any(CODEC.unpack(bench.commands.last())[3] != 0.0), 10, "motion")
    statuses = rosgraph.graph.stop()
    assert statuses == {"controller": 0}
    # The controller has ended (a graph's wait would take that for a failure); its last message
    # may still be on its way to the probe.
    deadline = time.monotonic() + 5
    while not np.all(CODEC.unpack(bench.commands.last())[3] == 0.0):
        assert time.monotonic() < deadline, "no final stop command within 5 s of the controller's end"
        time.sleep(0.01)
