"""Traffic: refusals with reasons, reservations that keep footprints apart, no deadlock, dead
cells routed around, unannounced and lost objects kept clear of. Objects here follow their
goals ideally (straight, at a bounded speed): the law's own tracking is the runner's test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fadm_control.traffic import Pose, SlotGrid, Traffic, blocked_slots, slot_grid
from fadm_core.config import CellLayout
from fadm_core.footprints import posed
from fadm_sim.conveyor_physics import footprint_gap

PITCH = 0.15
SIDE = 0.39
MARGIN = 0.03
SQUARE = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * SIDE / 2
LAYOUT = CellLayout.grid(24, 24, PITCH)


def traffic(**kwargs: object) -> Traffic:
    grid = slot_grid(LAYOUT, PITCH, SIDE, MARGIN)
    return Traffic(grid, SQUARE, PITCH + MARGIN, 0.01, **kwargs)  # type: ignore[arg-type]


def at(grid: SlotGrid, column: int, row: int) -> Pose:
    return (*grid.centre((column, row)), 0.0)


def move(pose: Pose, goal: Pose, step: float) -> Pose:
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    distance = math.hypot(dx, dy)
    share = 1.0 if distance <= step else step / distance
    return pose[0] + share * dx, pose[1] + share * dy, goal[2]


def drive(
    world: Traffic, poses: dict[int, Pose], seconds: float, removing: bool = True
) -> tuple[set[int], float]:
    """Ideal objects follow their goals at 1 m/s for `seconds` s; those arrived are removed.
    Returns the delivered ids and the least gap between footprints."""
    delivered: set[int] = set()
    least = math.inf
    for k in range(int(seconds * 100)):
        goals = world.update(k * 0.01, poses)
        for ident, goal in goals.items():
            poses[ident] = move(poses[ident], goal, 0.01)
        for ident in list(goals):
            if removing and world.arrived(ident) and math.dist(poses[ident][:2], goals[ident][:2]) < 1e-9:
                world.remove(ident)
                del poses[ident]
                delivered.add(ident)
        idents = sorted(poses)
        for a in idents:
            for b in idents:
                if a < b:
                    gap = footprint_gap(posed(SQUARE, poses[a]), posed(SQUARE, poses[b]))
                    least = min(least, gap)
    return delivered, least


def test_bad_destinations_are_refused_with_the_reason() -> None:
    world = traffic()
    grid = world.grid
    assert world.add(1, at(grid, 0, 0), at(grid, 3, 3)) is None
    assert "off the table" in str(world.add(2, at(grid, 0, 1), (9.0, 0.0, 0.0)))
    assert "not finite" in str(world.add(2, at(grid, 0, 1), (math.nan, 0.0, 0.0)))
    assert "reserved by object 1" in str(world.add(2, at(grid, 0, 1), at(grid, 0, 0)))
    assert "object 1's destination" in str(world.add(2, at(grid, 0, 1), at(grid, 3, 3)))
    centre = grid.centre((2, 2))
    assert "does not fit" in str(world.add(2, at(grid, 0, 1), (centre[0] + 0.1, centre[1], 0.0)))
    # One-way lanes run east only: nothing goes back west.
    assert "no route" in str(world.add(2, at(grid, 2, 1), at(grid, 1, 1)))
    assert "reserved by object 1" in str(world.add(2, at(grid, 0, 0), at(grid, 2, 2)))
    assert world.add(2, at(grid, 0, 1), at(grid, 2, 2)) is None


def test_crossing_objects_keep_the_gap_and_all_arrive() -> None:
    world = traffic(out_feeds=[(3, 0), (3, 3), (2, 3)])
    grid = world.grid
    starts = {1: (0, 0), 2: (0, 1), 3: (0, 2), 4: (0, 3), 5: (1, 1)}
    ends = {1: (3, 3), 2: (3, 0), 3: (3, 0), 4: (3, 3), 5: (2, 3)}
    poses = {}
    for ident, start in starts.items():
        poses[ident] = at(grid, *start)
        assert world.add(ident, poses[ident], at(grid, *ends[ident])) is None
    delivered, least = drive(world, poses, 20.0)
    assert delivered == set(starts)
    # The gap less the release slack (0.002) and the corner a turn may cut (tracking, 0.01).
    assert least >= PITCH + MARGIN - 0.002 - 0.01 - 1e-9
    assert world.deadlocks == 0 and not world.holder


def test_dead_cells_block_slots_and_routes_go_round() -> None:
    grid = slot_grid(LAYOUT, PITCH, SIDE, MARGIN)
    cells = np.column_stack([LAYOUT.x, LAYOUT.y])
    dead = np.zeros(LAYOUT.count, dtype=bool)
    x, y = grid.centre((1, 0))
    dead[np.argsort(np.hypot(cells[:, 0] - x, cells[:, 1] - y))[:4]] = True
    blocked = blocked_slots(grid, cells, dead, SQUARE, 0.34, 0.15 / 4)
    assert (1, 0) in blocked
    world = Traffic(grid, SQUARE, PITCH + MARGIN, 0.01, blocked=blocked)
    assert "blocked" in str(world.add(1, at(grid, 0, 1), at(grid, 1, 0)))
    assert world.add(1, at(grid, 0, 0), at(grid, 3, 0)) is None
    assert (1, 0) not in world.objects[1].route
    delivered, _ = drive(world, {1: at(grid, 0, 0)}, 10.0)
    assert delivered == {1}


def test_a_slot_is_blocked_where_a_parcel_passing_through_it_rides_on_too_many_dead_cells() -> None:
    # Three dead cells: half of those under the footprint a quarter of a slot east of the centre
    # of slot (2, 1), at most a third at its centre and its edges.
    grid = slot_grid(LAYOUT, PITCH, SIDE, MARGIN)
    cells = np.column_stack([LAYOUT.x, LAYOUT.y])
    x, y = grid.centre((2, 1))
    dead = np.zeros(LAYOUT.count, dtype=bool)
    for dx, dy in ((0.06, -0.12), (0.21, -0.12), (0.06, 0.03)):
        dead[np.argmin(np.hypot(cells[:, 0] - x - dx, cells[:, 1] - y - dy))] = True
    assert blocked_slots(grid, cells, dead, SQUARE, 0.4, grid.size / 2) == set()  # centre and edges only
    assert (2, 1) in blocked_slots(grid, cells, dead, SQUARE, 0.4, PITCH / 4)


def test_unannounced_and_lost_objects_are_kept_clear_of() -> None:
    world = traffic()
    grid = world.grid
    # An object nobody announced sits across slots (1, 0) and (2, 0).
    x0, y0 = grid.centre((1, 0))
    stranger = (x0 + grid.size / 2, y0, 0.0)
    world.observe_unannounced(99, stranger)
    assert set(world.held(99)) == {(1, 0), (2, 0)}
    assert "reserved by object 99" in str(world.add(1, at(grid, 0, 1), (x0, y0, 0.0)))
    assert world.add(1, at(grid, 0, 0), at(grid, 3, 0)) is None
    route = world.objects[1].route
    assert not {(1, 0), (2, 0)} & set(route)
    poses = {1: at(grid, 0, 0)}
    drive(world, poses, 1.0, removing=False)
    # Object 1 is lost: its slots stay held, and the next object routes round them.
    held = set(world.held(1))
    lost = world.update(1.0, {1: None})
    assert 1 not in lost and set(world.held(1)) == held
    assert world.add(2, at(grid, 0, 2), at(grid, 3, 1)) is None
    assert not held & set(world.objects[2].route[1:])
    delivered, _ = drive(world, {2: at(grid, 0, 2)}, 10.0)
    assert delivered == {2}


def test_an_object_that_makes_no_progress_counts_as_one_that_never_moves() -> None:
    world = traffic(stuck_after=5.0)
    grid = world.grid
    pinned = at(grid, 0, 0)
    assert world.add(1, pinned, at(grid, 3, 0)) is None
    for k in range(400):  # 4 s: its goal is ahead, but it does not move (dead cells hold it)
        world.update(k * 0.01, {1: pinned})
    assert not world.objects[1].stuck
    for k in range(400, 700):
        world.update(k * 0.01, {1: pinned})
    assert world.objects[1].stuck and world._is_static(1)  # routes are then planned round it
    world.update(7.01, {1: (pinned[0] + 0.05, pinned[1], 0.0)})  # it moves again
    assert not world.objects[1].stuck


def test_a_parcel_whose_out_feed_is_cut_off_for_good_is_diverted_to_another() -> None:
    """On one-way lanes an object that never moves can cut a destination off: the parcels bound
    there would wait for ever. They go to the nearest out-feed still reachable, counted."""
    world = traffic(out_feeds=[(1, 0), (3, 0)])
    grid = world.grid
    assert world.add(1, at(grid, 0, 1), at(grid, 1, 0)) is None
    assert world.objects[1].route == [(0, 1), (1, 1), (1, 0)]
    world.observe_unannounced(99, at(grid, 1, 1))  # column 1 runs south: (1, 0) is cut off
    delivered, _ = drive(world, {1: at(grid, 0, 1)}, 10.0)
    assert delivered == {1} and world.diverted == 1 and world.deadlocks == 0


def test_a_parcel_behind_one_that_parks_on_its_route_is_routed_round_it() -> None:
    """An object parked at a destination that is no out-feed never moves on: one whose route
    runs through it goes round as soon as it asks for that slot, and meanwhile both keep the gap."""
    world = traffic(out_feeds=[(4, 1)])
    grid = world.grid
    assert world.add(1, at(grid, 1, 1), at(grid, 2, 1)) is None
    assert world.add(2, at(grid, 0, 1), at(grid, 4, 1)) is None
    assert (2, 1) in world.objects[2].route
    _, least = drive(world, {1: at(grid, 1, 1), 2: at(grid, 0, 1)}, 20.0, removing=False)
    assert world.arrived(1) and world.arrived(2) and world.deadlocks == 0
    assert (2, 1) not in world.objects[2].route
    assert least >= PITCH + MARGIN - 0.002 - 0.01 - 1e-9  # as above


def test_ids_are_non_negative() -> None:
    world = traffic()
    reason = world.add(-1, at(world.grid, 0, 0), at(world.grid, 3, 0))
    assert reason == "object id -1 is negative (ids are uint32)"


def test_a_parcel_whose_out_feed_the_lanes_cannot_reach_goes_to_the_nearest_they_do() -> None:
    """Dead cells can leave an out-feed in service that no lane round them reaches from an
    in-feed: the parcel is taken, to the nearest out-feed the lanes reach, and counted."""
    world = traffic(out_feeds=[(1, 0), (3, 0)], blocked=[(1, 1)])  # column 1 runs south
    grid = world.grid
    assert world.add(1, at(grid, 0, 1), at(grid, 1, 0)) is None
    assert world.objects[1].route[-1] == (3, 0) and world.objects[1].final == at(grid, 3, 0)
    assert world.diverted == 1
    delivered, _ = drive(world, {1: at(grid, 0, 1)}, 10.0)
    assert delivered == {1} and world.deadlocks == 0
    # With no out-feed left to reach, the parcel is refused with the reason.
    world = traffic(out_feeds=[(1, 0)], blocked=[(1, 1)])
    assert "no route" in str(world.add(1, at(grid, 0, 1), at(grid, 1, 0)))
    assert world.diverted == 0


def test_a_parcel_trails_the_one_ahead_in_its_lane_one_slot_behind_it() -> None:
    """A slot whose holder has reached its centre and goes on straight through it is held with it
    by the next in the lane, which follows one slot behind (centres S apart: the gap exactly)
    instead of waiting for the slot to be freed; the one that turns off the lane is not trailed
    into its corner."""
    world = traffic(out_feeds=[(5, 0), (4, 3)])
    grid = world.grid
    starts = {1: (1, 0), 2: (0, 0)}
    assert world.add(1, at(grid, 1, 0), at(grid, 4, 3)) is None  # east to column 4, then north
    assert world.add(2, at(grid, 0, 0), at(grid, 5, 0)) is None
    poses = {ident: at(grid, *start) for ident, start in starts.items()}
    behind, trailed = math.inf, set()
    for k in range(1000):
        goals = world.update(k * 0.01, poses)
        trailed |= set(world.trailer)
        for ident, goal in goals.items():
            poses[ident] = move(poses[ident], goal, 0.01)
        if len(poses) == 2:
            assert footprint_gap(posed(SQUARE, poses[1]), posed(SQUARE, poses[2])) >= PITCH + MARGIN - 1e-9
            if math.isinf(behind) and poses[1][0] >= grid.centre((3, 0))[0]:
                behind = poses[1][0] - poses[2][0]
        for ident in [i for i in goals if world.arrived(i) and math.dist(poses[i][:2], goals[i][:2]) < 1e-9]:
            world.remove(ident)
            del poses[ident]
    assert not poses and world.deadlocks == 0 and not world.holder and not world.trailer
    assert trailed == {(1, 0), (2, 0), (3, 0)}  # not (4, 0), where object 1 turns north
    assert behind < grid.size + 0.02  # waiting for each slot to be freed, it would be two slots


def test_a_parcel_level_with_a_slots_centre_from_the_slot_beside_it_is_not_trailed_there() -> None:
    world = traffic(out_feeds=[(2, 3)])
    grid = world.grid
    x, y, yaw = at(grid, 1, 1)
    beside = (x, y + 0.02, yaw)  # in slot (1, 1), a little north of the centre of row 1
    assert world.add(1, beside, at(grid, 2, 3)) is None
    assert world.objects[1].route[:3] == [(1, 1), (2, 1), (2, 2)]  # east into (2, 1), then north
    assert world.add(2, at(grid, 2, 0), at(grid, 2, 3)) is None  # north up column 2
    poses = {1: beside, 2: at(grid, 2, 0)}
    for k in range(3):
        world.update(k * 0.01, poses)
    assert world.holder.get((2, 1)) == 1
    # Object 1 is past the centre of (2, 1) along object 2's way (north), but has not reached it.
    assert (2, 1) not in world.trailer and world.objects[2].lead is None


def test_a_parcel_trailing_one_that_stops_for_good_gives_its_slots_back_and_goes_round() -> None:
    world = traffic(out_feeds=[(5, 0)], stuck_after=1.0)
    grid = world.grid
    pinned = at(grid, 1, 0)
    assert world.add(1, pinned, at(grid, 5, 0)) is None
    assert world.add(2, at(grid, 0, 0), at(grid, 5, 0)) is None
    poses = {1: pinned, 2: at(grid, 0, 0)}
    world.update(0.0, poses)
    assert world.trailer == {(1, 0): 2} and world.objects[2].lead == 1
    delivered = False
    for k in range(1, 2000):
        goals = world.update(k * 0.01, poses)
        poses[2] = move(poses[2], goals[2], 0.01)  # object 1 is pinned (dead cells under it)
        gap = footprint_gap(posed(SQUARE, poses[1]), posed(SQUARE, poses[2]))
        assert gap >= PITCH + MARGIN - 0.002 - 0.01 - 1e-9  # as above: a turn may cut its corner
        if world.arrived(2) and math.dist(poses[2][:2], goals[2][:2]) < 1e-9:
            delivered = True
            break
    assert delivered and world.objects[1].stuck and world.deadlocks == 0
    assert not world.trailer and (1, 0) not in world.objects[2].route[1:]


def test_a_parcel_trailing_one_stopped_past_a_slots_centre_backs_off_and_goes_round() -> None:
    # The one ahead stops for good on its way from (1, 0) into (2, 0): one slot behind it, the
    # trailing parcel's grown footprint reaches into (1, 0), and it waited there for ever.
    world = traffic(out_feeds=[(5, 0)], stuck_after=1.0)
    grid = world.grid
    x, y, yaw = at(grid, 1, 0)
    pinned = (x + 0.19, y, yaw)
    assert world.add(1, pinned, at(grid, 5, 0)) is None
    assert world.add(2, at(grid, 0, 0), at(grid, 5, 0)) is None
    poses = {1: pinned, 2: at(grid, 0, 0)}
    delivered, backed = False, math.inf
    for k in range(2000):
        goals = world.update(k * 0.01, poses)
        poses[2] = move(poses[2], goals[2], 0.01)  # object 1 is pinned (dead cells under it)
        if world.objects[2].backing:
            backed = min(backed, k * 0.01)
        gap = footprint_gap(posed(SQUARE, poses[1]), posed(SQUARE, poses[2]))
        assert gap >= PITCH + MARGIN - 0.002 - 0.01 - 1e-9
        if world.arrived(2) and math.dist(poses[2][:2], goals[2][:2]) < 1e-9:
            delivered = True
            break
    assert delivered and world.deadlocks == 0
    assert world.objects[1].stuck and backed < 2.0  # it backed off once object 1 was stuck
    assert not world.trailer and (1, 0) not in world.objects[2].route[1:]


def test_a_chain_of_trailers_behind_one_that_stops_for_good_backs_off_tail_first_and_goes_round() -> None:
    # Object 1 stops for good on its way from (2, 1) into (3, 1); object 2 trails it one slot
    # behind, reaching into (2, 1), and object 3 trails object 2 the same way. Object 2 can back
    # off only once object 3 no longer trails it: without that, both waited there for ever.
    grid = slot_grid(CellLayout.grid(36, 36, PITCH), PITCH, SIDE, MARGIN)  # 9 x 9 slots: room to go round
    world = Traffic(grid, SQUARE, PITCH + MARGIN, 0.01, out_feeds=[(8, 1)], stuck_after=1.0)
    x, y, yaw = at(grid, 2, 1)
    pinned = (x + 0.19, y, yaw)
    assert world.add(1, pinned, at(grid, 8, 1)) is None
    assert world.add(2, at(grid, 1, 1), at(grid, 8, 1)) is None
    assert world.add(3, at(grid, 0, 1), at(grid, 8, 1)) is None
    poses = {1: pinned, 2: at(grid, 1, 1), 3: at(grid, 0, 1)}
    chained, backed, delivered = False, {2: math.inf, 3: math.inf}, set[int]()
    for k in range(4000):
        goals = world.update(k * 0.01, poses)
        chained |= not delivered and world.objects[3].lead == 2 and world.objects[2].lead == 1
        for ident in {2, 3} - delivered:  # object 1 is pinned (dead cells under it)
            poses[ident] = move(poses[ident], goals[ident], 0.01)
            if world.objects[ident].backing:
                backed[ident] = min(backed[ident], k * 0.01)
            if world.arrived(ident) and math.dist(poses[ident][:2], goals[ident][:2]) < 1e-9:
                delivered.add(ident)
                world.remove(ident)
                del poses[ident]
        for a, b in ((1, 2), (1, 3), (2, 3)):
            if a in poses and b in poses:
                gap = footprint_gap(posed(SQUARE, poses[a]), posed(SQUARE, poses[b]))
                assert gap >= PITCH + MARGIN - 0.002 - 0.01 - 1e-9  # as above: a turn may cut its corner
        if delivered == {2, 3}:
            break
    assert chained and world.objects[1].stuck
    assert delivered == {2, 3} and world.deadlocks == 0
    assert backed[3] < backed[2] < 3.0  # the tail of the chain first
    assert not world.trailer and world.held(1) == [(2, 1), (3, 1), (4, 1)]


def test_a_parcel_at_the_centre_of_a_slot_it_trails_one_that_stops_for_good_in_goes_on_round() -> None:
    # Object 1 goes north up column 2 and turns east at (2, 2); it stops for good there, a hair
    # short of having left (2, 1). Object 2, trailing it into (2, 1), has reached that slot's
    # centre and turns east there: it cannot back off within a slot of its own, and waited for ever.
    grid = slot_grid(CellLayout.grid(36, 36, PITCH), PITCH, SIDE, MARGIN)
    world = Traffic(
        grid, SQUARE, PITCH + MARGIN, 0.01, out_feeds=[(3, 2), (4, 1)], blocked=[(3, 0)], stuck_after=1.0
    )
    assert world.add(1, at(grid, 2, 0), at(grid, 3, 2)) is None
    assert world.objects[1].route == [(2, 0), (2, 1), (2, 2), (3, 2)]
    poses = {1: at(grid, 2, 0)}
    x, y, yaw = at(grid, 2, 2)
    pinned = (x + 0.2, y - 0.003, yaw)  # in (2, 1) by more than the release slack
    shared, delivered = False, False
    for k in range(3000):
        goals = world.update(k * 0.01, poses)
        if 2 not in world.objects and (2, 0) not in world.holder:
            assert world.add(2, at(grid, 2, 0), at(grid, 4, 1)) is None
            assert world.objects[2].route == [(2, 0), (2, 1), (3, 1), (4, 1)]
            poses[2] = at(grid, 2, 0)
            continue
        poses[1] = move(poses[1], goals[1], 0.01) if poses[1][1] < pinned[1] - 0.01 else pinned
        if 2 in poses:
            poses[2] = move(poses[2], goals[2], 0.01)
            shared |= world.trailer.get((2, 1)) == 2 and world.objects[2].reached == 1
            gap = footprint_gap(posed(SQUARE, poses[1]), posed(SQUARE, poses[2]))
            assert gap >= PITCH + MARGIN - 0.002 - 0.01 - 0.003 - 1e-9  # as above, and the hair
            if world.arrived(2) and math.dist(poses[2][:2], goals[2][:2]) < 1e-9:
                delivered = True
                break
    assert shared and world.objects[1].stuck
    assert delivered and world.deadlocks == 0 and not world.trailer
    assert world.holder.get((2, 1)) == 1  # object 1 still reaches into it


@pytest.mark.parametrize(("yield_after", "passing"), [(0.5, {4, 5, 6}), (3.0, set(range(4, 11)))])
def test_a_lanes_stream_of_trailers_yields_a_crossing_slot_to_one_waiting_to_cross(
    yield_after: float, passing: set[int]
) -> None:
    # Parcels follow one another north up column 2, each trailing the one before; object 100
    # comes to (1, 2) to cross it eastwards once the stream flows. Each slot of the column passed
    # from a parcel to its trailer without ever being free: object 100 waited until the stream
    # ended (all 9 from the 4th on went first). Now those that asked before it go first, and the
    # others until it has waited `yield_after` s: 3 of 12 at 0.5 s, 7 at 3 s.
    world = traffic(out_feeds=[(2, 5), (5, 2)], yield_after=yield_after)
    grid = world.grid
    poses: dict[int, Pose] = {}
    stream, passed, crossed = list(range(1, 13)), set[int | None](), False
    for k in range(4000):
        if stream and (2, 0) not in world.holder:
            assert world.add(stream[0], at(grid, 2, 0), at(grid, 2, 5)) is None
            poses[stream.pop(0)] = at(grid, 2, 0)
        if k == 300:
            assert world.add(100, at(grid, 1, 2), at(grid, 5, 2)) is None
            poses[100] = at(grid, 1, 2)
        goals = world.update(k * 0.01, poses)
        crossed |= world.holder.get((2, 2)) == 100
        if k >= 300 and not crossed:
            passed |= {world.holder.get((2, 2)), world.trailer.get((2, 2))} - {None}
        for ident in list(goals):
            poses[ident] = move(poses[ident], goals[ident], 0.01)
            if world.arrived(ident) and math.dist(poses[ident][:2], goals[ident][:2]) < 1e-9:
                world.remove(ident)
                del poses[ident]
        if k > 300 and not poses and not stream:
            break
    assert crossed and not poses and world.deadlocks == 0
    assert passed == passing


def test_of_the_shortest_routes_the_one_fewest_other_routes_share_is_taken() -> None:
    world = traffic(out_feeds=[(3, 3)])
    grid = world.grid
    assert world.add(1, at(grid, 0, 0), at(grid, 3, 3)) is None
    assert world.objects[1].route == [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (2, 3), (3, 3)]
    assert world.add(2, at(grid, 0, 1), at(grid, 3, 3)) is None
    # East first, as object 1, it would share four slots with object 1's route; up column 0, two.
    assert world.objects[2].route == [(0, 1), (0, 2), (0, 3), (1, 3), (2, 3), (3, 3)]
