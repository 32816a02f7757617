"""`bench meshes` (bench/meshes.py): its objects, clouds and mesh signed distance, against
independent geometry (a tetrahedron's centroid is its vertex mean; a polytope's inside is
the intersection of its faces' half-spaces)."""

from __future__ import annotations

import numpy as np

from unicontact_planner.bench.meshes import make_mesh, mesh_signed_distance, sample_surface


def _half_space_depth(mesh, points):
    """max over faces of n_out . (p - vertex): < 0 exactly inside a convex polytope [m]."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, v[f[:, 0]])
    return (points @ normals.T - offsets).max(axis=1)


def test_tetrahedron_is_centred_at_its_volume_centroid():
    mesh = make_mesh("tetrahedron", np.random.default_rng(0))
    np.testing.assert_allclose(np.asarray(mesh.vertices).mean(axis=0), 0.0, atol=1e-12)


def test_signed_distance_sign_matches_the_half_spaces_of_a_polytope():
    rng = np.random.default_rng(1)
    for name in ("octahedron", "icosahedron", "tetrahedron"):
        mesh = make_mesh(name, rng)
        sdf = mesh_signed_distance(mesh)
        query = rng.uniform(-0.06, 0.06, size=(20000, 3))
        depth = _half_space_depth(mesh, query)
        clear = np.abs(depth) > 2e-4               # float32 rays: skip the surface itself
        assert np.array_equal(sdf(query[clear]) < 0, depth[clear] < 0), name
        # magnitude inside: the distance to the nearest face plane
        inside = depth < -2e-4
        np.testing.assert_allclose(sdf(query[inside]), depth[inside], atol=1e-5)


def test_surface_samples_lie_on_the_mesh_with_inward_normals():
    rng = np.random.default_rng(2)
    for name in ("torus", "cone"):
        mesh = make_mesh(name, rng)
        points, normals = sample_surface(mesh, 500, rng)
        sdf = mesh_signed_distance(mesh)
        assert np.abs(sdf(points)).max() < 1e-5
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
        # 0.1 mm along the normal is inside (but for points that close to a sharp rim);
        # on the torus, whose tube is 15 mm thick, so is 1 mm
        assert np.mean(sdf(points + 1e-4 * normals) < 0) > 0.98
        if name == "torus":
            assert np.all(sdf(points + 1e-3 * normals) < 0)
