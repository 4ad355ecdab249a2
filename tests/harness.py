"""Test-side ROS plumbing: an isolated ROS domain per test, a probe node spinning in a thread,
and a graph of real executables that is always ended."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from typing import Any

from fadm_core.graph import Graph, NodeSpec, isolated_environment, release_domain
from fadm_core.probe import Probe

RESEND_UNCOUNTED = 1.5  # s: longer than a diagnostics period, so a counted message is seldom sent twice


class RosGraph:
    """A graph of executables plus a probe, in a ROS domain of their own."""

    def __init__(self) -> None:
        self.env = isolated_environment()
        self.domain_id = int(self.env["ROS_DOMAIN_ID"])
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.graph = Graph(self.env)
        self.probe = Probe(self.domain_id)

    def start(self, package: str, executable: str, **overrides: Any) -> Any:
        if (package, executable) == ("fadm_sim", "sim"):
            # The file's default paces the sim for a person; a test runs it as fast as it goes unless it says.
            overrides = {"real_time_factor": 0.0, **overrides}
        return self.graph.start(NodeSpec(package, executable, overrides))

    def wait(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        self.graph.wait(condition, timeout, what)

    def send_until_counted(
        self,
        send: Callable[[], None],
        count: Callable[[], int],
        what: str,
        between: Callable[[], None] | None = None,
    ) -> None:
        """Call `send`, then `between` (if any) every 20 ms, until `count()` rises.

        A stream topic is read best effort: a reader starved on a busy host drops its oldest
        messages, by design. So `send` is called again every RESEND_UNCOUNTED s until counted."""
        before = count()
        sent = -math.inf

        def counted() -> bool:
            nonlocal sent
            if time.monotonic() - sent > RESEND_UNCOUNTED:
                send()
                sent = time.monotonic()
            if between is not None:
                between()
            time.sleep(0.02)
            return count() > before

        self.wait(counted, 10, what)

    def call(
        self, service_type: Any, name: str, request: Any, *, idempotent: bool, timeout: float = 10.0
    ) -> Any:
        """The answer of service `name` to `request`, within `timeout` s (`Probe.call`)."""
        return self.probe.call(service_type, name, request, self.wait, idempotent=idempotent, timeout=timeout)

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
            release_domain(self.domain_id)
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
