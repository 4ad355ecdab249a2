"""The conveyor's control side without DDS: dead cells learnt from the cells' reports, objects'
states, refusals, the scenario's parameters and the per-object messages."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from fadm_control.conveyor_control import STUCK_FOR, ConveyorControl, Status, StuckWheels
from fadm_core.conveyor_setup import CONVEYOR_SCHEMA, ConveyorSetup
from fadm_core.object_messages import motions_from_msg, motions_to_msg, poses_from_msg, poses_to_msg
from fadm_core.validators import ConfigError
from fadm_msgs.msg import ObjectPose, ObjectPoses

SETUP = ConveyorSetup(rows=16, cols=16, in_feeds=2, out_feeds=4, pose_timeout=0.05)


def test_a_wheel_that_does_not_turn_when_commanded_is_learnt_dead_and_only_then() -> None:
    wheels = StuckWheels(3)
    commanded = np.array([20.0, 20.0, 0.5])  # the third: too slow a command to tell
    measured = np.array([19.0, 0.0, 0.0])
    for k in range(40):
        new = wheels.observe(0.01 * k, commanded, measured)
        assert not new[0] and not new[2]
        if 0.01 * k < STUCK_FOR - 1e-9:
            assert not wheels.stuck[1]
    assert wheels.stuck.tolist() == [False, True, False]
    # A wheel that lags for less than STUCK_FOR (its ramp) is not stuck.
    lagging = StuckWheels(1)
    for k in range(40):
        lagging.observe(0.01 * k, np.array([20.0]), np.array([0.0 if k % 20 < 10 else 20.0]))
    assert not lagging.stuck.any()


def test_learnt_dead_cells_are_never_commanded_and_block_their_slots() -> None:
    control = ConveyorControl(SETUP)
    commanded = np.zeros(SETUP.rows * SETUP.cols)
    dead = np.arange(17, 17 + 3 * 16, 16)  # a short column of cells
    commanded[dead] = 10.0
    for k in range(40):
        control.learn(0.01 * k, commanded, np.zeros_like(commanded))
    assert np.flatnonzero(control.controller.cells.dead).tolist() == dead.tolist()
    blocked = ConveyorControl(SETUP, control.dead).traffic.blocked
    assert control.traffic.blocked == blocked


def test_dead_cells_learnt_one_at_a_time_block_what_knowing_them_all_blocks() -> None:
    control = ConveyorControl(SETUP)
    dead = np.zeros(SETUP.rows * SETUP.cols, dtype=bool)
    for cell in np.random.default_rng(4).choice(dead.size, 40, replace=False):
        dead[cell] = True
        control.set_dead(dead)
        assert control.traffic.blocked == ConveyorControl(SETUP, dead).traffic.blocked
    assert control.traffic.blocked


def test_objects_states_from_announced_to_placed_and_lost_and_unannounced() -> None:
    control = ConveyorControl(SETUP)
    start = (*control.grid.centre(control.in_slots[0]), 0.0)
    destination = (*control.grid.centre(control.out_slots[0]), 0.0)
    assert control.add(1, start, destination) is None
    assert control.add(1, start, destination) is None  # the same request again
    assert "already known" in (control.add(1, start, (*destination[:2], 1.0)) or "")
    off = control.add(2, (*control.grid.centre(control.in_slots[1]), 0.0), (100.0, 0.0, 0.0))
    assert off is not None and "off the table" in off
    cycle = control.cycle(0.0, {1: start, 7: (*control.grid.centre((1, 1)), 0.0)})
    assert cycle.ids == [1] and cycle.moving.tolist() == [True]
    assert control.status(1, 0.0) in (Status.MOVING, Status.WAITING)
    assert control.status(7, 0.0) == Status.UNANNOUNCED
    # Object 7's slot is kept clear of: no destination there.
    reason = control.add(
        3, (*control.grid.centre(control.in_slots[1]), 0.0), (*control.grid.centre((1, 1)), 0.0)
    )
    assert reason is not None and "reserved by object 7" in reason
    # No pose for longer than pose_timeout: lost, not commanded.
    cycle = control.cycle(1.0, {})
    assert control.status(1, 1.0) == Status.LOST and cycle.ids == []
    # At its goal for `dwell` cycles: placed (an object added at its destination).
    there = (*control.grid.centre(control.out_slots[1]), 0.0)
    assert control.add(5, there, there) is None
    for k in range(SETUP.dwell):
        cycle = control.cycle(2.0 + 0.01 * k, {5: there})
        assert control.status(5, 2.0 + 0.01 * k) == (Status.ARRIVED if cycle.placed else Status.MOVING)
    assert cycle.placed == [5]
    assert control.remove(5) is None and control.remove(5) == "no object 5"


def test_the_nodes_parameters_are_the_scenarios_fields_and_are_checked() -> None:
    names = {f.name for f in fields(ConveyorSetup)}
    assert set(CONVEYOR_SCHEMA.params) <= names
    params = SETUP.parameters()
    assert ConveyorSetup.from_params(params) == ConveyorSetup(**{**vars(ConveyorSetup()), **params})
    with pytest.raises(ConfigError, match="pitch"):
        ConveyorSetup.from_params({**params, "pitch": -0.1})
    with pytest.raises(ConfigError, match="rows"):
        ConveyorSetup.from_params({**params, "rows": 2.5})


def test_object_messages_carry_ids_and_refuse_what_cannot_be_acted_on() -> None:
    stamp = Time(sec=3, nanosec=5)
    poses = {4: (0.1, 0.2, 0.3), 9: (-1.0, 2.0, -3.0)}
    assert poses_from_msg(poses_to_msg(stamp, poses)) == poses
    twists = np.array([[0.1, 0.0, 0.2], [0.0, -0.3, 0.0]])
    moving = np.array([True, False])
    ids, back_poses, back_twists, back_moving = motions_from_msg(
        motions_to_msg(stamp, [4, 9], np.array(list(poses.values())), twists, moving)
    )
    assert ids == [4, 9] and np.array_equal(back_twists, twists) and back_moving.tolist() == [True, False]
    assert np.array_equal(back_poses, np.array(list(poses.values())))
    twice = ObjectPoses(objects=[ObjectPose(id=1), ObjectPose(id=1)])
    with pytest.raises(ValueError, match="twice"):
        poses_from_msg(twice)
    with pytest.raises(ValueError, match="not finite"):
        poses_from_msg(ObjectPoses(objects=[ObjectPose(id=1, x=math.nan)]))
    other = poses_to_msg(stamp, poses)
    other.header.frame_id = "camera"
    with pytest.raises(ValueError, match="frame"):
        poses_from_msg(other)


def test_an_out_feed_over_dead_cells_is_out_of_service_and_closed_to_traffic() -> None:
    """A parcel pinned there by the dead wheels would close the lane through it for good."""
    healthy = ConveyorControl(SETUP)
    out = healthy.out_slots[0]
    x, y = healthy.grid.centre(out)
    layout = SETUP.layout
    dead = np.hypot(layout.x - x, layout.y - y) < 0.2  # the cells under a parcel there
    control = ConveyorControl(SETUP, dead)
    assert control.out_of_service == {out} and out not in control.usable_out_slots
    start = (*control.grid.centre(control.in_slots[0]), 0.0)
    reason = control.add(1, start, (x, y, 0.0))
    assert reason is not None and "blocked" in reason
    assert all(
        out not in control.traffic._route(control.in_slots[0], o, avoid_static=True)
        for o in control.usable_out_slots
    )
