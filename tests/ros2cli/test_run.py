"""`ros2 run` of every executable as a user types it: each node comes up (`ros2 node list` shows it)
and Ctrl-C ends it cleanly; `fadm --help` answers."""

from __future__ import annotations

from pathlib import Path

import pytest

from ros2cli.session import Ros2, wait_for_nodes

pytestmark = pytest.mark.graph


@pytest.mark.parametrize(
    ("package", "executable", "ros_args"),
    [
        ("fadm_control", "controller", []),
        ("fadm_sim", "sim", []),
        ("fadm_control", "conveyor_controller", []),
        ("fadm_sim", "conveyor_sim", []),
        # Ports and links of this test's own, not the defaults a real table or another run may use.
        ("fadm_drivers", "serial_driver", ["-p", "port:={tmp}/no-such-adapter"]),
        ("fadm_drivers", "board_emulator", ["-p", "link:={tmp}/bus"]),
    ],
)
def test_node_starts_and_ends_on_ctrl_c(
    ros2: Ros2, tmp_path: Path, package: str, executable: str, ros_args: list[str]
) -> None:
    args = [a.format(tmp=tmp_path) for a in ros_args]
    node = ros2.start("run", package, executable, *(["--ros-args", *args] if args else []))
    wait_for_nodes(ros2, {f"/{executable}"}, timeout=60.0)
    if executable == "sim":  # the defaults are for a person watching: paced at real time
        assert "real-time factor 1" in node.output(), node.output()
    status = node.end()
    assert (status, node.signals_sent) == (0, ["SIGINT"]), node.output()


def test_fadm_help(ros2: Ros2) -> None:
    result = ros2.run("run", "fadm_control", "fadm", "--help")
    assert result.returncode == 0, result.stdout
    assert "usage: fadm" in result.stdout and "bringup" in result.stdout


def test_the_interfaces_for_many_objects_are_shown(ros2: Ros2) -> None:
    listed = ros2.run("interface", "package", "fadm_msgs")
    assert listed.returncode == 0, listed.stdout
    assert {"fadm_msgs/msg/ObjectPoses", "fadm_msgs/msg/ObjectMotions", "fadm_msgs/srv/AddObject"} <= set(
        listed.stdout.split()
    )
    shown = ros2.run("interface", "show", "fadm_msgs/msg/ObjectStates")
    assert shown.returncode == 0 and "uint8 UNANNOUNCED = 4" in shown.stdout, shown.stdout
