"""A test rig for the hardware path: `board_emulator` and `serial_driver` as processes over a real
pty, and the probe playing the controller (it publishes `cell_commands`) and the operator; or, with
`ClosedLoop`, the same hardware closed through `sim` and `controller`, the probe disturbing the
object and watching it converge.

Two views of the wheels: `Rig.states` is what the driver reads from the boards (`cell_states`),
`Rig.truth` what the emulated boards really do (`ground_truth/cell_states`, published by the
board_emulator process even while no driver reads them)."""

from __future__ import annotations

import itertools
import math
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState

from fadm_control.experiment import PAPER_GOAL, Pose
from fadm_control.hil import hardware
from fadm_core.config import ControllerConfig, SharedConfig, node_defaults
from fadm_core.graph import NodeSpec
from fadm_core.law import pose_error
from fadm_core.messages import JointCodec, pose_from_msg, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, LATCHED_QOS, STREAM_PUBLISH_QOS, STREAM_SUBSCRIBE_QOS
from fadm_core.probe import Inbox
from fadm_drivers.driver_config import DriverConfig

from harness import RosGraph

SHARED = SharedConfig.from_params(node_defaults("serial_driver"))
DRIVER = DriverConfig.from_params(node_defaults("serial_driver"))
CONTROLLER = ControllerConfig.from_params(node_defaults("controller"))
N = SHARED.layout.count
CODEC = JointCodec(N)
LIMITS = SHARED.limits
# s of slack in every timing bound: a bus cycle, DDS both ways, and the scheduling of up to five
# processes on a two-core machine. Unloaded, a bound is met with 0.1 s to spare or more; with
# other work on the machine a stop was once seen 0.2 s later (a board emulator starved of CPU).
# Longer stalls of the driver and the emulator together (seen: up to 0.35 s, on a loaded machine
# and in the seconds after a process of the graph was killed) are measured (`Rig.frozen`) and
# allowed for on top.
JITTER = 0.25
FROZEN = DRIVER.watchdog_ms / 1000.0 - 2.0 / DRIVER.cycle_rate_hz
"""s: a driver quiet this long (starved, or the whole host standing still) may trip a watchdog on
its own: the last command before was up to a bus cycle old, and the gap is measured to a sample
period (the cycle's)."""
EMULATORS = ("board_emulator", "dxl_emulator")  # the executables that publish ground_truth/cell_states
MOVING = 2.0  # rad/s: a wheel turning at least this fast is driving the object
SETTLE_HOLD = 1.0  # s the true pose must stay within the goal tolerance to count as converged
STILL_FOR = 0.2  # s a true pose must stay unchanged for the object to count as at rest
AT_REST = 1e-9  # m or rad: what counts as unchanged


def stop_time(rate: float) -> float:
    """s for a wheel to stop from `rate` rad/s at the boards' acceleration limit."""
    return abs(rate) / LIMITS.wheel_accel_max


def stamped_after(inbox: Inbox, since: float, until: float = math.inf) -> list[Any]:
    """The messages of `inbox` stamped in (`since`, `until`] (s), oldest first.

    Walks back from the newest, so a wait that polls it costs what arrived since `since`, not the
    whole recording; the publishers stamp in order.
    """
    messages = inbox.snapshot()
    first = len(messages)
    while first > 0 and stamp_to_seconds(messages[first - 1].header.stamp) > since:
        first -= 1
    return [m for m in messages[first:] if stamp_to_seconds(m.header.stamp) <= until]


class Rig:
    """The hardware side of the graph (emulators first), with the probe's publishers and inboxes."""

    def __init__(self, rosgraph: RosGraph, specs: list[NodeSpec], *, wait_for_states: bool = True) -> None:
        self.g = rosgraph
        probe = rosgraph.probe
        self.commands = probe.publisher(JointState, "cell_commands", STREAM_PUBLISH_QOS)
        self.states = probe.subscribe(JointState, "cell_states", STREAM_SUBSCRIBE_QOS)
        self.truth = probe.subscribe(JointState, "ground_truth/cell_states", STREAM_SUBSCRIBE_QOS)
        self.diagnostics = probe.subscribe(DiagnosticArray, "/diagnostics", 10)
        self.specs = specs
        for spec in specs:
            rosgraph.graph.start(spec)
        if wait_for_states:
            self.wait(lambda: bool(self.reported().all()), 30, "cell_states of every cell")
            if any(spec.executable in EMULATORS for spec in specs):
                # Discovery of each pair of processes is its own: the emulator's truth may come
                # seconds after the driver's states, and a wait on the truth would take that for a delay.
                self.wait(lambda: bool(self.reported(source=self.truth).all()), 30, "the truth of every cell")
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

    def start(self, node: str) -> None:
        """Start the rig's node `node` again (after `kill`), as it was started the first time."""
        self.g.graph.start(next(spec for spec in self.specs if spec.node_name == node))

    def kill(self, node: str) -> float:
        """SIGKILL `node` (no last words: no stop command, no port closed); the wall time (s) just
        before. The graph forgets it, so that a wait does not take its death for a failure."""
        running = self.g.graph.nodes.pop(node)
        killed = time.time()
        running.signal(signal.SIGKILL)
        running.process.wait(timeout=10)
        return killed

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

    def reported(self, since: float = -math.inf, source: Inbox | None = None) -> np.ndarray:
        """(N,) bool: the cells some message of `source` (default: the driver's `cell_states`)
        stamped after `since` (s) carried."""
        seen = np.zeros(N, dtype=bool)
        for msg in (self.states if source is None else source).snapshot():
            if stamp_to_seconds(msg.header.stamp) > since:
                seen |= CODEC.unpack(msg)[4]
        return seen

    def reported_at(self, since: float) -> float | None:
        """Stamp (s) of the first `cell_states` after `since` by which every cell has been reported
        since then; None if not yet."""
        seen = np.zeros(N, dtype=bool)
        for msg in stamped_after(self.states, since):
            seen |= CODEC.unpack(msg)[4]
            if seen.all():
                return stamp_to_seconds(msg.header.stamp)
        return None

    def latest(self) -> tuple[np.ndarray, np.ndarray]:
        """(steer, wheel rate) per cell from the newest state of each, NaN if none yet."""
        steer, rate = np.full(N, math.nan), np.full(N, math.nan)
        for msg in self.states.snapshot()[-50:]:
            s, _, _, w, present = CODEC.unpack(msg)
            steer[present], rate[present] = s[present], w[present]
        return steer, rate

    def wheels_at(self, rate: float | np.ndarray, tolerance: float = 1e-3) -> bool:
        return bool(np.all(np.abs(self.latest()[1] - rate) <= tolerance))

    def stopped_at(self, since: float, source: Inbox | None = None) -> float | None:
        """Stamp (s) of the first message of `source` (default: the driver's `cell_states`) after
        `since` by which every cell has reported a stopped wheel since then (each cell's newest
        report counts); None if not yet."""
        rate = np.full(N, math.nan)
        for msg in stamped_after(self.states if source is None else source, since):
            _, _, _, w, present = CODEC.unpack(msg)
            rate[present] = w[present]
            if np.all(rate == 0.0):
                return stamp_to_seconds(msg.header.stamp)
        return None

    def frozen(self, since: float, until: float) -> float:
        """The longest time (s) within (`since`, `until`] in which neither the emulator sampled its
        boards (`ground_truth/cell_states`) nor the driver published `cell_states`: the host, or
        both processes, stood still."""
        return longest_gap((self.truth, self.states), since, until)

    def quiet(self, since: float, until: float) -> float:
        """The longest time (s) within (`since`, `until`] in which the driver published no
        `cell_states`, which come from its bus cycles: the boards heard no command meanwhile."""
        return longest_gap((self.states,), since, until)

    def wait_stopped(self, since: float, what: str, source: Inbox | None = None, timeout: float = 5) -> float:
        """Wait for `stopped_at(since, source)`; that stamp (s)."""
        self.wait(lambda: self.stopped_at(since, source) is not None, timeout, what)
        stopped = self.stopped_at(since, source)
        assert stopped is not None
        return stopped

    def wait_reported(self, since: float, what: str, timeout: float = 10) -> float:
        """Wait for `reported_at(since)`; that stamp (s)."""
        self.wait(lambda: self.reported_at(since) is not None, timeout, what)
        reported = self.reported_at(since)
        assert reported is not None
        return reported

    def peak_wheel_rate(
        self, since: float, until: float = math.inf, source: Inbox | None = None, cells: Any = slice(None)
    ) -> float:
        """The largest |wheel rate| (rad/s) of `cells` in the messages of `source` (default: the
        driver's `cell_states`) stamped in (`since`, `until`]; NaN if none reported."""
        peak = math.nan
        for msg in stamped_after(self.states if source is None else source, since, until):
            _, _, _, w, present = CODEC.unpack(msg)
            rates = np.abs(w[cells][present[cells]])
            if rates.size:
                peak = float(np.fmax(peak, rates.max()))
        return peak

    # ---------------------------------------------------------------- diagnostics and services

    def status(self, name: str, since: float = -math.inf) -> dict[str, str] | None:
        """The newest /diagnostics status called `name` stamped after `since` (s): its level,
        message and values."""
        for array in reversed(stamped_after(self.diagnostics, since)):
            for status in array.status:
                if status.name == name:
                    values = {kv.key: kv.value for kv in status.values}
                    return {"level": str(status.level[0]), "message": status.message, **values}
        return None

    def wait_status(
        self,
        name: str,
        check: Callable[[dict[str, str]], bool],
        what: str,
        timeout: float = 10,
        since: float = -math.inf,
    ) -> dict[str, str]:
        """Wait for a status `name` stamped after `since` that passes `check`; that status."""
        self.wait(lambda: (s := self.status(name, since)) is not None and check(s), timeout, what)
        status = self.status(name, since)
        assert status is not None
        return status

    def next_status(self, name: str, since: float, timeout: float = 10) -> dict[str, str]:
        """The newest status `name` stamped after `since` (s), once there is one."""
        return self.wait_status(name, lambda _: True, f"a status {name!r} after {since:.3f}", timeout, since)

    def watchdog_trips(self, since: float) -> dict[int, int]:
        """Every board's own watchdog trip count, from the emulator's diagnostics stamped after `since`."""
        return {
            board: int(self.next_status(f"board_emulator: board {board}", since)["watchdog_trips"])
            for board in DRIVER.board_ids
        }

    def assert_watchdog_trips(
        self, before: dict[int, int], added: Mapping[int, int], since: float, until: float
    ) -> dict[int, int]:
        """That each board's watchdog tripped `added[board]` (default 0) times more than `before`
        within (`since`, `until`]; only a driver quiet for FROZEN s meanwhile may add trips of its
        own. The counts after."""
        after = self.watchdog_trips(until)
        expected = {board: count + added.get(board, 0) for board, count in before.items()}
        if after != expected:
            # A driver starved alone (its bus process) trips them as surely as a host standing still.
            quiet = self.quiet(since, time.time())  # up to the counts' own stamps and beyond
            assert quiet >= FROZEN and all(after[b] >= expected[b] for b in after), (
                f"watchdog trips {after}, expected {expected}; the driver was quiet {quiet:.3f} s at most"
            )
            print(f"watchdog trips {after}, expected {expected}: the driver was quiet {quiet:.3f} s")
        return after

    def call(
        self, service_type: Any, name: str, request: Any, *, idempotent: bool, timeout: float = 10
    ) -> Any:
        return self.g.call(service_type, name, request, idempotent=idempotent, timeout=timeout)

    def set_parameter(self, node: str, name: str, value: ParameterValue) -> tuple[bool, str]:
        request = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
        result = self.call(SetParameters, f"/{node}/set_parameters", request, idempotent=True).results[0]
        return result.successful, result.reason

    def set_integer_array(self, node: str, name: str, values: list[int]) -> None:
        value = ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY, integer_array_value=values)
        ok, reason = self.set_parameter(node, name, value)
        assert ok, reason

    def set_double(self, node: str, name: str, value: float) -> None:
        ok, reason = self.set_parameter(
            node, name, ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        )
        assert ok, reason


@dataclass(frozen=True)
class Settled:
    """How the object converged: after `seconds` s, within (`error_xy` m, `error_yaw` rad) of the goal."""

    seconds: float
    error_xy: float
    error_yaw: float

    def __str__(self) -> str:
        error = f"{self.error_xy * 1e3:.2f} mm, {self.error_yaw * 1e3:.2f} mrad"
        return f"settled in {self.seconds:.2f} s to {error}"


class ClosedLoop:
    """The rig's hardware closed through `sim` (`actuators: external`) and `controller`, as in
    `make hil`: the object heads for `goal` from `start`; the test disturbs it and watches it."""

    def __init__(self, rig: Rig, start: Pose, goal: Pose = PAPER_GOAL) -> None:
        self.rig = rig
        self.goal = goal
        probe = rig.g.probe
        self.poses = probe.subscribe(PoseStamped, "ground_truth/object_pose", STREAM_SUBSCRIBE_QOS)
        self.commands = probe.subscribe(JointState, "cell_commands", STREAM_SUBSCRIBE_QOS)
        accepted = probe.subscribe(PoseStamped, "controller/goal", LATCHED_QOS)
        goal_pub = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
        self._teleport = probe.publisher(PoseStamped, "sim/set_object_pose", 10)
        graph = rig.g.graph
        graph.start(NodeSpec("fadm_sim", "sim", {"actuators": "external", "initial_pose": list(start)}))
        graph.start(NodeSpec("fadm_control", "controller"))

        def goal_accepted() -> bool:
            goal_pub.publish(pose_to_msg(goal, seconds_to_stamp(0.0)))
            time.sleep(0.05)
            return accepted.last() is not None

        rig.wait(goal_accepted, 30, "the controller to accept the goal")
        rig.wait(lambda: self.poses.last() is not None, 30, "the sim's first true pose")

    def pose(self) -> Pose:
        """The object's newest true pose."""
        last = self.poses.last()
        assert last is not None, "no true pose from the sim yet"
        return pose_from_msg(last)

    def wait_at_rest(self, what: str, timeout: float = 5.0) -> Pose:
        """The true pose once it has stayed the same for STILL_FOR s, over at least two new
        messages: the sim moves the object by the drive states the driver reports, so it comes to
        rest only once it has heard the stop, later than the boards' own states on a busy host."""
        seen, heard, since = self.pose(), len(self.poses), time.monotonic()

        def still() -> bool:
            nonlocal seen, heard, since
            now = self.pose()
            if max(abs(a - b) for a, b in zip(now, seen, strict=True)) > AT_REST:
                seen, heard, since = now, len(self.poses), time.monotonic()
                return False
            return time.monotonic() - since >= STILL_FOR and len(self.poses) >= heard + 2

        self.rig.wait(still, timeout, what)
        return seen

    def error(self) -> tuple[float, float]:
        """(m, rad): distance and |yaw difference| of the newest true pose from the goal."""
        ex, ey, eyaw = pose_error(self.pose(), self.goal)
        return math.hypot(ex, ey), abs(eyaw)

    def within_tolerance(self) -> bool:
        error_xy, error_yaw = self.error()
        return error_xy <= CONTROLLER.goal_tolerance_xy and error_yaw <= CONTROLLER.goal_tolerance_yaw

    def driving(self) -> bool:
        """Whether some board's wheel (the boards' truth) turns at least MOVING rad/s."""
        return self.rig.peak_wheel_rate(time.time() - 0.1, source=self.rig.truth) >= MOVING

    def disturb(self, pose: Pose) -> None:
        """Teleport the object to `pose`; return once the boards' wheels drive it back."""
        self._teleport.publish(pose_to_msg(pose, seconds_to_stamp(time.time())))
        self.rig.wait(
            lambda: math.dist(self.pose()[:2], pose[:2]) < 0.01 and self.driving(),
            10,
            f"the object teleported to {pose} and the wheels driving it back",
        )

    def settling_timeout(self) -> float:
        """s to wait for the object to settle from where it is now: twice what the ideal rigid motion
        of the law takes (each error decays as exp(-k t)) to reach the tolerance, plus the wheels'
        spin-up and the hold. A time-out, not a bound: the tests report the time it took."""
        ex, ey, eyaw = pose_error(self.pose(), self.goal)
        decay = max(
            math.log(max(abs(e) / tolerance, 1.0)) / k
            for e, tolerance, k in (
                (ex, CONTROLLER.goal_tolerance_xy, CONTROLLER.k1),
                (ey, CONTROLLER.goal_tolerance_xy, CONTROLLER.k2),
                (eyaw, CONTROLLER.goal_tolerance_yaw, CONTROLLER.k3),
            )
        )
        return 2.0 * decay + 1.0 + SETTLE_HOLD

    def converge(self, what: str) -> Settled:
        """Wait until the true pose has stayed within the controller's goal tolerance for SETTLE_HOLD s;
        how long that took from now, and the error at the end."""
        start = time.monotonic()
        inside_since: float | None = None

        def settled() -> bool:
            nonlocal inside_since
            now = time.monotonic()
            if not self.within_tolerance():
                inside_since = None
            elif inside_since is None:
                inside_since = now
            return inside_since is not None and now - inside_since >= SETTLE_HOLD

        self.rig.wait(settled, self.settling_timeout(), f"the object to converge {what}")
        assert inside_since is not None
        return Settled(inside_since - start, *self.error())


def longest_gap(inboxes: Sequence[Inbox], since: float, until: float) -> float:
    """The longest time (s) within (`since`, `until`] between the stamps of the messages of `inboxes`."""
    stamps = sorted(
        stamp_to_seconds(m.header.stamp) for inbox in inboxes for m in stamped_after(inbox, since, until)
    )
    bounds = [since, *stamps, until]
    return max(b - a for a, b in itertools.pairwise(bounds))
