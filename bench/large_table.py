"""Benchmark: a 100x100 table (10,000 cells) as a full graph, sim + controller, at 100 Hz in real time.

A smart conveyor: cells 5 cm apart (a 5 m square table), an object of 0.5 m x 0.4 m (about 80
cells under it), the camera, the controller and the physics at 100 Hz, the sim paced to the
wall clock (`real_time_factor: 1`) and still in lockstep, so a controller that cannot keep
up shows as a sim slower than real time. The object crosses the table from one corner to the
opposite one at up to 0.4 m/s (wheels of 2 cm radius). Everything else comes from config/fadm.yaml.

Large messages: a 10,000-cell `cell_commands` is 720 kB. Fast DDS's default shared-memory
segment (512 kB) cannot carry it, so it would go over UDP in fragments; config/fastdds.xml
enlarges the segment, and this benchmark runs with it, as every isolated graph does
(fadm_core.graph.isolated_environment); bench/controller_latency.py measures the difference.

Prints the real-time factor, the final error, the settling time and the CPU share of every node.

    python bench/large_table.py [--duration 40] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# Runnable from a clone without installing: the packages live in the source tree.
from fadm_control.experiment import run_experiment

HALF_DIAGONAL = 2.2  # m from the centre along x and along y: the object's corner starts
TABLE = {
    "grid.rows": 100,
    "grid.cols": 100,
    "grid.spacing": 0.05,
    "wheel_radius": 0.02,  # m: small wheels for small cells (at most 0.4 m/s at 20 rad/s)
    "object.length": 0.5,
    "object.width": 0.4,
}
RATE_HZ = 100.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0, help="sim time (s)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    start = (-HALF_DIAGONAL, -HALF_DIAGONAL, 0.0)
    goal = (HALF_DIAGONAL, HALF_DIAGONAL, 1.0)
    result = run_experiment(
        start,
        goal,
        "object_centred",
        args.duration,
        sim_overrides={
            **TABLE,
            "real_time_factor": 1.0,
            "physics_rate_hz": RATE_HZ,
            "pose_rate_hz": RATE_HZ,
        },
        controller_overrides={**TABLE, "rate_hz": RATE_HZ, "max_wheel_speed": 0.4},
    )
    error = result.final_error
    settling = result.settling_time
    cpu_share = {name: seconds / result.wall_time for name, seconds in result.cpu_seconds.items()}
    print(f"100x100 table, {RATE_HZ:g} Hz, corner {start} -> corner {goal}, Fast DDS profile fastdds.xml")
    print(
        "| sim (s) | wall (s) | real-time factor | error x, y (mm) | error yaw (mrad) | settling (s) | "
        + " | ".join(f"CPU {name}" for name in cpu_share)
        + " |"
    )
    print("|---:|---:|---:|---:|---:|---:|" + "---:|" * len(cpu_share))
    print(
        f"| {result.sim_time:.1f} | {result.wall_time:.1f} | {result.real_time_factor:.3f} | "
        f"{1e3 * error[0]:.3f}, {1e3 * error[1]:.3f} | {1e3 * error[2]:.2f} | "
        f"{'not settled' if settling is None else f'{settling:.1f}'} | "
        + " | ".join(f"{100 * share:.0f}%" for share in cpu_share.values())
        + " |"
    )
    if args.json:
        summary = {**result.summary(), "cpu_share": cpu_share, "table": TABLE, "rate_hz": RATE_HZ}
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
