"""The `main()` of the control nodes (ros2/demos style): spin until Ctrl-C or shutdown; a
bad parameter exits with status 2 and a one-line message."""

from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import ParameterException

from unicontact_perception.nodes.spin import spin_until_shutdown

from .params import ParameterError


def run_node(node_class, name: str, args=None, threads: int | None = None) -> int:
    """Construct and spin one node; threads: a MultiThreadedExecutor of that many, else
    rclpy's default single-threaded one."""
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        spin_until_shutdown(node, threads)
    except (ParameterError, ParameterException) as exc:
        print(f"{name}: bad parameters: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
