"""Checks that gate every command to the arms (ROS-free).

Each check raises the typed UniContact exception whose code the action result carries:
non-finite values -> InvalidInput, positions outside URDF limits minus a margin ->
LimitViolation, a measured state that moved by more than the start tolerance ->
StartStateMismatch, an old joint state -> RobotStateStale, tracking beyond tolerance ->
TrackingError. Units: [rad], [rad/s], [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import (InvalidInput, LimitViolation, RobotStateStale,
                                          StartStateMismatch, TrackingError)


def check_finite(what: str, values) -> np.ndarray:
    arr = np.asarray(values, float)
    if arr.size and not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr.ravel())).tolist()
        raise InvalidInput(f"{what} contains NaN/inf (entries {bad})", what=what, entries=bad)
    return arr


def check_limits(what: str, names, positions, lower, upper, margin) -> None:
    """Every position inside [lower + margin, upper - margin] (margin per joint or scalar)."""
    q = np.atleast_2d(np.asarray(positions, float))
    lo = np.asarray(lower, float) + margin
    hi = np.asarray(upper, float) - margin
    over = (q < lo - 1e-12) | (q > hi + 1e-12)
    if np.any(over):
        row, col = np.argwhere(over)[0]
        raise LimitViolation(
            f"{what}: joint '{names[col]}' = {q[row, col]:.4f} rad is outside its limits "
            f"minus margin [{lo[col]:.4f}, {hi[col]:.4f}]",
            joint=names[col], value=float(q[row, col]), lower=float(lo[col]),
            upper=float(hi[col]), point=int(row))


def check_velocities(what: str, names, velocities, vmax) -> None:
    qd = np.atleast_2d(np.abs(np.asarray(velocities, float)))
    over = qd > np.asarray(vmax, float) * (1 + 1e-9)
    if np.any(over):
        row, col = np.argwhere(over)[0]
        raise LimitViolation(f"{what}: joint '{names[col]}' velocity {qd[row, col]:.4f} rad/s "
                             f"exceeds {np.asarray(vmax)[col]:.4f}", joint=names[col],
                             point=int(row))


def check_start(names, planned_start, measured, tolerance: float) -> None:
    """The arm has not moved by more than `tolerance` since the plan was made."""
    err = np.abs(np.asarray(measured, float) - np.asarray(planned_start, float))
    if np.any(err > tolerance):
        i = int(np.argmax(err))
        raise StartStateMismatch(
            f"measured state differs from the planned start by {err[i]:.4f} rad on "
            f"'{names[i]}' (tolerance {tolerance} rad): the arm is moving or was moved",
            joint=names[i], error=float(err[i]), tolerance=tolerance)


def check_fresh(age_s: float | None, timeout_s: float) -> None:
    if age_s is None:
        raise RobotStateStale("no /joint_states received yet", timeout_s=timeout_s)
    if age_s > timeout_s:
        raise RobotStateStale(f"/joint_states is {age_s:.3f} s old (limit {timeout_s} s)",
                              age_s=age_s, timeout_s=timeout_s)


@dataclass
class TrackingMonitor:
    """Max |desired - measured| over an execution, checked against per-joint tolerances.

    `extra` widens the tolerance (e.g. by the squeeze offset, which a real gripper stalled
    on the object never closes)."""

    names: tuple[str, ...]
    tolerance: np.ndarray
    max_error: float = 0.0

    def update(self, desired, measured, extra=None) -> float:
        err = np.abs(np.asarray(measured, float) - np.asarray(desired, float))
        if not np.all(np.isfinite(err)):
            raise InvalidInput("measured joint state contains NaN", names=list(self.names))
        worst = float(err.max(initial=0.0))
        self.max_error = max(self.max_error, worst)
        tol = self.tolerance + (0.0 if extra is None else np.abs(extra))
        if np.any(err > tol):
            i = int(np.argmax(err - tol))
            raise TrackingError(f"tracking error {err[i]:.4f} rad on '{self.names[i]}' exceeds "
                                f"{tol[i]:.4f} rad", joint=self.names[i], error=float(err[i]),
                                tolerance=float(tol[i]))
        return worst
