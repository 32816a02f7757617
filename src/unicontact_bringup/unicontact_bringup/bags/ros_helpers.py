"""Small rclpy helpers for the bag tools: QoS from a recorded profile, waiting on futures."""

from __future__ import annotations

import threading


def make_qos(profile: dict | None, reliable: bool = False, min_depth: int = 1):
    """rclpy QoSProfile from a rosbag2 v9 profile dict (None: reliable, volatile, depth 10).
    reliable=True publishes reliable whatever was recorded (matches every subscriber)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    p = profile or {}
    depth = max(min_depth, int(p.get("depth", 10) or 10))
    rel = ReliabilityPolicy.RELIABLE if reliable or p.get("reliability") != "best_effort" \
        else ReliabilityPolicy.BEST_EFFORT
    dur = DurabilityPolicy.TRANSIENT_LOCAL if p.get("durability") == "transient_local" \
        else DurabilityPolicy.VOLATILE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel,
                      durability=dur)


def wait_future(future, timeout_s: float):
    """The future's result, or None after timeout_s [s] (the executor spins elsewhere)."""
    done = threading.Event()
    future.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout_s):
        return None
    return future.result()
