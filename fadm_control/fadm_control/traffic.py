"""Traffic for many objects on one table: each object's destination becomes a sequence of goals,
and reservations keep every two footprints at least one cell pitch plus a margin apart.

The table is cut into square slots of side S = object extent + pitch + margin. An object owns
the slots it holds (reserved for it alone); its footprint, grown by (pitch + margin) / 2 on
every side, stays inside them. Two objects hold disjoint slots, so their footprints are at least
pitch + margin apart (less twice the tracking error the margin is sized for): no cell is ever
under two objects, and each object is the single object of the paper on cells of its own.

Routes run on one-way lanes: along rows only east (+x); along column i only north (+y) for even
i and south for odd i. The slot graph is then acyclic: an east move raises the column, and
within a column every move goes the same way. Of the shortest routes, an object takes the one
through the fewest slots that other objects' routes still run through. Reservations grow at the
front of a route, one slot at a time, at most `lookahead` slots past the one the object has
reached, and are given to the object that asked first (then the lower id). A slot is released
once the grown footprint has left it.

Trailing: a slot whose holder has reached its centre and goes on straight through it may be
held with it by the next object of the lane, entering it the same way. That one trails it: its
goal stays one slot (S) behind the holder's pose along the lane, so their centres stay S apart
along it and the grown footprints do not overlap (the holder moves only on along the lane, or
off it sideways); it takes no free slot until the holder has freed the slots they share (the
holder may need the next one), and it has them alone as the holder frees them.

No deadlock: an object waits only for the holder of the next slot of its route, or for the
object it trails. The next slot lies after the waiter's front slot in the acyclic order, and
the holder's front is at or after it: the front rises strictly. A trailed object's front is at
or after the trailer's; where it is the same slot, the trailed object holds it and so does not
trail there, and its own wait raises the front strictly. So along a chain of waiting objects
the front slots rise, strictly at least every second step: the chain cannot close into a
cycle, and it ends at an object that is not waiting. That one is driving towards a
reserved slot (the law converges, so it reaches it), or it has reached its destination, where
an out-feed removes it. Either way it moves on and releases a slot, and the first to ask for
that slot gets it; by induction along the acyclic order every object reaches its destination.
A slot handed on to a trailer is not released, so a lane's stream of trailers could keep a
crossing slot from an object waiting to cross for ever: once that one has waited `yield_after`
s, no object that asked after it trails into the slot, and the stream frees it.
Objects that never move (an unannounced one, a lost one, one parked at a goal that is no
out-feed) hold their slots for good; a route meeting them is planned again around them, and an
object that still waits longer than `stall_limit` s is reported as stalled (`deadlocks`). One
that trails an object that stops moving (lost, stuck) gives back the shared slots its grown
footprint does not reach into and is routed round it; where it already reaches into them, it
backs off within the slot it has reached, which it holds, and then gives them back. Where the
slot it has reached is the one they share (the other stopped a hair short of leaving it), it
is one slot behind the other along their lane, and goes on round it off the lane, sideways,
taking free slots: it gives the shared one back as it leaves it. Where another object trails
it there, that one keeps one slot behind it only while it does not come back, so a chain of
trailers behind an object that will not move on backs off from its tail: the last of the
chain is trailed by none, so it backs off (or gives the slots back at once), and then the one
it trailed is trailed by none. No object starts to trail one in such a chain or one backing
off, so the chain shrinks by one at each back-off, and every object of it is then an object
waiting for the holder of its next slot, as above.

No rclpy here.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from itertools import chain
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fadm_core.arrays import FloatArray
from fadm_core.config import CellLayout
from fadm_core.footprints import posed
from fadm_core.se2 import wrap_angle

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
        slot = self._rounded(x, y)
        return slot if self.inside(slot) else None

    def nearest(self, x: float, y: float) -> Slot:
        """The slot containing (x, y) (m), or the nearest one off the slots."""
        column, row = self._rounded(x, y)
        return min(max(column, 0), self.cols - 1), min(max(row, 0), self.rows - 1)

    def _rounded(self, x: float, y: float) -> Slot:
        return round((x - self.x0) / self.size), round((y - self.y0) / self.size)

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
    grid: SlotGrid,
    cells: NDArray,
    dead: NDArray,
    vertices: NDArray,
    max_dead_share: float,
    step: float,
    slots: Iterable[Slot] | None = None,
) -> set[Slot]:
    """Slots an object should not cross: where its footprint, anywhere on the slot's two axes
    (where it passes, in steps of at most `step` m from the centre to the slot's edges), has more
    than `max_dead_share` of the cells under it dead. `cells` (n, 2) m, `dead` (n,) bool. Only
    `slots` are looked at, if given (every slot otherwise)."""
    if not dead.any():
        return set()
    blocked: set[Slot] = set()
    half = grid.size / 2
    count = math.ceil(half / step)
    along = np.linspace(-half, half, 2 * count + 1)
    offsets = [(float(d), 0.0) for d in along] + [(0.0, float(d)) for d in along if d != 0.0]
    reach = half + float(np.max(np.abs(vertices)))
    every = ((column, row) for column in range(grid.cols) for row in range(grid.rows))
    for slot in every if slots is None else slots:
        x, y = grid.centre(slot)
        near = (np.abs(cells[:, 0] - x) <= reach) & (np.abs(cells[:, 1] - y) <= reach)
        if not dead[near].any():
            continue
        nearby, broken = cells[near], dead[near]
        for dx, dy in offsets:
            under = _inside(posed(vertices, (x + dx, y + dy, 0.0)), nearby)
            total = int(under.sum())
            if total and int(broken[under].sum()) > max_dead_share * total:
                blocked.add(slot)
                break
    return blocked


def slots_near(grid: SlotGrid, points: NDArray) -> set[Slot]:
    """The slots whose check in `blocked_slots` the cells at `points` ((k, 2) m) take part in:
    each one's slot and its eight neighbours (a footprint on a slot's axes stays within them)."""
    near: set[Slot] = set()
    for x, y in points.tolist():
        column, row = grid.nearest(x, y)
        near.update(
            (c, r)
            for c in range(column - 1, column + 2)
            for r in range(row - 1, row + 2)
            if grid.inside((c, r))
        )
    return near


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
    stuck: bool = False  # no progress for stuck_after s: it holds its slots like an object that never moves
    lost: bool = False  # no pose: it holds its slots and gets no goal
    static: set[Slot] = field(default_factory=set)  # slots held by an object that is not routed
    lead: int | None = None  # the object whose slots at the front it trails (held with it), if any
    # Its trailed object will not move on and its footprint still reaches into their shared slot:
    # it backs off to the centre of the last slot it reached, to give that slot back.
    backing: bool = False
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
    `yield_after` (s): an object that has waited this long for a slot is not passed over by
    trailers (`_yielding`).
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
        yield_after: float = 3.0,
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
        self.yield_after = yield_after
        self.release_slack = release_slack
        self.max_yaw_error = max_yaw_error
        self.stuck_after = stuck_after
        self.objects: dict[int, Tracked] = {}
        self.holder: dict[Slot, int] = {}
        # Slots held with their holder by the object trailing it: it has them once the holder frees them.
        self.trailer: dict[Slot, int] = {}
        # The holder of every slot by its index (column * rows + row), -1 for none: `holder` in an
        # array, kept in step by _take and _free.
        self._held_by = np.full(grid.cols * grid.rows, -1, dtype=np.int64)
        # Every slot's centre (m) by its index.
        self._centres = np.array([grid.centre(divmod(k, grid.rows)) for k in range(grid.cols * grid.rows)])
        self._rows = _Rows()
        self._changed: dict[int, Tracked] = {}  # objects whose rows are to be put again (`_flush`)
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
        if ident < 0:
            return f"object id {ident} is negative (ids are uint32)"
        if ident in self.objects:
            return f"object {ident} is already known"
        start = self.grid.slot_of(pose[0], pose[1])
        if start is None:
            return f"object {ident} at ({pose[0]:.4g}, {pose[1]:.4g}) m is off the slots"
        if start in self.holder:
            return f"object {ident}'s slot {start} is reserved by object {self.holder[start]}"
        reachable = self._reachable(start, destination)
        reason = self.refuse_destination(ident, start, reachable)
        if reason is not None:
            return reason
        self.diverted += int(reachable != destination)
        destination = reachable
        final = self.grid.slot_of(destination[0], destination[1])
        assert final is not None
        route = self._route(start, final, avoid_static=True)
        tracked = Tracked(ident, route, destination, final in self.out_feeds)
        self.objects[ident] = tracked
        self._take(start, ident)
        self._rows.append(tracked, self._row_of(tracked))
        return None

    def _reachable(self, start: Slot, destination: Pose) -> Pose:
        """`destination`, unless it is an out-feed in service that the lanes round the blocked
        slots do not reach from `start`: then the nearest out-feed they do reach (the parcel is
        diverted, as one cut off on its way), if there is one."""
        if not all(math.isfinite(v) for v in destination):
            return destination
        slot = self.grid.slot_of(destination[0], destination[1])
        if slot is None or slot not in self.out_feeds or slot in self.blocked:
            return destination
        if self._route(start, slot, avoid_static=True):
            return destination
        nearest = self._nearest_out_feed(start, slot)
        return (*self.grid.centre(nearest[-1]), destination[2]) if nearest else destination

    def observe_unannounced(self, ident: int, pose: Pose) -> None:
        """An object seen by the pose source but never added: hold every slot its grown footprint
        touches, for good (it is kept clear of). Slots reserved for others are counted as conflicts."""
        if ident < 0:
            raise ValueError(f"object id {ident} is negative (ids are uint32)")
        tracked = self.objects.setdefault(ident, Tracked(ident, [], pose, False))
        if tracked.routed:
            return
        for slot in self.grid.overlapping(self._grown_corners(pose)):
            holder = self.holder.get(slot)
            if holder is None:
                self._take(slot, ident)
                tracked.static.add(slot)
            elif holder != ident:
                self.conflicts += 1

    def remove(self, ident: int) -> None:
        """Object `ident` left the table (an out-feed took it): its slots are free."""
        if self.objects.pop(ident).routed:
            self._rows.delete(ident)
        self._changed.pop(ident, None)
        self._stalled.discard(ident)
        for slot in [s for s, trailer in self.trailer.items() if trailer == ident]:
            del self.trailer[slot]
        for slot in [s for s, holder in self.holder.items() if holder == ident]:
            self._free(slot)

    def held(self, ident: int) -> list[Slot]:
        """The slots `ident` holds, alone or trailing their holder."""
        alone = [s for s, holder in self.holder.items() if holder == ident]
        return alone + [s for s, trailer in self.trailer.items() if trailer == ident]

    def arrived(self, ident: int) -> bool:
        """Whether `ident` has reached the last slot of its route (its goal is the destination)."""
        tracked = self.objects[ident]
        return tracked.routed and tracked.reached == len(tracked.route) - 1

    def _take(self, slot: Slot, ident: int) -> None:
        self.holder[slot] = ident
        self._held_by[self._index(slot)] = ident

    def _free(self, slot: Slot) -> None:
        """`slot`'s holder has left it: it is free, or its trailer's alone."""
        trailer = self.trailer.pop(slot, None)
        if trailer is None:
            del self.holder[slot]
            self._held_by[self._index(slot)] = -1
            return
        self._take(slot, trailer)
        tracked = self.objects[trailer]
        if tracked.route[tracked.front] == slot:
            # Its trailed slots are the last of its route it holds, freed in the order they were held.
            tracked.lead = None
            tracked.backing = False
            self._refresh(tracked)

    def _index(self, slot: Slot) -> int:
        return slot[0] * self.grid.rows + slot[1]

    # -- each cycle -----------------------------------------------------------------------------

    @property
    def routed_ids(self) -> list[int]:
        """The routed objects' ids, in the order of the rows of `cycle`'s poses and of `goals`."""
        return self._rows.ids_list

    @property
    def goals(self) -> FloatArray:
        """(m, 3): each routed object's goal (x, y m, yaw rad), as of the last cycle."""
        return self._rows.goal

    @property
    def arrived_rows(self) -> NDArray[np.bool_]:
        """(m,): whether each routed object has reached the last slot of its route."""
        return self._rows.reached == self._rows.last

    def update(self, now: float, poses: Mapping[int, Pose | None]) -> dict[int, Pose]:
        """`cycle` for the pose estimates in `poses` (by id; None or missing: lost); the goal of
        every routed object that has a pose."""
        at = pose_rows([poses.get(ident) for ident in self._rows.ids_list])
        self.cycle(now, at)
        present = ~np.isnan(at[:, 0])
        goals = self._rows.goal[present]
        return dict(zip(self._rows.ids[present].tolist(), map(tuple, goals.tolist()), strict=True))

    def cycle(self, now: float, at: FloatArray) -> None:
        """One cycle at `now` (s, which orders the requests) for the routed objects' pose
        estimates `at` ((m, 3), in the order of `routed_ids`; a row of NaN: no pose, the object
        is lost and its slots stay held). Their goals are then in `goals`.

        What every object needs each cycle is checked in arrays over the routed objects (`_Rows`):
        whether it reached the next slot of its run or left the last one behind, whether it came
        closer to its goal, how far it is turned. Only the objects where something happens (a slot
        reached or left, a free slot to ask for, a holder that may never move) go through the
        reservations one by one."""
        rows = self._rows
        lost = np.isnan(at[:, 0])
        for k in (lost != rows.lost).nonzero()[0].tolist():
            rows.tracked[k].lost = bool(lost[k])
        rows.lost = lost
        present = ~lost
        # NaN marks no slot to reach (or leave): every comparison with it is False, as for the lost.
        reaches = ((at[:, :2] - rows.ahead) * rows.step).sum(axis=1)
        leaves = np.abs(at[:, :2] - rows.behind).max(axis=1)
        moved = (reaches >= -self.tracking) | (leaves >= self.grid.size - self.release_slack)
        self._flush()
        for k in moved.nonzero()[0].tolist():
            pose_x, pose_y, pose_yaw = at[k].tolist()
            self._advance(rows.tracked[k], (pose_x, pose_y, pose_yaw))
            self._refresh(rows.tracked[k])
        self._flush()
        self._watch(now, at, present)
        turned = np.abs(wrap_angle(at[:, 2] - rows.final_yaw)) > self.max_yaw_error
        rows.turned = np.where(present, turned, rows.turned)
        self._grant(now, at)
        self._flush()
        self._hold_back(at)

    def _hold_back(self, at: FloatArray) -> None:
        """The goals (`goals`): each object's run goal, but for an object trailing another no
        further along their lane than one slot behind where the other was last seen (`at`: the
        rows' poses). The other moves only on along the lane or off it sideways, so the two grown
        footprints never overlap; one whose trailed object will not move (lost, stuck) gives the
        trailed slots its own grown footprint does not reach back."""
        rows = self._rows
        trailing = (rows.lead >= 0).nonzero()[0]
        leader = self._row_index(rows.lead[trailing])
        halted = self._halted_chains(trailing, leader)
        if halted:
            for k in halted:
                self._untrail(k, at[k])
            self._flush()
            trailing = (rows.lead >= 0).nonzero()[0]
            leader = self._row_index(rows.lead[trailing])
        rows.goal = rows.run_goal.copy()
        if not trailing.size:
            return
        step = rows.lead_step[trailing]
        seen = np.einsum("ij,ij->i", at[leader, :2], step)
        unseen = np.isnan(seen)
        if unseen.any():
            seen[unseen] = rows.lead_along[trailing[unseen]]
        rows.lead_along[trailing] = seen
        run = rows.run_goal[trailing, :2]
        over = np.maximum(np.einsum("ij,ij->i", run, step) - (seen - self.grid.size), 0.0)
        rows.goal[trailing, :2] = run - over[:, None] * step

    def _halted_chains(self, trailing: NDArray[np.intp], leader: NDArray[np.int64]) -> list[int]:
        """Of the rows `trailing` (trailing the rows `leader`), those in a chain of trailers
        behind an object that will not move on (lost, stuck), the chain's tail first: each is
        followed only by those after it, so each can back off once those have (`_untrail`)."""
        rows = self._rows
        chained = np.zeros(len(rows.ids), dtype=bool)
        behind = (rows.lost | rows.stuck)[leader]
        chain: list[int] = []
        while behind.any():
            chain += trailing[behind].tolist()
            chained[trailing[behind]] = True
            behind = chained[leader] & ~chained[trailing]
        return chain[::-1]

    def _untrail(self, k: int, pose: FloatArray) -> None:
        """Row `k`'s object gives back the slots it trails that its grown footprint at `pose` does
        not reach into (its trailed object, or one further up its chain of trailers, will not
        move on: traffic routes it round). Where it still reaches into one, it backs off to the
        centre of the last slot it reached, which it holds, once no other object trails it
        there: that one keeps one slot behind it only while it does not come back, and backs
        off first."""
        tracked = self._rows.tracked[k]
        if np.isnan(pose[0]):
            return
        x, y, yaw = pose.tolist()
        touched = set(self.grid.overlapping(self._grown_corners((x, y, yaw))))
        route = tracked.route
        while (
            tracked.front > tracked.reached
            and self.trailer.get(route[tracked.front]) == tracked.ident
            and route[tracked.front] not in touched
        ):
            del self.trailer[route[tracked.front]]
            tracked.front -= 1
        if self.trailer.get(route[tracked.front]) != tracked.ident:
            tracked.lead = None
        held = route[tracked.rear : tracked.reached + 1]
        followed = any(self.trailer.get(slot, tracked.ident) != tracked.ident for slot in held)
        tracked.backing = tracked.lead is not None and not followed
        self._refresh(tracked)

    def _row_index(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """The rows of the routed objects `ids` (an id of none: some row, to be checked)."""
        rows = self._rows
        if rows.order is None:
            rows.order = np.argsort(rows.ids)
        found = np.searchsorted(rows.ids, ids, sorter=rows.order)
        return rows.order[np.minimum(found, rows.ids.size - 1)]

    def _advance(self, tracked: Tracked, pose: Pose) -> None:
        """Mark the slots of the straight run ahead that `pose` has reached; release those behind."""
        route, grid = tracked.route, self.grid
        while tracked.reached < tracked.front:
            ahead = grid.centre(route[tracked.reached + 1])
            ux, uy = _step(route[tracked.reached], route[tracked.reached + 1])
            if (pose[0] - ahead[0]) * ux + (pose[1] - ahead[1]) * uy < -self.tracking:
                break
            tracked.reached += 1
        while tracked.rear < tracked.reached:
            cx, cy = grid.centre(route[tracked.rear])
            if max(abs(pose[0] - cx), abs(pose[1] - cy)) < grid.size - self.release_slack:
                break
            if self.trailer.get(route[tracked.rear]) == tracked.ident:
                del self.trailer[route[tracked.rear]]  # a slot it shared with one that will not move on
            else:
                self._free(route[tracked.rear])
            tracked.rear += 1

    def _watch(self, now: float, at: FloatArray, present: NDArray[np.bool_]) -> None:
        """Mark the objects that have come no closer to their goal (as given the cycle before) for
        `stuck_after` s as stuck (`at`: (m, 3) poses of the rows, those `present` seen now)."""
        rows = self._rows
        off = at[:, :2] - rows.goal[:, :2]
        distance = np.hypot(off[:, 0], off[:, 1])
        closer = (
            (rows.goal != rows.watched).any(axis=1)
            | (distance < rows.closest - self.tracking)
            | (distance <= self.tracking)
            | ~np.isnan(rows.waiting_since)
        )
        reset = present & closer
        rows.since = np.where(reset, now, rows.since)
        rows.closest = np.where(reset, distance, rows.closest)
        rows.watched = np.where(reset[:, None], rows.goal, rows.watched)
        stuck = np.where(reset, False, np.where(present, now - rows.since > self.stuck_after, rows.stuck))
        for k in (stuck != rows.stuck).nonzero()[0].tolist():
            rows.tracked[k].stuck = bool(stuck[k])
        rows.stuck = stuck

    def _grant(self, now: float, at: FloatArray) -> None:
        """Give free next slots to the objects asking for them, first asked first served; a slot
        held by one that has reached its centre (`at`: the rows' poses) and goes on straight
        through it, the way the asking object would enter it, is held with it: the asking object
        trails it (`_hold_back`) until it frees the slot.

        An object whose next slot is held by one that will move on (routed, seen, not stuck, and
        not about to park at a destination that is no out-feed) and that it cannot trail can only
        wait: it is not gone through one by one, as neither a grant nor a route around can come of
        it this cycle."""
        rows = self._rows
        done = rows.front == rows.last
        for k in (done & ~np.isnan(rows.waiting_since)).nonzero()[0].tolist():
            self._set_waiting(k, None)
        asking = ~done & (rows.front - rows.reached < self.lookahead) & ~rows.turned & ~rows.lost
        for k in (asking & np.isnan(rows.waiting_since)).nonzero()[0].tolist():
            self._set_waiting(k, now)
        ask = asking.nonzero()[0]
        if not ask.size:
            return
        holder = self._held_by[rows.wanted[ask]]
        moving_on = ~rows.lost & ~rows.stuck & (rows.out_feed | (rows.front < rows.last - 1))
        row = self._row_index(holder)
        waits = (holder >= 0) & (rows.ids[row] == holder) & moving_on[row]
        # Of those, the ones that may trail the holder: it is past the slot's centre, they trail
        # no other, and they need not yield the slot (`_yielding`).
        held = waits.nonzero()[0]
        asker, step = ask[held], rows.wanted_step[ask[held]]
        holder_along = (at[row[held], :2] * step).sum(axis=1)
        past = holder_along >= (self._centres[rows.wanted[asker]] * step).sum(axis=1)
        lead = rows.lead[asker]
        trailable = past & ((lead < 0) | (lead == holder[held])) & ~self._yielding(now, ask)[held]
        may = held[trailable]
        # How far along the lane each holder they may trail is (m), by the asking row.
        trail = dict(zip(ask[may].tolist(), holder_along[trailable].tolist(), strict=True))
        waits[may] = False
        # An object trailing another takes no free slot (the one trailed may need it next): it waits,
        # unless the one it trails will not move on and it has reached the slot they share.
        trails = rows.lead[ask] >= 0
        leader = self._row_index(rows.lead[ask])
        halted = trails & (rows.ids[leader] == rows.lead[ask]) & (rows.lost | rows.stuck)[leader]
        waits |= (holder < 0) & trails & ~(halted & (rows.reached[ask] == rows.front[ask]))
        for k in ask[waits].tolist():
            if now - rows.waiting_since[k] > self.stall_limit and rows.ids_list[k] not in self._stalled:
                self._stalled.add(rows.ids_list[k])
                self.deadlocks += 1
        candidates = sorted(ask[~waits].tolist(), key=lambda k: (rows.waiting_since[k], rows.ids_list[k]))
        for k in candidates:
            tracked = rows.tracked[k]
            wanted = tracked.route[tracked.front + 1]
            holder_of = self.holder.get(wanted)
            free = holder_of is None and wanted not in self.blocked
            if free or (k in trail and holder_of is not None and self._may_trail(tracked, wanted, holder_of)):
                if free:
                    self._take(wanted, tracked.ident)
                    # It goes on round the one it trailed, off their lane: `_advance` gives the
                    # shared slot back as it leaves it.
                    tracked.lead, tracked.backing = None, False
                else:
                    self.trailer[wanted] = tracked.ident
                    tracked.lead = holder_of
                    rows.lead_along[k] = trail[k]
                tracked.front += 1
                self._set_waiting(k, None)
                self._stalled.discard(tracked.ident)
                self._refresh(tracked)
                continue
            if holder_of is not None and self._is_static(holder_of):
                self._replan(tracked)
                self._refresh(tracked)
            assert tracked.waiting_since is not None
            if now - tracked.waiting_since > self.stall_limit and tracked.ident not in self._stalled:
                self._stalled.add(tracked.ident)
                self.deadlocks += 1

    def _yielding(self, now: float, ask: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Of the rows `ask`, each asking for the slot after its front, those that must not trail
        into it: another has asked for it before them and waited longer than `yield_after` s.
        Trailers hand a lane's slots on without freeing them, so a stream of them would keep a
        crossing slot from an object waiting to cross the lane for ever; the wait is bounded."""
        rows = self._rows
        wanted, since = rows.wanted[ask], rows.waiting_since[ask]
        earliest = np.full(self._held_by.size, np.inf)
        np.minimum.at(earliest, wanted, np.where(now - since > self.yield_after, since, np.inf))
        return earliest[wanted] < since

    def _may_trail(self, tracked: Tracked, wanted: Slot, holder: int) -> bool:
        """Whether `tracked` may hold `wanted` with `holder`, which is past its centre along the way
        `tracked` would enter it: `holder` has reached that slot (not only come level with its
        centre from a slot beside it), goes on straight through it that way, and no other object
        trails it there."""
        if wanted in self.trailer:
            return False
        other = self.objects[holder]
        if other.backing or self._behind_halted(other):
            return False
        index = other.route.index(wanted)
        entry = _step(tracked.route[tracked.front], wanted)
        return (
            index <= other.reached
            and index + 1 < len(other.route)
            and _step(wanted, other.route[index + 1]) == entry
        )

    def _behind_halted(self, tracked: Tracked) -> bool:
        """Whether `tracked` is in a chain of trailers behind an object that will not move on."""
        while tracked.lead is not None:
            tracked = self.objects[tracked.lead]
            if tracked.lost or tracked.stuck:
                return True
        return False

    def _set_waiting(self, k: int, since: float | None) -> None:
        self._rows.tracked[k].waiting_since = since
        self._rows.waiting_since[k] = math.nan if since is None else since

    def _row_of(self, tracked: Tracked) -> _Row:
        """What the rows' arrays hold of `tracked`'s place on its route."""
        route, grid = tracked.route, self.grid
        last = len(route) - 1
        if tracked.reached < tracked.front:
            ahead = grid.centre(route[tracked.reached + 1])
            step = _step(route[tracked.reached], route[tracked.reached + 1])
        else:
            ahead, step = (math.nan, math.nan), (0, 0)
        behind = grid.centre(route[tracked.rear]) if tracked.rear < tracked.reached else (math.nan, math.nan)
        wanted, wanted_step = 0, (0, 0)
        if tracked.front < last:
            wanted = self._index(route[tracked.front + 1])
            wanted_step = _step(route[tracked.front], route[tracked.front + 1])
        lead, lead_step = -1, (0, 0)
        if tracked.lead is not None:
            lead, lead_step = tracked.lead, _step(route[tracked.front - 1], route[tracked.front])
        return _Row(
            tracked.reached,
            tracked.front,
            last,
            ahead,
            step,
            behind,
            self._goal(tracked),
            tracked.final[2],
            wanted,
            wanted_step,
            tracked.out_feed,
            lead,
            lead_step,
        )

    def _refresh(self, tracked: Tracked) -> None:
        """`tracked`'s place on its route changed: its row is put anew at the next `_flush`."""
        self._changed[tracked.ident] = tracked

    def _flush(self) -> None:
        """Put the rows of the objects whose place changed, all at once."""
        if not self._changed:
            return
        changed = list(self._changed.values())
        self._changed.clear()
        if len(changed) <= _ONE_BY_ONE:
            for tracked in changed:
                self._rows.put_one(self._rows.ids_list.index(tracked.ident), self._row_of(tracked))
            return
        rows = self._row_index(np.fromiter((t.ident for t in changed), np.int64, len(changed)))
        self._rows.put(rows, [self._row_of(t) for t in changed])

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
            rest = self._nearest_out_feed(front, tracked.route[-1])
            if rest:
                tracked.final = (*self.grid.centre(rest[-1]), tracked.final[2])
                self.diverted += 1
        if rest:
            tracked.route = tracked.route[: tracked.front] + rest

    def _nearest_out_feed(self, start: Slot, instead: Slot) -> list[Slot]:
        """The fewest moves from `start` to an out-feed in service other than `instead`, around the
        slots that never free; [] when none is reachable."""
        routes = (
            self._route(start, slot, avoid_static=True)
            for slot in sorted(self.out_feeds - self.blocked - {instead})
        )
        return min((route for route in routes if route), key=len, default=[])

    def _goal(self, tracked: Tracked) -> Pose:
        """The end of the straight run of held slots from the last reached one; the destination
        at the end of the route; the centre of the last reached slot for one backing off
        (`_untrail`)."""
        route, last = tracked.route, len(tracked.route) - 1
        if tracked.reached == last:
            return tracked.final
        if tracked.backing:
            return (*self.grid.centre(route[tracked.reached]), tracked.final[2])
        start = end = tracked.reached
        step = _step(route[start], route[start + 1]) if start < tracked.front else (0, 0)
        while end < tracked.front and _step(route[end], route[end + 1]) == step:
            end += 1
        x, y = self.grid.centre(route[end]) if end < last else tracked.final[:2]
        return x, y, tracked.final[2]

    # -- routes ---------------------------------------------------------------------------------

    def _route(self, start: Slot, goal: Slot, *, avoid_static: bool) -> list[Slot]:
        """Fewest moves from `start` to `goal` on the one-way lanes, around the blocked slots (and
        those of objects that never move); of those, the one through the fewest slots that other
        objects' routes still run through; [] when there is none."""
        avoid = set(self.blocked)
        if avoid_static:
            avoid |= {
                s for s, holder in self.holder.items() if holder in self.objects and self._is_static(holder)
            }
        avoid.discard(start)
        # Routes spread over the lanes: each crossing slot is held by one object at a time, so
        # where routes share slots they wait for each other. Remaining ties go to the route that
        # moves east earliest (each move 0 east, 1 along a column), even at the cost of a turn.
        load = self._load()
        queue: list[tuple[int, int, tuple[int, ...], Slot, tuple[Slot, ...]]] = [(0, 0, (), (0, 0), (start,))]
        seen: set[tuple[Slot, Slot]] = set()
        while queue:
            moves, busy, kinds, heading, path = heapq.heappop(queue)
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
                heapq.heappush(
                    queue,
                    (moves + 1, busy + load.get(after, 0), (*kinds, int(step[0] == 0)), step, (*path, after)),
                )
        return []

    def _load(self) -> dict[Slot, int]:
        """For every slot, how many objects' routes still run through it (from the slot each has reached)."""
        load: dict[Slot, int] = {}
        for other in self.objects.values():
            for slot in other.route[other.reached :]:
                load[slot] = load.get(slot, 0) + 1
        return load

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


_NOWHERE = (math.nan, math.nan, math.nan)
# Up to this many changed rows are put one by one: one array assignment per field costs more.
_ONE_BY_ONE = 4


def pose_rows(poses: Iterable[Pose | None]) -> FloatArray:
    """(m, 3) rows of `poses` (x, y m, yaw rad), a row of NaN for each None."""
    flat = chain.from_iterable(_NOWHERE if pose is None else pose for pose in poses)
    return np.fromiter(flat, dtype=float).reshape(-1, 3)


class _Row(NamedTuple):
    """One routed object's place on its route, as `_Rows` holds it."""

    reached: int
    front: int
    last: int  # the index of its route's last slot
    ahead: tuple[float, float]  # m: the centre of the next slot of its run (NaN: none held)
    step: tuple[int, int]  # the move to it
    behind: tuple[float, float]  # m: the centre of the slot it has yet to leave (NaN: none)
    run_goal: Pose  # its goal but for the object it trails
    final_yaw: float
    wanted: int  # the index of the slot after its front (0 at its destination)
    wanted_step: tuple[int, int]  # the move to it
    out_feed: bool
    lead: int  # the id of the object it trails, -1 for none
    lead_step: tuple[int, int]  # the move into the slots it trails that object in


class _Rows:
    """The routed objects in arrays, a row each in the order they were added: what traffic
    checks of every object every cycle (`Traffic.update`). Their places on their routes are put
    from the objects (`put`); whether each has come closer to its goal (`since`, `closest`,
    `watched`) and is turned live here only."""

    def __init__(self) -> None:
        self.tracked: list[Tracked] = []
        self.ids_list: list[int] = []
        self.ids = np.zeros(0, dtype=np.int64)
        self.order: NDArray[np.intp] | None = None  # argsort of ids, found again after rows change
        self.reached = np.zeros(0, dtype=np.int64)
        self.front = np.zeros(0, dtype=np.int64)
        self.last = np.zeros(0, dtype=np.int64)
        self.ahead = np.zeros((0, 2))
        self.step = np.zeros((0, 2))
        self.behind = np.zeros((0, 2))
        self.run_goal = np.zeros((0, 3))
        self.goal = np.zeros((0, 3))  # run_goal, held back behind the object trailed
        self.final_yaw = np.zeros(0)
        self.wanted = np.zeros(0, dtype=np.int64)
        self.wanted_step = np.zeros((0, 2))
        self.out_feed = np.zeros(0, dtype=bool)
        self.lead = np.zeros(0, dtype=np.int64)
        self.lead_step = np.zeros((0, 2))
        self.lead_along = np.zeros(0)  # m: how far along lead_step the object trailed was last seen
        self.lost = np.zeros(0, dtype=bool)
        self.stuck = np.zeros(0, dtype=bool)
        self.turned = np.zeros(0, dtype=bool)
        self.waiting_since = np.zeros(0)  # s; NaN: not asking
        self.since = np.zeros(0)  # s: when it last came closer to its goal ...
        self.closest = np.zeros(0)  # m: ... how close ...
        self.watched = np.zeros((0, 3))  # ... and that goal (NaN: none yet)

    def append(self, tracked: Tracked, row: _Row) -> None:
        self.order = None
        self.tracked.append(tracked)
        self.ids_list.append(tracked.ident)
        for name, value in (
            ("ids", tracked.ident),
            ("lost", tracked.lost),
            ("stuck", tracked.stuck),
            ("turned", False),
            ("waiting_since", math.nan if tracked.waiting_since is None else tracked.waiting_since),
            ("since", 0.0),
            ("closest", math.inf),
            ("watched", _NOWHERE),
            ("goal", row.run_goal),
            ("lead_along", math.nan),
            *zip(row._fields, row, strict=True),
        ):
            array = getattr(self, name)
            setattr(self, name, np.concatenate([array, np.asarray([value], dtype=array.dtype)]))

    def delete(self, ident: int) -> None:
        k = self.ids_list.index(ident)
        self.order = None
        del self.tracked[k], self.ids_list[k]
        for name, array in list(vars(self).items()):
            if isinstance(array, np.ndarray):
                setattr(self, name, np.delete(array, k, axis=0))

    def put_one(self, k: int, row: _Row) -> None:
        """Row `k` anew, from `row`."""
        for name, value in zip(row._fields, row, strict=True):
            getattr(self, name)[k] = value

    def put(self, ks: NDArray[np.intp], rows: list[_Row]) -> None:
        """The rows `ks` anew, from `rows`."""
        for name, values in zip(_Row._fields, zip(*rows, strict=True), strict=True):
            getattr(self, name)[ks] = values
