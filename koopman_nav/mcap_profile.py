"""
rosbag2's MCAP storage profile: its encodings, the message definitions it stores as schemas.

Every schema is named as ROS 2 names the type (``sensor_msgs/msg/PointCloud2``), its encoding
is ``ros2msg`` and its text the full message definition: the type's ``.msg`` file, then each
type it uses, depth first, after a line of 80 ``=`` and a ``MSG: package/Type`` line (the text
rosbag2 writes, read from the ``.msg`` files the message packages install in
``share/<package>/msg``). No rclpy here (:mod:`koopman_nav.recording` writes and reads files).
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
import re
import sys
from typing import Any

PROFILE = 'ros2'
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
DEFINITION_SEPARATOR = '=' * 80
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})
_FIELD_TYPE = re.compile(r'^([A-Za-z0-9_/]+)')  # a field's base type (no array, no bound)


# rosbag2's metadata record (BagMetadata as YAML): what ``ros2 bag info`` reads the distro from.
ROSBAG2_METADATA_NAME = 'rosbag2'
ROSBAG2_METADATA_KEY = 'serialized_metadata'
ROSBAG2_METADATA_VERSION = 9  # the BagMetadata version rosbag2 on Jazzy writes
# A QoS duration of "infinite", as rosbag2 serialises it.
_INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}


def offered_qos_yaml(reliability: str, durability: str) -> str:
    """
    Return a channel's ``offered_qos_profiles`` in rosbag2's version-9 YAML (policy names).

    ``ros2 bag play`` publishes the topic with this reliability (``reliable`` or
    ``best_effort``) and durability (``volatile`` or ``transient_local``).
    """
    import yaml

    profile = {'history': 'unknown', 'depth': 0, 'reliability': reliability,
               'durability': durability, 'deadline': dict(_INFINITE_DURATION),
               'lifespan': dict(_INFINITE_DURATION), 'liveliness': 'automatic',
               'liveliness_lease_duration': dict(_INFINITE_DURATION),
               'avoid_ros_namespace_conventions': False}
    return yaml.safe_dump([profile], sort_keys=False).rstrip('\n')


def rosbag2_metadata_yaml(file_name: str, ros_distro: str) -> str:
    """Return the BagMetadata YAML rosbag2 writes when it opens an MCAP file (zero counts)."""
    import yaml

    zero_time = {'nanoseconds_since_epoch': 0}
    metadata = {'version': ROSBAG2_METADATA_VERSION, 'storage_identifier': 'mcap',
                'duration': {'nanoseconds': 0}, 'starting_time': zero_time,
                'message_count': 0, 'topics_with_message_count': [],
                'compression_format': '', 'compression_mode': '',
                'relative_file_paths': [file_name],
                'files': [{'path': file_name, 'starting_time': dict(zero_time),
                           'duration': {'nanoseconds': 0}, 'message_count': 0}],
                'custom_data': None, 'ros_distro': ros_distro}
    return yaml.safe_dump(metadata, sort_keys=False).rstrip('\n')


class RecordingError(ValueError):
    """A file that is not a readable ROS 2 MCAP, or misses what was asked of it."""


def _share_prefixes(package: str) -> list[Path]:
    """
    Return the prefixes ``share/<package>`` may lie under.

    AMENT_PREFIX_PATH, the prefix the package's Python module is installed under
    (``<prefix>/lib/pythonX.Y/site-packages/<package>``), this interpreter's prefix.
    """
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    try:
        from ament_index_python.packages import get_package_prefix
        prefixes.insert(0, Path(get_package_prefix(package)))
    except Exception:  # noqa: BLE001 (no ament index: fall back to the paths below)
        pass
    try:
        module = importlib.import_module(package)
        prefixes.append(Path(module.__file__).resolve().parents[4])
    except (ImportError, AttributeError, TypeError, IndexError):
        pass
    prefixes += [Path(sys.prefix), Path(sys.base_prefix)]
    return list(dict.fromkeys(prefixes))


def _msg_file(type_name: str) -> Path:
    """Return the installed ``.msg`` file of ``package/msg/Type`` (or ``package/Type``)."""
    package, name = split_type(type_name)
    for prefix in _share_prefixes(package):
        path = prefix / 'share' / package / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    raise RecordingError(f'{type_name}: no {package}/msg/{name}.msg installed (looked in '
                         f'share/{package}/msg under AMENT_PREFIX_PATH and {sys.prefix})')


def split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise RecordingError(f'{type_name!r}: expected a message type package/msg/Type')


def _dependencies(package: str, text: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text, as ``package/Type``."""
    found = []
    for line in text.splitlines():
        words = line.split('#', 1)[0].split()
        if len(words) < 2:
            continue
        match = _FIELD_TYPE.match(words[0])
        base = match.group(1) if match else ''
        if not base or base in PRIMITIVE_TYPES:
            continue  # constants are primitives too
        if '/' in base:
            dep_package, dep_name = split_type(base)
        elif base == 'Header':
            dep_package, dep_name = 'std_msgs', 'Header'
        else:
            dep_package, dep_name = package, base
        found.append(f'{dep_package}/{dep_name}')
    return list(dict.fromkeys(found))


def message_definition(type_name: str) -> str:
    """
    Return the full ``ros2msg`` definition of ``type_name`` as rosbag2 writes it.

    The type's ``.msg`` text, then each type it depends on (depth first, each once) after the
    separator and a ``MSG: package/Type`` line.
    """
    package, _ = split_type(type_name)
    text = _msg_file(type_name).read_text(encoding='utf-8')
    parts = [text.rstrip('\n')]
    seen = {'/'.join(split_type(type_name))}
    stack = list(reversed(_dependencies(package, text)))
    while stack:
        dependency = stack.pop()
        if dependency in seen:
            continue
        seen.add(dependency)
        dep_package, _ = split_type(dependency)
        dep_text = _msg_file(dependency).read_text(encoding='utf-8')
        parts.append(f'{DEFINITION_SEPARATOR}\nMSG: {dependency}\n{dep_text.rstrip()}')
        stack.extend(reversed([d for d in _dependencies(dep_package, dep_text)
                               if d not in seen]))
    return '\n'.join(parts) + '\n'


def type_name_of(message: Any) -> str:
    """Return ``package/msg/Type`` of an rclpy message instance or class."""
    cls = message if isinstance(message, type) else type(message)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'


def message_class(type_name: str) -> type:
    """Return the rclpy message class of ``package/msg/Type``."""
    package, name = split_type(type_name)
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ImportError, AttributeError) as error:
        raise RecordingError(f'{type_name}: message type not importable ({error})') from error
