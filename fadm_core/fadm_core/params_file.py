"""Reading ROS 2 parameters files: `config/fadm.yaml` (the nodes' defaults) and any `--params-file`.

Values shared by every node sit under `/**`, node-specific ones under the node's name; nested
mappings are flattened to dotted parameter names (`grid.rows`), as rcl reads them.

No rclpy here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_package_share_directory

from fadm_core import yaml_files
from fadm_core.validators import ConfigError

CONFIG_ENV = "FADM_CONFIG"
"""Where to read the defaults instead of the installed config/fadm.yaml: lets a test or a
user run the nodes on another defaults file (tests/faults/test_bad_config.py, tests/tools/test_bringup.py)."""


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping to dotted names, as rcl reads a parameters file."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def load_params_document(path: str | os.PathLike[str]) -> Mapping[str, Any]:
    """A ROS 2 parameters file read as YAML: a mapping of node names. ConfigError if missing or not YAML."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameters file not found: {path}")
    try:
        with path.open() as stream:  # read from the file, so that YAML's message names it
            document = yaml_files.load(stream)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc}") from exc
    if not isinstance(document, Mapping):
        raise ConfigError(f"{path}: expected a mapping of node names")
    return document


def read_params_file(path: str | os.PathLike[str], node_name: str) -> dict[str, Any]:
    """The parameters a node named `node_name` gets from a ROS 2 parameters file.

    Node-specific entries win over `/**` ones, as in rcl.
    """
    document = load_params_document(path)
    merged: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        merged.update(section_parameters(document, key, path))
    return merged


def section_parameters(document: Mapping[str, Any], key: str, path: str | os.PathLike[str]) -> dict[str, Any]:
    """The flattened ros__parameters of section `key` of a parameters file's `document` read from
    `path`; empty when there is no such section, ConfigError when it is not a mapping of them."""
    section = document.get(key)
    if section is None:
        return {}
    if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters", {}), Mapping):
        raise ConfigError(f"{path}: section {key!r} must hold a ros__parameters mapping")
    return flatten(section.get("ros__parameters") or {})


def default_config_path() -> Path:
    """Where `config/fadm.yaml` is: $FADM_CONFIG, else the installed share folder (which links
    to the source tree's file)."""
    override = os.environ.get(CONFIG_ENV)
    if override:
        return Path(override)
    return _installed_config("fadm.yaml", f" or set ${CONFIG_ENV}")


def dds_profile_path() -> Path:
    """Where `config/fastdds.xml` is: the installed share folder (which links to the source
    tree's file)."""
    return _installed_config("fastdds.xml")


def _installed_config(name: str, remedy: str = "") -> Path:
    """`config/<name>` in fadm_core's installed share folder; ConfigError if it is not installed."""
    try:
        return Path(get_package_share_directory("fadm_core")) / "config" / name
    except LookupError as exc:
        raise ConfigError(f"fadm_core is not installed, so no config/{name}: source env.sh{remedy}") from exc


def node_defaults(node_name: str) -> dict[str, Any]:
    """A node's defaults: what `config/fadm.yaml` gives it."""
    return read_params_file(default_config_path(), node_name)
