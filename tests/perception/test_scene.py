"""Table-top object extraction from a ray-cast Kinect QHD scene (box on a table)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from helpers.clouds import kinect_tabletop_scene
from unicontact_perception.cloud_io import build_cloud, xyz_to_cloud
from unicontact_perception.errors import InvalidInput, ObjectNotFound, WrongFrame
from unicontact_perception.scene import SceneConfig, camera_pose_in_base, extract_object

BOX = (0.16, 0.10, 0.12)
DISTRACTOR = ((0.20, 0.20, 0.14), (0.95, 0.30))  # larger than the target box


@pytest.fixture(scope="module")
def scene():
    return kinect_tabletop_scene(box_size=BOX, box_xy=(0.80, -0.10), extra_box=DISTRACTOR,
                                 noise_std=0.0015, rng=0)


@pytest.fixture(scope="module")
def config(scene):
    return SceneConfig(camera_pose=tuple(map(tuple, scene.camera_pose)))


def kinect_message(scene):
    """x, y, z float32 + rgb uint32 in a 32-byte point, as kinect2_bridge publishes."""
    p = scene.points
    rgb = np.full(p.shape[:2], 0x00FF8040, dtype=np.uint32)
    return build_cloud({"x": p[..., 0], "y": p[..., 1], "z": p[..., 2], "rgb": rgb},
                       frame_id="kinect2_rgb_optical_frame", point_step=32,
                       offsets={"x": 0, "y": 4, "z": 8, "rgb": 16})


def measured_size(obj) -> np.ndarray:
    p = obj.cloud.points
    a, b, c, d = obj.plane
    top = p[:, 2].max()
    return np.array([np.ptp(p[:, 0]), np.ptp(p[:, 1]), top + (a * p[:, 0].mean()
                     + b * p[:, 1].mean() + d) / c])


def test_head_extrinsics_match_the_derived_table():
    T = camera_pose_in_base()
    np.testing.assert_allclose(T[:3, 3], (0.310, -0.095, 1.061), atol=1e-3)
    # optical z -> +x, x -> -y, y -> -z (columns of the rotation)
    np.testing.assert_allclose(T[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-6)
    np.testing.assert_allclose(camera_pose_in_base("kinect2_ir_optical_frame")[:3, 3],
                               (0.310, -0.033, 1.061), atol=1e-3)
    np.testing.assert_allclose(camera_pose_in_base("movo_camera_color_optical_frame"), T)
    lifted = camera_pose_in_base(torso=0.2)
    np.testing.assert_allclose(lifted[:3, 3], T[:3, 3] + [0, 0, 0.2], atol=1e-12)
    assert camera_pose_in_base(tilt=0.3)[2, 2] > 0.2  # +tilt looks up (movo_facts §3.4)
    assert camera_pose_in_base(pan=0.3)[1, 2] < -0.2  # +pan looks to the robot's right
    with pytest.raises(WrongFrame):
        camera_pose_in_base("odom")


def test_finds_the_box_with_the_right_size(scene, config):
    obj = extract_object(kinect_message(scene), config, mask=scene.box_mask)
    assert obj.num_clusters == 2
    np.testing.assert_allclose(measured_size(obj), BOX, atol=0.01)
    centre_xy = obj.cloud.points[:, :2].min(axis=0) + 0.5 * np.ptp(obj.cloud.points[:, :2], axis=0)
    np.testing.assert_allclose(centre_xy, (0.80, -0.10), atol=0.01)
    assert abs(-obj.plane[3] / obj.plane[2] - scene.table_height) < 0.005
    assert obj.cloud.frame == "base_link"
    inward = np.einsum("ij,ij->i", obj.cloud.normals, scene.box_center - obj.cloud.points)
    assert np.mean(inward > 0) > 0.97  # away from the camera = into the box


def test_target_selection_rules(scene, config):
    msg = kinect_message(scene)
    largest = extract_object(msg, config)
    np.testing.assert_allclose(measured_size(largest), DISTRACTOR[0], atol=0.01)
    closest = extract_object(msg, config, target_point=(0.8, -0.1, 0.8))
    np.testing.assert_allclose(measured_size(closest), BOX, atol=0.01)
    v, u = np.nonzero(scene.box_mask)
    by_roi = extract_object(msg, config, roi=(u.min(), v.min(), u.max() + 1, v.max() + 1))
    np.testing.assert_allclose(measured_size(by_roi), BOX, atol=0.01)


def test_cloud_already_in_base_link_gives_the_same_object(scene, config):
    T = scene.camera_pose
    base = scene.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    obj = extract_object(xyz_to_cloud(base, frame_id="base_link"), SceneConfig(),
                         mask=scene.box_mask)
    np.testing.assert_allclose(measured_size(obj), BOX, atol=0.01)


def test_scene_errors(scene, config):
    msg = kinect_message(scene)
    with pytest.raises(WrongFrame):
        extract_object(scene.points, config, frame_id="odom")
    with pytest.raises(WrongFrame):
        extract_object(xyz_to_cloud(scene.points, frame_id=""), config)
    with pytest.raises(InvalidInput, match="0 points"):
        extract_object(np.zeros((0, 3)), config)
    with pytest.raises(InvalidInput, match="no finite"):
        extract_object(np.full((20, 30, 3), np.nan), config)
    with pytest.raises(InvalidInput, match="mask shape"):
        extract_object(msg, config, mask=np.ones((10, 10), bool))
    with pytest.raises(InvalidInput, match="ROI"):
        extract_object(msg, config, roi=(0, 0, 2000, 10))
    only_table = replace(config, workspace_max=(2.0, 1.0, scene.table_height + 0.004))
    with pytest.raises(ObjectNotFound):
        extract_object(msg, only_table)
    empty_mask = np.zeros(scene.box_mask.shape, bool)
    empty_mask[:5, :5] = True  # sky pixels: no cluster there
    with pytest.raises(ObjectNotFound, match="mask"):
        extract_object(msg, config, mask=empty_mask)
    y, z = np.meshgrid(np.linspace(-0.5, 0.5, 80), np.linspace(0.3, 1.5, 80))
    wall = np.stack([np.full_like(y, 1.0), y, z], axis=-1)  # base_link, vertical
    with pytest.raises(ObjectNotFound, match="horizontal"):
        extract_object(wall, SceneConfig(), frame_id="base_link")
