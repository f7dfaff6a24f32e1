"""ROS 2 parameter files read without ROS: flattening and typed config construction.

The nodes get their parameters from rclpy; the headless tools (benchmarks, the evaluator) read
the same ``config/*.yaml`` files through this module, so both run with the same values.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml


def read_node_parameters(path: str | Path, node: str) -> dict[str, Any]:
    """The parameters of ``node`` in a ROS 2 parameter file, nested groups as dotted names.

    Raises ValueError when the file has no ``node: ros__parameters:`` section.
    """
    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream) or {}
    section = document.get(node) if isinstance(document, Mapping) else None
    if not isinstance(section, Mapping) or not isinstance(section.get('ros__parameters'),
                                                          Mapping):
        raise ValueError(f'{path}: no "{node}: ros__parameters:" section')
    return flatten(section['ros__parameters'])


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}, as ROS 2 names nested parameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def group(parameters: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The parameters under ``prefix.``, with the prefix removed."""
    head = f'{prefix}.'
    return {name[len(head):]: value for name, value in parameters.items()
            if name.startswith(head)}


def config_options(parameters: Mapping[str, Any], prefix: str, known: Iterable[str],
                   what: str) -> dict[str, Any]:
    """The options of one config dataclass from flat ROS-style parameters.

    Takes the names under ``prefix.``, raises ValueError naming any that ``known`` lacks, and
    turns lists (as YAML and ROS give arrays) into tuples, as the frozen configs hold them.
    """
    known = tuple(known)
    options = group(parameters, prefix)
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f'unknown {what}(s) {unknown} under {prefix!r}; expected some of '
                         f'{sorted(known)}')
    return {name: tuple(value) if isinstance(value, list) else value
            for name, value in options.items()}
