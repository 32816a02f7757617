"""Safety checks, the simulated controller core and the MOVO arm specs.

The arm spec is compared with the numbers of movo_facts.md §2 typed in here (an
independent source from the URDF the code reads)."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_control.arms import all_groups, arm_spec
from unicontact_control.safety import (TrackingMonitor, check_finite, check_fresh,
                                       check_limits, check_start, check_velocities)
from unicontact_control.sim import make_trajectory, step
from unicontact_perception.errors import (InvalidInput, LimitViolation, RobotStateStale,
                                          StartStateMismatch, TrackingError)

PI = 3.1415927
FACTS_LIMITS = [PI, 2.238, PI, 2.809, PI, 2.78, PI]          # movo_facts.md §2.1, symmetric
FACTS_URDF_VEL = [0.69115] * 4 + [0.92153] * 3
FACTS_DRIVER_VEL = [0.6109] * 4 + [0.7854] * 3
FINGER_UPPER, FINGER_DRIVER_VEL = 0.986111027, 0.6374


@pytest.mark.parametrize("side", ["right", "left"])
def test_arm_spec_matches_movo_facts(side):
    spec = arm_spec(side)
    assert spec.arm.joint_names == tuple(f"{side}_{n}" for n in (
        "shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
        "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint"))
    assert spec.gripper.joint_names == tuple(f"{side}_gripper_finger{i}_joint" for i in (1, 2, 3))
    assert np.allclose(spec.arm.upper, FACTS_LIMITS, atol=1e-6)
    assert np.allclose(spec.arm.lower, -np.array(FACTS_LIMITS), atol=1e-6)
    assert np.allclose(spec.arm.urdf_velocity, FACTS_URDF_VEL, atol=1e-5)
    assert np.allclose(spec.arm.velocity, FACTS_DRIVER_VEL)
    assert np.allclose(spec.gripper.upper, FINGER_UPPER) and np.allclose(spec.gripper.lower, 0)
    assert np.allclose(spec.gripper.velocity, FINGER_DRIVER_VEL)
    assert np.allclose(spec.arm.acceleration, 1.0)
    assert spec.arm.command_topic == f"/movo/{side}_arm_controller/joint_trajectory"
    assert spec.gripper.state_topic == f"/movo/{side}_gripper/joint_states"
    assert [g.command_topic for g in all_groups()] == [
        "/movo/right_arm_controller/joint_trajectory",
        "/movo/right_gripper_controller/joint_trajectory",
        "/movo/left_arm_controller/joint_trajectory",
        "/movo/left_gripper_controller/joint_trajectory"]
    with pytest.raises(InvalidInput):
        arm_spec("both")


def test_limit_velocity_and_finite_checks():
    names = ["a", "b"]
    check_limits("t", names, [[0.0, 0.9]], [-1, -1], [1, 1], 0.1)
    with pytest.raises(LimitViolation) as info:
        check_limits("t", names, [[0.0, 0.9], [0.0, 0.95]], [-1, -1], [1, 1], 0.1)
    assert info.value.details["joint"] == "b" and info.value.details["point"] == 1
    with pytest.raises(LimitViolation):
        check_limits("t", names, [[-0.91, 0.0]], [-1, -1], [1, 1], 0.1)
    check_velocities("t", names, [[0.5, -0.6]], [0.6, 0.6])
    with pytest.raises(LimitViolation):
        check_velocities("t", names, [[0.5, -0.61]], [0.6, 0.6])
    with pytest.raises(InvalidInput):
        check_finite("x", [0.0, float("nan")])
    with pytest.raises(InvalidInput):
        check_finite("x", [float("inf")])


def test_start_and_staleness_checks():
    check_start(["a", "b"], [0.0, 1.0], [0.0099, 0.9901], 0.01)
    with pytest.raises(StartStateMismatch) as info:
        check_start(["a", "b"], [0.0, 1.0], [0.0, 1.011], 0.01)
    assert info.value.details["joint"] == "b"
    check_fresh(0.49, 0.5)
    with pytest.raises(RobotStateStale):
        check_fresh(0.51, 0.5)
    with pytest.raises(RobotStateStale):
        check_fresh(None, 0.5)


def test_tracking_monitor_tolerance_and_squeeze_band():
    mon = TrackingMonitor(("a", "b"), np.array([0.1, 0.1]))
    assert mon.update([0, 0], [0.05, -0.08]) == pytest.approx(0.08)
    with pytest.raises(TrackingError):
        mon.update([0, 0], [0.0, 0.15])
    assert mon.max_error == pytest.approx(0.15)
    # A stalled finger short of its squeeze target by the squeeze offset is allowed.
    assert mon.update([0, 0.3], [0, 0.12], extra=[0.0, 0.2]) == pytest.approx(0.18)
    with pytest.raises(InvalidInput):
        mon.update([0, 0], [0, float("nan")])


def test_sim_step_is_rate_and_position_limited():
    q = np.array([0.0, 0.0, 0.9])
    vmax, dt = np.array([0.6, 0.6, 0.6]), 0.01
    q1 = step(q, np.array([1.0, -0.001, 2.0]), vmax, dt, -np.ones(3), np.ones(3))
    assert np.allclose(q1, [0.006, -0.001, 0.906])
    q = q1
    for _ in range(100):
        q = step(q, np.array([1.0, -0.001, 2.0]), vmax, dt, -np.ones(3), np.ones(3))
    assert np.allclose(q, [0.606, -0.001, 1.0])       # upper limit holds


def test_sim_trajectory_reorders_interpolates_and_validates():
    names = ("j1", "j2")
    cur = np.array([0.0, 0.0])
    # Joint order in the message differs from the controller's; start in 1 s.
    traj = make_trajectory(names, ["j2", "j1"], [0.0, 2.0], [[0.0, 0.0], [2.0, 1.0]],
                           start=11.0, now=10.0, current=cur)
    assert np.allclose(traj.desired(10.5), [0.0, 0.0])      # waits at the current state
    assert np.allclose(traj.desired(12.0), [0.5, 1.0])      # j1 = 1.0 / 2 at mid-time
    assert np.allclose(traj.desired(20.0), [1.0, 2.0])      # last point held
    # First point later than now: interpolate from the current state (JTC behaviour).
    traj = make_trajectory(names, ["j1", "j2"], [1.0], [[1.0, -1.0]], start=0.0, now=0.0,
                           current=cur)
    assert np.allclose(traj.desired(0.5), [0.5, -0.5])
    for bad in ([["j1"], [0.0], [[0.0]]],                        # wrong joints
                [["j1", "j2"], [0.0, 0.0], [[0, 0], [1, 1]]],    # times not increasing
                [["j1", "j2"], [0.0], [[0.0, float("nan")]]],    # NaN
                [["j1", "j2"], [], []]):                         # no points
        with pytest.raises(InvalidInput):
            make_trajectory(names, *bad, start=0.0, now=0.0, current=cur)
