"""`fadm goal` and `fadm tour`: send goal poses to the controller, optionally until it reaches them.

A goal is published on `goal_pose` reliable, as RViz's "2D Goal Pose" tool sends it, and also
transient local (which every subscriber matches) so that a recorder that joins late still gets
it; it is stamped with the wall clock so that it can be told from an earlier equal one. It
counts as accepted when the controller's latched `controller/goal` shows it (same pose, same
stamp), and as rejected when the controller's count of rejected goals in `/diagnostics` rises
meanwhile (with the reason it gives there), or when it does not show within ACCEPT_TIMEOUT s.
With --wait, the goal counts as reached when `controller/goal_reached` is true and either
turned true after the goal was accepted or stayed true over CONFIRM_UPDATES tracking-error
updates since (the controller publishes goal_reached only when it changes, so an old `true`
needs confirming).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

from fadm_control.tools import DIAGNOSTICS_QOS, EXIT_FAILED, EXIT_NO_GRAPH, EXIT_REJECTED, ToolError, probe
from fadm_core import yaml_files
from fadm_core.messages import FRAME, pose_from_msg, pose_to_msg, seconds_to_stamp
from fadm_core.node_runtime import LATCHED_QOS, STREAM_SUBSCRIBE_QOS
from fadm_core.probe import Inbox, Probe

DISCOVERY_TIMEOUT = 5.0  # s to find the controller
ACCEPT_TIMEOUT = 5.0  # s for controller/goal to show a goal
RESEND_PERIOD = 0.5  # s: discovery here can take seconds, so an unanswered goal is sent again
CONFIRM_UPDATES = 3
DEFAULT_TIMEOUT = 60.0  # s to reach a goal
PROGRESS_PERIOD = 1.0  # s between progress lines when the output is not a terminal
LIVE_PERIOD = 0.1  # s between updates of the progress line on a terminal
POLL = 0.02  # s
CONTROLLER_STATUS = "controller"  # the controller's DiagnosticStatus in /diagnostics
GOAL_PUBLISH_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)

TOUR_FORMAT = """\
tour file (YAML):
  degrees: false     # optional: yaw in degrees
  timeout: 60        # optional: default s per goal
  dwell: 0           # optional: s to stay at each goal once reached
  frame: table       # optional
  goals:             # in order; each waits until reached or its own timeout
    - {name: pick, x: 0.2, y: 0.1, yaw: 0.0}
    - {name: place, x: -0.2, y: 0.1, yaw: 1.57, timeout: 30}
"""


@dataclass(frozen=True)
class Goal:
    x: float  # m
    y: float  # m
    yaw: float  # rad
    timeout: float  # s
    name: str = ""
    frame: str = FRAME

    def describe(self) -> str:
        label = f"{self.name} " if self.name else ""
        return f"goal {label}({self.x:g} m, {self.y:g} m, {math.degrees(self.yaw):g} deg)"


def ros2_command(goal: Goal) -> str:
    """The equivalent `ros2 topic pub` line for a full ROS 2 install. `--keep-alive 3`: the command
    publishes once the controller's reader is known to it, which may be before the reader knows
    the command's writer; kept alive, the writer delivers the goal once it does."""
    msg = pose_to_msg((goal.x, goal.y, goal.yaw), seconds_to_stamp(0.0))
    q = msg.pose.orientation
    return (
        "ros2 topic pub --once --keep-alive 3 goal_pose geometry_msgs/msg/PoseStamped "
        f'"{{header: {{frame_id: {goal.frame}}}, pose: {{position: {{x: {goal.x!r}, y: {goal.y!r}, z: 0.0}}, '
        f'orientation: {{x: 0.0, y: 0.0, z: {q.z!r}, w: {q.w!r}}}}}}}"'
    )


class GoalSender:
    """Publishes goals and follows the controller's answer, over one probe node."""

    def __init__(self, node: Probe) -> None:
        self.node = node
        self.publisher = node.publisher(PoseStamped, "goal_pose", GOAL_PUBLISH_QOS)
        self.in_force = Inbox()
        self._in_force = node.node.create_subscription(
            PoseStamped, "controller/goal", self.in_force.add, LATCHED_QOS
        )
        self.reached = node.subscribe(Bool, "controller/goal_reached", LATCHED_QOS)
        self.errors = node.subscribe(Vector3Stamped, "controller/tracking_error", STREAM_SUBSCRIBE_QOS)
        # The controller's count of rejected goals and the last one's reason, as its /diagnostics
        # give them (at once on every rejection, else once a second), with their receipt times.
        self.rejections: list[tuple[float, int, str]] = []
        node.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, DIAGNOSTICS_QOS)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == CONTROLLER_STATUS:
                values = {v.key: v.value for v in status.values}
                with contextlib.suppress(KeyError, ValueError):
                    count = int(values["rejected_goals"])
                    self.rejections.append((time.monotonic(), count, values["last_rejected_goal"]))

    def rejected_since(self, sent: float) -> str | None:
        """The controller's reason, if it rejected a goal after the first send at `sent`
        (time.monotonic()): its count rose over what it was before, or, with nothing heard before,
        between two reports heard since (each resend of a rejected goal is rejected again)."""
        heard = list(self.rejections)  # appended to by the probe's thread
        before = [count for at, count, _ in heard if at < sent]
        since = [(count, reason) for at, count, reason in heard if at >= sent]
        if not since:
            return None
        baseline = before[-1] if before else since[0][0]
        count, reason = since[-1]
        return reason if count > baseline else None

    def controller_present(self) -> bool:
        graph = self.node.node
        return graph.count_publishers("controller/goal") > 0 and graph.count_subscribers("goal_pose") > 0

    def find_controller(self) -> None:
        deadline = time.monotonic() + DISCOVERY_TIMEOUT
        graph = self.node.node
        while time.monotonic() < deadline:
            # Every subscriber the graph knows of must be matched, or the goal may miss the controller,
            # and so must the controller's goal, or its answer may come too late.
            matched = self.publisher.get_subscription_count() >= graph.count_subscribers("goal_pose")
            if self.controller_present() and matched and self._in_force.get_publisher_count() > 0:
                return
            time.sleep(POLL)
        raise ToolError(
            f"no controller running in ROS domain {self.node.context.get_domain_id()}: nothing "
            f"publishes controller/goal and subscribes goal_pose after {DISCOVERY_TIMEOUT:g} s "
            "(start one with `fadm bringup sim`, in the same ROS_DOMAIN_ID)",
            EXIT_NO_GRAPH,
        )

    def send(self, goal: Goal) -> float:
        """Publish `goal`; wait until the controller shows it; the wall time it was accepted at."""
        msg = pose_to_msg((goal.x, goal.y, goal.yaw), seconds_to_stamp(time.time()))
        msg.header.frame_id = goal.frame
        sent = time.monotonic()
        deadline = sent + ACCEPT_TIMEOUT
        resend = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= resend:
                # The same message each time (same stamp): the controller takes it once more, harmlessly.
                self.publisher.publish(msg)
                resend = time.monotonic() + RESEND_PERIOD
            shown = self.in_force.last()
            if shown is not None and shown.header.stamp == msg.header.stamp:
                x, y, yaw = pose_from_msg(shown)
                print(f"{goal.describe()}: accepted as ({x:.4f}, {y:.4f}, {yaw:.4f})", flush=True)
                return time.monotonic()
            reason = self.rejected_since(sent)
            if reason is not None:
                raise ToolError(f"{goal.describe()} rejected by the controller: {reason}", EXIT_REJECTED)
            time.sleep(POLL)
        raise ToolError(
            f"{goal.describe()} rejected: controller/goal did not show it within {ACCEPT_TIMEOUT:g} s "
            "(outside the table, another frame than 'table', or not finite: the controller's log says)",
            EXIT_REJECTED,
        )

    def wait_reached(self, goal: Goal, accepted: float) -> None:
        """Until controller/goal_reached confirms `goal`, with a live progress line; ToolError on timeout."""
        seen_errors = len(self.errors)
        seen_reached = len(self.reached)
        deadline = accepted + goal.timeout
        live = sys.stdout.isatty()
        next_line = 0.0
        while True:
            now = time.monotonic()
            latest = self.reached.last()
            if latest is not None and latest.data:
                turned = len(self.reached) > seen_reached
                if turned or len(self.errors) - seen_errors >= CONFIRM_UPDATES:
                    self._progress(goal, now - accepted, live, final=True)
                    print(f"{goal.describe()}: reached in {now - accepted:.2f} s", flush=True)
                    return
            if now >= deadline:
                self._progress(goal, now - accepted, live, final=True)
                raise ToolError(f"{goal.describe()}: not reached within {goal.timeout:g} s", EXIT_FAILED)
            if not self.controller_present():
                raise ToolError(f"{goal.describe()}: the controller went away", EXIT_NO_GRAPH)
            if now >= next_line:
                self._progress(goal, now - accepted, live, final=False)
                next_line = now + (LIVE_PERIOD if live else PROGRESS_PERIOD)
            time.sleep(POLL)

    def _progress(self, goal: Goal, elapsed: float, live: bool, final: bool) -> None:
        error = self.errors.last()
        if error is None:
            text = f"{elapsed:6.1f} s  waiting for the controller's tracking error"
        else:
            distance = math.hypot(error.vector.x, error.vector.y)
            angle = math.degrees(abs(error.vector.z))
            text = f"{elapsed:6.1f} s  distance {distance:.4f} m, angle {angle:.2f} deg to go"
        if live:
            sys.stdout.write("\r\x1b[K" + text + ("\n" if final else ""))
            sys.stdout.flush()
        elif not final:
            print(text, flush=True)


def run_goals(goals: list[Goal], wait: bool, dwell: float = 0.0) -> None:
    with probe("fadm_goal") as node:
        sender = GoalSender(node)
        sender.find_controller()
        for goal in goals:
            accepted = sender.send(goal)
            if wait:
                sender.wait_reached(goal, accepted)
                time.sleep(dwell)


def add_goal_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("x", type=float, help="m, frame table")
    parser.add_argument("y", type=float, help="m, frame table")
    parser.add_argument("yaw", type=float, help="rad (degrees with --degrees), counter-clockwise")
    parser.add_argument("--degrees", action="store_true", help="YAW is in degrees")
    parser.add_argument("--wait", action="store_true", help="wait until the controller reports it reached")
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        help=f"s to wait with --wait, from the goal's acceptance (default {DEFAULT_TIMEOUT:g})",
    )
    parser.add_argument("--frame", default=FRAME, help=f"frame_id of the goal (default {FRAME})")
    parser.add_argument(
        "--print-ros2", action="store_true", help="print the equivalent `ros2 topic pub` line and exit"
    )


def run_goal(args: argparse.Namespace) -> int:
    yaw = math.radians(args.yaw) if args.degrees else args.yaw
    goal = Goal(args.x, args.y, yaw, args.timeout, frame=args.frame)
    if args.print_ros2:
        print(ros2_command(goal))
        return 0
    run_goals([goal], args.wait)
    return 0


def add_tour_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="YAML file of goals (format below)")


def _number(entry: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    value = entry.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ToolError(f"{where}: {key!r} must be a number, got {value!r}")
    return float(value)


def load_tour(path: Path) -> tuple[list[Goal], float]:
    """The goals of a tour file and the dwell time (s); ToolError naming what is wrong."""
    if not path.is_file():
        raise ToolError(f"tour file not found: {path}")
    try:
        document = yaml_files.load(path.read_text())
    except yaml.YAMLError as exc:
        raise ToolError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(document, dict) or not isinstance(document.get("goals"), list) or not document["goals"]:
        raise ToolError(f"{path}: expected a mapping with a non-empty list 'goals'\n{TOUR_FORMAT}")
    unknown = set(document) - {"degrees", "timeout", "dwell", "frame", "goals"}
    if unknown:
        raise ToolError(f"{path}: unknown keys {sorted(unknown)}\n{TOUR_FORMAT}")
    degrees = document.get("degrees", False)
    if not isinstance(degrees, bool):
        raise ToolError(f"{path}: 'degrees' must be true or false, got {degrees!r}")
    timeout = _number(document, "timeout", str(path), DEFAULT_TIMEOUT)
    dwell = _number(document, "dwell", str(path), 0.0)
    frame = str(document.get("frame", FRAME))
    goals = []
    for index, entry in enumerate(document["goals"]):
        where = f"{path}: goal {index + 1}"
        if not isinstance(entry, dict):
            raise ToolError(f"{where}: expected a mapping with x, y, yaw, got {entry!r}")
        unknown = set(entry) - {"name", "x", "y", "yaw", "timeout"}
        if unknown:
            raise ToolError(f"{where}: unknown keys {sorted(unknown)} (known: name, x, y, yaw, timeout)")
        yaw = _number(entry, "yaw", where)
        goals.append(
            Goal(
                _number(entry, "x", where),
                _number(entry, "y", where),
                math.radians(yaw) if degrees else yaw,
                _number(entry, "timeout", where, timeout),
                str(entry.get("name", index + 1)),
                frame,
            )
        )
    return goals, dwell


def run_tour(args: argparse.Namespace) -> int:
    goals, dwell = load_tour(args.file)
    print(f"tour {args.file}: {len(goals)} goals", flush=True)
    run_goals(goals, wait=True, dwell=dwell)
    print(f"tour {args.file}: every goal reached", flush=True)
    return 0
