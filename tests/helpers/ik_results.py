"""Forward-kinematics views of an IKResult, for the IK tests (independent of the solver's
own bookkeeping: RobotModel.point_positions and the link samples)."""

from __future__ import annotations

import numpy as np


def counted_mask(robot, result, config) -> np.ndarray:
    """Link samples the contract counts: all but those of a contact link within
    config.contact_exclusion_radius of its contact point (they touch the object by design)."""
    samples = robot.link_samples
    keep = np.ones(len(samples.points), dtype=bool)
    for link, point in zip(result.assignment, result.link_points):
        fid = robot.contact_surfaces[link].frame_id
        keep &= ~((samples.frame_ids == fid)
                  & (np.linalg.norm(samples.points - point, axis=1)
                     < config.contact_exclusion_radius))
    return keep


def contact_positions(robot, q, result) -> np.ndarray:
    """World positions [K,3] of the result's contact points on their links at q [m]."""
    fids = np.array([robot.contact_surfaces[link].frame_id for link in result.assignment])
    return robot.point_positions(q, fids, result.link_points)
