"""A test rig for the hardware path: `board_emulator` and `serial_driver` as processes over a real
pty, and the probe playing the controller (it publishes `cell_commands`) and the operator."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState

from fadm_control.config import SharedConfig, node_defaults
from fadm_control.graph import NodeSpec
from fadm_control.messages import JointCodec, seconds_to_stamp, stamp_to_seconds
from fadm_control.node_runtime import STREAM_PUBLISH_QOS, STREAM_SUBSCRIBE_QOS
from fadm_drivers.driver_config import DriverConfig
from fadm_drivers.hil import hardware

from harness import RosGraph

SHARED = SharedConfig.from_params(node_defaults("serial_driver"))
DRIVER = DriverConfig.from_params(node_defaults("serial_driver"))
N = SHARED.layout.count
CODEC = JointCodec(N)
LIMITS = SHARED.limits
# s of slack in every timing bound: a bus cycle, DDS both ways, and the scheduling of up to five
# processes on a two-core machine. Unloaded, a bound is met with 0.1 s to spare or more; with
# other work on the machine a stop was once seen 0.2 s later (a board emulator starved of CPU).
JITTER = 0.25


def stop_time(rate: float) -> float:
    """s for a wheel to stop from `rate` rad/s at the boards' acceleration limit."""
    return abs(rate) / LIMITS.wheel_accel_max


class Rig:
    """The hardware side of the graph (emulators first), with the probe's publishers and inboxes."""

    def __init__(self, rosgraph: RosGraph, specs: list[NodeSpec], *, wait_for_states: bool = True) -> None:
        self.g = rosgraph
        probe = rosgraph.probe
        self.commands = probe.publisher(JointState, "cell_commands", STREAM_PUBLISH_QOS)
        self.states = probe.subscribe(JointState, "cell_states", STREAM_SUBSCRIBE_QOS)
        self.diagnostics = probe.subscribe(DiagnosticArray, "/diagnostics", 10)
        for spec in specs:
            rosgraph.graph.start(spec)
        if wait_for_states:
            self.wait(lambda: bool(self.reported().all()), 30, "cell_states of every cell")
            rosgraph.wait_for_subscribers(self.commands)

    @classmethod
    def single_bus(
        cls,
        rosgraph: RosGraph,
        folder: Path,
        emulator: Mapping[str, Any] | None = None,
        driver: Mapping[str, Any] | None = None,
        **options: Any,
    ) -> Rig:
        return cls(rosgraph, hardware(folder, 1, emulator, driver), **options)

    def wait(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        self.g.wait(condition, timeout, what)

    # ---------------------------------------------------------------- commands

    def command(self, steer: float | np.ndarray, wheel_rate: float | np.ndarray) -> None:
        steer_array = np.broadcast_to(np.asarray(steer, dtype=float), (N,))
        wheel_array = np.broadcast_to(np.asarray(wheel_rate, dtype=float), (N,))
        self.commands.publish(CODEC.commands(seconds_to_stamp(time.time()), steer_array, wheel_array))

    def drive_until(
        self,
        steer: float | np.ndarray,
        wheel_rate: float | np.ndarray,
        condition: Callable[[], bool],
        what: str,
    ) -> None:
        """Keep commanding (50 Hz, as the controller does) until `condition` holds."""

        def commanded() -> bool:
            self.command(steer, wheel_rate)
            time.sleep(0.02)
            return condition()

        self.wait(commanded, 10, what)

    def drive_for(self, seconds: float, steer: float | np.ndarray, wheel_rate: float | np.ndarray) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.command(steer, wheel_rate)
            time.sleep(0.02)

    # ---------------------------------------------------------------- states

    def reported(self, since: float = -math.inf) -> np.ndarray:
        """(N,) bool: the cells some cell_states stamped after `since` (s) carried."""
        seen = np.zeros(N, dtype=bool)
        for msg in self.states.snapshot():
            if stamp_to_seconds(msg.header.stamp) > since:
                seen |= CODEC.unpack(msg)[4]
        return seen

    def latest(self) -> tuple[np.ndarray, np.ndarray]:
        """(steer, wheel rate) per cell from the newest state of each, NaN if none yet."""
        steer, rate = np.full(N, math.nan), np.full(N, math.nan)
        for msg in self.states.snapshot()[-50:]:
            s, _, _, w, present = CODEC.unpack(msg)
            steer[present], rate[present] = s[present], w[present]
        return steer, rate

    def wheels_at(self, rate: float | np.ndarray, tolerance: float = 1e-3) -> bool:
        return bool(np.all(np.abs(self.latest()[1] - rate) <= tolerance))

    def stopped_at(self, since: float) -> float | None:
        """Stamp (s) of the first cell_states after `since` by which every cell reported a
        stopped wheel (each cell's newest report counts); None if not yet."""
        rate = np.full(N, math.nan)
        for msg in self.states.snapshot():
            stamp = stamp_to_seconds(msg.header.stamp)
            _, _, _, w, present = CODEC.unpack(msg)
            rate[present] = w[present]
            if stamp > since and np.all(rate == 0.0):
                return stamp
        return None

    # ---------------------------------------------------------------- diagnostics and services

    def status(self, name: str) -> dict[str, str] | None:
        """The newest /diagnostics status called `name`: its level, message and values."""
        for array in reversed(self.diagnostics.snapshot()):
            for status in array.status:
                if status.name == name:
                    values = {kv.key: kv.value for kv in status.values}
                    return {"level": str(status.level[0]), "message": status.message, **values}
        return None

    def wait_status(
        self, name: str, check: Callable[[dict[str, str]], bool], what: str, timeout: float = 10
    ) -> None:
        self.wait(lambda: (s := self.status(name)) is not None and check(s), timeout, what)

    def call(self, service_type: Any, name: str, request: Any, timeout: float = 10) -> Any:
        client = self.g.probe.node.create_client(service_type, name)
        try:
            self.wait(lambda: client.wait_for_service(timeout_sec=0.1), 20, f"service {name}")
            future = client.call_async(request)
            self.wait(future.done, timeout, f"the answer of {name}")
            return future.result()
        finally:
            self.g.probe.node.destroy_client(client)

    def set_parameter(self, node: str, name: str, value: ParameterValue) -> tuple[bool, str]:
        request = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        result = self.call(SetParameters, f"/{node}/set_parameters", request).results[0]
        return result.successful, result.reason

    def set_integer_array(self, node: str, name: str, values: list[int]) -> None:
        value = ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY, integer_array_value=values)
        ok, reason = self.set_parameter(node, name, value)
        assert ok, reason
