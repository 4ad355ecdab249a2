"""Benchmark: the multi-object controller's compute per 100 Hz cycle and the bytes per cycle, by table size.

For each table (cells at 0.15 m, the conveyor's parcels of 0.39 m), objects are put on a
random half of the slots (at most `--objects` for that table), each with a goal one slot
ahead, and the controller (`fadm_control.multi_controller`) and traffic
(`fadm_control.traffic`) are timed over `--cycles` cycles: median and p99 in ms.

Bytes per cycle, two ways of commanding the cells:
- per-cell setpoints: one `cell_commands` JointState (names, positions, velocities; CDR, as
  `fadm_core.wire` encodes it), growing with the cells;
- per-object twist and footprint: a std_msgs/Float64MultiArray of 7 float64 per object (id,
  x, y, yaw, vx, vy, omega; the footprint is the shared shape at that pose), from which every
  driver maps its own cells with the same law code: growing with the objects, not the cells.

    python bench/conveyor.py [--cycles 300] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from fadm_control.multi_controller import MultiObjectController
from fadm_control.traffic import Traffic, slot_grid
from fadm_core.config import CellLayout, Law
from fadm_core.law import Gains
from fadm_core.wire import JointStateWire

PITCH = 0.15
SIDE = 0.39
MARGIN = 0.03
SQUARE = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * SIDE / 2
# cells per side -> objects at once (the targets: 50 on 32x32, 200 on 64x64)
TABLES = {16: 8, 32: 50, 64: 200, 128: 800}
FIELDS_PER_OBJECT = 7


def per_object_bytes(objects: int) -> int:
    """CDR size of a Float64MultiArray with one dimension labelled 'objects' and 7 values per object."""
    size = 4  # encapsulation
    size += 4  # layout.dim count
    size += 4 + len("objects") + 1  # label
    size += (-size) % 4 + 4 + 4  # size, stride
    size += 4  # data_offset
    size += 4  # data count
    size += (-size) % 8 + 8 * FIELDS_PER_OBJECT * objects
    return size


def measure(side: int, objects: int, cycles: int, seed: int) -> dict[str, Any]:
    layout = CellLayout.grid(side, side, PITCH)
    grid = slot_grid(layout, PITCH, SIDE, MARGIN)
    rng = np.random.default_rng(seed)
    slots = [(c, r) for c in range(grid.cols - 1) for r in range(grid.rows)]
    objects = min(objects, len(slots) * 5 // 6)
    chosen = [slots[k] for k in rng.choice(len(slots), objects, replace=False)]
    traffic = Traffic(
        grid, SQUARE, PITCH + MARGIN, 0.01, out_feeds=[(grid.cols - 1, r) for r in range(grid.rows)]
    )
    poses = {}
    for ident, slot in enumerate(chosen):
        x, y = grid.centre(slot)
        poses[ident] = (x + rng.normal(0, 0.002), y + rng.normal(0, 0.002), rng.normal(0, 0.01))
        traffic.add(ident, poses[ident], (*grid.centre((grid.cols - 1, slot[1])), 0.0))
    controller = MultiObjectController(
        layout,
        SQUARE,
        Gains(5.0, 5.0, 5.0),
        Law.OBJECT_CENTRED,
        max_wheel_speed=1.15,
        steer_hold_speed=1e-4,
        wheel_radius=0.03,
        claim_margin=0.0215,
        presteer_distance=grid.size,
        spin_ahead=True,
        accel_max=2.5,
        brake_accel=1.75,
    )
    idents = sorted(poses)
    pose_array = np.array([poses[i] for i in idents])
    steer = np.zeros(layout.count)
    control_ms, traffic_ms = [], []
    for k in range(cycles):
        noisy = pose_array + rng.normal(0.0, 0.0003, pose_array.shape)
        begin = time.perf_counter()
        goals = traffic.update(k * 0.01, {i: tuple(noisy[n]) for n, i in enumerate(idents)})
        middle = time.perf_counter()
        targets = np.array([goals[i] for i in idents])
        decision = controller.update(noisy, targets, np.ones(len(idents), dtype=bool), steer, idents)
        end = time.perf_counter()
        steer = decision.commands.steer_angle
        traffic_ms.append(1e3 * (middle - begin))
        control_ms.append(1e3 * (end - middle))
    cell_bytes = JointStateWire(layout.joint_names).size - 8 * layout.count  # no effort
    return {
        "cells": layout.count,
        "objects": objects,
        "controller_ms_median": round(float(np.median(control_ms)), 3),
        "controller_ms_p99": round(float(np.quantile(control_ms, 0.99)), 3),
        "traffic_ms_median": round(float(np.median(traffic_ms)), 3),
        "traffic_ms_p99": round(float(np.quantile(traffic_ms, 0.99)), 3),
        "per_cell_bytes_per_cycle": cell_bytes,
        "per_object_bytes_per_cycle": per_object_bytes(objects),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--sides", type=int, nargs="+", default=list(TABLES), choices=list(TABLES))
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows = [measure(side, TABLES[side], args.cycles, args.seed) for side in args.sides]
    heads = ("cells", "objects", "ctrl ms med", "ctrl ms p99", "traffic p99", "per-cell B")
    print(" ".join(f"{h:>11}" for h in heads), f"{'per-object B':>12}")
    for row in rows:
        columns = (
            "cells",
            "objects",
            "controller_ms_median",
            "controller_ms_p99",
            "traffic_ms_p99",
            "per_cell_bytes_per_cycle",
        )
        print(" ".join(f"{row[c]!s:>11}" for c in columns), f"{row['per_object_bytes_per_cycle']!s:>12}")
    target = next((r for r in rows if r["cells"] == 4096), None)
    if target is not None:
        p99 = target["controller_ms_p99"]
        verdict = "met" if p99 <= 1.0 else "NOT met"
        print(f"target: <= 1 ms per cycle at 200 objects and 4,096 cells: p99 {p99} ms, {verdict}")
    if args.json:
        args.json.write_text(json.dumps({"tables": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
