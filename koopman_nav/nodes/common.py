"""What every koopman_nav node shares: the Jazzy main(), read-only parameter declaration."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor

WARN_PERIOD_S = 1.0  # [s] throttle of repeated warnings


def declare(node: Node, extra: Mapping[str, tuple[object, str]],
            groups: Sequence[tuple[str, object]] = ()) -> dict[str, object]:
    """Declare the node's parameters read-only and return {name: value}.

    Args
    ----
    extra: name -> (default, description) of the node's own parameters.
    groups: (prefix, defaults) pairs; every field of the dataclass instance ``defaults`` is
        declared as ``prefix.field`` with its value as the default (tuples as lists, as ROS
        parameters hold arrays).
    """
    declared = [(name, default, text) for name, (default, text) in extra.items()]
    for prefix, defaults in groups:
        declared += [(f'{prefix}.{f.name}', getattr(defaults, f.name),
                      f'{type(defaults).__name__}.{f.name}') for f in fields(defaults)]
    parameters = node.declare_parameters('', [
        (name, list(value) if isinstance(value, tuple) else value,
         ParameterDescriptor(description=text, read_only=True))
        for name, value, text in declared])
    return {parameter.name: parameter.value for parameter in parameters}


def run(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run one node until shutdown, the Jazzy way (rclpy.init returns None there)."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
