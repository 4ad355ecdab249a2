"""How many dead wheels a conveyor parcel can ride over and still move as the live ones drive it.

A dead wheel is stuck at zero: it only brakes the parcel. By the power dissipation principle
(`fadm_sim.dissipation`) the parcel still moves exactly with the rigid motion its live wheels
are driven at as long as their friction outweighs the dead wheels' drag; otherwise it slips
(slower, or turned). For the conveyor's parcel (`ConveyorSetup`: its side, mass, friction) on
the conveyor's cell pitch, at `--positions` x `--positions` offsets of its centre from a cell
centre (a quarter of the cell pattern, which repeats by symmetry), every set of k dead cells
under it is solved for the parcel driven at the top speed along x, along y and diagonally. The
table gives, for each number of cells under the parcel and of dead ones, the share of the
cases (offset, dead set, direction) in which the parcel moves exactly as driven (each velocity
component within 1e-9 m/s). `max_dead_share` (traffic's blocked slots) is chosen from it.

    python bench/dead_wheels.py [--positions 6] [--json PATH]
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from fadm_core.conveyor_setup import ConveyorSetup
from fadm_sim.contact import support_forces
from fadm_sim.dissipation import object_twist

EXACT = 1e-9  # m/s


def cases(setup: ConveyorSetup, positions: int) -> dict[tuple[int, int], list[bool]]:
    """(cells under the parcel, dead among them) -> whether the parcel moved exactly, per case."""
    pitch, half, speed = setup.pitch, setup.object_side / 2, setup.rim_speed_max
    weight = setup.object_mass * 9.81
    grid = np.arange(-3, 4) * pitch
    directions = [(speed, 0.0), (0.0, speed), (speed / np.sqrt(2), speed / np.sqrt(2))]
    found: dict[tuple[int, int], list[bool]] = {}
    for dx, dy in itertools.product(np.linspace(0.0, pitch / 2, positions), repeat=2):
        cells = np.array([(x, y) for x in grid for y in grid if abs(x - dx) <= half and abs(y - dy) <= half])
        forces = support_forces(cells, (dx, dy), weight).forces
        for count in range(1, cells.shape[0]):
            for dead in itertools.combinations(range(cells.shape[0]), count):
                for vx, vy in directions:
                    rim = np.full(cells.shape[0], speed)
                    rim[list(dead)] = 0.0
                    twist = object_twist(
                        cells,
                        (dx, dy),
                        np.full(cells.shape[0], np.arctan2(vy, vx)),
                        rim,
                        forces,
                        setup.mu_roll,
                        setup.mu_lateral,
                    ).x
                    exact = bool(np.abs(twist - (vx, vy, 0.0)).max() <= EXACT)
                    found.setdefault((cells.shape[0], count), []).append(exact)
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--positions", type=int, default=6, help="offsets per axis")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    setup = ConveyorSetup()
    rows = [
        {
            "cells": cells,
            "dead": dead,
            "dead_share": round(dead / cells, 3),
            "exact_share": round(float(np.mean(v)), 3),
        }
        for (cells, dead), v in sorted(cases(setup, args.positions).items())
    ]
    print(f"{'cells':>6} {'dead':>5} {'dead share':>11} {'moves as driven':>16}")
    for row in rows:
        print(f"{row['cells']:>6} {row['dead']:>5} {row['dead_share']:>11.2f} {row['exact_share']:>16.1%}")
    print(f"blocked slots: more than max_dead_share = {setup.max_dead_share} of the cells dead")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
