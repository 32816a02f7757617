"""Fingertip pads whose relative orientation no joint changes (a parallel jaw's two pads).

Such a pair touches two contacts with its pads flat only when the contact normals make
the pads' fixed angle. A Panda pad tilted by the difference digs its edge into the object,
and stage two cannot untilt it while the contacts are held. Panda IK calls on the first 24
uniform bench tasks (heuristic initializer), by how far the contact normals were from
antiparallel: 0-3 deg 8 of 58 succeeded, 3-10 deg 2 of 4, 10-25 deg 5 of 42, above 25 deg
3 of 129. The pipeline's limit (stages.PAD_MISMATCH_DEG) on the same tasks: SR 0.67 without
it, 0.75 at 12 deg, 0.79 at 20 and at 30 deg.
"""

from __future__ import annotations

import functools
from itertools import combinations

import numpy as np

RIGID_SPREAD = np.radians(1.0)  # pad-normal angle range over the joint range of a rigid pair


@functools.lru_cache(maxsize=32)
def rigid_pad_pairs(robot) -> dict[frozenset, float]:
    """{frozenset({link_a, link_b}): angle [rad] between their pad normals} for each pair of
    contact surfaces whose pad normals keep one angle (within RIGID_SPREAD) over the robot's
    feature configurations (mid-range, each joint at each limit)."""
    configurations = robot.feature_configurations()
    normals = {name: np.stack([robot.frame_placement(q, name).rotation
                               @ surface.normals[surface.tip_index] for q in configurations])
               for name, surface in robot.contact_surfaces.items()}
    pairs = {}
    for a, b in combinations(sorted(normals), 2):
        angle = np.arccos(np.clip(np.einsum("ij,ij->i", normals[a], normals[b]), -1.0, 1.0))
        if angle.max() - angle.min() <= RIGID_SPREAD:
            pairs[frozenset((a, b))] = float(angle.mean())
    return pairs


def pad_mismatch(robot, contact_normals: np.ndarray) -> float:
    """|angle between the two contact normals - the pads' fixed angle| [rad] when the robot
    has exactly two contact surfaces forming a rigid pair and two contacts are asked for
    (either assignment gives the same angle); 0.0 otherwise (nothing to compare)."""
    normals = np.asarray(contact_normals, dtype=float)
    if normals.shape != (2, 3) or len(robot.contact_surfaces) != 2:
        return 0.0
    pair_angle = rigid_pad_pairs(robot).get(frozenset(robot.contact_surfaces))
    if pair_angle is None:
        return 0.0
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    angle = float(np.arccos(np.clip(unit[0] @ unit[1], -1.0, 1.0)))
    return abs(angle - pair_angle)
