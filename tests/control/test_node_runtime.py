"""`node_runtime.run`, the process around every node: its executor, the frozen collector, a
command line rcl cannot parse, and the end on a signal of a node held where signals go unheard.
Each case runs in a process of its own (run() owns rclpy's context and the signal handlers),
with DDS discovery off: it talks to no other test's graph."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from fadm_core.node_runtime import SHUTDOWN_GRACE

# A node that reports what run() set up, from the loop that run() hands a node owning time, and
# then ends the process as a signal would; and whether rclpy's signal handlers were uninstalled.
REPORTER = textwrap.dedent(
    """
    import gc
    import sys

    import rclpy
    from rclpy.node import Node

    from fadm_core.node_runtime import run


    class Reporter(Node):
        def __init__(self):
            super().__init__("run_reporter")

        def loop(self, executor, stop):
            print("executor", type(executor).__name__)
            print("frozen objects", gc.get_freeze_count())
            stop.set()


    uninstall = rclpy.uninstall_signal_handlers


    def reported_uninstall():
        print("signal handlers uninstalled", flush=True)
        uninstall()


    rclpy.uninstall_signal_handlers = reported_uninstall
    sys.exit(run(Reporter, sys.argv))
    """
)


def run_reporter(*args: str) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}
    return subprocess.run(
        [sys.executable, "-c", REPORTER, *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )


def test_every_node_spins_in_an_events_executor_with_its_start_up_objects_frozen() -> None:
    result = run_reporter()
    assert result.returncode == 0, result.stderr
    lines = dict(line.rsplit(" ", 1) for line in result.stdout.splitlines())
    assert lines["executor"] == "EventsExecutor"
    # gc.freeze() moved what was built before the spin out of the collector's generations.
    assert int(lines["frozen objects"]) > 1000


def test_rclpy_is_shut_down_without_uninstalling_signal_handlers() -> None:
    # rclpy's uninstall reads the handler in place by putting the default action back for a
    # moment: a second SIGINT then (`ros2 launch` forwards a Ctrl-C) killed a node mid-exit.
    result = run_reporter()
    assert result.returncode == 0, result.stderr
    assert "executor EventsExecutor" in result.stdout  # the node ran, then rclpy was shut down
    assert "signal handlers uninstalled" not in result.stdout


def test_a_command_line_rcl_cannot_parse_is_a_configuration_error() -> None:
    result = run_reporter("--ros-args", "-p", "no_value_given")
    assert result.returncode == 2, result.stdout + result.stderr
    assert "configuration error: failed to initialize rcl" in result.stderr
    assert "Traceback" not in result.stderr


# A signal that lands while the main thread holds the stop event's lock (inside its set or wait),
# as a second signal does when it comes during the first one's handler.
SIGNAL_INSIDE_THE_LOCK = textwrap.dedent(
    """
    import os
    import signal

    from fadm_core.stop_signals import stop_on_signals

    stop = stop_on_signals((signal.SIGUSR2,))
    with stop._cond:
        os.kill(os.getpid(), signal.SIGUSR2)
        for _ in range(100):  # bytecodes, between which the handler runs
            pass
    print("set", stop.is_set(), flush=True)
    """
)


def test_a_signal_landing_inside_the_stop_event_s_own_lock_still_sets_it() -> None:
    # With threading.Event's lock, the handler waited for ever for the lock its own thread held.
    result = subprocess.run(
        [sys.executable, "-c", SIGNAL_INSIDE_THE_LOCK],
        check=False,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "set True"


# A node whose loop waits on the stop event again and again, which has a last stop to send.
STORMED = textwrap.dedent(
    """
    import sys
    import time

    from rclpy.node import Node

    from fadm_core.node_runtime import run


    class Stormed(Node):
        def __init__(self):
            super().__init__("run_stormed")

        def loop(self, executor, stop):
            print("ready", flush=True)
            while not stop.wait(0.0005):
                pass

        def on_shutdown(self):
            time.sleep(1.0)  # under the storm still: every signal runs the handler again
            print("last stop sent", flush=True)


    sys.exit(run(Stormed, sys.argv))
    """
)


@pytest.mark.parametrize("attempt", [1, 2])
def test_a_node_under_a_storm_of_sigints_still_sends_its_last_stop_and_exits_0(attempt: int) -> None:
    # A SIGINT every 0.1 ms until it is gone: handlers land inside handlers and inside the waits.
    env = os.environ | {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}
    process = subprocess.Popen(
        [sys.executable, "-c", STORMED], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert process.stdout is not None
        assert process.stdout.readline() == "ready\n"
        deadline = time.monotonic() + 30.0
        while process.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(ProcessLookupError):
                process.send_signal(signal.SIGINT)
            time.sleep(0.0001)
        stdout, stderr = process.communicate(timeout=10)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 0, stderr
    assert "last stop sent" in stdout and "Traceback" not in stderr, stderr


# A node held for good in a call that takes no notice of signals: in its teardown, after its safe
# stop (HELD=destroy), or in its loop, before it (HELD=loop); one that drives something
# (DRIVES=yes) has an on_shutdown to send its last stop.
HELD = textwrap.dedent(
    """
    import os
    import sys
    import threading

    from rclpy.node import Node

    from fadm_core.node_runtime import run


    class Held(Node):
        def __init__(self):
            super().__init__("run_held")

        def loop(self, executor, stop):
            print("ready", flush=True)
            if os.environ["HELD"] == "loop":
                threading.Event().wait()
            stop.wait()

        def destroy_node(self):
            threading.Event().wait()


    class Driving(Held):
        def on_shutdown(self):
            print("last stop sent", flush=True)


    sys.exit(run(Driving if os.environ["DRIVES"] == "yes" else Held, sys.argv))
    """
)


def end_held(where: str, drives: bool = True) -> subprocess.CompletedProcess[str]:
    """Start a node held `where`, send it SIGINT once it runs; its exit status and output."""
    env = os.environ | {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF",
        "HELD": where,
        "DRIVES": "yes" if drives else "no",
    }
    process = subprocess.Popen(
        [sys.executable, "-c", HELD], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        assert process.stdout is not None
        assert process.stdout.readline() == "ready\n"
        process.send_signal(signal.SIGINT)
        try:
            stdout, stderr = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGUSR1)  # its threads' stacks, from faulthandler
            time.sleep(1.0)
            process.kill()
            stdout, stderr = process.communicate()
            pytest.fail(f"still running 60 s after its SIGINT; its output:\n{stdout}\n{stderr}")
    finally:
        process.kill()
        process.wait()
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def test_a_node_held_in_its_teardown_after_stopping_safely_still_ends_on_ctrl_c_with_status_0() -> None:
    result = end_held("destroy")
    assert result.returncode == 0, result.stderr
    assert f"still running {SHUTDOWN_GRACE:g} s after the signal, after stopping safely" in result.stderr
    assert "in destroy_node" in result.stderr  # the stacks say where it was held


def test_a_node_held_before_stopping_safely_ends_on_ctrl_c_with_status_1() -> None:
    result = end_held("loop")
    assert result.returncode == 1, result.stderr
    assert "BEFORE stopping safely" in result.stderr
    assert "in loop" in result.stderr
    assert "last stop sent" not in result.stdout


def test_a_held_node_that_drives_nothing_ends_on_ctrl_c_with_status_0() -> None:
    result = end_held("loop", drives=False)
    assert result.returncode == 0, result.stderr
    assert "after stopping safely" in result.stderr and "in loop" in result.stderr
