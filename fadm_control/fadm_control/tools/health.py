"""`fadm health`: every node and board of `/diagnostics` at a glance, live in the terminal.

One line per status (name, and hardware id for a board): OK / WARN / ERROR / STALE (not heard
for STALE_AFTER s), the reason, and, when the status carries them (the controller's does), the
pose age and the tracking error. `--once` prints one snapshot, taken COLLECT s after the first
status came (nodes publish once a second) and no sooner than SETTLE s after it started: DDS
discovery finds some nodes only at their next periodic announcement, up to 3 s later (seen
here), and their next status comes up to a second after that.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from fadm_control.tools import DIAGNOSTICS_QOS, EXIT_FAILED, EXIT_NO_GRAPH, EXIT_OK, ToolError, probe
from fadm_core.stop_signals import stop_on_signals

STALE_AFTER = 5.0  # s, as diagnostic_aggregator's default
COLLECT = 1.5  # s
SETTLE = 4.5  # s
REFRESH = 0.5  # s between two redraws of the live view
LEVELS = {
    DiagnosticStatus.OK: "OK",
    DiagnosticStatus.WARN: "WARN",
    DiagnosticStatus.ERROR: "ERROR",
    DiagnosticStatus.STALE: "STALE",
}


@dataclass(frozen=True)
class Seen:
    status: DiagnosticStatus
    received: float  # time.monotonic()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        help="s to wait for a first status with --once (default 5); exit status 3 when none came",
    )


def level_name(status: DiagnosticStatus, age: float) -> str:
    if age > STALE_AFTER:
        return "STALE"
    return LEVELS.get(status.level, f"level {status.level!r}")


def details(status: DiagnosticStatus) -> str:
    values = {kv.key: kv.value for kv in status.values}
    parts = []
    if values.get("pose_age_s", "none") != "none":
        parts.append(f"pose age {float(values['pose_age_s']):.3f} s")
    if {"error_x", "error_y", "error_yaw"} <= values.keys():
        distance = math.hypot(float(values["error_x"]), float(values["error_y"]))
        parts.append(
            f"error {distance * 1e3:.2f} mm, {math.degrees(abs(float(values['error_yaw']))):.2f} deg"
        )
    return "  ".join(parts)


def render(seen: dict[tuple[str, str], Seen], now: float) -> list[str]:
    """The table: one line per status, sorted by name."""
    rows = [("NAME", "LEVEL", "HEARD", "STATUS")]
    for (name, hardware), entry in sorted(seen.items()):
        age = now - entry.received
        label = f"{name} [{hardware}]" if hardware else name
        reason = entry.status.message
        extra = details(entry.status)
        rows.append((label, level_name(entry.status, age), f"{age:.1f} s ago", f"{reason}  {extra}".rstrip()))
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    return [f"{a:<{widths[0]}}  {b:<{widths[1]}}  {c:>{widths[2]}}  {d}" for a, b, c, d in rows]


def run(args: argparse.Namespace) -> int:
    stop = stop_on_signals()
    seen: dict[tuple[str, str], Seen] = {}
    lock = threading.Lock()

    def on_diagnostics(msg: DiagnosticArray) -> None:
        now = time.monotonic()
        with lock:
            for status in msg.status:
                seen[(status.name, status.hardware_id)] = Seen(status, now)

    with probe("fadm_health") as node:
        node.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
        if args.once:
            start = time.monotonic()
            while not seen and time.monotonic() < start + args.timeout and not stop.wait(0.05):
                pass
            if not seen:
                raise ToolError(
                    f"nothing heard on /diagnostics within {args.timeout:g} s in ROS domain "
                    f"{node.context.get_domain_id()}: is a graph running (`fadm bringup sim`)?",
                    EXIT_NO_GRAPH,
                )
            stop.wait(max(COLLECT, start + SETTLE - time.monotonic()))
            with lock:
                lines = render(seen, time.monotonic())
                errors = any(level_name(e.status, 0.0) == "ERROR" for e in seen.values())
            print("\n".join(lines))
            return EXIT_FAILED if errors else EXIT_OK
        live = sys.stdout.isatty()
        while not stop.wait(REFRESH):
            with lock:
                lines = render(seen, time.monotonic()) if seen else ["waiting for /diagnostics ..."]
            if live:
                sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(lines) + "\n")
                sys.stdout.flush()
            else:
                print("\n".join(lines) + "\n", flush=True)
    return EXIT_OK
