"""
ROS 2 parameter files read without ROS: flattening and typed config construction.

The nodes get their parameters from rclpy; the headless tools (benchmarks, the evaluator) read
the same ``config/*.yaml`` files through this module, so both run with the same values.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml


def merge_parameter_files(base: str | Path, *overlays: str | Path) -> dict[str, Any]:
    """
    Return the document of ``base`` with every overlay laid over it, in order.

    As ROS 2 does with several ``--params-file``: a later file's value wins; nested groups
    merge key by key.
    """
    def load(path: str | Path) -> dict[str, Any]:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream) or {}
        if not isinstance(document, Mapping):
            raise ValueError(f'{path}: not a ROS 2 parameter file (a mapping of nodes)')
        return dict(document)

    def merge(into: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
        for key, value in update.items():
            if isinstance(value, Mapping) and isinstance(into.get(key), Mapping):
                into[key] = merge(dict(into[key]), value)
            else:
                into[key] = value
        return into

    document = load(base)
    for overlay in overlays:
        document = merge(document, load(overlay))
    return document


def write_merged_parameters(target: str | Path, base: str | Path, *overlays: str | Path
                            ) -> Path:
    """Write :func:`merge_parameter_files` of ``base`` and ``overlays`` to ``target``."""
    target = Path(target)
    target.write_text(yaml.safe_dump(merge_parameter_files(base, *overlays), sort_keys=False),
                      encoding='utf-8')
    return target


def read_node_parameters(path: str | Path, node: str) -> dict[str, Any]:
    """
    Return the parameters of ``node`` in a ROS 2 parameter file, groups as dotted names.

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
    """Flatten nested parameters as ROS 2 names them: {'a': {'b': 1}} -> {'a.b': 1}."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def group(parameters: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Return the parameters under ``prefix.``, with the prefix removed."""
    head = f'{prefix}.'
    return {name[len(head):]: value for name, value in parameters.items()
            if name.startswith(head)}


def config_options(parameters: Mapping[str, Any], prefix: str, known: Iterable[str],
                   what: str) -> dict[str, Any]:
    """
    Return the options of one config dataclass from flat ROS-style parameters.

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


def main(argv: list[str] | None = None) -> int:
    """``python -m koopman_nav.parameters BASE OVERLAY...``: the merged file on stdout."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog='python -m koopman_nav.parameters',
                                     description='merge ROS 2 parameter files, later wins')
    parser.add_argument('base')
    parser.add_argument('overlays', nargs='*')
    args = parser.parse_args(argv)
    try:
        document = merge_parameter_files(args.base, *args.overlays)
    except (OSError, ValueError, yaml.YAMLError) as error:
        print(f'error: {error}', file=sys.stderr)
        return 2
    sys.stdout.write(yaml.safe_dump(document, sort_keys=False))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
