"""config/fadm.yaml and its one loader."""

from __future__ import annotations

import array
from pathlib import Path

import numpy as np
import pytest

from fadm_control.config import (
    CellLayout,
    ConfigError,
    ControllerConfig,
    ObjectSpec,
    SharedConfig,
    node_defaults,
    read_params_file,
)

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
        ({"law": "pff"}, "'law' must be one of"),
        ({"grid.rows": 0}, "'grid.rows' must be >= 1"),
        ({"grid.spacing": float("nan")}, "'grid.spacing' must be finite"),
        ({"cell_x": [0.0, 1.0]}, "must be set together"),
        ({"cell_x": [0.0, 0.0], "cell_y": [1.0, 1.0]}, "overlap"),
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
