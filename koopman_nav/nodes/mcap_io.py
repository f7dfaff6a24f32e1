"""
The rclpy side of MCAP recording (core: :mod:`koopman_nav.recording`).

:class:`McapRecorder` also writes message objects (rclpy serialises them);
:func:`read_messages` reads a file back as deserialised messages; :func:`subscribe_all` records
a live graph from an rclpy node with raw subscriptions (the CDR bytes as received, not
re-serialised); :func:`mission_rows` turns a recorded mission into the rows
:func:`koopman_nav.launch.record_figures` draws (the rows of the JSON-lines ``--record``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
import math
from pathlib import Path
import time
from typing import Any

from koopman_nav import recording
from koopman_nav.nodes.common import guarded
from koopman_nav.nodes.qos import RECORD_BEST_EFFORT_QOS, RECORD_LATCHED_QOS, RECORD_RELIABLE_QOS
from koopman_nav.nodes.topics import PREDICTIONS_NAMESPACE
from koopman_nav.recording import (BEST_EFFORT_TOPICS, BRIDGE_STATE_TOPIC, cdr_messages, CMD_TOPIC,
                                   GRAPH_TOPICS, LATCHED_TOPICS, MARKERS_TOPIC, message_class,
                                   message_definition, MISSION_TOPIC, RecordingError,
                                   resolve_topics, TRUTH_TOPIC)
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message


class McapRecorder(recording.McapRecorder):
    """The MCAP recorder of :mod:`koopman_nav.recording` that also writes rclpy messages."""

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None,
                 qos_profiles: Mapping[str, str] | None = None) -> None:
        super().__init__(path, metadata, qos_profiles, serialize=serialize_message)


@dataclass(frozen=True)
class RecordedMessage:
    """
    One message of a file.

    ``topic`` as stored, ``type_name``, ``log_time_ns`` and the deserialised rclpy ``message``.
    """

    topic: str
    type_name: str
    log_time_ns: int
    message: Any

    @property
    def log_time_s(self) -> float:
        """Return the log time [s]."""
        return self.log_time_ns * 1e-9


def read_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[RecordedMessage]:
    """
    Yield the messages of ``topics``, deserialised with rclpy.

    ``topics`` as :func:`koopman_nav.recording.cdr_messages` takes them.
    """
    classes: dict[str, type] = {}
    for topic, type_name, log_time_ns, data in cdr_messages(path, topics):
        cls = classes.get(type_name)
        if cls is None:
            cls = classes[type_name] = message_class(type_name)
        try:
            decoded = deserialize_message(data, cls)
        except Exception as error:  # noqa: BLE001 (bytes that are not this type's CDR)
            raise RecordingError(f'{path}: a {type_name} on {topic} does not '
                                 f'deserialise ({error})') from error
        yield RecordedMessage(topic, type_name, log_time_ns, decoded)


def _qos_for(topic: str):
    bare = topic.lstrip('/')
    if bare in LATCHED_TOPICS:
        return RECORD_LATCHED_QOS
    return RECORD_BEST_EFFORT_QOS if bare in BEST_EFFORT_TOPICS else RECORD_RELIABLE_QOS


def subscribe_all(node: Any, recorder: recording.McapRecorder,
                  topics: Mapping[str, str] = GRAPH_TOPICS) -> list[Any]:
    """
    Record ``topics`` ({name: type}) of a live graph into ``recorder`` from ``node``.

    One raw subscription per topic (the CDR bytes as received, written unchanged), stamped on
    receipt with the system clock. Names resolve against the node's namespace; the stored
    topic is the resolved one. A type whose package is not installed (tf2_msgs with rclpy from
    PyPI) is left out. Returns the subscriptions.
    """
    subscriptions = []
    for topic, type_name in topics.items():
        try:
            cls = message_class(type_name)
            message_definition(type_name)
        except RecordingError:
            continue
        holder: dict[str, str] = {}

        def on_message(data: bytes, holder=holder, type_name=type_name) -> None:
            recorder.write(holder['topic'], data, time.time_ns(), type_name=type_name)

        subscription = node.create_subscription(cls, topic, guarded(node, on_message),
                                                _qos_for(topic), raw=True)
        holder['topic'] = subscription.topic_name
        subscriptions.append(subscription)
    return subscriptions


def mission_rows(path: str | Path) -> list[dict[str, Any]]:
    """
    Return the rows of the JSON-lines ``--record`` read from an MCAP.

    One row per ``sim/mission`` report, up to the final outcome: status, the last command,
    true obstacles and predicted paths, for :func:`koopman_nav.launch.record_figures`.
    """
    from koopman_nav import ros_conversions as conv

    names = {MISSION_TOPIC: 'mission', CMD_TOPIC: 'command', TRUTH_TOPIC: 'truth',
             MARKERS_TOPIC: 'markers', BRIDGE_STATE_TOPIC: 'bridge'}
    kinds = {topic: names[name] for name, topic in resolve_topics(path, names).items()
             if topic is not None}
    rows: list[dict[str, Any]] = []
    command = truth = None
    predictions: list[list[list[float]]] = []
    bridge_state = None
    for item in read_messages(path, ['/' + topic.lstrip('/') for topic in kinds]):
        kind = kinds[item.topic]
        msg = item.message
        if kind == 'command':
            command = [msg.linear.x, msg.linear.y, msg.linear.z]
        elif kind == 'truth':
            try:
                values = conv.cloud_to_array(msg, conv.OBSTACLE_FIELDS).astype(np.float64)
            except ValueError:
                continue
            truth = values[:, :4].tolist()
        elif kind == 'markers':
            predictions = [[[p.x, p.y, p.z] for p in marker.points] for marker in msg.markers
                           if marker.ns == PREDICTIONS_NAMESPACE]
        elif kind == 'bridge':
            bridge_state = msg.data
        elif kind == 'mission':
            try:
                status = conv.mission_from_msg(msg)
            except ValueError:
                continue
            rows.append({
                'time_s': status.time_s, 'outcome': status.outcome,
                'stamp_s': item.log_time_s, 'bridge_state': bridge_state,
                'position': status.position.tolist(),
                'distance_to_goal_m': status.distance_to_goal_m,
                'clearance_m': status.clearance_m if math.isfinite(status.clearance_m) else None,
                'collisions': status.collisions, 'command': command, 'obstacles': truth,
                'predictions': predictions})
            if status.finished:
                break
    return rows
