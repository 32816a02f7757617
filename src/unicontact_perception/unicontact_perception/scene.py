"""Table-top object extraction from MOVO's head Kinect (paper §3.1 input; Open3D geometry).

Pipeline (all in base_link; scene_steps.py has the numeric steps, written so that a
0.5 M-point QHD frame costs a few elementwise float32 passes and Open3D only ever sees
small point sets):
 1. camera frame -> base_link with the head extrinsics (movo_facts.md §3.4 chain:
    base_link .. linear_joint (torso) .. pan_joint .. tilt_joint .. kinect2 optical frames;
    at torso = pan = tilt = 0 the RGB optical frame sits at (0.310, -0.095, 1.061) m looking
    along +x), or an explicit 4x4 camera pose;
 2. support plane: RANSAC (must be near-horizontal) on an even subsample of at most
    plane_sample_points finite points inside the workspace box, refit by least squares on
    its inliers until they stop changing (the same plane, and so the same object points,
    whichever sample RANSAC's threads drew);
 3. one pass over the frame: the points more than plane_distance above the plane (NaN
    rows drop out here), then the workspace box on those;
 4. voxel downsample, statistical outlier removal (on these object-level points);
 5. DBSCAN clustering; pick the target cluster: by a mask / ROI over the organised cloud
    (the cluster holding most masked points: an external segmenter drives it), else the
    cluster whose centroid is closest to target_point, else the largest;
 6. normals estimated by Open3D on that cluster, oriented inward = away from the camera
    (single view).
The ObjectCloud's com is the centroid of the visible points (biased toward the camera for
a single view; pass a better com downstream if known). The scene around it comes along for
execution safety (issue #23): the support's outline (convex hull of the plane sample's
inliers) and the clutter (the points of the other clusters, after steps 4-5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .cloud_io import cloud_frame_id
from .errors import InvalidInput, ObjectNotFound, WrongFrame
from .object_cloud import ObjectCloud, estimate_inward_normals
from .scene_steps import (choose_cluster, gather_base, in_box, linear_columns, plane_sample,
                          support_outline, support_plane, xyz_columns)

BASE_FRAME = "base_link"
RGB_FRAMES = ("kinect2_rgb_optical_frame", "movo_camera_color_optical_frame")
IR_FRAMES = ("kinect2_ir_optical_frame", "movo_camera_ir_optical_frame")


def _transform(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """URDF origin: T = [Rz(yaw) Ry(pitch) Rx(roll) | xyz]."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def camera_pose_in_base(frame: str = RGB_FRAMES[0], torso: float = 0.0, pan: float = 0.0,
                        tilt: float = 0.0) -> np.ndarray:
    """4x4 pose of a Kinect optical frame in base_link (movo_facts.md §3.4 URDF chain).

    torso [m] = linear_joint, pan / tilt [rad] (revolute about their joint z axes).
    """
    pi = np.pi
    chain = [
        _transform((0, 0, 0.0762)),  # base_link -> base_chassis_link (-> fixed link)
        _transform((0.0771402, 0, 0.3938763 + torso)),  # linear_joint
        _transform((0.19735, 0, 0.3449888)),  # pan_base_link
        _transform((0, 0, 0.05525), (pi, 0, 0)) @ _transform((0, 0, 0), (0, 0, pan)),
        _transform((0, 0.026, -0.09075), (-pi / 2, pi / 2, 0)) @ _transform((0, 0, 0), (0, 0, tilt)),
        _transform((0.05825, -0.0105875, -0.026), (-pi / 2, 0, -pi / 2)),  # kinect2_link
        _transform((0.0245, -0.03325, 0.04201)),  # kinect2_ir_link
    ]
    if frame in RGB_FRAMES:
        chain.append(_transform((0, -0.06175, 0)))  # kinect2_rgb_link
    elif frame not in IR_FRAMES:
        raise WrongFrame(f"no extrinsics for frame '{frame}' (known: "
                         f"{RGB_FRAMES + IR_FRAMES + (BASE_FRAME,)})", frame=frame)
    chain.append(_transform((0, 0, 0), (-pi / 2, 0, -pi / 2)))  # optical frame
    T = np.eye(4)
    for step in chain:
        T = T @ step
    return T


@dataclass(frozen=True)
class SceneConfig:
    """extract_object settings; lengths [m], angles [rad], positions in base_link."""

    camera_pose: tuple | None = None  # 4x4 camera-in-base_link override (nested tuples)
    torso: float = 0.0  # [m] linear_joint, used when camera_pose is None
    pan: float = 0.0  # [rad]
    tilt: float = 0.0  # [rad]
    workspace_min: tuple[float, float, float] = (0.2, -1.0, 0.2)  # [m] base_link
    workspace_max: tuple[float, float, float] = (2.0, 1.0, 1.8)
    voxel_size: float = 0.005  # [m]
    outlier_neighbors: int = 20  # [points] k of the statistical outlier removal
    outlier_std_ratio: float = 2.5  # [-] drop mean k-NN distance > mean + ratio * std
    plane_distance: float = 0.008  # [m] RANSAC inlier threshold and height cut
    plane_iterations: int = 300
    plane_sample_points: int = 8000  # [points] at most this many workspace points (even
    # subsample) for the RANSAC plane and its least-squares refit; 0 = all
    max_plane_tilt: float = 0.35  # [rad] allowed angle between plane normal and +z
    cluster_eps: float = 0.02  # [m] DBSCAN neighbourhood
    cluster_min_points: int = 20  # [points]
    normal_knn: int = 20  # [points]
    seed: int = 0
    object_frame: str = BASE_FRAME


@dataclass(frozen=True)
class SceneObject:
    """The extracted target: cloud (base_link, inward normals), the support plane
    (a, b, c, d) [m] with a x + b y + c z + d = 0 in base_link, unit normal pointing up,
    the number of clusters found and the camera position [3] m in base_link; the
    support's outline [P, 3] (convex, on the plane) and the clutter [M, 3] (points of the
    other clusters), base_link."""

    cloud: ObjectCloud
    plane: np.ndarray
    num_clusters: int
    camera_position: np.ndarray
    outline: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    clutter: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def _camera_transform(frame_id: str, config: SceneConfig) -> np.ndarray:
    if frame_id == BASE_FRAME:
        return np.eye(4)
    if not frame_id:
        raise WrongFrame("cloud has an empty frame_id", frame="")
    if config.camera_pose is not None:
        T = np.asarray(config.camera_pose, dtype=np.float64)
        if T.shape != (4, 4):
            raise InvalidInput(f"camera_pose must be 4x4, got {T.shape}", shape=T.shape)
        if frame_id not in RGB_FRAMES + IR_FRAMES:
            raise WrongFrame(f"camera_pose given, but cloud frame '{frame_id}' is not a "
                             "Kinect optical frame", frame=frame_id)
        return T
    return camera_pose_in_base(frame_id, config.torso, config.pan, config.tilt)


def _roi_mask(roi: Sequence[int], shape: tuple[int, int]) -> np.ndarray:
    u0, v0, u1, v1 = (int(v) for v in roi)
    if not (0 <= u0 < u1 <= shape[1] and 0 <= v0 < v1 <= shape[0]):
        raise InvalidInput(f"ROI {roi} outside the {shape[1]}x{shape[0]} image", roi=list(roi))
    mask = np.zeros(shape, dtype=bool)
    mask[v0:v1, u0:u1] = True
    return mask


def extract_object(cloud: Any, config: SceneConfig = SceneConfig(), *,
                   frame_id: str | None = None, target_point: Sequence[float] | None = None,
                   mask: np.ndarray | None = None, roi: Sequence[int] | None = None) -> SceneObject:
    """Extract the target object from a camera cloud (module doc).

    cloud: a PointCloud2-like message, or positions [H, W, 3] / [N, 3] m with frame_id
    (default: the Kinect RGB optical frame). mask: bool [H, W] (organised) or [N];
    roi: (u_min, v_min, u_max, v_max) pixels, end exclusive. target_point [3] m base_link.
    Raises InvalidInput (empty / all-NaN / bad mask), WrongFrame, ObjectNotFound.
    """
    import open3d as o3d

    cols, shape = xyz_columns(cloud)
    if frame_id is not None:
        frame = frame_id
    else:
        frame = cloud_frame_id(cloud) if hasattr(cloud, "fields") else RGB_FRAMES[0]
    if roi is not None:
        if len(shape) != 2:
            raise InvalidInput("an ROI needs an organised cloud")
        roi_mask = _roi_mask(roi, shape)
        mask = roi_mask if mask is None else (np.asarray(mask, bool) & roi_mask)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != shape:
            raise InvalidInput(f"mask shape {mask.shape} != cloud shape {shape}",
                               mask=mask.shape, cloud=shape)
        mask = mask.reshape(-1)
    T = _camera_transform(frame, config)
    sample = plane_sample(cols, T, config.workspace_min, config.workspace_max,
                          config.plane_sample_points)
    plane = support_plane(sample, config.plane_distance, config.plane_iterations,
                          config.max_plane_tilt, config.seed)
    outline = support_outline(sample, plane, config.plane_distance)
    # The one whole-frame pass: height above the plane, from the camera-frame points
    # (plane in the camera frame: R^T n, n . t + d); NaN rows compare False.
    height = linear_columns(cols, T[:3, :3].T @ plane[:3], plane[:3] @ T[:3, 3] + plane[3])
    above = np.flatnonzero(height > config.plane_distance)
    points = gather_base(cols, above, T)
    inside = in_box(points, config.workspace_min, config.workspace_max)
    above, points = above[inside], points[inside]
    if above.size == 0:
        raise ObjectNotFound("nothing above the support plane inside the workspace box")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if mask is not None:  # the mask rides along as a colour, so voxel averaging keeps it
        pcd.colors = o3d.utility.Vector3dVector(
            np.repeat(mask[above, None].astype(np.float64), 3, axis=1))
    pcd = pcd.voxel_down_sample(config.voxel_size)
    pcd, _ = pcd.remove_statistical_outlier(config.outlier_neighbors, config.outlier_std_ratio)
    labels = np.asarray(pcd.cluster_dbscan(config.cluster_eps, config.cluster_min_points))
    num_clusters = int(labels.max()) + 1 if labels.size else 0
    if num_clusters == 0:
        raise ObjectNotFound("no object cluster above the support plane",
                             points_above=int(above.size))
    op = np.asarray(pcd.points)
    masked = None if mask is None else np.asarray(pcd.colors)[:, 0] > 0.5
    chosen = choose_cluster(labels, op, masked, target_point)
    points = op[labels == chosen]
    if points.shape[0] < 3:
        raise ObjectNotFound("the chosen cluster has fewer than 3 points", n=int(points.shape[0]))
    camera = T[:3, 3].copy()
    normals = estimate_inward_normals(points, viewpoint=camera, knn=config.normal_knn)
    clutter = op[(labels >= 0) & (labels != chosen)]
    return SceneObject(cloud=ObjectCloud.create(points, normals, frame=config.object_frame,
                                                normals_estimated=True),
                       plane=plane, num_clusters=num_clusters, camera_position=camera,
                       outline=outline, clutter=clutter)
