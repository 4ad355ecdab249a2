"""Hardware in the loop: controller -> serial_driver(s) -> pty -> board_emulator(s) -> sim with
`actuators: external` -> controller, every executable a process, in wall time.

Tolerances are the simulator tests' (the paper's experiment with the default camera noise within
2 mm, 2 mm, 0.01 rad). 20 s of wall time suffice: the runs settle in 16 to 17 s, as in simulation.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped

from fadm_control.graph import NodeSpec
from fadm_control.messages import pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_control.node_runtime import GOAL_QOS, LATCHED_QOS
from fadm_drivers.hil import hardware
from fadm_sim.experiment import PAPER_GOAL, PAPER_START, Result, run_experiment

from .rig import CODEC, DRIVER, JITTER, Rig, stop_time
from harness import RosGraph

pytestmark = pytest.mark.graph

DURATION = 20.0  # s of wall time


def assert_converged(result: Result) -> None:
    ex, ey, eyaw = result.final_error
    assert ex <= 0.002 and ey <= 0.002 and eyaw <= 0.01, (
        f"final error ({ex:.2e} m, {ey:.2e} m, {eyaw:.2e} rad), final pose {result.final_pose}"
    )
    assert result.settling_time is not None
    assert result.mode == "HIL" and result.real_time_factor == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("law", ["object_centred", "paper"])
def test_paper_experiment_converges_hardware_in_the_loop(law: str, tmp_path: Path) -> None:
    result = run_experiment(PAPER_START, PAPER_GOAL, law, duration=DURATION, hardware=hardware(tmp_path))
    assert_converged(result)


def test_three_drivers_each_on_its_own_bus_still_converge(tmp_path: Path) -> None:
    result = run_experiment(PAPER_START, PAPER_GOAL, duration=DURATION, hardware=hardware(tmp_path, buses=3))
    assert_converged(result)


def test_killing_the_controller_stops_every_wheel_within_the_command_timeout(
    rosgraph: RosGraph, tmp_path: Path
) -> None:
    rig = Rig(rosgraph, hardware(tmp_path))
    accepted = rosgraph.probe.subscribe(PoseStamped, "controller/goal", LATCHED_QOS)
    goal = rosgraph.probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
    rosgraph.graph.start(NodeSpec("fadm_sim", "sim", {"actuators": "external"}))
    controller = rosgraph.graph.start(NodeSpec("fadm_control", "controller"))

    def goal_accepted() -> bool:
        goal.publish(pose_to_msg(PAPER_GOAL, seconds_to_stamp(0.0)))
        time.sleep(0.05)
        return accepted.last() is not None

    rosgraph.wait(goal_accepted, 30, "the controller to accept the goal")
    rosgraph.wait(
        lambda: float(np.nanmax(np.abs(rig.latest()[1]))) > 2.0, 20, "the wheels driving the object"
    )
    killed = time.time()
    controller.signal(signal.SIGKILL)  # no last stop command: the driver's staleness check must act
    controller.process.wait(timeout=10)
    del rosgraph.graph.nodes["controller"]  # dead on purpose: graph.wait must not take it for a failure
    rig.wait(lambda: rig.stopped_at(killed) is not None, 5, "every wheel stopped after the controller died")
    stopped = rig.stopped_at(killed)
    assert stopped is not None
    peak = max(
        float(np.max(np.abs(CODEC.unpack(msg)[3][CODEC.unpack(msg)[4]])))
        for msg in rig.states.snapshot()
        if killed <= stamp_to_seconds(msg.header.stamp) <= stopped
    )
    # Stale after command_timeout, then a stop at the acceleration limit.
    assert stopped - killed <= DRIVER.command_timeout + stop_time(peak) + JITTER, (
        f"stopped {stopped - killed:.3f} s after the kill, from {peak:.2f} rad/s"
    )
