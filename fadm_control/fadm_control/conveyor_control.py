"""The control side of a cellular conveyor, for the one-process runner and the
`conveyor_controller` node alike: traffic turns destinations into goals, the multi-object
controller turns goals into per-object motions (and, where asked, per-cell setpoints), parcels
settled at their out-feed goal are reported placed, and dead cells are learnt from what the
cells report.

No rclpy here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from fadm_control.multi_controller import MultiDecision, MultiObjectController
from fadm_control.traffic import (
    Pose,
    Slot,
    SlotGrid,
    Traffic,
    blocked_slots,
    pose_rows,
    slot_grid,
    slots_near,
)
from fadm_core.arrays import FloatArray
from fadm_core.config import Law
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_core.se2 import wrap_scalar

# A wheel counts as stuck when it turns at less than this share of its commanded rate ...
STUCK_SHARE = 0.05
# ... while commanded at least this (rad/s) ...
STUCK_MIN_RATE = 1.0
# ... for this long (s): a live wheel reaches that share of such a command within a cycle.
STUCK_FOR = 0.3


class Status(IntEnum):
    """What the control knows of an object (the values of fadm_msgs/ObjectState's constants)."""

    WAITING = 0
    MOVING = 1
    ARRIVED = 2
    LOST = 3
    UNANNOUNCED = 4


def feed_slots(grid: SlotGrid, in_feeds: int, out_feeds: int) -> tuple[list[Slot], list[Slot]]:
    """In-feeds spread along the west edge; out-feeds shared between the north, east and south edges."""
    if in_feeds > grid.rows:
        raise ValueError(f"{in_feeds} in-feeds do not fit on a west edge of {grid.rows} slots")
    ins = [(0, int(r)) for r in _spread(grid.rows, in_feeds)]
    edges: list[list[Slot]] = [
        [(c, grid.rows - 1) for c in range(1, grid.cols)],
        [(grid.cols - 1, r) for r in range(grid.rows - 2, 0, -1)],
        [(c, 0) for c in range(grid.cols - 1, 0, -1)],
    ]
    shares = [out_feeds // 3 + (1 if k < out_feeds % 3 else 0) for k in range(3)]
    outs: list[Slot] = []
    for edge, share in zip(edges, shares, strict=True):
        if share > len(edge):
            raise ValueError(
                f"{out_feeds} out-feeds do not fit on the edges of {grid.cols}x{grid.rows} slots"
            )
        outs += [edge[int(k)] for k in _spread(len(edge), share)]
    return ins, outs


def _spread(length: int, count: int) -> list[int]:
    """`count` distinct indices spread evenly over range(length)."""
    if count <= 0:
        return []
    return sorted({round((k + 0.5) * length / count - 0.5) for k in range(count)})


def placement_error(true: Pose, goal: Pose) -> tuple[float, float]:
    """How far a parcel taken off at its true pose `true` is from its `goal`: (mm, degrees)."""
    distance = math.hypot(true[0] - goal[0], true[1] - goal[1])
    return 1e3 * distance, math.degrees(abs(wrap_scalar(true[2] - goal[2])))


class StuckWheels:
    """Learns which cells' wheels are stuck from commanded and measured wheel rates (rad/s, per
    cell): a wheel commanded at least STUCK_MIN_RATE that turns at less than STUCK_SHARE of it
    for STUCK_FOR s is stuck, for good."""

    def __init__(self, count: int) -> None:
        self.stuck = np.zeros(count, dtype=bool)
        self._since = np.full(count, math.inf)

    def observe(self, now: float, commanded: FloatArray, measured: FloatArray) -> NDArray[np.bool_]:
        """Cells newly found stuck at `now` (s)."""
        failing = (np.abs(commanded) >= STUCK_MIN_RATE) & (np.abs(measured) < STUCK_SHARE * np.abs(commanded))
        self._since = np.where(failing, np.minimum(self._since, now), math.inf)
        new = failing & (now - self._since >= STUCK_FOR) & ~self.stuck
        self.stuck |= new
        return new


@dataclass
class ControlCycle:
    """One cycle's output."""

    ids: list[int]  # the objects commanded, in order
    poses: FloatArray  # (m, 3): the estimates the motions are about
    twists: FloatArray  # (m, 3): centre velocity m/s, yaw rate rad/s
    moving: NDArray[np.bool_]  # (m,)
    decision: MultiDecision | None  # every cell's setpoints, when mapped
    placed: list[int]  # settled at their out-feed goal for `dwell` cycles: to be taken off
    targets: FloatArray  # (m, 3): the goal each is driven to now
    traffic_ms: float  # the time traffic took (ms) ...
    cycle_ms: float  # ... within the whole cycle's (ms): the controller's time per cycle

    @property
    def goals(self) -> dict[int, Pose]:
        """The goal of each object commanded, by id."""
        return dict(zip(self.ids, map(tuple, self.targets.tolist()), strict=True))


@dataclass
class _Known:
    requested: Pose  # the destination it was added with
    announced: Pose  # where it was added
    estimate: Pose | None = None
    seen: float = -math.inf  # s, when its last pose held
    settled: int = 0  # cycles within the placement tolerance


@dataclass
class ConveyorControl:
    """Traffic and the multi-object controller of one conveyor scenario; dead cells `dead`
    ((n,) bool) known from the start (the one-process runner), or learnt (`learn`)."""

    setup: ConveyorSetup
    dead: NDArray[np.bool_] | None = None
    grid: SlotGrid = field(init=False)
    in_slots: list[Slot] = field(init=False)
    out_slots: list[Slot] = field(init=False)
    traffic: Traffic = field(init=False)
    controller: MultiObjectController = field(init=False)

    def __post_init__(self) -> None:
        s = self.setup
        layout = s.layout
        self.grid = slot_grid(layout, s.pitch, s.object_side, s.margin)
        self.in_slots, self.out_slots = feed_slots(self.grid, s.in_feeds, s.out_feeds)
        self.traffic = Traffic(
            self.grid,
            s.parcel.vertices,
            s.pitch + s.margin,
            s.tracking,
            lookahead=s.lookahead,
            out_feeds=self.out_slots,
            max_yaw_error=s.max_yaw_error,
            stuck_after=s.stuck_after,
        )
        self.controller = MultiObjectController(
            s.object_cells(),
            s.gains,
            Law.OBJECT_CENTRED,
            accel_max=s.rim_accel_max,
            period=s.period,
            # A share of the drives' limit: the ramp of the acceleration limit lags the curve.
            brake_accel=0.7 * s.rim_accel_max,
            waypoint_gain=s.waypoint_gain,
        )
        self.cells = np.column_stack([layout.x, layout.y])
        self.stuck = StuckWheels(layout.count)
        self.known: dict[int, _Known] = {}
        self.unannounced: dict[int, Pose] = {}
        self.set_dead(np.zeros(layout.count, dtype=bool) if self.dead is None else self.dead)

    def set_dead(self, dead: NDArray[np.bool_]) -> None:
        """Cells whose wheel is stuck: never commanded, and slots where too many of a parcel's
        cells are dead are blocked for routes but for the in-feeds (parcels arrive there
        regardless). An out-feed on a blocked slot is out of service: no parcel is sent there
        (`out_of_service`), and none passes, as a parcel pinned there would close its lane."""
        self.dead = np.asarray(dead, dtype=bool).copy()
        # Only the slots round the cells the controller did not know dead yet are looked at again:
        # with learnt dead cells this runs within a control cycle.
        again = slots_near(self.grid, self.cells[self.dead ^ self.controller.cells.dead])
        self.controller.set_dead(self.dead)
        s = self.setup
        blocked = blocked_slots(
            self.grid, self.cells, self.dead, s.parcel.vertices, s.max_dead_share, s.pitch / 4, again
        )
        self.traffic.blocked = (self.traffic.blocked - again | blocked) - set(self.in_slots)

    @property
    def out_of_service(self) -> set[Slot]:
        """The out-feeds on blocked slots."""
        return set(self.out_slots) & self.traffic.blocked

    @property
    def usable_out_slots(self) -> list[Slot]:
        """The out-feeds parcels may be sent to."""
        return [slot for slot in self.out_slots if slot not in self.traffic.blocked]

    def learn(self, now: float, commanded: FloatArray, measured: FloatArray) -> int:
        """Take the wheel rates (rad/s per cell) commanded and reported at `now` (s); how many
        cells were newly found dead."""
        new = self.stuck.observe(now, commanded, measured)
        if new.any():
            assert self.dead is not None
            self.set_dead(self.dead | new)
        return int(new.sum())

    def add(self, ident: int, pose: Pose, destination: Pose) -> str | None:
        """Take object `ident` at `pose` to `destination`; why not, or None. The same request
        again is accepted again (a service call re-sent when its answer was lost)."""
        known = self.known.get(ident)
        if known is not None and (known.announced, known.requested) == (pose, destination):
            return None
        reason = self.traffic.add(ident, pose, destination)
        if reason is None:
            self.known[ident] = _Known(destination, pose)
            self.unannounced.pop(ident, None)
        return reason

    def destination(self, ident: int) -> Pose:
        """Where object `ident` goes: the one it was added with, unless traffic diverted it."""
        return self.traffic.objects[ident].final

    def remove(self, ident: int) -> str | None:
        """Forget object `ident` (taken off); why not, or None."""
        if ident not in self.traffic.objects:
            return f"no object {ident}"
        self.traffic.remove(ident)
        self.known.pop(ident, None)
        self.unannounced.pop(ident, None)
        return None

    def cycle(
        self,
        now: float,
        poses: dict[int, Pose],
        measured_steer: FloatArray | None = None,
        *,
        map_cells: bool = True,
    ) -> ControlCycle:
        """One control cycle at `now` (s) for the pose estimates `poses` (by id) seen now; a known
        object without one for `pose_timeout` s is lost. `map_cells`: also every cell's setpoints."""
        begin = time.perf_counter()
        s = self.setup
        for ident, pose in poses.items():
            known = self.known.get(ident)
            if known is not None:
                known.estimate, known.seen = pose, now
            elif ident not in self.traffic.objects or ident in self.unannounced:
                self.unannounced[ident] = pose
                self.traffic.observe_unannounced(ident, pose)
        timeout = s.pose_timeout + 1e-9
        ids = self.traffic.routed_ids
        in_order = (self.known[ident] for ident in ids)
        at = pose_rows(known.estimate if now - known.seen <= timeout else None for known in in_order)
        before_traffic = time.perf_counter()
        self.traffic.cycle(now, at)
        after_traffic = time.perf_counter()
        present = ~np.isnan(at[:, 0])
        rows = np.flatnonzero(present)
        commanded = [ids[k] for k in rows.tolist()]
        estimates, targets = at[present], self.traffic.goals[present]
        arrived = self.traffic.arrived_rows
        # Every known object is routed, so every one seen has a goal.
        moving = np.ones(rows.size, dtype=bool)
        waypoints = ~arrived[present]
        placed = [ids[k] for k in np.flatnonzero(present & arrived).tolist() if self._settled(ids[k])]
        decision = None
        if map_cells:
            decision = self.controller.update(
                estimates, targets, moving, measured_steer, commanded, waypoints
            )
            twists = decision.twists
        else:
            twists = self.controller.plan(estimates, targets, moving, commanded, waypoints)
        end = time.perf_counter()
        return ControlCycle(
            commanded,
            estimates,
            twists,
            moving,
            decision,
            placed,
            targets,
            1e3 * (after_traffic - before_traffic),
            1e3 * (end - begin),
        )

    def _settled(self, ident: int) -> bool:
        """Whether `ident`, seen now at the last slot of its route, has had its estimate at its
        out-feed goal for `dwell` cycles."""
        s, known = self.setup, self.known[ident]
        goal, estimate = self.destination(ident), known.estimate
        assert estimate is not None
        close = (
            math.hypot(estimate[0] - goal[0], estimate[1] - goal[1]) <= s.placement_xy
            and abs(wrap_scalar(estimate[2] - goal[2])) <= s.placement_yaw
        )
        known.settled = known.settled + 1 if close else 0
        return known.settled >= s.dwell

    def status(self, ident: int, now: float) -> Status:
        """What is known of object `ident` at `now` (s); ARRIVED once placed (settled at its goal)."""
        known = self.known.get(ident)
        if known is None:
            return Status.UNANNOUNCED
        if now - known.seen > self.setup.pose_timeout + 1e-9:
            return Status.LOST
        if known.settled >= self.setup.dwell:
            return Status.ARRIVED
        tracked = self.traffic.objects[ident]
        waiting = tracked.waiting_since is not None and tracked.reached == tracked.front
        return Status.WAITING if waiting else Status.MOVING
