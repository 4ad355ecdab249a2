"""`pytest --cpu-report FILE` (tests/cpu_report.py): a real run's report, and the xdist workers'
parts merged into one by the main process."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from cpu_report import CpuReport

ROOT = Path(__file__).resolve().parents[1]
MODULE = "tests/control/test_se2.py"


def test_a_run_writes_every_module_with_its_tests_and_cpu(tmp_path: Path) -> None:
    report = tmp_path / "cpu.json"
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "--cpu-report", str(report), MODULE],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    passed = re.search(r"(\d+) passed", run.stdout)
    assert passed, run.stdout
    written = json.loads(report.read_text())
    modules = dict(written["modules"])
    assert list(modules) == [MODULE] and modules[MODULE]["tests"] == int(passed.group(1))
    assert written["cpu_s"] == written["own_cpu_s"] + written["children_cpu_s"] > 0.0
    assert f"Written to {report}" in run.stdout


def _session(worker: str | None) -> Any:
    config = SimpleNamespace(workerinput={"workerid": worker}) if worker else SimpleNamespace()
    return SimpleNamespace(config=config)


def test_the_workers_parts_are_merged_and_removed(tmp_path: Path) -> None:
    path = tmp_path / "cpu.json"
    for worker, rows in (("gw0", {"a.py": [10.0, 1.0, 5.0, 3]}), ("gw1", {"a.py": [2.0, 0.5, 0.0, 1]})):
        part = CpuReport(path)
        part.modules = rows
        part.pytest_sessionfinish(_session(worker))
    main = CpuReport(path)
    main.modules = {"b.py": [1.0, 0.25, 0.25, 2]}
    main.pytest_sessionfinish(_session(None))
    written = json.loads(path.read_text())
    assert dict(written["modules"]) == {
        "a.py": {"wall_s": 12.0, "cpu_s": 6.5, "own_cpu_s": 1.5, "tests": 4},
        "b.py": {"wall_s": 1.0, "cpu_s": 0.5, "own_cpu_s": 0.25, "tests": 2},
    }
    assert written["cpu_s"] == 7.0 and written["children_cpu_s"] == 5.25
    assert list(tmp_path.iterdir()) == [path]
