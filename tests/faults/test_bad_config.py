"""Bad configuration, for every executable: parameters files with mistakes end the process with
status 2 and a message naming the parameter; run-time changes (the parameter service, as
`ros2 param set` calls it) of bad values, or of what cannot change while a node runs, are refused
with the reason, the old value kept and the node working on; a good change takes effect.

The loader itself is tested value by value in tests/control/test_config.py; here each kind of
mistake goes through the real executables once, and each executable meets the mistakes that
reach it by a way of its own (rclpy's own parameters, a missing file, a YAML error).
"""

from __future__ import annotations

import contextlib
import copy
import math
import subprocess
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from hil.rig import DRIVER, Rig
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from fadm_core.config import CONFIG_ENV, ControllerConfig, default_config_path, node_defaults
from fadm_core.graph import NodeSpec, isolated_environment, release_domain
from fadm_core.messages import JointCodec, pose_to_msg, seconds_to_stamp, stamp_to_seconds
from fadm_core.node_runtime import GOAL_QOS, STREAM_PUBLISH_QOS, STREAM_SUBSCRIBE_QOS
from fadm_sim.sim_config import SimConfig

from harness import RosGraph, ros_graph

pytestmark = pytest.mark.graph

PACKAGES = {"controller": "fadm_control", "sim": "fadm_sim", "serial_driver": "fadm_drivers"}
PACKAGES["board_emulator"] = "fadm_drivers"
SHIPPED = yaml.safe_load(default_config_path().read_text())
CONTROLLER = ControllerConfig.from_params(node_defaults("controller"))
SIM = SimConfig.from_params(node_defaults("sim"))
CODEC = JointCodec(CONTROLLER.shared.layout.count)
UNSET = object()  # a parameter set to "not set", as `ros2 param delete` does
# One graph per test class: its tests share the node(s), which each leaves working.
graph = contextlib.contextmanager(ros_graph)


# ---------------------------------------------------------------- parameters files


@dataclass(frozen=True)
class BadFile:
    """A mistake in a copy of config/fadm.yaml: `values` (dotted name -> value) put into `section`,
    `removed` names taken out of it, or `text` instead of the whole file."""

    executable: str
    message: str  # what the process must print
    section: str = "/**"
    values: dict[str, Any] = field(default_factory=dict)
    removed: tuple[str, ...] = ()
    text: str | None = None
    as_defaults: bool = False  # also given as $FADM_CONFIG, where the nodes take their defaults from
    missing: bool = False  # the file does not exist

    def write(self, folder: Path) -> Path:
        path = folder / "fadm.yaml"
        if self.missing:
            return path
        if self.text is not None:
            path.write_text(self.text)
            return path
        document = copy.deepcopy(SHIPPED)
        # Every case keeps the hardware nodes off real paths, should one wrongly start.
        document["board_emulator"]["ros__parameters"]["link"] = str(folder / "bus")
        document["serial_driver"]["ros__parameters"]["port"] = str(folder / "bus")
        section = document.setdefault(self.section, {"ros__parameters": {}})["ros__parameters"]
        for name, value in self.values.items():
            *parents, leaf = name.split(".")
            mapping = section
            for parent in parents:
                mapping = mapping.setdefault(parent, {})
            mapping[leaf] = value
        for name in self.removed:
            del section[name]  # a top-level name of the section
        path.write_text(yaml.safe_dump(document))
        return path


TOO_CLOSE = {"cell_x": [0.0, 0.5, 0.0, 0.51], "cell_y": [0.0, 0.0, 0.5, 0.0]}  # cells 1 and 3: 1 cm apart
EVERY_NODE = [
    *[
        BadFile(node, "not valid YAML", text="/**:\n  ros__parameters:\n    wheel_radius: [0.03\n")
        for node in PACKAGES
    ],
    *[BadFile(node, "parameters file not found", missing=True) for node in PACKAGES],
    *[
        BadFile(
            node,
            "cells 1 and 3 of 'cell_x'/'cell_y' are 0.01 m apart, below 2 * wheel_radius",
            values=TOO_CLOSE,
        )
        for node in PACKAGES
    ],
]
CONTROLLER_FILES = [
    BadFile("controller", "parameter 'k1' must be a number, got 'fast'", "controller", {"k1": "fast"}),
    BadFile("controller", "parameter 'grid.cols' must be an integer, got 3.0", values={"grid.cols": 3.0}),
    BadFile("controller", "parameter 'grid.rows' must be >= 1, got 0", values={"grid.rows": 0}),  # no cells
    BadFile(
        "controller", "parameter 'k2' must be a number, got [0.6, 0.7]", "controller", {"k2": [0.6, 0.7]}
    ),
    BadFile("controller", "parameter 'k3' must be > 0, got 0.0", "controller", {"k3": 0.0}),
    BadFile("controller", "parameter 'k1' must be > 0, got -0.6", "controller", {"k1": -0.6}),
    BadFile("controller", "parameter 'rate_hz' must be finite, got inf", "controller", {"rate_hz": math.inf}),
    BadFile(
        "controller", "parameter 'wheel_radius' must be finite, got nan", values={"wheel_radius": math.nan}
    ),
    BadFile(
        "controller",
        "parameters 'cell_x' and 'cell_y' must be set together, of equal length; got 3 and 2 values",
        values={"cell_x": [0.0, 1.0, 2.0], "cell_y": [0.0, 1.0]},
    ),
    BadFile(
        "controller",
        "missing parameter 'pose_timeout'",
        "controller",
        removed=("pose_timeout",),
        as_defaults=True,
    ),
    # YAML, but not what rcl takes: refused by rcl itself.
    BadFile(
        "controller", "Couldn't parse params file", text="controller:\n  ros__parameters:\n    k1: [1.0, a]\n"
    ),
    # rclpy's own parameter, declared by rclpy with a static type.
    BadFile("controller", "parameter 'use_sim_time'", "controller", {"use_sim_time": 5}),
]
NODE_FILES = [
    BadFile("sim", "parameter 'initial_pose' must be [x, y, yaw]", "sim", {"initial_pose": [0.4, -0.4]}),
    BadFile("sim", "parameter 'seed' must be an integer, got 1.5", "sim", {"seed": 1.5}),
    BadFile(
        "sim", "parameter 'lockstep' must be true or false, got 'sometimes'", "sim", {"lockstep": "sometimes"}
    ),
    BadFile(
        "serial_driver",
        "parameter 'board_ids' has 2 entries for 3 cells",
        "serial_driver",
        {"cells": [0, 1, 2], "board_ids": [1, 2]},
    ),
    BadFile("serial_driver", "parameter 'watchdog_ms' must be >= ", "serial_driver", {"watchdog_ms": 0}),
    BadFile("serial_driver", "parameter 'port' must be a non-empty string", "serial_driver", {"port": ""}),
    BadFile(
        "board_emulator",
        "parameter 'drop_fraction' must be <= 1, got 1.5",
        "board_emulator",
        {"drop_fraction": 1.5},
    ),
    BadFile(
        "board_emulator",
        "'silent_boards': [42] are not among board_ids",
        "board_emulator",
        {"silent_boards": [42]},
    ),
    BadFile(
        "board_emulator",
        "parameter 'actuator.wheel_rate_max' must be > 0, got -20.0",
        values={"actuator.wheel_rate_max": -20.0},
    ),
]
# A misspelled name in a node's own section: rcl would drop it silently, and the node run on
# the default of the parameter that was meant.
MISSPELLED = [
    BadFile("controller", "controller has no parameter 'k_1'", "controller", {"k_1": 0.6}),
    BadFile("sim", "sim has no parameter 'physics_rate'", "sim", {"physics_rate": 100.0}),
    BadFile(
        "serial_driver", "serial_driver has no parameter 'baud_rate'", "serial_driver", {"baud_rate": 9600}
    ),
    BadFile(
        "board_emulator", "board_emulator has no parameter 'links'", "board_emulator", {"links": "/tmp/x"}
    ),
]
BAD_FILES = EVERY_NODE + CONTROLLER_FILES + NODE_FILES + MISSPELLED


def case_id(case: BadFile) -> str:
    return f"{case.executable}: {case.message}"


def start_with(case: BadFile, folder: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    path = case.write(folder)
    env = dict(env, **{CONFIG_ENV: str(path)}) if case.as_defaults else env
    command = NodeSpec(PACKAGES[case.executable], case.executable, params_file=path).command()
    return subprocess.run(command, check=False, env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def bad_file_runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Future]]:
    """Every BAD_FILES case started at once, two at a time (the machine has two cores), in a ROS
    domain of their own; each test waits for its own."""
    env = isolated_environment()
    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            yield {
                case_id(case): pool.submit(start_with, case, tmp_path_factory.mktemp("bad"), env)
                for case in BAD_FILES
            }
    finally:
        release_domain(int(env["ROS_DOMAIN_ID"]))


@pytest.mark.unpaced
@pytest.mark.parametrize("case", BAD_FILES, ids=case_id)
def test_a_bad_parameters_file_ends_the_node_with_status_2_naming_the_mistake(
    case: BadFile, bad_file_runs: dict[str, Future]
) -> None:
    result = bad_file_runs[case_id(case)].result()
    output = result.stdout + result.stderr
    assert result.returncode == 2, output
    assert "configuration error: " in result.stderr and case.message in result.stderr, output
    assert "Traceback" not in output


# ---------------------------------------------------------------- run-time changes


class Parameters:
    """A running node's parameter services, called as `ros2 param set` / `ros2 param get` do."""

    def __init__(self, rosgraph: RosGraph, node: str) -> None:
        self.g = rosgraph
        self.node = node

    def set(self, name: str, value: Any) -> tuple[bool, str]:
        """(successful, reason) of setting one parameter; `UNSET` deletes it."""
        parameter = (
            Parameter(name, Parameter.Type.NOT_SET) if value is UNSET else Parameter(name, value=value)
        )
        request = SetParameters.Request(parameters=[parameter.to_parameter_msg()])
        result = self.g.call(SetParameters, f"/{self.node}/set_parameters", request, idempotent=True)
        return result.results[0].successful, result.results[0].reason

    def get(self, name: str) -> Any:
        request = GetParameters.Request(names=[name])
        answer = self.g.call(GetParameters, f"/{self.node}/get_parameters", request, idempotent=True)
        value = parameter_value_to_python(answer.values[0])
        # Arrays come back as array.array: compared as lists.
        return list(value) if isinstance(value, Sequence) and not isinstance(value, str) else value

    def assert_refused(self, name: str, value: Any, reason: str) -> None:
        before = self.get(name)
        ok, said = self.set(name, value)
        assert not ok, f"{self.node} took {name} = {value!r}"
        assert reason in said, said
        assert self.get(name) == before, f"{self.node} changed {name} although it refused it"


class ControllerBench:
    def __init__(self, rosgraph: RosGraph) -> None:
        self.g = rosgraph
        probe = rosgraph.probe
        self.poses = probe.publisher(PoseStamped, "object_pose", STREAM_PUBLISH_QOS)
        self.goals = probe.publisher(PoseStamped, "goal_pose", GOAL_QOS)
        self.commands = probe.subscribe(JointState, "cell_commands", STREAM_SUBSCRIBE_QOS)
        rosgraph.start("fadm_control", "controller")
        rosgraph.wait_for_subscribers(self.poses)
        rosgraph.wait_for_subscribers(self.goals)
        self.params = Parameters(rosgraph, "controller")

    def still_commanding(self) -> None:
        heard = len(self.commands)
        self.g.wait(lambda: len(self.commands) > heard + 2, 10, "the controller's commands going on")

    def rim_speeds_answering(self, pose: tuple[float, float, float]) -> np.ndarray:
        """m/s per cell, of the command answering `pose` sent now."""
        stamp = round(time.time(), 3)
        self.poses.publish(pose_to_msg(pose, seconds_to_stamp(stamp)))
        wanted = seconds_to_stamp(stamp)
        found: list[JointState] = []

        def answered() -> bool:
            found[:] = [m for m in self.commands.snapshot() if m.header.stamp == wanted]
            return bool(found)

        self.g.wait(answered, 10, f"the command answering the pose stamped {stamp}")
        return np.abs(CODEC.unpack(found[0])[3]) * CONTROLLER.shared.wheel_radius


@pytest.fixture(scope="class")
def controller() -> Iterator[ControllerBench]:
    with graph() as rosgraph:
        yield ControllerBench(rosgraph)


class TestControllerParameterChanges:
    @pytest.mark.parametrize(
        ("name", "value", "reason"),
        [
            ("k1", "fast", "parameter 'k1' must be a number, got 'fast'"),
            ("k1", -1.0, "Parameter k1 out of range Min: 0.0, Max: 100.0"),  # the descriptor's range
            ("k2", 0.0, "parameter 'k2' must be > 0, got 0.0"),
            ("k3", [0.6, 0.6], "parameter 'k3' must be a number, got [0.6, 0.6]"),
            ("rate_hz", math.inf, "parameter 'rate_hz' must be finite, got inf"),
            ("goal_tolerance_xy", math.nan, "parameter 'goal_tolerance_xy' must be finite, got nan"),
            ("law", "pff", "parameter 'law' must be one of object_centred, paper; got 'pff'"),
            ("max_wheel_speed", 5.0, "exceeds what the wheels can do"),
            ("grid.rows", 4, "Trying to set a read-only parameter: grid.rows"),
            ("cell_x", [0.0, 1.0, 2.0], "Trying to set a read-only parameter: cell_x"),
            ("k1", UNSET, "parameters cannot be deleted: ['k1']"),
        ],
    )
    def test_a_bad_change_is_refused_with_the_reason_and_the_node_goes_on(
        self, controller: ControllerBench, name: str, value: Any, reason: str
    ) -> None:
        controller.params.assert_refused(name, value, reason)
        controller.still_commanding()

    def test_a_good_change_takes_effect(self, controller: ControllerBench) -> None:
        controller.goals.publish(pose_to_msg((0.0, 0.0, 0.0), seconds_to_stamp(0.0)))
        far = (0.4, -0.4, 2.6)  # far enough that the command saturates at max_wheel_speed
        controller.g.wait(
            lambda: np.max(controller.rim_speeds_answering(far)) == pytest.approx(CONTROLLER.max_wheel_speed),
            10,
            "commands saturated at the configured max_wheel_speed",
        )
        ok, reason = controller.params.set("max_wheel_speed", 0.1)
        assert ok, reason
        assert np.max(controller.rim_speeds_answering(far)) == pytest.approx(0.1)
        # An int where a float is meant is taken, as a user typing `ros2 param set controller k1 1` means it.
        ok, reason = controller.params.set("k1", 1)
        assert ok, reason
        assert controller.params.get("k1") == 1


class SimBench:
    def __init__(self, rosgraph: RosGraph) -> None:
        self.g = rosgraph
        self.clock = rosgraph.probe.subscribe(Clock, "/clock", 10)
        rosgraph.start("fadm_sim", "sim", lockstep=False, real_time_factor=1.0)
        rosgraph.wait(lambda: len(self.clock) > 5, 30, "the sim's clock")
        self.params = Parameters(rosgraph, "sim")

    def pace(self, seconds: float = 1.0) -> float:
        """Sim seconds per wall second over the next `seconds` s of wall time."""
        first = stamp_to_seconds(self.clock.last().clock)
        start = time.monotonic()
        time.sleep(seconds)
        return (stamp_to_seconds(self.clock.last().clock) - first) / (time.monotonic() - start)


@pytest.fixture(scope="class")
def sim() -> Iterator[SimBench]:
    with graph() as rosgraph:
        yield SimBench(rosgraph)


class TestSimParameterChanges:
    @pytest.mark.parametrize(
        ("name", "value", "reason"),
        [
            ("real_time_factor", -1.0, "parameter 'real_time_factor' must be >= 0, got -1.0"),
            ("lockstep", "yes", "parameter 'lockstep' must be true or false, got 'yes'"),
            ("lockstep_timeout", 0.0, "parameter 'lockstep_timeout' must be > 0, got 0.0"),
            ("pose_latency", math.nan, "parameter 'pose_latency' must be finite, got nan"),
            ("physics_rate_hz", 200.0, "Trying to set a read-only parameter: physics_rate_hz"),
            ("cell_y", [0.0, 1.0, 2.0], "Trying to set a read-only parameter: cell_y"),
            ("use_sim_time", True, "parameter 'use_sim_time' cannot change while the node runs"),
        ],
    )
    def test_a_bad_change_is_refused_with_the_reason_and_the_node_goes_on(
        self, sim: SimBench, name: str, value: Any, reason: str
    ) -> None:
        sim.params.assert_refused(name, value, reason)
        heard = len(sim.clock)
        sim.g.wait(lambda: len(sim.clock) > heard + 5, 10, "the sim's clock going on")

    def test_a_good_change_takes_effect(self, sim: SimBench) -> None:
        assert 0.6 < sim.pace() < 1.4, "paced to the wall clock (about, on a loaded machine)"
        ok, reason = sim.params.set("real_time_factor", 3.0)
        assert ok, reason
        assert sim.pace() > 2.0, "three times the wall clock (less, on a loaded machine)"
        assert sim.params.get("real_time_factor") == 3.0


@pytest.fixture(scope="class")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    with graph() as rosgraph:
        yield Rig.single_bus(rosgraph, tmp_path_factory.mktemp("bus"))


class TestHardwareParameterChanges:
    @pytest.mark.parametrize(
        ("node", "name", "value", "reason"),
        [
            ("serial_driver", "cycle_rate_hz", 1.0, "parameter 'cycle_rate_hz' (1) is too low"),
            ("serial_driver", "watchdog_ms", 250.0, "parameter 'watchdog_ms' must be an integer, got 250.0"),
            ("serial_driver", "command_timeout", -0.1, "parameter 'command_timeout' must be > 0"),
            ("serial_driver", "port", "", "parameter 'port' must be a non-empty string"),
            ("serial_driver", "board_ids", [1, 2], "parameter 'board_ids' has 2 entries for 9 cells"),
            (
                "serial_driver",
                "grid.spacing",
                0.4,
                "Trying to set a read-only parameter: grid.spacing",
            ),
            (
                "board_emulator",
                "drop_fraction",
                2.0,
                "Parameter drop_fraction out of range Min: 0.0, Max: 1.0",
            ),
            ("board_emulator", "silent_boards", [42], "'silent_boards': [42] are not among board_ids"),
            (
                "board_emulator",
                "link",
                "/tmp/elsewhere",
                "Trying to set a read-only parameter: link",
            ),
            ("board_emulator", "period_s", 0.002, "Trying to set a read-only parameter: period_s"),
        ],
    )
    def test_a_bad_change_is_refused_with_the_reason_and_the_nodes_go_on(
        self, rig: Rig, node: str, name: str, value: Any, reason: str
    ) -> None:
        Parameters(rig.g, node).assert_refused(name, value, reason)
        rig.drive_until(0.2, 0.0, lambda: rig.wheels_at(0.0), "every wheel stopped")
        rig.drive_until(0.2, 3.0, lambda: rig.wheels_at(3.0), "every wheel driven again, at 3 rad/s")

    def test_a_driver_change_takes_effect_at_the_next_configure(self, rig: Rig) -> None:
        def boards_watchdog_ms() -> set[str]:
            statuses = [rig.status(f"board_emulator: board {b}") for b in DRIVER.board_ids]
            return {s["watchdog_ms"] if s else "none" for s in statuses}

        rig.wait(
            lambda: boards_watchdog_ms() == {str(DRIVER.watchdog_ms)},
            10,
            "the boards' watchdogs as configured",
        )
        ok, reason = Parameters(rig.g, "serial_driver").set("watchdog_ms", 500)
        assert ok, reason
        for transition in (
            Transition.TRANSITION_DEACTIVATE,
            Transition.TRANSITION_CLEANUP,
            Transition.TRANSITION_CONFIGURE,
            Transition.TRANSITION_ACTIVATE,
        ):
            request = ChangeState.Request(transition=Transition(id=transition))
            assert rig.call(ChangeState, "/serial_driver/change_state", request, idempotent=False).success
        rig.wait(lambda: boards_watchdog_ms() == {"500"}, 10, "every board's watchdog set to 500 ms")
        rig.drive_until(0.0, 2.0, lambda: rig.wheels_at(2.0), "the wheels driven again")

    def test_an_emulator_change_takes_effect_at_once(self, rig: Rig) -> None:
        ok, reason = Parameters(rig.g, "board_emulator").set("drop_fraction", 0.5)
        assert ok, reason

        def timeouts() -> int:
            return sum(
                int((rig.status(f"serial_driver: board {b}") or {}).get("timeouts", "0"))
                for b in DRIVER.board_ids
            )

        seen = timeouts()
        rig.wait_status(
            "board_emulator", lambda s: s["drop_fraction"] == "0.5", "the emulator dropping half its replies"
        )
        rig.wait(lambda: timeouts() > seen + 10, 10, "the driver missing replies")
        ok, reason = Parameters(rig.g, "board_emulator").set("drop_fraction", 0.0)
        assert ok, reason
