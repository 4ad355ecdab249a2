"""Emulated servos on a pty in a child process: the SDK busy-waits for replies, and an emulator
thread in the same interpreter would share its GIL and CPU (as real servos never do).

The test talks to the child over a pipe: fault injection and control-table peeks, each done
under the emulator's lock.
"""

from __future__ import annotations

import multiprocessing
import os
from multiprocessing.connection import Connection
from typing import Any

from fadm_core.config import ActuatorLimits
from fadm_drivers.dxl_servo import CellServos, DxlBus, ServoModel
from fadm_drivers.pty_bus import PtyBoardEmulator

START_TIMEOUT = 30.0  # s for the child to import and open the pty


def _execute(bus: DxlBus, command: tuple[Any, ...]) -> Any:
    kind, *args = command
    if kind == "get":
        servo_id, name = args
        return bus.servos[servo_id].get(name)
    if kind == "set":
        servo_id, name, value = args
        bus.servos[servo_id].set(name, value)
        return None
    if kind == "overload":
        bus.inject_overload(args[0])
        return None
    if kind == "silent":
        bus.silent = set(args[0])
        return None
    if kind == "corrupt":
        bus.corrupt_fraction = args[0]
        return None
    if kind == "corrupted":
        return bus.injected.replies_corrupted
    if kind == "decode_errors":
        return bus.decode_errors
    raise ValueError(f"unknown command {kind!r}")


def _serve(
    link: str, cells: CellServos, limits: ActuatorLimits, model: ServoModel, control: Connection
) -> None:
    os.setsid()  # a scheduling group of its own, as the servos have CPUs of their own
    bus = DxlBus(cells, limits, model)
    with PtyBoardEmulator(link, bus, period_s=0.001, cobs_frames=False) as emulator:
        control.send("ready")
        while (command := control.recv()) != ("stop",):
            with emulator.lock:
                control.send(_execute(bus, command))


class ServoProcess:
    """The child: `call` runs one command of `_execute` in it."""

    def __init__(self, link: str, cells: CellServos, limits: ActuatorLimits, model: ServoModel) -> None:
        context = multiprocessing.get_context("spawn")
        self._control, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(link, cells, limits, model, child), daemon=True)
        self._process.start()
        if not self._control.poll(START_TIMEOUT) or self._control.recv() != "ready":
            self.stop()
            raise RuntimeError("the servo emulator did not start")

    def call(self, *command: Any) -> Any:
        self._control.send(command)
        return self._control.recv()

    def stop(self) -> None:
        if self._process.is_alive():
            self._control.send(("stop",))
            self._process.join(5.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._control.close()
