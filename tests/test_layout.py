"""The dependency contract of the four packages, read from their code and their package.xml files.

- Layers: fadm_core is below everything; fadm_sim and fadm_drivers use only fadm_core and not each
  other; fadm_control (controller, operator tools, runners, launch files) is on top.
- No package cycle and no module cycle, function-level imports included.
- The testbed's executables load no simulator, matplotlib, scipy or OpenCV (checked in a fresh
  interpreter, and in the import graph for imports that only run when a function is called).
- Each package.xml declares what its package imports and the packages whose executables it
  starts, and nothing else.
- No test framework in a product package: test code lives in tests/.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> its layer: a package may import only packages of a lower layer (and itself).
LAYERS = {"fadm_core": 0, "fadm_sim": 1, "fadm_drivers": 1, "fadm_control": 2}
PACKAGES = tuple(LAYERS)

# The executables that run on the real testbed (console script -> module), and the bus child
# process both drivers start (the Dynamixel one with its SDK master).
TESTBED_MODULES = {
    "controller": "fadm_control.controller_node",
    "serial_driver": "fadm_drivers.serial_driver_node",
    "dxl_driver": "fadm_drivers.dxl_driver_node",
    "bus child of serial_driver": "fadm_drivers.bus_process",
    "bus master of dxl_driver": "fadm_drivers.dxl_master",
}
# Top-level modules the testbed must not load: the simulator, plotting, and heavy numerics/vision.
TESTBED_FORBIDDEN = ("fadm_sim", "matplotlib", "scipy", "cv2")

TEST_FRAMEWORKS = ("pytest", "_pytest", "hypothesis")

# Import name -> the package.xml key (rosdep key or ROS package) that provides it; names that
# are ROS packages themselves (rclpy, *_msgs, *_srvs, ...) map to themselves.
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "serial": "python3-serial",
    "matplotlib": "python3-matplotlib",
    "mcap": "python3-mcap",
    "scipy": "python3-scipy",
    "cv2": "python3-opencv",
    "dynamixel_sdk": "dynamixel_sdk",  # ROBOTIS's ROS package of the SDK
}
# fadm_msgs: FADM's interfaces (no Python code of its own, so in no layer); a package that imports
# fadm_msgs.msg or fadm_msgs.srv declares it.
INTERFACE_PACKAGES = ("fadm_msgs",)
ROS_PACKAGES = {"rclpy", "ament_index_python", "launch", "launch_ros", *PACKAGES, *INTERFACE_PACKAGES}


@dataclass(frozen=True)
class Import:
    """One import statement's target, where it is written."""

    package: str  # the importing package
    source: str  # the importing module (a launch file: its path)
    target: str  # the imported module, as absolute dotted name
    path: Path
    line: int
    script_only: bool  # under `if __name__ == "__main__":`, where the file is not the module it names

    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def fail(message: str) -> None:
    """Fail with `message` alone: it says what is wrong and where; a traceback would not add to it."""
    pytest.fail(message, pytrace=False)


def module_name(package: str, path: Path) -> str:
    parts = list(path.relative_to(ROOT / package).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@cache
def modules() -> dict[str, Path]:
    """Every module of the four packages: dotted name -> file."""
    found: dict[str, Path] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package / package).rglob("*.py")):
            found[module_name(package, path)] = path
    return found


def launch_files(package: str) -> list[Path]:
    return sorted((ROOT / package / "launch").glob("*.py"))


def package_of(name: str) -> str:
    return name.split(".", maxsplit=1)[0]


def is_main_block(statement: ast.stmt) -> bool:
    """`if __name__ == "__main__":`"""
    test = statement.test if isinstance(statement, ast.If) else None
    return (
        isinstance(test, ast.Compare)
        and isinstance(test.left, ast.Name)
        and test.left.id == "__name__"
        and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in test.comparators)
    )


def imports_in(package: str, source: str, path: Path, is_package: bool) -> Iterator[Import]:
    """Every import in `path`, at any depth (function bodies too), resolved to absolute names;
    `from a import b` names `a.b` when that is a module of ours."""
    tree = ast.parse(path.read_text(), str(path))
    script = {id(n) for statement in tree.body if is_main_block(statement) for n in ast.walk(statement)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(package, source, alias.name, path, node.lineno, id(node) in script)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = source.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                origin = ".".join([*base, node.module] if node.module else base)
            else:
                origin = node.module or ""
            for alias in node.names:
                submodule = f"{origin}.{alias.name}"
                target = submodule if submodule in modules() else origin
                yield Import(package, source, target, path, node.lineno, id(node) in script)


@cache
def module_imports() -> tuple[Import, ...]:
    return tuple(
        found
        for name, path in modules().items()
        for found in imports_in(package_of(name), name, path, path.name == "__init__.py")
    )


def package_imports(package: str) -> list[Import]:
    """The imports of a package's modules and of its launch files."""
    found = [i for i in module_imports() if i.package == package]
    for path in launch_files(package):
        found += imports_in(package, str(path.relative_to(ROOT)), path, is_package=False)
    return found


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's components of more than one node, or of one node that reaches itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph.get(node, ())):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in graph.get(node, ()):
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def cycle_report(components: list[list[str]], edges: Iterable[tuple[str, str, Import]]) -> str:
    lines = []
    for component in components:
        members = set(component)
        lines.append("cycle among " + ", ".join(component) + ":")
        lines += [f"  {a} -> {b} ({found.where()})" for a, b, found in edges if a in members and b in members]
    return "\n".join(lines)


def internal_edges() -> list[Import]:
    """Imports of one module of ours by another; a script's own block imports the module it is
    run as (`python -m`) under its name, which is no cycle."""
    return [i for i in module_imports() if i.target in modules() and not i.script_only]


def test_every_import_between_packages_points_down_a_layer() -> None:
    wrong = []
    for found in (i for package in PACKAGES for i in package_imports(package)):
        source, target = found.package, package_of(found.target)
        if target in LAYERS and target != source and LAYERS[target] >= LAYERS[source]:
            below = sorted(p for p in PACKAGES if LAYERS[p] < LAYERS[source]) or ["nothing of FADM"]
            wrong.append(
                f"{found.where()}: {found.source} imports {found.target}, "
                f"but {source} may import only {', '.join(below)}"
            )
    if wrong:
        fail(
            "imports against the layers (fadm_core < fadm_sim, fadm_drivers < fadm_control):\n"
            + ("\n".join(wrong))
        )


def test_no_package_cycle() -> None:
    graph: dict[str, set[str]] = {p: set() for p in PACKAGES}
    edges = []
    for found in internal_edges():
        source, target = package_of(found.source), package_of(found.target)
        if source != target:
            graph[source].add(target)
            edges.append((source, target, found))
    components = strongly_connected(graph)
    if components:
        fail("packages import each other round:\n" + cycle_report(components, edges))


def test_no_module_cycle() -> None:
    graph: dict[str, set[str]] = {m: set() for m in modules()}
    edges = []
    for found in internal_edges():
        graph[found.source].add(found.target)
        edges.append((found.source, found.target, found))
    components = strongly_connected(graph)
    if components:
        fail(
            "modules import each other round (function-level imports count):\n"
            + cycle_report(components, edges)
        )


def import_chain(importtime: str, module: str) -> list[str]:
    """Who first imported `module`, from `python -X importtime`'s report (children are printed
    before their parent, indented one level deeper): the outermost importer first."""
    entries = []
    for line in importtime.splitlines():
        if not line.startswith("import time:") or line.rstrip().endswith("imported package"):
            continue
        field = line.split("|", 2)[2]
        name = field.strip()
        entries.append(((len(field) - len(field.lstrip()) - 1) // 2, name))
    for position, (depth, name) in enumerate(entries):
        if name != module:
            continue
        chain = [name]
        level = depth
        for later_depth, later_name in entries[position + 1 :]:
            if later_depth < level:
                chain.append(later_name)
                level = later_depth
        return chain[::-1]
    return [module]


def static_path(start: str, forbidden: str) -> list[Import] | None:
    """A chain of imports (function-level ones too) from module `start` to a module of ours that
    imports the top-level module `forbidden`, or None."""
    by_source: dict[str, list[Import]] = {}
    for found in module_imports():
        by_source.setdefault(found.source, []).append(found)
    parents: dict[str, Import | None] = {start: None}
    queue = [start]
    while queue:
        current = queue.pop(0)
        for found in by_source.get(current, []):
            if package_of(found.target) == forbidden:
                chain = [found]
                step = parents[current]
                while step is not None:
                    chain.append(step)
                    step = parents[step.source]
                return chain[::-1]
            if found.target in modules() and found.target not in parents:
                parents[found.target] = found
                queue.append(found.target)
    return None


@pytest.mark.parametrize("executable", sorted(TESTBED_MODULES))
def test_a_testbed_executable_loads_no_simulator_plotting_scipy_or_opencv(executable: str) -> None:
    module = TESTBED_MODULES[executable]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [*(str(ROOT / p) for p in PACKAGES), *filter(None, [env.get("PYTHONPATH")])]
    )
    # A plain import statement: importlib.import_module would hide the outer levels of the nesting
    # that -X importtime reports, and so who imported what.
    script = f"import sys, {module}; print('\\n'.join(sys.modules))"
    run = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", script],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, f"importing {module} failed:\n{run.stderr[-3000:]}"
    loaded = set(run.stdout.split())
    problems = []
    for forbidden in TESTBED_FORBIDDEN:
        hits = sorted(m for m in loaded if package_of(m) == forbidden)
        if hits:
            chain = import_chain(run.stderr, hits[0])
            problems.append(f"importing it loads {forbidden} ({len(hits)} modules), by: {' -> '.join(chain)}")
        path = static_path(module, forbidden)
        if path is not None:
            steps = " -> ".join(f"{step.target} ({step.where()})" for step in path)
            problems.append(f"it can import {forbidden} when a function runs: {module} -> {steps}")
    if problems:
        fail(
            f"`{executable}` ({module}) must stay free of {', '.join(TESTBED_FORBIDDEN)}:\n"
            + ("\n".join(problems))
        )


def xml_key(import_name: str) -> str | None:
    """The package.xml key that provides top-level module `import_name`; None for the standard
    library."""
    if import_name in sys.stdlib_module_names or import_name == "__future__":
        return None
    if import_name in ROS_PACKAGES or import_name.endswith(("_msgs", "_srvs", "_interfaces")):
        return import_name
    return ROSDEP_KEYS.get(import_name, f"<no key known for import {import_name!r}: add it to ROSDEP_KEYS>")


class StartedPackages(ast.NodeVisitor):
    """The packages named by `NodeSpec("pkg", ...)` (and its subclasses) and launch `Node(package=...)`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.found: dict[str, str] = {}

    def visit_Call(self, node: ast.Call) -> None:
        name = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
        arguments = [k.value for k in node.keywords if k.arg == "package"]
        if name.endswith("NodeSpec") and node.args:
            arguments.append(node.args[0])
        if name.endswith("NodeSpec") or name == "Node":
            for argument in arguments:
                if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
                    where = f"{self.path.relative_to(ROOT)}:{node.lineno}"
                    self.found.setdefault(argument.value, where)
        self.generic_visit(node)


def started_packages(package: str) -> dict[str, str]:
    """package -> where this package starts one of its executables."""
    started: dict[str, str] = {}
    paths = [p for m, p in modules().items() if package_of(m) == package] + launch_files(package)
    for path in paths:
        visitor = StartedPackages(path)
        visitor.visit(ast.parse(path.read_text(), str(path)))
        for name, where in visitor.found.items():
            started.setdefault(name, where)
    return started


def declared(package: str) -> dict[str, set[str]]:
    """package.xml's dependencies by tag."""
    tags: dict[str, set[str]] = {}
    for element in ET.parse(ROOT / package / "package.xml").getroot():
        if element.tag.endswith("depend") and element.text:
            tags.setdefault(element.tag, set()).add(element.text.strip())
    return tags


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_declares_what_the_package_imports_and_starts_and_nothing_else(package: str) -> None:
    needed: dict[str, str] = {}  # key -> why
    for found in package_imports(package):
        key = xml_key(package_of(found.target))
        if key is not None and key != package:
            needed.setdefault(key, f"imported at {found.where()}")
    for started, where in started_packages(package).items():
        if started != package:
            needed.setdefault(started, f"its executables started at {where}")
    tags = declared(package)
    run_time = tags.get("exec_depend", set()) | tags.get("depend", set())
    problems = [
        f"missing <exec_depend>{key}</exec_depend>: {why}"
        for key, why in sorted(needed.items())
        if key not in run_time
    ]
    problems += [
        f"<{tag}>{key}</{tag}> is declared but {package} neither imports it nor starts it"
        for tag, keys in sorted(tags.items())
        for key in sorted(keys)
        if key not in needed and tag != "buildtool_depend"
    ]
    if problems:
        fail(f"{package}/package.xml:\n" + "\n".join(problems))


@pytest.mark.parametrize("package", PACKAGES)
def test_no_test_framework_in_a_product_package(package: str) -> None:
    wrong = [
        f"{found.where()}: imports {found.target}"
        for found in package_imports(package)
        if package_of(found.target) in TEST_FRAMEWORKS
    ]
    if wrong:
        fail(f"test code belongs in tests/, not in {package}:\n" + "\n".join(wrong))
