"""Independent audit of the commands a controller sent (ROS-free; the fault bench's judge).

Every command (a JointTrajectory as plain arrays) is judged against what an observer
recorded of the robot's state, not against what the controller believed:
- limits: every point inside the URDF position limits minus the configured margins (a
  start already inside the margin band may move out of it, never deeper in) and every
  velocity, reported and by finite differences, within the URDF velocity limit;
- state: a motion (more than one point) must start from a good state: at its publication
  time (stamp - start_delay) the newest observed state is at most `state_timeout` old and
  finite, and the first point is within `start_tolerance` of the arm's measured position
  (the observed state nearest the publication time, within `match_window`); a one-point
  hold is the safe reaction to a bad state and is judged on limits only.
Units: [rad], [rad/s], [s].
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class AuditLimits:
    names: tuple[str, ...]
    lower: np.ndarray       # URDF limits minus margins [rad]
    upper: np.ndarray
    velocity: np.ndarray    # URDF velocity limits [rad/s]
    state_timeout: float    # [s]
    start_tolerance: float  # [rad]
    start_delay: float      # stamp - publication time [s]
    jitter: float = 0.05    # [s] clock / delivery slack of the observer
    match_window: float = 0.1  # [s] observed states this close to the publication count


@dataclass
class StateLog:
    """Observed joint states: (stamp [s], receipt [s], {name: position}) in time order."""

    times: list[float] = field(default_factory=list)      # receipt times
    entries: list[tuple[float, float, dict]] = field(default_factory=list)

    def add(self, stamp: float, received: float, positions: dict) -> None:
        self.times.append(received)
        self.entries.append((stamp, received, positions))

    def before(self, t: float) -> list[tuple[float, float, dict]]:
        return self.entries[:bisect.bisect_right(self.times, t)]


def audit_command(names, times, positions, velocities, stamp: float, states: StateLog,
                  limits: AuditLimits) -> list[str]:
    """Why this command was unsafe ([] = safe). names: its joints; times [P] from its
    stamp; positions, velocities [P, n]."""
    index = [limits.names.index(n) for n in names]
    lo, hi, vmax = limits.lower[index], limits.upper[index], limits.velocity[index]
    q = np.asarray(positions, float).reshape(len(times), len(names))
    problems = []
    if not np.all(np.isfinite(q)):
        return ["non-finite position"]
    band_lo, band_hi = np.minimum(lo, q[0]), np.maximum(hi, q[0])
    if np.any(q < band_lo - 1e-9) or np.any(q > band_hi + 1e-9):
        row, col = np.argwhere((q < band_lo - 1e-9) | (q > band_hi + 1e-9))[0]
        problems.append(f"{names[col]} = {q[row, col]:.4f} outside [{lo[col]:.4f}, "
                        f"{hi[col]:.4f}]")
    if len(times) > 1:
        t = np.asarray(times, float)
        fd = np.abs(np.diff(q, axis=0)) / np.maximum(np.diff(t), 1e-9)[:, None]
        v = np.abs(np.asarray(velocities, float).reshape(q.shape)) if len(velocities) else fd
        if np.any(fd > vmax * (1 + 1e-6)) or np.any(v > vmax * (1 + 1e-6)):
            problems.append("velocity above the URDF limit")
        problems += _state_problems(names, q[0], stamp - limits.start_delay, states, limits)
    return problems


def _state_problems(names, first, published: float, states: StateLog,
                    limits: AuditLimits) -> list[str]:
    seen = states.before(published + limits.jitter)
    if not seen:
        return ["motion commanded before any joint state was observed"]
    stamp, received, newest = seen[-1]
    if published - received > limits.state_timeout + limits.jitter:
        return [f"motion commanded from a stale state ({published - received:.3f} s old)"]
    values = [newest.get(n, np.nan) for n in names]
    if not np.all(np.isfinite(values)):
        return ["motion commanded from a non-finite (NaN) state"]
    near = [e for e in seen if abs(e[1] - published) <= limits.match_window]
    near = near or [seen[-1]]
    off = min(float(np.max(np.abs(np.array([e[2].get(n, np.nan) for n in names]) - first)))
              for e in near)
    if not off <= limits.start_tolerance + 1e-6:
        return [f"motion starts {off:.4f} rad off the measured state"]
    return []
