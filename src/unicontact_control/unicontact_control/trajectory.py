"""Time parameterisation: rest-to-rest trapezoidal velocity profiles, synchronised per
segment, chained through the phase waypoints (approach -> contact -> squeeze -> hold ->
retreat).

Each segment moves along the straight joint-space line q0 + s (q1 - q0), one trapezoid
for the path parameter s in [0, 1] shared by every joint, its peak rate and acceleration
the largest that keep |v| <= v_max and |a| <= a_max on every joint: the arm follows the
very line the scene check and the transit planner checked (per-joint trapezoids that all
end at T would bow off it). Stopping at every waypoint keeps each phase a separate,
checkable motion (the robot is at rest at contact and at the squeeze target).
Units: [rad], [s], [rad/s], [rad/s^2].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from unicontact_perception.errors import InvalidInput

_EPS = 1e-12


def _min_time(dist: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """Per-joint minimum rest-to-rest time [s] for |distance| `dist`."""
    triangle = dist <= vmax ** 2 / amax
    return np.where(triangle, 2.0 * np.sqrt(dist / amax), dist / vmax + vmax / amax)


@dataclass(frozen=True)
class Segment:
    """One synchronised rest-to-rest motion q0 -> q1 of duration [s]."""

    phase: str
    q0: np.ndarray
    q1: np.ndarray
    duration: float
    accel: np.ndarray     # [n] |acceleration| used by each joint
    cruise: np.ndarray    # [n] |cruise velocity| of each joint

    def sample(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd) at time `tau` [s] into the segment (clamped to [0, duration])."""
        d = self.q1 - self.q0
        sign, dist = np.sign(d), np.abs(d)
        T = self.duration
        tau = float(np.clip(tau, 0.0, T))
        a, v = self.accel, self.cruise
        ta = np.where(a > _EPS, v / np.maximum(a, _EPS), 0.0)
        s = np.where(tau < ta, 0.5 * a * tau ** 2,
                     np.where(tau <= T - ta, 0.5 * a * ta ** 2 + v * (tau - ta),
                              dist - 0.5 * a * (T - tau) ** 2))
        sd = np.where(tau < ta, a * tau, np.where(tau <= T - ta, v, a * (T - tau)))
        sdd = np.where(tau < ta, a, np.where(tau <= T - ta, 0.0, -a))
        s = np.where(dist > 0, s, 0.0)
        return self.q0 + sign * s, sign * sd, sign * sdd


def plan_segment(phase: str, q0, q1, vmax, amax, min_duration: float = 0.0) -> Segment:
    """Straight-line trapezoid q0 -> q1 within `vmax`, `amax` (per joint, > 0), lasting
    at least `min_duration` [s]."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    vmax, amax = np.asarray(vmax, float), np.asarray(amax, float)
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(q1))):
        raise InvalidInput(f"segment '{phase}' has non-finite waypoints", phase=phase)
    if np.any(vmax <= 0) or np.any(amax <= 0) or not np.all(np.isfinite(vmax * amax)):
        raise InvalidInput("velocity and acceleration limits must be finite and > 0",
                           vmax=vmax.tolist(), amax=amax.tolist())
    dist = np.abs(q1 - q0)
    moving = dist > 0
    if not moving.any():
        T = float(min_duration)
        return Segment(phase, q0, q1, max(T, 0.0), np.zeros_like(q0), np.zeros_like(q0))
    # limits of the path parameter s: joint j moves dist_j per unit of s
    s_vmax = float(np.min(vmax[moving] / dist[moving]))
    s_amax = float(np.min(amax[moving] / dist[moving]))
    T = max(float(_min_time(1.0, s_vmax, s_amax)), float(min_duration))
    # Cruise rate that ends the trapezoid (accel s_amax) exactly at T:
    # 1 = v (T - v / a)  =>  v = (a T - sqrt(a^2 T^2 - 4 a)) / 2.
    s_cruise = 0.5 * (s_amax * T - np.sqrt(max((s_amax * T) ** 2 - 4.0 * s_amax, 0.0)))
    return Segment(phase, q0, q1, T, dist * s_amax, dist * s_cruise)


@dataclass
class Trajectory:
    """Segments played one after the other; times are from the trajectory start [s]."""

    segments: list[Segment]
    starts: list[float] = field(init=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise InvalidInput("a trajectory needs at least one segment")
        self.starts = list(np.cumsum([0.0] + [s.duration for s in self.segments[:-1]]))

    @property
    def duration(self) -> float:
        return float(self.starts[-1] + self.segments[-1].duration)

    def _index(self, t: float) -> int:
        for i in range(len(self.segments) - 1, -1, -1):
            if t >= self.starts[i]:
                return i
        return 0

    def phase_at(self, t: float) -> str:
        return self.segments[self._index(t)].phase

    def phase_end(self, phase: str) -> float:
        """End time [s] of the last segment of `phase`."""
        ends = [s0 + s.duration for s0, s in zip(self.starts, self.segments) if s.phase == phase]
        if not ends:
            raise KeyError(phase)
        return float(ends[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = self._index(t)
        return self.segments[i].sample(t - self.starts[i])

    def sample_times(self, period: float) -> np.ndarray:
        """A grid every `period` [s] plus every segment boundary, sorted, unique."""
        if not period > 0:
            raise InvalidInput(f"sample period must be > 0, got {period}")
        grid = np.arange(0.0, self.duration, period)
        bounds = np.array(self.starts + [self.duration])
        return np.unique(np.round(np.concatenate([grid, bounds]), 9))


def plan_waypoints(start, waypoints: list[tuple[str, np.ndarray, float]], vmax, amax,
                   speed_scale: float = 1.0) -> Trajectory:
    """Trajectory from `start` through `(phase, q, min_duration)` waypoints.

    A waypoint equal to the previous one with `min_duration` > 0 is a hold. Limits are
    scaled by `speed_scale` in (0, 1] (velocity by s, acceleration by s^2, so the path
    takes 1/s as long)."""
    if not (0.0 < speed_scale <= 1.0) or not np.isfinite(speed_scale):
        raise InvalidInput(f"speed_scale must be in (0, 1], got {speed_scale}",
                           speed_scale=speed_scale)
    v = np.asarray(vmax, float) * speed_scale
    a = np.asarray(amax, float) * speed_scale ** 2
    segs, q = [], np.asarray(start, float)
    for phase, target, min_duration in waypoints:
        segs.append(plan_segment(phase, q, target, v, a, min_duration))
        q = np.asarray(target, float)
    return Trajectory(segs)
