"""What the two driver nodes share: parameters of renamed instances, and how flags read in diagnostics.

`node_runtime.declare_parameters` declares what config/fadm.yaml gives a node *by its name*.
An instance started with `--ros-args -r __node:=serial_driver_a` has no section of its own in
that file, so it would not even declare `port`; here it also gets its executable's section
(`serial_driver:`) as defaults. rcl then applies, on top, whatever the `--params-file` holds
for the instance's own name (`serial_driver_a:` or `/**`) and `-p serial_driver_a:<name>:=...`.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter

from fadm_control.config import node_defaults
from fadm_control.node_runtime import declare_parameters
from fadm_drivers.protocol import Flags


def declare_node_parameters(node: Node, executable: str, integer_arrays: Sequence[str]) -> None:
    """Declare the node's parameters, falling back on `executable`'s section of config/fadm.yaml.

    `integer_arrays` are declared typed and without a value unless the file sets them: a YAML
    `[]` carries no type, so an unset list stays out of the file.
    """
    declare_parameters(node)
    for name, value in node_defaults(executable).items():
        if not node.has_parameter(name):
            node.declare_parameter(name, value)
    for name in integer_arrays:
        if not node.has_parameter(name):
            node.declare_parameter(name, Parameter.Type.INTEGER_ARRAY)


def flag_names(flags: Flags) -> str:
    """`ESTOP|WATCHDOG`, or `none`."""
    return "|".join(str(flag.name) for flag in Flags if flag and flag in flags) or "none"
