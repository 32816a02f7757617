"""Wrench geometry: frames, G(p), polyhedral friction cones, dG/dp (finite differences)."""

import numpy as np
import pytest
from scipy.optimize import nnls

from unicontact_perception.errors import InvalidInput
from unicontact_perception.wrench import (cone_violation, edge_wrenches, friction_cone_edges,
                                          friction_cone_facets, inscribed_polygon_halfspaces,
                                          net_wrench, tangent_basis, wrench_basis,
                                          wrench_residual_norms, wrench_tangent_jacobian)


def unit_vectors(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_tangent_basis_is_a_right_handed_frame_with_z_along_the_normal():
    rng = np.random.default_rng(0)
    n = np.concatenate([unit_vectors(rng, 200), np.eye(3), -np.eye(3)])
    R = tangent_basis(n)
    for Ri, ni in zip(R, n):
        np.testing.assert_allclose(Ri.T @ Ri, np.eye(3), atol=1e-12)
        assert np.linalg.det(Ri) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(Ri[:, 2], ni, atol=1e-12)


def test_wrench_basis_matches_forces_and_moments_composed_by_hand():
    rng = np.random.default_rng(1)
    p, n, com = rng.normal(size=(5, 3)), unit_vectors(rng, 5), rng.normal(size=3)
    f_local = rng.normal(size=(5, 3))
    G = wrench_basis(p, n, com)
    R = tangent_basis(n)
    for i in range(5):
        f = f_local[i, 0] * R[i][:, 0] + f_local[i, 1] * R[i][:, 1] + f_local[i, 2] * n[i]
        moment = np.array([(p[i] - com)[1] * f[2] - (p[i] - com)[2] * f[1],
                           (p[i] - com)[2] * f[0] - (p[i] - com)[0] * f[2],
                           (p[i] - com)[0] * f[1] - (p[i] - com)[1] * f[0]])
        np.testing.assert_allclose(G[i] @ f_local[i], np.concatenate([f, moment]), atol=1e-12)
    world = np.einsum("kij,kj->ki", R, f_local)
    np.testing.assert_allclose(np.einsum("kwj,kj->w", G, f_local), net_wrench(p, world, com), atol=1e-12)


@pytest.mark.parametrize("mu,k", [(0.5, 8), (0.3, 4), (1.0, 16), (0.2, 3)])
def test_polyhedral_cone_forces_are_inside_the_true_cone(mu, k):
    rng = np.random.default_rng(2)
    E = friction_cone_edges(mu, k)
    # vertices lie on the true cone: ||f_t|| = mu f_n
    np.testing.assert_allclose(np.linalg.norm(E[:, :2], axis=1), mu * E[:, 2], atol=1e-12)
    coeffs = rng.exponential(size=(500, k)) * (rng.random((500, k)) < 0.5)
    forces_local = coeffs @ E
    n = unit_vectors(rng, 500)
    world = np.einsum("kij,kj->ki", tangent_basis(n), forces_local)
    assert np.max(cone_violation(world, n, mu)) <= 1e-12
    # a force just outside the true cone is flagged with its excess
    out = np.array([[mu * 1.1, 0.0, 1.0]])
    assert cone_violation(out, np.array([[0.0, 0.0, 1.0]]), mu)[0] == pytest.approx(0.1 * mu)


@pytest.mark.parametrize("mu,k", [(0.5, 8), (0.3, 5)])
def test_facets_describe_exactly_the_cone_spanned_by_the_edges(mu, k):
    rng = np.random.default_rng(3)
    A, E = friction_cone_facets(mu, k), friction_cone_edges(mu, k)
    # each edge lies on exactly two facets and inside the others
    vals = E @ A.T
    assert np.all(vals <= 1e-12) and np.all(np.sum(np.abs(vals) < 1e-12, axis=1) == 2)
    # membership by facets == membership by non-negative edge combination (NNLS)
    f = np.column_stack([rng.uniform(-1.2 * mu, 1.2 * mu, (400, 2)), rng.uniform(-0.1, 1, 400)])
    by_facets = np.all(f @ A.T <= 1e-12, axis=1)
    by_edges = np.array([nnls(E.T, fi)[1] < 1e-9 for fi in f])
    assert np.array_equal(by_facets, by_edges)
    assert 20 < by_facets.sum() < 380  # both cases exercised
    # the inscribed disk of radius mu cos(pi/k) is inside the polyhedral cone
    phi = rng.uniform(0, 2 * np.pi, 100)
    inner = np.column_stack([mu * np.cos(np.pi / k) * np.cos(phi), mu * np.cos(np.pi / k) * np.sin(phi),
                             np.ones(100)])
    assert np.all(inner @ A.T <= 1e-12)


def test_inscribed_polygon_lies_in_the_disk_and_touches_it_at_its_vertices():
    normals, offset = inscribed_polygon_halfspaces(8)
    theta = 2 * np.pi * np.arange(8) / 8
    vertices = np.column_stack([np.cos(theta), np.sin(theta)])
    assert np.all(vertices @ normals.T <= offset + 1e-12)
    # every point of the polygon is within the unit disk: its vertices are the farthest
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (5000, 2))
    inside = np.all(x @ normals.T <= offset, axis=1)
    assert np.all(np.linalg.norm(x[inside], axis=1) <= 1 + 1e-12)
    assert inside.mean() > 0.85 * 2 * np.sqrt(2) / 4  # the octagon has 90 % of the disk's area


def test_edge_wrenches_are_G_times_the_edges():
    rng = np.random.default_rng(5)
    p, n = rng.normal(size=(3, 3)), unit_vectors(rng, 3)
    W = edge_wrenches(p, n, 0.4, 6, com=np.ones(3))
    G = wrench_basis(p, n, np.ones(3))
    for i in range(3):
        np.testing.assert_allclose(W[i], (G[i] @ friction_cone_edges(0.4, 6).T).T, atol=1e-12)


def test_tangent_jacobian_with_frame_held_matches_finite_differences():
    rng = np.random.default_rng(6)
    p, n, com = rng.normal(size=(4, 3)), unit_vectors(rng, 4), rng.normal(size=3)
    f = rng.normal(size=(4, 3))
    R = tangent_basis(n)
    J = wrench_tangent_jacobian(p, n, f, com)
    h = 1e-6
    for k in range(2):
        plus = wrench_basis(p + h * R[:, :, k], n, com, frames=R)
        minus = wrench_basis(p - h * R[:, :, k], n, com, frames=R)
        fd = np.einsum("kwj,kj->kw", plus - minus, f) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-7)


def _rotation_taking(a, b):
    """Minimal rotation (no twist) taking unit a to unit b (Rodrigues)."""
    v, c = np.cross(a, b), float(a @ b)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def test_tangent_jacobian_with_curvature_matches_moving_on_a_sphere():
    rng = np.random.default_rng(7)
    rho, com = 0.07, np.array([0.01, -0.02, 0.03])
    dirs = unit_vectors(rng, 4)
    p, n = rho * dirs, -dirs  # sphere about the origin, inward normals
    R = tangent_basis(n)
    f = rng.normal(size=(4, 3)) + np.array([0, 0, 3.0])
    S = np.repeat((-np.eye(2) / rho)[None], 4, axis=0)  # dn = -dp / rho
    J = wrench_tangent_jacobian(p, n, f, com, frames=R, shape_operators=S)

    def moved(i, delta):
        q = p[i] + R[i][:, :2] @ delta
        q = rho * q / np.linalg.norm(q)  # back onto the sphere (second order)
        Rq = _rotation_taking(n[i], -q / rho) @ R[i]
        return wrench_basis(q[None], None, com, frames=Rq[None])[0] @ f[i]

    h = 1e-6
    for i in range(4):
        for k in range(2):
            e = np.zeros(2)
            e[k] = h
            fd = (moved(i, e) - moved(i, -e)) / (2 * h)
            np.testing.assert_allclose(J[i, :, k], fd, atol=1e-6)
    # and the flat-frame Jacobian misses the rotation (the check can fail)
    J_flat = wrench_tangent_jacobian(p, n, f, com, frames=R)
    assert np.max(np.abs(J_flat - J)) > 1.0


def test_residual_norms_split_force_and_torque():
    f, t = wrench_residual_norms([1, 2, 2, 0, 0, 0.3], [0, 0, 0, 0, 0.4, 0])
    assert (f, t) == (pytest.approx(3.0), pytest.approx(0.5))


def test_bad_inputs_raise_invalid_input():
    with pytest.raises(InvalidInput, match="friction coefficient"):
        friction_cone_edges(-0.1)
    with pytest.raises(InvalidInput, match="edges"):
        friction_cone_facets(0.5, 2)
    with pytest.raises(InvalidInput, match="one normal"):
        wrench_basis(np.zeros((3, 3)), np.tile([0, 0, 1.0], (2, 1)))
    with pytest.raises(InvalidInput, match="non-zero"):
        tangent_basis(np.zeros((1, 3)))
    with pytest.raises(InvalidInput, match="shape_operators"):
        wrench_tangent_jacobian(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), np.ones((2, 3)),
                                shape_operators=np.zeros((1, 2, 2)))


def test_cone_margin_deg_is_atan_mu_minus_the_angle_to_the_normal():
    """Forces built at known angles about random normals: margin = atan(mu) - angle,
    negative outside the cone and for a pull; a zero force is at the apex (0)."""
    from unicontact_perception.wrench import cone_margin_deg, tangent_basis

    rng = np.random.default_rng(7)
    normals = rng.normal(size=(6, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    frames = tangent_basis(normals)
    angles = np.radians([0.0, 10.0, 26.0, 30.0, 120.0, 45.0])
    forces = 3.0 * (np.cos(angles)[:, None] * normals + np.sin(angles)[:, None] * frames[:, :, 0])
    forces[-1] = 0.0
    margin = cone_margin_deg(forces, 2.0 * normals, mu=0.5)   # the normal's length is irrelevant
    expected = np.degrees(np.arctan(0.5) - angles)
    expected[-1] = 0.0
    np.testing.assert_allclose(margin, expected, atol=1e-9)
    assert margin[2] > 0 > margin[3]    # atan(0.5) = 26.57 deg lies between them
