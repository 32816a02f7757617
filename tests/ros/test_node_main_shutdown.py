"""The node main()s (one entry: unicontact_perception.nodes.toolkit.run_node) end cleanly when
Ctrl-C shuts the context down under a spinning executor (rclpy raises RCLError "context
is not valid" from the wait set then; rclpy#398, seen once in the demo), and still raise
an RCLError that is not that race."""

from __future__ import annotations

import sys

import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from unicontact_perception.nodes.toolkit import GIL_SWITCH_INTERVAL_S


@pytest.fixture(autouse=True)
def _keep_switch_interval():
    """main() sets the process's GIL switch interval for its executor (nodes/toolkit.py);
    here that process is pytest's, whose later ROS clients must not inherit it."""
    before = sys.getswitchinterval()
    yield
    sys.setswitchinterval(before)


class _Probe(Node):
    def __init__(self) -> None:
        super().__init__("shutdown_race_probe")


def _entry(which: str, monkeypatch):
    """One node main() of each package, with its node class replaced by the probe."""
    if which == "planner":
        import unicontact_planner.nodes.refinement_node as module
        cls = "RefinementNode"
    elif which == "control":
        import unicontact_control.nodes.joint_command_node as module
        cls = "JointCommandNode"
    else:
        import unicontact_perception.nodes.segmentation_node as module
        cls = "SegmentationNode"
    monkeypatch.setattr(module, cls, _Probe)
    return lambda: module.main(args=[])


@pytest.mark.parametrize("which", ["planner", "control", "perception"])
def test_spin_error_after_shutdown_is_a_clean_exit(which, monkeypatch):
    def spin_until_context_dies(self, *args, **kwargs):
        rclpy.shutdown()   # what the SIGINT handler does, from under the executor
        raise _rclpy.RCLError("failed to initialize wait set: the given context is not valid")

    monkeypatch.setattr(MultiThreadedExecutor, "spin", spin_until_context_dies)
    sys.setswitchinterval(5e-3)
    assert _entry(which, monkeypatch)() == 0
    assert not rclpy.ok()
    # every node's executor spins at the short GIL switch interval (nodes/toolkit.py)
    assert sys.getswitchinterval() == pytest.approx(GIL_SWITCH_INTERVAL_S)


@pytest.mark.parametrize("which", ["planner", "control", "perception"])
def test_spin_error_with_a_live_context_propagates(which, monkeypatch):
    def spin_failing(self, *args, **kwargs):
        raise _rclpy.RCLError("some other rcl failure")

    monkeypatch.setattr(MultiThreadedExecutor, "spin", spin_failing)
    with pytest.raises(_rclpy.RCLError, match="other"):
        _entry(which, monkeypatch)()
    assert not rclpy.ok()   # shut down on the way out all the same
