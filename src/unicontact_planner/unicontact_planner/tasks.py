"""Task -> target wrench helpers (the paper leaves this to the user; §3 motivates it).

Every helper returns the wrench w = [force [N]; torque [N m]] that the robot must apply to
the object, expressed in the object frame, torque about the centre of mass `com` [m] —
the convention of the whole pipeline (interfaces.md §2). Quasi-static: the robot balances
gravity or the articulation's resistance; accelerations are left to the caller's margin.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from unicontact_perception.errors import InvalidInput

STANDARD_GRAVITY = 9.80665  # [m/s^2]
TASKS = ("lift", "push", "turn", "pull")


def _vector(value: Sequence[float], name: str, unit: bool = False) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidInput(f"{name} must be 3 finite numbers, got {value!r}", name=name)
    if unit:
        norm = np.linalg.norm(v)
        if norm < 1e-9:
            raise InvalidInput(f"{name} must be a non-zero direction", name=name)
        v = v / norm
    return v


def _positive(value: float, name: str) -> float:
    if not (np.isfinite(value) and value > 0):
        raise InvalidInput(f"{name} must be a positive number, got {value!r}", name=name)
    return float(value)


def lift(mass: float, up: Sequence[float] = (0.0, 0.0, 1.0), gravity: float = STANDARD_GRAVITY,
         margin: float = 1.0) -> np.ndarray:
    """Hold (or just lift) a `mass` [kg] against gravity: force m g margin along `up`, no torque."""
    force = _positive(mass, "mass") * _positive(gravity, "gravity") * _positive(margin, "margin")
    return np.concatenate([force * _vector(up, "up", unit=True), np.zeros(3)])


def push(direction: Sequence[float], force: float) -> np.ndarray:
    """Push with `force` [N] along `direction`, through the centre of mass (no torque)."""
    return np.concatenate([_positive(force, "force") * _vector(direction, "direction", unit=True),
                           np.zeros(3)])


def pull(axis: Sequence[float], force: float) -> np.ndarray:
    """Pull a prismatic part (a drawer) with `force` [N] along its joint `axis`."""
    return push(axis, force)


def turn(axis: Sequence[float], point: Sequence[float], torque: float,
         com: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Turn a part about a revolute `axis` through `point` [m] with `torque` [N m] (sign: right hand).

    The joint takes any reaction force and any torque orthogonal to its axis, so only the
    moment about the axis is prescribed. We choose the least-effort wrench that has it:
    a single force through the centre of mass, orthogonal to the axis and to the lever
    from the axis to the com (a door about its hinge). When the com lies on the axis (a
    knob, a lid turned about its centre), no force has a moment there and the wrench is
    the pure torque `torque * axis`.
    """
    u = _vector(axis, "axis", unit=True)
    a = _vector(point, "point")
    c = _vector(com, "com")
    if not np.isfinite(torque):
        raise InvalidInput(f"torque must be finite, got {torque!r}")
    lever = (c - a) - np.dot(c - a, u) * u  # from the axis to the com, orthogonal to it
    distance = float(np.linalg.norm(lever))
    if distance < 1e-6:
        return np.concatenate([np.zeros(3), torque * u])
    # (lever x f) . u = torque with f ⟂ lever and ⟂ u: f = torque (u x lever) / |lever|^2.
    return np.concatenate([torque * np.cross(u, lever) / distance**2, np.zeros(3)])


def moment_about_axis(wrench: np.ndarray, axis: Sequence[float], point: Sequence[float],
                      com: Sequence[float] = (0.0, 0.0, 0.0)) -> float:
    """Moment [N m] of a wrench (torque about `com`) about the line `point` + t `axis`."""
    w = np.asarray(wrench, dtype=np.float64)
    u = _vector(axis, "axis", unit=True)
    torque_about_point = w[3:] + np.cross(_vector(com, "com") - _vector(point, "point"), w[:3])
    return float(np.dot(torque_about_point, u))
