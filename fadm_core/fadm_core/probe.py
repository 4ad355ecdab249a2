"""An in-process observer node for tools and tests: records topics, publishes goals and poses.

It runs in a context of its own (its own ROS domain if asked), spun in a background thread,
so a script can wait on what arrives without writing an executor loop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

RESEND_AFTER = 2.0  # s without an answer before an idempotent service request is sent again


@dataclass
class Inbox:
    """Messages received on one topic, with their wall receipt times (time.monotonic).

    With `decode`, `messages` holds them serialized and `last` and `snapshot` decode them.
    """

    messages: list[Any] = field(default_factory=list)
    received: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    decode: Callable[[bytes], Any] | None = None

    def add(self, msg: Any) -> None:
        with self.lock:
            self.messages.append(msg)
            self.received.append(time.monotonic())

    def last(self) -> Any:
        with self.lock:
            last = self.messages[-1] if self.messages else None
        return last if last is None or self.decode is None else self.decode(last)

    def snapshot(self) -> list[Any]:
        with self.lock:
            messages = list(self.messages)
        return messages if self.decode is None else [self.decode(m) for m in messages]

    def clear(self) -> None:
        with self.lock:
            self.messages.clear()
            self.received.clear()

    def __len__(self) -> int:
        return len(self.messages)


class Probe:
    """The test's own node in the graph's domain, spun in a background thread."""

    def __init__(self, domain_id: int, name: str = "probe") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(name, context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[str, Any] = {}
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

    def record(self, msg_type: Any, topic: str, qos: QoSProfile | int = 10) -> Inbox:
        """`subscribe`, keeping the messages serialized until they are read: a recording of a
        fast stream then costs a copy per message instead of a conversion to Python, and leaves
        the CPU to the graph (the experiment's pose streams come many times faster than real
        time)."""
        inbox = Inbox(decode=lambda data: deserialize_message(data, msg_type))
        self.node.create_subscription(msg_type, topic, inbox.add, qos, raw=True)
        return inbox

    def call(
        self,
        service_type: Any,
        name: str,
        request: Any,
        wait: Callable[[Callable[[], bool], float, str], None],
        *,
        idempotent: bool,
        timeout: float = 10.0,
    ) -> Any:
        """The answer of service `name` to `request`, waited for with `wait(condition, timeout,
        what)` (a Graph's, which also fails when a node dies).

        One client per service for the probe's life: a new client's request can reach a server
        that has not yet discovered the client's reply reader (for seconds on a loaded machine),
        and the answer is then lost. So an `idempotent` request is also sent again after every
        RESEND_AFTER s without an answer; others (a lifecycle transition) are sent once."""
        client = self._clients.get(name)
        if client is None:
            client = self._clients[name] = self.node.create_client(service_type, name)
        wait(lambda: client.wait_for_service(timeout_sec=0.1), 20, f"service {name}")
        future = client.call_async(request)
        resend_at = time.monotonic() + RESEND_AFTER

        def answered() -> bool:
            nonlocal future, resend_at
            if future.done():
                return True
            if idempotent and time.monotonic() >= resend_at:
                client.remove_pending_request(future)
                future = client.call_async(request)
                resend_at = time.monotonic() + RESEND_AFTER
            return False

        wait(answered, timeout, f"the answer of {name}")
        return future.result()

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile | int = 10) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
