"""Parameter declaration helpers: descriptors with ranges; a bad value fails at start-up.

Numbers are declared with `dynamic_typing` so that a params file saying `1` where a
double is meant is accepted as 1.0 (rclpy would refuse the integer); the range, finiteness
and type checks are then done here, and raise ParameterError."""

from __future__ import annotations

import math

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor


class ParameterError(ValueError):
    """A parameter value that the node cannot run with (start-up exits non-zero)."""


def declare_float(node, name: str, default: float, lo: float, hi: float, doc: str,
                  read_only: bool = True) -> float:
    desc = ParameterDescriptor(description=f"{doc}; range [{lo}, {hi}]", read_only=read_only,
                               dynamic_typing=True,
                               floating_point_range=[FloatingPointRange(
                                   from_value=float(lo), to_value=float(hi), step=0.0)])
    value = node.declare_parameter(name, float(default), desc).value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or not lo <= value <= hi:
        raise ParameterError(f"parameter '{name}' = {value!r} must be a number in [{lo}, {hi}]")
    return float(value)


def declare_floats(node, name: str, default: list[float], length: int, lo: list[float],
                   hi: list[float], doc: str) -> list[float]:
    """A double[] of exactly `length` finite values, each within [lo[i], hi[i]]."""
    desc = ParameterDescriptor(description=doc, read_only=True, dynamic_typing=True)
    value = node.declare_parameter(name, [float(v) for v in default], desc).value
    if isinstance(value, (str, bytes, bool)) or not hasattr(value, "__len__") or \
            any(isinstance(v, (str, bytes, bool)) for v in value):
        raise ParameterError(f"parameter '{name}' = {value!r} must be a list of numbers")
    value = [float(v) for v in value]
    if len(value) != length:
        raise ParameterError(f"parameter '{name}' needs {length} values, got {len(value)}")
    for i, v in enumerate(value):
        if not math.isfinite(v) or not lo[i] <= v <= hi[i]:
            raise ParameterError(f"parameter '{name}'[{i}] = {v} outside [{lo[i]:.4f}, "
                                 f"{hi[i]:.4f}]")
    return value


def declare_string(node, name: str, default: str, doc: str) -> str:
    desc = ParameterDescriptor(description=doc, read_only=True)
    value = node.declare_parameter(name, str(default), desc).value
    if not isinstance(value, str):
        raise ParameterError(f"parameter '{name}' = {value!r} must be a string")
    return value


def declare_bool(node, name: str, default: bool, doc: str) -> bool:
    desc = ParameterDescriptor(description=doc, read_only=True)
    value = node.declare_parameter(name, bool(default), desc).value
    if not isinstance(value, bool):
        raise ParameterError(f"parameter '{name}' = {value!r} must be true or false")
    return value
