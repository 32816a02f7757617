"""Parameters of segmentation_node: declared read-only with ranges, validated at start-up.

Defaults equal src/unicontact_bringup/config/perception.yaml (which documents them).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

F, I = "float", "int"
# name: (default, range kind, low, high, description). Units in the descriptions.
RANGED = {
    "processing_rate_hz": (10.0, F, 0.1, 60.0, "max continuous processing rate [Hz]"),
    "stale_timeout_s": (1.0, F, 0.01, 3600.0, "a frame older than this is SENSOR_STALE [s]"),
    "joint_state_timeout_s": (1.0, F, 0.0, 3600.0, "warn if head joints are older [s]"),
    "diagnostics_period_s": (1.0, F, 0.1, 60.0, "/diagnostics period [s]"),
    "torso": (0.0, F, 0.0, 0.472, "linear_joint when no /joint_states [m]"),
    "pan": (0.0, F, -1.5708, 1.5708, "pan_joint when no /joint_states [rad]"),
    "tilt": (0.0, F, -1.5708, 1.5708, "tilt_joint when no /joint_states [rad]"),
    "voxel_size": (0.005, F, 0.0005, 0.1, "voxel downsample [m]"),
    "outlier_neighbors": (20, I, 1, 500, "statistical outlier removal neighbours"),
    "outlier_std_ratio": (2.5, F, 0.1, 20.0, "statistical outlier removal std ratio"),
    "plane_distance": (0.008, F, 0.0005, 0.1, "support plane inlier distance / cut [m]"),
    "plane_iterations": (300, I, 10, 100000, "RANSAC iterations"),
    "max_plane_tilt": (0.35, F, 0.0, 1.5708, "support plane max tilt from +z [rad]"),
    "cluster_eps": (0.02, F, 0.001, 0.5, "DBSCAN neighbourhood [m]"),
    "cluster_min_points": (20, I, 1, 1000000, "DBSCAN min points"),
    "normal_knn": (20, I, 3, 500, "normal estimation neighbours"),
    "seed": (0, I, 0, 2**31 - 1, "RANSAC / k-means seed"),
    "num_regions": (16, I, 1, 62, "S, contact regions (request 0 = this)"),
    "segmentation_restarts": (4, I, 1, 64, "k-means restarts"),
    "segmentation_iterations": (20, I, 1, 10000, "Lloyd iterations per k-means run"),
    "marker_point_size": (0.005, F, 0.0001, 0.1, "RViz point size [m]"),
    "marker_arrow_length": (0.05, F, 0.001, 1.0, "RViz region normal arrow length [m]"),
    "marker_lifetime_s": (0.0, F, 0.0, 3600.0, "RViz marker lifetime, 0 = forever [s]"),
}
PLAIN = {
    "cloud_topic": ("/movo_camera/point_cloud/points", "Kinect PointCloud2 topic"),
    "joint_states_topic": ("/joint_states", "JointState topic with the head joints"),
    "cloud_reliability": ("best_effort", "best_effort = SensorDataQoS; reliable: for "
                          "reliable camera publishers (large best-effort samples can be lost)"),
    "continuous": (True, "process every new frame (else only on request)"),
    "use_joint_states": (True, "head pose from /joint_states"),
    "publish_markers": (True, "publish /unicontact/markers"),
    "object_frame": ("base_link", "frame of the published object"),
    "workspace_min": ([0.2, -1.0, 0.2], "crop box min, base_link [m]"),
    "workspace_max": ([2.0, 1.0, 1.8], "crop box max, base_link [m]"),
}


def declare_parameters(node: Any) -> dict:
    """Declare every parameter on `node` (read-only, ranges), validate the cross-field
    rules and return name -> value (camera_pose: 4x4 nested tuples or None). Raises
    rclpy ParameterException (range / type) or ValueError: the node must not start."""
    p = {}
    for name, (default, kind, lo, hi, text) in RANGED.items():
        d = ParameterDescriptor(description=text, read_only=True)
        if kind == F:
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi)]
        else:
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        p[name] = node.declare_parameter(name, default, d).value
    for name, (default, text) in PLAIN.items():
        d = ParameterDescriptor(description=text, read_only=True)
        p[name] = node.declare_parameter(name, default, d).value
    d = ParameterDescriptor(description="camera optical frame in base_link, 4x4 row-major"
                            " (unset = head chain + joint states)", read_only=True)
    node.declare_parameter("camera_pose", Parameter.Type.DOUBLE_ARRAY, d)
    try:
        pose = np.asarray(node.get_parameter("camera_pose").value, dtype=float)
    except ParameterUninitializedException:
        pose = None
    if pose is not None:
        T = pose.reshape(4, 4) if pose.size == 16 else None
        if T is None or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]) \
                or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4):
            raise ValueError(f"camera_pose must be 16 finite numbers, a rigid 4x4 pose "
                             f"row-major (last row 0 0 0 1), got {pose.tolist()}")
    p["camera_pose"] = None if pose is None else tuple(map(tuple, pose.reshape(4, 4)))
    lo, hi = (np.asarray(p[k], dtype=float) for k in ("workspace_min", "workspace_max"))
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
        raise ValueError(f"workspace_min {lo.tolist()} must be 3 numbers below "
                         f"workspace_max {hi.tolist()}")
    if p["cloud_reliability"] not in ("best_effort", "reliable"):
        raise ValueError(f"cloud_reliability must be best_effort or reliable, got "
                         f"'{p['cloud_reliability']}'")
    if not p["cloud_topic"]:
        raise ValueError("cloud_topic must not be empty")
    return p
