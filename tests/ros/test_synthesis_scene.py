"""A request's scene and force limit reach the planner (SynthesizeContacts support_plane,
obstacles, max_normal_force), in-process and fast.

- scene_obstacles keeps the robot `clearance` from the support: a point at height h over
  the table reads clearance - h deep (the plane's own distance, computed by hand);
  malformed planes, a plane under which the object lies, and bad clearances are refused.
- transform_scene moves the plane with its points: points on it stay on it, heights are
  kept.
- MOVO: a scene sent in the Kinect frame reaches the solver in base_link (the table top
  of the camera-frame plane is z = 0.72 m there), obstacles in another frame than the
  cloud are WRONG_FRAME, a negative max_normal_force is INVALID_INPUT.
- refine_stage with max_normal_force: every normal force (f . n, recomputed) within the
  cap, and the same proposal without it presses harder (the cap is what binds).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from helpers.clouds import object_cloud  # noqa: E402
from helpers.ros_graph import synthesis_request  # noqa: E402
from unicontact_perception.cloud_io import xyz_to_cloud  # noqa: E402
from unicontact_perception.errors import InvalidInput, WrongFrame  # noqa: E402
from unicontact_perception.object_cloud import ObjectCloud  # noqa: E402
from unicontact_perception.ros_conversions import fill_point_cloud2  # noqa: E402
from unicontact_perception.scene import camera_pose_in_base  # noqa: E402
from unicontact_perception.segmentation import SegmentationConfig, segment  # noqa: E402
from unicontact_planner.nodes.synthesis_request import (JointStateCache, parse_request,  # noqa: E402
                                                        solve_task)
from unicontact_planner.ik.object_sdf import (obstacle_depth, scene_obstacles,  # noqa: E402
                                              transform_scene)
from unicontact_planner.stages import feasible_region_sets, refine_stage  # noqa: E402

CAMERA = "kinect2_rgb_optical_frame"
TABLE = np.array([0.0, 0.0, 1.0, -0.72])   # base_link: z = 0.72 m, normal up


def _random_pose(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3)
    return T


def test_scene_obstacles_keep_the_clearance_from_the_support_and_refuse_bad_scenes():
    centre = np.array([0.7, -0.2, 0.75])
    obstacles = scene_obstacles(TABLE * 1.5, np.zeros((0, 3)), centre, clearance=0.01)
    heights = np.array([-0.02, 0.0, 0.004, 0.01, 0.03])
    world = np.column_stack([np.full(5, 0.7), np.full(5, -0.2), 0.72 + heights])
    for h, x in zip(heights, world):
        assert obstacle_depth(obstacles, x[None]) == pytest.approx(0.01 - h, abs=1e-12)
    clutter = np.array([[0.9, 0.1, 0.8]])
    with_points = scene_obstacles(np.zeros(0), clutter, centre, clearance=0.02)
    assert with_points.support_plane is None
    assert obstacle_depth(with_points, clutter + [0.0, 0.0, 0.015]) == pytest.approx(0.005)
    assert scene_obstacles([], np.zeros((0, 3)), centre) is None
    for plane in ([0.0, 0.0, 1.0], [np.nan, 0, 1, 0], [0.0, 0.0, 0.0, 1.0]):
        with pytest.raises(InvalidInput, match="support_plane"):
            scene_obstacles(plane, np.zeros((0, 3)), centre)
    with pytest.raises(InvalidInput, match="below the support plane"):
        scene_obstacles(-TABLE, np.zeros((0, 3)), centre)   # normal into the table
    with pytest.raises(InvalidInput, match="clearance"):
        scene_obstacles(TABLE, np.zeros((0, 3)), centre, clearance=-0.01)


def test_transform_scene_keeps_points_on_the_plane_and_heights():
    rng = np.random.default_rng(3)
    T = _random_pose(rng)
    on = np.column_stack([rng.uniform(0, 1, (20, 2)), np.full(20, 0.72)])
    above = on + [0.0, 0.0, 0.05]
    plane, moved = transform_scene(TABLE, np.vstack([on, above]), T)
    np.testing.assert_allclose(moved, np.vstack([on, above]) @ T[:3, :3].T + T[:3, 3])
    heights = moved @ plane[:3] + plane[3]
    np.testing.assert_allclose(heights, np.r_[np.zeros(20), np.full(20, 0.05)], atol=1e-12)
    empty, none = transform_scene(np.zeros(0), np.zeros((0, 3)), T)
    assert empty.size == 0 and none.shape == (0, 3)


def _movo_request_with_scene(obstacles_frame=CAMERA, max_normal_force=0.0):
    """A ball on the table seen from the Kinect, with the table and one clutter point,
    all in the camera frame."""
    T_bc = camera_pose_in_base(CAMERA)            # camera in base_link (head at 0)
    T_cb = np.linalg.inv(T_bc)
    base = object_cloud("sphere", 300, rng=0, frame="base_link", radius=0.03,
                        center=(0.72, -0.22, 0.75))
    R, t = T_cb[:3, :3], T_cb[:3, 3]
    cloud = ObjectCloud.create(base.points @ R.T + t, base.normals @ R.T, frame=CAMERA,
                               com=R @ base.com + t)
    req = synthesis_request(cloud, np.r_[R @ [0.0, 0.0, 1.0], 0.0, 0.0, 0.0], "movo_right", 2)
    plane, clutter = transform_scene(TABLE, np.array([[0.9, 0.1, 0.8]]), T_cb)
    req.support_plane = plane.tolist()
    fill_point_cloud2(req.obstacles, xyz_to_cloud(clutter, frame_id=obstacles_frame))
    req.max_normal_force = max_normal_force
    return req


def test_movo_scene_reaches_the_solver_in_base_link():
    joints = JointStateCache()
    joints.update(["linear_joint", "pan_joint", "tilt_joint"], [0.0, 0.0, 0.0])
    seen = []

    def solver(task, robot, locked):
        seen.append(task)
        return {"success": False, "status": "NO_IK_SOLUTION", "message": "", "robot": robot,
                "contacts": [], "com": task.cloud.com.tolist(), "timing_ms": {}}

    task = parse_request(_movo_request_with_scene(max_normal_force=3.0), 3.0)
    assert task.max_normal_force == 3.0
    solve_task(task, solver, joints, 0.5)
    base = seen[-1]
    np.testing.assert_allclose(base.support_plane, TABLE, atol=1e-6)  # float32 cloud
    np.testing.assert_allclose(base.scene_points, [[0.9, 0.1, 0.8]], atol=1e-6)
    obstacles = base.obstacles(0.01)
    np.testing.assert_allclose(obstacles.support_centre, base.cloud.com)
    assert obstacle_depth(obstacles, np.array([[0.72, -0.22, 0.725]])) == pytest.approx(
        0.005, abs=1e-6)
    assert parse_request(_movo_request_with_scene(), 3.0).max_normal_force is None
    with pytest.raises(WrongFrame, match="obstacles"):
        parse_request(_movo_request_with_scene(obstacles_frame="odom"), 3.0)
    with pytest.raises(InvalidInput, match="max_normal_force"):
        parse_request(_movo_request_with_scene(max_normal_force=-1.0), 3.0)
    bad = _movo_request_with_scene()
    bad.support_plane = [0.0, 0.0, 1.0]
    with pytest.raises(InvalidInput, match="support_plane"):
        parse_request(bad, 3.0)


def test_max_normal_force_bounds_every_refined_normal_force():
    box = object_cloud("box", 1024, rng=1, size=(0.06, 0.06, 0.06))
    regions = segment(box, SegmentationConfig(num_regions=12, seed=0))
    lift = np.array([0.0, 0.0, 4.0, 0.0, 0.0, 0.0])     # [N]: mu 0.5 needs >= 5 N pressed
    sets = feasible_region_sets(box, regions, lift, 2, 0.5, 0, 16)
    assert sets
    cap, pressed = 3.5, []
    for region_set in sets:
        start = np.array([int(regions.members(r)[0]) for r in region_set.regions])
        free = refine_stage(box, regions.labels, start, lift, 0.5)
        capped = refine_stage(box, regions.labels, start, lift, 0.5, max_normal_force=cap)
        if not (free.success and capped.success):
            continue
        normal = np.einsum("ij,ij->i", capped.forces, capped.normals)
        assert np.all(normal <= cap + 1e-6), normal
        np.testing.assert_allclose(capped.forces.sum(axis=0), lift[:3], atol=1e-3)
        pressed.append(float(np.einsum("ij,ij->i", free.forces, free.normals).max()))
        if len(pressed) >= 3:
            break
    assert pressed, "no proposal refined with and without the cap"
    # the uncapped minimum-force solution presses above the cap somewhere: the cap binds
    assert max(pressed) > cap


def test_contacts_only_where_a_fingertip_approaches_clear_of_the_table():
    """A ball resting on the table: the approach to a contact runs out along -n (inward
    normal n), so the underside (n up) would approach through the table top; a point is a
    contact candidate iff its approach segment stays above the raised plane (by hand)."""
    from unicontact_planner.ik.object_sdf import approachable
    from unicontact_planner.stages import contact_cloud

    ball = object_cloud("sphere", 800, rng=2, radius=0.03, center=(0.7, -0.2, 0.75))
    obstacles = scene_obstacles(TABLE, np.zeros((0, 3)), ball.com, clearance=0.01)
    distance = 0.05
    keep = approachable(ball.points, ball.normals, obstacles, distance)
    # by hand: the segment's lowest point is one of its ends; above 0.72 + 0.01 clear
    ends = np.minimum(ball.points[:, 2], ball.points[:, 2] - distance * ball.normals[:, 2])
    np.testing.assert_array_equal(keep, ends >= 0.73)
    assert 0 < keep.sum() < len(keep)
    assert not keep[ball.normals[:, 2] > 0.5].any()       # the underside
    sub = contact_cloud(ball, obstacles, distance)
    np.testing.assert_allclose(sub.points, ball.points[keep])
    np.testing.assert_allclose(sub.com, ball.com)
    assert contact_cloud(ball, None, distance) is ball
    with pytest.raises(InvalidInput, match="approached"):
        contact_cloud(ball, scene_obstacles([0, 0, 1, -0.70], np.zeros((0, 3)), ball.com,
                                            clearance=0.2), distance)
