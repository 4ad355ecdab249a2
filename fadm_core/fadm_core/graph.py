"""Start and stop a graph of FADM executables as separate processes (no rclpy; no ros2 launch needed).

Used by the demo, the bring-up command and the tests. Each process is started as
`<prefix>/lib/<package>/<executable> --ros-args --params-file <file> -p <node>:<name>:=<value>`,
exactly as `ros2 run` would, in its own session so that it and its children can be ended
together; every process is ended when the graph stops, even after a failure.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import os
import signal
import subprocess
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from fadm_core.config import default_config_path
from fadm_core.params_file import dds_profile_path

_domain_counter = itertools.count()
# ROS domain -> the open lock file that reserves it for this process.
_domain_leases: dict[int, int] = {}
DOMAIN_IDS = range(1, 101)  # Fast DDS ports stay below 65535 for these on Linux
DDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2 reads its profiles from here
STACKS_WAIT = 0.5  # s for the nodes to print their stacks (see Graph.dump_stacks)


class GraphError(RuntimeError):
    """A node of the graph died, or what was awaited did not come."""


def find_executable(package: str, executable: str) -> Path:
    """`<prefix>/lib/<package>/<executable>` on AMENT_PREFIX_PATH, as `ros2 run` finds it."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "lib" / package / executable
        if prefix and candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise FileNotFoundError(
        f"executable {executable!r} of package {package!r} not found on AMENT_PREFIX_PATH; "
        "run 'make build' and 'source env.sh'"
    )


def parameter_text(value: Any) -> str:
    """A parameter value as `-p name:=value` wants it (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(parameter_text(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def lease_domain() -> int:
    """A ROS domain no other process on this machine has leased, held until `release_domain`.

    The lease is an exclusive flock on a file named after the domain, so concurrent test runs
    and benchmarks (other users, other sessions) never share a domain, and a crashed holder
    frees its domains with its last file descriptor. Children do not inherit it (Popen closes
    descriptors).
    """
    start = os.getpid() + next(_domain_counter)
    for offset in range(len(DOMAIN_IDS)):
        domain_id = DOMAIN_IDS[(start + offset) % len(DOMAIN_IDS)]
        if domain_id in _domain_leases:
            continue
        path = Path(tempfile.gettempdir()) / f"fadm-ros-domain-{domain_id}.lock"
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _domain_leases[domain_id] = fd
        return domain_id
    raise GraphError(f"every ROS domain {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} is leased on this machine")


def release_domain(domain_id: int) -> None:
    """Give back a domain from `lease_domain` (nothing happens for one this process did not lease)."""
    fd = _domain_leases.pop(domain_id, None)
    if fd is not None:
        os.close(fd)


def isolated_environment(domain_id: int | None = None, dds_profile: bool = True) -> dict[str, str]:
    """The current environment with a ROS domain of its own and discovery kept to this machine.

    Without `domain_id`, a domain is leased (`lease_domain`); the caller gives it back with
    `release_domain` when its processes have ended, or it is freed when this process exits.
    With `dds_profile`, Fast DDS reads config/fastdds.xml unless the environment names a profile
    of its own (FASTRTPS_DEFAULT_PROFILES_FILE); without it, Fast DDS's defaults. The profile is
    set in this process's environment too, for its own participants in the graph (a `Probe`):
    Fast DDS reads it from there once, as a process creates its first participant.
    """
    env = dict(os.environ)
    if domain_id is None:
        domain_id = lease_domain()
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    if dds_profile:
        env[DDS_PROFILE_ENV] = os.environ.setdefault(DDS_PROFILE_ENV, str(dds_profile_path()))
    else:
        env.pop(DDS_PROFILE_ENV, None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    return env


@dataclass
class NodeSpec:
    """One executable of the graph, its parameters file and the values overridden on top of it."""

    package: str
    executable: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    params_file: Path | None = None
    extra_args: tuple[str, ...] = ()
    # Added to the process's niceness as it starts: batch work (a lockstep run, whose pace is its
    # own) yields the CPU to processes that must keep up with the wall clock.
    nice: int = 0

    @property
    def node_name(self) -> str:
        return self.executable

    def parameter_arguments(self) -> list[str]:
        """The overrides as ROS arguments, `-p <node>:<name>:=<value>` each, to follow the parameters file.

        Qualified by the node name: a bare `-p name:=value` loses to the file's node section.
        """
        args = []
        for name, value in self.overrides.items():
            args += ["-p", f"{self.node_name}:{name}:={parameter_text(value)}"]
        return args

    def command(self) -> list[str]:
        params_file = self.params_file or default_config_path()
        args = [str(find_executable(self.package, self.executable)), *self.extra_args]
        return [*args, "--ros-args", "--params-file", str(params_file), *self.parameter_arguments()]


def set_niceness(pid: int, nice: int) -> None:
    """Process `pid`, the leader of a session of its own, made `nice` nicer than this process.
    Where the kernel groups sessions for scheduling (autogroup), a niceness counts only within
    the group, and a new session's group starts at 0: the group is given this process's niceness
    plus `nice` too, since the group is what the other sessions compete with."""
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    if not ours + nice:
        return  # the node's process and group are as nice as they start
    if nice:
        with contextlib.suppress(ProcessLookupError):
            os.setpriority(os.PRIO_PROCESS, pid, ours + nice)
    group = Path(f"/proc/{pid}/autogroup")
    with contextlib.suppress(OSError):
        # "/autogroup-<id> nice <n>"; empty when the session is in no group of its own
        fields = group.read_text().split()
        if len(fields) == 3 and fields[1] == "nice":
            group.write_text(f"{min(int(fields[2]) + ours + nice, 19)}\n")


class RunningNode:
    """A started executable: its process, and the last lines it printed."""

    def __init__(
        self, spec: NodeSpec, env: Mapping[str, str], echo: TextIO | None, log: TextIO | None
    ) -> None:
        self.spec = spec
        self.name = spec.node_name
        self.lines: deque[str] = deque(maxlen=400)
        self.process = subprocess.Popen(
            spec.command(),
            env=dict(env),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        set_niceness(self.process.pid, spec.nice)
        self._reader = threading.Thread(target=self._forward, args=(echo, log), daemon=True)
        self._reader.start()

    def _forward(self, echo: TextIO | None, log: TextIO | None) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            text = f"[{self.name}] {line.rstrip()}"
            self.lines.append(text)
            for stream in (echo, log):
                if stream is not None:
                    stream.write(text + "\n")
                    stream.flush()

    def output(self) -> str:
        return "\n".join(self.lines)

    def cpu_seconds(self) -> float | None:
        """User + system CPU time the process has used so far (Linux /proc), None once it is gone."""
        try:
            fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def signal(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signum)

    def stop(self, timeout: float) -> int:
        """SIGINT, then SIGKILL after `timeout` s; the exit status."""
        if self.process.poll() is None:
            self.signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.process.wait()
        self.signal(signal.SIGKILL)  # anything the node itself started
        self._reader.join(timeout=2.0)
        return self.process.returncode


class Graph:
    """Processes started together and ended together (a context manager)."""

    def __init__(
        self,
        env: Mapping[str, str] | None = None,
        echo: TextIO | None = None,
        log_path: Path | None = None,
    ) -> None:
        self.env = dict(env) if env is not None else isolated_environment()
        self.echo = echo
        self._log = log_path.open("a") if log_path is not None else None
        self.nodes: dict[str, RunningNode] = {}

    def start(self, spec: NodeSpec) -> RunningNode:
        if spec.node_name in self.nodes and self.nodes[spec.node_name].process.poll() is None:
            raise RuntimeError(f"{spec.node_name} is already running")
        node = RunningNode(spec, self.env, self.echo, self._log)
        self.nodes[spec.node_name] = node
        return node

    def dead(self) -> list[RunningNode]:
        """Nodes that have exited."""
        return [node for node in self.nodes.values() if node.process.poll() is not None]

    def stop(self, timeout: float = 5.0) -> dict[str, int]:
        """End every process (the newest first); the exit status of each."""
        statuses = {name: node.stop(timeout) for name, node in reversed(list(self.nodes.items()))}
        if self._log is not None:
            self._log.close()
            self._log = None
        return statuses

    def output(self) -> str:
        return "\n".join(node.output() for node in self.nodes.values())

    def wait(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        """Wait for `condition`; GraphError naming `what` when it does not come or a node dies."""
        deadline = time.monotonic() + timeout
        while not condition():
            dead = self.dead()
            if dead:
                names = ", ".join(f"{n.name} (exit {n.process.returncode})" for n in dead)
                raise GraphError(f"{names} died while waiting for {what}\n{self.output()}")
            if time.monotonic() > deadline:
                self.dump_stacks()
                raise GraphError(f"timed out after {timeout:g} s waiting for {what}\n{self.output()}")
            time.sleep(0.01)

    def dump_stacks(self) -> None:
        """Every live node's threads' stacks into its output: what each was doing when a wait failed
        (SIGUSR1 to the node's own process, see node_runtime.Ending; not to the processes it started)."""
        for node in self.nodes.values():
            if node.process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(node.process.pid, signal.SIGUSR1)
        time.sleep(STACKS_WAIT)

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
