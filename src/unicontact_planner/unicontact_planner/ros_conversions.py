"""ROS message <-> planner core conversions: one place, used by the nodes and their tests.

Import-light like unicontact_perception.ros_conversions (no ROS import at module level;
functions fill message instances handed in, nested types are reached from instances):
- request clouds: `request_object_cloud` (SynthesizeContacts.cloud, x y z [+ inward
  normal_*], non-finite rows dropped, normals estimated when absent) -> ObjectCloud;
- segmented objects between the planner nodes travel as float64 x y z normal_* clouds
  (`fill_segmented_object64` / `segmented_object_from_msg64`), so every node sees the
  exact arrays the synthesis node segmented (distributed == in_process), with the
  request's scene (`fill_scene64` / `scene_from_msg`);
- wrenches, points, vectors, poses, joint states <-> numpy / dicts;
- ContactSet <-> the result object of interfaces.md §2 (`SynthesisResult.to_json()`):
  `fill_contact_set(msg, result_json, frame)` and `result_from_contact_set(msg)`;
  refinement results -> ContactSet (`fill_refined_contacts`);
- `transform_result(result_json, T)`: a result object re-expressed in another frame
  (MOVO: base_link <-> camera frame).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from unicontact_perception.cloud_io import build_cloud, cloud_frame_id, read_fields
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud, estimate_inward_normals, finite_rows
from unicontact_perception.ros_conversions import (OBJECT_FIELDS, fill_point_cloud2,
                                                   fill_segmented_object, regions_from_labels)
from unicontact_perception.segmentation import Regions
from unicontact_perception.wrench import cone_margin_deg

NORMAL_FIELDS = ("normal_x", "normal_y", "normal_z")
# A cloud without normals larger than this is subsampled (seeded) before its normals are
# estimated: Open3D's estimation is not interruptible and grows with N (docs/tuning.md);
# the pipeline keeps at most max_points anyway.
NORMAL_ESTIMATION_POINTS = 32768


# ---- small geometry messages -------------------------------------------------------------
def xyz(msg: Any) -> np.ndarray:
    """geometry_msgs Point / Vector3 -> [3]."""
    return np.array([msg.x, msg.y, msg.z], dtype=np.float64)


def set_xyz(msg: Any, value) -> Any:
    msg.x, msg.y, msg.z = (float(v) for v in np.asarray(value, dtype=float).reshape(3))
    return msg


def wrench_array(msg: Any) -> np.ndarray:
    """geometry_msgs/Wrench -> [6] = [force N; torque N m]."""
    return np.concatenate([xyz(msg.force), xyz(msg.torque)])


def request_wrench_and_mu(wrench_msg: Any, friction_coefficient: float,
                          default_mu: float = 0.5) -> tuple[np.ndarray, float]:
    """A service request's target wrench [6] and friction coefficient, validated
    (InvalidInput on NaN / negative); a coefficient of 0 means `default_mu`."""
    w = wrench_array(wrench_msg)
    if not np.all(np.isfinite(w)):
        raise InvalidInput(f"target wrench must be finite, got {w.tolist()}")
    mu = float(friction_coefficient)
    if not np.isfinite(mu) or mu < 0:
        raise InvalidInput(f"friction_coefficient must be >= 0 (0 = default), got {mu}")
    return w, (mu if mu > 0 else default_mu)


def request_max_normal_force(value: float) -> float | None:
    """A request's max_normal_force [N], validated (InvalidInput on NaN / negative); 0
    means the refinement's default (None)."""
    f_max = float(value)
    if not (np.isfinite(f_max) and f_max >= 0):
        raise InvalidInput(f"max_normal_force must be >= 0 [N] (0 = default), got {f_max}")
    return f_max or None


def set_wrench(msg: Any, value) -> Any:
    w = np.asarray(value, dtype=float).reshape(6)
    set_xyz(msg.force, w[:3])
    set_xyz(msg.torque, w[3:])
    return msg


def set_pose(msg: Any, position, orientation_xyzw) -> Any:
    set_xyz(msg.position, position)
    q = np.asarray(orientation_xyzw, dtype=float).reshape(4)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = map(float, q)
    return msg


def pose_arrays(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    o = msg.orientation
    return xyz(msg.position), np.array([o.x, o.y, o.z, o.w], dtype=np.float64)


def joint_state_dict(msg: Any) -> dict[str, float]:
    """sensor_msgs/JointState -> {name: position}; InvalidInput on mismatched lengths."""
    names, positions = list(msg.name), list(msg.position)
    if len(names) != len(positions):
        raise InvalidInput(f"joint state has {len(names)} names but {len(positions)} positions")
    return {str(n): float(p) for n, p in zip(names, positions)}


def set_joint_state(msg: Any, joints: dict[str, float]) -> Any:
    msg.name = [str(k) for k in joints]
    msg.position = [float(v) for v in joints.values()]
    return msg


# ---- clouds --------------------------------------------------------------------------------
def request_object_cloud(cloud_msg: Any, com=None, use_centroid: bool = False,
                         frame: str | None = None) -> ObjectCloud:
    """A task planner's object cloud -> ObjectCloud [m] in the message frame.

    Fields x y z required; normal_x/y/z (inward) used when present, else estimated (oriented
    toward the centroid; above NORMAL_ESTIMATION_POINTS finite points, on a seeded
    subsample of that many). Non-finite rows are dropped (Kinect clouds are not dense); none
    left, or an empty cloud, is InvalidInput. Sizes are bounded before decoding
    (cloud_io.read_fields: limits.MAX_CLOUD_POINTS, MAX_CLOUD_BYTES). com [3]: torque
    reference, unless use_centroid.
    """
    if int(cloud_msg.width) * int(cloud_msg.height) == 0:
        raise InvalidInput("object cloud is empty (width * height == 0)")
    names = {f.name for f in cloud_msg.fields}
    has_normals = set(NORMAL_FIELDS) <= names
    multi = [f.name for f in cloud_msg.fields if f.name in ("x", "y", "z", *NORMAL_FIELDS)
             and int(getattr(f, "count", 1)) != 1]
    if multi:  # one value per point each (and the decode bound counts them so)
        raise InvalidInput(f"cloud fields {multi} must have count 1", fields=multi)
    f = read_fields(cloud_msg, ("x", "y", "z", *NORMAL_FIELDS) if has_normals else ("x", "y", "z"))
    points = np.stack([np.asarray(f[k], dtype=np.float64).reshape(-1) for k in "xyz"], axis=1)
    rows, keep = finite_rows(points)
    normals = None
    if has_normals:
        normals = np.stack([np.asarray(f[k], dtype=np.float64).reshape(-1) for k in NORMAL_FIELDS], 1)
        keep &= np.all(np.isfinite(normals), axis=1)
        if not np.any(keep):
            raise InvalidInput("object cloud has no point with finite position and normal")
        normals = normals[keep]
    points = rows[keep]
    if normals is None:
        if points.shape[0] > NORMAL_ESTIMATION_POINTS:
            pick = np.random.default_rng(0).choice(points.shape[0], NORMAL_ESTIMATION_POINTS,
                                                   replace=False)
            points = points[np.sort(pick)]
        normals = estimate_inward_normals(points)
    center = None if use_centroid else (np.zeros(3) if com is None else np.asarray(com, float))
    return ObjectCloud.create(points, normals, frame=frame if frame is not None
                              else cloud_frame_id(cloud_msg), com=center,
                              normals_estimated=not has_normals)


def object_cloud_message64(cloud: ObjectCloud):
    """ObjectCloud -> float64 CloudMessage x y z normal_* (lossless between nodes)."""
    p, n = cloud.points, cloud.normals
    arrays = dict(zip(OBJECT_FIELDS, (p[:, 0], p[:, 1], p[:, 2], n[:, 0], n[:, 1], n[:, 2])))
    return build_cloud(arrays, frame_id=cloud.frame)


def fill_segmented_object64(msg: Any, cloud: ObjectCloud, regions: Regions,
                            exact_points: bool = False) -> Any:
    """unicontact_msgs/SegmentedObject with a float64 cloud (else as perception fills it);
    exact_points: the cloud's depth noise read 0 (stages.points_on_surface)."""
    fill_segmented_object(msg, cloud, regions)
    msg.exact_points = bool(exact_points)
    fill_point_cloud2(msg.cloud, object_cloud_message64(cloud))
    msg.cloud.header = msg.header
    return msg


def fill_scene64(msg: Any, plane, points, outline=()) -> Any:
    """A SegmentedObject's support_plane [4] (or empty), obstacles [M, 3] [m] (float64
    x y z, msg's frame) and support_outline [P, 3] [m] for the planner nodes."""
    from geometry_msgs.msg import Point

    msg.support_plane = [float(v) for v in np.asarray(plane, dtype=float).reshape(-1)]
    msg.support_outline = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                           for p in np.asarray(outline, dtype=float).reshape(-1, 3)]
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fill_point_cloud2(msg.obstacles, build_cloud(
        {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]},
        frame_id=msg.header.frame_id))
    msg.obstacles.header = msg.header
    return msg


def scene_from_msg(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(support plane [4] or empty, obstacle points [M, 3], support outline [P, 3]) [m]
    of a message with SegmentedObject's scene fields (a SegmentedObject, a
    SynthesizeContacts request)."""
    from unicontact_perception.cloud_io import cloud_to_xyz

    plane = np.asarray(list(msg.support_plane), dtype=float)
    points = np.zeros((0, 3))
    if int(msg.obstacles.width) * int(msg.obstacles.height):
        points = cloud_to_xyz(msg.obstacles, organised=False, remove_nans=True)
    outline = np.array([xyz(p) for p in msg.support_outline], dtype=float).reshape(-1, 3)
    return plane, points, outline


def segmented_object_from_msg64(msg: Any) -> tuple[ObjectCloud, Regions]:
    """SegmentedObject -> (ObjectCloud with com = center_of_mass, Regions). Unit normals are
    taken bit for bit (float64 senders); others (float32) are renormalised."""
    if int(msg.cloud.width) * int(msg.cloud.height) == 0:
        raise InvalidInput("segmented object has an empty cloud")
    f = read_fields(msg.cloud, OBJECT_FIELDS)
    cols = [np.asarray(f[k], dtype=np.float64).reshape(-1) for k in OBJECT_FIELDS]
    points, normals = np.stack(cols[:3], axis=1), np.stack(cols[3:], axis=1)
    com = xyz(msg.center_of_mass)
    frame = msg.header.frame_id or cloud_frame_id(msg.cloud)
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals))):
        raise InvalidInput("segmented object cloud has non-finite points or normals")
    estimated = bool(msg.normals_estimated)
    if np.max(np.abs(np.linalg.norm(normals, axis=1) - 1.0)) < 1e-12:
        cloud = ObjectCloud(points=points, normals=normals, frame=frame, com=com,
                            normals_estimated=estimated)
    else:
        cloud = ObjectCloud.create(points, normals, frame=frame, com=com,
                                   normals_estimated=estimated)
    labels = np.asarray(msg.labels, dtype=np.int64)
    return cloud, regions_from_labels(cloud, labels, num_regions=len(msg.regions) or None)


# ---- contact sets ----------------------------------------------------------------------------
def _fill_contacts(msg: Any, contacts: list[dict]) -> None:
    from unicontact_msgs.msg import Contact

    out = []
    for c in contacts:
        m = Contact(link=str(c.get("link", "")), region=int(c.get("region", -1)))
        set_xyz(m.position, c["position"])
        set_xyz(m.normal, c["normal"])
        set_xyz(m.force, c["force"])
        set_xyz(m.link_point, c.get("link_point", (0.0, 0.0, 0.0)))
        out.append(m)
    msg.contacts = out


def fill_contact_set(msg: Any, result: dict, frame_id: str) -> Any:
    """unicontact_msgs/ContactSet from a result object (SynthesisResult.to_json()); the
    header frame is `frame_id` (the object frame the result is expressed in)."""
    msg.header.frame_id = frame_id
    msg.robot = str(result.get("robot", ""))
    _fill_contacts(msg, result.get("contacts", []))
    pose = result.get("base_pose") or {"position": [0, 0, 0], "orientation_xyzw": [0, 0, 0, 1]}
    set_pose(msg.base_pose, pose["position"], pose["orientation_xyzw"])
    set_joint_state(msg.joint_state, result.get("joint_positions", {}))
    msg.joint_state.header.frame_id = ""
    set_wrench(msg.wrench_target, result.get("wrench_target", np.zeros(6)))
    set_wrench(msg.wrench_achieved, result.get("wrench_achieved", np.zeros(6)))
    set_xyz(msg.center_of_mass, result.get("com", (0.0, 0.0, 0.0)))
    err = result.get("wrench_error", {"force": 0.0, "torque": 0.0})
    msg.force_error, msg.torque_error = float(err["force"]), float(err["torque"])
    msg.optimization_distance = float(result.get("optimization_distance", 0.0))
    msg.friction_coefficient = float(result.get("mu", 0.0))
    return msg


def result_from_contact_set(msg: Any) -> dict:
    """ContactSet -> the result-object keys it carries (inverse of fill_contact_set)."""
    position, orientation = pose_arrays(msg.base_pose)
    target, achieved = wrench_array(msg.wrench_target), wrench_array(msg.wrench_achieved)
    mu = float(msg.friction_coefficient)
    margins = (cone_margin_deg(np.array([xyz(c.force) for c in msg.contacts]),
                               np.array([xyz(c.normal) for c in msg.contacts]), mu)
               if len(msg.contacts) else [])
    return {
        "robot": msg.robot,
        "frame": msg.header.frame_id,
        "base_pose": {"position": position.tolist(), "orientation_xyzw": orientation.tolist()},
        "joint_positions": joint_state_dict(msg.joint_state),
        "contacts": [{"position": xyz(c.position).tolist(), "normal": xyz(c.normal).tolist(),
                      "force": xyz(c.force).tolist(), "link": c.link,
                      "link_point": xyz(c.link_point).tolist(), "region": int(c.region),
                      "friction_margin_deg": float(margin)}
                     for c, margin in zip(msg.contacts, margins)],
        "wrench_target": target.tolist(),
        "wrench_achieved": achieved.tolist(),
        "wrench_error": {"force": float(msg.force_error), "torque": float(msg.torque_error)},
        "optimization_distance": float(msg.optimization_distance),
        "com": xyz(msg.center_of_mass).tolist(),
        "mu": mu,
    }


def fill_refined_contacts(msg: Any, refined, labels: np.ndarray, target, com, mu: float,
                          frame_id: str) -> Any:
    """ContactSet of a refine.RefineResult (positions, normals, forces, errors; no robot)."""
    achieved = np.asarray(refined.wrench_achieved, dtype=float)
    diff = achieved - np.asarray(target, dtype=float)
    result = {
        "contacts": [{"position": refined.positions[i], "normal": refined.normals[i],
                      "force": refined.forces[i],
                      "region": int(labels[refined.contact_indices[i]])}
                     for i in range(len(refined.contact_indices))],
        "wrench_target": target, "wrench_achieved": achieved, "com": com, "mu": mu,
        "wrench_error": {"force": float(np.linalg.norm(diff[:3])),
                         "torque": float(np.linalg.norm(diff[3:]))},
        "optimization_distance": float(refined.optimization_distance),
    }
    return fill_contact_set(msg, result, frame_id)


def contact_arrays(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ContactSet -> positions [K, 3] m, normals [K, 3], forces [K, 3] N."""
    if not msg.contacts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    return tuple(np.array([xyz(getattr(c, name)) for c in msg.contacts])
                 for name in ("position", "normal", "force"))


# ---- frames ------------------------------------------------------------------------------------
def transform_result(result: dict, T: np.ndarray) -> dict:
    """The result object re-expressed in frame A, given T = pose of its frame B in A (4x4).
    Points move (R p + t), vectors and torques rotate (torques stay about the moved com);
    base_pose is composed; joints and scalars are unchanged."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    out = dict(result)
    out["contacts"] = [{**c, "position": (R @ np.asarray(c["position"]) + t).tolist(),
                        "normal": (R @ np.asarray(c["normal"])).tolist(),
                        "force": (R @ np.asarray(c["force"])).tolist()}
                       for c in result.get("contacts", [])]
    for key in ("wrench_target", "wrench_achieved"):
        if key in result:
            w = np.asarray(result[key], dtype=float)
            out[key] = np.concatenate([R @ w[:3], R @ w[3:]]).tolist()
    if "com" in result:
        out["com"] = (R @ np.asarray(result["com"], dtype=float) + t).tolist()
    if "base_pose" in result:
        pose = result["base_pose"]
        rot = Rotation.from_matrix(R) * Rotation.from_quat(pose["orientation_xyzw"])
        out["base_pose"] = {"position": (R @ np.asarray(pose["position"]) + t).tolist(),
                            "orientation_xyzw": rot.as_quat().tolist()}
    return out


def transform_cloud(cloud: ObjectCloud, T: np.ndarray, frame: str) -> ObjectCloud:
    """ObjectCloud expressed in `frame`, given T = pose of cloud.frame in `frame` (4x4)."""
    R, t = np.asarray(T)[:3, :3], np.asarray(T)[:3, 3]
    return ObjectCloud.create(cloud.points @ R.T + t, cloud.normals @ R.T, frame=frame,
                              com=R @ cloud.com + t, normals_estimated=cloud.normals_estimated)


def fill_synthesis_request(req: Any, cloud: ObjectCloud, wrench, robot: str, num_contacts: int,
                           *, seed: int = 0, init: str = "", timeout_sec: float = 0.0,
                           frame: str | None = None, mu: float = 0.0) -> Any:
    """A SynthesizeContacts request as a task planner sends it: the cloud as float32
    x y z normal_* (inward), wrench [6] about cloud.com in the cloud frame."""
    from unicontact_perception.ros_conversions import object_cloud_message

    fill_point_cloud2(req.cloud, object_cloud_message(cloud))
    req.cloud.header.frame_id = frame if frame is not None else cloud.frame
    req.target_wrench.header.frame_id = req.cloud.header.frame_id
    set_wrench(req.target_wrench.wrench, wrench)
    set_xyz(req.center_of_mass, cloud.com)
    req.robot, req.num_contacts, req.seed, req.init = robot, int(num_contacts), int(seed), init
    req.timeout_sec, req.friction_coefficient = float(timeout_sec), float(mu)
    return req
