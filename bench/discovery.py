"""Benchmark: how long a node that joins a running graph waits before it hears the graph.

A publisher runs in a process of its own; `--nodes` subscriber processes then join its domain one
after another (discovery kept to this machine, as in every isolated graph), each one timing from
its node's creation to the publisher's first message. Twice: with config/fastdds.xml, as the
experiment runner, the benchmarks and the tests run (`isolated_environment`), and with Fast DDS's
defaults. Prints the median, 90th percentile and max wait of each.

    python bench/discovery.py [--nodes 20] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from std_msgs.msg import Empty

from fadm_core.graph import isolated_environment, release_domain

TOPIC = "discovery_bench"


def join() -> None:
    """A subscriber: prints the s from its node's creation to the first message."""
    rclpy.init()
    node = rclpy.create_node("joiner")
    created = time.monotonic()
    heard: list[float] = []
    node.create_subscription(Empty, TOPIC, lambda _: heard.append(time.monotonic()), 10)
    while not heard:
        rclpy.spin_once(node, timeout_sec=0.005)
    print(heard[0] - created, flush=True)
    node.destroy_node()
    rclpy.shutdown()


def publish(nodes: int) -> None:
    """The publisher: starts `nodes` joiners one after another, prints each one's wait (s)."""
    rclpy.init()
    node = rclpy.create_node("graph")
    publisher = node.create_publisher(Empty, TOPIC, 10)
    for _ in range(nodes):
        joiner = subprocess.Popen([sys.executable, __file__, "--join"], stdout=subprocess.PIPE, text=True)
        while joiner.poll() is None:
            publisher.publish(Empty())
            rclpy.spin_once(node, timeout_sec=0.01)
        assert joiner.stdout is not None
        print(joiner.stdout.read().strip(), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def run_case(nodes: int, dds_profile: bool) -> list[float]:
    env = isolated_environment(dds_profile=dds_profile)
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--publish", str(nodes)],
            env=env,
            check=True,
            capture_output=True,
            text=True,
            timeout=30.0 * nodes,
        ).stdout
    finally:
        release_domain(int(env["ROS_DOMAIN_ID"]))
    return [float(line) for line in out.split()]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=20, help="joiners per case")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--join", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--publish", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.join:
        join()
        return 0
    if args.publish is not None:
        publish(args.publish)
        return 0
    rows: list[dict[str, Any]] = []
    print("| Fast DDS profile | joiners | median s | p90 s | max s |")
    print("|---|---:|---:|---:|---:|")
    for name, profile in (("config/fastdds.xml", True), ("defaults", False)):
        waits = np.array(run_case(args.nodes, profile))
        row = {
            "profile": name,
            "joiners": len(waits),
            "median_s": float(np.median(waits)),
            "p90_s": float(np.percentile(waits, 90)),
            "max_s": float(waits.max()),
        }
        rows.append(row)
        print(f"| {name} | {len(waits)} | {row['median_s']:.2f} | {row['p90_s']:.2f} | {row['max_s']:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
