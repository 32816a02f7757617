"""Spinning a node until Ctrl-C or shutdown: the one loop every UniContact node main()
uses (perception, planner, control), ros2/demos style."""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

GIL_SWITCH_INTERVAL_S = 2e-4  # Python's default is 5e-3


def spin_until_shutdown(node, threads: int | None = None) -> None:
    """Spin `node` (threads: a MultiThreadedExecutor of that many, else rclpy's default
    single-threaded one) until Ctrl-C or an external shutdown, which return normally.
    So does the Ctrl-C race where the context shuts down while the executor builds its
    wait set (RCLError "context is not valid", rclpy#398); any other RCLError raises."""
    try:
        if threads is None:
            rclpy.spin(node)
        else:
            # The executor's Python wait loop would hold the GIL for up to a switch
            # interval (5 ms) each time a worker's torch / numpy call gives it up: the
            # workers' compute ran several times slower (docs/benchmarks.md).
            sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():
            raise
