"""The one loader of FADM parameters: `config/fadm.yaml` and the typed, validated views of it.

The YAML file is a ROS 2 parameters file. Values shared by every node sit under `/**`,
node-specific ones under the node's name; nested mappings are flattened to dotted
parameter names (`grid.rows`). Nodes get the same values through `--params-file`; this
module turns a flat parameter mapping (from a node or from the file) into the dataclasses
the algorithms use, refusing bad values with a `ConfigError` that names the parameter.

No rclpy here: tests, benchmarks and tools use it directly.
"""

from __future__ import annotations

import array
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from ament_index_python.packages import get_package_share_directory

ParamValue = bool | int | float | str | list[float] | list[int] | list[str] | list[bool]
Params = Mapping[str, Any]

CONFIG_ENV = "FADM_CONFIG"
ARRAY_TYPES = (list, tuple, array.array)


class ConfigError(ValueError):
    """A parameter is missing, of the wrong type, or out of its range."""


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping to dotted names, as rcl reads a parameters file."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def read_params_file(path: str | os.PathLike[str], node_name: str) -> dict[str, Any]:
    """The parameters a node named `node_name` gets from a ROS 2 parameters file.

    Node-specific entries win over `/**` ones, as in rcl.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameters file not found: {path}")
    try:
        document = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(document, Mapping):
        raise ConfigError(f"{path}: expected a mapping of node names")
    merged: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        section = document.get(key)
        if section is None:
            continue
        if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters", {}), Mapping):
            raise ConfigError(f"{path}: section {key!r} must hold a ros__parameters mapping")
        merged.update(flatten(section.get("ros__parameters") or {}))
    return merged


def default_config_path() -> Path:
    """Where `config/fadm.yaml` is: $FADM_CONFIG, the installed share folder, or the source tree."""
    override = os.environ.get(CONFIG_ENV)
    if override:
        return Path(override)
    source_tree = Path(__file__).resolve().parents[2] / "config" / "fadm.yaml"
    if source_tree.is_file():
        return source_tree
    try:
        return Path(get_package_share_directory("fadm_control")) / "config" / "fadm.yaml"
    except LookupError:
        return source_tree


def node_defaults(node_name: str) -> dict[str, Any]:
    """A node's defaults: what `config/fadm.yaml` gives it."""
    return read_params_file(default_config_path(), node_name)


def number(params: Params, name: str, *, positive: bool = False, minimum: float | None = None) -> float:
    """A finite float parameter (ints are taken), optionally > 0 or >= `minimum`."""
    if name not in params:
        raise ConfigError(f"missing parameter {name!r}")
    value = params[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"parameter {name!r} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"parameter {name!r} must be finite, got {value!r}")
    if positive and value <= 0.0:
        raise ConfigError(f"parameter {name!r} must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"parameter {name!r} must be >= {minimum}, got {value!r}")
    return value


def integer(params: Params, name: str, *, minimum: int) -> int:
    if name not in params:
        raise ConfigError(f"missing parameter {name!r}")
    value = params[name]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"parameter {name!r} must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigError(f"parameter {name!r} must be >= {minimum}, got {value!r}")
    return value


def number_array(params: Params, name: str) -> np.ndarray | None:
    """A finite float array parameter, or None when unset or empty.

    Any sequence is taken: rclpy hands arrays set at run time over as `array.array`.
    """
    value = params.get(name)
    if value is None or (isinstance(value, ARRAY_TYPES) and len(value) == 0):
        return None
    if not isinstance(value, ARRAY_TYPES) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        raise ConfigError(f"parameter {name!r} must be an array of numbers, got {value!r}")
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"parameter {name!r} must hold finite numbers")
    return array


def boolean(params: Params, name: str) -> bool:
    value = params.get(name)
    if not isinstance(value, bool):
        raise ConfigError(f"parameter {name!r} must be true or false, got {value!r}")
    return value


def choice(params: Params, name: str, choices: tuple[str, ...]) -> str:
    value = params.get(name)
    if value not in choices:
        raise ConfigError(f"parameter {name!r} must be one of {', '.join(choices)}; got {value!r}")
    return str(value)


@dataclass(frozen=True)
class CellLayout:
    """Cell centres in frame `table` (m), cell k at (x[k], y[k])."""

    x: np.ndarray
    y: np.ndarray

    @property
    def count(self) -> int:
        return int(self.x.size)

    @property
    def joint_names(self) -> list[str]:
        """`cell_<k>_steer`, `cell_<k>_wheel` for every cell, in that order."""
        return [f"cell_{k}_{joint}" for k in range(self.count) for joint in ("steer", "wheel")]

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies within the bounding box of the cell centres."""
        return bool(self.x.min() <= x <= self.x.max() and self.y.min() <= y <= self.y.max())

    @classmethod
    def grid(cls, rows: int, cols: int, spacing: float) -> CellLayout:
        """Centred grid, k = row * cols + col, x growing with col, y growing with row."""
        col = np.arange(cols) - (cols - 1) / 2.0
        row = np.arange(rows) - (rows - 1) / 2.0
        cx, cy = np.meshgrid(col * spacing, row * spacing)
        return cls(cx.ravel().copy(), cy.ravel().copy())

    @classmethod
    def from_params(cls, params: Params) -> CellLayout:
        cell_x, cell_y = number_array(params, "cell_x"), number_array(params, "cell_y")
        if cell_x is None and cell_y is None:
            return cls.grid(
                integer(params, "grid.rows", minimum=1),
                integer(params, "grid.cols", minimum=1),
                number(params, "grid.spacing", positive=True),
            )
        if cell_x is None or cell_y is None or cell_x.size != cell_y.size:
            raise ConfigError("parameters 'cell_x' and 'cell_y' must be set together, of equal length")
        points = np.column_stack([cell_x, cell_y])
        gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        if cell_x.size > 1 and gaps.min() < 1e-6:
            first, second = np.unravel_index(np.argmin(gaps), gaps.shape)
            raise ConfigError(f"cells {first} and {second} overlap in 'cell_x'/'cell_y'")
        return cls(cell_x, cell_y)


@dataclass(frozen=True)
class ObjectSpec:
    """The manipulated object: a convex polygon in its body frame (m) and its mass (kg)."""

    vertices: np.ndarray
    mass: float

    @classmethod
    def from_params(cls, params: Params) -> ObjectSpec:
        mass = number(params, "object.mass", positive=True)
        vx, vy = number_array(params, "object.vertices_x"), number_array(params, "object.vertices_y")
        if vx is None and vy is None:
            half_l = number(params, "object.length", positive=True) / 2.0
            half_w = number(params, "object.width", positive=True) / 2.0
            vertices = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
            return cls(vertices, mass)
        if vx is None or vy is None or vx.size != vy.size or vx.size < 3:
            raise ConfigError(
                "parameters 'object.vertices_x' and 'object.vertices_y' must be set together, "
                "with at least 3 vertices"
            )
        vertices = np.column_stack([vx, vy])
        edges = np.roll(vertices, -1, axis=0) - vertices
        turns = (
            edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        )
        if np.any(turns <= 0.0):
            raise ConfigError("object vertices must form a convex polygon, counter-clockwise")
        return cls(vertices, mass)


@dataclass(frozen=True)
class ActuatorLimits:
    """Limits of every cell's drives."""

    steer_rate_max: float  # rad/s
    wheel_accel_max: float  # rad/s^2
    wheel_rate_max: float  # rad/s

    @classmethod
    def from_params(cls, params: Params) -> ActuatorLimits:
        return cls(
            steer_rate_max=number(params, "actuator.steer_rate_max", positive=True),
            wheel_accel_max=number(params, "actuator.wheel_accel_max", positive=True),
            wheel_rate_max=number(params, "actuator.wheel_rate_max", positive=True),
        )


@dataclass(frozen=True)
class SharedConfig:
    """What every node shares: the cells, their wheels and drives, and the default object."""

    layout: CellLayout
    wheel_radius: float  # m
    object: ObjectSpec
    limits: ActuatorLimits

    @classmethod
    def from_params(cls, params: Params) -> SharedConfig:
        return cls(
            layout=CellLayout.from_params(params),
            wheel_radius=number(params, "wheel_radius", positive=True),
            object=ObjectSpec.from_params(params),
            limits=ActuatorLimits.from_params(params),
        )


LAWS = ("object_centred", "paper")


@dataclass(frozen=True)
class ControllerConfig:
    """The controller's parameters (see README, Parameters)."""

    shared: SharedConfig
    law: str
    k1: float  # 1/s
    k2: float  # 1/s
    k3: float  # 1/s
    rate_hz: float
    pose_timeout: float  # s
    max_wheel_speed: float  # m/s at the rim
    steer_hold_speed: float  # m/s
    goal_tolerance_xy: float  # m
    goal_tolerance_yaw: float  # rad

    @classmethod
    def from_params(cls, params: Params) -> ControllerConfig:
        shared = SharedConfig.from_params(params)
        config = cls(
            shared=shared,
            law=choice(params, "law", LAWS),
            k1=number(params, "k1", positive=True),
            k2=number(params, "k2", positive=True),
            k3=number(params, "k3", positive=True),
            rate_hz=number(params, "rate_hz", positive=True),
            pose_timeout=number(params, "pose_timeout", positive=True),
            max_wheel_speed=number(params, "max_wheel_speed", positive=True),
            steer_hold_speed=number(params, "steer_hold_speed", positive=True),
            goal_tolerance_xy=number(params, "goal_tolerance_xy", positive=True),
            goal_tolerance_yaw=number(params, "goal_tolerance_yaw", positive=True),
        )
        if config.steer_hold_speed >= config.max_wheel_speed:
            raise ConfigError("parameter 'steer_hold_speed' must be below 'max_wheel_speed'")
        rim_limit = shared.limits.wheel_rate_max * shared.wheel_radius
        if config.max_wheel_speed > rim_limit + 1e-12:
            raise ConfigError(
                f"parameter 'max_wheel_speed' ({config.max_wheel_speed} m/s) exceeds what the wheels can do: "
                f"actuator.wheel_rate_max * wheel_radius = {rim_limit:g} m/s"
            )
        return config
