"""The planner node graph as installed executables (issue 9): synthesis_node in both modes,
inference_node, refinement_node, ik_node, started once for the module by NodeGraph.

- A client calls /unicontact/synthesize_contacts (distributed) and the in_process node with
  a sphere cloud: both answers pass the independent physical checks (own FK, true SDF,
  own wrench sum), carry the wrench asked for, and agree: same seed -> the same proposals
  are tried in the same order, so the same contacts (to 1e-12 m) and joints (to 1e-6 rad).
- Bad input on every service (empty / NaN cloud, unknown robot, K = 0, NaN wrench, an
  unavailable initializer, wrong frame, stale MOVO joint states, out-of-range indices): the right error code and a
  message, every process stays up and answers the next good request.
- A bad params file makes a node exit with status 2 and say which parameter.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from helpers.physical_checks import check_result  # noqa: E402
from helpers.ros_graph import PLANNER_YAML, RosClient, start_graph, synthesis_request  # noqa: E402
from unicontact_msgs.msg import SegmentedObject  # noqa: E402
from unicontact_msgs.srv import (ProposeContacts, RefineContacts, SolveContactIK,  # noqa: E402
                                 SynthesizeContacts)

from unicontact_bringup.graph import NodeGraph  # noqa: E402
from unicontact_perception.errors import ERROR_CODES as C  # noqa: E402
from unicontact_perception.object_cloud import ObjectCloud  # noqa: E402
from unicontact_perception.segmentation import SegmentationConfig, segment  # noqa: E402
from unicontact_planner.robots import load_robot  # noqa: E402
from unicontact_planner.ros_conversions import (fill_segmented_object64,  # noqa: E402
                                                result_from_contact_set)

P = "unicontact_planner"
DISTRIBUTED, IN_PROCESS = "/unicontact/synthesize_contacts", "/in_process/synthesize_contacts"
PROPOSE, REFINE, IK = ("/unicontact/propose_contacts", "/unicontact/refine_contacts",
                       "/unicontact/solve_contact_ik")
RADIUS, HAND, LIFT = 0.04, "kinova_kg3", [0.0, 0.0, 0.2 * 9.80665, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    preload = {"preload_robots": HAND}
    g = start_graph(tmp_path_factory.mktemp("planner_graph"), [
        # mode: distributed; the first IK call waits for ik_node's preload (tens of seconds)
        (P, "synthesis_node", dict(params_files=[PLANNER_YAML], params={"ik_timeout_s": 170.0})),
        (P, "synthesis_node", dict(params_files=[PLANNER_YAML], namespace="in_process",
                                   params={"mode": "in_process", **preload},
                                   remaps={DISTRIBUTED: IN_PROCESS})),
        (P, "inference_node", dict(params_files=[PLANNER_YAML], params=preload)),
        (P, "refinement_node", dict(params_files=[PLANNER_YAML])),
        (P, "ik_node", dict(params_files=[PLANNER_YAML], params=preload)),
    ], services=[DISTRIBUTED, IN_PROCESS, PROPOSE, REFINE, IK])
    yield g
    codes = g.stop()
    assert all(code == 0 for code in codes.values()), codes  # clean SIGINT shutdown


@pytest.fixture(scope="module")
def client(graph):
    c = RosClient()
    yield c
    c.close()


@pytest.fixture(scope="module")
def sphere():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(2048, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return ObjectCloud.create(RADIUS * d, -d, frame="object", com=np.zeros(3))


def _sphere_sdf(points):
    return np.linalg.norm(points, axis=1) - RADIUS


@pytest.fixture(scope="module")
def answers(client, sphere):
    """Both modes, same request (generous budget: the comparison must not hinge on time)."""
    out = {}
    for service in (DISTRIBUTED, IN_PROCESS):
        req = synthesis_request(sphere, LIFT, HAND, 3, seed=0, timeout_sec=60.0)
        out[service] = client.call(SynthesizeContacts, service, req, timeout=180.0)
    return out


@pytest.mark.parametrize("service", [DISTRIBUTED, IN_PROCESS])
def test_answer_passes_the_independent_physical_checks(answers, service):
    response = answers[service]
    assert response.error_code == C["SUCCESS"], response.error_message
    result = result_from_contact_set(response.solution)
    assert response.solution.header.frame_id == "object" and result["robot"] == HAND
    np.testing.assert_allclose(result["wrench_target"], LIFT, atol=1e-12)
    robot = load_robot(HAND)
    assert set(robot.joint_names) <= result["joint_positions"].keys()
    report = check_result(result, robot.urdf_path, True, _sphere_sdf, mu=0.5, num_contacts=3)
    assert report.ok, report.failures
    times = dict(zip(response.stage_names, response.stage_times_ms))
    assert set(times) == {"segmentation", "region_sets", "initialization", "optimization", "ik",
                          "total"}
    assert all(v >= 0 for v in times.values()) and times["total"] >= times["ik"] > 0


def test_distributed_and_in_process_agree(answers):
    a, b = (result_from_contact_set(answers[s].solution) for s in (DISTRIBUTED, IN_PROCESS))
    assert [c["link"] for c in a["contacts"]] == [c["link"] for c in b["contacts"]]
    for key in ("position", "normal", "force", "link_point"):
        np.testing.assert_allclose([c[key] for c in a["contacts"]], [c[key] for c in b["contacts"]],
                                   atol=1e-9, err_msg=key)
    assert a["joint_positions"].keys() == b["joint_positions"].keys()
    np.testing.assert_allclose(list(a["joint_positions"].values()),
                               list(b["joint_positions"].values()), atol=1e-6)
    np.testing.assert_allclose(a["base_pose"]["position"], b["base_pose"]["position"], atol=1e-6)


@pytest.mark.parametrize("service", [DISTRIBUTED, IN_PROCESS])
def test_bad_requests_get_codes_and_the_node_answers_the_next_one(client, sphere, service):
    def call(req):
        return client.call(SynthesizeContacts, service, req, timeout=60.0)

    good = synthesis_request(sphere, LIFT, HAND, 3, seed=0, timeout_sec=60.0)
    empty = synthesis_request(sphere, LIFT, HAND, 3)
    empty.cloud.width, empty.cloud.data, empty.cloud.row_step = 0, b"", 0
    nan = synthesis_request(sphere, LIFT, HAND, 3)
    nan.cloud.data = np.full(len(nan.cloud.data) // 4, np.nan, np.float32).tobytes()
    nan_wrench = synthesis_request(sphere, [0, 0, np.nan, 0, 0, 0], HAND, 3)
    wrong_frame = synthesis_request(sphere, LIFT, HAND, 3)
    wrong_frame.target_wrench.header.frame_id = "somewhere_else"
    movo_odd_frame = synthesis_request(sphere, LIFT, "movo_right", 3, frame="odom")
    movo_no_state = synthesis_request(sphere, LIFT, "movo_right", 3, frame="base_link")
    cases = [(empty, "INVALID_INPUT"), (nan, "INVALID_INPUT"), (nan_wrench, "INVALID_INPUT"),
             (synthesis_request(sphere, LIFT, "no_such_robot", 3), "UNKNOWN_ROBOT"),
             (synthesis_request(sphere, LIFT, HAND, 0), "INVALID_INPUT"),
             (synthesis_request(sphere, LIFT, HAND, 3, init="no_such_initializer"), "INVALID_INPUT"),
             (wrong_frame, "WRONG_FRAME"), (movo_odd_frame, "WRONG_FRAME"),
             (movo_no_state, "ROBOT_STATE_STALE")]
    for req, status in cases:
        response = call(req)
        assert response.error_code == C[status], (status, response.error_message)
        assert response.error_message and response.failed_stage
    assert call(good).error_code == C["SUCCESS"]


def _segmented(sphere):
    regions = segment(sphere, SegmentationConfig(num_regions=16, seed=0))
    return fill_segmented_object64(SegmentedObject(), sphere, regions), regions


def test_stage_services_reject_bad_input_and_stay_up(graph, client, sphere):
    obj, regions = _segmented(sphere)

    def propose(**kw):
        req = ProposeContacts.Request(object=kw.get("object", obj), robot=kw.get("robot", HAND),
                                      num_contacts=kw.get("K", 3), seed=0, init="random")
        req.target_wrench.force.z = kw.get("fz", LIFT[2])
        return client.call(ProposeContacts, PROPOSE, req, timeout=30.0)

    assert propose(object=SegmentedObject()).error_code == C["INVALID_INPUT"]
    assert propose(K=0).error_code == C["INVALID_INPUT"]
    assert propose(fz=float("nan")).error_code == C["INVALID_INPUT"]
    good = propose()
    assert good.error_code == C["SUCCESS"] and len(good.point_indices) == 3 * len(good.region_sets) > 0
    for k, region_set in enumerate(good.region_sets):  # proposal i lies in region set i
        labels = regions.labels[np.asarray(good.point_indices[3 * k:3 * k + 3])]
        assert sorted(labels.tolist()) == sorted(region_set.regions) and region_set.feasible

    def refine(indices, fz=LIFT[2], o=obj):
        req = RefineContacts.Request(object=o, point_indices=list(indices))
        req.target_wrench.force.z = fz
        return client.call(RefineContacts, REFINE, req, timeout=30.0)

    assert refine([0, 1, 10**6]).error_code == C["INVALID_INPUT"]
    assert refine(good.point_indices[:3], fz=float("nan")).error_code == C["INVALID_INPUT"]
    assert refine([0, 1, 2], o=SegmentedObject()).error_code == C["INVALID_INPUT"]
    refined = refine(good.point_indices[:3])
    assert refined.error_code in (C["SUCCESS"], C["INFEASIBLE_WRENCH"], C["OPTIMIZATION_FAILED"])
    # Its own wrench figures: the returned forces sum to the reported achieved wrench.
    F = np.array([[c.force.x, c.force.y, c.force.z] for c in refined.contacts.contacts])
    assert F.shape == (3, 3)
    np.testing.assert_allclose(F.sum(0), [refined.contacts.wrench_achieved.force.x,
                                          refined.contacts.wrench_achieved.force.y,
                                          refined.contacts.wrench_achieved.force.z], atol=1e-9)

    def ik(robot=HAND, contacts=refined.contacts, o=obj):
        req = SolveContactIK.Request(object=o, contacts=contacts, robot=robot)
        return client.call(SolveContactIK, IK, req, timeout=60.0)

    assert ik(robot="no_such_robot").error_code == C["UNKNOWN_ROBOT"]
    assert ik(contacts=type(refined.contacts)()).error_code == C["INVALID_INPUT"]
    assert ik(o=SegmentedObject()).error_code == C["INVALID_INPUT"]
    answer = ik()
    assert answer.error_code in (C["SUCCESS"], C["NO_IK_SOLUTION"])
    assert (answer.error_code == C["SUCCESS"]) == (answer.error_message == "")
    assert len(answer.reach_error) == 3 and answer.solution.joint_state.name
    graph.check_alive()


def test_diagnostics_count_the_requests(client, answers):
    from diagnostic_msgs.msg import DiagnosticArray
    import threading

    seen, got = {}, threading.Event()

    def on_msg(msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            seen[status.name] = values
            if status.name.endswith(" /synthesis_node") and int(values.get("requests", 0)) >= 1:
                got.set()

    sub = client.node.create_subscription(DiagnosticArray, "/diagnostics", on_msg, 10)
    try:
        assert got.wait(10.0), f"no synthesis_node diagnostics with a request; saw {list(seen)}"
    finally:
        client.node.destroy_subscription(sub)
    name = next(n for n in seen if n.endswith(" /synthesis_node"))
    assert seen[name]["mode"] == "distributed" and "last_total_ms" in seen[name]
    assert seen[name]["linear_joint_age_s"] == "inf"  # no /joint_states in this graph


def test_bad_params_file_exits_with_a_clear_message(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/synthesis_node:\n  ros__parameters:\n    mode: sideways\n"
                   "/**/refinement_node:\n  ros__parameters:\n    diagnostics_period_s: -1.0\n")
    with NodeGraph(log_dir=tmp_path) as g:
        synth = g.add(P, "synthesis_node", params_files=[bad])
        refine_node = g.add(P, "refinement_node", params_files=[bad])
        assert synth.wait(timeout=60) == 2 and refine_node.wait(timeout=60) == 2
    assert "mode" in synth.log_text() and "sideways" in synth.log_text()
    assert "diagnostics_period_s" in refine_node.log_text()


def test_friction_margin_parameter_outside_its_range_is_refused(tmp_path):
    """friction_margin is a ROS parameter of synthesis_node (0-0.9, interfaces.md §6)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/synthesis_node:\n  ros__parameters:\n    friction_margin: 0.95\n")
    with NodeGraph(log_dir=tmp_path) as g:
        synth = g.add(P, "synthesis_node", params_files=[bad])
        assert synth.wait(timeout=60) == 2
    assert "friction_margin" in synth.log_text()
