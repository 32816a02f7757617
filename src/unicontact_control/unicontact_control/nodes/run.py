"""The `main()` of the control nodes (ros2/demos style): spin until Ctrl-C or shutdown; a
bad parameter exits with status 2 and a one-line message."""

from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from .params import ParameterError


def run_node(node_class, name: str, args=None, threads: int | None = None) -> int:
    """Construct and spin one node; threads: a MultiThreadedExecutor of that many, else
    rclpy's default single-threaded one."""
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        if threads is None:
            rclpy.spin(node)
        else:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():  # not the Ctrl-C race (the context shut down under spin, rclpy#398)
            raise
    except (ParameterError, ParameterException) as exc:
        print(f"{name}: bad parameters: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
