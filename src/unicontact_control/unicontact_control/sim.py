"""The simulated controller of one joint group (ROS-free core of `sim_arm_driver`).

Like a JointTrajectoryController: a new trajectory replaces the current one; it starts
at its header stamp (or on receipt when the stamp is zero), is interpolated linearly in
time between its points (the state at receipt is the implicit point before the first),
and the last point is held. Each tick moves every joint toward the interpolated set
point by at most v_max * dt and keeps it inside the URDF limits. Units: [rad], [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput


@dataclass
class ActiveTrajectory:
    start: float          # [s] absolute time of time_from_start = 0
    times: np.ndarray     # [P+1] from start, first = receipt - start (implicit point)
    points: np.ndarray    # [P+1, n]

    def desired(self, now: float) -> np.ndarray:
        t = now - self.start
        return np.array([np.interp(t, self.times, self.points[:, j])
                         for j in range(self.points.shape[1])])


def make_trajectory(group_names, msg_names, times, positions, start: float, now: float,
                    current: np.ndarray) -> ActiveTrajectory:
    """Validate a command (names are a permutation of the group; times strictly
    increasing and >= 0; positions finite) and reorder it into group order."""
    names = list(msg_names)
    if sorted(names) != sorted(group_names):
        raise InvalidInput(f"trajectory joints {names} are not this controller's "
                           f"{list(group_names)}")
    pos = np.asarray(positions, float)
    t = np.asarray(times, float)
    if pos.ndim != 2 or pos.shape != (len(t), len(names)) or len(t) == 0:
        raise InvalidInput(f"trajectory needs >= 1 point with {len(names)} positions each")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(t))):
        raise InvalidInput("trajectory contains NaN/inf")
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        raise InvalidInput("time_from_start must be >= 0 and strictly increasing")
    order = [names.index(n) for n in group_names]
    pos = pos[:, order]
    t0 = min(now - start, t[0])
    if t0 < t[0]:
        t, pos = np.concatenate([[t0], t]), np.vstack([current, pos])
    return ActiveTrajectory(start, t, pos)


def step(q: np.ndarray, desired: np.ndarray, vmax: np.ndarray, dt: float,
         lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """One integration tick: rate-limited move toward `desired`, clamped to the limits."""
    move = np.clip(desired - q, -vmax * dt, vmax * dt)
    return np.clip(q + move, lower, upper)
