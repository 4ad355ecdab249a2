"""A conveyor's physics with the objects' solves shared among processes (`ShardedPhysics`).

An object's step depends only on its pose, the wheels under it and the warm start of its own
last solve (`ConveyorPhysics.step_objects`): objects can be stepped in any process, and the
result is the same, bit for bit, as in one. Object `ident` is stepped by shard `ident % shards`:
shard 0 in this process, each other one in a child process (`python -m fadm_sim.physics_shards`)
that keeps its objects and their warm starts. A step sends every child the wheels, with the
objects spawned and removed since the last one, steps shard 0 meanwhile, and takes the children's
poses and object steps back; what concerns pairs of objects (cells under two, gaps, collisions)
is worked out here, over all of them.

Between the processes: a socket pair per child, carrying pickles (multiprocessing's
Connection), between a process and its own child only. A child ends when told to, or when this
process is gone (its end of the socket closes). It ignores SIGINT: a terminal's Ctrl-C reaches
the whole process group, and the parent then ends its children itself.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import weakref
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fadm_core.arrays import FloatArray
from fadm_core.config import CellLayout, ObjectSpec
from fadm_sim.conveyor_physics import ConveyorPhysics, ConveyorStep, ObjectStep

START_TIMEOUT = 30.0  # s for a child to start (its imports) and build its physics
REPLY_TIMEOUT = 30.0  # s for a child's step: far above any step's solves, so only a stuck child hits it
CLOSE_TIMEOUT = 5.0  # s for a child to exit when told to, before it is killed

# (what, ident, pose): ("spawn", ident, pose) or ("remove", ident, None), in the order they happened.
Change = tuple[str, int, Any]
Stepped = list[tuple[int, NDArray[np.float64], ObjectStep]]  # (ident, pose after, its step) per object


class _Child:
    """One shard's process, from this side."""

    def __init__(self, physics_args: tuple[Any, ...]) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            # The environment is inherited: the workspace's setup put the packages on PYTHONPATH.
            self.process = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno())], pass_fds=(theirs.fileno(),)
            )
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self.connection = Connection(ours.detach())
        self.changes: list[Change] = []
        try:
            self._send(physics_args)
            self.receive(START_TIMEOUT)  # its physics built: from here on it ignores SIGINT
        except BaseException:
            self.close()
            raise

    def send_step(self, dt: float, direction: FloatArray, speed: FloatArray) -> None:
        self._send((dt, direction, speed, self.changes))
        self.changes = []

    def _send(self, message: object) -> None:
        try:
            self.connection.send(message)
        except OSError as exc:
            raise self._gone() from exc

    def _gone(self) -> RuntimeError:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(CLOSE_TIMEOUT)
        status = self.process.poll()
        return RuntimeError(f"physics shard (process {self.process.pid}) is gone (exit status {status})")

    def receive(self, timeout: float = REPLY_TIMEOUT) -> Any:
        """The child's reply (to a step: `Stepped`); what it raised is raised here."""
        try:
            answered = self.connection.poll(timeout)
            reply = self.connection.recv() if answered else None
        except (EOFError, OSError) as exc:
            raise self._gone() from exc
        if not answered:
            raise TimeoutError(f"physics shard (process {self.process.pid}) did not answer in {timeout} s")
        if isinstance(reply, BaseException):
            raise reply
        return reply

    def close(self) -> None:
        with contextlib.suppress(OSError):  # gone already: the wait below ends at once
            self.connection.send(None)
        try:
            self.process.wait(CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.connection.close()


def _close_all(children: Sequence[_Child]) -> None:
    for child in children:
        child.close()


class ShardedPhysics(ConveyorPhysics):
    """`ConveyorPhysics` (same arguments) whose objects are stepped by `shards` processes, this
    one included. `close` ends the others (also done when the object is collected, or at exit)."""

    def __init__(
        self,
        layout: CellLayout,
        spec: ObjectSpec,
        mu_roll: float,
        mu_lateral: float,
        gravity: float = 9.81,
        watch_gap: float = 1.0,
        shards: int = 2,
    ) -> None:
        if shards < 1:
            raise ValueError(f"shards must be at least 1, not {shards}")
        args = (layout, spec, mu_roll, mu_lateral, gravity, watch_gap)  # each child's physics too
        super().__init__(*args)
        self._children: list[_Child] = []
        self._finalizer = weakref.finalize(self, _close_all, self._children)
        try:
            for _ in range(shards - 1):
                self._children.append(_Child(args))
        except BaseException:
            self.close()
            raise
        self.shards = shards

    def _child(self, ident: int) -> _Child | None:
        shard = ident % self.shards
        return self._children[shard - 1] if shard else None

    def spawn(self, ident: int, pose: Any) -> None:
        super().spawn(ident, pose)
        child = self._child(ident)
        if child is not None:
            child.changes.append(("spawn", ident, self.bodies[ident].pose.copy()))

    def remove(self, ident: int) -> None:
        super().remove(ident)
        child = self._child(ident)
        if child is not None:
            child.changes.append(("remove", ident, None))

    def step(self, dt: float, rolling_direction: FloatArray, rim_speed: FloatArray) -> ConveyorStep:
        direction = np.asarray(rolling_direction, dtype=float)
        speed = np.asarray(rim_speed, dtype=float)
        for child in self._children:
            child.send_step(dt, direction, speed)
        results = self.step_objects((i for i in self.bodies if self._child(i) is None), dt, direction, speed)
        for child in self._children:
            stepped: Stepped = child.receive()
            for ident, pose, result in stepped:
                self.bodies[ident].pose = pose
                results[ident] = result
        return self.collected({ident: results[ident] for ident in self.bodies})

    def close(self) -> None:
        self._finalizer()


def _serve(connection: Connection) -> None:
    try:
        physics = ConveyorPhysics(*connection.recv())
    except Exception as exc:  # the parent raises it
        connection.send(exc)
        return
    connection.send(None)
    while (message := connection.recv()) is not None:
        dt, direction, speed, changes = message
        for what, ident, pose in changes:
            if what == "spawn":
                physics.spawn(ident, pose)
            else:
                physics.remove(ident)
        try:
            steps = physics.step_objects(list(physics.bodies), dt, direction, speed)
        except Exception as exc:  # the parent raises it
            connection.send(exc)
            continue
        connection.send([(ident, physics.bodies[ident].pose, step) for ident, step in steps.items()])


def main(argv: Sequence[str] | None = None) -> int:
    """A shard's process: `python -m fadm_sim.physics_shards FD`, FD its end of the socket pair."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # before the parent hears from it (`_Child`)
    args = sys.argv[1:] if argv is None else argv
    connection = Connection(int(args[0]))
    with contextlib.suppress(EOFError, ConnectionResetError):  # the parent is gone
        _serve(connection)
    return 0


if __name__ == "__main__":
    sys.exit(main())
