"""Test-side ROS plumbing: an isolated ROS domain per test, a probe node spinning in a thread,
and a graph of real executables that is always ended."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from fadm_control.graph import Graph, NodeSpec, isolated_environment

Condition = Callable[[], bool]


@dataclass
class Inbox:
    """Messages received on one topic, with their wall receipt times (time.monotonic)."""

    messages: list[Any] = field(default_factory=list)
    received: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, msg: Any) -> None:
        with self.lock:
            self.messages.append(msg)
            self.received.append(time.monotonic())

    def last(self) -> Any:
        with self.lock:
            return self.messages[-1] if self.messages else None

    def snapshot(self) -> list[Any]:
        with self.lock:
            return list(self.messages)

    def clear(self) -> None:
        with self.lock:
            self.messages.clear()
            self.received.clear()

    def __len__(self) -> int:
        return len(self.messages)


class Probe:
    """The test's own node in the graph's domain, spun in a background thread."""

    def __init__(self, domain_id: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, msg_type: Any, topic: str, qos: QoSProfile | int = 10) -> Inbox:
        inbox = Inbox()
        self.node.create_subscription(msg_type, topic, inbox.add, qos)
        return inbox

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile | int = 10) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


class RosGraph:
    """A graph of executables plus a probe, in a ROS domain of their own."""

    def __init__(self) -> None:
        self.env = isolated_environment()
        self.domain_id = int(self.env["ROS_DOMAIN_ID"])
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.graph = Graph(self.env)
        self.probe = Probe(self.domain_id)

    def start(self, package: str, executable: str, **overrides: Any) -> Any:
        return self.graph.start(NodeSpec(package, executable, overrides))

    def wait(self, condition: Condition, timeout: float, what: str) -> None:
        """Wait for `condition`; fail with `what` and the output when it does not come or a node dies."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return
            dead = self.graph.dead()
            if dead:
                names = ", ".join(f"{n.name} (exit {n.process.returncode})" for n in dead)
                raise AssertionError(f"{names} died while waiting for {what}\n{self.graph.output()}")
            time.sleep(0.02)
        if not condition():
            raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{self.graph.output()}")

    def wait_for_subscribers(self, publisher: Any, count: int = 1, timeout: float = 20.0) -> None:
        self.wait(
            lambda: publisher.get_subscription_count() >= count,
            timeout,
            f"{count} subscriber(s) on {publisher.topic_name}",
        )

    def close(self) -> dict[str, int]:
        try:
            self.probe.close()
        finally:
            statuses = self.graph.stop()
        return statuses


def ros_graph() -> Iterator[RosGraph]:
    graph = RosGraph()
    try:
        yield graph
    finally:
        statuses = graph.close()
        leftover = [n.name for n in graph.graph.nodes.values() if n.process.poll() is None]
        assert not leftover, f"processes left running: {leftover}"
        del statuses
