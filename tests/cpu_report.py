"""Where the suite's CPU time goes: `pytest --cpu-report FILE` (under `make unit`: `PYTEST_ADDOPTS`)
writes, per test module, its wall time and the CPU seconds of the test process and of the
processes it started (nodes, tools, `ros2`), and prints the modules that took most.

On two cores the suite cannot take less wall time than half its CPU time, however its tests are
spread over workers: the report says how far the CPU alone puts that bound. A process's CPU is
counted once the test process has waited for it (`RUSAGE_CHILDREN`), so a node a module-scoped
fixture starts counts to the test that ends the module: only the modules' sums are meaningful.
A process never waited for (one the kernel reparented) is not counted.
"""

from __future__ import annotations

import json
import os
import resource
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

TOP = 15  # modules shown


def add_option(parser: pytest.Parser) -> None:
    """`--cpu-report FILE` (tests/conftest.py adds it)."""
    parser.addoption(
        "--cpu-report",
        type=Path,
        metavar="FILE",
        help="write each test module's wall time and CPU seconds (its own and its processes') to FILE (JSON)",
    )


def _cpu() -> tuple[float, float]:
    """CPU seconds (user + system) of this process, and of its children waited for."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


class CpuReport:
    """Per test module: [wall s, own CPU s, children's CPU s, tests], kept in this process."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.modules: dict[str, list[float]] = {}
        self.report: dict[str, Any] | None = None  # every process's `summary`, in the main one at the end

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(self, item: pytest.Item) -> Iterator[None]:
        own, children = _cpu()
        begin = time.monotonic()
        yield
        own_after, children_after = _cpu()
        row = self.modules.setdefault(item.nodeid.split("::")[0], [0.0, 0.0, 0.0, 0])
        row[0] += time.monotonic() - begin
        row[1] += own_after - own
        row[2] += children_after - children
        row[3] += 1

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        worker = getattr(session.config, "workerinput", {}).get("workerid")
        if worker is not None:  # an xdist worker: its part, merged by the main process
            _part(self.path, worker).write_text(json.dumps(self.modules))
            return
        parts = sorted(self.path.parent.glob(f"{self.path.name}.gw*"))
        merged: dict[str, list[float]] = {}
        for source in [*(json.loads(part.read_text()) for part in parts), self.modules]:
            for module, row in source.items():
                into = merged.setdefault(module, [0.0, 0.0, 0.0, 0])
                for k, value in enumerate(row):
                    into[k] += value
        for part in parts:
            part.unlink()
        self.report = summary(merged)
        self.path.write_text(json.dumps(self.report, indent=1) + "\n")

    def pytest_terminal_summary(self, terminalreporter: Any) -> None:
        report = self.report
        if report is None:
            return
        write = terminalreporter.write_line
        write(
            f"CPU: {report['cpu_s']:.0f} s ({report['own_cpu_s']:.0f} in the test processes, "
            f"{report['children_cpu_s']:.0f} in the processes they started) in {report['wall_s']:.0f} s "
            f"of tests; {os.cpu_count()} cores: at least {report['cpu_s'] / (os.cpu_count() or 1):.0f} s "
            f"of wall time. Written to {self.path}"
        )
        write(f"{'wall s':>8} {'CPU s':>8} {'tests':>6}  module")
        for module, row in report["modules"][:TOP]:
            write(f"{row['wall_s']:8.1f} {row['cpu_s']:8.1f} {row['tests']:6d}  {module}")


def _part(path: Path, worker: str) -> Path:
    return path.with_name(f"{path.name}.{worker}")


def summary(modules: dict[str, list[float]]) -> dict[str, Any]:
    """The totals and the modules by CPU seconds, most first."""
    rows = sorted(
        (
            (module, {"wall_s": wall, "cpu_s": own + children, "own_cpu_s": own, "tests": int(tests)})
            for module, (wall, own, children, tests) in modules.items()
        ),
        key=lambda item: -float(item[1]["cpu_s"]),
    )
    own = sum(row[1] for row in modules.values())
    children = sum(row[2] for row in modules.values())
    return {
        "wall_s": sum(row[0] for row in modules.values()),
        "cpu_s": own + children,
        "own_cpu_s": own,
        "children_cpu_s": children,
        "modules": rows,
    }


def configure(config: pytest.Config) -> None:
    """Report the CPU time if `--cpu-report` is given (tests/conftest.py calls this)."""
    path = config.getoption("cpu_report")
    if path is not None:
        config.pluginmanager.register(CpuReport(path.resolve()), "cpu_report_plugin")
