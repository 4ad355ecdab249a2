"""Hardware faults in the closed loop: controller -> serial_driver -> pty -> board_emulator -> sim ->
controller, every executable a process, in wall time, the object heading for the paper's goal.

Each fault strikes while the wheels drive the object back from a disturbance (a teleport to
DISTURBANCE), and each test states what must happen and measures it: how fast the boards' wheels
stop (seen from the emulator, `ground_truth/cell_states`, which needs no driver), that nothing
moves while it should not, what /diagnostics reports, and how the object converges afterwards
(it stays within the controller's goal tolerance, 2 mm and 0.01 rad, for SETTLE_HOLD s). Faults
that do not mask each other share one run; the controller's death is in test_hil_loop.py.

Bounds come from the parameters: what starts a stop (the e-stop's broadcast at once, the boards'
watchdog after `watchdog_ms`) plus the ramp down at `actuator.wheel_accel_max`, plus JITTER and
whatever time the host was measured to stand still (`Rig.frozen`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_srvs.srv import SetBool, Trigger

from fadm_control.experiment import PAPER_GOAL, Pose
from fadm_drivers.bus_master import CONFIRM_WITHIN_S, REOPEN_INTERVAL_S

from .rig import CODEC, DRIVER, JITTER, MOVING, ClosedLoop, N, Rig, stamped_after, stop_time
from harness import RosGraph

pytestmark = pytest.mark.graph

OK = str(DiagnosticStatus.OK[0])
ERROR = str(DiagnosticStatus.ERROR[0])
BOARDS = list(DRIVER.board_ids)
DISTURBANCE: Pose = (0.08, -0.06, 0.3)
"""10 cm and 0.3 rad off the goal: on the way back the wheels peak at 1.8 to 6.2 rad/s (each above
TURNING), and more than MOVING when a fault strikes."""
TURNING = 1.0  # rad/s
HOLD = 1.0  # s a stop is kept before it is lifted, to see that nothing moves meanwhile
WATCHDOG = DRIVER.watchdog_ms / 1000.0  # s


def stopped_by_the_watchdogs(rig: Rig, since: float) -> tuple[float, float, float]:
    """Wait for the boards' watchdogs to stop every wheel after `since` (wall time, s): when they
    stood still (ground truth), the peak rate (rad/s) they stopped from, and the bound that stop
    had to meet: the watchdog, the ramp from that peak, JITTER and any time the host stood still."""
    # Looked for once every watchdog must have tripped: until then a board keeps its last command,
    # and wheels that happened to be at rest at `since` may still spin up under it.
    stopped = rig.wait_stopped(since + WATCHDOG, "the boards' watchdogs stopping every wheel", rig.truth)
    peak = rig.peak_wheel_rate(since, stopped, rig.truth)
    return stopped, peak, WATCHDOG + stop_time(peak) + JITTER + rig.frozen(since, stopped)


def test_estop_a_killed_driver_and_an_unplugged_port_stop_every_wheel_and_the_loop_recovers(
    rosgraph: RosGraph, tmp_path: Path
) -> None:
    outage = 1.0  # s the port stays unplugged
    rig = Rig.single_bus(rosgraph, tmp_path, emulator={"disconnect_for": outage})
    loop = ClosedLoop(rig, DISTURBANCE)
    rig.wait(loop.driving, 20, "the wheels driving the object")

    # E-stop: every wheel ramps down at the acceleration limit at once; the controller keeps
    # asking for motion, and nothing moves until the e-stop is cleared.
    # Confirmed by every board, however loaded the host: the bus process asks again those that
    # have not answered, for up to CONFIRM_WITHIN_S.
    pressed = time.time()
    response = rig.call(SetBool, "/serial_driver/estop", SetBool.Request(data=True), idempotent=True)
    confirmed = time.time()
    assert response.success, response.message
    confirm_bound = CONFIRM_WITHIN_S + JITTER + rig.frozen(pressed, confirmed)
    # The boards latch it at the latest when they confirm it, and only from then must every wheel
    # ramp down: wheels that happened to be at rest when it was pressed may still have spun up
    # under the controller's commands until then.
    stopped = rig.wait_stopped(confirmed, "every wheel stopped by the e-stop", rig.truth)
    peak = rig.peak_wheel_rate(pressed, stopped, rig.truth)
    bound = (confirmed - pressed) + stop_time(peak) + JITTER + rig.frozen(pressed, stopped)
    held = loop.wait_at_rest("the object at rest after the e-stop")
    time.sleep(HOLD)
    released = time.time()
    asked = max(
        float(np.max(np.abs(CODEC.unpack(msg)[3]))) for msg in stamped_after(loop.commands, stopped, released)
    )
    moved = rig.peak_wheel_rate(stopped, released, rig.truth)
    drift = max(abs(a - b) for a, b in zip(loop.pose(), held, strict=True))
    response = rig.call(SetBool, "/serial_driver/estop", SetBool.Request(data=False), idempotent=True)
    assert response.success, response.message
    settled = loop.converge("after the e-stop is cleared")
    print(
        f"e-stop: confirmed {confirmed - pressed:.3f} s after (bound {confirm_bound:.3f} s); "
        f"every wheel stopped {stopped - pressed:.3f} s after, from {peak:.2f} rad/s (bound "
        f"{bound:.3f} s); held {HOLD:g} s: wheels at most {moved} rad/s while {asked:.2f} rad/s asked, "
        f"object moved {drift:.1e}; cleared: {settled}"
    )
    assert confirmed - pressed <= confirm_bound
    assert stopped - pressed <= bound
    assert asked >= MOVING, "the controller kept asking for motion"
    assert moved == 0.0, "a wheel moved while e-stopped"
    assert drift < 1e-6, "the object moved while e-stopped"

    # The driver killed: the boards' watchdogs stop every wheel; a new driver takes over.
    tripped = rig.watchdog_trips(time.time())
    loop.disturb(DISTURBANCE)
    killed = rig.kill("serial_driver")
    stopped, peak, bound = stopped_by_the_watchdogs(rig, killed)
    time.sleep(HOLD)
    restarted = time.time()
    rig.start("serial_driver")
    reporting = rig.wait_reported(restarted, "the new driver reporting every cell", timeout=30)
    moved = rig.peak_wheel_rate(stopped, restarted, rig.truth)
    trips = rig.watchdog_trips(reporting)
    settled = loop.converge("after the driver's restart")
    print(
        f"driver killed: every wheel stopped {stopped - killed:.3f} s after, from {peak:.2f} rad/s "
        f"(bound {bound:.3f} s), watchdog trips {tripped} -> {trips}; the new driver reporting "
        f"{reporting - restarted:.2f} s after its start: {settled}"
    )
    assert stopped - killed <= bound
    assert moved == 0.0, "a wheel moved while no driver was there"
    # At least once: the kill of the driver's process group (node and bus process) left the boards
    # to their watchdogs.
    assert all(trips[b] > tripped[b] for b in BOARDS), "every board's watchdog tripped"

    # The port unplugged for `outage` s: the watchdogs stop every wheel again, the driver reopens it.
    tripped = rig.watchdog_trips(time.time())
    loop.disturb(DISTURBANCE)
    unplugged = time.time()
    response = rig.call(Trigger, "/board_emulator/disconnect", Trigger.Request(), idempotent=False)
    assert response.success, response.message
    gone = time.time()
    stopped, peak, bound = stopped_by_the_watchdogs(rig, unplugged)
    back = unplugged + outage  # the port is back no earlier than this
    reconnected = rig.wait_reported(back, "the driver reading every board again")
    reconnect_bound = REOPEN_INTERVAL_S + JITTER + rig.frozen(back, reconnected)
    while_away = stamped_after(rig.states, gone + 0.1, back)
    moved = rig.peak_wheel_rate(stopped, back, rig.truth)
    trips = rig.watchdog_trips(reconnected)
    settled = loop.converge("after the port came back")
    print(
        f"port unplugged: every wheel stopped {stopped - unplugged:.3f} s after, from {peak:.2f} rad/s "
        f"(bound {bound:.3f} s), watchdog trips {tripped} -> {trips}; every board read again "
        f"{reconnected - back:.2f} s after the port came back at the earliest (bound "
        f"{reconnect_bound:.2f} s): {settled}"
    )
    assert stopped - unplugged <= bound
    assert not while_away, "cell_states while the port was away"
    assert moved == 0.0, "a wheel moved while the port was away"
    assert reconnected - back <= reconnect_bound
    assert all(trips[b] > tripped[b] for b in BOARDS), "every board's watchdog tripped"
    output = rosgraph.graph.nodes["serial_driver"].output()
    assert "lost: reopening it" in output and "reopened" in output


def board_counters(rig: Rig, since: float) -> dict[int, dict[str, int]]:
    """Every board's counters in the driver's diagnostics stamped after `since`."""
    counters = ("replies_ok", "timeouts", "crc_errors", "protocol_errors", "downlink_errors", "refusals")
    statuses = {board: rig.next_status(f"serial_driver: board {board}", since) for board in BOARDS}
    return {board: {key: int(status[key]) for key in counters} for board, status in statuses.items()}


def injected(rig: Rig, since: float) -> dict[str, int]:
    """What the emulator's fault injection has done, from its diagnostics stamped after `since`."""
    status = rig.next_status("board_emulator", since)
    return {key: int(status[key]) for key in ("replies_dropped", "replies_corrupted", "requests_corrupted")}


def test_a_noisy_bus_both_ways_and_a_silent_board_are_reported_and_the_object_still_converges(
    rosgraph: RosGraph, tmp_path: Path
) -> None:
    noise = 0.01  # of the frames with 1 to 3 bits flipped, in each direction
    rig = Rig.single_bus(rosgraph, tmp_path)
    loop = ClosedLoop(rig, PAPER_GOAL)

    # Noise switched on while running: corrupted frames are dropped and counted, the retries make
    # up for them, and the object converges as on a clean bus.
    clean = time.time()
    before, tripped = board_counters(rig, clean), rig.watchdog_trips(clean)
    rig.set_double("board_emulator", "request_corrupt_fraction", noise)
    rig.set_double("board_emulator", "corrupt_fraction", noise)
    loop.disturb(DISTURBANCE)
    settled = loop.converge("on a noisy bus")
    rig.set_double("board_emulator", "request_corrupt_fraction", 0.0)
    rig.set_double("board_emulator", "corrupt_fraction", 0.0)
    quiet = time.time()
    after, faults = board_counters(rig, quiet), injected(rig, quiet)
    rig.assert_watchdog_trips(tripped, {}, clean, quiet)  # the retries kept every board fed
    counted = {b: {key: after[b][key] - before[b][key] for key in after[b]} for b in BOARDS}
    total = {key: sum(counted[b][key] for b in BOARDS) for key in counted[BOARDS[0]]}
    downlink = [counted[b]["downlink_errors"] for b in BOARDS]
    print(
        f"noisy bus: {settled}; injected {faults}; counted by the driver {total}, "
        f"corrupted requests reported per board {downlink}"
    )
    replies_corrupted, requests_corrupted = faults["replies_corrupted"], faults["requests_corrupted"]
    assert replies_corrupted / total["replies_ok"] == pytest.approx(noise, rel=0.5)
    # Every corrupted reply is dropped and counted; a flipped delimiter may merge two into one bad
    # frame or leave the last unfinished, a flipped bit may also split one in two.
    assert 0.9 * replies_corrupted <= total["crc_errors"] <= 2 * replies_corrupted
    # A corrupted request is heard by every board, which reports it in its next reply (once, if two
    # came first; not at all if that reply is lost).
    assert requests_corrupted >= 1 and all(1 <= n <= requests_corrupted for n in downlink)
    assert total["protocol_errors"] == 0 and total["refusals"] == 0, "nothing corrupted was taken as valid"

    # Board 5, the centre cell's, cut off the bus: reported, the others go on; its own watchdog
    # stops its wheel, the sim takes that cell as stopped, and the object still converges.
    silent_board, silent_cell = 5, 4
    tripped = rig.watchdog_trips(time.time())
    cut = time.time()
    rig.set_integer_array("board_emulator", "silent_boards", [silent_board])
    loop.disturb(DISTURBANCE)
    driving = time.time()
    settled_silent = loop.converge(f"with board {silent_board} silent")
    converged = time.time()
    statuses = {b: rig.next_status(f"serial_driver: board {b}", converged) for b in BOARDS}
    trips = rig.assert_watchdog_trips(tripped, {silent_board: 1}, cut, converged)
    reported = rig.reported(since=driving)
    peaks = [rig.peak_wheel_rate(driving, converged, rig.truth, cells=k) for k in range(N)]
    print(
        f"board {silent_board} silent: {settled_silent} (on the noisy bus, every board there: "
        f"{settled.seconds:.2f} s); wheel peaks {np.round(peaks, 2).tolist()} rad/s; "
        f"watchdog trips {tripped} -> {trips}; its status {statuses[silent_board]['message']!r}"
    )
    silent = statuses[silent_board]
    assert (silent["level"], silent["message"]) == (ERROR, "link down: no reply")
    # The others OK: at once, or within seconds where the host stalled them past a reply timeout.
    for board in BOARDS:
        if board != silent_board and statuses[board]["level"] != OK:
            print(f"board {board} at convergence: {statuses[board]['message']!r}")
            name = f"serial_driver: board {board}"
            rig.wait_status(name, lambda s: s["level"] == OK, f"{name} OK again", 5, converged)
    assert reported.tolist() == [k != silent_cell for k in range(N)], "cell_states of the others only"
    assert rig.peak_wheel_rate(cut + WATCHDOG + JITTER, converged, rig.truth, cells=silent_cell) == 0.0
    assert min(p for k, p in enumerate(peaks) if k != silent_cell) >= TURNING, "every other wheel driven"

    rig.set_integer_array("board_emulator", "silent_boards", [])
    back = time.time()
    rig.wait_reported(back, f"board {silent_board} reported again")
    rig.wait_status(f"serial_driver: board {silent_board}", lambda s: s["level"] == OK, "back up", since=back)
