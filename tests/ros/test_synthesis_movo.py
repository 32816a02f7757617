"""MOVO through synthesis_node (issue 9), distributed and in_process: a Kinect-frame
object cloud, the head and torso state from /joint_states, the right arm's contacts,
forces and joints; both modes pass the checks and agree (same seed, same attempts).

The test publishes /joint_states (torso and head at 0, as the preloaded arm model) like
MOVO's joint_state_publisher, sends a box on the table in front of the robot expressed
in the Kinect RGB optical frame, and checks the answer independently in that frame: the
checker's own FK from base_pose + joint_positions, the true box SDF, its own wrench sum.
The node's camera chain is compared with the extrinsics composed by hand (test helpers).
Readiness is awaited on /diagnostics (both synthesis nodes have heard /joint_states, the
preloaded arm models are built), and the budget is generous: MOVO synthesis is slow on a
loaded 2-core machine and the answer must not hinge on its speed (issue #23).
"""

from __future__ import annotations


import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rclpy")

from helpers.clouds import head_camera_pose, object_cloud  # noqa: E402
from helpers.physical_checks import check_result  # noqa: E402
from helpers.ros_graph import (PLANNER_YAML, Diagnostics, RosClient, start_graph,  # noqa: E402
                               synthesis_request)
from sensor_msgs.msg import JointState  # noqa: E402
from unicontact_msgs.srv import SynthesizeContacts  # noqa: E402

from unicontact_perception.errors import ERROR_CODES as C  # noqa: E402
from unicontact_perception.object_cloud import ObjectCloud  # noqa: E402
from unicontact_perception.scene import camera_pose_in_base  # noqa: E402
from unicontact_planner.robots import load_robot  # noqa: E402
from unicontact_planner.ros_conversions import result_from_contact_set  # noqa: E402

P, ARM = "unicontact_planner", "movo_right"
# the in-process node runs in the namespace in_process (its names resolve there)
SERVICE, IN_PROCESS = "/unicontact/synthesize_contacts", "/in_process/unicontact/synthesize_contacts"
CAMERA = "kinect2_rgb_optical_frame"
CENTRE, SIZE = np.array([0.75, -0.2, 0.78]), np.array([0.06, 0.06, 0.06])  # base_link [m]
LIFT = np.array([0.0, 0.0, 0.2 * 9.80665, 0.0, 0.0, 0.0])  # base_link: up
K = 2  # a two-finger pinch: the case the in-process pipeline solves on this box (seed 0)
READY_S = 1200.0   # [s] most to wait for the preloaded MOVO models (minutes when loaded)
BUDGET_S = 600.0   # [s] timeout_sec of the request: generous, see the module doc


def _box_sdf_base(points):
    q = np.abs(points - CENTRE) - SIZE / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    preload = {"preload_robots": ARM}
    g = start_graph(tmp_path_factory.mktemp("movo_graph"), [
        (P, "synthesis_node", dict(params_files=[PLANNER_YAML],  # mode: distributed
                                   params={"ik_timeout_s": 600.0, "refine_timeout_s": 120.0,
                                           "propose_timeout_s": 120.0,
                                           "joint_state_max_age_s": 1.0})),
        (P, "synthesis_node", dict(params_files=[PLANNER_YAML], namespace="in_process",
                                   params={"mode": "in_process", "joint_state_max_age_s": 1.0,
                                           **preload},
                                   remaps={"joint_states": "/joint_states"})),  # the robot's
        (P, "inference_node", dict(params_files=[PLANNER_YAML], params=preload)),
        (P, "refinement_node", dict(params_files=[PLANNER_YAML])),
        (P, "ik_node", dict(params_files=[PLANNER_YAML], params=preload)),
    ], services=[SERVICE, IN_PROCESS, "/unicontact/solve_contact_ik"])
    yield g
    g.stop()


@pytest.fixture(scope="module")
def client(graph):
    c = RosClient("movo_test_client")
    pub = c.node.create_publisher(JointState, "/joint_states", 10)
    arm = [f"{side}_{j}" for side in ("right", "left") for j in (
        "shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
        "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint")]

    def publish():
        msg = JointState(name=["linear_joint", "pan_joint", "tilt_joint", *arm],
                         position=[0.0] * (3 + len(arm)))
        msg.header.stamp = c.node.get_clock().now().to_msg()
        pub.publish(msg)

    timer = c.node.create_timer(0.02, publish)  # 50 Hz, like MOVO's merged joint states
    # both synthesis nodes must have the state before the first request (discovery takes
    # a while on a loaded machine; a request before that is rightly ROBOT_STATE_STALE),
    # and the preloaded models must be built: both say so on /diagnostics
    diagnostics = Diagnostics(c)
    for suffix in (" /synthesis_node", " /in_process/synthesis_node"):
        diagnostics.wait_for(suffix, lambda v: int(v.get("joint_state_messages", "0")) > 0,
                             READY_S)
    diagnostics.wait_for(" /in_process/synthesis_node",
                         lambda v: ARM in v.get("models_ready", "").split(","), READY_S)
    diagnostics.wait_for(" /ik_node", lambda v: int(v.get("robot_models", "0")) >= 1, READY_S)
    diagnostics.close()
    yield c
    c.node.destroy_timer(timer)
    c.close()


@pytest.fixture(scope="module")
def camera_request():
    """The box seen from the Kinect: its cloud and the lift in the RGB optical frame."""
    base = object_cloud("box", 2048, rng=0, frame="base_link", size=tuple(SIZE), center=tuple(CENTRE))
    T_cb = np.linalg.inv(camera_pose_in_base(CAMERA))  # base_link -> camera at head pose 0
    R, t = T_cb[:3, :3], T_cb[:3, 3]
    cloud = ObjectCloud.create(base.points @ R.T + t, base.normals @ R.T, frame=CAMERA,
                               com=R @ base.com + t)
    wrench = np.concatenate([R @ LIFT[:3], R @ LIFT[3:]])
    return synthesis_request(cloud, wrench, ARM, K, seed=0, timeout_sec=BUDGET_S), wrench


@pytest.fixture(scope="module")
def answers(client, camera_request):
    request, _ = camera_request
    return {s: client.call(SynthesizeContacts, s, request, timeout=BUDGET_S + 60.0)
            for s in (SERVICE, IN_PROCESS)}


@pytest.mark.parametrize("service", [SERVICE, IN_PROCESS])
def test_movo_right_answer_in_the_camera_frame_passes_the_checks(answers, camera_request, service):
    request, wrench = camera_request
    response = answers[service]
    assert response.error_code == C["SUCCESS"], (response.failed_stage, response.error_message)
    assert list(response.reachable_arms) == [ARM]
    result = result_from_contact_set(response.solution)
    assert result["frame"] == CAMERA and result["robot"] == ARM
    np.testing.assert_allclose(result["wrench_target"], wrench, atol=1e-9)
    c = request.center_of_mass
    np.testing.assert_allclose(result["com"], [c.x, c.y, c.z], atol=1e-9)
    # base_link in the camera frame = the inverse head chain, composed by hand (<= 1 mm:
    # the hand-derived table rounds to 1 mm).
    T_bc = np.eye(4)
    T_bc[:3, :3] = Rotation.from_quat(result["base_pose"]["orientation_xyzw"]).as_matrix()
    T_bc[:3, 3] = result["base_pose"]["position"]
    np.testing.assert_allclose(np.linalg.inv(T_bc), head_camera_pose(0.0), atol=1e-3)
    robot = load_robot(ARM)
    assert set(robot.joint_names) <= result["joint_positions"].keys()
    T = camera_pose_in_base(CAMERA)

    def sdf_camera(points):
        return _box_sdf_base(points @ T[:3, :3].T + T[:3, 3])

    report = check_result(result, robot.urdf_path, False, sdf_camera, mu=0.5,
                          com=result["com"], num_contacts=K)
    assert report.ok, report.failures


def test_movo_modes_agree(answers):
    a, b = (result_from_contact_set(answers[s].solution) for s in (SERVICE, IN_PROCESS))
    assert [c["link"] for c in a["contacts"]] == [c["link"] for c in b["contacts"]]
    np.testing.assert_allclose([c["position"] for c in a["contacts"]],
                               [c["position"] for c in b["contacts"]], atol=1e-9)
    assert a["joint_positions"].keys() == b["joint_positions"].keys()
    np.testing.assert_allclose(list(a["joint_positions"].values()),
                               list(b["joint_positions"].values()), atol=1e-6)
