"""A callback that raises logs the error (once a second at most) and the node goes on."""

import inspect

from koopman_nav.nodes.common import guarded, WARN_PERIOD_S
import pytest
from ros_helpers import spin_until

pytestmark = pytest.mark.graph


class _Logger:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)


class _Node:
    """What guarded() uses of a node: its context and its logger."""

    def __init__(self, context):
        self.context = context
        self.logger = _Logger()

    def get_logger(self):
        return self.logger


def test_an_exception_is_logged_once_a_period_and_the_message_dropped(context, monkeypatch):
    import koopman_nav.nodes.common as common

    node = _Node(context)
    calls = []

    def on_message(msg):
        calls.append(msg)
        if msg == 'bad':
            raise RuntimeError('malformed')

    callback = guarded(node, on_message)
    clock = [100.0]
    monkeypatch.setattr(common.time, 'monotonic', lambda: clock[0])
    assert callback('good') is None and callback('bad') is None
    callback('bad')  # within the period: not logged
    clock[0] += WARN_PERIOD_S
    callback('bad')
    assert calls == ['good', 'bad', 'bad', 'bad']
    assert len(node.logger.errors) == 2
    assert "on_message failed and was skipped: RuntimeError('malformed')" in node.logger.errors[0]
    assert '1 more failures since the last report' in node.logger.errors[1]


def test_the_callback_keeps_its_signature_for_the_message_info(context):
    def with_info(msg, info):
        pass

    assert len(inspect.signature(guarded(_Node(context), with_info)).parameters) == 2


def test_an_exception_while_shutting_down_is_raised(context):
    def on_message(msg):
        raise RuntimeError('context invalid')

    callback = guarded(_Node(context), on_message)
    context.try_shutdown()
    with pytest.raises(RuntimeError):
        callback('any')


def test_a_node_survives_a_callback_that_raises(context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    node = rclpy.create_node('guarded_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received = []

    def on_message(msg, info):
        received.append(info is not None)
        raise ValueError(msg.data)

    node.create_subscription(String, 'guarded_probe', guarded(node, on_message), 10)
    publisher = node.create_publisher(String, 'guarded_probe', 10)
    try:
        for _ in range(3):
            publisher.publish(String(data='bad'))
        spin_until(executor, lambda: len(received) >= 3, 'three messages')
        assert received == [True, True, True]  # the message info was passed
        publisher.publish(String(data='bad again'))
        spin_until(executor, lambda: len(received) >= 4, 'the node still taking messages')
    finally:
        executor.shutdown()
        node.destroy_node()
