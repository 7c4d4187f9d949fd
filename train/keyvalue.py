"""YAML values on the command line and in configs, without JAX: `load_yaml`, `parse_sets`."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import yaml


class YamlLoader(yaml.SafeLoader):
    """SafeLoader that also reads exponent floats without a dot (`3e-4`, YAML 1.2's rule) as
    floats; PyYAML's YAML 1.1 resolver leaves them strings."""


YamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_yaml(text: str) -> Any:
    """`yaml.safe_load` with `YamlLoader` (config files, `--set` values)."""
    return yaml.load(text, Loader=YamlLoader)


def parse_sets(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """`KEY=VALUE` strings of the option `--<flag>` -> {key: YAML value}; a ValueError names
    the option and the malformed item."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--{flag} expects KEY=VALUE, got {item!r}")
        out[key.strip()] = load_yaml(value)
    return out
