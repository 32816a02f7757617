"""Object potential field of the collision-free IK (paper §3.4, stage two).

For a point l the potential is P(l) = n_p . (l - p), with p the object cloud point nearest
to l and n_p its inward unit normal (object frame). P > 0 means l lies inside the object
(behind the tangent plane at p), P < 0 outside; near the surface |P| is the distance to the
surface, so P works as a truncated signed distance. The KD-tree is built once per object.

Closed clouds (the whole surface sampled) also get the validity test of Hoppe et al. 1992
("Surface reconstruction from unorganized points", §4): P is trusted only where l projects
onto the tangent plane of p within `lateral_factor` x the local sample spacing of p; farther
out, l lies beyond where that patch of surface ends (past an edge or a bend) and it reads as
outside at its distance to p. Without it, a point 42 mm outside a box, beyond an edge, read
as 2.9 mm inside (its nearest sample was on the face below it). A single view is left
without the test: there, a point past the visible patch may be inside the hidden side, and
reading it as inside is the safe error. A cloud is closed when its mean unit normal is
near zero (the integral of n dA over a closed surface is zero; a view's normals all face the
camera).

Known limit (of the method): a point that has crossed more than half of a thin wall finds its
nearest point on the far side and reads as outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from unicontact_perception.errors import InvalidInput


# Hoppe's validity radius: this many times a sample's distance to its 8th neighbour
# (docs/tuning.md).
LATERAL_FACTOR = 1.5
SPACING_NEIGHBOURS = 8
CLOSED_MEAN_NORMAL = 0.2   # |mean unit normal| below this: a closed cloud


def is_closed_cloud(normals: np.ndarray) -> bool:
    """Whether unit normals [N,3] look like samples of a whole closed surface: their mean
    is near zero (a single view's mean unit normal is ~0.5-0.8 long)."""
    return bool(np.linalg.norm(np.mean(normals, axis=0)) < CLOSED_MEAN_NORMAL)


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
    closed: whether the cloud samples a whole closed surface (module doc; None: decided by
    is_closed_cloud); lateral_factor: the validity radius in units of each sample's
    distance to its SPACING_NEIGHBOURS-th neighbour.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray, reach: float = 0.02,
                 closed: bool | None = None, lateral_factor: float = LATERAL_FACTOR) -> None:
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
        self.closed = is_closed_cloud(self.normals) if closed is None else bool(closed)
        self._valid_radius_sq = None   # [N] m^2: a closed cloud's squared validity radius
        if self.closed and len(points) > SPACING_NEIGHBOURS:
            spacing = self.tree.query(points, k=SPACING_NEIGHBOURS + 1)[0][:, -1]
            self._valid_radius_sq = (lateral_factor * spacing) ** 2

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
            offset = near - self.points[idx]
            along = np.einsum("ij,ij->i", n, offset)
            if self._valid_radius_sq is not None:   # Hoppe's test (module doc)
                distance_sq = np.einsum("ij,ij->i", offset, offset)
                beyond = distance_sq - along ** 2 > self._valid_radius_sq[idx]
                if beyond.any():
                    along[beyond] = -np.sqrt(distance_sq[beyond])
            potential[inside_box] = along
            normals[inside_box] = n
        return FieldValues(potential=potential, normals=normals, evaluated=inside_box)

    def penetration(self, query: np.ndarray) -> float:
        """Deepest penetration max(0, max P) over query points [L,3] [m]."""
        if len(query) == 0:
            return 0.0
        return max(0.0, float(np.max(self.evaluate(query).potential)))
