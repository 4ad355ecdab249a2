"""The graphs of FADM, defined once, as data: what `fadm bringup` starts and the launch files start.

Each graph is its executables in start order, each with the values it gets on top of the
parameters file (`config/fadm.yaml` unless `--params-file`), as `-p <node>:<name>:=<value>`.
The launch files in `fadm_control/launch/` are built from these (`fadm_control.launch_graph`),
so this module imports nothing of launch: `fadm bringup` runs where launch is not installed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from fadm_control.tools import ToolError
from fadm_core import yaml_files
from fadm_core.config import ConfigError, node_defaults, read_params_file
from fadm_core.graph import NodeSpec
from fadm_core.node_runtime import OPTIONAL_ARRAYS

# hil: where the board emulator links its pseudo-terminal, and so the port the driver opens.
HIL_LINK = "/tmp/fadm_hil_link"
# dxl_hil: the same for the emulated DYNAMIXEL servos and dxl_driver.
DXL_HIL_LINK = "/tmp/fadm_dxl_hil_link"

GRAPHS: Mapping[str, tuple[NodeSpec, ...]] = {
    # The sim owns time; paced to the wall clock, so that a person can follow it, whatever the file says.
    "sim": (
        NodeSpec("fadm_sim", "sim", {"real_time_factor": 1.0}),
        NodeSpec("fadm_control", "controller", {"use_sim_time": True}),
    ),
    # The real table: the driver talks to the boards, the camera or mocap publishes object_pose.
    "testbed": (
        NodeSpec("fadm_drivers", "serial_driver"),
        NodeSpec("fadm_control", "controller"),
    ),
    # The sim renders what the overhead camera sees; the pose comes through the camera path.
    "sim_camera": (
        NodeSpec("fadm_sim", "sim", {"real_time_factor": 1.0, "camera_images": True}),
        NodeSpec("fadm_drivers", "marker_pose", {"use_sim_time": True}),
        NodeSpec("fadm_control", "pose_filter", {"use_sim_time": True}),
        NodeSpec("fadm_control", "controller", {"use_sim_time": True}),
    ),
    # The real table with its overhead camera: object_pose from the markers through the filter.
    "testbed_camera": (
        NodeSpec("fadm_drivers", "camera"),
        NodeSpec("fadm_drivers", "marker_pose"),
        NodeSpec("fadm_control", "pose_filter"),
        NodeSpec("fadm_drivers", "serial_driver"),
        NodeSpec("fadm_control", "controller"),
    ),
    # Emulated boards behind the real driver; the sim moves the object from the boards' states.
    "hil": (
        NodeSpec("fadm_drivers", "board_emulator", {"link": HIL_LINK}),
        NodeSpec("fadm_drivers", "serial_driver", {"port": HIL_LINK}),
        NodeSpec("fadm_sim", "sim", {"actuators": "external"}),
        NodeSpec("fadm_control", "controller"),
    ),
    # Emulated DYNAMIXEL X-series servos behind the real dxl_driver (the official SDK).
    "dxl_hil": (
        NodeSpec("fadm_drivers", "dxl_emulator", {"link": DXL_HIL_LINK}),
        NodeSpec("fadm_drivers", "dxl_driver", {"port": DXL_HIL_LINK}),
        NodeSpec("fadm_sim", "sim", {"actuators": "external"}),
        NodeSpec("fadm_control", "controller"),
    ),
}

DESCRIPTIONS = {
    "sim": "sim + controller (use_sim_time), the simulated table paced to the wall clock",
    "sim_camera": "sim (camera_images) + marker_pose + pose_filter + controller, on sim time",
    "testbed": "serial_driver + controller, object_pose from the camera or mocap",
    "testbed_camera": "camera + marker_pose + pose_filter + serial_driver + controller",
    "hil": "board_emulator + serial_driver + sim (actuators: external) + controller",
    "dxl_hil": "dxl_emulator + dxl_driver + sim (actuators: external) + controller",
}


def known_parameters(node_name: str) -> dict[str, Any]:
    """The parameters a node declares (name -> default; None for an optional array): `config/fadm.yaml`
    gives them, every node also has `use_sim_time`."""
    known: dict[str, Any] = {name: None for name in OPTIONAL_ARRAYS}
    known["use_sim_time"] = False
    known.update(node_defaults(node_name))
    return known


def _typed(where: str, value: Any, default: Any) -> Any:
    """`value` in the type of `default`, as the node will declare it; ToolError when it cannot be."""
    if default is None:
        ok = isinstance(value, list) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        )
        if not ok:
            raise ToolError(f"{where} must be an array of numbers, got {value!r}")
        return [float(v) for v in value]
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)  # `k1=1` means 1.0: an integer would not fit a double parameter
    if isinstance(default, list) and isinstance(value, list):
        return [_typed(where, v, default[0]) for v in value] if default else value
    if type(value) is not type(default):
        raise ToolError(
            f"{where} is a {type(default).__name__} parameter (default {default!r}), got {value!r}"
        )
    return value


def parse_override(text: str, graph: str, specs: Sequence[NodeSpec]) -> tuple[str, str, Any]:
    """`node:name=value` (value in YAML, as `-p` takes it) -> (node, name, typed value)."""
    node, sep, rest = text.partition(":")
    name, equals, raw = rest.partition("=")
    if not (sep and equals and node and name):
        raise ToolError(f"--set {text!r}: expected NODE:NAME=VALUE, for example controller:k1=1.0")
    nodes = [spec.node_name for spec in specs]
    if node not in nodes:
        raise ToolError(f"--set {text!r}: graph {graph!r} has no node {node!r} (it has {', '.join(nodes)})")
    known = known_parameters(node)
    if name not in known:
        raise ToolError(
            f"--set {text!r}: {node} has no parameter {name!r}; its parameters: {', '.join(sorted(known))}"
        )
    try:
        value = yaml_files.load(raw)
    except yaml.YAMLError as exc:
        raise ToolError(f"--set {text!r}: the value is not valid YAML: {exc}") from exc
    return node, name, _typed(f"--set {node}:{name}", value, known[name])


def build(graph: str, overrides: Sequence[str] = (), params_file: Path | None = None) -> list[NodeSpec]:
    """The graph's nodes with `--set` overrides on top of the graph's own, and `params_file` if given."""
    specs = GRAPHS[graph]
    if params_file is not None:
        for spec in specs:
            try:
                read_params_file(params_file, spec.node_name)
            except ConfigError as exc:
                raise ToolError(f"--params-file: {exc}") from exc
    extra: dict[str, dict[str, Any]] = {spec.node_name: {} for spec in specs}
    for text in overrides:
        node, name, value = parse_override(text, graph, specs)
        extra[node][name] = value
    return [
        dataclasses.replace(
            spec, overrides={**spec.overrides, **extra[spec.node_name]}, params_file=params_file
        )
        for spec in specs
    ]
