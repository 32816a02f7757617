"""unicontact_planner.ros_conversions and the synthesis request logic, in-process (fast).

- A result object (SynthesisResult.to_json()) survives ContactSet + CDR serialization.
- transform_result keeps the physics: the wrench recomputed by hand from the moved
  contacts equals the moved wrench; the base pose composes like 4x4 matrices.
- Request clouds: NaN rows dropped, missing normals estimated inward, empty refused.
- MOVO: the solver receives the cloud in base_link at the measured torso (a torso lift
  moves it straight up by that much), answers come back in the cloud frame, stale or
  missing joint states and unknown frames are refused, `movo` tries both arms.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from unicontact_msgs.msg import ContactSet  # noqa: E402

from helpers.ros_graph import synthesis_request  # noqa: E402
from unicontact_perception.errors import InvalidInput, RobotStateStale, WrongFrame  # noqa: E402
from unicontact_perception.object_cloud import ObjectCloud  # noqa: E402
from unicontact_planner.nodes.synthesis_request import (JointStateCache, handle_request,  # noqa: E402
                                                        parse_request, solve_task)
from unicontact_planner.pipeline import ContactResult, SynthesisResult  # noqa: E402
from unicontact_planner.ros_conversions import (fill_contact_set, request_object_cloud,  # noqa: E402
                                                result_from_contact_set, transform_result)


def _result(rng) -> SynthesisResult:
    contacts = tuple(ContactResult(position=rng.normal(size=3), normal=rng.normal(size=3),
                                   force=rng.normal(size=3), link=f"tip{i}",
                                   link_point=rng.normal(size=3), region=i + 2) for i in range(3))
    P = np.array([c.position for c in contacts])
    F = np.array([c.force for c in contacts])
    com = rng.normal(size=3)
    achieved = np.concatenate([F.sum(0), np.cross(P - com, F).sum(0)])
    return SynthesisResult(True, "SUCCESS", "", robot="kinova_kg3", base_position=rng.normal(size=3),
                           base_orientation_xyzw=Rotation.random(random_state=1).as_quat(),
                           joint_positions={"j1": 0.25, "j2": -1.5}, contacts=contacts,
                           wrench_target=achieved + 1e-3, wrench_achieved=achieved,
                           optimization_distance=0.004, mu=0.4, com=com)


def test_result_object_survives_contact_set_and_cdr():
    result = _result(np.random.default_rng(0)).to_json()
    msg = deserialize_message(serialize_message(fill_contact_set(ContactSet(), result, "object")),
                              ContactSet)
    back = result_from_contact_set(msg)
    assert back["frame"] == "object"
    for key in ("robot", "joint_positions", "contacts", "base_pose", "wrench_target",
                "wrench_achieved", "wrench_error", "optimization_distance", "com", "mu"):
        assert _close(back[key], result[key]), key


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and a and isinstance(a[0], dict):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, str):
        return a == b
    return bool(np.allclose(a, b, rtol=0, atol=1e-12))


def test_transform_result_keeps_the_wrench_and_composes_the_pose():
    rng = np.random.default_rng(1)
    result = _result(rng).to_json()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.random(random_state=2).as_matrix(), rng.normal(size=3)
    moved = transform_result(result, T)
    P = np.array([c["position"] for c in moved["contacts"]])
    F = np.array([c["force"] for c in moved["contacts"]])
    com = np.asarray(moved["com"])
    by_hand = np.concatenate([F.sum(0), np.cross(P - com, F).sum(0)])
    np.testing.assert_allclose(by_hand, moved["wrench_achieved"], atol=1e-12)
    B = np.eye(4)
    B[:3, :3] = Rotation.from_quat(result["base_pose"]["orientation_xyzw"]).as_matrix()
    B[:3, 3] = result["base_pose"]["position"]
    M = np.eye(4)
    M[:3, :3] = Rotation.from_quat(moved["base_pose"]["orientation_xyzw"]).as_matrix()
    M[:3, 3] = moved["base_pose"]["position"]
    np.testing.assert_allclose(M, T @ B, atol=1e-12)
    back = transform_result(moved, np.linalg.inv(T))
    assert _close(back["contacts"], result["contacts"])


def test_request_clouds_drop_nan_rows_estimate_normals_and_refuse_empty():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cloud = ObjectCloud.create(0.05 * d, -d, frame="object", com=np.zeros(3))
    req = synthesis_request(cloud, [0, 0, 1, 0, 0, 0], "allegro", 3)
    pts = np.frombuffer(bytearray(req.cloud.data), np.float32).reshape(400, 6).copy()
    pts[:10, 0] = np.nan
    req.cloud.data = pts.tobytes()
    got = request_object_cloud(req.cloud, com=np.zeros(3))
    assert got.num_points == 390 and got.frame == "object"
    from unicontact_perception.cloud_io import xyz_to_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2
    fill_point_cloud2(req.cloud, xyz_to_cloud(0.05 * d, frame_id="object"))  # no normals
    estimated = request_object_cloud(req.cloud, use_centroid=True)
    inward = -estimated.points / np.linalg.norm(estimated.points, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", estimated.normals, inward)) > 0.9
    req.cloud.width, req.cloud.data, req.cloud.row_step = 0, b"", 0
    with pytest.raises(InvalidInput):
        request_object_cloud(req.cloud)


def _box_request(frame="kinect2_rgb_optical_frame", robot="movo_right"):
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.03, 0.03, size=(300, 3)) + [0.0, 0.1, 0.6]  # in front of the camera
    return synthesis_request(ObjectCloud.create(p, np.tile([0.0, 0.0, 1.0], (300, 1)), frame=frame,
                                                com=p.mean(0)), [0, -1.0, 0, 0, 0, 0], robot, 3)


def _echo_solver(seen):
    """A stand-in stage: records what it got, answers with one contact at the com."""
    def solve(task, robot, locked):
        seen.append((task, robot, locked))
        return {"success": robot != "movo_right", "status": "SUCCESS" if robot != "movo_right"
                else "NO_IK_SOLUTION", "message": "", "robot": robot, "failed_stage": "",
                "base_pose": {"position": [0.0, 0.0, 0.0], "orientation_xyzw": [0.0, 0.0, 0.0, 1.0]},
                "joint_positions": dict(locked or {}),
                "contacts": [{"position": task.cloud.com.tolist(), "normal": [0.0, 0.0, 1.0],
                              "force": task.wrench[:3].tolist(), "link": "tip", "link_point": [0.0] * 3,
                              "region": 0}],
                "wrench_target": task.wrench.tolist(), "wrench_achieved": task.wrench.tolist(),
                "com": task.cloud.com.tolist(), "timing_ms": {}}
    return solve


def test_movo_clouds_go_to_base_link_at_the_measured_torso_and_come_back():
    joints = JointStateCache()
    seen = []
    task = parse_request(_box_request(), 3.0)
    clouds = {}
    for torso in (0.0, 0.2):
        joints.update(["linear_joint", "pan_joint", "tilt_joint"], [torso, 0.1, -0.4])
        result, reachable = solve_task(task, _echo_solver(seen), joints, 0.5)
        base_task, robot, locked = seen[-1]
        assert robot == "movo_right" and base_task.cloud.frame == "base_link" and reachable == []
        assert locked == {"linear_joint": torso, "pan_joint": 0.1, "tilt_joint": -0.4}
        clouds[torso] = base_task.cloud
        # The answer is in the cloud frame again: the contact at the com, the force as asked.
        np.testing.assert_allclose(result["contacts"][0]["position"], task.cloud.com, atol=1e-9)
        np.testing.assert_allclose(result["contacts"][0]["force"], task.wrench[:3], atol=1e-12)
    np.testing.assert_allclose(clouds[0.2].points, clouds[0.0].points + [0, 0, 0.2], atol=1e-9)
    np.testing.assert_allclose(clouds[0.2].normals, clouds[0.0].normals, atol=1e-12)


def test_movo_refuses_stale_state_and_unknown_frames_and_tries_both_arms():
    joints = JointStateCache()
    task = parse_request(_box_request(), 3.0)
    with pytest.raises(RobotStateStale):
        solve_task(task, _echo_solver([]), joints, 0.5)
    joints.update(["linear_joint", "pan_joint", "tilt_joint"], [0.0, 0.0, 0.0])
    joints.values["tilt_joint"] = (0.0, joints.values["tilt_joint"][1] - 2.0)  # 2 s old
    with pytest.raises(RobotStateStale, match="tilt_joint"):
        solve_task(task, _echo_solver([]), joints, 0.5)
    joints.update(["tilt_joint"], [0.0])
    with pytest.raises(WrongFrame):
        solve_task(parse_request(_box_request(frame="odom"), 3.0), _echo_solver([]), joints, 0.5)
    seen = []
    result, reachable = solve_task(parse_request(_box_request(robot="movo"), 3.0),
                                   _echo_solver(seen), joints, 0.5)
    assert sorted(r for _, r, _ in seen) == ["movo_left", "movo_right"]
    assert reachable == ["movo_left"] and result["robot"] == "movo_left"


def test_handle_request_turns_every_failure_into_an_answer():
    from unicontact_msgs.srv import SynthesizeContacts

    def boom(task, robot, locked):
        raise RuntimeError("solver crashed")

    response, result = handle_request(_box_request(robot="allegro"), SynthesizeContacts.Response(),
                                      boom, default_budget_s=1.0)
    assert response.error_code == -99 and "solver crashed" in response.error_message
    req = _box_request(robot="allegro")
    req.num_contacts = 0
    response, _ = handle_request(req, SynthesizeContacts.Response(), boom, default_budget_s=1.0)
    assert response.error_code == -1 and response.failed_stage == "input"


def test_cached_models_are_keyed_by_every_locked_joint():
    import yaml

    from unicontact_planner.stages import locked_joints
    from unicontact_planner.robots.catalog import DATA_DIR

    defaults = yaml.safe_load((DATA_DIR / "movo_right.yaml").read_text())["locked_joints"]
    assert locked_joints("movo_right", (), None) == pytest.approx(defaults)
    measured = locked_joints("movo_right", (), {"linear_joint": 0.2, "right_elbow_joint": 1.0})
    assert measured == pytest.approx({**defaults, "linear_joint": 0.2})  # arm joints stay free
    assert locked_joints("kinova_kg3", (), {"linear_joint": 0.2}) == {}
