"""A cellular conveyor in one process: objects enter at in-feeds, traffic routes them to out-feeds,
the multi-object controller drives the cells, and the multi-object physics moves them.

`ros2 run fadm_control conveyor --table 32x32 --pitch 0.15 --in-feeds 4 --out-feeds 12
--rate 10000 --seconds 600 --seed 1 --dead-cells 0.05 --json run.json` prints and writes the
figures (delivered, per_hour, objects_max_simultaneous, collisions, deadlocks, min_gap_m,
placement_error_mm_p99, placement_error_deg_p99, controller_ms_p99, ...), a picture of the table
(`--png`) and an animation (`--gif`, written with matplotlib's PillowWriter).

Each 1 / rate_hz s cycle: the camera sees every object's pose of the previous cycle with
Gaussian noise; traffic turns destinations into goals; the controller commands the cells; the
drives move (rate- and acceleration-limited, dead cells' wheels stuck at zero); each object
moves by its own power-dissipation solve. In-feeds take arrivals of a Poisson stream (the given
rate shared evenly) and put the next object on the table when their slot is free; an object
whose estimated pose has been within the placement tolerance of its out-feed goal for `dwell`
cycles is taken off, its true error recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fadm_control.conveyor_control import ConveyorControl, placement_error
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_sim.conveyor_table import ConveyorTable


@dataclass
class _Parcel:
    ident: int
    entered: float  # s
    in_feed: int  # the index of the in-feed it was placed on


@dataclass
class ConveyorResult:
    """The figures of a run (see `summary`)."""

    setup: ConveyorSetup
    delivered: int = 0
    delivered_after_warmup: int = 0
    arrived: int = 0  # objects that came to an in-feed
    waiting_at_in_feeds: int = 0  # of those, how many were still queued there at the end
    refused: int = 0  # objects traffic refused (no route)
    objects_max_simultaneous: int = 0
    collisions: int = 0
    shared_cell_steps: int = 0
    steps_closer_than_pitch: int = 0  # steps with two footprints less than a cell pitch apart
    controller_conflicts: int = 0
    unsupported_steps: int = 0
    min_gap: float = math.inf
    placement_mm: list[float] = field(default_factory=list)
    placement_deg: list[float] = field(default_factory=list)
    transit_s: list[float] = field(default_factory=list)
    controller_ms: list[float] = field(default_factory=list)
    traffic_ms: list[float] = field(default_factory=list)
    physics_ms: list[float] = field(default_factory=list)
    deadlocks: int = 0
    diverted: int = 0  # parcels sent to another out-feed: theirs was cut off for good
    blocked_slots: int = 0
    dead_cells: int = 0
    wall_s: float = 0.0
    frames: list[list[tuple[int, float, float, float]]] = field(default_factory=list)
    busiest: list[tuple[int, float, float, float]] = field(default_factory=list)
    learnt_dead_cells: int | None = None  # --graph: the dead cells the controller learnt from cell_states
    refusals: list[str] = field(default_factory=list)  # why each refused object was refused
    # In one process: after the warm-up, the parcels placed on each in-feed, and the cycles its
    # slot was held by a parcel placed on another (passing through), of `counted_cycles`.
    in_feed_placed: list[int] = field(default_factory=list)
    in_feed_passing: list[int] = field(default_factory=list)
    counted_cycles: int = 0

    def summary(self) -> dict[str, Any]:
        s = self.setup
        counted = max(s.seconds - s.warmup, 1e-9)
        return {
            "table": f"{s.rows}x{s.cols}",
            "pitch_m": s.pitch,
            "cells": s.rows * s.cols,
            "in_feeds": s.in_feeds,
            "out_feeds": s.out_feeds,
            "rate_per_hour": s.rate_per_hour,
            "seconds": s.seconds,
            "seed": s.seed,
            "graph": self.learnt_dead_cells is not None,
            "dead_cells": self.dead_cells,
            "dead_cells_learnt": self.learnt_dead_cells,
            "blocked_slots": self.blocked_slots,
            "presteer": s.presteer,
            "spin_ahead": s.presteer and s.spin_ahead,
            "arrived": self.arrived,
            "waiting_at_in_feeds": self.waiting_at_in_feeds,
            "delivered": self.delivered,
            "per_hour": round(3600.0 * self.delivered_after_warmup / counted, 1),
            "refused": self.refused,
            "refusal_reasons": dict(Counter(self.refusals).most_common()),
            "per_hour_by_in_feed": [round(3600.0 * n / counted, 1) for n in self.in_feed_placed] or None,
            "in_feed_passing_share": (
                [round(n / self.counted_cycles, 3) for n in self.in_feed_passing]
                if self.counted_cycles
                else None
            ),
            "objects_max_simultaneous": self.objects_max_simultaneous,
            "collisions": self.collisions,
            "shared_cell_steps": self.shared_cell_steps,
            "steps_closer_than_pitch": self.steps_closer_than_pitch,
            "controller_conflicts": self.controller_conflicts,
            "unsupported_steps": self.unsupported_steps,
            "deadlocks": self.deadlocks,
            "diverted": self.diverted,
            "min_gap_m": None if math.isinf(self.min_gap) else round(self.min_gap, 5),
            "placement_error_mm_p99": _p99(self.placement_mm),
            "placement_error_deg_p99": _p99(self.placement_deg),
            "placement_error_mm_max": _max(self.placement_mm),
            "transit_s_median": _quantile(self.transit_s, 0.5),
            "controller_ms_p99": _p99(self.controller_ms),
            "traffic_ms_p99": _p99(self.traffic_ms),
            "physics_ms_mean": _quantile(self.physics_ms, None),
            "real_time_factor": round(s.seconds / self.wall_s, 2) if self.wall_s else None,
            "rim_speed_max_m_s": s.rim_speed_max,
            "rim_accel_max_m_s2": s.rim_accel_max,
        }


def _quantile(values: list[float], q: float | None) -> float | None:
    if not values:
        return None
    return round(float(np.mean(values) if q is None else np.quantile(values, q)), 4)


def _p99(values: list[float]) -> float | None:
    return _quantile(values, 0.99)


def _max(values: list[float]) -> float | None:
    return round(max(values), 4) if values else None


class Conveyor:
    """The engine: build with a setup, `run()` it."""

    def __init__(self, setup: ConveyorSetup, physics_processes: int = 1) -> None:
        """`physics_processes`: processes, this one included, that share the parcels' solves
        (`ConveyorTable`); the run is the same whatever their number."""
        self.setup = s = setup
        self.rng = np.random.default_rng(s.seed)
        self.layout = s.layout
        self.dt = s.period
        self.dead = s.dead_cells(self.rng)
        self.control = ConveyorControl(s, self.dead)
        self.grid, self.traffic = self.control.grid, self.control.traffic
        self.in_slots, self.out_slots = self.control.in_slots, self.control.out_slots
        self.spec = s.parcel
        self.table = ConveyorTable(s, self.dead, physics_processes)
        self.physics = self.table.physics
        self.parcels: dict[int, _Parcel] = {}
        self.queues = [0] * len(self.in_slots)
        self.next_ident = 1
        self.result = ConveyorResult(
            s,
            dead_cells=int(self.dead.sum()),
            blocked_slots=len(self.traffic.blocked),
            in_feed_placed=[0] * len(self.in_slots),
            in_feed_passing=[0] * len(self.in_slots),
        )
        feed_rate = s.rate_per_hour / 3600.0 / max(len(self.in_slots), 1)  # objects/s per in-feed
        self._arrivals = [self._next_arrival(0.0, feed_rate) for _ in self.in_slots]
        self._feed_rate = feed_rate

    def _next_arrival(self, now: float, rate: float) -> float:
        return now + float(self.rng.exponential(1.0 / rate)) if rate > 0.0 else math.inf

    def run(self) -> ConveyorResult:
        """The scenario, once: the table's other processes, if any, end with it."""
        s, result = self.setup, self.result
        steps = round(s.seconds * s.rate_hz)
        frame_steps = round(s.frame_every * s.rate_hz) if s.frame_every > 0 else 0
        begin = time.perf_counter()
        try:
            for step in range(steps):
                now = step * self.dt
                self._feed(now)
                self._cycle(now)
                if frame_steps and step % frame_steps == 0:
                    result.frames.append(self._snapshot())
        finally:
            self.table.close()
        result.wall_s = time.perf_counter() - begin
        result.waiting_at_in_feeds = sum(self.queues)
        result.deadlocks = self.traffic.deadlocks
        result.diverted = self.traffic.diverted
        return result

    def _snapshot(self) -> list[tuple[int, float, float, float]]:
        return [(i, *pose) for i, pose in self.table.poses().items()]

    def _feed(self, now: float) -> None:
        """Arrivals join their in-feed's queue; a free in-feed slot takes the next parcel."""
        for k, slot in enumerate(self.in_slots):
            while self._arrivals[k] <= now:
                self.queues[k] += 1
                self.result.arrived += 1
                self._arrivals[k] = self._next_arrival(self._arrivals[k], self._feed_rate)
            if not self.queues[k] or slot in self.traffic.holder:
                continue
            x, y = self.grid.centre(slot)
            jitter = self.rng.normal(0.0, 1.0, 3) * (0.002, 0.002, 0.005)
            pose = (x + float(jitter[0]), y + float(jitter[1]), float(jitter[2]))
            usable = self.control.usable_out_slots
            if not usable:
                self.queues[k] -= 1
                self.result.refused += 1
                self.result.refusals.append("every out-feed is out of service (dead cells)")
                continue
            out = usable[int(self.rng.integers(len(usable)))]
            destination = (*self.grid.centre(out), 0.0)
            ident = self.next_ident
            self.next_ident += 1
            self.queues[k] -= 1
            reason = self.control.add(ident, pose, destination)
            if reason is not None:
                self.result.refused += 1
                self.result.refusals.append(reason)
                continue
            self.physics.spawn(ident, pose)
            self.parcels[ident] = _Parcel(ident, now, k)
            self.result.in_feed_placed[k] += int(now >= self.setup.warmup)

    def _cycle(self, now: float) -> None:
        s, result = self.setup, self.result
        true = self.table.poses()
        estimates = {ident: s.seen(true[ident], self.rng) for ident in self.parcels}
        cycle = self.control.cycle(now, estimates, self.table.actuators.steer_angle)
        assert cycle.decision is not None
        result.traffic_ms.append(cycle.traffic_ms)
        result.controller_ms.append(cycle.cycle_ms)
        result.controller_conflicts += cycle.decision.conflicts
        for ident in cycle.placed:
            self._take_off(now, ident)
        commands = cycle.decision.commands
        begin = time.perf_counter()
        step = self.table.step(commands.steer_angle, commands.wheel_rate)
        result.physics_ms.append(1e3 * (time.perf_counter() - begin))
        result.collisions += step.new_collisions
        result.shared_cell_steps += int(step.shared_cells.size > 0)
        result.unsupported_steps += sum(not o.supported for o in step.objects.values())
        result.min_gap = min(result.min_gap, step.min_gap)
        result.steps_closer_than_pitch += int(step.min_gap < s.pitch)
        if now >= s.warmup:
            result.counted_cycles += 1
            for k, slot in enumerate(self.in_slots):
                parcel = self.parcels.get(self.traffic.holder.get(slot, -1))
                result.in_feed_passing[k] += int(parcel is not None and parcel.in_feed != k)
        if len(self.parcels) > result.objects_max_simultaneous:
            result.objects_max_simultaneous = len(self.parcels)
            result.busiest = self._snapshot()

    def _take_off(self, now: float, ident: int) -> None:
        """An out-feed takes parcel `ident`, settled at its goal: its true error is recorded."""
        s, result = self.setup, self.result
        parcel = self.parcels.pop(ident)
        # Against the destination traffic holds: it may have diverted the parcel.
        mm, degrees = placement_error(self.table.poses()[ident], self.control.destination(ident))
        result.placement_mm.append(mm)
        result.placement_deg.append(degrees)
        result.transit_s.append(now - parcel.entered)
        result.delivered += 1
        result.delivered_after_warmup += int(now >= s.warmup)
        self.physics.remove(ident)
        self.control.remove(ident)


def graph_result(setup: ConveyorSetup, physics_processes: int = 1) -> ConveyorResult:
    """The scenario run by the real nodes (`conveyor_graph`), in the runner's figures."""
    from fadm_control.conveyor_graph import GraphRun  # noqa: PLC0415 (rclpy only for --graph)

    run = GraphRun(setup, echo=sys.stderr, physics_processes=physics_processes)
    figures = run.run()
    sim, controller = figures["sim"], figures["controller"]
    gap = float(sim.get("min_gap_m", "inf"))
    return ConveyorResult(
        setup,
        delivered=figures["delivered"],
        delivered_after_warmup=figures["delivered_after_warmup"],
        arrived=figures["arrived"],
        waiting_at_in_feeds=figures["waiting_at_in_feeds"],
        refused=figures["refused"],
        objects_max_simultaneous=figures["objects_max_simultaneous"],
        collisions=int(sim.get("collisions", -1)),
        shared_cell_steps=int(sim.get("shared_cell_steps", -1)),
        steps_closer_than_pitch=int(sim.get("steps_closer_than_pitch", -1)),
        controller_conflicts=int(controller.get("cell_conflicts", -1)),
        min_gap=gap,
        placement_mm=figures["placement_mm"],
        placement_deg=figures["placement_deg"],
        transit_s=figures["transit_s"],
        controller_ms=[float(controller["controller_ms_p99"])] if controller.get("controller_ms_p99") else [],
        deadlocks=int(controller.get("deadlocks", -1)),
        diverted=int(controller.get("diverted", -1)),
        dead_cells=int(sim.get("dead_cells", -1)),
        wall_s=figures["wall_s"],
        frames=figures["frames"],
        busiest=figures["busiest"],
        learnt_dead_cells=int(controller.get("dead_cells", -1)),
        blocked_slots=int(controller.get("blocked_slots", -1)),
        refusals=figures["refusals"],
    )


def parse_table(text: str) -> tuple[int, int]:
    """'RxC' -> (rows, cols)."""
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected RxC such as 32x32, got {text!r}") from None
    if rows < 1 or cols < 1:
        raise argparse.ArgumentTypeError(f"a table needs at least one row and column, got {text!r}")
    return rows, cols


def arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="conveyor", description=__doc__.splitlines()[0])
    parser.add_argument("--table", type=parse_table, default=(32, 32), help="RxC cells (default 32x32)")
    parser.add_argument("--pitch", type=float, default=0.15, help="m between cell centres")
    parser.add_argument("--in-feeds", type=int, default=4)
    parser.add_argument("--out-feeds", type=int, default=12)
    parser.add_argument("--rate", type=float, default=10_000.0, help="objects per hour arriving")
    parser.add_argument("--seconds", type=float, default=120.0, help="simulated time")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--dead-cells", type=float, default=0.0, help="fraction of cells with a stuck wheel")
    parser.add_argument("--no-presteer", action="store_true", help="free cells hold their steering")
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--png", type=Path, help="write a picture of the table at its busiest here")
    parser.add_argument("--gif", type=Path, help="write an animation here")
    parser.add_argument(
        "--graph", action="store_true", help="run the real nodes over DDS (conveyor_controller, conveyor_sim)"
    )
    parser.add_argument(
        "--physics-processes",
        type=int,
        default=1,
        help="processes that share the parcels' physics, this one included (the same run, sooner)",
    )
    args = parser.parse_args(argv)
    if args.physics_processes < 1:
        parser.error("--physics-processes must be at least 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    rows, cols = args.table
    setup = ConveyorSetup(
        rows=rows,
        cols=cols,
        pitch=args.pitch,
        in_feeds=args.in_feeds,
        out_feeds=args.out_feeds,
        rate_per_hour=args.rate,
        seconds=args.seconds,
        seed=args.seed,
        dead_fraction=args.dead_cells,
        presteer=not args.no_presteer,
        warmup=min(20.0, args.seconds / 4),
        frame_every=0.2 if args.gif else 0.0,
    )
    try:
        # With --graph, the table here only lays out the pictures: conveyor_sim steps the parcels.
        conveyor = Conveyor(setup, 1 if args.graph else args.physics_processes)
    except ValueError as exc:
        print(f"conveyor: {exc}", file=sys.stderr)
        return 2
    result = graph_result(setup, args.physics_processes) if args.graph else conveyor.run()
    summary = result.summary()
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    if args.png or args.gif:
        # matplotlib only when a picture is asked for.
        from fadm_control.conveyor_render import Table, write_animation, write_picture  # noqa: PLC0415

        table = Table(
            conveyor.layout,
            conveyor.dead,
            conveyor.grid,
            conveyor.in_slots,
            conveyor.out_slots,
            conveyor.traffic.blocked,
            conveyor.spec.vertices,
            f"{rows}x{cols} cells at {setup.pitch:g} m",
            setup.frame_every,
        )
        if args.png:
            write_picture(table, result.busiest, args.png)
        if args.gif:
            print(write_animation(table, result.frames, args.gif), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
