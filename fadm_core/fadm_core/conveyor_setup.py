"""One cellular-conveyor scenario (issue 16), shared by the one-process runner and the graph's
nodes (`conveyor_sim`, `conveyor_controller`): its values, their schema (the nodes' parameters),
and what both sides build from it the same way (the grid, the parcel, the drives, the dead cells).

No rclpy here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fadm_core.config import ActuatorLimits, CellLayout, ObjectSpec
from fadm_core.law import Gains
from fadm_core.object_cells import ObjectCells
from fadm_core.schema import Kind, Param, Schema, non_negative, positive
from fadm_core.se2 import wrap_scalar
from fadm_core.validators import ConfigError, Params

# Wheel speed below which a cell keeps its steering (m/s): far below any parcel's motion.
STEER_HOLD_SPEED = 1e-4


@dataclass(frozen=True)
class ConveyorSetup:
    """One conveyor scenario; lengths in m, times in s, angles in rad."""

    rows: int = 32
    cols: int = 32
    pitch: float = 0.15
    in_feeds: int = 4
    out_feeds: int = 12
    rate_per_hour: float = 10_000.0
    seconds: float = 120.0
    seed: int = 1
    dead_fraction: float = 0.0
    object_side: float = 0.39  # a square parcel of 2.6 pitches: 4 to 9 cells carry it
    object_mass: float = 2.0  # kg
    margin: float = 0.03  # gap beyond one pitch, for twice the tracking error
    tracking: float = 0.01
    wheel_radius: float = 0.03
    rim_speed_max: float = 1.15  # m/s, Celluveyor-class
    rim_accel_max: float = 2.5  # m/s^2
    steer_rate_max: float = 8.0  # rad/s
    gain: float = 5.0  # 1/s, k1 = k2 = k3
    waypoint_gain: float = 4.0  # the translation gains' factor towards a corner of the route
    rate_hz: float = 100.0  # control, camera and physics
    noise_xy: float = 0.0003  # m, camera standard deviation per axis
    noise_yaw: float = 0.001  # rad
    placement_xy: float = 0.001  # m: taken off when the estimate is this close ...
    placement_yaw: float = 0.003  # rad
    dwell: int = 3  # ... for this many cycles
    presteer: bool = True  # free cells ahead of an object steer towards it
    spin_ahead: bool = True  # ... and spin their wheels at its speed
    lookahead: int = 2
    max_yaw_error: float = 0.05  # rad: a parcel turned further waits for the law to turn it back
    stuck_after: float = 5.0  # s without coming closer to its goal: routes go round it
    max_dead_share: float = 0.4  # bench/dead_wheels.py: up to a third dead, a parcel still rides as driven
    mu_roll: float = 0.8
    mu_lateral: float = 0.8
    pose_timeout: float = 0.2  # s without a pose: the object is lost (graph only)
    warmup: float = 20.0  # s not counted in per_hour
    frame_every: float = 0.2  # s between animation frames (0: none)

    @property
    def period(self) -> float:
        """s per control, camera and physics cycle."""
        return 1.0 / self.rate_hz

    @property
    def layout(self) -> CellLayout:
        return CellLayout.grid(self.rows, self.cols, self.pitch)

    @property
    def parcel(self) -> ObjectSpec:
        half = self.object_side / 2
        return ObjectSpec(
            np.array([[half, half], [-half, half], [-half, -half], [half, -half]]), self.object_mass
        )

    @property
    def limits(self) -> ActuatorLimits:
        return ActuatorLimits(
            steer_rate_max=self.steer_rate_max,
            wheel_accel_max=self.rim_accel_max / self.wheel_radius,
            wheel_rate_max=self.rim_speed_max / self.wheel_radius,
        )

    @property
    def gains(self) -> Gains:
        return Gains(self.gain, self.gain, self.gain)

    @property
    def claim_margin(self) -> float:
        """m a parcel's cells reach beyond its footprint: the pose's error and one cycle's travel."""
        return self.tracking + self.rim_speed_max * self.period

    @property
    def slot_size(self) -> float:
        """m: a traffic slot's side, a parcel with its gap (see fadm_control.traffic.slot_grid)."""
        return self.object_side + self.pitch + self.margin

    def dead_cells(self, rng: np.random.Generator) -> NDArray[np.bool_]:
        """Which cells' wheels are stuck: `dead_fraction` of them, drawn first from the run's `rng`."""
        count = self.rows * self.cols
        dead = np.zeros(count, dtype=bool)
        if self.dead_fraction > 0.0:
            dead[rng.choice(count, round(self.dead_fraction * count), replace=False)] = True
        return dead

    def seen(self, pose: tuple[float, float, float], rng: np.random.Generator) -> tuple[float, float, float]:
        """The camera's estimate of a true `pose` (x, y m, yaw rad): Gaussian noise of `noise_xy`
        per axis and `noise_yaw`, drawn from `rng`."""
        noise = rng.normal(0.0, 1.0, 3) * (self.noise_xy, self.noise_xy, self.noise_yaw)
        return pose[0] + float(noise[0]), pose[1] + float(noise[1]), wrap_scalar(pose[2] + float(noise[2]))

    def object_cells(self) -> ObjectCells:
        """The mapping of parcels' motions to this table's cells, as the controller maps them."""
        return ObjectCells(
            self.layout,
            self.parcel.vertices,
            max_wheel_speed=self.rim_speed_max,
            steer_hold_speed=STEER_HOLD_SPEED,
            wheel_radius=self.wheel_radius,
            claim_margin=self.claim_margin,
            presteer_distance=self.slot_size if self.presteer else 0.0,
            spin_ahead=self.spin_ahead,
        )

    @classmethod
    def from_params(cls, params: Params) -> ConveyorSetup:
        """The scenario of a node's parameters (CONVEYOR_SCHEMA); ConfigError when invalid."""
        setup = replace(cls(), **CONVEYOR_SCHEMA.read_own(params))
        if setup.out_feeds + setup.in_feeds > 2 * (setup.rows + setup.cols):
            raise ConfigError("more feeds than the table's edges hold")
        return setup

    def parameters(self) -> dict[str, Any]:
        """The nodes' parameters for this scenario (CONVEYOR_SCHEMA's names)."""
        return {name: getattr(self, name) for name in CONVEYOR_SCHEMA.params}


def _integer(name: str, description: str, minimum: int) -> Param:
    return Param(name, Kind.INTEGER, description, minimum=minimum, read_only=True)


def _boolean(name: str, description: str) -> Param:
    return Param(name, Kind.BOOLEAN, description, read_only=True)


# The graph's nodes' parameters: the scenario but for what only the runner uses (arrivals, length,
# pictures). Every one is fixed while the nodes run: they build the table from them once.
CONVEYOR_SCHEMA = Schema(
    "conveyor_controller and conveyor_sim (defaults: fadm_core.conveyor_setup.ConveyorSetup, not the file)",
    {
        p.name: p
        for p in (
            _integer("rows", "rows of cells", 2),
            _integer("cols", "columns of cells", 2),
            positive("pitch", "distance between neighbouring cell centres", "m", read_only=True),
            _integer("in_feeds", "in-feed slots on the west edge", 1),
            _integer("out_feeds", "out-feed slots on the north, east and south edges", 1),
            _integer("seed", "the run's random seed (dead cells, camera noise)", 0),
            non_negative(
                "dead_fraction",
                "share of cells whose wheel is stuck at zero",
                "",
                maximum=0.5,
                read_only=True,
            ),
            positive("object_side", "side of the square parcels", "m", read_only=True),
            positive("object_mass", "mass of a parcel", "kg", read_only=True),
            positive("margin", "gap kept beyond one pitch between parcels' footprints", "m", read_only=True),
            positive("tracking", "tracking error allowed before a corner is turned", "m", read_only=True),
            positive("wheel_radius", "wheel radius", "m", read_only=True),
            positive("rim_speed_max", "top rim speed of a wheel", "m/s", read_only=True),
            positive("rim_accel_max", "top rim acceleration of a wheel", "m/s^2", read_only=True),
            positive("steer_rate_max", "top steering rate", "rad/s", read_only=True),
            positive("gain", "the law's gains k1 = k2 = k3", "1/s", maximum=100.0, read_only=True),
            positive("waypoint_gain", "factor on k1, k2 towards a corner of the route", "", read_only=True),
            positive("rate_hz", "control, camera and physics rate", "Hz", read_only=True),
            non_negative("noise_xy", "camera noise, standard deviation per axis", "m", read_only=True),
            non_negative("noise_yaw", "camera noise, standard deviation of the yaw", "rad", read_only=True),
            positive(
                "placement_xy", "an object this close to its out-feed goal is placed ...", "m", read_only=True
            ),
            positive("placement_yaw", "... and with its yaw this close", "rad", read_only=True),
            _integer("dwell", "... for this many cycles", 1),
            _boolean("presteer", "free cells ahead of a parcel steer towards it"),
            _boolean("spin_ahead", "... and spin at its speed"),
            _integer("lookahead", "slots reserved ahead of a parcel", 1),
            positive(
                "max_yaw_error",
                "a parcel turned further waits for the law to turn it back",
                "rad",
                read_only=True,
            ),
            positive(
                "stuck_after",
                "a parcel not closer to its goal for this long is routed round",
                "s",
                read_only=True,
            ),
            positive(
                "max_dead_share",
                "a slot with more of its cells dead is blocked",
                "",
                maximum=1.0,
                read_only=True,
            ),
            positive("mu_roll", "friction coefficient along the wheels", "", read_only=True),
            positive("mu_lateral", "friction coefficient across the wheels", "", read_only=True),
            positive("pose_timeout", "an object without a pose for this long is lost", "s", read_only=True),
        )
    },
)
