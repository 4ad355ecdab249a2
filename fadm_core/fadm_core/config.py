"""The typed, validated views of the FADM parameters: what every node shares (`SharedConfig`) and
the controller's own (`ControllerConfig`), and the run-time change policy.

A flat parameter mapping (from a node or from a parameters file, see fadm_core.params_file) becomes
the dataclasses the algorithms use; a bad value is refused with a `ConfigError` that names the
parameter. The parameters' kinds and bounds are in the schemas (fadm_core.schema).

No rclpy here: tests, benchmarks and tools use it directly.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from fadm_core.layout import WHEEL_CLEARANCE, CellLayout, pair_closer_than
from fadm_core.params_file import (
    CONFIG_ENV,
    default_config_path,
    load_params_document,
    node_defaults,
    read_params_file,
    section_parameters,
)
from fadm_core.schema import SHARED_PARAMS, Kind, Param, Schema, positive
from fadm_core.validators import ConfigError, Params, shown

# The names the rest of the code imports from here, this module's own and those it re-exports from
# params_file, layout and validators.
__all__ = [
    "CONFIG_ENV",
    "CONTROLLER_SCHEMA",
    "LAWS",
    "MAX_GAIN",
    "ActuatorLimits",
    "CellLayout",
    "ConfigError",
    "ControllerConfig",
    "Law",
    "ObjectSpec",
    "Params",
    "SharedConfig",
    "default_config_path",
    "load_params_document",
    "node_defaults",
    "pair_closer_than",
    "read_params_file",
    "refuse_fixed_changes",
    "section_parameters",
]


def refuse_fixed_changes(current: Params, changes: Mapping[str, Any], changeable: Collection[str]) -> None:
    """Raise ConfigError when `changes` (name -> new value, None to unset) alter a parameter not
    in `changeable`, which cannot change while a node runs.

    The schema's read-only parameters rcl refuses itself (their descriptors say so); this is
    for the others a node has, such as rclpy's `use_sim_time`. Setting a parameter to the
    value it has is no change.
    """
    for name, value in changes.items():
        if name not in changeable and shown(value) != shown(current.get(name)):
            raise ConfigError(
                f"parameter {name!r} cannot change while the node runs (restart it with the new value); "
                f"those that can: {', '.join(sorted(changeable))}"
            )


@dataclass(frozen=True)
class ObjectSpec:
    """The manipulated object: a convex polygon in its body frame (m) and its mass (kg)."""

    vertices: np.ndarray
    mass: float

    @classmethod
    def from_params(cls, params: Params) -> ObjectSpec:
        mass = SHARED_PARAMS["object.mass"].read(params)
        vx, vy = (
            SHARED_PARAMS["object.vertices_x"].read(params),
            SHARED_PARAMS["object.vertices_y"].read(params),
        )
        if vx is None and vy is None:
            half_l = SHARED_PARAMS["object.length"].read(params) / 2.0
            half_w = SHARED_PARAMS["object.width"].read(params) / 2.0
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
            steer_rate_max=SHARED_PARAMS["actuator.steer_rate_max"].read(params),
            wheel_accel_max=SHARED_PARAMS["actuator.wheel_accel_max"].read(params),
            wheel_rate_max=SHARED_PARAMS["actuator.wheel_rate_max"].read(params),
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
        wheel_radius = SHARED_PARAMS["wheel_radius"].read(params)
        return cls(
            layout=CellLayout.from_params(params, WHEEL_CLEARANCE * wheel_radius),
            wheel_radius=wheel_radius,
            object=ObjectSpec.from_params(params),
            limits=ActuatorLimits.from_params(params),
        )


class Law(StrEnum):
    """The controller's control laws (fadm_core.law); values compare and print as their names."""

    OBJECT_CENTRED = "object_centred"
    PAPER = "paper"


LAWS = tuple(Law)
# 1/s: a gain above this would settle in under 10 ms, faster than any camera or drive can
# follow; far above it, the law's speeds overflow before the desaturation can scale them.
MAX_GAIN = 100.0


def _gain(name: str, error: str) -> Param:
    return positive(name, f"gain on the {error} error", "1/s", maximum=MAX_GAIN)


CONTROLLER_SCHEMA = Schema.of(
    "controller",
    (
        Param("law", Kind.CHOICE, "the control law (docs/control_laws.md)", choices=LAWS),
        _gain("k1", "x"),
        _gain("k2", "y"),
        _gain("k3", "yaw"),
        positive("rate_hz", "command rate when no new pose arrives", "Hz"),
        positive("pose_timeout", "a pose older than this stops the wheels", "s"),
        positive(
            "max_wheel_speed",
            "wheel speed at the rim above which all cells are scaled down together",
            "m/s",
            constraints="at most actuator.wheel_rate_max * wheel_radius",
        ),
        positive(
            "steer_hold_speed",
            "below this wheel speed a cell keeps its steering angle",
            "m/s",
            constraints="below max_wheel_speed",
        ),
        positive("goal_tolerance_xy", "distance to the goal at which it counts as reached", "m"),
        positive("goal_tolerance_yaw", "yaw error at which the goal counts as reached", "rad"),
    ),
)


@dataclass(frozen=True)
class ControllerConfig:
    """The controller's parameters (CONTROLLER_SCHEMA; docs/parameters.md)."""

    shared: SharedConfig
    law: Law
    k1: float  # 1/s, in (0, MAX_GAIN]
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
        own = CONTROLLER_SCHEMA.read_own(params)
        config = cls(shared=shared, **{**own, "law": Law(own["law"])})
        if config.steer_hold_speed >= config.max_wheel_speed:
            raise ConfigError("parameter 'steer_hold_speed' must be below 'max_wheel_speed'")
        rim_limit = shared.limits.wheel_rate_max * shared.wheel_radius
        if config.max_wheel_speed > rim_limit + 1e-12:
            raise ConfigError(
                f"parameter 'max_wheel_speed' ({config.max_wheel_speed} m/s) exceeds what the wheels can do: "
                f"actuator.wheel_rate_max * wheel_radius = {rim_limit:g} m/s"
            )
        return config
