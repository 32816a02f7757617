"""The object potential field (potential_field.py) against exact signed distances of
primitives: near the surface it reads the signed distance at smooth faces, box edges,
concave creases and thin walls, where the nearest-point reading it replaced
(bench/field.py NearestPointField, the old PotentialField kept as it was) reads points
outside as inside or points inside as free; on a single view, space behind the visible
surface does not read as free."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import smoothing
from unicontact_perception.shapes import Box, Sphere
from unicontact_planner.bench.field_readings import NearestPointField
from unicontact_planner.bench.objects import KINDS, make_object
from unicontact_planner.bench.objects_shapes import Placed, Union
from unicontact_planner.potential_field import PotentialField, is_closed_cloud

TURN = Rotation.from_euler("xyz", [0.3, 0.5, 0.2]).as_matrix()
OUTSIDE, ACCEPT = 0.5e-3, 1.2e-3   # [m] the pipeline's acceptance depth (stages.py)


def _cloud(shape, n=2048, seed=1):
    """n area-uniform samples of `shape` and their inward normals."""
    points, outward = shape.sample(n, np.random.default_rng(seed))
    return points, -outward


def _band(shape, n, seed, band=0.01, near=None):
    """Queries within `band` [m] of the surface of `shape` (surface samples, those where
    near(points) holds, moved by up to `band` in a random direction) and their true depth
    [m] (> 0 inside)."""
    rng = np.random.default_rng(seed)
    surface, _ = shape.sample(40000, rng)
    if near is not None:
        surface = surface[near(surface)]
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = surface[rng.integers(0, len(surface), n)] + (band * rng.random(n))[:, None] * u
    depth = -shape.sdf(x)
    keep = np.abs(depth) <= band
    return x[keep], depth[keep]


def _false_inside(potential, depth):
    """Truly outside by > 0.5 mm, read deeper than the acceptance depth."""
    return int(np.sum((depth < -OUTSIDE) & (potential > ACCEPT)))


def _false_outside(potential, depth):
    """Truly deeper than the acceptance depth, read as free."""
    return int(np.sum((depth > ACCEPT) & (potential <= 0.0)))


def _both(points, normals, x, closed=None):
    """(new reading, old nearest-point reading) at x."""
    new = PotentialField(points, normals, closed=closed).evaluate(x).potential
    return new, NearestPointField(points, normals, closed).potential(x)


def test_sphere_reads_the_signed_distance_and_its_gradient():
    sphere = Placed(Sphere(0.04), TURN, np.array([0.01, -0.02, 0.03]))
    points, normals = _cloud(sphere)
    x, depth = _band(sphere, 4000, seed=2)
    values = PotentialField(points, normals).evaluate(x)
    # within the sampling error of tangent planes ~4.4 mm apart on a 4 cm sphere
    np.testing.assert_allclose(values.potential, depth, atol=4e-4)
    radial = sphere.t - x
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", values.normals, radial)) > np.cos(np.radians(8))


def test_box_edges_read_no_false_inside_where_the_nearest_point_reading_did():
    box = Placed(Box((0.1, 0.07, 0.05)), TURN, np.zeros(3))
    points, normals = _cloud(box)

    def near_edge(p):   # within 4 mm of an edge: two coordinates near their face
        gap = np.abs((p - box.t) @ box.R) - box.shape.half
        return np.sort(gap, axis=1)[:, 1] > -4e-3

    x, depth = _band(box, 6000, seed=3, near=near_edge)
    new, old = _both(points, normals, x)
    assert _false_inside(old, depth) > 30          # the defect (62 of ~6000 here)
    assert _false_inside(new, depth) == 0 and _false_outside(new, depth) == 0
    near = np.abs(depth) < 3e-3
    assert np.percentile(np.abs(new - depth)[near], 99) < 1e-6   # the face planes, exact
    assert np.max(np.abs(new - depth)[near]) < 0.5e-3              # by a corner
    assert np.percentile(np.abs(old - depth)[near], 99) > 2e-3


def test_outside_a_convex_edge_reads_the_distance_to_the_edge():
    box = Placed(Box((0.08, 0.06, 0.04)), TURN, np.zeros(3))
    points, normals = _cloud(box)
    rng = np.random.default_rng(4)
    # Around the edge x = +hx, y = +hy (local), in the quadrant where the edge is nearest.
    hx, hy, _ = box.shape.half
    angle = rng.uniform(0.05, np.pi / 2 - 0.05, 2000)
    radius = rng.uniform(1e-3, 1e-2, 2000)
    local = np.stack([hx + radius * np.cos(angle), hy + radius * np.sin(angle),
                      rng.uniform(-0.01, 0.01, 2000)], axis=1)
    x = local @ box.R.T + box.t
    values = PotentialField(points, normals).evaluate(x)
    np.testing.assert_allclose(values.potential, box.sdf(x) * -1, atol=5e-5)
    # its normal points from l to the edge
    toward = -np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1) @ box.R.T
    assert np.min(np.einsum("ij,ij->i", values.normals, toward)) > 0.999


def _l_shape():
    """A bar with a post standing on it (no coplanar faces): concave creases where the
    post meets the bar's top, convex edges elsewhere."""
    bar = Placed(Box((0.08, 0.03, 0.03)), np.eye(3), np.zeros(3))
    post = Placed(Box((0.026, 0.024, 0.06)), np.eye(3), np.array([0.021, 0.0, 0.035]))
    return Placed(Union([bar, post]), TURN, np.zeros(3))


def test_concave_creases_read_inside_where_the_nearest_point_reading_read_free():
    shape = _l_shape()
    points, normals = _cloud(shape)

    def near_crease(p):   # within 6 mm of the bar's top around the post's foot
        q = (p - shape.t) @ shape.R
        return ((np.abs(q[:, 2] - 0.015) < 6e-3) & (np.abs(q[:, 0] - 0.021) < 0.019)
                & (np.abs(q[:, 1]) < 0.018))

    x, depth = _band(shape, 20000, seed=5, near=near_crease)
    new, old = _both(points, normals, x)
    assert _false_outside(old, depth) > 50         # the defect (~130 of ~20000 here)
    assert _false_inside(old, depth) > 50
    assert _false_outside(new, depth) == 0 and _false_inside(new, depth) == 0
    assert np.percentile(np.abs(new - depth), 95) < 0.3e-3


def test_thin_plate_reads_the_right_side_where_the_nearest_point_reading_did_not():
    plate = Placed(Box((0.06, 0.04, 0.002)), TURN, np.zeros(3))
    points, normals = _cloud(plate)
    x, depth = _band(plate, 6000, seed=6, band=0.004)
    new, old = _both(points, normals, x)
    sure = np.abs(depth) > 0.3e-3
    # the nearest sample often lies on the far face, whose plane says inside
    assert np.sum(sure & (np.sign(old) != np.sign(depth))) > 20
    assert np.sum(sure & (np.sign(new) != np.sign(depth))) == 0
    assert np.percentile(np.abs(new - depth), 99) < 1e-6
    assert np.max(np.abs(new - depth)) < 0.5e-3


def test_bench_objects_closed_clouds_near_the_surface():
    """Every bench shape kind: no false inside, no false outside in the 1 cm band."""
    for kind in KINDS:
        obj = make_object(kind, 11)
        cloud = obj.uniform_cloud(2048, seed=0)
        x, depth = _band(obj.shape, 4000, seed=7)
        new, old = _both(cloud.points, cloud.normals, x)
        assert _false_inside(new, depth) == 0, kind
        assert _false_outside(new, depth) == 0, kind
        if kind == "box":
            assert _false_inside(old, depth) > 0


def test_potential_grows_along_the_returned_normals():
    """normals are the gradient of the reading: a step h along them raises P by h (away
    from the switches between planes), sideways it leaves P as it is."""
    shape = _l_shape()
    points, normals = _cloud(shape)
    field = PotentialField(points, normals)
    x, _ = _band(shape, 3000, seed=8)
    values = field.evaluate(x)
    np.testing.assert_allclose(np.linalg.norm(values.normals, axis=1), 1.0, atol=1e-9)
    h = 1e-5
    up = (field.evaluate(x + h * values.normals).potential
          - field.evaluate(x - h * values.normals).potential) / (2 * h)
    assert np.mean(np.abs(up - 1.0) < 1e-6) > 0.97
    assert np.median(np.abs(up - 1.0)) < 1e-9


def _view(kind, seed, noise):
    """A bench view seen from 0.9 m (as the pipeline sees it: smoothed when noisy) and its
    camera position [m]."""
    obj = make_object(kind, seed)
    v = np.random.default_rng(seed).normal(size=3)
    v /= np.linalg.norm(v)
    cloud = obj.partial_cloud(2048, seed=1, view=v, distance=0.9, noise=noise)
    if noise:
        cloud, _ = smoothing(cloud, 16)
    return obj, cloud, 0.9 * v


@pytest.mark.parametrize("kind,seed", [("union", 7001), ("cylinder", 7001)])
@pytest.mark.parametrize("noise", [False, True])
def test_single_view_unseen_space_is_not_free(kind, seed, noise):
    obj, cloud, camera = _view(kind, seed, noise)
    assert not is_closed_cloud(cloud.normals)
    ray = cloud.points - camera
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    rng = np.random.default_rng(9)
    behind = cloud.points + rng.uniform(2e-3, 0.03, len(ray))[:, None] * ray
    front = cloud.points - rng.uniform(1.5e-3, 0.01, len(ray))[:, None] * ray
    field = PotentialField(cloud.points, cloud.normals)
    old = NearestPointField(cloud.points, cloud.normals)
    free_now = np.sum(field.evaluate(behind).potential <= 0)
    free_before = np.sum(old.potential(behind) <= 0)
    assert free_before >= 10                       # the old box and planes let these out
    assert free_now <= 0.002 * len(ray)
    # seen space in front of the visible surface stays free
    assert np.all(field.evaluate(front).potential <= ACCEPT)


def test_looked_up_boxes():
    sphere = Placed(Sphere(0.03), np.eye(3), np.zeros(3))
    points, normals = _cloud(sphere)
    closed = PotentialField(points, normals, reach=0.02)
    far = closed.evaluate(np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert far.evaluated.tolist() == [False, True]
    assert far.potential[0] == -0.02 and far.potential[1] == pytest.approx(0.03, abs=1e-4)
    # a view of the cap facing +z: 10 cm behind it is unseen (inside), 10 cm in front free
    cap = points[:, 2] > 0.015
    view = PotentialField(points[cap], normals[cap], reach=0.02)
    assert not view.closed
    values = view.evaluate(np.array([[0.0, 0.0, -0.1], [0.0, 0.0, 0.13]]))
    assert values.evaluated.tolist() == [True, False]
    assert values.potential[0] > 0.1 and values.potential[1] == -0.02
    query = np.random.default_rng(10).normal(scale=0.03, size=(500, 3))
    assert view.penetration(query) == pytest.approx(
        max(0.0, view.evaluate(query).potential.max()))
    assert view.penetration(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("n", [1, 2, 5, 30])
def test_small_clouds_read_finite_values(n):
    points, normals = _cloud(Placed(Sphere(0.03), np.eye(3), np.zeros(3)), n=n, seed=3)
    values = PotentialField(points, normals).evaluate(
        np.random.default_rng(11).normal(scale=0.03, size=(200, 3)))
    assert np.all(np.isfinite(values.potential)) and np.all(np.isfinite(values.normals))


def test_bad_input_is_refused():
    p = np.zeros((4, 3))
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    for args, kwargs in [((np.zeros((0, 3)), np.zeros((0, 3))), {}),
                         ((p, np.zeros((4, 3))), {}), ((p, n[:3]), {}),
                         ((np.full((4, 3), np.nan), n), {}), ((p, n), {"reach": 0.0})]:
        with pytest.raises(InvalidInput):
            PotentialField(*args, **kwargs)


def test_closed_and_view_clouds_are_told_apart():
    obj = make_object("box", 7)
    assert is_closed_cloud(obj.uniform_cloud(2048, seed=0).normals)
    assert not is_closed_cloud(obj.partial_cloud(2048, seed=0).normals)
