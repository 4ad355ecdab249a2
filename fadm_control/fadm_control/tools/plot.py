"""`fadm plot BAG_OR_RUN_DIR`: PNG figures of a recorded bag or of a `make demo` run folder.

The figures are drawn by `fadm_sim.plots` (Figure 5 needs the cell layout and object of the
simulator's configuration); this command only finds them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fadm_control.tools import ToolError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="bag folder (or .mcap file), or a `make demo` run folder")
    parser.add_argument("-o", "--output", type=Path, help="folder for the PNG files (default PATH/plots)")


def run(args: argparse.Namespace) -> int:
    try:
        from fadm_sim.plots import plot  # noqa: PLC0415  (fadm_sim depends on fadm_control, not back)
    except ImportError as exc:
        raise ToolError(f"fadm plot needs the fadm_sim package: {exc}") from exc
    out = args.output or (args.path.parent if args.path.is_file() else args.path) / "plots"
    for path in plot(args.path, out):
        print(path)
    return 0
