"""The real `ros2` command line (ros2cli, launch, launch_ros) run as a user runs it, in a ROS domain
of its own, every process it started ended afterwards.

The tool: the system's `ros2` (a full ROS 2 install: found on PATH outside this virtual
environment), else the one `../shared/ros2-tools/install` put into it. Every command runs in a
session (process group) of its own and is ended as a whole, as a terminal's Ctrl-C reaches the
whole foreground group: `ros2 run` and `ros2 launch` do not pass a SIGINT sent to them alone on
to their nodes. Each process carries a token in its environment, which whatever it starts
inherits (the ros2 daemon included), so that nothing can be left behind unseen.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from fadm_core.graph import isolated_environment, release_domain
from fadm_core.messages import pose_to_msg, seconds_to_stamp
from fadm_core.se2 import yaw_from_quaternion

TOKEN = "FADM_ROS2CLI_TOKEN"
# SIGINT as Ctrl-C, then harder: the signals that end a session, each given this long (s).
ENDING = ((signal.SIGINT, 15.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0))


def find_ros2() -> tuple[Path | None, str]:
    """The `ros2` to test and where it comes from, or None and why there is none."""
    venv_bin = Path(sys.prefix) / "bin"
    outside = [p for p in os.environ.get("PATH", "").split(os.pathsep) if p and Path(p) != venv_bin]
    system = shutil.which("ros2", path=os.pathsep.join(outside))
    if system is not None:
        return Path(system), "the system's (a full ROS 2 install)"
    installed = venv_bin / "ros2"
    if os.access(installed, os.X_OK):
        return installed, "installed by ../shared/ros2-tools/install"
    return None, (
        f"no ros2 tool: none on PATH outside {sys.prefix} (a full ROS 2 install) and none in it "
        f"(../shared/ros2-tools/install {sys.prefix} puts one there; make test runs it)"
    )


def _processes() -> list[tuple[int, int, bytes]]:
    """(pid, process group, environment) of every live process of this user (zombies left out)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            environ = (entry / "environ").read_bytes()
        except OSError:
            continue
        if fields[0] != "Z":
            found.append((int(entry.name), int(fields[2]), environ))
    return found


def is_ros2_daemon(pid: int) -> bool:
    try:
        return b"ros2cli.daemon.daemonize" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def group_members(group: int) -> list[int]:
    """Live processes of a process group."""
    return [pid for pid, pgid, _ in _processes() if pgid == group]


class Tool:
    """One `ros2 ...` command in a session of its own; its output (stdout and stderr merged) collected
    line by line with the monotonic time each line came."""

    def __init__(self, command: list[str], env: dict[str, str]) -> None:
        self.command = command
        self.process = subprocess.Popen(
            command,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[tuple[float, str]] = []
        self.signals_sent: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def output(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def wait_for(self, text: str, timeout: float, start: int = 0) -> int:
        """The index of the first line from `start` on that contains `text`; AssertionError with the
        output when none comes within `timeout` s or the command ends first."""
        deadline = time.monotonic() + timeout
        while True:
            for index in range(start, len(self.lines)):
                if text in self.lines[index][1]:
                    return index
            ended = self.process.poll() is not None
            assert not ended, (
                f"{self.command} ended ({self.process.returncode}) before {text!r}:\n{self.output()}"
            )
            assert time.monotonic() < deadline, f"no {text!r} within {timeout:g} s:\n{self.output()}"
            time.sleep(0.05)

    def end(self) -> int:
        """End the whole group: SIGINT, and only if something outlives it SIGTERM, then SIGKILL.
        The command's exit status; `signals_sent` says which signals it took."""
        group = self.process.pid
        for signum, patience in ENDING:
            self.process.poll()
            if not group_members(group):
                break
            self.signals_sent.append(signum.name)
            try:
                os.killpg(group, signum)
            except ProcessLookupError:
                break
            deadline = time.monotonic() + patience
            while time.monotonic() < deadline:
                self.process.poll()
                if not group_members(group):
                    break
                time.sleep(0.05)
        status = self.process.wait()
        self.join_output()
        return status

    def join_output(self) -> None:
        """Wait (5 s at most) until the output is read to its end."""
        self._reader.join(5.0)


class Ros2:
    """`ros2` commands in one ROS domain of their own (discovery kept to this machine)."""

    def __init__(self, ros2: Path) -> None:
        self.ros2 = ros2
        # With config/fastdds.xml, as the docs tell a user to export for a graph of many processes.
        self.env = isolated_environment()
        self.env[TOKEN] = uuid.uuid4().hex
        self.domain_id = int(self.env["ROS_DOMAIN_ID"])
        self.started: list[Tool] = []

    def run(self, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
        """`ros2 <args>` to its end (stdout and stderr merged into stdout), its session ended after."""
        tool = Tool([str(self.ros2), *args], self.env)
        try:
            status = tool.process.wait(timeout)
        except subprocess.TimeoutExpired:
            tool.end()
            raise AssertionError(
                f"ros2 {' '.join(args)} did not end within {timeout:g} s:\n{tool.output()}"
            ) from None
        # The ros2 daemon a command spawns stays in that command's process group, and a terminal
        # leaves it running after the command: ended with its group, every next command would
        # start a new daemon, one that has not yet discovered the graph. `close` ends it.
        if not all(is_ros2_daemon(pid) for pid in group_members(tool.process.pid)):
            tool.end()
        else:
            tool.process.wait()
            tool.join_output()
        return subprocess.CompletedProcess(tool.command, status, tool.output(), "")

    def start(self, *args: str) -> Tool:
        """`ros2 <args>` in the background."""
        tool = Tool([str(self.ros2), *args], self.env)
        self.started.append(tool)
        return tool

    def leftovers(self) -> list[int]:
        """Live processes that carry this instance's token."""
        needle = f"{TOKEN}={self.env[TOKEN]}".encode()
        return [pid for pid, _, environ in _processes() if needle in environ.split(b"\0")]

    def close(self) -> list[int]:
        """End every session started, then kill whatever still carries the token (a ros2 daemon, or
        a node outside its group): those pids are returned, empty when everything ended by itself."""
        for tool in self.started:
            tool.end()
        # `ros2 daemon stop` returns before the daemon has exited.
        deadline = time.monotonic() + 5.0
        while (left := self.leftovers()) and time.monotonic() < deadline:
            time.sleep(0.05)
        for pid in left:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        release_domain(self.domain_id)
        return left


@contextlib.contextmanager
def ros2_session(tool: Path) -> Iterator[Ros2]:
    """A `Ros2` in a domain of its own; afterwards its ros2 daemon stopped (`ros2 daemon stop`, as a
    user would) and nothing else of it left running."""
    session = Ros2(tool)
    try:
        yield session
    finally:
        session.run("daemon", "stop")
        left = session.close()
    assert not left, f"processes left running: {left}"


def ended_cleanly(output: str) -> int:
    """How many processes `ros2 launch` reported ended cleanly. One whose status launch could not
    learn counts too: asyncio's child watcher then logs "Unknown child process pid P, will report
    returncode 255" (the process was reaped before it asked), and launch reports P as died with
    exit code 255. A process that really exited with 255 has no such line."""
    unknown = set(re.findall(r"Unknown child process pid (\d+)", output))
    unlearnt = [
        p for p in re.findall(r"process has died \[pid (\d+), exit code 255\b", output) if p in unknown
    ]
    return output.count("process has finished cleanly") + len(unlearnt)


def assert_ended_by_ctrl_c(tool: Tool, nodes: int) -> None:
    """Ctrl-C (SIGINT to the group) ends `ros2 launch` with status 0, each of its `nodes` cleanly."""
    status = tool.end()
    assert (status, tool.signals_sent) == (0, ["SIGINT"]), tool.output()
    assert ended_cleanly(tool.output()) == nodes, tool.output()


def repeat_until(ros2: Ros2, args: Sequence[str], done: Callable[[str], bool], timeout: float = 30.0) -> str:
    """`ros2 <args>` again until `done` holds for its output, as a user repeats a command while
    discovery catches up (a node is listed before its services are); that output."""
    deadline = time.monotonic() + timeout
    while True:
        output = ros2.run(*args).stdout
        if done(output):
            return output
        assert time.monotonic() < deadline, f"ros2 {' '.join(args)}, for {timeout:g} s:\n{output}"
        time.sleep(0.5)


def wait_for_nodes(ros2: Ros2, names: set[str], timeout: float = 30.0) -> str:
    """`ros2 node list` until it shows every one of `names`; its output."""
    return repeat_until(
        ros2,
        ["node", "list"],
        lambda listed: names <= set(listed.split()),
        timeout,
    )


def lifecycle(ros2: Ros2, *args: str) -> str:
    """`ros2 lifecycle <args>` again until it finds the node, as a user repeats it while the daemon
    catches up; what it printed (`active [3]`, `Transitioning successful`)."""
    return repeat_until(ros2, ["lifecycle", *args], lambda output: "Node not found" not in output).strip()


def lifecycle_state(ros2: Ros2, node: str) -> str:
    """`ros2 lifecycle get <node>`: the state as it prints it (`active [3]`)."""
    return lifecycle(ros2, "get", node)


def goal_yaml(goal: tuple[float, float, float]) -> str:
    """A `goal_pose` (x, y m, yaw rad, `table`) as `ros2 topic pub` takes it: yaw as a quaternion."""
    q = pose_to_msg(goal, seconds_to_stamp(0.0)).pose.orientation
    return (
        f"{{header: {{frame_id: table}}, pose: {{position: {{x: {goal[0]}, y: {goal[1]}}}, "
        f"orientation: {{z: {q.z:.6f}, w: {q.w:.6f}}}}}}}"
    )


def true_pose(ros2: Ros2) -> tuple[float, float, float]:
    """The object's true pose (x, y m, yaw rad), by `ros2 topic echo --once --csv`."""
    echoed = ros2.run(
        "topic", "echo", "--once", "--csv", "/ground_truth/object_pose", "geometry_msgs/msg/PoseStamped"
    ).stdout
    # sec, nanosec, frame, x, y, z, qx, qy, qz, qw
    fields = echoed.replace("---", "").split()[-1].split(",")
    x, y, qx, qy, qz, qw = (float(fields[i]) for i in (3, 4, 6, 7, 8, 9))
    return x, y, yaw_from_quaternion(qx, qy, qz, qw)


def send_goal(ros2: Ros2, launch: Tool, goal: tuple[float, float, float], tries: int = 3) -> int:
    """`ros2 topic pub --once --keep-alive 3 /goal_pose ...` (as the README says) until the launched
    controller logs that it took the goal; the index of the launch's first line after the first try."""
    sent = len(launch.lines)
    for _ in range(tries):
        start = len(launch.lines)
        pub = ros2.run(
            "topic", "pub", "--once", "--keep-alive", "3", "/goal_pose", "geometry_msgs/msg/PoseStamped",
            goal_yaml(goal),
        )  # fmt: skip
        assert pub.returncode == 0 and "publishing #1" in pub.stdout, pub.stdout
        with contextlib.suppress(AssertionError):
            launch.wait_for("new goal", 5.0, start=start)
            return sent
    raise AssertionError(f"the controller took none of {tries} goals:\n{launch.output()}")
