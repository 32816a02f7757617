"""Bench objects (bench/objects.py): SDFs against brute-force distances to dense surface
samples, clouds on the surface, inward normals, partial views, wrenches, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from unicontact_perception.errors import InvalidInput
from unicontact_planner.scenarios.objects import (KINDS, SIZE_RANGE, bench_tasks, kinect_axial_sigma,
                                                  make_object, make_objects, task_wrench)
from unicontact_planner.scenarios.shapes import ConvexHull, _point_triangle_distance

G = 9.80665


@pytest.fixture(scope="module")
def objects():
    return {obj.kind: obj for obj in make_objects(len(KINDS), seed=3)}


@pytest.mark.parametrize("kind", KINDS)
def test_sdf_matches_brute_force_distance_to_dense_samples(objects, kind):
    obj = objects[kind]
    # Independent reference: 200k area-uniform samples (other seed), exact nearest distance,
    # sign from the nearest sample's outward normal.
    dense_p, dense_out = obj.shape.sample(200_000, np.random.default_rng(99))
    tree = cKDTree(dense_p)
    cloud = obj.uniform_cloud(600, seed=5)
    rng = np.random.default_rng(0)
    offset = rng.uniform(2e-3, 8e-3, size=len(cloud.points)) * rng.choice([-1, 1], len(cloud.points))
    q = cloud.points - offset[:, None] * cloud.normals       # +offset: outward
    ref, idx = tree.query(q)
    side = np.einsum("ij,ij->i", q - dense_p[idx], dense_out[idx])
    sdf = obj.signed_distance(q)
    clear = np.abs(side) > 5e-4                              # sign unambiguous there
    assert np.mean(np.sign(sdf[clear]) == np.sign(side[clear])) > 0.995
    err = np.abs(np.abs(sdf) - ref)
    assert np.percentile(err, 99) < 3e-4, np.percentile(err, [50, 99, 100])
    assert err.max() < 6e-4


@pytest.mark.parametrize("kind", KINDS)
def test_uniform_cloud_on_surface_with_inward_normals(objects, kind):
    obj = objects[kind]
    cloud = obj.uniform_cloud(2048, seed=1)
    assert cloud.points.shape == (2048, 3)
    exact = kind in ("sphere", "box", "cylinder", "convex")
    assert np.abs(obj.signed_distance(cloud.points)).max() < (1e-9 if exact else 3e-4)
    # Just inside along the normal; within 0.2 mm of an acute hull edge that can leave
    # through the neighbouring face, so those kinds allow a few.
    inside = obj.signed_distance(cloud.points + 2e-4 * cloud.normals) < 0
    assert np.mean(inside) > 0.995 if kind in ("convex", "union") else np.all(inside)
    deeper = np.mean(obj.signed_distance(cloud.points + 1e-3 * cloud.normals) < 0)
    assert deeper > (0.98 if kind in ("convex", "union") else 0.999)
    # Normals agree with the SDF gradient (central differences).
    h = 1e-4
    grad = np.stack([obj.signed_distance(cloud.points + h * e) - obj.signed_distance(cloud.points - h * e)
                     for e in np.eye(3)], axis=1)
    cos = np.einsum("ij,ij->i", -grad / np.linalg.norm(grad, axis=1, keepdims=True), cloud.normals)
    assert np.mean(cos > 0.99) > 0.97


def test_sizes_and_centre_of_mass(objects):
    for obj in objects.values():
        assert SIZE_RANGE[0] - 1e-9 <= obj.size <= SIZE_RANGE[1] + 1e-9
        # Monte-Carlo centroid with an independent seed: the object frame is at the com.
        pts, _ = obj.shape.sample(5000, np.random.default_rng(1))
        box = np.random.default_rng(42).uniform(pts.min(0), pts.max(0), size=(300_000, 3))
        inside = box[obj.signed_distance(box) < 0]
        tol = 1e-9 if obj.kind in ("sphere", "box", "cylinder", "superquadric") else 0.0
        assert np.linalg.norm(inside.mean(0)) < 1.5e-3 + tol


def test_convex_hull_sdf_inside_is_facet_depth_and_triangle_distance_exact():
    rng = np.random.default_rng(2)
    hull = ConvexHull(rng.normal(size=(20, 3)) * 0.03)
    # Inside: the distance to the boundary = min over facets of the plane distance; check
    # against brute force on dense facet samples.
    dense, _ = hull.sample(200_000, np.random.default_rng(3))
    q = rng.normal(size=(300, 3)) * 0.02
    sdf = hull.sdf(q)
    ref = cKDTree(dense).query(q)[0]
    assert np.all(np.sign(sdf) == np.where(hull.step(q) < 0, -1, 1))
    assert np.max(np.abs(np.abs(sdf) - ref)) < 5e-4
    # One triangle, hand-placed points: above the face, past an edge, past a vertex.
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    p = np.array([[0.2, 0.2, 0.5], [0.5, -1.0, 0.0], [2.0, 0.0, 1.0], [0.7, 0.7, 0.0]])
    d = _point_triangle_distance(p, a, b, c)[:, 0]
    np.testing.assert_allclose(d, [0.5, 1.0, np.sqrt(2.0), np.sqrt(2 * 0.2 ** 2)], atol=1e-12)


def test_partial_cloud_is_one_view_with_kinect_noise():
    obj = make_object("box", seed=11)
    view = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    clean = obj.partial_cloud(4096, seed=0, view=view, distance=0.9, noise=False)
    camera = 0.9 * view
    assert np.abs(obj.signed_distance(clean.points)).max() < 1e-6
    # Every point is visible: the segment to the camera stays outside the solid.
    s = np.linspace(0.002, 0.3, 60)
    ray = clean.points[:, None, :] + s[None, :, None] * (camera - clean.points)[:, None, :] \
        / np.linalg.norm(camera - clean.points, axis=1)[:, None, None]
    assert obj.signed_distance(ray.reshape(-1, 3)).min() > 0
    # Only the camera side: estimated inward normals point away from the camera.
    assert np.mean(np.einsum("ij,ij->i", clean.normals, camera - clean.points) < 0) > 0.98
    noisy = obj.partial_cloud(4096, seed=0, view=view, distance=0.9, noise=True)
    d = obj.signed_distance(noisy.points)
    assert 0.8e-3 < d.std() < 2.0e-3                      # sigma ~1.3 mm at 0.9 m
    assert noisy.num_points <= 4096 and np.allclose(noisy.com, 0)


def test_kinect_sigma_matches_the_model_by_hand():
    assert kinect_axial_sigma(0.9, 0.0) == pytest.approx(1e-3 * (1.5 - 0.45 + 0.3 * 0.81))
    th = np.deg2rad(45)
    extra = 0.1 * 1.0 ** 1.5 * th ** 2 / (np.pi / 2 - th) ** 2
    assert kinect_axial_sigma(1.0, th) == pytest.approx(1e-3 * (1.3 + extra))


def test_wrenches_per_task():
    rng = np.random.default_rng(0)
    for _ in range(20):
        lift = task_wrench("lift", rng)
        assert np.allclose(lift[[0, 1, 3, 4, 5]], 0) and 0.1 * G - 1e-9 <= lift[2] <= 0.5 * G + 1e-9
        push = task_wrench("push", rng)
        assert push[2] == 0 and np.allclose(push[3:], 0) and 1 <= np.linalg.norm(push) <= 5
        twist = task_wrench("twist", rng)
        assert np.allclose(twist[:3], 0) and 0.02 <= np.linalg.norm(twist[3:]) <= 0.1 + 1e-12
        comb = task_wrench("combined", rng)
        assert np.allclose(comb[:2], 0) and 0.01 <= np.linalg.norm(comb[3:]) <= 0.03 + 1e-12
    with pytest.raises(InvalidInput, match="unknown bench task"):
        task_wrench("juggle", rng)


def test_bench_tasks_deterministic_and_mixed():
    a = bench_tasks(8, seed=4, partial_fraction=0.25, num_points=256)
    b = bench_tasks(8, seed=4, partial_fraction=0.25, num_points=256)
    assert [t.task_name for t in a] == [t.task_name for t in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.cloud.points, y.cloud.points)
        np.testing.assert_array_equal(x.wrench, y.wrench)
    obj, cloud, wrench, name = a[0]                       # unpacks as a 4-tuple
    assert wrench.shape == (6,) and name in ("lift", "push", "twist", "combined")
    assert sum(t.partial for t in a) == 2
    assert {t.object.kind for t in a} >= {"sphere", "box", "cylinder", "superquadric", "convex", "union"}
    assert len({t.task_name for t in a}) == 4
    c = bench_tasks(8, seed=5, num_points=256)
    assert not np.array_equal(a[1].cloud.points, c[1].cloud.points)
    # Object i depends on (seed, i) only: a longer list starts with the same objects.
    longer = bench_tasks(10, seed=4, partial_fraction=0.0, num_points=256)
    np.testing.assert_array_equal(longer[1].object.uniform_cloud(64).points,
                                  a[1].object.uniform_cloud(64).points)


def test_bad_input():
    with pytest.raises(InvalidInput, match="unknown bench object kind"):
        make_object("torus", 0)
    with pytest.raises(InvalidInput, match="partial_fraction"):
        bench_tasks(2, partial_fraction=1.5)
    with pytest.raises(InvalidInput, match="cloud size"):
        make_object("sphere", 0).uniform_cloud(0)
