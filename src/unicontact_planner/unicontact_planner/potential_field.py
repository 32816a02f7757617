"""Object potential field of the collision-free IK (paper §3.4, stage two).

For a point l the potential is P(l) = n_p . (l - p), with p the object cloud point nearest
to l and n_p its inward unit normal (object frame). P > 0 means l lies inside the object
(behind the tangent plane at p), P < 0 outside; near the surface |P| is the distance to the
surface, so P works as a truncated signed distance. The KD-tree is built once per object.

Known limit (of the method): a point that has crossed more than half of a thin wall finds its
nearest point on the far side and reads as outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from unicontact_perception.errors import InvalidInput


@dataclass(frozen=True)
class FieldValues:
    """Potential of a set of query points.

    potential: [L] P(l) [m] (> 0 inside the object); normals: [L,3] inward unit normal of the
    nearest cloud point (object frame); evaluated: [L] bool, False where the point lies outside
    the cloud's bounding box grown by `reach` (its potential is then set to -reach, i.e. far).
    """

    potential: np.ndarray
    normals: np.ndarray
    evaluated: np.ndarray


class PotentialField:
    """P(l) = n . (l - p) over an object point cloud with inward normals (paper §3.4).

    points: [N,3] object surface points [m]; normals: [N,3] inward normals (normalised here).
    `reach` [m]: query points farther than this outside the cloud's axis-aligned bounding box
    are not looked up (they cannot be inside nor within `reach` of the surface).
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, reach: float = 0.02) -> None:
        points = np.asarray(points, dtype=float)
        normals = np.asarray(normals, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise InvalidInput(f"object cloud must be [N,3] with N >= 1, got {points.shape}",
                               shape=points.shape)
        if normals.shape != points.shape:
            raise InvalidInput(f"object normals {normals.shape} do not match points "
                               f"{points.shape}", points=points.shape, normals=normals.shape)
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
            raise InvalidInput("object cloud or normals contain NaN/inf")
        norms = np.linalg.norm(normals, axis=1)
        if np.any(norms < 1e-9):
            raise InvalidInput("object normals contain zero vectors",
                               count=int(np.sum(norms < 1e-9)))
        if reach <= 0:
            raise InvalidInput(f"reach must be > 0, got {reach}", reach=reach)
        self.points = points
        self.normals = normals / norms[:, None]
        self.reach = float(reach)
        self.box_lower = points.min(axis=0) - reach
        self.box_upper = points.max(axis=0) + reach
        self.tree = cKDTree(points)

    def evaluate(self, query: np.ndarray) -> FieldValues:
        """Potential of query points [L,3] (object frame) [m]."""
        query = np.asarray(query, dtype=float)
        inside_box = np.all((query >= self.box_lower) & (query <= self.box_upper), axis=1)
        potential = np.full(len(query), -self.reach)
        normals = np.zeros_like(query)
        if np.any(inside_box):
            near = query[inside_box]
            _, idx = self.tree.query(near)
            n = self.normals[idx]
            potential[inside_box] = np.einsum("ij,ij->i", n, near - self.points[idx])
            normals[inside_box] = n
        return FieldValues(potential=potential, normals=normals, evaluated=inside_box)

    def penetration(self, query: np.ndarray) -> float:
        """Deepest penetration max(0, max P) over query points [L,3] [m]."""
        if len(query) == 0:
            return 0.0
        return max(0.0, float(np.max(self.evaluate(query).potential)))
