"""Benchmark: the controller node's latency, pose in to command out, across processes over DDS.

The real `controller` executable runs in a process of its own (config/fadm.yaml, wall time, a
goal set so that it tracks). This process publishes `object_pose` stamped with the wall time
of sending and receives `cell_commands`, which carry the stamp of the pose they answer; the
latency of a pose is the time from sending it to receiving its command, on one clock. It thus
includes both DDS hops and this side's deserialisation, and bounds the controller's own share
from above.

Cases:

* `rclpy echo (floor)`: bench/echo_node.py in the controller's place, answering each pose with
  a fixed command and nothing else: what any rclpy node costs here, side by side in the run;
* `latency`: one pose at a time (the next one once the answer is in, at most `pace` Hz),
  9 cells and 100x100 = 10^4 cells: median, p99, max. At 9 cells at two paces, 100 Hz (a
  camera) and 1 kHz (motion capture): on this VM a process idle for 10 ms takes some 0.25 ms
  longer to wake (the echo node shows it as much as the controller);
* `sustained`: poses at 1 kHz on a fixed schedule for `--seconds` s, as a 1 kHz motion-capture
  system would send them, with the controller's `rate_hz` at 1000: a cycle is late when its
  command arrives more than one period (1 ms) after the pose was sent, missed when it never
  arrives. The late ones are listed, and the controller's own count (its /diagnostics).

Both with config/fastdds.xml (a shared-memory segment large enough for 10^4 cells) unless
`--default-transport`.

    python bench/controller_latency.py [--seconds 60] [--poses 2000] [--json PATH]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

# Runnable from a clone without installing: the packages live in the source tree.
import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fadm_core.graph import Graph, NodeSpec, isolated_environment, release_domain
from fadm_core.messages import pose_to_msg, seconds_to_stamp
from fadm_core.node_runtime import (
    GOAL_QOS,
    LATCHED_QOS,
    STREAM_PUBLISH_QOS,
    STREAM_SUBSCRIBE_QOS,
)
from fadm_core.wire import header_stamp_ns

ROOT = Path(__file__).resolve().parents[1]

TARGETS_US = {"median": 300.0, "p99": 1000.0}  # at 9 cells
LATE_SHARE_TARGET = 0.001  # of the sustained cycles
GOAL = (0.0, 0.0, 0.0)


class Client:
    """This process's node, spun from the calling thread only (no second thread to contend with)."""

    def __init__(self, domain_id: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node("latency_bench", context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.answered: dict[int, float] = {}  # pose stamp (ns) -> time.monotonic() of its command
        self.goal_seen = False
        self.health: dict[str, str] = {}  # the controller's last /diagnostics values
        self.poses = self.node.create_publisher(PoseStamped, "object_pose", STREAM_PUBLISH_QOS)
        self.goals = self.node.create_publisher(PoseStamped, "goal_pose", GOAL_QOS)
        # Raw: the stamp is all this side needs, and a 10,000-cell command read in full would cost
        # this side 2 ms per message.
        self.node.create_subscription(
            JointState, "cell_commands", self._on_commands, STREAM_SUBSCRIBE_QOS, raw=True
        )
        self.node.create_subscription(PoseStamped, "controller/goal", self._on_goal, LATCHED_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_commands(self, data: bytes) -> None:
        self.answered.setdefault(header_stamp_ns(data), time.monotonic())

    def _on_goal(self, _: PoseStamped) -> None:
        self.goal_seen = True

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "controller":
                self.health = {item.key: item.value for item in status.values}

    def spin_until(self, deadline: float) -> None:
        while (left := deadline - time.monotonic()) > 0.0:
            self.executor.spin_once(timeout_sec=left)

    def send_pose(self, index: int) -> tuple[int, float]:
        """A pose near the goal (so that the law runs every time), stamped now: (stamp ns, sent at)."""
        stamp = seconds_to_stamp(time.time())
        pose = (0.05 * math.cos(index * 0.01), 0.05 * math.sin(index * 0.01), 0.1)
        msg = pose_to_msg(pose, stamp)
        sent = time.monotonic()
        self.poses.publish(msg)
        return stamp.sec * 1_000_000_000 + stamp.nanosec, sent

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def start_controller(graph: Graph, client: Client, spec: NodeSpec) -> None:
    graph.start(spec)
    goal = pose_to_msg(GOAL, seconds_to_stamp(0.0))
    deadline = time.monotonic() + 60.0
    while not client.goal_seen:
        if time.monotonic() > deadline or graph.dead():
            raise RuntimeError(f"the controller did not take the goal\n{graph.output()}")
        client.goals.publish(goal)
        client.spin_until(time.monotonic() + 0.1)
    # Warm-up: discovery settles, the first messages allocate.
    for index in range(200):
        client.send_pose(index)
        client.spin_until(time.monotonic() + 0.005)
    # As the nodes do (node_runtime.run): collections must not walk rclpy's objects mid-run.
    gc.collect()
    gc.freeze()


def percentiles_us(latencies_s: list[float]) -> dict[str, float]:
    values = np.array(latencies_s) * 1e6
    return {
        "median_us": float(np.median(values)),
        "p99_us": float(np.percentile(values, 99)),
        "max_us": float(values.max()),
        "min_us": float(values.min()),
    }


def ping_pong(client: Client, poses: int, rate_hz: float) -> dict[str, Any]:
    latencies, missed = [], 0
    for index in range(poses):
        stamp, sent = client.send_pose(index)
        deadline = sent + 1.0
        while stamp not in client.answered and time.monotonic() < deadline:
            client.executor.spin_once(timeout_sec=deadline - time.monotonic())
        if stamp in client.answered:
            latencies.append(client.answered[stamp] - sent)
        else:
            missed += 1
        client.spin_until(sent + 1.0 / rate_hz)
    return {"poses": poses, "pace_hz": rate_hz, "missed": missed, **percentiles_us(latencies)}


def sustained(client: Client, seconds: float, rate_hz: float) -> dict[str, Any]:
    period = 1.0 / rate_hz
    sent: list[tuple[int, float]] = []
    begin = time.monotonic() + 0.01
    count = int(seconds * rate_hz)
    for index in range(count):
        client.spin_until(begin + index * period)
        sent.append(client.send_pose(index))
    client.spin_until(time.monotonic() + 1.5)  # the last answers, and a /diagnostics after them
    latencies, late, missed = [], [], 0
    for index, (stamp, at) in enumerate(sent):
        answered = client.answered.get(stamp)
        if answered is None:
            missed += 1
            continue
        latency = answered - at
        latencies.append(latency)
        if latency > period:
            late.append({"cycle": index, "t_s": round(at - begin, 4), "latency_us": round(latency * 1e6, 1)})
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "cycles": count,
        "late": len(late),
        "missed": missed,
        "late_share": (len(late) + missed) / count,
        "late_cycles": late[:50],
        "controller_says": {
            key: client.health.get(key)
            for key in ("cycles", "late_cycles", "last_late_cycle", "longest_cycle_ms")
        },
        **percentiles_us(latencies),
    }


class EchoSpec(NodeSpec):
    """bench/echo_node.py in the controller's place."""

    def command(self) -> list[str]:
        return [sys.executable, str(ROOT / "bench" / "echo_node.py")]


def run_case(
    cells: int, overrides: dict[str, Any], measure: Any, echo: bool, dds_profile: bool
) -> dict[str, Any]:
    env = isolated_environment(dds_profile=dds_profile)
    domain = int(env["ROS_DOMAIN_ID"])
    client = Client(domain)
    spec = (
        EchoSpec("fadm_control", "controller") if echo else NodeSpec("fadm_control", "controller", overrides)
    )
    try:
        with Graph(env) as graph:
            start_controller(graph, client, spec)
            cpu_before = graph.nodes["controller"].cpu_seconds() or 0.0
            wall_before = time.monotonic()
            result = measure(client)
            cpu = (graph.nodes["controller"].cpu_seconds() or 0.0) - cpu_before
            result["controller_cpu_share"] = cpu / (time.monotonic() - wall_before)
    finally:
        client.close()
        release_domain(domain)
    return {"cells": cells, "node": "rclpy echo (floor)" if echo else "controller", **result}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=2000, help="poses per latency case (9 cells)")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the 1 kHz run")
    parser.add_argument("--default-transport", action="store_true", help="without config/fastdds.xml")
    parser.add_argument(
        "--rates", type=float, nargs="+", default=[100.0, 1000.0], help="paces (Hz) of the 9-cell cases"
    )
    parser.add_argument(
        "--no-floor", action="store_true", help="without the rclpy echo node's cases (the floor)"
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    grid = {"grid.rows": 100, "grid.cols": 100}
    rows: list[dict[str, Any]] = []
    profile = not args.default_transport
    nodes = [False] if args.no_floor else [True, False]  # echo (the floor) first, then the controller
    latency_cases: list[tuple[int, dict[str, Any], int, float, bool]] = [
        (9, {}, args.poses, rate, echo) for rate in args.rates for echo in nodes
    ]
    latency_cases.append((10_000, grid, max(args.poses // 10, 10), 20.0, False))
    for cells, overrides, poses, rate, echo in latency_cases:
        result = run_case(cells, overrides, lambda c, p=poses, r=rate: ping_pong(c, p, r), echo, profile)
        rows.append({"case": "latency", **result})
    for echo in nodes:
        result = run_case(9, {"rate_hz": 1000.0}, lambda c: sustained(c, args.seconds, 1000.0), echo, profile)
        rows.append({"case": "sustained", **result})
    machine = f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}"
    print(
        "controller latency, pose sent -> command received, across processes; "
        f"{machine}, Python {sys.version.split()[0]}"
    )
    print("| case | node | cells | pace Hz | poses | median us | p99 us | max us | missed | late | CPU |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        count = row.get("poses", row.get("cycles"))
        late = row.get("late", "-")
        pace = row.get("pace_hz", row.get("rate_hz"))
        print(
            f"| {row['case']} | {row['node']} | {row['cells']} | {pace:g} | {count} | "
            f"{row['median_us']:.0f} | {row['p99_us']:.0f} | {row['max_us']:.0f} | {row['missed']} | "
            f"{late} | {100 * row['controller_cpu_share']:.0f}% |"
        )
    print()
    for nine in (r for r in rows if r["case"] == "latency" and r["cells"] == 9 and r["node"] == "controller"):
        print(
            f"9 cells, one pose at a time at {nine['pace_hz']:g} Hz: median {nine['median_us']:.0f} us "
            f"(target < {TARGETS_US['median']:.0f}), p99 {nine['p99_us']:.0f} us "
            f"(target < {TARGETS_US['p99']:.0f})"
        )
    run = rows[-1]
    print(
        f"1 kHz for {run['seconds']:g} s: {run['late']} late and {run['missed']} missed of {run['cycles']} "
        f"({100 * run['late_share']:.3f}%, target < {100 * LATE_SHARE_TARGET:g}%)"
    )
    for cycle in run["late_cycles"][:10]:
        print(f"  late: cycle {cycle['cycle']} at {cycle['t_s']} s, {cycle['latency_us']} us")
    said = run["controller_says"]
    print(
        f"the controller's own count (its /diagnostics, warm-up included): {said['cycles']} cycles, "
        f"{said['late_cycles']} late, longest {said['longest_cycle_ms']} ms; "
        f"last late: {said['last_late_cycle']}"
    )
    if args.json:
        args.json.write_text(json.dumps({"targets_us": TARGETS_US, "results": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
