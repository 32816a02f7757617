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


def low_poly_torus_points(n: int = 1024, seed: int = 0) -> np.ndarray:
    """[n, 3] exact, area-uniform samples (float32-rounded, as a cloud message carries
    them) of Open3D's 40 x 20-facet torus (radii 4.5 / 1.5 cm, `bench meshes`' own): about
    a facet per sample, so normals estimated from them miss the facets."""
    import open3d as o3d

    torus = o3d.geometry.TriangleMesh.create_torus(0.045, 0.015, 40, 20)
    vertices, triangles = np.asarray(torus.vertices), np.asarray(torus.triangles)
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(triangles), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    points = ((1 - s)[:, None] * a[face] + (s * (1 - r2))[:, None] * b[face]
              + (s * r2)[:, None] * c[face])
    return points.astype(np.float32).astype(np.float64)
