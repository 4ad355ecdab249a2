"""The conveyor through the real graph: `conveyor --graph` as a user runs it, and the nodes'
interfaces for many objects (fadm_msgs) with bad input, unannounced and lost objects."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from fadm_control.conveyor_control import feed_slots
from fadm_control.traffic import slot_grid
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_core.graph import find_executable, isolated_environment, release_domain
from fadm_core.object_messages import poses_from_msg
from fadm_msgs.msg import ObjectMotions, ObjectPoses, ObjectState, ObjectStates
from fadm_msgs.srv import AddObject, RemoveObject

from harness import RosGraph

pytestmark = pytest.mark.graph

# A 16x16 table (4x4 slots), two in-feeds, four out-feeds.
SETUP = ConveyorSetup(rows=16, cols=16, in_feeds=2, out_feeds=4)
TABLE = ["--table", "16x16", "--in-feeds", "2", "--out-feeds", "4"]


def test_conveyor_graph_delivers_parcels_without_collision_and_places_them(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    env = isolated_environment()
    domain = int(env["ROS_DOMAIN_ID"])
    command = [
        str(find_executable("fadm_control", "conveyor")),
        "--graph",
        *TABLE,
        *("--rate", "4000", "--seconds", "15", "--seed", "3", "--json", str(out)),
        *("--physics-processes", "2"),  # conveyor_sim shares its physics with a child process
    ]
    process = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        output, _ = process.communicate(timeout=240)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
            process.wait(timeout=10)
        release_domain(domain)
    assert process.returncode == 0, output
    figures = json.loads(out.read_text())
    assert figures["graph"] is True
    assert figures["delivered"] >= 4, figures
    assert figures["collisions"] == 0 and figures["shared_cell_steps"] == 0, figures
    assert figures["controller_conflicts"] == 0 and figures["deadlocks"] == 0, figures
    assert figures["min_gap_m"] is None or figures["min_gap_m"] > SETUP.pitch / 2, figures
    closer = figures["min_gap_m"] is not None and figures["min_gap_m"] < SETUP.pitch
    assert (figures["steps_closer_than_pitch"] > 0) == closer, figures
    assert figures["placement_error_mm_p99"] <= 2.0 and figures["placement_error_deg_p99"] <= 0.5, figures
    assert figures["controller_ms_p99"] is not None


def test_the_graphs_objects_interfaces_refuse_bad_input_and_keep_clear_of_unknown_and_lost_objects(
    rosgraph: RosGraph,
) -> None:
    grid = slot_grid(SETUP.layout, SETUP.pitch, SETUP.object_side, SETUP.margin)
    ins, outs = feed_slots(grid, SETUP.in_feeds, SETUP.out_feeds)
    probe = rosgraph.probe
    states = probe.subscribe(ObjectStates, "objects/states", 10)
    motions = probe.subscribe(ObjectMotions, "objects/motions", 10)
    truth = probe.subscribe(ObjectPoses, "ground_truth/objects/poses", 10)
    params = {"rows": 16, "cols": 16, "in_feeds": 2, "out_feeds": 4}
    rosgraph.start("fadm_control", "conveyor_controller", **params)
    rosgraph.start("fadm_sim", "conveyor_sim", **params)

    def add(service: str, ident: int, at: tuple[int, int], to: tuple[int, int]) -> AddObject.Response:
        (x, y), (dx, dy) = grid.centre(at), grid.centre(to)
        request = AddObject.Request(id=ident, x=x, y=y, destination_x=dx, destination_y=dy)
        return rosgraph.call(AddObject, service, request, idempotent=True)

    def state(ident: int) -> ObjectState | None:
        last = states.last()
        return next((o for o in last.objects if o.id == ident), None) if last is not None else None

    assert add("objects/add", 1, ins[0], outs[0]).accepted
    off_request = AddObject.Request(
        id=2, x=grid.centre(ins[1])[0], y=grid.centre(ins[1])[1], destination_x=50.0
    )
    off = rosgraph.call(AddObject, "objects/add", off_request, idempotent=True)
    assert not off.accepted and "off the table" in off.reason
    # An object the pose source sees but nobody announced: tracked, and its slot kept clear of.
    assert add("sim/add_object", 99, (2, 2), (2, 2)).accepted
    rosgraph.wait(
        lambda: (s := state(99)) is not None and s.status == ObjectState.UNANNOUNCED, 20, "99 unannounced"
    )
    refused = add("objects/add", 3, ins[1], (2, 2))
    assert not refused.accepted and "reserved by object 99" in refused.reason
    # Object 1 (announced first) goes on the table and is driven.
    assert add("sim/add_object", 1, ins[0], outs[0]).accepted
    rosgraph.wait(
        lambda: (s := state(1)) is not None and s.status == ObjectState.MOVING, 20, "object 1 moving"
    )

    def driven() -> bool:
        last = motions.last()
        mine = [m for m in last.objects if m.id == 1] if last is not None else []
        return bool(mine) and mine[0].moving and np.hypot(mine[0].vx, mine[0].vy) > 0.05

    rosgraph.wait(driven, 20, "object 1's motion")
    start = poses_from_msg(truth.last())[1]
    rosgraph.wait(
        lambda: np.hypot(*np.subtract(poses_from_msg(truth.last())[1][:2], start[:2])) > 0.05,
        20,
        "object 1 to move",
    )
    # Lost: taken off behind the controller's back, so it has no pose any more.
    assert rosgraph.call(
        RemoveObject, "sim/remove_object", RemoveObject.Request(id=1), idempotent=True
    ).removed
    rosgraph.wait(lambda: (s := state(1)) is not None and s.status == ObjectState.LOST, 20, "object 1 lost")
    time.sleep(0.3)
    last = motions.last()
    assert all(m.id != 1 for m in last.objects), "a lost object's cells are still commanded"
    # Its last slots stay held: a destination there is refused.
    last_seen = state(1)
    assert last_seen is not None
    lost_at = grid.slot_of(last_seen.x, last_seen.y)
    assert lost_at is not None
    held = add("objects/add", 4, ins[1], lost_at)
    assert not held.accepted and "object 1" in held.reason
