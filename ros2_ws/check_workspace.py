"""Fail the build when colcon did not build a package as ament_python with its executables,
or an interface package as ament_cmake whose messages load in the workspace's environment.

colcon silently builds a package whose package.xml catkin_pkg rejects as plain Python, with
no ament index entry; `ros2 run` would then not find it on a full install.

Usage: check_workspace.py WORKSPACE PACKAGE... [--interfaces PACKAGE...]
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path


def main(workspace: str, packages: list[str], interfaces: list[str]) -> int:
    root = Path(workspace)
    listing = subprocess.run(
        [str(Path(sys.executable).parent / "colcon"), "list", "--base-paths", "src"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    types = {line.split()[0]: line.split()[-1] for line in listing.splitlines() if line.strip()}
    problems = []
    for package in packages:
        if types.get(package) != "(ros.ament_python)":
            problems.append(f"{package}: colcon sees {types.get(package, 'nothing')}, not (ros.ament_python)")
        marker = (
            root / "install" / package / "share" / "ament_index" / "resource_index" / "packages" / package
        )
        if not marker.is_file():
            problems.append(f"{package}: no ament index marker at {marker}")
        for executable in _console_scripts(Path(package) / "setup.py"):
            path = root / "install" / package / "lib" / package / executable
            if not path.is_file():
                problems.append(f"{package}: executable {executable} not installed at {path}")
    for package in interfaces:
        if types.get(package) != "(ros.ament_cmake)":
            problems.append(f"{package}: colcon sees {types.get(package, 'nothing')}, not (ros.ament_cmake)")
        problems += _interfaces_load(root, package)
    for problem in problems:
        print(f"workspace check: {problem}", file=sys.stderr)
    return 1 if problems else 0


def _interfaces_load(root: Path, package: str) -> list[str]:
    """Import the package's msg and srv modules with only the workspace's setup sourced, and load
    their type support (the C extension and the libraries it links), as rclpy does for a topic."""
    modules = [f"{package}.{kind}" for kind in ("msg", "srv") if (Path(package) / kind).is_dir()]
    script = (
        "import importlib, inspect\n"
        f"for name in {modules!r}:\n"
        "    for _, cls in inspect.getmembers(importlib.import_module(name), inspect.isclass):\n"
        "        type(cls).__import_type_support__()\n"
    )
    run = subprocess.run(
        ["sh", "-c", '. install/local_setup.sh && exec "$0" -c "$1"', sys.executable, script],
        cwd=root,
        env={**os.environ, "COLCON_CURRENT_PREFIX": str((root / "install").resolve())},
        capture_output=True,
        text=True,
        check=False,
    )
    if run.returncode != 0:
        return [f"{package}: its interfaces do not load from {root / 'install'}:\n{run.stderr[-2000:]}"]
    return []


def _console_scripts(setup_py: Path) -> list[str]:
    """Names of the `console_scripts` entry points a setup.py declares."""
    for node in ast.walk(ast.parse(setup_py.read_text())):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    entries = ast.literal_eval(value)
                    return [entry.split("=")[0].strip() for entry in entries]
    return []


if __name__ == "__main__":
    arguments = sys.argv[2:]
    split = arguments.index("--interfaces") if "--interfaces" in arguments else len(arguments)
    raise SystemExit(main(sys.argv[1], arguments[:split], arguments[split + 1 :]))
