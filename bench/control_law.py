"""Benchmark: the control law's cost against the number of cells (prints numbers; not a test).

For n cells it times, float64 on one core, median and spread over repeated runs:
- `law`: equations III.1/III.2 alone (cell velocities, steer angle, speed), numpy;
- `command`: the whole command computation (law, steer flip, hold at low speed,
  desaturation, rate conversion) through CommandMapper;
- the same two as a plain per-cell Python loop of the same formulas (smaller n only: the
  loop's cost per cell does not depend on n), in the same run, so the ratio holds on a noisy
  machine;
- the memory-bandwidth floor: bytes each cell must move over the copy bandwidth measured in
  the same run, and the ratio of the measured time to it.
It fits the exponent of cost against n over the largest sizes.

    python bench/control_law.py [--sizes 9 100 10000 1000000] [--json PATH] [--markdown PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fadm_core.law import CommandMapper, Gains, cell_velocities, pose_error, steer_and_speed

GAINS = Gains(0.6, 0.6, 0.6)
POSE, GOAL = (0.4, -0.4, 2.6), (0.0, 0.0, 0.0)
LAW = "object_centred"
LOOP_MAX_CELLS = 10_000
# Bytes a cell must move at the least: `law` reads x, y and writes steer, speed; `command`
# also reads the previous steer direction (cos, sin) and writes the wheel rate.
LAW_BYTES = 4 * 8
COMMAND_BYTES = 7 * 8


def machine() -> dict[str, Any]:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE", ""),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", ""),
    }


def timed(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    fn()  # warm caches and allocators
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    s = np.array(samples)
    return {
        "median_s": float(np.median(s)),
        "p10_s": float(np.quantile(s, 0.1)),
        "p90_s": float(np.quantile(s, 0.9)),
    }


def loop_law(x: list[float], y: list[float]) -> list[tuple[float, float]]:
    e_x, e_y, e_theta = pose_error(POSE, GOAL)
    turn = GAINS.k3 * e_theta
    out = []
    for xk, yk in zip(x, y, strict=True):
        vx = turn * (yk - POSE[1]) - GAINS.k1 * e_x
        vy = -turn * (xk - POSE[0]) - GAINS.k2 * e_y
        out.append((math.atan2(vy, vx), math.sqrt(vx * vx + vy * vy)))
    return out


def loop_command(x: list[float], y: list[float], previous: list[float]) -> list[tuple[float, float]]:
    """The same mapping as CommandMapper, one cell at a time (the baseline, not used elsewhere)."""
    e_x, e_y, e_theta = pose_error(POSE, GOAL)
    turn = GAINS.k3 * e_theta
    hold, limit, radius = 2e-5, 0.25, 0.03
    steer, rim = [], []
    fastest = 0.0
    for xk, yk, prev in zip(x, y, previous, strict=True):
        vx = turn * (yk - POSE[1]) - GAINS.k1 * e_x
        vy = -turn * (xk - POSE[0]) - GAINS.k2 * e_y
        speed = math.sqrt(vx * vx + vy * vy)
        along = vx * math.cos(prev) + vy * math.sin(prev)
        if speed < hold:
            steer.append(prev)
            rim.append(along)
            continue
        sign = -1.0 if along < 0.0 else 1.0
        angle = math.atan2(sign * vy, sign * vx)
        steer.append(math.pi if angle <= -math.pi else angle)
        rim.append(sign * speed)
        fastest = max(fastest, speed)
    scale = limit / fastest if fastest > limit else 1.0
    return [(s, r * scale / radius) for s, r in zip(steer, rim, strict=True)]


def copy_bandwidth() -> float:
    """Bytes per second of a large array copy (read + write), the memory-bandwidth yardstick."""
    src = np.random.default_rng(0).random(16_000_000)
    dst = np.empty_like(src)
    result = timed(lambda: np.copyto(dst, src), 7)
    return 2 * src.nbytes / result["median_s"]


def run(sizes: list[int], budget: float) -> dict[str, Any]:
    bandwidth = copy_bandwidth()
    rows = []
    for n in sizes:
        rng = np.random.default_rng(n)
        side = math.sqrt(n) * 0.5
        x, y = rng.uniform(-side, side, n), rng.uniform(-side, side, n)
        previous = rng.uniform(-math.pi, math.pi, n)
        velocity = (np.empty(n), np.empty(n))
        steer_speed = (np.empty(n), np.empty(n))
        mapper = CommandMapper(
            n, steer_hold_speed=2e-5, max_wheel_speed=0.25, wheel_radius=0.03, initial_steer=previous
        )
        repeats = int(np.clip(budget / (n * 30e-9 + 20e-6), 5, 2000))

        def law(x: np.ndarray = x, y: np.ndarray = y, v=velocity, out=steer_speed) -> object:
            return steer_and_speed(*cell_velocities(x, y, POSE, GOAL, GAINS, LAW, out=v), out=out)

        def command(x: np.ndarray = x, y: np.ndarray = y, m: CommandMapper = mapper) -> object:
            return m.from_motion(x, y, POSE, GOAL, GAINS, LAW)

        row: dict[str, Any] = {"cells": n, "law": timed(law, repeats), "command": timed(command, repeats)}
        if n <= LOOP_MAX_CELLS:
            xs, ys, ps = x.tolist(), y.tolist(), previous.tolist()
            fresh = CommandMapper(
                n, steer_hold_speed=2e-5, max_wheel_speed=0.25, wheel_radius=0.03, initial_steer=previous
            ).from_motion(x, y, POSE, GOAL, GAINS, LAW)
            # The baseline must do the same work: same answers, to rounding.
            np.testing.assert_allclose(
                np.array(loop_command(xs, ys, ps)).T, [fresh.steer_angle, fresh.wheel_rate]
            )
            loop_repeats = max(3, repeats // 20)
            row["loop_law"] = timed(partial(loop_law, xs, ys), loop_repeats)
            row["loop_command"] = timed(partial(loop_command, xs, ys, ps), loop_repeats)
        for key, nbytes in (("law", LAW_BYTES), ("command", COMMAND_BYTES)):
            floor = nbytes / bandwidth
            row[key]["ns_per_cell"] = row[key]["median_s"] / n * 1e9
            row[key]["floor_ns_per_cell"] = floor * 1e9
            row[key]["ratio_to_floor"] = row[key]["median_s"] / n / floor
            loop = row.get(f"loop_{key}")
            if loop is not None:
                loop["ns_per_cell"] = loop["median_s"] / n * 1e9
                row[key]["speedup_over_loop"] = loop["median_s"] / row[key]["median_s"]
        rows.append(row)
        print(
            f"  {n:>9} cells: law {row['law']['ns_per_cell']:8.1f} ns/cell, "
            f"command {row['command']['ns_per_cell']:8.1f} ns/cell",
            flush=True,
        )
    big = [r for r in rows if r["cells"] >= 10_000]
    exponents = {}
    if len(big) >= 2:
        logn = np.log([r["cells"] for r in big])
        for key in ("law", "command"):
            exponents[key] = float(np.polyfit(logn, np.log([r[key]["median_s"] for r in big]), 1)[0])
    return {
        "machine": machine(),
        "bandwidth_GBps": bandwidth / 1e9,
        "rows": rows,
        "exponent_1e4_up": exponents,
    }


def markdown(result: dict[str, Any]) -> str:
    lines = [
        f"Machine: {result['machine']['cpu']}, {result['machine']['cores']} cores, numpy "
        f"{result['machine']['numpy']}; copy bandwidth {result['bandwidth_GBps']:.1f} GB/s.",
        "",
        "| cells | law (us) | law ns/cell [p10-p90] | x loop | command (us) "
        "| command ns/cell [p10-p90] | x loop | command / bandwidth floor |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        n = r["cells"]
        cells = [str(n)]
        for key in ("law", "command"):
            t = r[key]
            cells += [
                f"{t['median_s'] * 1e6:.1f}",
                f"{t['ns_per_cell']:.1f} [{t['p10_s'] / n * 1e9:.1f}-{t['p90_s'] / n * 1e9:.1f}]",
                f"{t['speedup_over_loop']:.1f}x" if "speedup_over_loop" in t else "",
            ]
        cells.append(f"{r['command']['ratio_to_floor']:.1f}x")
        lines.append("| " + " | ".join(cells) + " |")
    if result["exponent_1e4_up"]:
        e = result["exponent_1e4_up"]
        lines += [
            "",
            f"Fitted exponent of cost against n, 10^4 and up: "
            f"law {e['law']:.2f}, command {e['command']:.2f}.",
        ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[9, 100, 10_000, 100_000, 1_000_000])
    parser.add_argument("--budget", type=float, default=0.5, help="seconds of timing per size and variant")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    print("control law benchmark", flush=True)
    result = run(args.sizes, args.budget)
    table = markdown(result)
    print(table)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.markdown:
        args.markdown.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
