"""config/fadm.yaml and its one loader."""

from __future__ import annotations

import array
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from fadm_core import yaml_files
from fadm_core.config import (
    CONTROLLER_SCHEMA,
    CellLayout,
    ConfigError,
    ControllerConfig,
    ObjectSpec,
    SharedConfig,
    default_config_path,
    node_defaults,
    pair_closer_than,
    read_params_file,
    refuse_fixed_changes,
)
from fadm_drivers.driver_config import DriverConfig, EmulatorConfig
from fadm_sim.sim_config import SimConfig

ROOT = Path(__file__).resolve().parents[2]


def test_the_shipped_file_builds_every_config() -> None:
    config = ControllerConfig.from_params(node_defaults("controller"))
    assert config.shared.layout.count == 9
    assert config.law == "object_centred"
    assert SharedConfig.from_params(node_defaults("sim")).layout.count == 9


def test_grid_numbering_follows_the_contract() -> None:
    layout = CellLayout.grid(rows=2, cols=3, spacing=0.5)
    # k = row * cols + col, x growing with col, y growing with row, centred on the table origin.
    np.testing.assert_allclose(layout.x, [-0.5, 0.0, 0.5, -0.5, 0.0, 0.5])
    np.testing.assert_allclose(layout.y, [-0.25, -0.25, -0.25, 0.25, 0.25, 0.25])
    assert layout.joint_names[:4] == ["cell_0_steer", "cell_0_wheel", "cell_1_steer", "cell_1_wheel"]


def test_node_section_wins_over_shared(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    k1: 1.0\n    grid: {rows: 2}\n"
        "controller:\n  ros__parameters:\n    k1: 2.0\n"
    )
    assert read_params_file(path, "controller") == {"k1": 2.0, "grid.rows": 2}
    assert read_params_file(path, "sim") == {"k1": 1.0, "grid.rows": 2}


def test_explicit_cells_override_the_grid() -> None:
    params = dict(node_defaults("controller"), cell_x=[0.0, 1.0, 0.0], cell_y=[0.0, 0.0, 1.0])
    assert SharedConfig.from_params(params).layout.count == 3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"k1": -1.0}, "'k1' must be > 0"),
        ({"k2": 0.0}, "'k2' must be > 0"),
        ({"k3": "fast"}, "'k3' must be a number"),
        ({"k1": 1e300}, "'k1' must be <= 100"),
        ({"law": "pff"}, "'law' must be one of"),
        ({"grid.rows": 0}, "'grid.rows' must be >= 1"),
        ({"grid.spacing": float("nan")}, "'grid.spacing' must be finite"),
        ({"cell_x": [0.0, 1.0]}, "must be set together"),
        ({"cell_x": [0.0, 0.0], "cell_y": [1.0, 1.0]}, "cells 0 and 1 of 'cell_x'/'cell_y' are 0 m apart"),
        ({"max_wheel_speed": 5.0}, "exceeds what the wheels can do"),
        ({"object.mass": -2.0}, "'object.mass' must be > 0"),
    ],
)
def test_bad_values_are_refused_with_the_parameter_named(change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ControllerConfig.from_params(dict(node_defaults("controller"), **change))


def test_missing_key_is_named() -> None:
    params = node_defaults("controller")
    del params["pose_timeout"]
    with pytest.raises(ConfigError, match="missing parameter 'pose_timeout'"):
        ControllerConfig.from_params(params)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        read_params_file(tmp_path / "nope.yaml", "controller")


def test_polygon_object_must_be_convex() -> None:
    params = dict(node_defaults("sim"), **{"object.vertices_x": [0.0, 1.0, 0.2, 0.0]})
    params["object.vertices_y"] = [0.0, 0.0, 0.2, 1.0]  # reflex vertex at (0.2, 0.2)
    with pytest.raises(ConfigError, match="convex"):
        ObjectSpec.from_params(params)
    params["object.vertices_x"], params["object.vertices_y"] = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]
    assert ObjectSpec.from_params(params).vertices.shape == (3, 2)


def test_arrays_set_at_run_time_are_taken() -> None:
    # rclpy passes a double array set through the parameter service as array.array.
    params = dict(node_defaults("controller"), cell_x=array.array("d", [0.0, 1.0, 0.0]))
    params["cell_y"] = array.array("d", [0.0, 0.0, 1.0])
    assert SharedConfig.from_params(params).layout.count == 3


# ---------------------------------------------------------------- bad values, every loader

RADIUS = SharedConfig.from_params(node_defaults("controller")).wheel_radius
SEPARATION = 2.0 * RADIUS  # m: the least distance between two cell centres (config.WHEEL_CLEARANCE)
LOADERS = {
    "controller": ControllerConfig.from_params,
    "sim": SimConfig.from_params,
    "serial_driver": DriverConfig.from_params,
    "board_emulator": EmulatorConfig.from_params,
}


@pytest.mark.parametrize("node", LOADERS)
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"wheel_radius": "3cm"}, "parameter 'wheel_radius' must be a number, got '3cm'"),
        ({"wheel_radius": True}, "parameter 'wheel_radius' must be a number, got True"),
        ({"wheel_radius": [0.03, 0.04]}, "parameter 'wheel_radius' must be a number, got [0.03, 0.04]"),
        ({"wheel_radius": float("inf")}, "parameter 'wheel_radius' must be finite, got inf"),
        ({"actuator.wheel_rate_max": 0.0}, "parameter 'actuator.wheel_rate_max' must be > 0"),
        ({"actuator.steer_rate_max": -6.0}, "parameter 'actuator.steer_rate_max' must be > 0"),
        ({"grid.rows": 3.0}, "parameter 'grid.rows' must be an integer, got 3.0"),
        ({"grid.cols": 0}, "parameter 'grid.cols' must be >= 1"),
        ({"grid.rows": 2000, "grid.cols": 1000}, "= 2000000 cells, more than 1000000"),
        ({"grid.spacing": 0.059}, "parameter 'grid.spacing' (0.059 m) is below 2 * wheel_radius = 0.06 m"),
        ({"cell_x": [0.0, 1.0, 2.0], "cell_y": [0.0, 0.0]}, "of equal length; got 3 and 2 values"),
        ({"cell_y": [0.0, 1.0]}, "of equal length; got 0 and 2 values"),
        ({"cell_x": [0.0, 1.0, 0.0], "cell_y": [0.0, 0.0, math.nan]}, "'cell_y' must hold finite numbers"),
        ({"cell_x": 0.0, "cell_y": 0.0}, "parameter 'cell_x' must be an array of numbers, got 0.0"),
        # Two cells at nearly the same place: cells 1 and 3, 1 mm apart.
        (
            {"cell_x": [0.0, 1.0, 0.0, 1.001], "cell_y": [0.0, 0.0, 1.0, 0.0]},
            "cells 1 and 3 of 'cell_x'/'cell_y' are 0.001 m apart, below 2 * wheel_radius = 0.06 m",
        ),
    ],
)
def test_every_loader_refuses_bad_shared_values_naming_them(node: str, change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        LOADERS[node](dict(node_defaults(node), **change))


@pytest.mark.parametrize("node", LOADERS)
def test_every_loader_names_a_missing_key(node: str) -> None:
    for name in node_defaults(node):
        params = node_defaults(node)
        del params[name]
        with pytest.raises(ConfigError, match=re.escape(f"parameter {name!r}")):
            LOADERS[node](params)


@pytest.mark.parametrize(
    ("node", "change", "message"),
    [
        ("controller", {"law": 1}, "parameter 'law' must be one of object_centred, paper; got 1"),
        ("controller", {"rate_hz": float("nan")}, "parameter 'rate_hz' must be finite, got nan"),
        ("sim", {"initial_pose": [0.4, -0.4]}, "parameter 'initial_pose' must be [x, y, yaw]"),
        ("sim", {"seed": 1.5}, "parameter 'seed' must be an integer, got 1.5"),
        ("sim", {"lockstep": "yes"}, "parameter 'lockstep' must be true or false, got 'yes'"),
        ("serial_driver", {"port": ""}, "parameter 'port' must be a non-empty string, got ''"),
        ("serial_driver", {"watchdog_ms": 100_000}, "parameter 'watchdog_ms' must be <= "),
        ("serial_driver", {"cells": [0, 0]}, "parameter 'cells' lists a value twice: [0, 0]"),
        ("serial_driver", {"cells": [0.0, 1.0]}, "parameter 'cells' must be an array of integers"),
        ("board_emulator", {"drop_fraction": 1.5}, "parameter 'drop_fraction' must be <= 1, got 1.5"),
        ("board_emulator", {"silent_boards": [42]}, "'silent_boards': [42] are not among board_ids"),
    ],
)
def test_node_specific_bad_values_are_named(node: str, change: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        LOADERS[node](dict(node_defaults(node), **change))


def test_an_int_is_taken_for_a_float_and_an_empty_array_for_unset() -> None:
    # rcl gives a YAML `[]` no value: an empty layout array is the grid, as when it is left out.
    config = ControllerConfig.from_params(dict(node_defaults("controller"), k1=1, cell_x=[], cell_y=[]))
    assert config.k1 == 1.0 and isinstance(config.k1, float)
    assert config.shared.layout.count == 9


def test_cells_exactly_the_minimum_separation_apart_are_taken() -> None:
    params = dict(node_defaults("controller"), cell_x=[0.0, SEPARATION, 0.0], cell_y=[0.0, 0.0, SEPARATION])
    assert SharedConfig.from_params(params).layout.count == 3
    grid = dict(node_defaults("controller"), **{"grid.spacing": SEPARATION})
    assert SharedConfig.from_params(grid).layout.count == 9


def test_a_yaml_syntax_error_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("controller:\n  ros__parameters:\n    k1: [0.6\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: not valid YAML(.|\n)*line 3"):
        read_params_file(path, "controller")


def test_yaml_files_read_what_safe_load_reads_with_libyaml_where_pyyaml_has_it() -> None:
    text = default_config_path().read_text()
    assert yaml_files.load(text) == yaml.safe_load(text)
    assert (yaml_files.SAFE_LOADER is yaml.CSafeLoader) == yaml.__with_libyaml__


def test_a_file_that_is_not_a_parameters_mapping_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("- k1\n- k2\n")
    with pytest.raises(ConfigError, match="expected a mapping of node names"):
        read_params_file(path, "controller")
    path.write_text("controller: 5\n")
    with pytest.raises(ConfigError, match="section 'controller' must hold a ros__parameters mapping"):
        read_params_file(path, "controller")


# ---------------------------------------------------------------- run-time changes


def test_the_cell_layout_cannot_change_at_run_time_but_the_rest_of_the_controller_can() -> None:
    read_only = {p.name for p in CONTROLLER_SCHEMA if p.read_only}
    assert read_only == {"grid.rows", "grid.cols", "grid.spacing", "cell_x", "cell_y"}
    current = node_defaults("controller")
    refuse_fixed_changes(current, {"k1": 2.0, "law": "paper"}, CONTROLLER_SCHEMA.changeable)
    for name, value in [("grid.rows", 4), ("grid.spacing", 0.4), ("cell_x", [0.0, 1.0])]:
        fixed = re.escape(f"parameter {name!r} cannot change while the node runs")
        with pytest.raises(ConfigError, match=fixed):
            refuse_fixed_changes(current, {name: value}, CONTROLLER_SCHEMA.changeable)
    refuse_fixed_changes(current, {"grid.rows": current["grid.rows"]}, ())  # the same value: no change


def test_only_the_named_parameters_change_when_a_node_says_which() -> None:
    current = dict(node_defaults("board_emulator"), silent_boards=array.array("q", [3]))
    refuse_fixed_changes(current, {"drop_fraction": 0.5}, changeable=("drop_fraction", "silent_boards"))
    # An array handed over by the parameter service compares by its values.
    refuse_fixed_changes(current, {"silent_boards": [3]}, changeable=("drop_fraction",))
    with pytest.raises(ConfigError, match="those that can: drop_fraction, silent_boards"):
        refuse_fixed_changes(current, {"link": "/tmp/x"}, changeable=("drop_fraction", "silent_boards"))


# ---------------------------------------------------------------- the overlap check


def brute_force_closest(x: np.ndarray, y: np.ndarray) -> float:
    gaps = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    np.fill_diagonal(gaps, np.inf)
    return float(gaps.min())


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
        min_size=2,
        max_size=40,
    ),
    st.floats(0.01, 0.5),
)
def test_pair_closer_than_agrees_with_brute_force(points: list[tuple[float, float]], distance: float) -> None:
    x, y = np.array(points).T.copy()
    pair = pair_closer_than(x, y, distance)
    closest = brute_force_closest(x, y)
    if closest < distance:
        assert pair is not None
        first, second = pair
        assert first < second and math.hypot(x[first] - x[second], y[first] - y[second]) < distance
    else:
        assert pair is None


def test_pair_closer_than_finds_one_close_pair_among_a_hundred_thousand_cells() -> None:
    layout = CellLayout.grid(250, 400, 0.1)  # 100,000 cells
    x, y = layout.x.copy(), layout.y.copy()
    assert pair_closer_than(x, y, 0.099) is None
    # Cell 54321 moved next to cell 12345: 0.02 m from it, 0.08 m from the next one.
    x[54321], y[54321] = x[12345] + 0.02, y[12345]
    assert pair_closer_than(x, y, 0.05) == (12345, 54321)
