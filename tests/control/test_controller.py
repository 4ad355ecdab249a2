"""The controller's decisions: when it moves, when it stops, which goal it keeps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fadm_control.controller import Controller, CycleMonitor
from fadm_core.config import ControllerConfig, node_defaults
from fadm_core.law import Gains, cell_velocities

CONFIG = ControllerConfig.from_params(node_defaults("controller"))


def controller() -> Controller:
    return Controller(CONFIG)


def test_no_pose_means_stopped() -> None:
    decision = controller().update(0.0)
    assert not decision.tracking
    assert "no pose" in decision.reason
    assert np.all(decision.commands.wheel_rate == 0.0)


def test_without_goal_it_holds_the_object_where_it_is() -> None:
    c = controller()
    c.set_pose((0.1, 0.2, 0.3), stamp=1.0, now=1.0)
    c.set_pose((0.12, 0.2, 0.3), stamp=1.02, now=1.02)
    decision = c.update(1.02)
    assert decision.tracking and "holding" in decision.reason
    assert c.goal == (0.1, 0.2, 0.3)
    assert not decision.goal_reached
    assert np.any(decision.commands.wheel_rate != 0.0)


def test_tracks_the_law_towards_the_goal() -> None:
    c = controller()
    assert c.set_goal((0.0, 0.0, 0.0)) is None
    c.set_pose((0.4, -0.4, 2.6), stamp=5.0, now=5.0)
    decision = c.update(5.01)
    layout = CONFIG.shared.layout
    vx, vy = cell_velocities(
        layout.x, layout.y, (0.4, -0.4, 2.6), (0, 0, 0), Gains(0.6, 0.6, 0.6), CONFIG.law
    )
    rim = decision.commands.wheel_rate * CONFIG.shared.wheel_radius
    s = decision.commands.scale
    np.testing.assert_allclose(rim * np.cos(decision.commands.steer_angle), s * vx, atol=1e-12)
    np.testing.assert_allclose(rim * np.sin(decision.commands.steer_angle), s * vy, atol=1e-12)
    assert decision.error == pytest.approx((0.4, -0.4, 2.6))


def test_stale_pose_stops_wheels_and_holds_steer() -> None:
    c = controller()
    c.set_goal((0.0, 0.0, 0.0))
    c.set_pose((0.3, 0.0, 0.0), stamp=1.0, now=1.0)
    moving = c.update(1.0)
    stale = c.update(1.0 + CONFIG.pose_timeout + 0.01)
    assert "stale" in stale.reason
    assert np.all(stale.commands.wheel_rate == 0.0)
    np.testing.assert_array_equal(stale.commands.steer_angle, moving.commands.steer_angle)


def test_the_situation_stays_while_its_figures_change() -> None:
    """The node logs a change of situation: a pose that keeps ageing, or poses refused one after
    another for different values, are one situation each, however the reason's figures change."""
    c = Controller(CONFIG)
    assert c.update(0.0).situation == "stopped: no pose"
    c.set_pose((0.1, 0.0, 0.0), 1.0, 1.0)
    assert c.update(1.0).situation == "holding the object where it is (no goal yet)"
    later = [c.update(1.0 + CONFIG.pose_timeout + dt) for dt in (0.01, 0.02)]
    assert later[0].reason != later[1].reason
    assert {d.situation for d in later} == {"stopped: pose stale"}
    refused = []
    for x in (50.0, 60.0):
        assert c.set_pose((x, 0.0, 0.0), 2.0, 2.0) is not None
        refused.append(c.update(2.0))
    assert refused[0].reason != refused[1].reason
    assert {d.situation for d in refused} == {"stopped: pose refused"}


@pytest.mark.parametrize("pose", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, math.nan)])
def test_non_finite_pose_stops_until_a_good_one(pose) -> None:
    c = controller()
    c.set_goal((0.0, 0.0, 0.0))
    c.set_pose((0.3, 0.0, 0.0), stamp=1.0, now=1.0)
    assert c.set_pose(pose, stamp=1.02, now=1.02) is not None
    decision = c.update(1.02)
    assert not decision.tracking and "not finite" in decision.reason
    assert np.all(np.isfinite(decision.commands.wheel_rate)) and np.all(decision.commands.wheel_rate == 0)
    c.set_pose((0.3, 0.0, 0.0), stamp=1.04, now=1.04)
    assert c.update(1.04).tracking


def test_pose_from_the_future_is_refused() -> None:
    c = controller()
    assert "future" in (c.set_pose((0.0, 0.0, 0.0), stamp=10.0, now=1.0) or "")


@pytest.mark.parametrize(
    "goal", [(5.0, 0.0, 0.0), (0.0, -0.6, 0.0), (math.nan, 0.0, 0.0), (0.0, 0.0, math.inf)]
)
def test_bad_goal_keeps_the_previous_one(goal) -> None:
    c = controller()
    c.set_goal((0.1, 0.1, 0.0))
    assert c.set_goal(goal) is not None
    assert c.goal == (0.1, 0.1, 0.0)


def test_goal_reached_within_tolerance() -> None:
    c = controller()
    c.set_goal((0.0, 0.0, 0.0))
    c.set_pose((0.001, 0.001, 0.005), stamp=0.0, now=0.0)
    assert c.update(0.0).goal_reached
    c = controller()
    c.set_goal((0.0, 0.0, 0.0))
    c.set_pose((0.003, 0.0, 0.0), stamp=0.0, now=0.0)
    assert not c.update(0.0).goal_reached


def test_goal_reached_does_not_flap_on_noise() -> None:
    c = controller()
    c.set_goal((0.0, 0.0, 0.0))
    tol = CONFIG.goal_tolerance_xy
    c.set_pose((0.5 * tol, 0.0, 0.0), stamp=0.0, now=0.0)
    assert c.update(0.0).goal_reached
    c.set_pose((1.5 * tol, 0.0, 0.0), stamp=0.0, now=0.0)  # noise past the tolerance, within twice it
    assert c.update(0.0).goal_reached
    c.set_pose((2.5 * tol, 0.0, 0.0), stamp=0.0, now=0.0)
    assert not c.update(0.0).goal_reached
    c.set_pose((1.5 * tol, 0.0, 0.0), stamp=0.0, now=0.0)
    assert not c.update(0.0).goal_reached, "re-entering needs the plain tolerance"


def test_late_cycles_are_counted_and_the_last_one_said() -> None:
    monitor = CycleMonitor(period=0.01)
    for k in range(5):
        monitor.record(0.002, 0.01 * k)
    assert (monitor.cycles, monitor.late, monitor.last_late) == (5, 0, "none")
    monitor.record(0.015, 0.05)  # took longer than a period
    monitor.record(0.001, 0.08)  # came three periods after the last
    monitor.record(0.001, 0.09)
    assert (monitor.cycles, monitor.late) == (8, 2)
    assert monitor.last_late == "cycle 7 at t = 0.080 s came 30.0 ms after the last"
    assert monitor.longest == 0.015
    monitor.restart(0.01)  # the clock went back: no gap to measure
    monitor.record(0.001, 0.0)
    assert monitor.late == 2
