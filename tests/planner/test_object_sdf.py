"""The batched IK's signed distance grid (ik/object_sdf.py) against exact SDFs of primitives."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers.clouds import box_cloud, sphere_cloud

from unicontact_planner.scenarios.objects import make_object
from unicontact_planner.ik.object_sdf import (EnvironmentSDF, Obstacles, object_sdf,
                                              obstacle_depth)
from unicontact_planner.ik.potential_field import PotentialField

RADIUS, CENTRE = 0.035, np.array([0.01, -0.02, 0.03])


def test_sphere_distance_and_gradient_match_the_exact_sdf_near_the_surface():
    points, normals = sphere_cloud(4096, radius=RADIUS, center=CENTRE, rng=0)
    grid = object_sdf(PotentialField(points, normals))
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    exact = rng.uniform(-0.008, 0.008, size=4000)           # signed distance, > 0 outside
    query = CENTRE + directions * (RADIUS + exact)[:, None]
    d, grad = grid.query(torch.as_tensor(query))
    d, grad = d.numpy(), grad.numpy()
    assert grid.spacing < 4e-3
    assert np.abs(d - exact).max() < 1.0e-3
    assert np.sign(d[np.abs(exact) > 1e-3]).tolist() == np.sign(exact[np.abs(exact) > 1e-3]).tolist()
    cosine = np.einsum("ij,ij->i", grad, directions) / np.linalg.norm(grad, axis=1)
    assert np.percentile(cosine, 5) > 0.98       # the outward radial direction


def test_box_faces_read_their_distance_and_far_points_read_free():
    size = np.array([0.08, 0.06, 0.05])
    points, normals = box_cloud(4096, size=tuple(size), center=tuple(CENTRE), rng=0)
    grid = object_sdf(PotentialField(points, normals))
    rng = np.random.default_rng(2)
    # points over the middle of each face (>= 1 cm from its edges), 0-6 mm off it
    query, exact = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            q = CENTRE + rng.uniform(-1, 1, size=(300, 3)) * (size / 2 - 0.01)
            offset = rng.uniform(-0.006, 0.006, size=300)
            q[:, axis] = CENTRE[axis] + sign * (size[axis] / 2 + offset)
            query.append(q)
            exact.append(offset)
    query, exact = np.concatenate(query), np.concatenate(exact)
    d = grid.value(torch.as_tensor(query)).numpy()
    assert np.abs(d - exact).max() < 0.6e-3      # planes are exact under trilinear lookups
    far = CENTRE + np.array([[0.3, 0.0, 0.0], [0.0, -0.4, 0.2]])
    assert np.all(grid.value(torch.as_tensor(far)).numpy() == grid.far)
    assert np.all(grid.gradient(torch.as_tensor(far)).numpy() == 0.0)


def test_single_view_reads_behind_the_visible_surface_as_inside():
    obj = make_object("sphere", 3)
    view = obj.partial_cloud(2048, seed=0)
    field = PotentialField(view.points, view.normals)
    assert not field.closed
    grid = object_sdf(field)
    rng = np.random.default_rng(3)
    idx = rng.choice(len(view.points), 400)
    behind = view.points[idx] + 0.004 * view.normals[idx]     # 4 mm behind the seen surface
    ahead = view.points[idx] - 0.004 * view.normals[idx]      # 4 mm in front of it
    assert np.mean(grid.value(torch.as_tensor(behind)).numpy() < 0) > 0.97
    assert np.mean(grid.value(torch.as_tensor(ahead)).numpy() > 0) > 0.97


def test_support_slab_and_scene_points_are_obstacles_only_where_they_are():
    points, normals = sphere_cloud(2048, radius=RADIUS, center=CENTRE, rng=0)
    field = PotentialField(points, normals)
    table = CENTRE[2] - RADIUS
    scene = np.array([[CENTRE[0] + 0.10, CENTRE[1], table + 0.02]])
    obstacles = Obstacles(support_plane=(np.array([0.0, 0.0, 2.0]), -2.0 * table),
                          points=scene, radius=0.01, support_centre=CENTRE,
                          support_radius=0.3, support_thickness=0.04)
    env = EnvironmentSDF(object_sdf(field), obstacles,
                         (CENTRE - 0.4, CENTRE + 0.4))
    probe = np.array([
        [CENTRE[0] + 0.15, CENTRE[1], table - 0.01],    # 1 cm into the table top
        [CENTRE[0] + 0.15, CENTRE[1], table + 0.05],    # 5 cm above it
        [CENTRE[0] + 0.15, CENTRE[1], table - 0.10],    # under the slab: free
        [CENTRE[0] + 0.50, CENTRE[1], table - 0.01],    # beyond the table's radius: free
        scene[0] + [0.0, 0.0, 0.015],                   # 5 mm off the scene point's ball
    ])
    exact = np.array([-0.01, np.nan, np.inf, np.inf, 0.005])
    d, grad = env.query(torch.as_tensor(probe))
    d = d.numpy()
    assert abs(d[0] - exact[0]) < 1e-9 and np.allclose(grad.numpy()[0], [0, 0, 1])
    # free points read at least the object's truncation distance (its field's reach)
    reach = field.reach
    assert d[1] >= reach - 1e-9 and d[2] >= reach - 1e-9 and d[3] >= reach - 1e-9
    assert abs(d[4] - exact[4]) < 0.004          # scene distances on a 1 cm grid
    depth = obstacle_depth(obstacles, probe)
    assert abs(depth - 0.01) < 1e-9              # the deepest: 1 cm into the table top


def _assert_gradient_matches_central_differences(env, obstacles, probe, step=1e-6):
    """The environment's support gradient at probe [N, 3] against central differences of
    the obstacles' exact (numpy) support distance."""
    grad = env._plane_gradient(torch.as_tensor(probe)).numpy()
    numeric = np.stack([(obstacles.plane_distance(probe + step * e)
                         - obstacles.plane_distance(probe - step * e)) / (2 * step)
                        for e in np.eye(3)], axis=1)
    assert np.abs(grad - numeric).max() < 1e-5


def _disc_surface(radius: float, thickness: float, spacing: float) -> np.ndarray:
    """Dense samples [S, 3] of a solid disc's surface (top at z = 0, axis z, centre 0)."""
    ring = np.arange(0.0, 2 * np.pi, spacing / radius)
    rings = []
    for r in np.arange(0.0, radius + 1e-12, spacing):
        angles = ring if r > 0 else np.zeros(1)
        rings.append(np.c_[r * np.cos(angles), r * np.sin(angles)])
    cap = np.concatenate(rings)
    side_z = np.arange(-thickness, 1e-12, spacing)
    side = np.array([[radius * np.cos(a), radius * np.sin(a), z] for a in ring for z in side_z])
    return np.concatenate([np.c_[cap, np.zeros(len(cap))], np.c_[cap, np.full(len(cap), -thickness)],
                           side])


def test_support_disc_reads_its_exact_signed_distance_and_gradient():
    """The table top is a solid disc: its signed distance against the distance to densely
    sampled surface points (sign from the containment test), its gradient against finite
    differences, and an arm below the table is pushed out, not through."""
    radius, thickness = 0.2, 0.1
    obstacles = Obstacles(support_plane=(np.array([0.0, 0.0, 1.0]), 0.0),
                          support_centre=np.zeros(3), support_radius=radius,
                          support_thickness=thickness)
    points, normals = sphere_cloud(512, radius=0.03, center=(0.0, 0.0, 0.03), rng=0)
    env = EnvironmentSDF(object_sdf(PotentialField(points, normals)), obstacles)
    rng = np.random.default_rng(5)
    probe = rng.uniform([-0.3, -0.3, -0.2], [0.3, 0.3, 0.1], size=(400, 3))
    probe = probe[np.linalg.norm(probe - [0, 0, 0.03], axis=1) > 0.08]   # away from the object
    spacing = 1.0e-3
    surface = _disc_surface(radius, thickness, spacing)
    from scipy.spatial import cKDTree
    unsigned = cKDTree(surface).query(probe)[0]
    inside = (np.linalg.norm(probe[:, :2], axis=1) < radius) & (probe[:, 2] < 0) & (
        probe[:, 2] > -thickness)
    exact = np.where(inside, -unsigned, unsigned)
    disc = obstacles.plane_distance(probe)
    assert np.abs(disc - exact).max() < spacing
    assert np.sign(disc[np.abs(exact) > spacing]).tolist() == np.sign(
        exact[np.abs(exact) > spacing]).tolist()
    _assert_gradient_matches_central_differences(env, obstacles, probe)
    # a point in the disc's lower half, near the axis, is pushed down, out of the bottom
    below = torch.tensor([[0.01, 0.0, -0.08]], dtype=torch.float64)
    assert np.allclose(env._plane_gradient(below).numpy(), [[0, 0, -1]])
    assert abs(obstacle_depth(obstacles, below.numpy()) - 0.02) < 1e-12


def test_scene_field_over_an_arms_reach_is_bounded_and_reads_the_point_distances():
    from scipy.spatial import cKDTree

    from unicontact_planner.ik.object_sdf import MAX_SCENE_CELLS_PER_AXIS, scene_sdf

    rng = np.random.default_rng(5)
    clutter = rng.uniform([0.2, -0.3, 0.0], [0.5, 0.3, 0.3], (1500, 3))
    obstacles = Obstacles(points=clutter, radius=0.01)
    box = (np.array([-0.8, -0.8, -0.5]), np.array([1.2, 0.8, 1.0]))   # 2 m: a MOVO arm
    field = scene_sdf(obstacles, box)
    assert max(field.shape) <= MAX_SCENE_CELLS_PER_AXIS
    probe = rng.uniform(box[0] + 0.05, box[1] - 0.05, (4000, 3))
    exact = cKDTree(clutter).query(probe)[0] - obstacles.radius
    read = field.value(torch.as_tensor(probe)).numpy()
    near = exact < 2.0 * field.spacing
    # trilinear reading of a 1-Lipschitz field: off by at most the cell diagonal
    assert near.sum() > 100
    assert np.max(np.abs(read[near] - exact[near])) <= np.sqrt(3) * field.spacing
    # farther points read at least a few cells free, never inside
    assert np.all(read[~near] >= min(2.0 * field.spacing - obstacles.radius, 0.0))
    assert np.all(read[exact > 5.0 * field.spacing] > 3.0 * field.spacing - obstacles.radius)


def test_table_box_from_the_outline_reads_its_signed_distance_grown_by_the_clearance():
    """With perception's outline the table is the box under it (as unicontact_control
    checks motions), grown by the clearance: its distance against densely sampled box
    surface points, the gradient against finite differences, and below the plane beyond
    the table's edge is free (where a fixed arm's shoulder is)."""
    from scipy.spatial import cKDTree

    from unicontact_planner.ik.object_sdf import SUPPORT_BOX_THICKNESS, scene_obstacles

    yaw = 0.3
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[0.6, -0.7], [1.4, -0.7], [1.4, 0.7], [0.6, 0.7]])
    outline = np.c_[corners @ np.array([[c, s], [-s, c]]), np.full(4, 0.72)]
    clearance = 0.01
    obstacles = scene_obstacles([0.0, 0.0, 1.0, -0.72], np.zeros((0, 3)), [0.8, 0.0, 0.75],
                                clearance, outline)
    assert obstacles.support_box is not None
    half = np.array([0.4, 0.7, SUPPORT_BOX_THICKNESS / 2]) + clearance
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    centre = R @ [1.0, 0.0, 0.0] + [0.0, 0.0, 0.72 - SUPPORT_BOX_THICKNESS / 2]
    spacing = 2.0e-3
    grids = [np.arange(-h, h + 1e-12, spacing) for h in half]
    faces = []
    for axis in range(3):
        others = [grids[k] for k in range(3) if k != axis]
        a, b = np.meshgrid(*others, indexing="ij")
        for side in (-1.0, 1.0):
            face = np.zeros((a.size, 3))
            face[:, [k for k in range(3) if k != axis]] = np.c_[a.ravel(), b.ravel()]
            face[:, axis] = side * half[axis]
            faces.append(face)
    surface = np.concatenate(faces) @ R.T + centre
    rng = np.random.default_rng(2)
    probe = np.r_[rng.uniform([0.4, -1.0, 0.6], [1.6, 1.0, 0.8], (600, 3)),
                  rng.uniform([0.6, -0.5, 0.72], [1.2, 0.5, 0.75], (100, 3))]
    local = (probe - centre) @ R
    inside = np.all(np.abs(local) < half, axis=1)
    unsigned = cKDTree(surface).query(probe)[0]
    exact = np.where(inside, -unsigned, unsigned)
    read = obstacles.plane_distance(probe)
    assert np.abs(read - exact).max() < spacing
    # a point 4 mm above the table top is 6 mm inside the grown box; the object's
    # surroundings beyond the table's near edge, below its plane, are free
    assert obstacle_depth(obstacles, np.array([[1.0, 0.0, 0.724]])) == pytest.approx(0.006)
    assert obstacle_depth(obstacles, np.array([[0.3, 0.0, 0.5]])) < 0
    env = EnvironmentSDF(object_sdf(PotentialField(*sphere_cloud(256, radius=0.03,
                                                                 center=(1.0, 0.0, 0.75),
                                                                 rng=0))), obstacles)
    x = torch.as_tensor(probe)
    np.testing.assert_allclose(env._plane_distance(x).numpy(), read, atol=1e-12)
    _assert_gradient_matches_central_differences(env, obstacles, probe)
