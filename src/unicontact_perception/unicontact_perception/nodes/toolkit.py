"""The node toolkit every UniContact node uses (perception, planner, control).

- `Param` / `declare_parameters(node, specs)`: a declarative, frozen parameter spec (name,
  default, type from the default, range or choices, validator, description) declared with
  a ParameterDescriptor; a value the node cannot run with raises ParameterError naming
  the parameter, and `run_node` turns that into a one-line message and exit status 2.
- `UniContactNode(name, params)`: an rclpy Node whose parameters are declared from a
  spec at construction (`self.p`: name -> value).
- `run_node(node_factory, args)`: rclpy init, spin until Ctrl-C or an external shutdown,
  destroy, rclpy.try_shutdown() (ros2/examples Jazzy style).
- The shared QoS profiles (below) and `relative(name)`.

Names: nodes use relative topic / service names ("unicontact/object", "joint_states"), so
a node in the root namespace has exactly the names of interfaces.md §3 and one started
with `--ros-args -r __ns:=/robot2` has them under /robot2, without remaps. /diagnostics
stays absolute (DIAGNOSTICS_TOPIC).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

__all__ = ["Param", "ParameterError", "declare_parameters", "UniContactNode", "run_node",
           "relative",
           "RELIABLE", "COMMAND_QOS", "CAMERA_QOS", "CAMERA_QOS_RELIABLE",
           "JOINT_STATE_QOS", "LATCHED_QOS", "DIAGNOSTICS_TOPIC", "GIL_SWITCH_INTERVAL_S"]

# ----- QoS ---------------------------------------------------------------------------
def _keep_last(depth: int, reliability: ReliabilityPolicy,
               durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


# Services, commands, diagnostics, state publishers: reliable, volatile, keep last 10
# (rclpy's default profile, spelled out so every node says the same).
RELIABLE = _keep_last(10, ReliabilityPolicy.RELIABLE)
# Arm / gripper JointTrajectory commands: a lost command would be a silent no-op.
COMMAND_QOS = RELIABLE
# Camera clouds: SensorDataQoS (best effort) with depth 1, only the newest frame matters.
CAMERA_QOS = _keep_last(1, qos_profile_sensor_data.reliability,
                        qos_profile_sensor_data.durability)
# For reliable camera publishers: a best-effort 8 MB QHD sample is often lost whole over
# UDP loopback with Fast DDS defaults (one lost fragment drops it).
CAMERA_QOS_RELIABLE = _keep_last(1, ReliabilityPolicy.RELIABLE,
                                 qos_profile_sensor_data.durability)
# Every /joint_states subscriber: best effort, because a best-effort subscription matches
# reliable publishers (joint_state_broadcaster, sim_arm_driver) and best-effort ones
# (some drivers, bag replays) alike, where a reliable one would not match the latter. The
# state is a stream whose newest sample is all a node uses; a lost one is covered by the
# next and the staleness limit (joint_state_max_age_s) catches a silent publisher.
JOINT_STATE_QOS = _keep_last(10, ReliabilityPolicy.BEST_EFFORT)
# Static / latched outputs (the segmented object and its scene, markers): a late joiner
# gets the newest one.
LATCHED_QOS = _keep_last(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
# Absolute on purpose: diagnostic aggregators and rqt_robot_monitor read the one global
# /diagnostics; each status names its node by its fully qualified name, so nodes in
# several namespaces stay apart there.
DIAGNOSTICS_TOPIC = "/diagnostics"


def relative(name: str) -> str:
    """`name` without its leading '/': resolved in the node's namespace (interfaces.md
    §3 spells the root-namespace names absolute)."""
    return name.lstrip("/")


# ----- parameters ----------------------------------------------------------------------
class ParameterError(ValueError):
    """A parameter value the node cannot run with (start-up exits with status 2)."""


@dataclass(frozen=True)
class Param:
    """One parameter. The type is the default's (bool, int, float, str, list); a default
    that is a `Parameter.Type` declares it without a value (None when unset). lo / hi:
    inclusive range of a number, or of every element of a list of numbers (then `length`
    fixes the list's size); choices: allowed strings; validate(value) raises ValueError
    with the reason; dynamic_typing: a float parameter also takes an integer (`1` in a
    params file where 1.0 is meant) and returns it as a float."""

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    validate: Callable[[Any], None] | None = None
    read_only: bool = True
    dynamic_typing: bool = False
    length: int | None = None

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only, dynamic_typing=self.dynamic_typing)
        if self.choices:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        if self.lo is not None and not isinstance(self.default, (list, tuple)):
            if isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
            elif isinstance(self.default, int) and not isinstance(self.default, bool):
                d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi),
                                                step=1)]
        return d

    def check(self, value: Any) -> Any:
        """The value the node uses; raises ValueError (the reason) when it cannot."""
        if isinstance(self.default, float) and self.dynamic_typing:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{value!r} must be a number")
            value = float(value)
        if isinstance(self.default, (list, tuple)) and self.dynamic_typing:
            if isinstance(value, (str, bytes, bool)) or not hasattr(value, "__len__") or \
                    any(isinstance(v, (str, bytes, bool)) for v in value):
                raise ValueError(f"{value!r} must be a list of numbers")
            value = [float(v) for v in value]
        if self.length is not None and len(value) != self.length:
            raise ValueError(f"needs {self.length} values, got {len(value)}")
        if self.choices and value not in self.choices:
            raise ValueError(f"{value!r}: must be one of {self.choices}")
        if self.lo is not None:
            is_list = isinstance(value, (list, tuple))
            for i, v in enumerate(value if is_list else [value]):
                lo = self.lo[i] if isinstance(self.lo, (list, tuple)) else self.lo
                hi = self.hi[i] if isinstance(self.hi, (list, tuple)) else self.hi
                if not (math.isfinite(v) and lo <= v <= hi):
                    where = f"[{i}] = {v}" if is_list else f"{v}"
                    raise ValueError(f"{where} outside [{lo}, {hi}]")
        if self.validate is not None:
            self.validate(value)
        return value


def declare_parameters(node, specs: Iterable[Param]) -> dict[str, Any]:
    """Declare and check every spec on `node`; returns {name: value}. Raises ParameterError
    naming the parameter (rclpy's own range / type refusals included)."""
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            if isinstance(spec.default, Parameter.Type):
                node.declare_parameter(spec.name, spec.default, spec.descriptor())
                try:
                    value = node.get_parameter(spec.name).value
                except ParameterUninitializedException:
                    values[spec.name] = None
                    continue
            else:
                value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
            values[spec.name] = spec.check(value)
        except (ParameterException, TypeError, ValueError) as exc:
            raise ParameterError(f"parameter '{spec.name}': {exc} ({spec.description})") from exc
    return values


class UniContactNode(Node):
    """A Node with its parameters declared from `params` first thing (`self.p`), so a bad
    value stops it before it creates any entity."""

    def __init__(self, node_name: str, params: Iterable[Param], **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self.p: dict[str, Any] = declare_parameters(self, params)


# ----- main() ------------------------------------------------------------------------------
GIL_SWITCH_INTERVAL_S = 2e-4  # Python's default is 5e-3


def _spin(node, threads: int | None) -> None:
    if threads is None:
        rclpy.spin(node)
        return
    # The executor's Python wait loop would hold the GIL for up to a switch interval (5 ms)
    # each time a worker's torch / numpy call gives it up: the workers' compute ran several
    # times slower (docs/benchmarks.md).
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    executor = MultiThreadedExecutor(num_threads=threads)
    executor.add_node(node)
    executor.spin()


def run_node(node_factory: Callable[[], Any], args: list[str] | None = None,
             threads: int | None = None) -> int:
    """Construct and spin one node until Ctrl-C or an external shutdown; returns the exit
    status: 0, or 2 on a bad parameter (one line on stderr naming it). threads: a
    MultiThreadedExecutor of that many, else rclpy's single-threaded one. The Ctrl-C race
    where the context shuts down while the executor builds its wait set (RCLError "context
    is not valid", rclpy#398) is a clean exit too; any other RCLError raises."""
    rclpy.init(args=args)
    node = None
    try:
        node = node_factory()
        _spin(node, threads)
    except (ParameterError, ParameterException) as exc:
        name = getattr(node_factory, "__name__", "node")
        print(f"{name}: invalid parameters: {exc}", file=sys.stderr, flush=True)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
