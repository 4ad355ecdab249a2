"""`fadm bringup GRAPH`: start a whole graph of `fadm_control.tools.graphs` as separate processes, as
`ros2 launch` would.

Every node's output is forwarded with its name. Everything is stopped (SIGINT, then SIGKILL
after 5 s) on Ctrl-C, SIGTERM or SIGHUP, or as soon as any node exits, saying which and with
what status. Nothing is started unless every executable is found.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from fadm_control.tools import EXIT_FAILED, EXIT_OK, ToolError
from fadm_control.tools.graphs import DESCRIPTIONS, GRAPHS, build
from fadm_core.graph import Graph
from fadm_core.stop_signals import stop_on_signals

POLL = 0.1  # s between two looks at the nodes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "graph",
        choices=sorted(GRAPHS),
        help="; ".join(f"{name}: {text}" for name, text in DESCRIPTIONS.items()),
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NODE:NAME=VALUE",
        help="override one parameter of one node on top of the file (repeatable), e.g. controller:k1=1.0",
    )
    parser.add_argument(
        "--params-file",
        type=Path,
        help="parameters file for every node instead of config/fadm.yaml",
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="print the command line of every node and exit"
    )


def say(text: str) -> None:
    print(f"[bringup] {text}", flush=True)


def exit_text(status: int) -> str:
    if status < 0:
        return f"killed by {signal.Signals(-status).name}"
    return f"exit status {status}"


def run(args: argparse.Namespace) -> int:
    specs = build(args.graph, args.set, args.params_file)
    try:
        commands = [spec.command() for spec in specs]
    except FileNotFoundError as exc:
        raise ToolError(f"cannot start graph {args.graph!r}: {exc}") from exc
    if args.dry_run:
        for command in commands:
            print(" ".join(command))
        return EXIT_OK
    stop = stop_on_signals((signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    status = EXIT_OK
    # The shell's own environment (its ROS domain), with the nodes' prints unbuffered.
    with Graph(env={**os.environ, "PYTHONUNBUFFERED": "1"}, echo=sys.stdout) as graph:
        for spec in specs:
            graph.start(spec)
        say(f"graph {args.graph}: started {', '.join(s.node_name for s in specs)}; Ctrl-C stops it")
        while not stop.wait(POLL):
            dead = graph.dead()
            if dead:
                for node in dead:
                    say(f"{node.name} ended ({exit_text(node.process.returncode)}); stopping the others")
                status = EXIT_FAILED
                break
        statuses = graph.stop()
    say("stopped: " + ", ".join(f"{name} {exit_text(code)}" for name, code in statuses.items()))
    return status
