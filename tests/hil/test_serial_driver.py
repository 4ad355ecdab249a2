"""The built `serial_driver` against the built `board_emulator` over a real pty, both as processes:
commands reach the boards only in a safe form, a silent board and a vanished port are survived,
the e-stop latches until cleared, the lifecycle transitions do what they say, and a board of
another protocol version or a bad parameter is refused."""

from __future__ import annotations

import itertools
import math
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import ParameterType, ParameterValue
from std_srvs.srv import SetBool, Trigger

from fadm_control.hil import RenamedNodeSpec
from fadm_core.config import default_config_path
from fadm_core.graph import NodeSpec
from fadm_core.messages import stamp_to_seconds
from fadm_drivers.board import EmulatedBus
from fadm_drivers.protocol import Flags
from fadm_drivers.pty_bus import PtyBoardEmulator

from .rig import DRIVER, JITTER, LIMITS, N, Rig, stamped_after, stop_time
from harness import RosGraph

pytestmark = pytest.mark.graph

OK = str(DiagnosticStatus.OK[0])
WARN = str(DiagnosticStatus.WARN[0])
ERROR = str(DiagnosticStatus.ERROR[0])
BOARDS = list(range(1, N + 1))


def test_commands_reach_the_boards_clamped_and_made_safe(rosgraph: RosGraph, tmp_path: Path) -> None:
    # Lossy wire: some replies dropped, some corrupted; the retries hide it, the counters show it.
    rig = Rig.single_bus(rosgraph, tmp_path, emulator={"drop_fraction": 0.03, "corrupt_fraction": 0.03})
    started = time.time()
    rig.drive_until(
        0.5,
        5.0,
        lambda: rig.wheels_at(5.0) and bool(np.allclose(rig.latest()[0], 0.5, atol=1e-3)),
        "every wheel at 5 rad/s, steering at 0.5 rad",
    )
    rig.drive_until(0.5, 100.0, lambda: rig.wheels_at(LIMITS.wheel_rate_max), "clamped wheels")
    rig.drive_for(0.3, 0.5, 100.0)
    assert np.nanmax(np.abs(rig.latest()[1])) <= LIMITS.wheel_rate_max + 1e-3

    # NaN steering and an infinite rate for cell 0: its wheel stops, its steering stays; the rest go on.
    steer, wheel = np.full(N, 0.5), np.full(N, 3.0)
    steer[0], wheel[0] = math.nan, math.inf
    rig.drive_until(
        steer,
        wheel,
        lambda: rig.latest()[1][0] == 0.0 and rig.wheels_at(np.r_[0.0, np.full(N - 1, 3.0)]),
        "cell 0 stopped, the others at 3 rad/s",
    )
    assert rig.latest()[0][0] == pytest.approx(0.5, abs=1e-3)
    rig.wait_status(
        "serial_driver", lambda s: int(s["rejected_commands"]) > 0, "the rejected commands counted"
    )

    # No more commands: stale after command_timeout, every wheel stops, the steering holds.
    quiet = time.time()
    rig.wait(lambda: rig.stopped_at(quiet) is not None, 5, "every wheel stopped once the commands went stale")
    stopped = rig.stopped_at(quiet)
    assert stopped is not None and stopped - quiet <= DRIVER.command_timeout + stop_time(3.0) + JITTER
    np.testing.assert_allclose(rig.latest()[0], 0.5, atol=1e-3)

    def counted(key: str) -> int:
        return sum(int((rig.status(f"serial_driver: board {b}") or {}).get(key, "0")) for b in BOARDS)

    rig.wait(
        lambda: counted("timeouts") > 0 and counted("crc_errors") > 0, 5, "lost and corrupted replies counted"
    )
    for board in BOARDS:
        name = f"serial_driver: board {board}"
        rig.wait_status(name, lambda s: s["link"] == "up" and s["level"] == OK, f"board {board} healthy")
    # The driver fed every board throughout: no watchdog trip, unless the host itself stood still.
    rig.assert_watchdog_trips(dict.fromkeys(BOARDS, 0), {}, started, time.time())
    link = tmp_path / "bus"
    assert os.path.islink(link)
    assert rosgraph.graph.stop() == {"serial_driver": 0, "board_emulator": 0}
    assert not os.path.lexists(link), "the emulator removes its link when it ends"


def test_a_silent_board_is_reported_and_the_others_keep_working(rosgraph: RosGraph, tmp_path: Path) -> None:
    rig = Rig.single_bus(rosgraph, tmp_path)
    rig.drive_until(0.2, 3.0, lambda: rig.wheels_at(3.0), "every wheel at 3 rad/s")
    rig.set_integer_array("board_emulator", "silent_boards", [5])

    def board_5_down() -> bool:
        status = rig.status("serial_driver: board 5")
        return status is not None and status["link"] == "down" and status["level"] == ERROR

    rig.drive_until(0.2, 3.0, board_5_down, "board 5 reported down in /diagnostics")
    others = np.ones(N, dtype=bool)
    others[4] = False
    # States stamped from now on, however late a busy host delivers them: every cell but 5.
    since = time.time()
    rig.drive_until(0.2, 3.0, lambda: bool(rig.reported(since=since)[others].all()), "the others reported")
    rig.drive_for(0.5, 0.2, 3.0)
    np.testing.assert_array_equal(rig.reported(since=since), others)
    np.testing.assert_allclose(rig.latest()[1][others], 3.0, atol=1e-3)
    status = rig.status("serial_driver")
    assert status is not None and status["level"] == OK, "the driver itself goes on"

    rig.set_integer_array("board_emulator", "silent_boards", [])
    rig.drive_until(
        0.2,
        3.0,
        lambda: bool(rig.reported(since=time.time() - 0.1)[4]) and rig.wheels_at(3.0),
        "board 5 back, set up again and driven",
    )
    rig.wait_status(
        "serial_driver: board 5",
        lambda s: s["link"] == "up" and int(s["watchdog_trips"]) >= 1,
        "board 5 up again, its watchdog trip (nobody commanded it meanwhile) counted",
    )
    ok, reason = rig.set_parameter(
        "board_emulator", "link", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="/tmp/x")
    )
    # Read-only in its descriptor: rclpy refuses it before the node's own check.
    assert not ok and "read-only" in reason


def test_the_port_vanishing_and_coming_back_is_survived(rosgraph: RosGraph, tmp_path: Path) -> None:
    outage = 2.0
    rig = Rig.single_bus(rosgraph, tmp_path, emulator={"disconnect_for": outage})
    rig.drive_until(0.0, 2.0, lambda: rig.wheels_at(2.0), "every wheel at 2 rad/s")
    asked = time.time()
    response = rig.call(Trigger, "/board_emulator/disconnect", Trigger.Request(), idempotent=False)
    assert response.success, response.message
    rig.drive_until(
        0.0,
        2.0,
        lambda: (rig.status("serial_driver") or {}).get("message") == "port lost: reopening it",
        "the driver reporting the port lost",
    )
    # States from before the loss, stamped up to then, do not count as boards back.
    lost = time.time()
    rig.drive_until(
        0.0,
        2.0,
        lambda: bool(rig.reported(since=max(lost, time.time() - 0.1)).all()) and rig.wheels_at(2.0),
        "every board back and driven again",
    )
    # No states while the port was away: the driver's longest silence since the disconnect was
    # asked for (its answer may come late on a busy machine) lasts the outage.
    stamps = [asked] + [stamp_to_seconds(m.header.stamp) for m in stamped_after(rig.states, asked)]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert max(gaps) >= outage - 0.1, (
        f"states while the port was away: {len(stamps) - 1} stamped after the disconnect was asked, "
        f"at {[round(s - asked, 3) for s in stamps[1:6]]} ... {[round(s - asked, 3) for s in stamps[-5:]]} s"
    )
    # Meanwhile the boards were on their own: their watchdogs stopped them.
    rig.wait_status(
        "serial_driver: board 1", lambda s: int(s["watchdog_trips"]) >= 1, "the watchdog trip seen"
    )
    assert rosgraph.graph.nodes["serial_driver"].process.poll() is None
    assert "reopened" in rosgraph.graph.output()


def test_estop_stops_everything_until_it_is_cleared(rosgraph: RosGraph, tmp_path: Path) -> None:
    rig = Rig.single_bus(rosgraph, tmp_path)
    rig.drive_until(0.3, 4.0, lambda: rig.wheels_at(4.0), "every wheel at 4 rad/s")
    pressed = time.time()
    response = rig.call(SetBool, "/serial_driver/estop", SetBool.Request(data=True), idempotent=True)
    assert response.success, response.message
    rig.drive_until(
        0.3, 4.0, lambda: rig.stopped_at(pressed) is not None, "every wheel stopped by the e-stop"
    )
    stopped = rig.stopped_at(pressed)
    assert stopped is not None and stopped - pressed <= stop_time(4.0) + JITTER
    rig.drive_for(0.5, 0.3, 4.0)
    assert rig.wheels_at(0.0), "commands must not move an e-stopped table"
    for board in BOARDS:
        rig.wait_status(
            f"serial_driver: board {board}", lambda s: "ESTOP" in s["flags"], f"board {board} e-stopped"
        )
    rig.wait_status(
        "serial_driver", lambda s: s["estop"] == "True" and s["level"] == WARN, "the driver latched"
    )

    response = rig.call(SetBool, "/serial_driver/estop", SetBool.Request(data=False), idempotent=True)
    assert response.success, response.message
    rig.drive_until(0.3, 4.0, lambda: rig.wheels_at(4.0), "motion resumed once cleared")


def _change_state(rig: Rig, node: str, transition: int) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition))
    return bool(rig.call(ChangeState, f"/{node}/change_state", request, idempotent=False).success)


def test_lifecycle_of_a_renamed_driver_configured_by_its_own_file_section(
    rosgraph: RosGraph, tmp_path: Path
) -> None:
    link = str(tmp_path / "bus")
    params = yaml.safe_load(default_config_path().read_text())
    params["serial_driver_a"] = {"ros__parameters": {"port": link, "autostart": False}}
    params_file = tmp_path / "fadm.yaml"
    params_file.write_text(yaml.safe_dump(params))
    emulator = NodeSpec("fadm_drivers", "board_emulator", {"link": link})
    driver = RenamedNodeSpec("fadm_drivers", "serial_driver", params_file=params_file, name="serial_driver_a")
    rig = Rig(rosgraph, [emulator, driver], wait_for_states=False)
    rig.wait_status("serial_driver_a", lambda s: s["state"] == "unconfigured", "an unconfigured driver")
    assert len(rig.states) == 0

    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_CONFIGURE)
    rig.wait(lambda: bool(rig.reported().all()), 10, "an inactive driver publishing cell_states")
    rosgraph.wait_for_subscribers(rig.commands)
    rig.drive_for(0.5, 0.3, 4.0)
    assert rig.wheels_at(0.0), "inactive: commands are not forwarded"

    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_ACTIVATE)
    rig.drive_until(0.3, 4.0, lambda: rig.wheels_at(4.0), "active: wheels at 4 rad/s")
    deactivated = time.time()
    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_DEACTIVATE)
    rig.drive_until(0.3, 4.0, lambda: rig.stopped_at(deactivated) is not None, "deactivated: wheels stopped")
    stopped = rig.stopped_at(deactivated)
    assert stopped is not None and stopped - deactivated <= stop_time(4.0) + JITTER
    np.testing.assert_allclose(rig.latest()[0], 0.3, atol=1e-3, err_msg="steering held")
    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_ACTIVATE)
    rig.drive_until(0.3, 4.0, lambda: rig.wheels_at(4.0), "activated again: wheels at 4 rad/s")

    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_DEACTIVATE)
    assert _change_state(rig, "serial_driver_a", Transition.TRANSITION_CLEANUP)
    closed = time.time()
    time.sleep(0.5)
    assert not rig.reported(since=closed + 0.1).any(), "cleaned up: port closed, no states"
    rig.wait_status("serial_driver_a", lambda s: s["state"] == "unconfigured", "unconfigured again")


class BoardsHere:
    """The boards in this process, so that a test sees their wheels directly and at once, and a
    serial_driver process driving every wheel at 4 rad/s."""

    RATE = 4.0  # rad/s

    def __init__(self, rosgraph: RosGraph, emulator: PtyBoardEmulator, bus: EmulatedBus) -> None:
        self.emulator, self.bus = emulator, bus
        self.rig = Rig(rosgraph, [NodeSpec("fadm_drivers", "serial_driver", {"port": str(emulator.link)})])
        self.drive()

    def drive(self) -> None:
        self.rig.drive_until(0.0, self.RATE, lambda: self.rig.wheels_at(self.RATE), "every wheel at 4 rad/s")

    def wheels(self) -> np.ndarray:
        with self.emulator.lock:
            return self.bus.actuators.wheel_rate.copy()

    def stopped_after(self, since: float) -> float:
        """s from `since` (time.monotonic()) until every wheel is at rest (5 s at most)."""
        while np.any(self.wheels() != 0.0) and time.monotonic() - since < 5.0:
            time.sleep(0.002)
        return time.monotonic() - since

    def at_rest(self) -> tuple[bool, dict[int, int]]:
        """Whether every wheel is at rest, and every board's watchdog trips, read at one moment."""
        with self.emulator.lock:
            at_rest = not np.any(self.bus.actuators.wheel_rate != 0.0)
            return at_rest, {b: board.watchdog_trips for b, board in self.bus.boards.items()}

    def boards(self) -> dict[int, tuple[int, Flags]]:
        """Every board's watchdog trip count and flags."""
        with self.emulator.lock:
            return {b: (board.watchdog_trips, board.flags) for b, board in self.bus.boards.items()}


@pytest.fixture
def boards_here(rosgraph: RosGraph, tmp_path: Path) -> Iterator[BoardsHere]:
    bus = EmulatedBus(BOARDS, LIMITS)
    with PtyBoardEmulator(tmp_path / "bus", bus) as emulator:
        yield BoardsHere(rosgraph, emulator, bus)


def test_a_killed_driver_leaves_the_boards_to_their_watchdog(
    rosgraph: RosGraph, boards_here: BoardsHere
) -> None:
    killed = time.monotonic()
    driver = rosgraph.graph.nodes["serial_driver"]
    driver.signal(signal.SIGKILL)  # its process group: no stop command, no port closed, just gone
    driver.process.wait(timeout=10)
    stopped = boards_here.stopped_after(killed)
    assert np.all(boards_here.wheels() == 0.0)
    # The last command was at most one command period old; the rest is the watchdog and the ramp.
    assert stopped <= DRIVER.watchdog_ms / 1000.0 + stop_time(BoardsHere.RATE) + JITTER, (
        f"stopped after {stopped:.3f} s"
    )
    assert all(Flags.WATCHDOG in flags for _, flags in boards_here.boards().values())


def bus_process_of(pid: int) -> int:
    """The pid of the bus process (fadm_drivers.bus_process) of the driver process `pid`."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    assert len(children) == 1, f"the driver's children: {children}"
    return int(children[0])


def gone(pid: int) -> bool:
    """Whether process `pid` has exited (a zombie nobody reaped counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_a_driver_that_stands_still_leaves_its_boards_fed(
    rosgraph: RosGraph, boards_here: BoardsHere
) -> None:
    """The driver's process frozen for a second, as a long stall in rclpy or DDS would: its bus
    process cycles on, stops every wheel once the last command is `command_timeout` old and feeds
    the boards stop commands, so that no watchdog trips. Thawed, the driver drives again."""
    driver = rosgraph.graph.nodes["serial_driver"].process.pid
    os.kill(driver, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        stopped = boards_here.stopped_after(frozen)
        time.sleep(max(0.0, 1.0 - stopped))
        boards = boards_here.boards()
    finally:
        os.kill(driver, signal.SIGCONT)
    assert np.all(boards_here.wheels() == 0.0)
    assert stopped <= DRIVER.command_timeout + stop_time(BoardsHere.RATE) + JITTER, (
        f"stopped after {stopped:.3f} s"
    )
    assert {b: trips for b, (trips, _) in boards.items()} == dict.fromkeys(BOARDS, 0), "every board fed"
    assert not any(Flags.WATCHDOG in flags for _, flags in boards.values())
    boards_here.drive()


def test_a_driver_killed_alone_leaves_its_bus_process_to_stop_the_wheels(
    rosgraph: RosGraph, boards_here: BoardsHere
) -> None:
    """Only the driver's own process killed (its bus process spared, unlike a kill of the
    process group): the bus process finds the node gone, commands every wheel to stop at once
    and exits. No watchdog had to trip."""
    driver = rosgraph.graph.nodes.pop("serial_driver").process
    child = bus_process_of(driver.pid)
    killed = time.monotonic()
    driver.kill()
    # The trips when the wheels are first seen at rest: boards left unfed trip later anyway.
    exited = stopped = math.inf
    trips: dict[int, int] = {}
    while math.inf in (exited, stopped) and time.monotonic() - killed < 5.0:
        since = time.monotonic() - killed
        if exited == math.inf and gone(child):
            exited = since
        if stopped == math.inf:
            at_rest, trips = boards_here.at_rest()
            stopped = since if at_rest else stopped
        time.sleep(0.002)
    driver.wait(timeout=10)
    assert gone(child), "the bus process exited"
    assert np.all(boards_here.wheels() == 0.0)
    assert stopped <= stop_time(BoardsHere.RATE) + JITTER, f"stopped after {stopped:.3f} s"
    # Exited once it had sent the stop: the wheels then ramp down on the boards. What stops them
    # is that command (checked above, and with the trips below), not the exit, so the exit (the
    # port closed, the interpreter's shutdown) is given two seconds: on a machine with more
    # runnable processes than cores it came past one. A bus process that stayed on fails here.
    assert exited <= 2.0, f"the bus process exited {exited:.3f} s after the driver"
    assert trips == dict.fromkeys(BOARDS, 0), "stopped by command, not by the watchdogs"


def test_a_driver_started_before_its_port_exists_takes_it_when_it_comes(
    rosgraph: RosGraph, tmp_path: Path
) -> None:
    """Started before the adapter is plugged in: unconfigured, saying why, and no bus process
    started for nothing; once the port appears, autostart configures and drives."""
    link = tmp_path / "bus"
    rig = Rig(
        rosgraph, [NodeSpec("fadm_drivers", "serial_driver", {"port": str(link)})], wait_for_states=False
    )
    status = rig.wait_status(
        "serial_driver", lambda s: s["state"] == "unconfigured", "unconfigured while the port is missing"
    )
    assert "no such serial port" in status["message"], status["message"]
    driver = rosgraph.graph.nodes["serial_driver"].process.pid
    assert not Path(f"/proc/{driver}/task/{driver}/children").read_text().split(), "no bus process"
    with PtyBoardEmulator(link, EmulatedBus(BOARDS, LIMITS)):
        rig.drive_until(0.0, 2.0, lambda: rig.wheels_at(2.0), "every wheel at 2 rad/s once the port is there")
        bus_process_of(driver)


def test_a_board_of_another_protocol_version_fails_configure(rosgraph: RosGraph, tmp_path: Path) -> None:
    link = tmp_path / "bus"
    with PtyBoardEmulator(link, EmulatedBus(BOARDS, LIMITS, versions={3: 2})):
        rig = Rig(
            rosgraph, [NodeSpec("fadm_drivers", "serial_driver", {"port": str(link)})], wait_for_states=False
        )
        rig.wait_status(
            "serial_driver",
            lambda s: "board 3 speaks protocol version 2" in s["message"],
            "the refusal in /diagnostics",
        )
        assert not _change_state(rig, "serial_driver", Transition.TRANSITION_CONFIGURE)
        assert len(rig.states) == 0
        assert rosgraph.graph.stop() == {"serial_driver": 0}
    assert "configure failed" in rosgraph.graph.output()


def test_bad_parameters_end_the_driver_with_status_2(rosgraph: RosGraph) -> None:
    node = rosgraph.start("fadm_drivers", "serial_driver", cells=[0, 1], board_ids=[1])
    node.process.wait(timeout=30)
    assert rosgraph.graph.stop() == {"serial_driver": 2}
    assert "configuration error" in node.output() and "'board_ids'" in node.output()
