"""ROS plumbing every FADM node shares: parameters from `config/fadm.yaml`, validation, a clean life cycle."""

from __future__ import annotations

import faulthandler
import gc
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any, TypeVar, cast

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions

from fadm_core.config import refuse_fixed_changes
from fadm_core.params_file import load_params_document, node_defaults, section_parameters
from fadm_core.schema import SHARED, Kind, Param, Schema
from fadm_core.stop_signals import stop_on_signals
from fadm_core.validators import ConfigError

Config = TypeVar("Config")

# What rclpy.init raises for a command line or parameters file rcl cannot parse. The one private
# rclpy name used: rclpy has no public one for it, and its base, RuntimeError, would also take
# failures that are no configuration error.
RCLError = _rclpy.RCLError

OPTIONAL_ARRAYS = tuple(p.name for p in SHARED if p.optional)
# Every FADM parameter is declared dynamically typed: its type is checked by the node's config
# loader (fadm_core.config), which names the parameter, takes an int where a float is meant
# and says what it wanted. rcl's static typing would end a node on `k1: fast` with a traceback
# and refuse `ros2 param set controller k1 1`. (A descriptor each: rclpy keeps and edits it.)


def descriptor(param: Param, *, with_range: bool = True) -> ParameterDescriptor:
    """What `ros2 param describe` shows of `param`, and what rclpy checks a change against: its
    description with the unit, its range when both bounds are finite (rclpy takes the bounds
    themselves; an exclusive one is said in the constraints and checked by the validator), its
    constraints in words, and read-only for what needs a restart. `with_range` False: neither
    range nor read-only, for a value not yet validated."""
    described = ParameterDescriptor(
        description=param.described,
        additional_constraints=param.constraint_text(),
        read_only=param.read_only and with_range,
        dynamic_typing=True,
    )
    if with_range and param.bounded:
        assert param.minimum is not None and param.maximum is not None
        if param.kind is Kind.NUMBER:
            described.floating_point_range = [
                FloatingPointRange(from_value=param.minimum, to_value=param.maximum, step=0.0)
            ]
        elif param.kind is Kind.INTEGER:
            described.integer_range = [
                IntegerRange(from_value=int(param.minimum), to_value=int(param.maximum), step=0)
            ]
    return described


def declare_parameters(node: Node, schema: Schema, defaults: Mapping[str, Any] | None = None) -> None:
    """Declare every parameter of `schema` with its descriptor and its value in `defaults` (default:
    what config/fadm.yaml gives this node by its name); an optional array without a value unless set.

    A parameters file or `-p` on the command line overrides any of them. Each value is validated
    (ConfigError) before its range goes into the descriptor: rclpy would refuse an out-of-range
    value with a message of its own that does not say what the parameter wants.
    """
    defaults = node_defaults(node.get_name()) if defaults is None else defaults
    strangers = sorted(set(defaults) - set(schema.params))
    if strangers:
        raise ConfigError(f"the defaults give {node.get_name()} parameters it does not have: {strangers}")
    for param in schema:
        node.declare_parameter(param.name, defaults.get(param.name), descriptor(param, with_range=False))
    values = parameter_values(node)
    for param in schema:
        if param.name in values:
            param.read(values)
        node.set_descriptor(param.name, descriptor(param))


def parameter_values(node: Node, changes: Sequence[Parameter] = ()) -> dict[str, Any]:
    """The node's parameters as a flat mapping, with `changes` applied on top; unset ones omitted."""
    # rclpy annotates this as returning values; it returns Parameter objects, unset ones included.
    declared = cast(dict[str, Parameter], node.get_parameters_by_prefix(""))
    values = {name: param.value for name, param in declared.items() if param.type_ != Parameter.Type.NOT_SET}
    values.update({param.name: param.value for param in changes})
    return values


def load_config(
    node: Node,
    build: Callable[[dict[str, Any]], Config],
    apply: Callable[[Config], None],
    changeable: Collection[str] | None = None,
) -> Config:
    """Build the node's typed config now, and on every later change.

    A change is refused as a whole, with its reason, when `build` refuses the result
    (ConfigError), when it touches a parameter outside `changeable` (None: any; the schema's
    read-only ones rclpy refuses itself, see declare_parameters), or when it would delete a
    parameter (rclpy undeclares a dynamically typed one set to "not set"). So
    `ros2 param set controller k1 -1` fails and the node keeps its old values.
    """
    config = build(parameter_values(node))
    proposed: dict[str, Config] = {}

    def check(params: list[Parameter]) -> SetParametersResult:
        proposed.pop("config", None)
        try:
            deleted = [param.name for param in params if param.type_ == Parameter.Type.NOT_SET]
            if deleted:
                raise ConfigError(f"parameters cannot be deleted: {deleted}; set [] to unset an array")
            changes = {param.name: param.value for param in params}
            if changeable is not None:
                refuse_fixed_changes(parameter_values(node), changes, changeable)
            proposed["config"] = build(parameter_values(node, params))
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def commit(_: list[Parameter]) -> None:
        if "config" in proposed:
            apply(proposed.pop("config"))

    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(commit)
    return config


def params_files(args: Sequence[str]) -> list[str]:
    """The paths given with `--params-file` in a command line."""
    return [args[i + 1] for i, arg in enumerate(args[:-1]) if arg == "--params-file"]


def given_parameters(args: Sequence[str], node_names: Collection[str]) -> dict[str, str]:
    """The parameters a command line sets for a node known by `node_names` (its name, its fully
    qualified name), each with where it is set: its own sections of every `--params-file`, and
    `-p name:=value` or `-p node:name:=value` for it. `/**` sections are left out: they are
    meant for many nodes, each taking what it knows.
    """
    given: dict[str, str] = {}
    for path in params_files(args):
        document = load_params_document(path)
        for key in node_names:
            given.update(dict.fromkeys(section_parameters(document, key, path), path))
    for i, arg in enumerate(args[:-1]):
        if arg in ("-p", "--param") and ":=" in args[i + 1]:
            target, _, name = args[i + 1].partition(":=")[0].rpartition(":")
            if not target or target in node_names:
                given[name] = f"{arg} {args[i + 1]}"
    return given


def refuse_unknown_parameters(node: Node, args: Sequence[str]) -> None:
    """ConfigError naming every parameter the command line sets for `node` that it does not have:
    rcl drops them without a word, so a misspelled `k_1` would leave `k1` at its default."""
    name = node.get_name()
    names = {name, f"/{name}", node.get_fully_qualified_name()}
    unknown = {
        param: where
        for param, where in given_parameters(args, names).items()
        if not node.has_parameter(param)
    }
    if unknown:
        listed = "; ".join(f"{param!r} (from {where})" for param, where in sorted(unknown.items()))
        raise ConfigError(
            f"{name} has no parameter {listed}: misspelled? Its parameters: "
            + ", ".join(sorted(cast(dict[str, Parameter], node.get_parameters_by_prefix("")))),
        )


SHUTDOWN_GRACE = 4.0  # s from SIGINT or SIGTERM to the exit; `ros2 launch` sends SIGTERM after 5
LAST_MESSAGE_LINGER = 0.1  # s a node stays after its last stop command (see run)


class Ending:
    """A node's end on SIGINT or SIGTERM, sure to come within `grace` s of the signal.

    Python runs a signal handler only between two bytecodes of the main thread, so a call into
    rclpy or the DDS layer that never returned would leave the process deaf to Ctrl-C and to
    `ros2 launch`'s SIGTERM. The signal also reaches a thread of its own, through the interpreter's
    wakeup fd, which sets `stop` and, if the process is still there `grace` s later, prints every
    thread's stack to stderr and exits: with status 0 when the node had nothing left to stop (its
    `on_shutdown` had run, or it has none: it drives nothing), 1 otherwise.
    `kill -USR1 PID` prints the stacks at any time, without ending anything.
    """

    def __init__(self, grace: float = SHUTDOWN_GRACE) -> None:
        self.stop = stop_on_signals()
        self._grace = grace
        self._safe = threading.Event()
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        read_end, write_end = os.pipe()
        os.set_blocking(write_end, False)
        signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, args=(read_end,), name="ending", daemon=True).start()

    def stopped_safely(self) -> None:
        """The node has stopped what it drives: from here on, a hang only delays the exit."""
        self._safe.set()

    def _watch(self, read_end: int) -> None:
        while os.read(read_end, 1)[0] not in (signal.SIGINT, signal.SIGTERM):
            pass
        self.stop.set()
        time.sleep(self._grace)
        safe = self._safe.is_set()
        print(
            f"still running {self._grace:g} s after the signal, "
            f"{'after' if safe else 'BEFORE'} stopping safely; its threads:",
            file=sys.stderr,
            flush=True,
        )
        faulthandler.dump_traceback(all_threads=True)
        os._exit(0 if safe else 1)


def run(make_node: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Init rclpy, spin the node until SIGINT or SIGTERM, then let it stop safely and exit.

    rclpy's own signal handlers shut the context down at once, leaving no chance to publish a
    last stop command; here a signal only ends the spin loop, then `node.on_shutdown()` runs.
    A node that owns time (the sim) brings its own `loop(executor, stop)` instead of timers.
    The executor is rclpy's EventsExecutor for every node, for its lower cost per callback than
    SingleThreadedExecutor's on the pose-to-command path; it serves wall and sim-time timers
    alike, spun from the main thread.
    A configuration error (a parameters file missing or not YAML, a command line rcl cannot
    parse, a parameter of the wrong type or out of range) ends the process with status 2 and
    the reason on stderr.
    """
    argv = list(args) if args is not None else sys.argv
    try:
        for path in params_files(argv):
            load_params_document(path)
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except (ConfigError, RCLError) as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        return 2
    ending = Ending()
    stop = ending.stop
    node: Node | None = None
    shutdown: Callable[[], None] | None = None
    try:
        node = make_node()
        shutdown = getattr(node, "on_shutdown", None)
        if shutdown is None:
            ending.stopped_safely()  # it drives nothing that a last message must stop
        refuse_unknown_parameters(node, argv)
        executor = EventsExecutor()
        executor.add_node(node)
        # Process-wide, on purpose (a node is a process): everything built so far lives as long
        # as the node, so it is moved out of the collector's sight, and a collection no longer
        # walks rclpy's and numpy's objects between two messages, which made whole control
        # cycles late. tests/control/test_node_runtime.py checks it is applied.
        gc.collect()
        gc.freeze()
        loop = getattr(node, "loop", None)
        if loop is not None:
            loop(executor, stop)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (ConfigError, InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # The latter two: rclpy's own parameters (use_sim_time) of the wrong type or refused.
        print(f"configuration error: {exc}", file=sys.stderr)
        return 2
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            if shutdown is not None and rclpy.ok():
                shutdown()
                # The last stop command's readers take it from the writer's memory, which ends
                # with the node: stay a moment, so that a reader not yet woken still finds it.
                time.sleep(LAST_MESSAGE_LINGER)
            ending.stopped_safely()
            node.destroy_node()
        if rclpy.ok():
            # Not rclpy's uninstall of the signal handlers it did not install: that puts the
            # default action back for a moment to read the handler in place, and a second SIGINT
            # (`ros2 launch` forwards the Ctrl-C) landing then killed the process.
            rclpy.shutdown(uninstall_handlers=False)
        # Stopped: what remains is the interpreter's exit, which puts back the default handlers
        # (death by signal) except where a signal is ignored. `ros2 launch` forwards the SIGINT
        # of a Ctrl-C that already reached its whole group, so a second one comes in that time.
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_IGN)
    return 0


# The contract's QoS: state streams are published reliable and read best effort, so a reader
# matches any publisher; goals are read as RViz's "2D Goal Pose" sends them.
STREAM_PUBLISH_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
STREAM_SUBSCRIBE_QOS = qos_profile_sensor_data
GOAL_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


GRAPH_CHECK_PERIOD = 0.1  # s of wall time, see GraphCount


class GraphCount:
    """How many publishers or subscribers a topic has, asked of rclpy at most every `period` s
    of wall time. Each question walks rclpy's graph, a cost that shows in a lockstep frame or a
    1 kHz control cycle, while the graph changes seldom; where this is used (skipping a message
    nobody reads, a lockstep wait) a change seen `period` late is harmless."""

    def __init__(self, count: Callable[[], int], period: float = GRAPH_CHECK_PERIOD) -> None:
        self._count = count
        self._period = period
        self._value = 0
        self._due = -math.inf

    def __call__(self, *, fresh: bool = False) -> int:
        """The count, asked anew when `fresh` or when the last answer is `period` s old."""
        now = time.monotonic()
        if fresh or now >= self._due:
            self._value = self._count()
            self._due = now + self._period
        return self._value


def now_seconds(node: Node) -> float:
    """The node's clock (sim time under `use_sim_time`) in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9
