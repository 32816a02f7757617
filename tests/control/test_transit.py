"""The collision-free transit to the approach (transit.py, OMPL RRT-Connect), ROS-free.

MOVO's right arm tucked (movo_facts.md named state tuck_right_arm) must bring its hand
down onto the table, over a ball at (0.71, -0.22): the straight joint-space segment to the
approach configuration sweeps the hand through the table top (checked independently with
coal distances of every moving body to the table box). The transit's path is checked
independently too: every state along it at 0.01 rad steps at least the execution
clearance from the table (coal distance), inside the joint limits, from start to goal.
A goal inside the table is refused with SceneCollision, as is a start inside it.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers.table_clearance import TableClearance
from unicontact_control.arms import arm_spec
from unicontact_control.scene_check import PathChecker, Scene, SceneCheckConfig
from unicontact_control.transit import TransitConfig, plan_transit
from unicontact_perception.errors import SceneCollision
from unicontact_planner.robots import load_robot

TABLE_Z = 0.72
OUTLINE = np.array([[0.6, -0.7, TABLE_Z], [1.4, -0.7, TABLE_Z], [1.4, 0.7, TABLE_Z],
                    [0.6, 0.7, TABLE_Z]])
TUCK = np.r_[-1.6, -1.5, 0.4, -2.7, 0.0, 0.5, -1.7, 0.0, 0.0, 0.0]
OVER_BALL = np.r_[2.0215, -1.21, 0.8785, -2.666, -2.1211, 1.2694, -0.4349, 0.02, 0.02, 0.02]
CLEARANCE = 0.005


@pytest.fixture(scope="module")
def setup():
    spec, robot = arm_spec("right"), load_robot("movo_right")
    scene = Scene(np.array([0.0, 0.0, 1.0, -TABLE_Z]), OUTLINE, np.zeros((0, 3)))
    checker = PathChecker(robot, scene, SceneCheckConfig(clearance=CLEARANCE))
    clearance = TableClearance(robot, (0.8, 1.4), (1.0, 0.0), TABLE_Z)

    def table_distance(groups):
        """Smallest coal distance [m] of a moving body to the table box (< 0: inside)."""
        return clearance(spec.groups_to_model(groups[:7], groups[7:]))

    lo = np.concatenate([spec.arm.lower, spec.gripper.lower])
    hi = np.concatenate([spec.arm.upper, spec.gripper.upper])
    free = lambda g: not checker.collisions(spec.groups_to_model(g[:7], g[7:]), 0.003)  # noqa: E731
    return table_distance, free, lo, hi


def _dense(path, step=0.01):
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        k = max(1, int(np.ceil(np.abs(b - a).max() / step)))
        out += [a + (b - a) * j / k for j in range(1, k + 1)]
    return np.array(out)


def test_the_transit_goes_around_the_table_the_straight_segment_crosses(setup):
    table_distance, free, lo, hi = setup
    assert table_distance(TUCK) > CLEARANCE and table_distance(OVER_BALL) > CLEARANCE
    straight = _dense(np.array([TUCK, OVER_BALL]))
    assert min(table_distance(q) for q in straight) < 0   # through the table top
    path = plan_transit(free, TUCK, OVER_BALL, lo, hi)   # the node's default budget
    np.testing.assert_array_equal(path[0], TUCK)
    np.testing.assert_array_equal(path[-1], OVER_BALL)
    dense = _dense(path)
    assert np.all(dense >= lo - 1e-12) and np.all(dense <= hi + 1e-12)
    assert min(table_distance(q) for q in dense) >= CLEARANCE


def test_no_transit_from_or_to_the_inside_of_the_table(setup):
    _, free, lo, hi = setup
    inside = OVER_BALL.copy()
    inside[1] += 0.25           # shoulder down: the hand into the table top
    assert not free(inside)
    with pytest.raises(SceneCollision, match="goal"):
        plan_transit(free, TUCK, inside, lo, hi, TransitConfig(time_limit_sec=1.0))
    with pytest.raises(SceneCollision, match="start"):
        plan_transit(free, inside, TUCK, lo, hi, TransitConfig(time_limit_sec=1.0))


def test_the_search_ends_on_its_check_budget_not_on_time(setup):
    """A budget below what any path here needs (one straight edge around the table is
    hundreds of checks at 0.02 rad): refused after that many checks of is_free (counted
    here), however much time is left."""
    _, free, lo, hi = setup
    calls = []
    counted = lambda g: calls.append(1) or free(g)  # noqa: E731
    with pytest.raises(SceneCollision, match="within 20 state checks") as info:
        plan_transit(counted, TUCK, OVER_BALL, lo, hi,
                     TransitConfig(max_checks=20, time_limit_sec=600.0))
    # start and goal checks, then the search: it stops at the first planner iteration
    # past the budget (an iteration extends and connects: a few hundred checks each)
    assert 20 <= len(calls) < 20 + 2000, len(calls)
    assert info.value.details["checks"] == len(calls) - 2
