"""The dxl_driver's bus side (DxlMaster, on the official SDK) against the emulated servos on a pty."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from dynamixel_sdk import GroupSyncRead

from dxl.servo_process import ServoProcess
from fadm_core.config import node_defaults
from fadm_drivers.bus_master import BoardVersionError
from fadm_drivers.dxl_config import DxlDriverConfig
from fadm_drivers.dxl_master import PROBE_INTERVAL_S, WATCHDOG_ADDRESS, DxlCycle, DxlMaster
from fadm_drivers.dxl_servo import MODELS, HardwareError

CELLS = 3


def driver_config(link: Path) -> DxlDriverConfig:
    params = {**node_defaults("dxl_driver"), "port": str(link), "cells": list(range(CELLS))}
    return DxlDriverConfig.from_params(params)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[DxlMaster, ServoProcess]]:
    link = tmp_path / "dxl_bus"
    config = driver_config(link)
    servos = ServoProcess(str(link), config.servos, config.shared.limits, config.model)
    master = DxlMaster(config)
    try:
        yield master, servos
    finally:
        master.close()
        servos.stop()


def run_until(
    master: DxlMaster, steer: float, wheel: float, done: Callable[[DxlCycle], bool], timeout: float = 5.0
) -> DxlCycle:
    """Command (steer, wheel) and cycle until `done(report)` or for `timeout` s: the last report.
    Not a fixed time: the servos' process may be starved of CPU by the rest of the machine."""
    end = time.monotonic() + timeout
    while True:
        master.command(np.full(CELLS, steer), np.full(CELLS, wheel))
        report = master.cycle()
        if done(report) or time.monotonic() > end:
            return report
        time.sleep(0.005)


def run_for(master: DxlMaster, seconds: float, steer: float, wheel: float) -> DxlCycle:
    return run_until(master, steer, wheel, lambda _: False, seconds)


def round_trip(master: DxlMaster) -> None:
    """A ping on the bus: the emulator has then taken every packet sent before it, a sync write
    too, which has no reply, before a control-table peek (over another channel) reads its effect."""
    master.handler.ping(master.port, min(master.ids))


def wheels_at(rate: float) -> Callable[[DxlCycle], bool]:
    return lambda report: bool(np.allclose(report.wheel_rate, rate, atol=0.05))


def test_identify_sets_the_servos_up(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    found = master.identify()
    round_trip(master)
    assert found == {i: MODELS["XL330-M077"].number for i in master.ids}
    assert servos.call("get", 1, "operating_mode") == 4 and servos.call("get", 2, "operating_mode") == 1
    assert servos.call("get", 2, "bus_watchdog") == 10  # 200 ms in 20 ms units
    assert servos.call("get", 2, "return_delay_time") == 0
    assert servos.call("get", 2, "velocity_limit") == math.ceil(20.0 / (0.229 * 2 * math.pi / 60))
    assert_profiles(servos)


def test_a_servo_whose_set_up_was_cut_short_is_set_up_again(rig: tuple[DxlMaster, ServoProcess]) -> None:
    """A status packet lost in the middle of a servo's set-up (it had answered the ping) does not
    leave that servo out until the cycles' probes find it: identify sets it up again."""
    master, servos = rig
    servos.call("corrupt", 0.1)
    master.identify()
    corrupted = servos.call("corrupted")
    servos.call("corrupt", 0.0)
    round_trip(master)
    assert corrupted > 0
    assert all(master.stats[i].link_up for i in master.ids)
    assert [servos.call("get", i, "bus_watchdog") for i in master.ids] == [10] * len(master.ids)


def assert_profiles(servos: ServoProcess) -> None:
    """The servos' own profiles hold the shared limits (60 rad/s^2, 6 rad/s): in the manual's
    units, 214.577 rev/min^2 and 0.229 rpm, rounded down."""
    assert servos.call("get", 2, "profile_acceleration") == math.floor(60.0 / (214.577 * 2 * math.pi / 3600))
    assert servos.call("get", 1, "profile_velocity") == math.floor(6.0 / (0.229 * 2 * math.pi / 60))


def test_commands_move_every_cell_and_states_come_back(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    master.identify()
    report = run_for(master, 1.0, 1.0, 5.0)
    assert np.allclose(report.steer, 1.0, atol=0.01)
    assert np.allclose(report.wheel_rate, 5.0, atol=0.05)
    assert report.answered == tuple(sorted(master.ids))
    assert servos.call("get", 1, "torque_enable") == 1
    turned = report.wheel_angle
    report = run_for(master, 1.3, -2.5, -5.0)  # the shorter way round, across +-pi
    assert np.allclose(report.steer, -2.5, atol=0.01)
    assert np.allclose(report.wheel_angle - turned, -5.0 * 1.3 + 10.0**2 / 60.0 / 2, atol=0.3)  # and the ramp


def test_a_stale_command_stops_the_wheels(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, _ = rig
    master.identify()
    run_for(master, 0.5, 0.0, 5.0)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:  # no new command: stale after command_timeout
        report = master.cycle()
        time.sleep(0.005)
    assert np.allclose(report.wheel_rate, 0.0)


def test_a_silent_servo_goes_down_and_the_others_go_on(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    master.identify()
    servos.call("silent", [4])
    report = run_for(master, 0.5, 0.5, 3.0)
    assert not master.stats[4].link_up and master.stats[4].timeouts >= 3
    assert math.isnan(report.wheel_rate[1]) and report.wheel_rate[[0, 2]] == pytest.approx(3.0, abs=0.05)
    servos.call("silent", [])
    report = run_until(
        master, 0.5, 3.0, lambda r: master.stats[4].link_up and wheels_at(3.0)(r)
    )  # probed again
    assert master.stats[4].link_up and report.wheel_rate[1] == pytest.approx(3.0, abs=0.05)


def test_a_fast_read_short_of_a_silent_servo_is_no_answer_not_a_crash(
    rig: tuple[DxlMaster, ServoProcess],
) -> None:
    """A servo silent in the middle of a Fast Sync Read ends the reply there, a valid packet short
    of the servos after it. The SDK's own parser of it (GroupSyncRead.fastSyncRead) indexes past
    its end; the probe of the watchdogs, due in the first cycle after, reads it with the master's."""
    master, servos = rig
    master.identify()
    servos.call("silent", [master.ids[1]])
    reader = GroupSyncRead(master.port, master.handler, WATCHDOG_ADDRESS, 1)
    for servo_id in master.ids:
        reader.addParam(servo_id)
    with pytest.raises(IndexError):
        reader.fastSyncRead()
    time.sleep(PROBE_INTERVAL_S)  # the probe due, the silent servo's link still up
    report = master.cycle()
    assert master.ids[1] not in report.answered and master.ids[0] in report.answered
    servos.call("silent", [])


def test_identify_asks_again_a_servo_that_misses_its_first_pings(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    servos.call("silent", [3])
    heard_again = threading.Timer(0.15, servos.call, args=("silent", []))
    heard_again.start()
    try:
        found = master.identify()
    finally:
        heard_again.join()
    assert sorted(found) == sorted(master.ids)


def test_an_overload_is_reported_until_clear_reboots_the_servo(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    master.identify()
    run_for(master, 0.2, 0.0, 2.0)
    servos.call("overload", 6)
    report = run_for(master, 0.5, 0.0, 2.0)
    assert master.stats[6].hardware_error == HardwareError.OVERLOAD
    assert report.wheel_rate[2] == pytest.approx(0.0, abs=0.05)  # torque off, the wheel at rest
    assert report.wheel_rate[:2] == pytest.approx(2.0, abs=0.05)
    assert master.clear()
    report = run_for(master, 0.5, 0.0, 2.0)
    assert master.stats[6].hardware_error == 0 and report.wheel_rate[2] == pytest.approx(2.0, abs=0.05)


def test_estop_latches_and_relax_turns_torque_off(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    master.identify()
    run_for(master, 0.3, 0.0, 4.0)
    assert master.estop()
    report = run_for(master, 0.4, 0.0, 4.0)  # ignored while latched
    assert np.allclose(report.wheel_rate, 0.0)
    master.clear()
    assert run_until(master, 0.0, 4.0, wheels_at(4.0)).wheel_rate == pytest.approx(4.0, abs=0.05)
    assert master.relax()
    for _ in range(20):
        master.cycle()
    assert all(servos.call("get", i, "torque_enable") == 0 for i in master.ids)


def test_a_servo_of_another_model_is_refused(tmp_path: Path) -> None:
    link = tmp_path / "dxl_bus"
    config = driver_config(link)
    servos = ServoProcess(str(link), config.servos, config.shared.limits, MODELS["XM430-W210"])
    master = DxlMaster(replace(config))
    try:
        with pytest.raises(BoardVersionError, match="model 1030, not XL330-M077"):
            master.identify()
    finally:
        master.close()
        servos.stop()


def test_a_bus_watchdog_tripped_by_a_stall_is_re_armed(rig: tuple[DxlMaster, ServoProcess]) -> None:
    master, servos = rig
    master.identify()
    run_for(master, 0.3, 0.0, 3.0)
    time.sleep(0.5)  # the host stands still: every servo's watchdog (200 ms) stops it
    assert servos.call("get", 2, "bus_watchdog") == -1
    report = run_until(master, 0.0, 3.0, wheels_at(3.0))  # found by a probe, 0 written, armed again
    assert report.wheel_rate == pytest.approx(3.0, abs=0.05)
    round_trip(master)
    assert servos.call("get", 2, "bus_watchdog") == 10
    assert all(master.stats[i].watchdog_trips >= 1 for i in master.ids)
    assert_profiles(servos)  # which the trip had cleared
