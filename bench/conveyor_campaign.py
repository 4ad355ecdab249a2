"""The conveyor's campaign (`make conveyor-campaign`): sorter runs across seeds until >= `--transits`
objects have been delivered, half of the runs with `--dead-cells` of the cells dead.

Each run is the in-process conveyor (`fadm_control.conveyor`): a 32x32 table at 0.15 m, 4
in-feeds to 12 out-feeds, `--rate` objects per hour arriving, `--seconds` s. Runs go on two
worker processes; each finished run is appended to `<json>.runs.jsonl` as it ends, so an
interrupted campaign keeps what it measured. Prints the pooled figures against the issue's
targets: 0 collisions and 0 deadlocks, the least gap, placement p99 (2 mm, 0.5 degrees), the
throughput (10,000 per hour; with dead cells at most 10 % less), objects at once (50), the
controller's time per cycle.

    python bench/conveyor_campaign.py [--transits 10000] [--seconds 600] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from fadm_control.conveyor import Conveyor
from fadm_core.conveyor_setup import ConveyorSetup


def one_run(seed: int, seconds: float, rate: float, dead: float) -> dict[str, Any]:
    result = Conveyor(
        ConveyorSetup(seed=seed, seconds=seconds, rate_per_hour=rate, dead_fraction=dead, frame_every=0.0)
    ).run()
    summary = result.summary()
    summary["placement_mm"] = result.placement_mm
    summary["placement_deg"] = result.placement_deg
    return summary


def pooled(runs: list[dict[str, Any]]) -> dict[str, Any]:
    if not runs:
        return {}
    mm = [v for r in runs for v in r["placement_mm"]]
    deg = [v for r in runs for v in r["placement_deg"]]
    gaps = [r["min_gap_m"] for r in runs if r["min_gap_m"] is not None]
    return {
        "runs": len(runs),
        "transits": sum(r["delivered"] for r in runs),
        "collisions": sum(r["collisions"] for r in runs),
        "shared_cell_steps": sum(r["shared_cell_steps"] for r in runs),
        "steps_closer_than_pitch": sum(r["steps_closer_than_pitch"] for r in runs),
        "deadlocks": sum(r["deadlocks"] for r in runs),
        "unsupported_steps": sum(r["unsupported_steps"] for r in runs),
        "min_gap_m": min(gaps) if gaps else None,
        "placement_error_mm_p99": round(float(np.quantile(mm, 0.99)), 4) if mm else None,
        "placement_error_deg_p99": round(float(np.quantile(deg, 0.99)), 4) if deg else None,
        "per_hour_mean": round(float(np.mean([r["per_hour"] for r in runs])), 1),
        "objects_max_simultaneous": max(r["objects_max_simultaneous"] for r in runs),
        "controller_ms_p99_worst": max(r["controller_ms_p99"] for r in runs),
        "real_time_factor_mean": round(float(np.mean([r["real_time_factor"] for r in runs])), 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transits", type=int, default=10_000)
    parser.add_argument("--seconds", type=float, default=600.0, help="simulated time per run")
    parser.add_argument("--rate", type=float, default=10_000.0, help="objects per hour arriving")
    parser.add_argument("--dead-cells", type=float, default=0.05)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, default=Path("bench/results/conveyor_campaign.json"))
    args = parser.parse_args()
    args.json.parent.mkdir(parents=True, exist_ok=True)
    log = args.json.with_suffix(".runs.jsonl")
    log.write_text("")
    runs: list[dict[str, Any]] = []
    seed = 0
    with ProcessPoolExecutor(args.workers) as pool:
        pending: set[Any] = set()
        while True:
            delivered = sum(r["delivered"] for r in runs)
            # Each run delivers about rate * seconds / 3600 at best: keep the workers just busy.
            while len(pending) < args.workers and delivered + _expected(args) * len(pending) < args.transits:
                seed += 1
                dead = args.dead_cells if seed % 2 == 0 else 0.0
                pending.add(pool.submit(one_run, seed, args.seconds, args.rate, dead))
            if not pending:
                break
            done = next(iter(_first_done(pending)))
            pending.discard(done)
            run = done.result()
            runs.append(run)
            with log.open("a") as out:
                out.write(json.dumps(run) + "\n")
            print(
                f"seed {run['seed']} dead {run['dead_cells']}: delivered {run['delivered']}, "
                f"{run['per_hour']}/h, collisions {run['collisions']}, deadlocks {run['deadlocks']}, "
                f"min gap {run['min_gap_m']} m",
                flush=True,
            )
    healthy = pooled([r for r in runs if r["dead_cells"] == 0])
    broken = pooled([r for r in runs if r["dead_cells"] > 0])
    report = {"all": pooled(runs), "no_dead_cells": healthy, "dead_cells": broken}
    if healthy and broken:
        report["throughput_loss_with_dead_cells"] = round(
            1.0 - broken["per_hour_mean"] / healthy["per_hour_mean"], 3
        )
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    everything = report["all"]
    print("targets:")
    print(f"  >= 10^4 transits: {everything['transits']}")
    print(f"  0 collisions, 0 deadlocks: {everything['collisions']}, {everything['deadlocks']}")
    print(
        f"  placement p99 <= 2 mm, 0.5 deg: {everything['placement_error_mm_p99']} mm, "
        f"{everything['placement_error_deg_p99']} deg"
    )
    print(f"  >= 10,000 per hour: {healthy.get('per_hour_mean')} (no dead cells)")
    print(f"  <= 10 % less with dead cells: {report.get('throughput_loss_with_dead_cells')}")
    print(f"  >= 50 objects at once: {everything['objects_max_simultaneous']}")
    return 0


def _expected(args: argparse.Namespace) -> float:
    return max(1.0, 0.3 * args.rate * args.seconds / 3600.0)


def _first_done(pending: set[Any]) -> set[Any]:
    return wait(pending, return_when=FIRST_COMPLETED).done


if __name__ == "__main__":
    raise SystemExit(main())
