"""`fadm record`: record topics to a rosbag2 MCAP folder, as `ros2 bag record -s mcap` does.

Each topic is subscribed once a publisher of it is seen, with its type from the graph and a QoS
that matches every publisher (reliable only if all of them are, transient local only if all of
them are, so a latched goal is recorded too); messages are stored as received (raw CDR). Ends
on Ctrl-C or SIGTERM with a complete bag; a killed recording keeps all but its last
FLUSH_PERIOD s, and `fadm record --recover BAG` turns it into a complete bag.
"""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fadm_control.tools import ToolError, probe
from fadm_control.tools.bag import FLUSH_PERIOD, BagWriter, Topic, message_class, qos_dict, recover
from fadm_core.probe import Probe
from fadm_core.stop_signals import stop_on_signals

DEFAULT_TOPICS = (
    "object_pose",
    "goal_pose",
    "cell_commands",
    "cell_states",
    "ground_truth/object_pose",
    "controller/tracking_error",
    "controller/goal",
    "/diagnostics",
)
DISCOVERY_PERIOD = 0.1  # s between two looks for the publishers of topics not yet recorded
DEPTH = 1000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "topics", nargs="*", default=list(DEFAULT_TOPICS), help=f"default: {' '.join(DEFAULT_TOPICS)}"
    )
    parser.add_argument(
        "-o", "--output", type=Path, help="bag folder to create (default rosbag2_<date>-<time>)"
    )
    parser.add_argument(
        "--recover",
        type=Path,
        metavar="BAG",
        help="rewrite a killed recording into a complete bag (at -o, default BAG_recovered) and exit",
    )


class Recorder:
    """Subscribes each wanted topic as soon as it has publishers, writing what comes into the bag."""

    def __init__(self, node: Probe, bag: BagWriter, topics: list[str]) -> None:
        self.node = node
        self.bag = bag
        self.waiting = {node.node.resolve_topic_name(topic) for topic in topics}

    def discover(self) -> None:
        for name in sorted(self.waiting):
            publishers = self.node.node.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            types = {info.topic_type for info in publishers}
            type_name = publishers[0].topic_type
            if len(types) > 1:
                print(
                    f"{name}: publishers disagree on its type ({', '.join(sorted(types))}); using {type_name}"
                )
            offered = [info.qos_profile for info in publishers if info.topic_type == type_name]
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
            latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=DEPTH,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.waiting.discard(name)
            try:
                message_type = message_class(type_name)
            except ToolError as exc:
                print(f"not recording {name}: {exc}", flush=True)
                continue
            topic = self.bag.add_topic(
                Topic(name, type_name, [qos_dict(q) for q in offered], str(publishers[0].topic_type_hash))
            )

            def store(data: bytes, topic: Topic = topic) -> None:
                self.bag.write(topic, data, time.time_ns())

            self.node.node.create_subscription(message_type, name, store, qos, raw=True)
            print(f"recording {name} ({type_name}, {qos.reliability.name.lower()})", flush=True)


def run(args: argparse.Namespace) -> int:
    if args.recover is not None:
        target = args.output or args.recover.with_name(args.recover.name + "_recovered")
        bag = recover(args.recover, target)
        print(f"recovered {bag.message_count} messages into {target}")
        return 0
    directory = args.output or Path(time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
    stop = stop_on_signals((signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    bag = BagWriter(directory)
    try:
        with probe("fadm_record") as node:
            recorder = Recorder(node, bag, args.topics)
            print(f"recording into {directory}; Ctrl-C stops", flush=True)
            next_flush = time.monotonic() + FLUSH_PERIOD
            while not stop.wait(DISCOVERY_PERIOD):
                recorder.discover()
                if time.monotonic() >= next_flush:
                    bag.flush()
                    next_flush += FLUSH_PERIOD
            if recorder.waiting:
                print(f"never published: {', '.join(sorted(recorder.waiting))}")
    finally:
        bag.close()
    print(f"wrote {bag.message_count} messages to {directory}", flush=True)
    return 0
