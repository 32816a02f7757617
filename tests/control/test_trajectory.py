"""Time parameterisation (unicontact_control.trajectory): limits checked by finite
differences of densely sampled positions, waypoints reached at rest, synchronisation."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_control.arms import arm_spec
from unicontact_control.trajectory import plan_segment, plan_waypoints
from unicontact_perception.errors import InvalidInput

DT = 1e-3


def _dense(traj):
    t = np.arange(0.0, traj.duration + DT / 2, DT)
    return t, np.array([traj.sample(x)[0] for x in t])


def _fd_limits(q):
    v = np.diff(q, axis=0) / DT
    a = np.diff(q, n=2, axis=0) / DT ** 2
    return np.abs(v).max(axis=0), np.abs(a).max(axis=0)


@pytest.mark.parametrize("speed", [1.0, 0.5, 0.2])
def test_movo_phases_respect_velocity_and_acceleration_by_finite_differences(speed):
    spec = arm_spec("right")
    vmax, amax = spec.model_velocity, spec.model_acceleration
    rng = np.random.default_rng(7)
    start = np.array([-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1, 0.0])
    approach = start + rng.uniform(-0.6, 0.6, 8) * np.r_[np.ones(7), 0.0] + np.r_[np.zeros(7), 0.3]
    contact = approach + rng.uniform(-0.05, 0.05, 8)
    squeeze = contact + np.r_[np.full(7, 0.01), 0.08]
    wps = [("approach", approach, 0.0), ("contact", contact, 0.0),
           ("squeeze", squeeze, 0.0), ("hold", squeeze, 0.7), ("retreat", approach, 0.0)]
    traj = plan_waypoints(start, wps, vmax, amax, speed)
    t, q = _dense(traj)
    v_fd, a_fd = _fd_limits(q)
    # FD of an exact trapezoid: velocity chords never exceed the peak; second differences
    # straddling an acceleration switch average to at most amax.
    assert np.all(v_fd <= vmax * speed * (1 + 1e-6)), (v_fd / (vmax * speed)).max()
    assert np.all(a_fd <= amax * speed ** 2 * (1 + 1e-3) + 1e-6), (a_fd / amax).max()
    # The slowest joint of each moving segment uses its limit (time-optimal per segment).
    assert (v_fd / (vmax * speed)).max() > 0.95 or (a_fd / (amax * speed ** 2)).max() > 0.95
    # Every waypoint is reached at rest at its segment end; the hold keeps its position.
    for (phase, target, _), s0, seg in zip(wps, traj.starts, traj.segments):
        q_end, v_end, _ = traj.sample(s0 + seg.duration)
        assert np.allclose(q_end, target, atol=1e-12) and np.allclose(v_end, 0, atol=1e-9)
        assert seg.phase == phase
    hold = traj.segments[3]
    assert hold.duration == pytest.approx(0.7)
    t_hold = np.linspace(traj.starts[3], traj.starts[3] + 0.7, 20)
    assert np.allclose([traj.sample(x)[0] for x in t_hold], squeeze, atol=1e-12)
    # Velocity and acceleration returned by sample() agree with the FD of positions.
    mid = len(t) // 3
    assert np.allclose(traj.sample(t[mid])[1], (q[mid + 1] - q[mid - 1]) / (2 * DT), atol=2e-3)


def test_segment_is_synchronised_and_as_short_as_the_slowest_joint():
    vmax, amax = np.array([0.6, 0.8, 1.0]), np.array([1.0, 1.0, 2.0])
    d = np.array([1.0, 0.1, -0.02])
    seg = plan_segment("x", np.zeros(3), d, vmax, amax)
    # Joint 0 alone (trapezoid: 1/0.6 + 0.6/1), independently computed.
    assert seg.duration == pytest.approx(1.0 / 0.6 + 0.6)
    # Every sample on the straight line from q0 to q1 (what the scene check checked).
    for tau in np.linspace(0.0, seg.duration, 97):
        q = seg.sample(tau)[0]
        along = q @ d / (d @ d)
        assert np.allclose(q, along * d, atol=1e-12) and -1e-12 <= along <= 1 + 1e-12
    t = np.linspace(0, seg.duration, 4001)
    q = np.array([seg.sample(x)[0] for x in t])
    moving = np.abs(q - d) > 1e-9
    # All joints arrive exactly at the end, none earlier (synchronised).
    assert np.all(moving[:-1].any(axis=0)) and np.allclose(q[-1], d)
    last_move = [t[np.flatnonzero(moving[:, j]).max()] for j in range(3)]
    assert min(last_move) > seg.duration * 0.98
    # Triangle profile for a short move: T = 2 sqrt(d / a).
    tri = plan_segment("x", [0.0], [0.04], [1.0], [1.0])
    assert tri.duration == pytest.approx(2 * np.sqrt(0.04))


def test_segment_limited_by_different_joints_stays_on_its_line():
    """Joint 0 limits the velocity, joint 1 the acceleration: the shared path parameter
    obeys both, each joint within its limits (finite differences), on the line."""
    vmax, amax = np.array([0.5, 5.0]), np.array([10.0, 0.5])
    d = np.array([1.0, 0.8])
    seg = plan_segment("x", np.zeros(2), d, vmax, amax)
    t = np.linspace(0.0, seg.duration, 20001)
    q = np.array([seg.sample(x)[0] for x in t])
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    a = np.diff(v, axis=0) / np.diff(t)[1:, None]
    assert np.all(np.abs(v) <= vmax * (1 + 1e-6)) and np.all(np.abs(a) <= amax * (1 + 1e-3))
    assert np.abs(q[:, 1] * d[0] - q[:, 0] * d[1]).max() < 1e-12
    assert np.allclose(q[-1], d) and np.allclose(q[0], 0.0)


def test_speed_scale_stretches_time_by_its_inverse():
    spec = arm_spec("left")
    q0, q1 = np.zeros(8), np.full(8, 0.5)
    full = plan_waypoints(q0, [("approach", q1, 0.0)], spec.model_velocity,
                          spec.model_acceleration, 1.0)
    half = plan_waypoints(q0, [("approach", q1, 0.0)], spec.model_velocity,
                          spec.model_acceleration, 0.5)
    assert half.duration == pytest.approx(2 * full.duration)


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan")])
def test_bad_speed_scale_is_invalid_input(bad):
    with pytest.raises(InvalidInput):
        plan_waypoints(np.zeros(2), [("approach", np.ones(2), 0.0)], [1, 1], [1, 1], bad)


def test_nan_waypoint_and_bad_limits_are_invalid_input():
    with pytest.raises(InvalidInput):
        plan_segment("x", [0.0, 0.0], [np.nan, 0.0], [1, 1], [1, 1])
    with pytest.raises(InvalidInput):
        plan_segment("x", [0.0], [1.0], [0.0], [1.0])


def test_sample_times_contain_segment_boundaries():
    traj = plan_waypoints(np.zeros(1), [("a", np.ones(1), 0.0), ("hold", np.ones(1), 0.33)],
                          [0.7], [1.0])
    times = traj.sample_times(0.05)
    for b in traj.starts + [traj.duration]:
        assert np.min(np.abs(times - b)) < 1e-9
    assert np.all(np.diff(times) > 0) and np.diff(times).max() <= 0.05 + 1e-9
