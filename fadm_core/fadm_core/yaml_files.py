"""YAML read with libyaml's parser, PyYAML's C binding, where PyYAML has it (its wheels and the
distributions' packages do), else with PyYAML's own: the same documents, the same errors with the
file's name and line. Every node reads config/fadm.yaml as it starts, and every tool its files.

No rclpy here.
"""

from __future__ import annotations

from typing import IO, Any

import yaml

SAFE_LOADER: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load(stream: str | bytes | IO[str] | IO[bytes]) -> Any:
    """The document of `stream` (a text, or an open file: YAML's messages then name it), as
    `yaml.safe_load` reads it. yaml.YAMLError if it is not YAML."""
    return yaml.load(stream, Loader=SAFE_LOADER)
