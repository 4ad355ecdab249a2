"""docs/parameters.md from the nodes' schemas and config/fadm.yaml: `make docs`, or
`python -m fadm_control.parameter_docs > docs/parameters.md`."""

from __future__ import annotations

from fadm_control.pose_filter import POSE_FILTER_SCHEMA
from fadm_core.config import CONTROLLER_SCHEMA, node_defaults
from fadm_core.conveyor_setup import CONVEYOR_SCHEMA, ConveyorSetup
from fadm_core.schema import Schema, markdown
from fadm_drivers.camera_config import CAMERA_SCHEMA, MARKER_POSE_SCHEMA
from fadm_drivers.driver_config import DRIVER_SCHEMA, EMULATOR_SCHEMA
from fadm_drivers.dxl_config import DXL_DRIVER_SCHEMA, DXL_EMULATOR_SCHEMA
from fadm_sim.conveyor_table import CONVEYOR_SIM_DEFAULTS, CONVEYOR_SIM_SCHEMA
from fadm_sim.sim_config import SIM_SCHEMA

SCHEMAS: tuple[Schema, ...] = (
    CONTROLLER_SCHEMA,
    SIM_SCHEMA,
    DRIVER_SCHEMA,
    EMULATOR_SCHEMA,
    DXL_DRIVER_SCHEMA,
    DXL_EMULATOR_SCHEMA,
    CAMERA_SCHEMA,
    MARKER_POSE_SCHEMA,
    POSE_FILTER_SCHEMA,
)
"""Every node's parameters, in the order the docs list them."""


def parameters_markdown() -> str:
    """The text of docs/parameters.md: the nodes of config/fadm.yaml, then the conveyor's two
    nodes, whose defaults are the scenario's (ConveyorSetup), shared by the one-process runner,
    and conveyor_sim's own."""
    defaults = {schema.node: node_defaults(schema.node) for schema in SCHEMAS}
    defaults[CONVEYOR_SCHEMA.node] = ConveyorSetup().parameters()
    defaults[CONVEYOR_SIM_SCHEMA.node] = CONVEYOR_SIM_DEFAULTS
    return markdown((*SCHEMAS, CONVEYOR_SCHEMA, CONVEYOR_SIM_SCHEMA), defaults, "config/fadm.yaml")


if __name__ == "__main__":
    print(parameters_markdown(), end="")
