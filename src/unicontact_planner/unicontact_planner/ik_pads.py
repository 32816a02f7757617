"""Fingertip pads whose relative orientation no joint changes (a parallel jaw's two pads).

Such a pair touches two contacts with its pads flat only when the contact normals make
the pads' fixed angle. A Panda pad tilted by the difference digs its edge into the object,
and stage two cannot untilt it while the contacts are held. Measured on the first 24
uniform bench tasks (heuristic initializer): 129 of 233 Panda IK calls had contact normals
more than 25 deg from antiparallel and 3 of those succeeded; 2 of 4 succeeded below 10 deg
away from the 0-3 deg pairs, whose failures are the palm's.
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
