"""Table-top object extraction from ray-cast Kinect QHD scenes (box on a table): noiseless,
constant axial noise and the full Kinect noise model (lateral jitter, flying pixels ...)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from helpers.clouds import head_camera_pose, kinect_tabletop_scene
from unicontact_perception import kinect_model as km
from unicontact_perception.cloud_io import build_cloud, xyz_to_cloud
from unicontact_perception.errors import InvalidInput, ObjectNotFound, WrongFrame
from unicontact_perception.scene import SceneConfig, camera_pose_in_base, extract_object
from unicontact_perception.scene_steps import plane_sample, support_plane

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


def measured_size(obj, trim: float = 0.0) -> np.ndarray:
    """Axis-aligned extent [m] of the object cloud (between the trim and 100 - trim
    percentiles) and its top's height above the fitted support plane."""
    p = obj.cloud.points
    a, b, c, d = obj.plane
    lo, hi = np.percentile(p, [trim, 100.0 - trim], axis=0)
    return np.array([hi[0] - lo[0], hi[1] - lo[1], hi[2] + (a * p[:, 0].mean()
                     + b * p[:, 1].mean() + d) / c])


def centre_xy(obj) -> np.ndarray:
    p = obj.cloud.points[:, :2]
    return p.min(axis=0) + 0.5 * np.ptp(p, axis=0)


def inward_share(obj, center) -> float:
    """Share of normals pointing into the box (toward its true centre)."""
    return float(np.mean(np.einsum("ij,ij->i", obj.cloud.normals,
                                   np.asarray(center) - obj.cloud.points) > 0))


def table_height_of(obj) -> float:
    return float(-obj.plane[3] / obj.plane[2])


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
    np.testing.assert_allclose(centre_xy(obj), (0.80, -0.10), atol=0.01)
    assert abs(table_height_of(obj) - scene.table_height) < 0.005
    assert obj.cloud.frame == "base_link"
    assert inward_share(obj, scene.box_center) > 0.97  # away from the camera = into the box


def test_noiseless_frame_gives_the_exact_box():
    clean = kinect_tabletop_scene(box_size=BOX, box_xy=(0.80, -0.10), extra_box=DISTRACTOR)
    assert np.mean(np.isnan(clean.points[..., 0])) > 0.2  # sky pixels: NaN rows
    config = SceneConfig(camera_pose=tuple(map(tuple, clean.camera_pose)))
    obj = extract_object(clean.points, config, mask=clean.box_mask)
    assert obj.num_clusters == 2
    np.testing.assert_allclose(measured_size(obj), BOX, atol=0.01)
    np.testing.assert_allclose(centre_xy(obj), (0.80, -0.10), atol=0.005)
    assert abs(table_height_of(obj) - clean.table_height) < 0.002
    np.testing.assert_allclose(obj.plane[:3], (0, 0, 1), atol=2e-3)
    # every point lies on the box surface: within 2 mm (voxel averaging) of one face
    half = 0.5 * np.asarray(BOX)
    rel = np.abs(obj.cloud.points - clean.box_center)
    assert np.all(rel <= half + 0.002)
    assert np.all(np.min(np.abs(rel - half), axis=1) < 0.002)
    assert inward_share(obj, clean.box_center) > 0.99
    odd = clean.points.copy()
    sky = np.isnan(odd[..., 2])
    odd[sky & (np.arange(odd.shape[1]) % 2 == 0)] = np.inf  # +-inf rows act like NaN ones
    odd[sky & (np.arange(odd.shape[1]) % 3 == 0), 0] = -np.inf
    again = extract_object(odd, config, mask=clean.box_mask)
    np.testing.assert_array_equal(again.cloud.points, obj.cloud.points)


@pytest.fixture(scope="module")
def kinect_noise_frame():
    """The full Kinect v2 noise model (kinect_model.NoiseModel(): depth-dependent axial
    noise, lateral jitter, flying pixels, 1 mm quantisation), floor in view."""
    items = (km.SceneItem("box", BOX, (0.80, -0.10)),
             km.SceneItem("box", DISTRACTOR[0], DISTRACTOR[1]))
    return km.render(km.TableScene(items=items), km.QHD, head_camera_pose(), km.NoiseModel(),
                     rng=3)


def test_full_kinect_noise_model_still_gives_the_box(kinect_noise_frame):
    f = kinect_noise_frame
    config = SceneConfig(camera_pose=tuple(map(tuple, f.camera_pose)))
    cloud = build_cloud({"x": f.points[..., 0], "y": f.points[..., 1], "z": f.points[..., 2],
                         "rgb": f.rgb}, frame_id=f.intrinsics.frame)
    center = f.scene.items[0].center(f.scene.table_height)
    for obj in (extract_object(cloud, config, mask=f.item_mask(0)),
                extract_object(cloud, config, target_point=center)):
        # flying pixels fray the silhouette: compare the 1st..99th percentile extent
        np.testing.assert_allclose(measured_size(obj, trim=1.0), BOX, atol=0.01)
        np.testing.assert_allclose(centre_xy(obj), (0.80, -0.10), atol=0.01)
        assert abs(table_height_of(obj) - f.scene.table_height) < 0.003
        assert inward_share(obj, center) > 0.97
    largest = extract_object(cloud, config)
    np.testing.assert_allclose(measured_size(largest, trim=1.0), DISTRACTOR[0], atol=0.01)


def test_support_plane_is_the_same_whatever_sample_ransac_draws():
    """A tilted noisy table (1.5 mm) with boxes on it: every RANSAC seed gives the same
    plane, bit for bit, and it is the least-squares plane (SVD, computed here) of exactly
    the points within the inlier distance of itself."""
    rng = np.random.default_rng(7)
    xy = rng.uniform([-0.4, -0.6], [0.4, 0.6], size=(6000, 2))
    normal = np.array([0.03, -0.02, 1.0]) / np.linalg.norm([0.03, -0.02, 1.0])
    z = 0.72 - (xy @ normal[:2]) / normal[2] + rng.normal(scale=0.0015, size=len(xy))
    table = np.column_stack([xy, z])
    boxes = rng.uniform([-0.2, -0.3, 0.73], [0.2, 0.3, 0.85], size=(1500, 3))
    points = np.vstack([table, boxes])
    planes = [support_plane(points, 0.008, 300, 0.35, seed) for seed in range(8)]
    for plane in planes[1:]:
        np.testing.assert_array_equal(plane, planes[0])
    plane = planes[0]
    inliers = points[np.abs(points @ plane[:3] + plane[3]) <= 0.008]
    centred = inliers - inliers.mean(axis=0)
    fitted = np.linalg.svd(centred, full_matrices=False)[2][-1]
    fitted = fitted if fitted[2] > 0 else -fitted
    np.testing.assert_allclose(plane[:3], fitted, atol=1e-9)
    assert abs(plane[3] + fitted @ inliers.mean(axis=0)) < 1e-9
    assert np.degrees(np.arccos(plane[:3] @ normal)) < 0.2  # and it is the table


def test_plane_subsample_matches_the_full_fit(scene, config):
    full = replace(config, plane_sample_points=0)
    for cfg in (replace(config, plane_sample_points=2000), full):
        obj = extract_object(kinect_message(scene), cfg, mask=scene.box_mask)
        np.testing.assert_allclose(measured_size(obj), BOX, atol=0.01)
        assert abs(table_height_of(obj) - scene.table_height) < 0.003
    a = extract_object(kinect_message(scene), config, mask=scene.box_mask)
    b = extract_object(kinect_message(scene), full, mask=scene.box_mask)
    assert np.degrees(np.arccos(min(1.0, a.plane[:3] @ b.plane[:3]))) < 0.2
    assert abs(a.plane[3] - b.plane[3]) < 0.002
    assert abs(a.cloud.num_points - b.cloud.num_points) <= 0.05 * b.cloud.num_points


def test_plane_sample_falls_back_to_the_whole_frame_when_the_workspace_is_small():
    rng = np.random.default_rng(0)
    inside = rng.uniform((0.5, -0.2, 0.7), (1.0, 0.2, 0.8), size=(1000, 3))
    outside = rng.uniform((3.0, -1.0, 0.0), (4.0, 1.0, 2.0), size=(99000, 3))
    cloud = np.vstack([inside, outside])[rng.permutation(100000)]
    cols, T = [cloud[:, i].copy() for i in range(3)], np.eye(4)
    lo, hi = (0.2, -1.0, 0.2), (2.0, 1.0, 1.8)
    # a strided 5000-point subsample would hold ~50 workspace points: the whole frame is used
    p = plane_sample(cols, T, lo, hi, 5000)
    assert p.shape == (1000, 3)
    np.testing.assert_allclose(np.sort(p[:, 0]), np.sort(inside[:, 0]))
    few = plane_sample(cols, T, lo, hi, 200)  # ~2 in the strided sample: every 5th of 1000
    assert few.shape[0] == 200 and np.all((few >= lo) & (few <= hi))
    half = np.vstack([inside, outside[:1000]])  # half inside: the strided sample suffices
    got = plane_sample([half[:, i].copy() for i in range(3)], T, lo, hi, 500)
    assert got.shape[0] == 250 and np.all((got >= lo) & (got <= hi))  # every 4th row
    cols[0][:500] = np.inf  # non-finite rows never enter the sample
    assert np.all(np.isfinite(plane_sample(cols, T, lo, hi, 0)))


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
