"""A collision-free joint path from the measured state to the approach configuration
(ROS-free; OMPL's RRT-Connect, the sampling planner MoveIt uses by default).

The approach of a plan is one joint-space segment from where the arm is to the approach
targets (plan.py). When that straight segment passes through the scene (the arm resting
below the table's edge, the hand sweeping through the table top on its way over it), the
arm first follows a path found by RRT-Connect in the arm + gripper joint space, within the
joint limits less their margins, every state (at `resolution` along every edge) clear of
the scene as `is_free` judges (the node: its clearance plus transit_clearance, so the
time-sampled final check does not meet a state the planner passed at the bound), then
shortened by OMPL's path simplifier. The caller checks the whole trajectory again,
exactly as without a transit.
The search ends after `max_checks` validity checks: a work budget, so whether a transit
is found does not depend on how fast the machine is (docs/benchmarks.md has the counts
the demo's transits take). `time_limit_sec` is only a safety cap.
Units: [rad], [m], [s].
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from unicontact_perception.errors import InvalidInput, SceneCollision


@dataclass(frozen=True)
class TransitConfig:
    max_checks: int = 30000           # validity checks RRT-Connect may spend (module doc)
    time_limit_sec: float = 120.0     # [s] safety cap on the search
    resolution: float = 0.02          # [rad] largest joint step between checked states
    seed: int = 0                     # OMPL's random seed (set once per process)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.time_limit_sec) and self.time_limit_sec > 0
                and np.isfinite(self.resolution) and self.resolution > 0
                and self.max_checks >= 1):
            raise InvalidInput("TransitConfig: max_checks, time_limit_sec and resolution "
                               "must be > 0", config=repr(self))


_SEEDED = False


def plan_transit(is_free: Callable[[np.ndarray], bool], start: np.ndarray, goal: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray,
                 config: TransitConfig = TransitConfig()) -> np.ndarray:
    """Waypoints [W, n] from `start` to `goal` (both included) with every state and every
    straight step between consecutive waypoints (at `config.resolution`) free by
    `is_free(q)` and inside [lower, upper]. Raises SceneCollision when start or goal is
    not free or no path is found within config.max_checks calls of is_free (or the
    config.time_limit_sec safety cap)."""
    from ompl import base as ob, geometric as og, util as ou

    global _SEEDED
    if not _SEEDED:  # OMPL takes a seed only before its first random number
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        ou.RNG.setSeed(int(config.seed) + 1)
        _SEEDED = True
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    for name, q in (("start", start), ("goal", goal)):
        if not is_free(q):
            raise SceneCollision(f"no transit: the {name} configuration is not clear of the "
                                 "scene", phase="approach", q=q.tolist())
    n = len(start)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(min(lower[i], start[i], goal[i])))
        bounds.setHigh(i, float(max(upper[i], start[i], goal[i])))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    checks = [0]

    def valid(state) -> bool:
        checks[0] += 1
        return bool(is_free(np.array([state[i] for i in range(n)])))

    setup.setStateValidityChecker(valid)
    info = setup.getSpaceInformation()
    info.setStateValidityCheckingResolution(config.resolution / space.getMaximumExtent())
    a, b = space.allocState(), space.allocState()
    for i in range(n):
        a[i], b[i] = float(start[i]), float(goal[i])
    setup.setStartAndGoalStates(a, b)
    setup.setPlanner(og.RRTConnect(info))
    cap = time.monotonic() + float(config.time_limit_sec)
    spent = ob.PlannerTerminationCondition(
        lambda: checks[0] >= config.max_checks or time.monotonic() > cap)
    solved = setup.solve(spent)
    if not (solved and setup.haveExactSolutionPath()):
        why = (f"{config.max_checks} state checks" if checks[0] >= config.max_checks
               else f"{config.time_limit_sec:g} s")
        raise SceneCollision(f"no collision-free transit to the approach found within {why}",
                             phase="approach", checks=checks[0])
    setup.simplifySolution()
    path = setup.getSolutionPath()
    out = np.array([[path.getState(k)[i] for i in range(n)]
                    for k in range(path.getStateCount())])
    out[0], out[-1] = start, goal
    return out
