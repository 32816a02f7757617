"""Task -> wrench helpers checked against statics computed independently."""

import numpy as np
import pytest

from unicontact_perception.errors import InvalidInput
from unicontact_planner import tasks


def test_lift_balances_gravity():
    w = tasks.lift(0.5)
    gravity_on_object = np.array([0, 0, -0.5 * 9.80665])
    np.testing.assert_allclose(w[:3] + gravity_on_object, 0, atol=1e-12)
    np.testing.assert_allclose(w[3:], 0)


def test_push_and_pull_are_forces_through_the_com():
    np.testing.assert_allclose(tasks.push([2, 0, 0], 3.0), [3, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(tasks.pull([0, -1, 0], 4.0), [0, -4, 0, 0, 0, 0])


def test_turn_door_has_the_requested_moment_about_the_hinge_and_no_other_work():
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis, point, com = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        torque = rng.uniform(-2, 2)
        w = tasks.turn(axis, point, torque, com)
        # Independent: moment of the force applied at the com about the hinge line.
        u = axis / np.linalg.norm(axis)
        moment = np.dot(np.cross(com - point, w[:3]) + w[3:], u)
        assert moment == pytest.approx(torque, abs=1e-9)
        assert tasks.moment_about_axis(w, axis, point, com) == pytest.approx(torque, abs=1e-9)
        assert abs(np.dot(w[:3], u)) < 1e-9  # no force along the axis (the joint takes it)


def test_turn_knob_on_axis_is_pure_torque():
    w = tasks.turn([0, 0, 1], [0, 0, 0], 0.3, com=[0, 0, 0.05])
    np.testing.assert_allclose(w, [0, 0, 0, 0, 0, 0.3])


@pytest.mark.parametrize("call", [
    lambda: tasks.lift(-1.0),
    lambda: tasks.lift(float("nan")),
    lambda: tasks.push([0, 0, 0], 1.0),
    lambda: tasks.turn([1, 0], [0, 0, 0], 1.0),
])
def test_bad_task_parameters_are_rejected(call):
    with pytest.raises(InvalidInput):
        call()
