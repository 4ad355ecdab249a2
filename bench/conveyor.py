"""Benchmark: the conveyor controller's compute per 100 Hz cycle and the bytes per cycle, by table size.

For each table (cells at 0.15 m, the conveyor's parcels of 0.39 m), objects are put on random
slots (at most the table's count below), each bound for the east edge, and one control cycle
(`fadm_control.conveyor_control`) is timed over `--cycles` cycles, median and p99 in ms:
- controller: the whole control cycle when the cells are commanded per object (`objects/motions`):
  the poses in, traffic (destinations to goals), each object's law (`MultiObjectController.plan`),
  the placed objects; of that, traffic alone (`fadm_control.traffic`);
- alone: the same control cycles (the same poses) run again, one per period (10 ms) and idle in
  between, as the controller's own process (`conveyor_controller`) runs them: without the
  physics between two cycles evicting the controller's data from the caches;
- map: the motions to every cell's setpoints (`fadm_core.object_cells`), what one driver of
  the whole table (or the sim) computes; with several drivers, each maps only its own cells.
The centralised controller (per-cell setpoints) does controller + map. Also timed: physics, one step
of the table (`fadm_sim.conveyor_table`: the drives, then every object's power-dissipation
solve, shared among `--physics-processes` processes) under the mapped setpoints, and the sim's
real-time factor from map and physics: 10 ms of sim time over the time a step takes.

Bytes per cycle, two ways of commanding the cells (CDR, as published):
- per-cell setpoints: one `cell_commands` JointState (names, positions, velocities), growing
  with the cells;
- per-object motions: one fadm_msgs/ObjectMotions (id, pose, twist, moving per object),
  growing with the objects, not the cells.

    python bench/conveyor.py [--cycles 300] [--physics-processes 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.serialization import serialize_message

from fadm_control.conveyor_control import ConveyorControl
from fadm_control.traffic import Pose
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_core.messages import seconds_to_stamp
from fadm_core.object_messages import motions_to_msg
from fadm_core.wire import JointStateWire
from fadm_sim.conveyor_table import ConveyorTable

# cells per side -> objects at once (the targets: 50 on 32x32, 200 on 64x64)
TABLES = {16: 8, 32: 50, 64: 200, 128: 800}


def _stats(name: str, values: list[float]) -> dict[str, float]:
    return {
        f"{name}_ms_median": round(float(np.median(values)), 3),
        f"{name}_ms_p99": round(float(np.quantile(values, 0.99)), 3),
    }


def _scenario(
    side: int, objects: int, seed: int
) -> tuple[ConveyorSetup, ConveyorControl, dict[int, Pose], np.random.Generator]:
    """The table of `side` x `side` cells with up to `objects` parcels on random slots, each bound
    for the east edge, the same for the same arguments; and the random generator it was drawn from."""
    setup = ConveyorSetup(rows=side, cols=side, in_feeds=1, out_feeds=3)
    control = ConveyorControl(setup)
    grid = control.grid
    east = [(grid.cols - 1, r) for r in range(grid.rows)]
    control.traffic.out_feeds = set(east)  # every row drains east: many objects per row
    rng = np.random.default_rng(seed)
    slots = [(c, r) for c in range(grid.cols - 1) for r in range(grid.rows)]
    objects = min(objects, len(slots) * 5 // 6)
    chosen = [slots[k] for k in rng.choice(len(slots), objects, replace=False)]
    poses = {}
    for ident, slot in enumerate(chosen):
        x, y = grid.centre(slot)
        poses[ident] = (x + rng.normal(0, 0.002), y + rng.normal(0, 0.002), rng.normal(0, 0.01))
        assert control.add(ident, poses[ident], (*grid.centre((grid.cols - 1, slot[1])), 0.0)) is None
    return setup, control, poses, rng


def measure(side: int, objects: int, cycles: int, seed: int, physics_processes: int = 1) -> dict[str, Any]:
    setup, control, poses, rng = _scenario(side, objects, seed)
    objects = len(poses)
    idents = sorted(poses)
    cells = control.controller.cells
    table = ConveyorTable(setup, np.zeros(setup.layout.count, dtype=bool), physics_processes)
    for ident in idents:
        table.physics.spawn(ident, poses[ident])
    seen: list[dict[int, Pose]] = []
    traffic_ms, controller_ms, map_ms, physics_ms, sim_ms = [], [], [], [], []
    motion_bytes = 0
    for k in range(cycles):
        true = np.array([table.physics.bodies[i].pose for i in idents])
        noisy = true + rng.normal(0.0, 0.0003, true.shape)
        seen.append({i: (noisy[n, 0], noisy[n, 1], noisy[n, 2]) for n, i in enumerate(idents)})
        cycle = control.cycle(k * 0.01, seen[-1], map_cells=False)
        begin = time.perf_counter()
        mapped = cells.setpoints(cycle.poses, cycle.twists, cycle.moving, table.actuators.steer_angle)
        mapped_at = time.perf_counter()
        table.step(mapped.commands.steer_angle, mapped.commands.wheel_rate)
        end = time.perf_counter()
        map_ms.append(1e3 * (mapped_at - begin))
        physics_ms.append(1e3 * (end - mapped_at))
        sim_ms.append(1e3 * (end - begin))
        traffic_ms.append(cycle.traffic_ms)
        controller_ms.append(cycle.cycle_ms)
        motions = motions_to_msg(
            seconds_to_stamp(k * 0.01), cycle.ids, cycle.poses, cycle.twists, cycle.moving
        )
        motion_bytes = len(serialize_message(motions))
    table.close()
    cell_bytes = JointStateWire(setup.layout.joint_names).size - 8 * setup.layout.count  # no effort
    central = [c + m for c, m in zip(controller_ms, map_ms, strict=True)]
    # The same cycles again, on their own, one per period and idle in between, as the controller's
    # node runs them: no physics between two cycles to take the caches.
    _, alone, _, _ = _scenario(side, objects, seed)
    gc.collect()
    gc.freeze()  # as `fadm_core.node_runtime` does once the node is built
    alone_ms = []
    tick = time.perf_counter()
    for k, at in enumerate(seen):
        alone_ms.append(alone.cycle(k * 0.01, at, map_cells=False).cycle_ms)
        tick += setup.period
        time.sleep(max(0.0, tick - time.perf_counter()))
    gc.unfreeze()
    return {
        "cells": setup.layout.count,
        "objects": objects,
        "physics_processes": physics_processes,
        **_stats("traffic", traffic_ms),
        **_stats("controller", controller_ms),
        **_stats("alone", alone_ms),
        **_stats("map", map_ms),
        **_stats("centralised", central),
        **_stats("physics", physics_ms),
        "sim_real_time_factor": round(1e3 * setup.period / float(np.median(sim_ms)), 2),
        "per_cell_bytes_per_cycle": cell_bytes,
        "per_object_bytes_per_cycle": motion_bytes,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--sides", type=int, nargs="+", default=list(TABLES), choices=list(TABLES))
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--physics-processes", type=int, default=1, help="processes sharing the physics, this one included"
    )
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.physics_processes < 1:
        parser.error("--physics-processes must be at least 1")
    rows = [
        measure(side, TABLES[side], args.cycles, args.seed, args.physics_processes) for side in args.sides
    ]
    columns = (
        "cells",
        "objects",
        "traffic_ms_p99",
        "controller_ms_median",
        "controller_ms_p99",
        "alone_ms_p99",
        "map_ms_p99",
        "centralised_ms_p99",
        "physics_ms_median",
        "sim_real_time_factor",
        "per_cell_bytes_per_cycle",
        "per_object_bytes_per_cycle",
    )
    print(" ".join(f"{c.replace('_per_cycle', '').replace('_ms', ' ms'):>14}" for c in columns))
    for row in rows:
        print(" ".join(f"{row[c]!s:>14}" for c in columns))
    target = next((r for r in rows if r["cells"] == 4096), None)
    if target is not None:
        for name in ("controller", "alone", "centralised"):
            p99 = target[f"{name}_ms_p99"]
            verdict = "met" if p99 <= 1.0 else "NOT met"
            print(f"target <= 1 ms per cycle at 200 objects and 4,096 cells, {name}: p99 {p99} ms, {verdict}")
    fifty = next((r for r in rows if r["cells"] == 1024), None)
    if fifty is not None:
        factor = fifty["sim_real_time_factor"]
        verdict = "met" if factor > 1.0 else "NOT met"
        processes = args.physics_processes
        print(
            f"target: the sim faster than real time with {fifty['objects']} objects on 1,024 cells "
            f"({processes} physics process{'es' if processes > 1 else ''}): {factor}, {verdict}"
        )
    if args.json:
        args.json.write_text(json.dumps({"tables": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
