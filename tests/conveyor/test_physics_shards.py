"""The conveyor's physics shared among processes: the same steps, bit for bit, as in one process;
a child's failure raised in the parent; no child outlives its parent or `close`."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fadm_core.config import CellLayout, ObjectSpec
from fadm_sim.conveyor_physics import ConveyorPhysics, ConveyorStep
from fadm_sim.physics_shards import ShardedPhysics

SQUARE = np.array([[0.2, 0.2], [-0.2, 0.2], [-0.2, -0.2], [0.2, -0.2]])
LAYOUT = CellLayout.grid(12, 12, 0.15)
ARGS = (LAYOUT, ObjectSpec(SQUARE, 2.0), 0.8, 0.6)


def children(physics: ShardedPhysics) -> list[subprocess.Popen[bytes]]:
    return [child.process for child in physics._children]


def assert_same(a: ConveyorStep, b: ConveyorStep) -> None:
    assert list(a.objects) == list(b.objects)
    for ident, step in a.objects.items():
        other = b.objects[ident]
        np.testing.assert_array_equal(step.twist, other.twist)
        np.testing.assert_array_equal(step.cells, other.cells)
        assert (step.supported, step.reason) == (other.supported, other.reason)
    np.testing.assert_array_equal(a.shared_cells, b.shared_cells)
    assert (a.touching_pairs, a.min_gap, a.new_collisions) == (b.touching_pairs, b.min_gap, b.new_collisions)


def test_three_shards_step_exactly_as_one_process_through_spawns_and_removals() -> None:
    one, three = ConveyorPhysics(*ARGS), ShardedPhysics(*ARGS, shards=3)
    rng = np.random.default_rng(4)
    starts = {1: (-0.45, -0.45, 0.1), 2: (0.0, -0.45, 0.2), 3: (0.45, -0.45, -0.3), 4: (-0.45, 0.3, 0.0)}
    try:
        for ident, pose in starts.items():
            one.spawn(ident, pose)
            three.spawn(ident, pose)
        count = LAYOUT.count
        moved = 0.0
        for step in range(60):
            # Wheels that disagree under every object: every step a full solve, warm-started.
            direction = 0.3 * np.sin(np.arange(count) + step / 10) + rng.normal(0.0, 0.05, count)
            speed = np.where(rng.random(count) < 0.9, 0.4, 0.0)
            if step == 20:
                for physics in (one, three):
                    physics.remove(2)
                    physics.spawn(5, (0.0, 0.4, 0.5))
                    physics.spawn(6, (0.5, 0.5, 0.0))
            if step == 40:  # an id taken off and put back between two steps
                for physics in (one, three):
                    physics.remove(5)
                    physics.spawn(5, (0.1, 0.3, -0.2))
            before = one.pose(1)
            assert_same(one.step(0.01, direction, speed), three.step(0.01, direction, speed))
            moved += float(np.hypot(*(one.pose(1) - before)[:2]))
            for ident in one.bodies:
                np.testing.assert_array_equal(one.pose(ident), three.pose(ident))
        assert moved > 0.01  # the comparison is of objects that move
        assert list(one.bodies) == list(three.bodies) == [1, 3, 4, 6, 5]
    finally:
        three.close()
    assert all(process.poll() == 0 for process in children(three))


def test_a_childs_error_is_raised_here_and_a_lost_child_is_named() -> None:
    physics = ShardedPhysics(*ARGS, shards=2)
    try:
        physics.spawn(1, (0.0, 0.0, 0.0))  # shard 1: a child's
        short = np.zeros(3)  # wheels for 3 cells of the 144
        with pytest.raises(IndexError):
            physics.step(0.01, short, short)
        # The child goes on serving after an error; a killed one is reported as gone.
        physics.step(0.01, np.zeros(LAYOUT.count), np.zeros(LAYOUT.count))
        (process,) = children(physics)
        process.kill()
        process.wait()
        with pytest.raises(RuntimeError, match=f"process {process.pid}\\) is gone"):
            physics.step(0.01, np.zeros(LAYOUT.count), np.zeros(LAYOUT.count))
    finally:
        physics.close()


def test_a_child_ignores_sigint_and_ends_with_its_parent() -> None:
    # The parent in a process of its own, killed outright: its children see their socket close.
    script = (
        "import sys, time\n"
        "from test_physics_shards import ARGS\n"
        "from fadm_sim.physics_shards import ShardedPhysics\n"
        "p = ShardedPhysics(*ARGS, shards=3)\n"
        "print(*(c.process.pid for c in p._children), flush=True)\n"
        "time.sleep(60)\n"
    )
    path = os.pathsep.join([os.path.dirname(__file__), os.environ.get("PYTHONPATH", "")])
    env = os.environ | {"PYTHONPATH": path}
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert parent.stdout is not None
        pids = [int(v) for v in parent.stdout.readline().split()]
        assert len(pids) == 2
        os.kill(pids[0], signal.SIGINT)
        time.sleep(0.5)
        assert alive(pids[0])
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 10.0
        while any(alive(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(alive(pid) for pid in pids)
    finally:
        parent.kill()
        parent.wait()


def alive(pid: int) -> bool:
    """`pid` runs (neither gone nor a zombie: its parent may be gone, and then init reaps it)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_one_shard_is_this_process_alone_and_none_is_refused() -> None:
    physics = ShardedPhysics(*ARGS, shards=1)
    assert children(physics) == []
    physics.close()
    with pytest.raises(ValueError, match="at least 1"):
        ShardedPhysics(*ARGS, shards=0)
