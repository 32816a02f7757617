"""unicontact_perception.nodes.toolkit in process: the parameter spec (types, ranges,
choices, validators, list elements, unset typed parameters) and run_node's exit status 2
naming the bad parameter. The nodes' own bad params files: the node test modules."""

from __future__ import annotations

import contextlib

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from unicontact_perception.nodes.toolkit import (JOINT_STATE_QOS, Param,  # noqa: E402
                                                 ParameterError, UniContactNode,
                                                 declare_parameters, run_node)


@contextlib.contextmanager
def node_with(**overrides):
    """A node whose parameter overrides are `overrides` (what a params file would set)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("toolkit_probe", context=context, start_parameter_services=False,
                             parameter_overrides=[Parameter(k, value=v)
                                                  for k, v in overrides.items()])
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _positive(value) -> None:
    if value <= 0:
        raise ValueError("must be positive")


SPECS = (Param("period_s", 1.0, "a period [s]", 0.1, 10.0),
         Param("count", 3, "a count", 1, 10),
         Param("mode", "a", "a mode", choices=("a", "b")),
         Param("gain", 2.0, "a gain", validate=_positive),
         Param("scale", 0.5, "a number", 0.0, 1.0, dynamic_typing=True),
         Param("limits", [0.0, 0.0], "two angles", [-1.0, -2.0], [1.0, 2.0],
               dynamic_typing=True, length=2),
         Param("pose", Parameter.Type.DOUBLE_ARRAY, "optional"))


def test_defaults_and_an_unset_typed_parameter():
    with node_with() as node:
        assert declare_parameters(node, SPECS) == {
            "period_s": 1.0, "count": 3, "mode": "a", "gain": 2.0, "scale": 0.5,
            "limits": [0.0, 0.0], "pose": None}
        assert node.describe_parameter("count").integer_range[0].to_value == 10
        assert node.describe_parameter("period_s").read_only


def test_dynamic_typing_takes_an_integer_for_a_float():
    with node_with(scale=1, limits=[1, -2]) as node:
        values = declare_parameters(node, SPECS)
    assert values["scale"] == 1.0 and isinstance(values["scale"], float)
    assert values["limits"] == [1.0, -2.0]


@pytest.mark.parametrize("name, value, reason", [
    ("period_s", 20.0, ""),                       # rclpy's range refusal
    ("period_s", 2, ""),                          # typed: an integer is not a double
    ("count", "many", ""),
    ("mode", "c", "must be one of"),
    ("gain", -1.0, "must be positive"),
    ("scale", "fast", "must be a number"),
    ("scale", 1.5, "out of range"),               # rclpy's, dynamic typing or not
    ("scale", 2, "2.0 outside [0.0, 1.0]"),       # an integer: rclpy leaves it to the spec
    ("limits", [0.0, 3.0], "[1] = 3.0 outside"),
    ("limits", [0.0], "needs 2 values"),
])
def test_a_bad_value_names_its_parameter(name, value, reason):
    with node_with(**{name: value}) as node:
        with pytest.raises(ParameterError, match=f"parameter '{name}'") as info:
            declare_parameters(node, SPECS)
    assert reason in str(info.value)


def test_joint_state_profile_is_best_effort():
    from rclpy.qos import ReliabilityPolicy

    # matches reliable and best-effort publishers alike
    assert JOINT_STATE_QOS.reliability == ReliabilityPolicy.BEST_EFFORT


class _BadNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("toolkit_bad_node", SPECS)


def test_run_node_exits_2_naming_the_parameter(capsys):
    assert run_node(_BadNode, ["--ros-args", "-p", "count:=99"]) == 2
    assert not rclpy.ok()
    err = capsys.readouterr().err
    assert "invalid parameters" in err and "'count'" in err
