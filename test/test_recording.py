"""
ROS 2 MCAP recording (koopman_nav.recording) and offline replay (koopman_nav.replay).

Every file written here is read back with an independent reader: the ``mcap`` package's reader
with ``mcap_ros2``'s decoder, which builds its CDR decoder from the schema text alone (no
rclpy), as Foxglove does.
"""

from dataclasses import replace
import json
import os
import subprocess
import sys
import time

from conftest import REPO_ROOT
from koopman_nav import recording
from koopman_nav.evaluate import load_configs
from koopman_nav.launch import read_record, record_figures
from koopman_nav.nodes import mcap_io
from koopman_nav.replay import format_result
from koopman_nav.replay import main as replay_main
from koopman_nav.replay import record_scenario, replay
from koopman_nav.sim import load_scenario
import numpy as np
import pytest
from ros_helpers import DEADLINE_S, spin_until
import yaml

SCENARIO = REPO_ROOT / 'config' / 'scenarios' / 'head_on.yaml'
REPLAY_STEPS = 40  # [periods] of the recorded headless flights (8 s at Ts = 0.2 s)
# Same parameters, same inputs: the replay is the recording's computation again. A solver's
# wall-clock budget (OSQP's time_limit_s; DAQP, the default, has none) is the one input that is
# not recorded, so these tests lift it (a busy machine could make a plan fall back in one run
# and not in the other).
SAME_RUN_TOLERANCE_M_S = 1e-9


def _independent(path):
    """(header, summary, [(schema name, topic, log time, decoded)]) through mcap + mcap_ros2."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        header, summary = reader.get_header(), reader.get_summary()
        messages = [(schema.name, channel.topic, message.log_time, decoded)
                    for schema, channel, message, decoded in reader.iter_decoded_messages()]
    return header, summary, messages


def _cloud_points(decoded):
    """Return x y z (N, 3) of a PointCloud2 decoded by mcap_ros2 (plain namespace objects)."""
    offsets = {f.name: f.offset for f in decoded.fields}
    layout = np.dtype({'names': ['x', 'y', 'z'], 'formats': ['<f4'] * 3,
                       'offsets': [offsets[n] for n in 'xyz'], 'itemsize': decoded.point_step})
    records = np.frombuffer(bytes(decoded.data), dtype=np.uint8).view(layout)
    return np.stack([records[n] for n in 'xyz'], axis=1)


@pytest.fixture(scope='module')
def exact_configs():
    """Return the parameter file's configs with the solver's time budget lifted (see above)."""
    configs = load_configs()
    return replace(configs, mpc=replace(configs.mpc, time_limit_s=10.0))


@pytest.fixture(scope='module')
def flight(tmp_path_factory, exact_configs):
    """Fly head_on headless, recorded as MCAP: (path, counts)."""
    path = tmp_path_factory.mktemp('flight') / 'head_on.mcap'
    counts = record_scenario(SCENARIO, path, exact_configs, max_steps=REPLAY_STEPS)
    return path, counts


# --- definitions and topic names ------------------------------------------------------------

@pytest.mark.parametrize('type_name', sorted(set(recording.GRAPH_TOPICS.values())))
def test_every_definition_decodes_its_message(type_name):
    """The ros2msg text of every recorded type is complete: mcap_ros2 decodes rclpy's CDR."""
    if type_name.startswith('tf2_msgs/'):
        pytest.importorskip('tf2_msgs', reason='tf2_msgs is not in the venv (no tf2 on PyPI)')
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import serialize_message

    text = recording.message_definition(type_name)
    assert recording.DEFINITION_SEPARATOR + '\nMSG: ' in text or type_name.endswith(
        ('String', 'Twist'))
    schema = Schema(id=1, name=type_name, encoding='ros2msg', data=text.encode())
    decoder = DecoderFactory().decoder_for('cdr', schema)
    message = recording.message_class(type_name)()
    decoder(serialize_message(message))  # raises on a missing or wrong dependency


def test_definitions_name_dependencies_as_rosbag2_does():
    text = recording.message_definition('nav_msgs/msg/Odometry')
    names = [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    assert names[:3] == ['std_msgs/Header', 'builtin_interfaces/Time',
                         'geometry_msgs/PoseWithCovariance']
    assert len(names) == len(set(names))  # each once
    assert {'geometry_msgs/Vector3', 'geometry_msgs/Quaternion'} <= set(names)


@pytest.mark.parametrize('recorded, wanted, matches', [
    ('/cmd_vel', 'cmd_vel', True), ('/cmd_vel', '/cmd_vel', True),
    ('/uav1/cmd_vel', 'cmd_vel', True), ('/uav1/cmd_vel', '/cmd_vel', False),
    ('/my_cmd_vel', 'cmd_vel', False), ('/lidar/points', 'points', True),
    ('/lidar/points', 'lidar/points', True)])
def test_topic_names_match_with_or_without_namespace(recorded, wanted, matches):
    assert recording.topic_matches(recorded, wanted) is matches


# --- writing and reading back ---------------------------------------------------------------

def test_written_file_reads_back_with_an_independent_reader(tmp_path):
    from koopman_nav import ros_conversions as conv

    rng = np.random.default_rng(7)
    clouds = [rng.normal(size=(50 + k, 3)).astype(np.float32) for k in range(4)]
    path = tmp_path / 'small.mcap'
    with mcap_io.McapRecorder(path, metadata={'goal': [1.0, 2.0, 3.0]}) as recorder:
        for k, points in enumerate(clouds):
            t = 0.2 * k
            recorder.write(recording.LIDAR_TOPIC, conv.points_to_cloud(points, 'lidar', t),
                           int(t * 1e9))
            for j in range(10):  # odometry at 50 Hz
                recorder.write('/' + recording.ODOM_TOPIC, conv.odometry_from_state(
                    [k + 0.1 * j, 0.0, 2.0], [1.0, 0.0, 0.0], [0, 0, 0, 1], t + 0.02 * j),
                    int((t + 0.02 * j) * 1e9))
            recorder.write(recording.CMD_TOPIC, conv.velocity_to_twist([1.0, -0.5, 0.25]),
                           int(t * 1e9) + 1000)
    header, summary, messages = _independent(path)
    assert header.profile == 'ros2'
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {'/lidar/points', '/uav/odom', '/cmd_vel'}
    assert all(c.message_encoding == 'cdr' for c in channels.values())
    assert all(s.encoding == 'ros2msg' for s in summary.schemas.values())
    types = {c.topic: summary.schemas[c.schema_id].name for c in channels.values()}
    assert types == {'/lidar/points': 'sensor_msgs/msg/PointCloud2',
                     '/uav/odom': 'nav_msgs/msg/Odometry', '/cmd_vel': 'geometry_msgs/msg/Twist'}
    counts = {channels_topic: summary.statistics.channel_message_counts[c.id]
              for channels_topic, c in channels.items()}
    assert counts == {'/lidar/points': 4, '/uav/odom': 40, '/cmd_vel': 4}
    assert summary.statistics.message_count == 48
    decoded_clouds = [d for name, topic, _, d in messages if topic == '/lidar/points']
    for points, decoded in zip(clouds, decoded_clouds):
        assert decoded.header.frame_id == 'lidar' and decoded.width == len(points)
        np.testing.assert_array_equal(_cloud_points(decoded), points)
    odometry = [d for _, topic, _, d in messages if topic == '/uav/odom']
    assert odometry[13].pose.pose.position.x == pytest.approx(1.3)
    assert odometry[13].header.stamp.sec == 0 and odometry[13].child_frame_id == 'base_link'
    twist = next(d for _, topic, _, d in messages if topic == '/cmd_vel')
    assert (twist.linear.x, twist.linear.y, twist.linear.z) == (1.0, -0.5, 0.25)
    # koopman_nav's own reader (rclpy's deserialiser) agrees, and the metadata is there.
    ours = list(mcap_io.read_messages(path, [recording.LIDAR_TOPIC]))
    assert [m.type_name for m in ours] == ['sensor_msgs/msg/PointCloud2'] * 4
    np.testing.assert_array_equal(conv.cloud_to_array(ours[2].message), clouds[2])
    assert recording.read_metadata(path) == {'goal': [1.0, 2.0, 3.0]}
    info = recording.summarise(path)
    assert info['messages'] == 48 and info['topics']['/uav/odom']['count'] == 40


def test_ros2_bag_play_gets_the_publishers_qos_and_info_the_distro(tmp_path, monkeypatch):
    """
    Check the rosbag2 parts of a file: each channel's offered QoS and the BagMetadata record.

    ``ros2 bag play`` republishes a topic with its channel's ``offered_qos_profiles``: the LiDAR
    best effort, the latched mission report transient local (under a namespace too), the rest
    reliable; ``ros2 bag info`` names the distro from the ``rosbag2`` record.
    """
    from mcap.reader import make_reader

    monkeypatch.setenv('ROS_DISTRO', 'jazzy')
    path = tmp_path / 'qos.mcap'
    with recording.McapRecorder(path) as recorder:
        for topic, type_name in (('/uav1/lidar/points', 'sensor_msgs/msg/PointCloud2'),
                                 ('/uav1/sim/mission', 'std_msgs/msg/String'),
                                 ('/uav1/uav/odom', 'nav_msgs/msg/Odometry')):
            recorder.write(topic, b'\x00\x01\x00\x00', 1, type_name=type_name)
    with path.open('rb') as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        records = {record.name: record.metadata for record in reader.iter_metadata()}
    offered = {c.topic: yaml.safe_load(c.metadata['offered_qos_profiles'])[0]
               for c in summary.channels.values()}
    assert {topic: (qos['reliability'], qos['durability']) for topic, qos in offered.items()} == {
        '/uav1/lidar/points': ('best_effort', 'volatile'),
        '/uav1/sim/mission': ('reliable', 'transient_local'),
        '/uav1/uav/odom': ('reliable', 'volatile')}
    assert all(qos['liveliness'] == 'automatic' and qos['deadline']['sec'] == 9223372036
               for qos in offered.values())
    bag = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    assert bag['version'] == 9 and bag['storage_identifier'] == 'mcap'
    assert bag['ros_distro'] == 'jazzy' and bag['relative_file_paths'] == ['qos.mcap']
    assert recording.read_metadata(path) == {}  # the mission record stays separate


def test_a_file_that_is_not_mcap_is_refused_with_the_reason(tmp_path):
    bad = tmp_path / 'notes.mcap'
    bad.write_text('not a recording\n')
    with pytest.raises(recording.RecordingError, match='not an MCAP file'):
        list(mcap_io.read_messages(bad))
    with pytest.raises(recording.RecordingError, match='cannot open'):
        recording.file_topics(tmp_path / 'missing.mcap')


# --- figures --------------------------------------------------------------------------------

def test_mission_figures_are_drawn_from_an_mcap(flight, tmp_path):
    path, counts = flight
    rows = read_record(path)  # the launcher's reader takes .mcap too
    assert len(rows) == counts['/sim/mission']
    assert [row['time_s'] for row in rows] == sorted(row['time_s'] for row in rows)
    assert all(len(row['obstacles']) == 1 for row in rows)  # head_on: one obstacle
    assert any(row['predictions'] for row in rows)
    assert rows[-1]['command'] is not None
    written = record_figures(rows, load_scenario(SCENARIO), tmp_path / 'figures')
    assert [p.name for p in written] == ['trajectory_3d.png', 'distance.png',
                                         'avoidance_top.png']
    assert all(p.stat().st_size > 10_000 for p in written)


# --- replay ---------------------------------------------------------------------------------

@pytest.mark.parametrize('align', ['node', 'receipt'])
def test_replay_reproduces_the_recorded_commands(flight, exact_configs, align):
    path, counts = flight
    result = replay(path, exact_configs, align=align)
    data = result.comparison()
    assert data['commands'] == counts['/cmd_vel'] == REPLAY_STEPS
    assert data['compared'] == REPLAY_STEPS and data['stale'] == 0
    assert result.counts['scans_processed'] == REPLAY_STEPS
    assert result.counts['detections'] > 0 and result.counts['refits'] > 0
    assert data['max_norm_m_s'] <= SAME_RUN_TOLERANCE_M_S, data
    assert np.abs(result.recorded).max() > 0.5  # the commands are not trivially zero
    if align == 'node':  # the inputs were read off the plan (not a fallback's) and markers
        assert (result.counts['odometry_from_plan'] + result.counts['fallbacks']
                >= REPLAY_STEPS), result.counts
        assert result.counts['tracks_from_markers'] > 0
    table = '\n'.join(format_result(result))
    assert 'RMSE [m/s]' in table and f'{REPLAY_STEPS} compared' in table


def test_replay_with_other_parameters_shows_the_difference(flight, exact_configs):
    """A changed parameter moves the replayed commands: what a user debugging a flight sees."""
    path, _ = flight
    configs = replace(exact_configs, mpc=replace(exact_configs.mpc, safety_margin_m=1.0))
    data = replay(path, configs).comparison()
    assert data['max_norm_m_s'] > 0.05, data


def test_replay_without_commands_runs_one_step_per_scan(tmp_path, exact_configs):
    source = tmp_path / 'full.mcap'
    record_scenario(SCENARIO, source, exact_configs, max_steps=10)
    stripped = tmp_path / 'sensors.mcap'
    with mcap_io.McapRecorder(stripped, metadata=recording.read_metadata(source)) as out:
        for item in mcap_io.read_messages(source, [recording.LIDAR_TOPIC,
                                                   recording.ODOM_TOPIC]):
            out.write(item.topic, item.message, item.log_time_ns)
    result = replay(stripped, exact_configs)
    assert result.recorded is None and result.replayed.shape == (10, 3)
    original = replay(source, exact_configs)
    np.testing.assert_allclose(result.replayed, original.replayed, atol=1e-9)
    assert 'nothing to compare' in '\n'.join(format_result(result))


def test_a_recording_cut_off_without_its_summary_still_replays(flight, exact_configs, tmp_path):
    """
    Check that a recording cut off without its summary still replays.

    A recording that was never closed (killed, disk full) has no summary: it is read record by
    record up to its last complete chunk, as a crashed flight's must be.
    """
    path, _ = flight
    cut = tmp_path / 'cut.mcap'
    data = path.read_bytes()
    cut.write_bytes(data[:len(data) * 2 // 3])
    assert not recording.is_complete(cut) and recording.is_complete(path)
    assert recording.read_metadata(cut)['goal'] == list(load_scenario(SCENARIO).uav.goal)
    result = replay(cut, exact_configs)
    data = result.comparison()
    assert 5 < data['commands'] < REPLAY_STEPS, data
    assert data['max_norm_m_s'] <= SAME_RUN_TOLERANCE_M_S
    assert 'no summary' in format_result(result)[0]


@pytest.mark.process
def test_replay_command_line(flight, tmp_path, capsys):
    path, _ = flight
    out = tmp_path / 'replay.json'
    status = replay_main([str(path), '--json', str(out), '--tolerance', '0.5'])
    printed = capsys.readouterr().out
    assert status == 0, printed
    assert 'max |diff| [m/s]' in printed and 'norm' in printed
    data = json.loads(out.read_text())
    assert data['commands'] == REPLAY_STEPS and set(data['rmse_m_s']) == {'x', 'y', 'z'}
    # As a user runs it: python -m koopman_nav.replay, with a CSV of every command.
    table = tmp_path / 'commands.csv'
    run = subprocess.run([sys.executable, '-m', 'koopman_nav.replay', str(path), '--csv',
                          str(table)], cwd=REPO_ROOT, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert 'RMSE [m/s]' in run.stdout
    rows = np.loadtxt(table, delimiter=',', skiprows=1)
    assert rows.shape == (REPLAY_STEPS, 8) and rows[:, 1].all()


def test_replay_exits_2_on_a_bad_file(tmp_path, capsys):
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'\x89MCAP0\r\n' + b'garbage' * 10)
    assert replay_main([str(bad)]) == 2
    assert 'error:' in capsys.readouterr().err
    assert replay_main([str(tmp_path / 'missing.mcap')]) == 2
    assert 'cannot open' in capsys.readouterr().err
    from koopman_nav import ros_conversions as conv
    odom_only = tmp_path / 'odom_only.mcap'
    with mcap_io.McapRecorder(odom_only) as out:
        out.write(recording.ODOM_TOPIC, conv.odometry_from_state(
            [0, 0, 2], [0, 0, 0], [0, 0, 0, 1], 0.0), 0)
    assert replay_main([str(odom_only)]) == 2
    err = capsys.readouterr().err
    assert "no 'lidar/points' topic" in err and '--lidar-topic' in err


# --- live recording with raw subscriptions ---------------------------------------------------

@pytest.mark.graph
def test_raw_subscriptions_record_a_live_graph(context, tmp_path):
    """
    Check that raw subscriptions record a live graph.

    Publishers in one node, the recorder's raw subscriptions in another: every message is written
    as received, and decodes independently.
    """
    from geometry_msgs.msg import Twist
    from koopman_nav import ros_conversions as conv
    from koopman_nav.nodes.qos import LATCHED_QOS, SENSOR_QOS, STATE_QOS
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    talker = rclpy.create_node('talker', context=context)
    listener = rclpy.create_node('recorder', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(talker)
    executor.add_node(listener)
    publishers = {
        recording.LIDAR_TOPIC: talker.create_publisher(PointCloud2, 'lidar/points', SENSOR_QOS),
        recording.ODOM_TOPIC: talker.create_publisher(Odometry, 'uav/odom', STATE_QOS),
        recording.CMD_TOPIC: talker.create_publisher(Twist, 'cmd_vel', STATE_QOS),
        recording.MISSION_TOPIC: talker.create_publisher(String, 'sim/mission', LATCHED_QOS)}
    path = tmp_path / 'live.mcap'
    recorder = mcap_io.McapRecorder(path)
    topics = {name: recording.GRAPH_TOPICS[name] for name in publishers}
    try:
        mcap_io.subscribe_all(listener, recorder, topics)
        spin_until(executor, lambda: all(p.get_subscription_count() == 1
                                         for p in publishers.values()), 'matching')
        points = np.arange(30, dtype=np.float32).reshape(10, 3)
        sent = 5
        for k in range(sent):
            publishers[recording.LIDAR_TOPIC].publish(conv.points_to_cloud(points + k, 'lidar',
                                                                           0.2 * k))
            publishers[recording.ODOM_TOPIC].publish(conv.odometry_from_state(
                [k, 0, 2], [1, 0, 0], [0, 0, 0, 1], 0.2 * k))
            publishers[recording.CMD_TOPIC].publish(conv.velocity_to_twist([k, 0, 0]))
            publishers[recording.MISSION_TOPIC].publish(String(data=f'{{"k": {k}}}'))
            # Best-effort clouds: give each one its delivery before the next.
            spin_until(executor, lambda k=k: all(recorder.counts.get('/' + t, 0) > k
                                                 for t in topics), f'message {k}')
        spin_until(executor, lambda: all(recorder.counts.get('/' + t, 0) == sent
                                         for t in topics), 'every message recorded')
    finally:
        recorder.close()
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()
    _, summary, messages = _independent(path)
    counts = {c.topic: summary.statistics.channel_message_counts[c.id]
              for c in summary.channels.values()}
    assert counts == {'/' + t: sent for t in topics}
    clouds = [d for _, topic, _, d in messages if topic == '/lidar/points']
    np.testing.assert_array_equal(_cloud_points(clouds[3]), points + 3)
    assert [d.data for _, t, _, d in messages if t == '/sim/mission'][-1] == '{"k": 4}'


# --- the launcher ---------------------------------------------------------------------------

@pytest.mark.process
@pytest.mark.slow
def test_launcher_records_mcap_and_the_replay_agrees(tmp_path):
    """
    Check ``--record x.mcap`` of a lockstep mission in processes under the namespace /uav1.

    Every graph topic is recorded under it, the figures are drawn from it, and the replay of its
    LiDAR and odometry (by the plain names) is close to the commands the graph sent.
    """
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(os.getpid() % 90 + 10)
    bag = tmp_path / 'mission.mcap'
    figures = tmp_path / 'figures'
    start = time.monotonic()
    result = subprocess.run(
        [sys.executable, '-m', 'koopman_nav.launch', '--scenario', str(SCENARIO),
         '--lockstep', '--namespace', '/uav1', '--record', str(bag), '--figures', str(figures),
         '--timeout', str(4 * DEADLINE_S)],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=6 * DEADLINE_S)
    output = result.stdout + result.stderr
    # The recording is under test, not the mission (test_graph.py checks that): any outcome
    # of a mission that ran (exit 0 or 1) is recorded; 1 of about 10 runs here on a loaded
    # machine ended otherwise than at the goal.
    assert result.returncode in (0, 1), output[-4000:]
    assert '[launch] outcome:' in output, output[-4000:]
    assert time.monotonic() - start < 6 * DEADLINE_S
    info = recording.summarise(bag)
    for topic in (recording.LIDAR_TOPIC, recording.ODOM_TOPIC, recording.CMD_TOPIC,
                  recording.DETECTIONS_TOPIC, recording.TRACKS_TOPIC, recording.TRUTH_TOPIC,
                  recording.MISSION_TOPIC, recording.MARKERS_TOPIC,
                  recording.DIAGNOSTICS_TOPIC):
        assert info['topics'].get('/uav1/' + topic, {}).get('count', 0) > 0, (topic, info)
    assert sorted(p.name for p in figures.glob('*.png')) == [
        'avoidance_top.png', 'distance.png', 'trajectory_3d.png']
    result = replay(bag, load_configs())
    data = result.comparison()
    assert data['compared'] >= 0.8 * data['commands'], data
    assert result.counts['odometry_from_plan'] >= 0.8 * data['compared'], result.counts
    # The inputs the node used are read off its plan, markers and detections; measured here:
    # 90 of 91 and 120 of 121 within 1e-3 m/s. A command whose inputs stay unidentified can
    # part by up to v_max (one did by 2 m/s), so no RMSE bound: most agree, the median exactly.
    assert data['within_agreement'] >= 0.8 * data['compared'], data
    assert data['median_norm_m_s'] <= 1e-3, data
