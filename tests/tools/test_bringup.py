"""`fadm bringup` for real: the sim graph starts, its output is forwarded with each node's name, it
stops cleanly on a signal and as a whole when a node dies; bad overrides and files are refused
before anything starts."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from tools.cli import Fadm

pytestmark = pytest.mark.graph


def test_sim_graph_runs_and_stops_cleanly_on_sigterm(fadm: Fadm) -> None:
    bringup = fadm.start("bringup", "sim")
    bringup.wait_for("[controller] [INFO]", 30.0)
    bringup.wait_for("[sim] [INFO]", 30.0)
    bringup.wait_for("holding the object where it is", 30.0)
    health = fadm.run("health", "--once")
    assert health.returncode == 0, health.stdout + health.stderr
    assert "controller" in health.stdout and "sim" in health.stdout
    bringup.signal(signal.SIGTERM)
    assert bringup.finish() == 0, bringup.output()
    output = bringup.output()
    assert "[bringup] stopped: controller exit status 0, sim exit status 0" in output
    assert not fadm.leftovers()


def test_hil_graph_closes_the_loop_through_the_emulated_boards(fadm: Fadm, tmp_path: Path) -> None:
    link = tmp_path / "bus"
    bringup = fadm.start(
        "bringup", "hil", "--set", f"board_emulator:link={link}", "--set", f"serial_driver:port={link}"
    )
    bringup.wait_for("[serial_driver] [INFO]", 30.0)
    bringup.wait_for("holding the object where it is", 30.0)
    health = fadm.run("health", "--once")
    assert health.returncode == 0, health.stdout + health.stderr
    names = {line.split()[0] for line in health.stdout.splitlines()[1:]}
    assert {
        "board_emulator",
        "board_emulator:",
        "serial_driver",
        "serial_driver:",
        "sim",
        "controller",
    } <= names
    assert f"serial_driver: board 9 [{link}]" in health.stdout
    # Reached only if commands go through the driver and the boards, and their states move the object.
    goal = fadm.run("goal", "0.39", "-0.4", "2.6", "--wait", "--timeout", "30")
    assert goal.returncode == 0, goal.stdout + goal.stderr + bringup.output()
    bringup.signal(signal.SIGINT)
    assert bringup.finish() == 0, bringup.output()
    assert (
        "stopped: controller exit status 0, sim exit status 0, serial_driver exit status 0, "
        "board_emulator exit status 0" in bringup.output()
    )
    assert not link.exists()


def test_graph_stops_when_a_node_dies_saying_which(fadm: Fadm) -> None:
    bringup = fadm.start("bringup", "sim", "--set", "controller:k1=-1")
    assert bringup.finish(30.0) == 1, bringup.output()
    output = bringup.output()
    assert "[controller] configuration error: parameter 'k1' must be > 0" in output
    assert "[bringup] controller ended (exit status 2); stopping the others" in output
    assert "sim exit status 0" in output
    assert not fadm.leftovers()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "controller:nope=1"], "controller has no parameter 'nope'; its parameters: "),
        (["--set", "controller:k1=fast"], "controller:k1 is a float parameter (default 0.6), got 'fast'"),
        (["--set", "planner:k1=1"], "graph 'sim' has no node 'planner' (it has sim, controller)"),
        (["--set", "k1=1"], "expected NODE:NAME=VALUE"),
        (["--params-file", "/nonexistent/fadm.yaml"], "parameters file not found: /nonexistent/fadm.yaml"),
    ],
)
def test_bad_arguments_are_refused_before_anything_starts(fadm: Fadm, args: list[str], message: str) -> None:
    result = fadm.run("bringup", "sim", *args)
    assert result.returncode == 2
    assert message in result.stderr
    assert "started" not in result.stdout


def test_a_missing_config_file_is_a_clear_error() -> None:
    fadm = Fadm(FADM_CONFIG="/nonexistent/fadm.yaml")
    try:
        result = fadm.run("bringup", "sim", "--set", "controller:k1=1")
        assert result.returncode == 2
        assert "configuration error: parameters file not found: /nonexistent/fadm.yaml" in result.stderr
    finally:
        fadm.close()


def test_help_lists_the_graphs_and_options(fadm: Fadm) -> None:
    result = fadm.run("bringup", "--help")
    assert result.returncode == 0
    for text in ("{hil,sim,testbed}", "--set NODE:NAME=VALUE", "--params-file", "--dry-run"):
        assert text in result.stdout
