"""`fadm`: one command line for the operator, `ros2 run fadm_control fadm <command>` on a full install."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NamedTuple

from fadm_control.tools import EXIT_USAGE, ToolError
from fadm_core.config import ConfigError


class Command(NamedTuple):
    """A command and where it lives: only the module of the command run is imported (the others
    bring OpenCV, matplotlib, the nodes' schemas), so a mistyped argument is answered at once."""

    name: str
    summary: str
    module: str  # under fadm_control.tools
    add_arguments: str  # the module's function that adds the command's arguments to a parser
    run: str  # the module's function that runs it on the parsed arguments, returning the exit status
    epilog: str = ""  # the module's constant printed after the command's help


COMMANDS: tuple[Command, ...] = (
    Command(
        "bringup",
        "start a whole graph (sim, sim_camera, testbed, testbed_camera, hil, dxl_hil) as separate processes",
        "bringup",
        "add_arguments",
        "run",
    ),
    Command(
        "goal",
        "send a goal pose, optionally wait until it is reached",
        "goals",
        "add_goal_arguments",
        "run_goal",
    ),
    Command(
        "tour",
        "run a sequence of goals from a YAML file",
        "goals",
        "add_tour_arguments",
        "run_tour",
        "TOUR_FORMAT",
    ),
    Command("record", "record topics to a rosbag2 MCAP folder", "record", "add_arguments", "run"),
    Command("plot", "PNG figures of a bag or a run folder", "plot", "add_arguments", "run"),
    Command("health", "status of every node and board from /diagnostics", "health", "add_arguments", "run"),
    Command(
        "calibrate",
        "find the camera's pose over the table from markers on it; write the extrinsics file",
        "calibrate",
        "add_arguments",
        "run",
        "MARKERS_FORMAT",
    ),
)

EPILOG = """\
exit status: 0 done, 1 failed (timed out, a node died, an ERROR status), 2 bad arguments or files,
3 no controller or nothing heard, 4 goal rejected. Topics are in this shell's ROS_DOMAIN_ID
(`source env.sh` keeps discovery on this machine)."""


def parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The command line; of the commands, only the one `argv` names gets its arguments (and its
    module imported): the others are listed with their summaries."""
    top = argparse.ArgumentParser(
        prog="fadm",
        description="FADM operator tools: bring-up, goals, recording, plots, health.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    named = next((arg for arg in argv if not arg.startswith("-")), None)
    for command in COMMANDS:
        module = (
            importlib.import_module(f"fadm_control.tools.{command.module}") if command.name == named else None
        )
        added = sub.add_parser(
            command.name,
            help=command.summary,
            description=command.summary,
            epilog=getattr(module, command.epilog) if module and command.epilog else None,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if module is not None:
            getattr(module, command.add_arguments)(added)
            added.set_defaults(run=getattr(module, command.run))
    return top


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser(argv).parse_args(argv)
    try:
        return int(args.run(args))
    except ToolError as exc:
        print(f"fadm {args.command}: {exc}", file=sys.stderr)
        return exc.status
    except ConfigError as exc:
        print(f"fadm {args.command}: configuration error: {exc}", file=sys.stderr)
        return EXIT_USAGE
