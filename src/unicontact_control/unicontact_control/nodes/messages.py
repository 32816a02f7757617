"""Message helpers of joint_command_node: trajectories and joint states <-> numpy."""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from unicontact_control.trajectory import Trajectory


def duration_msg(seconds: float) -> Duration:
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sample_trajectory(traj: Trajectory, period: float):
    """(times [P], q [P,n], qd [P,n], qdd [P,n]) sampled every `period` [s]."""
    times = traj.sample_times(period)
    samples = [traj.sample(t) for t in times]
    return (times, np.array([s[0] for s in samples]), np.array([s[1] for s in samples]),
            np.array([s[2] for s in samples]))


def trajectory_msg(names, times, q, qd, qdd, stamp=None) -> JointTrajectory:
    msg = JointTrajectory(joint_names=list(names))
    if stamp is not None:
        msg.header.stamp = stamp
    for t, p, v, a in zip(times, q, qd, qdd):
        msg.points.append(JointTrajectoryPoint(
            positions=[float(x) for x in p], velocities=[float(x) for x in v],
            accelerations=[float(x) for x in a], time_from_start=duration_msg(float(t))))
    return msg


def hold_msg(names, positions) -> JointTrajectory:
    """One point at `positions`, time_from_start 0, stamp 0 (= now): stop here."""
    n = len(names)
    return JointTrajectory(joint_names=list(names), points=[JointTrajectoryPoint(
        positions=[float(x) for x in positions], velocities=[0.0] * n,
        accelerations=[0.0] * n, time_from_start=Duration())])
