"""
ROS 2 MCAP recording and reading: the files ``ros2 bag``, Foxglove and PlotJuggler open.

A file written here follows rosbag2's MCAP storage profile (:mod:`koopman_nav.mcap_profile`:
profile ``ros2``, ``cdr`` messages, ``ros2msg`` schemas holding the full message
definitions, a ``rosbag2`` metadata record naming the distro); every channel carries the
``offered_qos_profiles`` its publisher uses, so ``ros2 bag play`` republishes the LiDAR best
effort and the latched topics transient local; the log time of a message is the receipt time
[ns, system clock], as ``ros2 bag record`` stamps it, and so is the publish time.

:class:`McapRecorder` writes (topic, CDR bytes, log time); :func:`cdr_messages` reads a file
back as (topic, type name, log time, CDR bytes). No rclpy here: serialising and deserialising
messages, the live recording from a graph (raw subscriptions) and the mission rows of a
recorded mission are in :mod:`koopman_nav.nodes.mcap_io`.

Topic names are the constants below, taken from :mod:`koopman_nav.nodes.topics` (relative, so a
namespace moves them, ``tf`` and ``tf_static`` included; ``/clock`` global); a recorded topic
matches a name when it is that name with or without a leading '/', or that name under a
namespace (``/uav1/cmd_vel`` matches ``cmd_vel``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
import json
import os
from pathlib import Path
import time
from typing import Any

from koopman_nav.mcap_profile import (DEFINITION_SEPARATOR, message_class,  # noqa: F401 (export)
                                      message_definition, MESSAGE_ENCODING, offered_qos_yaml,
                                      PRIMITIVE_TYPES, PROFILE, RecordingError,
                                      ROSBAG2_METADATA_KEY, ROSBAG2_METADATA_NAME,
                                      rosbag2_metadata_yaml, SCHEMA_ENCODING, split_type,
                                      type_name_of)
from koopman_nav.nodes import topics
from koopman_nav.nodes.topics import PREDICTIONS_NAMESPACE  # noqa: F401 (re-export)

# --- the graph's topics (relative names, from the nodes' one home of them) -----------------------
LIDAR_TOPIC = topics.LIDAR_POINTS
ODOM_TOPIC = topics.UAV_ODOM
CMD_TOPIC = topics.CMD_VEL
DETECTIONS_TOPIC = topics.DETECTIONS
TRACKS_TOPIC = topics.TRACKS
TRUTH_TOPIC = topics.SIM_OBSTACLES
MISSION_TOPIC = topics.SIM_MISSION
MARKERS_TOPIC = topics.PLAN_MARKERS
DIAGNOSTICS_TOPIC = topics.DIAGNOSTICS
PLAN_TOPIC = topics.PLAN
TRACK_MARKERS_TOPIC = topics.TRACK_MARKERS
GOAL_TOPIC = topics.GOAL_POSE
BRIDGE_STATE_TOPIC = topics.BRIDGE_STATE
BRIDGE_FAILURE_TOPIC = topics.BRIDGE_FAILURE
CLOCK_TOPIC = topics.CLOCK  # global by ROS convention
TF_TOPIC = topics.TF  # relative: remapped from /tf, so under the graph's namespace
TF_STATIC_TOPIC = topics.TF_STATIC

# topic: ROS 2 type of every topic the launcher records
GRAPH_TOPICS = {
    LIDAR_TOPIC: 'sensor_msgs/msg/PointCloud2',
    ODOM_TOPIC: 'nav_msgs/msg/Odometry',
    CMD_TOPIC: 'geometry_msgs/msg/Twist',
    DETECTIONS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    TRACKS_TOPIC: 'sensor_msgs/msg/PointCloud2',
    TRUTH_TOPIC: 'sensor_msgs/msg/PointCloud2',
    MISSION_TOPIC: 'std_msgs/msg/String',
    MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray',
    DIAGNOSTICS_TOPIC: 'diagnostic_msgs/msg/DiagnosticArray',
    PLAN_TOPIC: 'nav_msgs/msg/Path',
    TRACK_MARKERS_TOPIC: 'visualization_msgs/msg/MarkerArray',
    GOAL_TOPIC: 'geometry_msgs/msg/PoseStamped',
    BRIDGE_STATE_TOPIC: 'std_msgs/msg/String',
    BRIDGE_FAILURE_TOPIC: 'std_msgs/msg/String',
    CLOCK_TOPIC: 'rosgraph_msgs/msg/Clock',  # lockstep: the sim time, played back with the rest
    TF_TOPIC: 'tf2_msgs/msg/TFMessage',  # these two only where tf2_msgs is installed
    TF_STATIC_TOPIC: 'tf2_msgs/msg/TFMessage',
}
# Topics published latched (transient local): recorded with a transient-local subscription.
LATCHED_TOPICS = frozenset(name.lstrip('/') for name in (
    MISSION_TOPIC, BRIDGE_STATE_TOPIC, BRIDGE_FAILURE_TOPIC, TF_STATIC_TOPIC))
# Topics published best effort (sensor data): recorded with a best-effort subscription.
BEST_EFFORT_TOPICS = frozenset({LIDAR_TOPIC.lstrip('/')})
RECORD_DEPTH = 100  # [-] queue depth of the recording subscriptions (bursts in lockstep)

METADATA_NAME = 'koopman_nav'  # MCAP metadata record: the mission (goal, scenario, parameters)
DEFAULT_ROS_DISTRO = 'jazzy'  # the distro named in rosbag2's record when ROS_DISTRO is unset


# --- writing -------------------------------------------------------------------------------------

def absolute_topic(topic: str) -> str:
    """Return ``topic`` with one leading '/' (as rosbag2 stores the resolved names)."""
    return '/' + topic.lstrip('/')


class McapRecorder:
    """
    An MCAP file in rosbag2's profile, written one message at a time.

    ``write(topic, message, log_time_ns)`` takes CDR bytes (then ``type_name`` is required) or,
    given a ``serialize`` function (as :class:`koopman_nav.nodes.mcap_io.McapRecorder` passes
    rclpy's), a message object; the schema and channel of a topic are written before its first
    message. ``close()`` (or the context manager) writes the summary; a file that was
    not closed has no summary, and MCAP readers still recover its chunks.
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, Any] | None = None,
                 qos_profiles: Mapping[str, str] | None = None,
                 serialize: Callable[[Any], bytes] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self._serialize = serialize
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open('wb')
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library='koopman_nav')
        distro = os.environ.get('ROS_DISTRO') or DEFAULT_ROS_DISTRO
        self._writer.add_metadata(ROSBAG2_METADATA_NAME, {
            ROSBAG2_METADATA_KEY: rosbag2_metadata_yaml(self.path.name, distro)})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[str, int] = {}
        self._qos = dict(qos_profiles or {})
        self.counts: dict[str, int] = {}
        self._closed = False
        if metadata:
            self._writer.add_metadata(METADATA_NAME, {str(k): json.dumps(v)
                                                      for k, v in metadata.items()})

    def _channel(self, topic: str, type_name: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != type_name:
                raise RecordingError(f'{topic}: recorded as {known[1]}, now given {type_name}')
            return known[0]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING,
                data=message_definition(type_name).encode('utf-8'))
            self._schemas[type_name] = schema_id
        metadata = {'offered_qos_profiles': self._qos.get(topic) or default_offered_qos(topic)}
        channel_id = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                   schema_id=schema_id, metadata=metadata)
        self._channels[topic] = (channel_id, type_name)
        return channel_id

    def write(self, topic: str, message: Any, log_time_ns: int | None = None,
              type_name: str | None = None) -> None:
        """
        Write one message (an rclpy message, or CDR bytes with ``type_name``).

        On ``topic`` (made absolute) at ``log_time_ns`` [ns] (default: now, system clock).
        """
        if self._closed:
            return
        if isinstance(message, (bytes, bytearray, memoryview)):
            if type_name is None:
                raise ValueError(f'{topic}: serialised bytes need their type_name')
            data = bytes(message)
        elif self._serialize is None:
            raise TypeError(f'{topic}: this recorder takes CDR bytes; to write message objects '
                            f'use koopman_nav.nodes.mcap_io.McapRecorder (rclpy serialises)')
        else:
            type_name = type_name or type_name_of(message)
            data = self._serialize(message)
        topic = absolute_topic(topic)
        package, name = split_type(type_name)
        channel_id = self._channel(topic, f'{package}/msg/{name}')
        stamp = time.time_ns() if log_time_ns is None else int(log_time_ns)
        sequence = self._sequence.get(topic, 0)
        self._sequence[topic] = sequence + 1
        self._writer.add_message(channel_id=channel_id, log_time=stamp, data=data,
                                 publish_time=stamp, sequence=sequence)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Write the summary and close the file (again: nothing)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> 'McapRecorder':
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()


# --- reading -------------------------------------------------------------------------------------

def default_offered_qos(topic: str) -> str:
    """
    Return the QoS ``ros2 bag play`` should offer ``topic`` with: the one its publisher uses.

    Best effort for the LiDAR, transient local for the latched topics, else reliable and
    volatile (the recorder's subscriptions, :func:`koopman_nav.nodes.mcap_io`, match the same).
    """
    reliability = ('best_effort' if any(topic_matches(topic, name) for name in BEST_EFFORT_TOPICS)
                   else 'reliable')
    durability = ('transient_local' if any(topic_matches(topic, name) for name in LATCHED_TOPICS)
                  else 'volatile')
    return offered_qos_yaml(reliability, durability)


def topic_matches(recorded: str, wanted: str) -> bool:
    """
    Say whether the stored topic ``recorded`` is the topic ``wanted``.

    It is when it is ``wanted`` with or without a leading '/', or ``wanted`` (relative) under
    a namespace.
    """
    recorded, bare = recorded.lstrip('/'), wanted.lstrip('/')
    if wanted.startswith('/'):
        return recorded == bare
    return recorded == bare or recorded.endswith('/' + bare)


def _open_reader(path: str | Path):
    from mcap.reader import make_reader

    path = Path(path)
    try:
        handle = path.open('rb')
    except OSError as error:
        raise RecordingError(f'{path}: cannot open ({error.strerror or error})') from error
    try:
        reader = make_reader(handle)
        header = reader.get_header()
    except Exception as error:  # noqa: BLE001 (mcap raises several kinds on a bad file)
        handle.close()
        raise RecordingError(f'{path}: not an MCAP file ({error})') from error
    return handle, reader, header


def _summary(reader: Any) -> Any:
    """
    Return the file's summary, or None when it has none or it is unreadable.

    A recording that was not closed (killed, or the disk filled) has none.
    """
    try:
        return reader.get_summary()
    except Exception:  # noqa: BLE001 (garbage where the footer should be)
        return None


def is_complete(path: str | Path) -> bool:
    """
    Say whether the file has its summary (it was closed).

    A file without one is read record by record up to its last complete chunk.
    """
    handle, reader, _ = _open_reader(path)
    with handle:
        return _summary(reader) is not None


def _iter_records(path: str | Path) -> Iterator[tuple[Any, Any, Any]]:
    """
    Yield (schema, channel, message) of every message.

    In log-time order through the summary's index, or, without a summary, in file order up
    to the first incomplete record.
    """
    from mcap.reader import NonSeekingReader

    handle, reader, header = _open_reader(path)
    with handle:
        if header.profile and header.profile != PROFILE:
            raise RecordingError(f'{path}: MCAP profile {header.profile!r}, expected '
                                 f'{PROFILE!r} (a ROS 2 recording)')
        if _summary(reader) is not None:
            try:
                yield from reader.iter_messages(log_time_order=True)
            except Exception as error:  # noqa: BLE001 (corrupt chunks)
                raise RecordingError(f'{path}: unreadable MCAP data ({error})') from error
            return
        handle.seek(0)
        try:
            yield from NonSeekingReader(handle).iter_messages(log_time_order=False)
        except Exception:  # noqa: BLE001 (the truncated end of a recording that was cut off)
            return


def file_topics(path: str | Path) -> dict[str, str]:
    """Return {topic: type name} of every channel in the file."""
    handle, reader, _ = _open_reader(path)
    with handle:
        summary = _summary(reader)
        if summary is not None:
            return {c.topic: summary.schemas[c.schema_id].name
                    for c in summary.channels.values() if c.schema_id in summary.schemas}
    topics = {}
    for schema, channel, _ in _iter_records(path):
        topics.setdefault(channel.topic, schema.name if schema else '')
    return topics


def resolve_topics(path: str | Path, wanted: Iterable[str]) -> dict[str, str | None]:
    """Return {wanted name: the file's topic it matches, or None}; RecordingError if ambiguous."""
    stored = file_topics(path)
    result: dict[str, str | None] = {}
    for name in wanted:
        hits = [topic for topic in stored if topic_matches(topic, name)]
        exact = [topic for topic in hits if topic.lstrip('/') == name.lstrip('/')]
        if len(exact) == 1:
            hits = exact
        if len(hits) > 1:
            raise RecordingError(f'{path}: {name!r} matches several topics {sorted(hits)}; '
                                 'give the full name')
        result[name] = hits[0] if hits else None
    return result


def read_metadata(path: str | Path) -> dict[str, Any]:
    """Return the ``koopman_nav`` metadata record (goal, scenario, ...), {} when absent."""
    from mcap.records import Metadata
    from mcap.stream_reader import StreamReader

    handle, reader, _ = _open_reader(path)
    with handle:
        records: Iterable[Any]
        if _summary(reader) is not None:
            records = reader.iter_metadata()
        else:  # no index: the records as they come, up to the cut
            handle.seek(0)
            records = StreamReader(handle).records
        try:
            for record in records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return {k: json.loads(v) for k, v in record.metadata.items()}
        except Exception:  # noqa: BLE001 (a truncated end, or unparsable values)
            return {}
    return {}


def cdr_messages(path: str | Path, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
    """
    Yield (topic, type name, log time [ns], CDR bytes) of the messages of ``topics``.

    Names as :func:`topic_matches` takes them (None: all); in log-time order (file order in a
    file without summary, see :func:`is_complete`).
    :func:`koopman_nav.nodes.mcap_io.read_messages` deserialises them.
    """
    wanted = None if topics is None else list(topics)
    for schema, channel, message in _iter_records(path):
        if wanted is not None and not any(topic_matches(channel.topic, name)
                                          for name in wanted):
            continue
        if channel.message_encoding != MESSAGE_ENCODING or schema is None:
            raise RecordingError(f'{path}: {channel.topic} is encoded '
                                 f'{channel.message_encoding!r}, expected cdr')
        yield channel.topic, schema.name, message.log_time, message.data


def summarise(path: str | Path) -> dict[str, Any]:
    """Return {'topics': {topic: {'type', 'count'}}, 'messages', 'duration_s', 'bytes'}."""
    handle, reader, _ = _open_reader(path)
    with handle:
        summary = _summary(reader)
    if summary is None or summary.statistics is None:
        raise RecordingError(f'{path}: no summary (was the recording closed?)')
    stats = summary.statistics
    topics = {channel.topic: {'type': summary.schemas[channel.schema_id].name,
                              'count': int(stats.channel_message_counts.get(cid, 0))}
              for cid, channel in summary.channels.items()}
    return {'topics': topics, 'messages': int(stats.message_count),
            'duration_s': (stats.message_end_time - stats.message_start_time) * 1e-9,
            'bytes': Path(path).stat().st_size}


def format_summary(info: Mapping[str, Any]) -> list[str]:
    """Return lines like ``ros2 bag info``'s topic table."""
    lines = [f"messages: {info['messages']}, duration: {info['duration_s']:.1f} s, "
             f"size: {info['bytes'] / 1e6:.2f} MB"]
    for topic, item in sorted(info['topics'].items()):
        lines.append(f"  {topic:<28} {item['type']:<40} {item['count']:>7}")
    return lines
