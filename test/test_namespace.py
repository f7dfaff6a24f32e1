"""The graph under a namespace: every topic, service and node of koopman_nav moves with it."""

from pathlib import Path

import pytest
from ros_helpers import spin_until

pytestmark = pytest.mark.graph
SCENARIO = Path(__file__).resolve().parent.parent / 'config' / 'scenarios' / 'head_on.yaml'
NAMESPACE = '/uav1'
# Global by ROS convention (koopman_nav.nodes.topics): the rest must lie under the namespace,
# /tf and /tf_static too once remapped as the launch file and the launcher start the nodes.
GLOBAL_TOPICS = {'/rosout', '/parameter_events', '/clock'}


def test_every_topic_service_and_node_lies_under_the_namespace(context):
    from koopman_nav.nodes.koopman_mpc_node import KoopmanMpcNode
    from koopman_nav.nodes.perception_node import PerceptionNode
    from koopman_nav.nodes.px4_bridge_node import Px4BridgeNode
    from koopman_nav.nodes.simulator_node import SimulatorNode
    from koopman_nav.nodes.tracker_node import TrackerNode
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from koopman_nav.nodes.topics import TF_REMAPPINGS

    remaps = [arg for source, target in TF_REMAPPINGS for arg in ('-r', f'{source}:={target}')]

    def make(node_type, *overrides):
        return node_type(context=context, namespace=NAMESPACE, cli_args=['--ros-args', *remaps],
                         parameter_overrides=list(overrides))

    nodes = [make(SimulatorNode, Parameter('scenario', value=str(SCENARIO)),
                  Parameter('lidar.horizontal_samples', value=360)),
             make(PerceptionNode), make(TrackerNode), make(KoopmanMpcNode),
             # a port nobody uses: the bridge only listens
             make(Px4BridgeNode, Parameter('bridge.connection', value='udpin:127.0.0.1:0'))]
    probe = rclpy.create_node('probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    for node in nodes + [probe]:
        executor.add_node(node)
    expected = {'/uav1/cmd_vel', '/uav1/uav/odom', '/uav1/lidar/points',
                '/uav1/obstacles/detections', '/uav1/obstacles/tracks', '/uav1/sim/mission',
                '/uav1/px4_bridge/state', '/uav1/diagnostics', '/uav1/koopman_mpc/plan'}
    try:
        spin_until(executor, lambda: expected <= {name for name, _ in
                                                  probe.get_topic_names_and_types()},
                   'the namespaced topics')
        topics = {name for name, _ in probe.get_topic_names_and_types()}
        services = {name for name, _ in probe.get_service_names_and_types()}
        graph_nodes = probe.get_node_names_and_namespaces()
    finally:
        executor.shutdown()
        for node in nodes + [probe]:
            node.destroy_node()
    outside = {t for t in topics - GLOBAL_TOPICS if not t.startswith(NAMESPACE + '/')}
    assert not outside, f'topics outside {NAMESPACE}: {sorted(outside)}'
    ours = {s for s in services if not s.startswith('/probe/')}
    assert ours and all(s.startswith(NAMESPACE + '/') for s in ours), sorted(ours)
    names = {(name, ns) for name, ns in graph_nodes if name != 'probe'}
    assert names == {(n, NAMESPACE) for n in ('simulator', 'perception_module',
                                              'obstacle_tracker', 'koopman_mpc',
                                              'px4_bridge')}
