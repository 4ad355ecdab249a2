"""Vision in the loop: the sim renders camera frames, `marker_pose` finds the markers,
`pose_filter` compensates the latency, the controller steers: all real executables over DDS.

- The paper's experiment through images converges as through the sim's pose (2 mm, 0.01 rad).
- While the object is held at its goal, the steering moves at least 10 times less than with
  the sim's noisy pose (the default `pose_noise_xy`, `pose_noise_yaw`).
The frames are 1.2 MB: Fast DDS's shared-memory segment is enlarged (config/fastdds.xml, which
every isolated graph reads), as the docs tell a user to.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from fadm_control.experiment import PAPER_GOAL, PAPER_START, RECORD_QOS, run_experiment
from fadm_core.graph import NodeSpec
from fadm_core.messages import JointCodec, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, LATCHED_QOS
from fadm_core.se2 import wrap_angle

from harness import RosGraph

pytestmark = [pytest.mark.graph, pytest.mark.unpaced]

CAMERA_PATH = [NodeSpec("fadm_drivers", "marker_pose"), NodeSpec("fadm_control", "pose_filter")]
IMAGES = {"camera_images": True}
HOLD_POSE = (0.1, -0.05, 0.3)
HOLD_SECONDS = 4.0  # s of sim time recorded while holding


def test_the_paper_experiment_converges_through_images() -> None:
    result = run_experiment(
        PAPER_START,
        PAPER_GOAL,
        "object_centred",
        duration=30.0,
        sim_overrides=IMAGES,
        pose_source=CAMERA_PATH,
        until_settled=1.0,
    )
    ex, ey, eyaw = result.final_error
    assert ex <= 0.002 and ey <= 0.002 and eyaw <= 0.01, f"final error {result.final_error}"
    assert result.settling_time is not None


def steering_motion(camera_path: bool) -> tuple[float, int]:
    """rad/s of steering motion (the cells' measured steering angles), summed over the cells,
    while the object is held at its goal; and the number of target twists heard."""
    g = RosGraph()
    try:
        probe = g.probe
        commands = probe.record(JointState, "cell_commands", RECORD_QOS)
        states = probe.record(JointState, "cell_states", RECORD_QOS)
        twists = probe.record(TwistStamped, "controller/target_twist", RECORD_QOS)
        accepted = probe.subscribe(PoseStamped, "controller/goal", LATCHED_QOS)
        goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
        for spec in CAMERA_PATH if camera_path else []:
            g.start(spec.package, spec.executable, use_sim_time=True)
        g.start("fadm_control", "controller", use_sim_time=True)
        goal = pose_to_msg(HOLD_POSE, seconds_to_stamp(0.0))

        def goal_accepted() -> bool:
            goal_pub.publish(goal)
            time.sleep(0.05)
            return accepted.last() is not None

        g.wait(goal_accepted, 60.0, "the controller to take the goal")
        sim = {"initial_pose": list(HOLD_POSE), "start_paused": True, **(IMAGES if camera_path else {})}
        g.start("fadm_sim", "sim", **sim)
        pause = probe.node.create_client(SetBool, "sim/pause")
        g.wait(lambda: pause.wait_for_service(timeout_sec=0.1), 60.0, "the sim's pause service")
        pause.call_async(SetBool.Request(data=False))

        def held_long_enough() -> bool:
            last = commands.last()
            return last is not None and stamp_to_seconds(last.header.stamp) > 1.0 + HOLD_SECONDS

        g.wait(held_long_enough, 600.0, f"{HOLD_SECONDS} s of holding")
        codec = JointCodec(9)
        # After the first second: the filter and the steering have settled on the pose.
        held = [m for m in states.snapshot() if stamp_to_seconds(m.header.stamp) > 1.0]
        steer = np.array([codec.unpack(m)[0] for m in held])
        times = np.array([stamp_to_seconds(m.header.stamp) for m in held])
        motion = float(np.abs(wrap_angle(np.diff(steer, axis=0))).sum() / (times[-1] - times[0]))
        heard = len(twists)
        assert all(t.header.frame_id == "table" for t in twists.snapshot())
        return motion, heard
    finally:
        g.close()


def test_held_steering_moves_ten_times_less_through_images_than_with_the_noisy_pose() -> None:
    noisy, _ = steering_motion(camera_path=False)
    through_images, twists = steering_motion(camera_path=True)
    print(
        f"steering motion while held: noisy pose {noisy:.4f} rad/s, through images {through_images:.4f} rad/s"
    )
    assert twists > 0
    assert noisy > 0.0 and through_images <= noisy / 10.0, (noisy, through_images)
    assert math.isfinite(through_images)


def test_two_runs_through_images_are_the_same_bit_for_bit() -> None:
    runs = [
        run_experiment(
            PAPER_START,
            PAPER_GOAL,
            "object_centred",
            duration=3.0,
            sim_overrides=IMAGES,
            pose_source=CAMERA_PATH,
        )
        for _ in range(2)
    ]
    first, second = runs
    # Compared where both runs recorded a pose: on a loaded machine the recorder loses some of
    # the best-effort stream, which says nothing about the runs themselves.
    for a, b, least in ((first.truth, second.truth, 100), (first.measured, second.measured, 50)):
        common = np.intersect1d(a[:, 0], b[:, 0])
        assert common.size > least, (len(a), len(b), common.size)
        assert np.array_equal(a[np.isin(a[:, 0], common)], b[np.isin(b[:, 0], common)])


def test_no_marker_seen_means_no_pose_and_the_controller_stops() -> None:
    """marker_pose looks for ids the object does not carry: frames without markers, no pose."""
    g = RosGraph()
    try:
        probe = g.probe
        poses = probe.record(PoseStamped, "object_pose", RECORD_QOS)
        commands = probe.record(JointState, "cell_commands", RECORD_QOS)
        statuses = probe.record(DiagnosticArray, "/diagnostics", 50)
        g.start("fadm_drivers", "marker_pose", use_sim_time=True, **{"markers.ids": [40, 41, 42, 43, 44]})
        g.start("fadm_control", "pose_filter", use_sim_time=True)
        g.start("fadm_control", "controller", use_sim_time=True)
        g.start("fadm_sim", "sim", lockstep=False, real_time_factor=1.0, **IMAGES)

        def counted() -> dict[str, str]:
            found = [s for m in statuses.snapshot() for s in m.status if s.name == "marker_pose"]
            return {kv.key: kv.value for kv in found[-1].values} if found else {}

        # The commands heard too: the probe may discover the controller's writer after the frames.
        g.wait(
            lambda: int(counted().get("frames_without_markers", "0")) >= 20 and len(commands) >= 10,
            120.0,
            "20 frames without markers and 10 commands",
        )
        assert counted()["poses"] == "0" and len(poses) == 0
        codec = JointCodec(9)
        assert all(np.all(codec.unpack(m)[3] == 0.0) for m in commands.snapshot())
    finally:
        g.close()
