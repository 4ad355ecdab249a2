"""Pose-stream faults: the sim's camera fault injection, and what the controller + sim graph does
when poses stop, come late, get lost, or come from a sim that has been restarted.

The graph tests run the real `sim` and `controller` executables over DDS (closed_loop.ClosedLoop),
the sim in lockstep and as fast as it can, except where timing or a complete record matters:
then it is paced to the wall clock for a while (without frames there is nothing to lockstep on,
the controller's timer runs on /clock alone, and at full speed the probe may miss a message).
Every time is sim time; every bound is derived from the parameters in config/fadm.yaml.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from fadm_core.config import ConfigError, node_defaults
from fadm_core.messages import pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import STREAM_PUBLISH_QOS
from fadm_sim.sim_config import SimConfig
from fadm_sim.world import Simulation

from .closed_loop import (
    CODEC,
    CONTROLLER,
    SIM,
    ClosedLoop,
    convergence,
    received,
    stamp,
    stopped,
    wheel_rates,
)
from harness import RosGraph

START, GOAL = (0.25, -0.2, 1.0), (0.0, 0.0, 0.0)
PERIOD = 1.0 / CONTROLLER.rate_hz  # s, one control period
FRAME = 1.0 / SIM.pose_rate_hz  # s between camera frames, and between /clock ticks without frames
STEP = SIM.dt  # s, one physics step
MAX_WHEEL_RATE = CONTROLLER.max_wheel_speed / CONTROLLER.shared.wheel_radius  # rad/s
ACCEL = SIM.shared.limits.wheel_accel_max  # rad/s^2
OUTAGE = 1.0  # s


def steer(msg: JointState) -> np.ndarray:
    """The `cell_<k>_steer` positions (rad) of a cell_commands message."""
    return CODEC.unpack(msg)[0]


# --- the fault injection itself (no ROS) ---------------------------------------------------------


def test_camera_faults_are_off_by_default_and_bad_values_refused() -> None:
    assert SIM.pose_drop_fraction == 0.0 and SIM.camera_enabled
    defaults = node_defaults("sim")
    for name, value, reason in [
        ("pose_drop_fraction", 1.5, "<= 1"),
        ("pose_drop_fraction", -0.1, ">= 0"),
        ("pose_drop_fraction", math.nan, "finite"),
        ("pose_latency", -0.02, ">= 0"),
        ("camera_enabled", "no", "true or false"),
    ]:
        with pytest.raises(ConfigError, match=f"'{name}' must be.*{re.escape(reason)}"):
            SimConfig.from_params({**defaults, name: value})


def test_the_world_takes_camera_faults_while_running() -> None:
    world = Simulation(SIM)
    frames = [world.step().frames for _ in range(100)]  # 1 s
    assert sum(map(len, frames)) == 49  # 50 exposed, the last one still in flight
    world.reconfigure(dataclasses.replace(SIM, camera_enabled=False))
    assert not any(world.step().frames for _ in range(100))
    world.reconfigure(dataclasses.replace(SIM, pose_latency=0.2))
    first = next(f for _ in range(100) if (f := world.step().frames))
    assert world.time - first[0][0] == pytest.approx(0.2), "published 0.2 s after exposure"
    # A command answering that frame acts at its publication plus command_delay.
    assert world.command_effective_time(first[0][0]) == pytest.approx(world.time + SIM.command_delay)


def test_the_world_refuses_a_command_stamped_after_its_time() -> None:
    world = Simulation(SIM)
    for _ in range(100):
        world.step()
    assert world.command_effective_time(0.0) == -np.inf, "stamped 0: no pose, acts at once"
    with pytest.raises(ValueError, match="after the sim's time"):
        world.command_effective_time(world.time + 5.0)


# --- the graph -----------------------------------------------------------------------------------


@pytest.mark.graph
def test_pose_outage_stops_every_wheel_in_time_then_motion_resumes(rosgraph: RosGraph) -> None:
    """The camera goes off for 1 s mid-motion (`camera_enabled` false), then on again.

    "Within two control periods" read as: the first command with every wheel at 0 is computed at
    a sim time t_stop with 0 <= t_stop - (s_last + pose_timeout) <= 2 / rate_hz, where s_last is
    the stamp (exposure time) of the last pose before the outage, so that s_last + pose_timeout
    is the moment that pose becomes older than pose_timeout. t_stop is the /clock time the probe
    had heard when the command came: the clock tick the controller's timer answered (or the one
    before, when the probe took the command first). Until then
    every command still drives, from that last pose; the stop holds the steering. The wheels
    are at rest (cell_states all 0) within the deceleration from their speed then at
    wheel_accel_max, plus one physics step for the sim to take the command and one frame period
    for cell_states to show it, and stay at rest until poses return; then the object converges.
    """
    # At twice real time up to the outage, so that it surely comes while the wheels drive hard.
    loop = ClosedLoop(rosgraph, START, GOAL, sim={"real_time_factor": 2.0})
    loop.wait_sim_time(2.0)
    off_wall = time.monotonic()
    ok, reason = loop.set_sim_parameters(camera_enabled=False, real_time_factor=1.0)
    assert ok, reason
    loop.wait_sim_time(loop.sim_time() + OUTAGE)
    ok, reason = loop.set_sim_parameters(camera_enabled=True, real_time_factor=0.0)
    assert ok, reason
    arrived, final = loop.wait_converged()

    # Read from the commands, which carry the stamp of the pose they come from.
    after = [(wall, msg) for wall, msg in received(loop.commands) if wall > off_wall]
    first_stop = next((i for i, (_, msg) in enumerate(after) if stopped(msg)), None)
    assert first_stop is not None, "the wheels never stopped"
    resumed = next((i for i in range(first_stop, len(after)) if not stopped(after[i][1])), None)
    assert resumed is not None, "motion never resumed"
    stop_wall, stop = after[first_stop]
    moving = [msg for _, msg in after[:first_stop]]
    assert moving, "the last pose was fresh: the wheels must go on driving until it is stale"
    s_last, s_back = stamp(moving[-1]), stamp(after[resumed][1])
    assert s_back - s_last >= OUTAGE
    t_stop = loop.sim_time_at(stop_wall)
    late = t_stop - (s_last + CONTROLLER.pose_timeout)
    # The probe reads the sim's /clock and the controller's commands from two writers: it may
    # take the stop before the tick that the controller answered with it, and t_stop then reads
    # one tick (FRAME, without frames) early. Never later: the upper bound holds as it is.
    assert -FRAME <= late <= 2 * PERIOD, f"stop {late:.3f} s after the pose went stale"
    np.testing.assert_array_equal(steer(stop), steer(moving[-1]), err_msg="steering must be held")
    outage = [msg for _, msg in after[first_stop:resumed]]
    assert all(np.array_equal(steer(msg), steer(stop)) for msg in outage)

    states = [(stamp(msg), msg) for _, msg in received(loop.states)]
    speed = np.max(np.abs(wheel_rates([msg for t, msg in states if t <= t_stop][-1])))
    assert speed > 0.1 * MAX_WHEEL_RATE, "the outage must come mid-motion"
    rest_at = min(t for t, msg in states if t >= t_stop and stopped(msg))
    assert rest_at - t_stop <= speed / ACCEL + STEP + FRAME + 1e-9
    assert all(stopped(msg) for t, msg in states if rest_at <= t < s_back + SIM.pose_latency)
    print(
        f"\noutage {s_back - s_last:.2f} s: last pose at {s_last:.2f} s, stale at "
        f"{s_last + CONTROLLER.pose_timeout:.2f} s, zero command at {t_stop:.2f} s "
        f"({t_stop - s_last:.3f} s after the last pose), wheels at rest from {speed:.2f} rad/s at "
        f"{rest_at:.2f} s ({rest_at - s_last:.3f} s after it); " + convergence(arrived, final)
    )


@pytest.mark.graph
def test_camera_off_at_full_speed_the_sim_keeps_time_and_still_serves(rosgraph: RosGraph) -> None:
    """Unpaced and without frames the sim has nothing to wait for: its clock must still go on (the
    nodes on sim time live by it) and it must still take parameter changes, such as the one
    that turns the camera on again."""
    loop = ClosedLoop(rosgraph, START, GOAL, sim={"lockstep": False})
    loop.wait_sim_time(1.0)
    ok, reason = loop.set_sim_parameters(camera_enabled=False)
    assert ok, reason
    off_at = loop.sim_time()
    loop.wait_sim_time(off_at + 1.0)
    heard = len(loop.poses)
    ok, reason = loop.set_sim_parameters(camera_enabled=True)
    assert ok, reason
    rosgraph.wait(lambda: len(loop.poses) > heard, 10, "poses once the camera is on again")
    ticks = np.array([stamp_to_seconds(m.clock) for m in loop.clock.snapshot()])
    outage = ticks[(ticks > off_at + FRAME) & (ticks < off_at + 1.0)]
    np.testing.assert_allclose(np.diff(outage), FRAME, atol=1e-9, err_msg="/clock at the camera's rate")
    rosgraph.wait(lambda: (loop.status("sim") or {}).get("camera") == "on", 5, "diagnostics: camera on")


@pytest.mark.graph
def test_pose_latency_jump_to_200_ms_still_converges(rosgraph: RosGraph) -> None:
    """`pose_latency` jumps from 20 ms to 200 ms mid-motion. With pose_timeout 0.25 s each pose
    still arrives fresh (0.2 s old), so the controller never stops: it tracks 0.2 s late, which
    its gains (0.6 1/s) tolerate. For 1 s in between, the latency is 50 ms beyond pose_timeout:
    every pose arrives stale, is refused and counted, and the wheels stop; back at 200 ms the
    object converges. The sim runs as fast as it can, but for that second and the frames it held
    back: paced to the wall clock, the probe's record of them is complete (at full speed it may
    miss a message)."""
    loop = ClosedLoop(rosgraph, START, GOAL)
    loop.wait_sim_time(1.5)
    ok, reason = loop.set_sim_parameters(pose_latency=0.2)
    assert ok, reason
    slow_at = loop.sim_time()
    loop.wait_sim_time(slow_at + 2.0)
    over = CONTROLLER.pose_timeout + 0.05
    at_200_ms = loop.status("controller") or {}  # for the failure message below
    ok, reason = loop.set_sim_parameters(pose_latency=over, real_time_factor=1.0)
    assert ok, reason
    over_at = loop.sim_time()
    loop.wait_sim_time(over_at + 1.0)
    asked_back = loop.sim_time()  # the sim switches back no earlier
    ok, reason = loop.set_sim_parameters(pose_latency=0.2)
    assert ok, reason
    back_at = loop.sim_time()
    loop.wait_sim_time(back_at + 2 * over)
    ok, reason = loop.set_sim_parameters(real_time_factor=0.0)
    assert ok, reason
    arrived, final = loop.wait_converged()

    # The latency each pose really had: the /clock time at its receipt minus its stamp.
    latency = np.array([(stamp(m), loop.sim_time_at(wall) - stamp(m)) for wall, m in received(loop.poses)])

    def typical(since: float, until: float) -> float:
        inside = (latency[:, 0] > since) & (latency[:, 0] < until)
        return float(np.median(latency[inside, 1]))

    assert typical(0.0, slow_at - 0.1) == pytest.approx(SIM.pose_latency, abs=STEP)
    assert typical(slow_at, over_at - 0.2) == pytest.approx(0.2, abs=STEP)
    assert typical(over_at, back_at - over) == pytest.approx(over, abs=STEP)
    # By the poses they answer (their stamps): by receipt, a starved probe that heard /clock
    # later than the commands would put stops of the next phase in this one. A pose of up to
    # `over` s before over_at may come at the later latency.
    slow = [m for m in loop.commands.snapshot() if slow_at < stamp(m) < over_at - over]
    stops = [round(stamp(m) - slow_at, 3) for m in slow if stopped(m)]
    assert slow and not stops, (
        f"at 200 ms the wheels never stop: stops answering poses stamped {stops} s after the switch; "
        f"the controller then: {at_200_ms.get('rejected_poses')} poses refused, the last as "
        f"{at_200_ms.get('last_rejected_pose')!r}, {at_200_ms.get('clock_jumps_back')} clock jumps back"
    )
    status = loop.status("controller") or {}
    refused = int(status["rejected_poses"])
    # Refused: at least every pose certainly stale, and at most those older than pose_timeout on
    # arrival, each once per sending: the lockstep's re-sends, counted by the sim (the probe's
    # best-effort reader may miss some of them on a busy machine), arrive again.
    # Certainly stale, by their stamps: sent `over` s late, answered before the latency dropped
    # back (by the probe's receipt, a starved probe would count as late frames that came in time);
    # the margin after over_at, as the probe's clock may lag the sim's switch.
    # The frames held back at `over` come out at once when the latency drops back, some exactly
    # pose_timeout old: the probe and the controller may round that age either way, hence the half step.
    stamps = {stamp(m) for _, m in received(loop.poses)}
    due = sum(1 for t in stamps if over_at + 0.1 <= t <= asked_back - over)
    stale = np.unique(latency[latency[:, 1] > CONTROLLER.pose_timeout - STEP / 2, 0]).size
    resent = int((loop.status("sim") or {}).get("lockstep_resends", 0))
    assert due >= 0.5 * SIM.pose_rate_hz, f"half a second of frames at least, {due} stamped {over} s late"
    assert due <= refused <= stale + resent, f"{due} certainly stale, {stale} stale frames, {resent} re-sent"
    assert "older than pose_timeout" in status["last_rejected_pose"]
    # The wheels are at rest once the first stale pose is answered, and stay so until poses are fresh.
    rest_by = over_at + (over - 0.2) + MAX_WHEEL_RATE / ACCEL + STEP + FRAME
    resting = [m for _, m in received(loop.states) if rest_by <= stamp(m) < back_at]
    assert resting and all(stopped(m) for m in resting)
    print(
        f"\nlatency 200 ms from {slow_at:.2f} s, {over * 1e3:.0f} ms from {over_at:.2f} s "
        f"({refused} poses refused, wheels at rest), 200 ms from {back_at:.2f} s; "
        + convergence(arrived, final)
    )


@pytest.mark.graph
def test_ten_percent_of_poses_lost_still_converges(rosgraph: RosGraph) -> None:
    """`pose_drop_fraction` 0.1: a tenth of the frames never come. In lockstep the sim does not wait
    for them (no lockstep time-out), the controller's timer bridges the gaps, and the object
    converges. A bad value set while it runs is refused with the reason, and the old one stays."""
    loop = ClosedLoop(rosgraph, START, GOAL, sim={"pose_drop_fraction": 0.1})
    ok, reason = loop.set_sim_parameters(pose_drop_fraction=1.5)
    # Out of its descriptor's range: rclpy refuses it before the node's own check.
    assert not ok and "pose_drop_fraction out of range" in reason
    arrived, final = loop.wait_converged()
    # The sim's own count: at full speed the probe may miss a frame or two itself.
    enough = 5 * SIM.pose_rate_hz
    rosgraph.wait(
        lambda: int((loop.status("sim") or {}).get("camera_frames", 0)) >= enough, 10, f"{enough:g} frames"
    )
    status = loop.status("sim") or {}
    frames = int(status["camera_frames"])
    lost = int(status["camera_frames_lost"]) / frames
    assert abs(lost - 0.1) < 4 * math.sqrt(0.1 * 0.9 / frames), f"{lost:.3f} of {frames} frames lost"
    assert status["pose_drop_fraction"] == "0.1"
    assert "lockstep_timeouts" not in status, "a lost frame must not be waited for"
    print(f"\n{lost:.3f} of {frames} frames lost; " + convergence(arrived, final))


@pytest.mark.graph
def test_sim_restart_under_a_running_controller(rosgraph: RosGraph) -> None:
    """The sim dies mid-motion (SIGKILL) and a fresh one starts, its /clock from 0 again, while the
    controller runs on. The controller must not crash, must not drive from the dead sim's last
    pose (now stamped in the future of the clock; asked by a goal re-sent while the new sim is
    still paused) nor take a pose from the dead sim's time, and must not stamp anything from the
    old time that would make the new sim hold its commands back; the new sim's wheels start with
    the answer to its first frame, and the object reaches the goal.

    The new sim runs paced to the wall clock for its first second, so that the probe's record of
    the moments that matter is complete, then as fast as it can."""
    loop = ClosedLoop(rosgraph, START, GOAL)
    loop.wait_sim_time(4.0)
    old_pose = loop.poses.last()
    old_time = loop.sim_time()
    loop.kill_sim()
    time.sleep(0.5)  # the controller alone: its clock stands still
    restart_wall = time.monotonic()
    loop.start_sim((-0.2, 0.15, -0.8), real_time_factor=1.0)

    def on_the_new_clock() -> bool:
        # The controller's diagnostics are stamped with its own clock (once a second).
        arrays = [a for w, a in received(loop.diagnostics) if w > restart_wall]
        return any(s.name == "controller" and stamp(a) < old_time / 2 for a in arrays for s in a.status)

    rosgraph.wait(on_the_new_clock, 10, "the controller on the new sim's clock")
    heard = len(loop.commands)
    loop.goal_pub.publish(pose_to_msg(GOAL, seconds_to_stamp(0.0)))
    rosgraph.wait(lambda: len(loop.commands) > heard, 10, "the answer to the re-sent goal")
    answer = loop.commands.snapshot()[heard]
    assert stopped(answer), "the dead sim's pose must not drive the wheels"
    assert stamp(answer) == 0.0, "nor lend the command its stamp from the old time"
    # A pose from the dead sim's time, come late: stamped 4 s ahead of the new clock.
    stray = loop.g.probe.publisher(type(old_pose), "object_pose", STREAM_PUBLISH_QOS)

    def refused() -> bool:
        # Sent until heard: the controller reads poses best effort, and may not know this writer yet.
        stray.publish(old_pose)
        time.sleep(0.05)
        return int((loop.status("controller") or {}).get("rejected_poses", 0)) > 0

    rosgraph.wait(refused, 10, "the stray pose refused")
    assert "in the future" in (loop.status("controller") or {})["last_rejected_pose"]
    loop.run_sim()
    loop.wait_sim_time(1.0)
    ok, reason = loop.set_sim_parameters(real_time_factor=0.0)
    assert ok, reason
    arrived, final = loop.wait_converged()

    assert rosgraph.graph.nodes["controller"].process.poll() is None, "the controller died"
    new_clock = [w for w, m in received(loop.clock) if w > restart_wall]
    first_tick = new_clock[0]
    paced = [(w, m) for w, m in received(loop.commands) if first_tick < w and loop.sim_time_at(w) < 1.0]
    driving = [(w, m) for w, m in paced if not stopped(m)]
    assert driving, "the controller drives the new sim"
    for wall, msg in driving:
        # A stamp from the new sim's frames: never ahead of its clock (old stamps are ~4 s ahead).
        assert 0.0 < stamp(msg) <= loop.sim_time_at(wall) + 1e-9, f"driving from a pose stamped {stamp(msg)}"
    # Physically: the new sim's wheels rest until the answer to its first frame acts.
    first_frame = min(stamp(m) for w, m in received(loop.poses) if w > restart_wall and m is not old_pose)
    first_act = first_frame + SIM.pose_latency + SIM.command_delay
    new_states = [m for w, m in received(loop.states) if w > restart_wall]
    early = [m for m in new_states if stamp(m) < first_act - 1e-9]
    assert early and all(stopped(m) for m in early)
    start_up = [m for m in new_states if first_act - 1e-9 <= stamp(m) <= first_act + 5 * FRAME]
    assert any(not stopped(m) for m in start_up), "the new sim must obey the controller at once"
    controller = loop.status("controller") or {}
    assert int(controller["clock_jumps_back"]) >= 1
    sim = loop.status("sim") or {}
    assert "rejected_commands" not in sim, "the controller sent the new sim a stamp from the old one"
    print(
        f"\nsim killed at {old_time:.2f} s; new sim: first frame {first_frame:.2f} s, the stray pose "
        f"refused ({controller['last_rejected_pose']}); " + convergence(arrived, final)
    )
