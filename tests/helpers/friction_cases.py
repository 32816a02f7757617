"""A wrench that only the full friction cone can make: a push on one flat face, tilted
between the planning cone's and the true cone's half-angles."""

from __future__ import annotations

import numpy as np

from unicontact_perception.object_cloud import ObjectCloud

TILT = np.radians(24.0)   # between atan(0.4) = 21.8 deg and atan(0.5) = 26.6 deg
COM = np.array([0.0, 0.0, -0.02])  # [m] the object lies below its top face z = 0


def tilted_push_on_a_face(force: float = 2.0) -> tuple[ObjectCloud, np.ndarray]:
    """(cloud of a 4 x 4 cm face at z = 0, inward normals -z; wrench [6] about COM): a push
    `force` [N] tilted TILT from the normal towards +x, through the face's centre. Any
    contacts on the face make it with mu = 0.5 (at the centre), none with mu = 0.4: every
    force of that cone, and so every sum of them, is within 21.8 deg of the normal."""
    g = np.linspace(-0.02, 0.02, 21)
    x, y = np.meshgrid(g, g)
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    normals = np.tile([0.0, 0.0, -1.0], (len(points), 1))
    f = force * np.array([np.sin(TILT), 0.0, -np.cos(TILT)])
    wrench = np.concatenate([f, np.cross(np.zeros(3) - COM, f)])
    return ObjectCloud.create(points, normals, frame="object", com=COM), wrench
