"""Traffic for many objects on one table: each object's destination becomes a sequence of goals,
and reservations keep every two footprints at least one cell pitch plus a margin apart.

The table is cut into square slots of side S = object extent + pitch + margin. An object owns
the slots it holds (reserved for it alone); its footprint, grown by (pitch + margin) / 2 on
every side, stays inside them. Two objects hold disjoint slots, so their footprints are at least
pitch + margin apart (less twice the tracking error the margin is sized for): no cell is ever
under two objects, and each object is the single object of the paper on cells of its own.

Routes run on one-way lanes: along rows only east (+x); along column i only north (+y) for even
i and south for odd i. The slot graph is then acyclic: an east move raises the column, and
within a column every move goes the same way. Reservations grow at the front of a route, one
slot at a time, at most `lookahead` slots past the one the object has reached, and are given
to the object that asked first (then the lower id). A slot is released once the grown
footprint has left it.

No deadlock: an object waits only for the holder of the next slot of its route. That slot lies
after the waiter's front slot in the acyclic order, and the holder's front is at or after it,
so along a chain of waiting objects the front slots strictly rise: the chain cannot close
into a cycle, and it ends at an object that is not waiting. That one is driving towards a
reserved slot (the law converges, so it reaches it), or it has reached its destination, where
an out-feed removes it. Either way it moves on and releases a slot, and the first to ask for
that slot gets it; by induction along the acyclic order every object reaches its destination.
Objects that never move (an unannounced one, a lost one, one parked at a goal that is no
out-feed) hold their slots for good; a route meeting them is planned again around them, and an
object that still waits longer than `stall_limit` s is reported as stalled (`deadlocks`).

No rclpy here.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fadm_core.config import CellLayout
from fadm_core.footprints import posed

Pose = tuple[float, float, float]
Slot = tuple[int, int]  # (column, row)


@dataclass(frozen=True)
class SlotGrid:
    """Square slots of side `size` (m), slot (0, 0) centred at (`x0`, `y0`) (m, `table`)."""

    x0: float
    y0: float
    size: float
    cols: int
    rows: int

    def centre(self, slot: Slot) -> tuple[float, float]:
        return self.x0 + slot[0] * self.size, self.y0 + slot[1] * self.size

    def inside(self, slot: Slot) -> bool:
        return 0 <= slot[0] < self.cols and 0 <= slot[1] < self.rows

    def slot_of(self, x: float, y: float) -> Slot | None:
        """The slot containing (x, y) (m), or None off the slots."""
        slot = (round((x - self.x0) / self.size), round((y - self.y0) / self.size))
        return slot if self.inside(slot) else None

    def overlapping(self, corners: NDArray) -> list[Slot]:
        """The slots the bounding box of `corners` ((k, 2), m) overlaps, clipped to the grid."""
        low = np.floor((corners.min(axis=0) - (self.x0, self.y0)) / self.size + 0.5).astype(int)
        high = np.ceil((corners.max(axis=0) - (self.x0, self.y0)) / self.size - 0.5).astype(int)
        return [
            (c, r)
            for c in range(max(low[0], 0), min(high[0], self.cols - 1) + 1)
            for r in range(max(low[1], 0), min(high[1], self.rows - 1) + 1)
        ]

    def successors(self, slot: Slot) -> list[Slot]:
        """The slots one move away on the one-way lanes: east, then north (even column) or south (odd)."""
        column, row = slot
        vertical = 1 if column % 2 == 0 else -1
        steps = [(column + 1, row), (column, row + vertical)]
        return [s for s in steps if self.inside(s)]


def slot_grid(layout: CellLayout, pitch: float, extent: float, margin: float) -> SlotGrid:
    """The slots on the table of `layout` (cells at `pitch` m; the table reaches pitch / 2 past the
    outer cell centres), for objects `extent` m across (the largest side) with gap margin `margin` m."""
    size = extent + pitch + margin
    x_min, x_max = float(layout.x.min()) - pitch / 2, float(layout.x.max()) + pitch / 2
    y_min, y_max = float(layout.y.min()) - pitch / 2, float(layout.y.max()) + pitch / 2
    cols, rows = int((x_max - x_min) // size), int((y_max - y_min) // size)
    if cols < 1 or rows < 1:
        raise ValueError(f"the table ({x_max - x_min:g} x {y_max - y_min:g} m) holds no slot of {size:g} m")
    return SlotGrid(
        0.5 * (x_min + x_max) - 0.5 * (cols - 1) * size,
        0.5 * (y_min + y_max) - 0.5 * (rows - 1) * size,
        size,
        cols,
        rows,
    )


def blocked_slots(
    grid: SlotGrid, cells: NDArray, dead: NDArray, vertices: NDArray, max_dead_share: float
) -> set[Slot]:
    """Slots an object should not cross: where its footprint, centred in the slot or half a slot
    off it along an axis (where it passes on the way in or out), has more than `max_dead_share`
    of the cells under it dead. `cells` (n, 2) m, `dead` (n,) bool."""
    if not dead.any():
        return set()
    blocked: set[Slot] = set()
    half = grid.size / 2
    for column in range(grid.cols):
        for row in range(grid.rows):
            x, y = grid.centre((column, row))
            for dx, dy in ((0.0, 0.0), (half, 0.0), (-half, 0.0), (0.0, half), (0.0, -half)):
                under = _inside(posed(vertices, (x + dx, y + dy, 0.0)), cells)
                count = int(under.sum())
                if count and int(dead[under].sum()) > max_dead_share * count:
                    blocked.add((column, row))
                    break
    return blocked


def _inside(corners: NDArray, points: NDArray) -> NDArray[np.bool_]:
    """Which `points` lie in the convex polygon `corners` (counter-clockwise), boundary included."""
    edges = np.roll(corners, -1, axis=0) - corners
    cross = edges[:, 0] * (points[:, None, 1] - corners[:, 1]) - edges[:, 1] * (
        points[:, None, 0] - corners[:, 0]
    )
    return np.all(cross >= -1e-12, axis=1)


@dataclass
class Tracked:
    """One object traffic knows of."""

    ident: int
    route: list[Slot]  # slots from where it entered to its destination; empty for a static object
    final: Pose  # the goal at the destination
    out_feed: bool  # its destination drains (an out-feed removes it there)
    rear: int = 0  # index in `route` of the first slot it holds
    front: int = 0  # index of the last slot it holds
    reached: int = 0  # index of the last slot whose centre it has reached
    waiting_since: float | None = None  # s, since when it asks for route[front + 1]
    turned: bool = False  # its yaw is off by more than max_yaw_error
    # (s, m, goal): when it last came closer to its goal, how close, and that goal
    progress: tuple[float, float, Pose | None] = (0.0, math.inf, None)
    stuck: bool = False  # no progress for stuck_after s: it holds its slots like an object that never moves
    lost: bool = False  # no pose: it holds its slots and gets no goal
    static: set[Slot] = field(default_factory=set)  # slots held by an object that is not routed
    goal: Pose | None = None  # the goal for the run it is on, until the run changes
    routed: bool = field(init=False)  # it has a route: a static object never gets one

    def __post_init__(self) -> None:
        self.routed = bool(self.route)


class Traffic:
    """Routes and reservations for objects whose footprint has body-frame `vertices` ((k, 2), m).

    `gap`: pitch + margin (m), the least gap between footprints; `tracking` (m): how far an
    object may be from its route and still count as on it (a share of the margin). `blocked`:
    slots no route crosses (dead cells). `out_feeds`: destination slots that drain.
    `release_slack` (m): a slot behind is released when the grown footprint is within this of
    having left it (the pose estimate's noise; the gap shrinks by as much). `max_yaw_error`
    (rad): an object turned further than this from its destination's yaw (its footprint then
    reaches out of its slots' shape) is granted no further slot until the law has turned it back.
    `stuck_after` (s): an object that has come no closer to its goal for this long (held by dead
    cells, say) is treated as one that never moves: routes are planned around it.
    """

    def __init__(
        self,
        grid: SlotGrid,
        vertices: NDArray,
        gap: float,
        tracking: float,
        *,
        lookahead: int = 2,
        blocked: Iterable[Slot] = (),
        out_feeds: Iterable[Slot] = (),
        stall_limit: float = 60.0,
        release_slack: float = 0.002,
        max_yaw_error: float = math.inf,
        stuck_after: float = math.inf,
    ) -> None:
        self.grid = grid
        self.vertices = np.asarray(vertices, dtype=float)
        self.gap = gap
        self.tracking = tracking
        self.lookahead = lookahead
        self.blocked = set(blocked)
        self.out_feeds = set(out_feeds)
        self.stall_limit = stall_limit
        self.release_slack = release_slack
        self.max_yaw_error = max_yaw_error
        self.stuck_after = stuck_after
        self.objects: dict[int, Tracked] = {}
        self.holder: dict[Slot, int] = {}
        self.deadlocks = 0  # objects that waited longer than stall_limit (each counted once)
        self.conflicts = 0  # unannounced objects seen in slots reserved for another
        self.diverted = 0  # objects sent to another out-feed, theirs cut off for good
        self._stalled: set[int] = set()

    # -- objects in and out -------------------------------------------------------------------

    def refuse_destination(self, ident: int, start: Slot | None, destination: Pose) -> str | None:
        """Why `destination` cannot be `ident`'s, or None."""
        if not all(math.isfinite(v) for v in destination):
            return f"destination {destination} is not finite"
        slot = self.grid.slot_of(destination[0], destination[1])
        if slot is None:
            return f"destination ({destination[0]:.4g}, {destination[1]:.4g}) m is off the table"
        grown = self._grown_corners(destination)
        if set(self.grid.overlapping(grown)) != {slot}:
            return (
                f"destination ({destination[0]:.4g}, {destination[1]:.4g}) m: the footprint with its gap "
                f"does not fit in slot {slot}"
            )
        if slot in self.blocked:
            return f"destination slot {slot} is blocked (dead cells under it)"
        holder = self.holder.get(slot)
        if slot not in self.out_feeds:
            # An out-feed drains, so objects bound for it queue; any other destination is parked on.
            if holder is not None and holder != ident:
                return f"destination slot {slot} is reserved by object {holder}"
            for other in self.objects.values():
                if other.ident != ident and other.routed and other.route[-1] == slot:
                    return f"destination slot {slot} is object {other.ident}'s destination"
        if start is not None and not self._route(start, slot, avoid_static=True):
            return f"no route from slot {start} to slot {slot} on the one-way lanes around blocked slots"
        return None

    def add(self, ident: int, pose: Pose, destination: Pose) -> str | None:
        """Take object `ident`, now at `pose` (centred in a free slot), to `destination`.

        Returns why it is refused, or None; a refused object is not taken (nor reserved for)."""
        if ident in self.objects:
            return f"object {ident} is already known"
        start = self.grid.slot_of(pose[0], pose[1])
        if start is None:
            return f"object {ident} at ({pose[0]:.4g}, {pose[1]:.4g}) m is off the slots"
        if start in self.holder:
            return f"object {ident}'s slot {start} is reserved by object {self.holder[start]}"
        reason = self.refuse_destination(ident, start, destination)
        if reason is not None:
            return reason
        final = self.grid.slot_of(destination[0], destination[1])
        assert final is not None
        route = self._route(start, final, avoid_static=True)
        self.objects[ident] = Tracked(ident, route, destination, final in self.out_feeds)
        self.holder[start] = ident
        return None

    def observe_unannounced(self, ident: int, pose: Pose) -> None:
        """An object seen by the pose source but never added: hold every slot its grown footprint
        touches, for good (it is kept clear of). Slots reserved for others are counted as conflicts."""
        tracked = self.objects.setdefault(ident, Tracked(ident, [], pose, False))
        if tracked.routed:
            return
        for slot in self.grid.overlapping(self._grown_corners(pose)):
            holder = self.holder.get(slot)
            if holder is None:
                self.holder[slot] = ident
                tracked.static.add(slot)
            elif holder != ident:
                self.conflicts += 1

    def remove(self, ident: int) -> None:
        """Object `ident` left the table (an out-feed took it): its slots are free."""
        self.objects.pop(ident)
        self._stalled.discard(ident)
        for slot in [s for s, holder in self.holder.items() if holder == ident]:
            del self.holder[slot]

    def held(self, ident: int) -> list[Slot]:
        return [s for s, holder in self.holder.items() if holder == ident]

    def arrived(self, ident: int) -> bool:
        """Whether `ident` has reached the last slot of its route (its goal is the destination)."""
        tracked = self.objects[ident]
        return tracked.routed and tracked.reached == len(tracked.route) - 1

    # -- each cycle -----------------------------------------------------------------------------

    def update(self, now: float, poses: Mapping[int, Pose | None]) -> dict[int, Pose]:
        """The goal of every routed object that has a pose, for its pose estimate in `poses`
        (None: lost, its slots stay held). `now` in s orders the requests."""
        seen: list[Tracked] = []
        for ident, tracked in self.objects.items():
            if not tracked.routed:
                continue
            pose = poses.get(ident)
            tracked.lost = pose is None
            if pose is not None:
                self._advance(tracked, pose)
                self._watch(tracked, pose, self._goal(tracked), now)
                tracked.turned = (
                    abs(math.remainder(pose[2] - tracked.final[2], 2.0 * math.pi)) > self.max_yaw_error
                )
                seen.append(tracked)
        self._grant(now)
        return {tracked.ident: self._goal(tracked) for tracked in seen}

    def _advance(self, tracked: Tracked, pose: Pose) -> None:
        """Mark the slots of the straight run ahead that `pose` has reached; release those behind."""
        route, grid = tracked.route, self.grid
        while tracked.reached < tracked.front:
            ahead = grid.centre(route[tracked.reached + 1])
            ux, uy = _step(route[tracked.reached], route[tracked.reached + 1])
            if (pose[0] - ahead[0]) * ux + (pose[1] - ahead[1]) * uy < -self.tracking:
                break
            tracked.reached += 1
            tracked.goal = None
        while tracked.rear < tracked.reached:
            cx, cy = grid.centre(route[tracked.rear])
            if max(abs(pose[0] - cx), abs(pose[1] - cy)) < grid.size - self.release_slack:
                break
            del self.holder[route[tracked.rear]]
            tracked.rear += 1

    def _watch(self, tracked: Tracked, pose: Pose, goal: Pose, now: float) -> None:
        """Mark `tracked` stuck when it has come no closer to its `goal` for `stuck_after` s."""
        distance = math.hypot(pose[0] - goal[0], pose[1] - goal[1])
        since, closest, before = tracked.progress
        if (
            goal != before
            or distance < closest - self.tracking
            or distance <= self.tracking
            or tracked.waiting_since is not None
        ):
            tracked.progress = (now, distance, goal)
            tracked.stuck = False
        else:
            tracked.stuck = now - since > self.stuck_after

    def _grant(self, now: float) -> None:
        """Give free next slots to the objects asking for them, first asked first served."""
        asking = []
        for tracked in self.objects.values():
            if not tracked.routed or tracked.front == len(tracked.route) - 1:
                tracked.waiting_since = None
                continue
            if tracked.front - tracked.reached >= self.lookahead or tracked.turned or tracked.lost:
                continue
            if tracked.waiting_since is None:
                tracked.waiting_since = now
            asking.append(tracked)
        asking.sort(key=lambda t: (t.waiting_since, t.ident))
        for tracked in asking:
            wanted = tracked.route[tracked.front + 1]
            holder = self.holder.get(wanted)
            if holder is None and wanted not in self.blocked:
                self.holder[wanted] = tracked.ident
                tracked.front += 1
                tracked.goal = None
                tracked.waiting_since = None
                self._stalled.discard(tracked.ident)
                continue
            if holder is not None and self._is_static(holder):
                self._replan(tracked)
            assert tracked.waiting_since is not None
            if now - tracked.waiting_since > self.stall_limit and tracked.ident not in self._stalled:
                self._stalled.add(tracked.ident)
                self.deadlocks += 1

    def _is_static(self, ident: int) -> bool:
        other = self.objects[ident]
        parked = other.front == len(other.route) - 1 and not other.out_feed
        return not other.routed or other.lost or other.stuck or parked

    def _replan(self, tracked: Tracked) -> None:
        """A new route from the front slot around the slots that never free, if there is one; if
        there is none and the destination is an out-feed, the nearest out-feed still reachable
        (the parcel is diverted, counted in `diverted`): on one-way lanes an object that never
        moves can cut a destination off for good, and the parcels queued for it would wait for
        ever."""
        front = tracked.route[tracked.front]
        rest = self._route(front, tracked.route[-1], avoid_static=True)
        if not rest and tracked.out_feed:
            reachable = [
                route
                for route in (
                    self._route(front, slot, avoid_static=True)
                    for slot in sorted(self.out_feeds - self.blocked - {tracked.route[-1]})
                )
                if route
            ]
            if reachable:
                rest = min(reachable, key=len)
                tracked.final = (*self.grid.centre(rest[-1]), tracked.final[2])
                self.diverted += 1
        if rest:
            tracked.route = tracked.route[: tracked.front] + rest
            tracked.goal = None

    def _goal(self, tracked: Tracked) -> Pose:
        """The end of the straight run of held slots from the last reached one; the destination
        at the end of the route. Kept until the object reaches a slot, is granted one or is routed
        anew."""
        if tracked.goal is not None:
            return tracked.goal
        route, last = tracked.route, len(tracked.route) - 1
        if tracked.reached == last:
            goal = tracked.final
        else:
            start = end = tracked.reached
            step = _step(route[start], route[start + 1]) if start < tracked.front else (0, 0)
            while end < tracked.front and _step(route[end], route[end + 1]) == step:
                end += 1
            x, y = self.grid.centre(route[end]) if end < last else tracked.final[:2]
            goal = (x, y, tracked.final[2])
        tracked.goal = goal
        return goal

    # -- routes ---------------------------------------------------------------------------------

    def _route(self, start: Slot, goal: Slot, *, avoid_static: bool) -> list[Slot]:
        """Fewest moves from `start` to `goal` on the one-way lanes, around the blocked slots (and
        those of objects that never move); [] when there is none."""
        avoid = set(self.blocked)
        if avoid_static:
            avoid |= {
                s for s, holder in self.holder.items() if holder in self.objects and self._is_static(holder)
            }
        avoid.discard(start)
        # Ties go to the route that moves east earliest (each move 0 east, 1 along a column), even
        # at the cost of a turn: objects leave the west column (the in-feeds') at once instead of
        # queueing along it, and spread over the columns.
        queue: list[tuple[int, tuple[int, ...], Slot, tuple[Slot, ...]]] = [(0, (), (0, 0), (start,))]
        seen: set[tuple[Slot, Slot]] = set()
        while queue:
            moves, kinds, heading, path = heapq.heappop(queue)
            slot = path[-1]
            if slot == goal:
                return list(path)
            if (slot, heading) in seen:
                continue
            seen.add((slot, heading))
            for after in self.grid.successors(slot):
                if after in avoid:
                    continue
                step = _step(slot, after)
                heapq.heappush(queue, (moves + 1, (*kinds, int(step[0] == 0)), step, (*path, after)))
        return []

    def _grown_corners(self, pose: Pose) -> NDArray[np.float64]:
        """The footprint's bounding corners at `pose`, grown by half the gap (m)."""
        corners = posed(self.vertices, pose)
        half = 0.5 * self.gap
        low, high = corners.min(axis=0) - half, corners.max(axis=0) + half
        # Shrunk by a hair: a footprint filling its slot exactly touches no neighbour.
        hair = 1e-9
        return np.array([[low[0] + hair, low[1] + hair], [high[0] - hair, high[1] - hair]])


def _step(a: Slot, b: Slot) -> Slot:
    return b[0] - a[0], b[1] - a[1]
