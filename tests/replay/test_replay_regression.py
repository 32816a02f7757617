"""Replay regression: each fixture bag through the node graph (separate processes, the sim
arm driver), outputs recorded, then checked independently and against the golden summary
stored next to the bag (tests/fixtures/bags/<name>.golden.json).

Independent references: the true object of the scene (from the golden file: the generator
placed it), the physical checker (unicontact_planner.scenarios.checks, own FK / wrench sum /
true SDF), MOVO's joint and velocity limits typed in from movo_facts.md §2.1/§2.2.
Set UNICONTACT_UPDATE_GOLDEN=1 to rewrite the golden files from a run (then review them).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from helpers.physical_checks import check_result  # noqa: E402

from unicontact_bringup.bags.bagio import BagReader  # noqa: E402
from unicontact_bringup.bags.check import check_bag  # noqa: E402
from unicontact_bringup.bags.replay import (OBJECT_OUT, RESULT_OUT, SOLUTION_OUT,  # noqa: E402
                                            BagPlayer, ReplayOptions)
from unicontact_bringup.bags.scene_bag import TaskRequest  # noqa: E402
from unicontact_bringup.graph import NodeGraph  # noqa: E402
from unicontact_bringup.replay_graph import start_replay_graph  # noqa: E402
from unicontact_planner.robots import load_robot  # noqa: E402
from unicontact_planner.ros_conversions import result_from_contact_set  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures" / "bags"
# The fixtures, and the demo's bundled bag (its golden file lives with the fixtures' ones).
BAG_PATHS = {p.parent.name: p.parent for p in sorted(FIXTURES.glob("*/metadata.yaml"))}
BAG_PATHS["ball_lift"] = REPO / "src" / "unicontact_bringup" / "bags" / "ball_lift"
BAGS = sorted(BAG_PATHS)
EXECUTED = [n for n in BAGS if json.loads((FIXTURES / f"{n}.golden.json").read_text())
            ["task"].get("execute")]
pytestmark = pytest.mark.slow  # the MOVO arm model is built once per graph (minutes on 2 busy cores)
# The synthesis budget of a request (timeout_sec 0 -> the node's time_budget_s): generous,
# so the outcome does not hinge on how fast MOVO's synthesis runs on a loaded machine
# (issue #23); a success answers as soon as it is found.
BUDGET_S = 300.0

# movo_facts.md §2.1 / §2.2: URDF position limits [rad], Kinova driver velocity limits [rad/s]
ARM_LIMITS = [np.pi, 2.238, np.pi, 2.809, np.pi, 2.78, np.pi]
ARM_VELOCITY = [0.6109] * 4 + [0.7854] * 3
FINGER_LIMITS, FINGER_VELOCITY = (0.0, 0.986111027), 0.6374
CLOUD = "/movo_camera/point_cloud/points"
ARM = ["shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
       "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint"]


def last(bag, topic):
    """The last message on topic (a re-planned task records every solution it got)."""
    *_, m = BagReader(bag).messages(topics=[topic])
    return m.deserialize()


def golden(name: str) -> dict:
    return json.loads((FIXTURES / f"{name}.golden.json").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One graph for every fixture: bad requests first (the graph must answer them and
    stay up), then each bag's own tasks, outputs recorded."""
    root = tmp_path_factory.mktemp("replay")
    out = {}
    with NodeGraph(log_dir=root / "logs") as graph:
        start_replay_graph(graph, BAG_PATHS[BAGS[0]], time_budget_s=BUDGET_S)
        bad = [TaskRequest(id="unknown_robot", robot="no_such_robot", contacts=2,
                           target_point=(0.78, -0.30, 0.745)),
               TaskRequest(id="wrong_frame", frame="odom", contacts=2)]
        out["_bad"] = []
        for task in bad:  # one per playback: each needs a fresh frame (stale after 1 s)
            out["_bad"] += BagPlayer(ReplayOptions(
                topics=[CLOUD], run_tasks=False, tasks=[task], wait_for=[CLOUD],
                log=print)).play(BAG_PATHS[BAGS[0]])
        for name in BAGS:
            rec = root / f"{name}_out"
            outcomes = BagPlayer(ReplayOptions(exclude=["/joint_states"], record=rec,
                                               wait_for=[CLOUD], log=print)).play(BAG_PATHS[name])
            out[name] = (outcomes, rec)
            if os.environ.get("UNICONTACT_UPDATE_GOLDEN") and len(outcomes) == 1:
                update_golden(name, outcomes[0])
        graph.check_alive()  # no node died on any of it
    return out


def test_bad_requests_get_error_codes_and_the_graph_stays_up(runs):
    unknown, wrong = runs["_bad"]
    assert (unknown.stage, unknown.error_code) == ("synthesis", -6) or unknown.error_code == -6
    assert wrong.error_code == -16 and wrong.stage == "request"
    for name in BAGS:                      # ... and good requests after them succeeded
        assert runs[name][0] and all(o.success for o in runs[name][0]), runs[name][0]


@pytest.mark.parametrize("name", BAGS)
def test_outputs_bag_is_valid_and_has_every_stage(runs, name):
    rec = runs[name][1]
    report = check_bag(rec)
    assert report.ok, report.problems
    topics = [OBJECT_OUT, SOLUTION_OUT, RESULT_OUT, "/unicontact/object", "/joint_states"]
    if name in EXECUTED:
        topics += ["/movo/right_arm_controller/joint_trajectory",
                   "/movo/right_gripper_controller/joint_trajectory"]
    for topic in topics:
        assert report.topics.get(topic, {}).get("count", 0) >= 1, topic


@pytest.mark.parametrize("name", BAGS)
def test_object_found_on_the_true_object(runs, name):
    g = golden(name)
    (outcome,) = runs[name][0]
    obj = next(BagReader(runs[name][1]).messages(topics=[OBJECT_OUT])).deserialize()
    from unicontact_perception.cloud_io import read_fields

    f = read_fields(obj.cloud, ["x", "y", "z"])
    pts = np.stack([f["x"], f["y"], f["z"]], -1).reshape(-1, 3).astype(float)
    centre, r = np.array(g["object"]["center"]), g["object"]["radius"]
    dist = np.linalg.norm(pts - centre, axis=1) - r
    assert obj.header.frame_id == "base_link"
    # Kinect noise (sigma ~1.3 mm here) and a few flying pixels on the silhouette; the
    # distractor or the table would be centimetres off
    assert np.median(np.abs(dist)) < 0.003 and np.mean(np.abs(dist) < 0.006) > 0.8
    assert np.linalg.norm(pts.mean(axis=0)[:2] - centre[:2]) < r  # the visible half's centroid
    assert outcome.object_points == pytest.approx(g["object"]["points"], rel=0.3)
    assert outcome.num_regions == g["object"]["regions"]


@pytest.mark.parametrize("name", BAGS)
def test_contacts_pass_the_independent_physical_checks(runs, name):
    g = golden(name)
    sol = last(runs[name][1], SOLUTION_OUT)
    result = result_from_contact_set(sol)
    robot = load_robot(sol.robot)
    centre, r = np.array(g["object"]["center"]), g["object"]["radius"]

    def true_sdf(p):
        return np.linalg.norm(np.atleast_2d(p) - centre, axis=1) - r

    report = check_result(result, robot.urdf_path, robot.floating_base, true_sdf,
                          mu=result["mu"], com=result["com"], num_contacts=g["task"]["contacts"])
    # The contacts lie on the measured cloud, which is within the Kinect noise (sigma ~1.3
    # mm at 0.5 m, 1 mm quantisation) of the true surface; a fingertip on a point that lies
    # inside the true surface is inside it by as much, plus at most the planner's 0.8 mm
    # penetration limit into the cloud. Everything else is exact.
    assert set(report.failed_checks) <= {"surface", "penetration"}, report.failures
    assert report.figures["surface_distance_max"] < 0.005
    assert report.figures["penetration_max"] <= report.figures["surface_distance_max"] + 1e-3
    np.testing.assert_allclose(result["wrench_target"], g["task"]["wrench"], atol=1e-9)
    assert {c["link"] for c in result["contacts"]} <= set(g["solution"]["links"])
    assert sol.force_error < 0.01 and sol.torque_error < 5e-4


@pytest.mark.parametrize("name", EXECUTED)
def test_trajectories_inside_movo_limits_and_reaching_the_plan(runs, name):
    g = golden(name)
    (outcome,) = runs[name][0]
    assert outcome.arm == g["task"]["arm"] and outcome.execute_code == 1
    side = outcome.arm
    reader = BagReader(runs[name][1])
    sol = last(runs[name][1], SOLUTION_OUT)
    plan = dict(zip(sol.joint_state.name, sol.joint_state.position))
    names = [f"{side}_{j}" for j in ARM]
    q_plan = np.array([plan[n] for n in names])
    arm_pts, finger_pts = [], []
    for topic, store in ((f"/movo/{side}_arm_controller/joint_trajectory", arm_pts),
                         (f"/movo/{side}_gripper_controller/joint_trajectory", finger_pts)):
        for m in reader.messages(topics=[topic]):
            traj = m.deserialize()
            q = np.array([p.positions for p in traj.points])
            t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                          for p in traj.points])
            assert np.all(np.diff(t) > 0) and np.all(np.isfinite(q))
            store.append((list(traj.joint_names), t, q))
    assert arm_pts and finger_pts
    for joint_names, t, q in arm_pts:
        order = [joint_names.index(n) for n in names]
        q = q[:, order]
        assert np.all(np.abs(q) <= np.array(ARM_LIMITS) + 1e-9)
        speed = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
        assert np.all(speed <= np.array(ARM_VELOCITY) * 1.01)
    for _, t, q in finger_pts:
        assert np.all((q >= FINGER_LIMITS[0] - 1e-9) & (q <= FINGER_LIMITS[1] + 1e-9))
        assert np.all(np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None] <= FINGER_VELOCITY * 1.01)
    # the commanded path passes through the planned contact configuration ...
    closest_cmd = min(np.abs(q[:, [jn.index(n) for n in names]] - q_plan).max(axis=1).min()
                      for jn, _, q in arm_pts)
    assert closest_cmd < 1e-3
    # ... and the simulated arm (the recorded /joint_states) got there
    states = [m.deserialize() for m in reader.messages(topics=["/joint_states"])]
    measured = np.array([[dict(zip(s.name, s.position))[n] for n in names] for s in states])
    assert np.abs(measured - q_plan).max(axis=1).min() < 0.02


@pytest.mark.parametrize("name", EXECUTED)
def test_executed_motion_stays_out_of_the_true_table(runs, name):
    """Every measured configuration of the executing arm (the recorded /joint_states,
    every 5th) keeps each moving collision body of MOVO's URDF out of the table the scene
    generator placed (kinect_model.TableScene: its top, size and centre; 4 cm thick),
    by coal's exact distance: the plan and the controller only ever saw the table
    through the segmented cloud."""
    from helpers.table_clearance import TableClearance
    from unicontact_perception.kinect_model import TableScene

    (outcome,) = runs[name][0]
    robot = load_robot(f"movo_{outcome.arm}")
    table = TableScene()
    clearance = TableClearance(robot, table.table_size, table.table_xy, table.table_height)
    states = [m.deserialize() for m in BagReader(runs[name][1]).messages(topics=["/joint_states"])]
    # arm, torso and finger1 (the gripper's DOF: the measured finger2/3 follow it only
    # within tracking error); the head moves no body of this model
    own = {n for n in robot.joint_positions(robot.mid_configuration())
           if n not in ("pan_joint", "tilt_joint") and "finger2" not in n and "finger3" not in n}
    closest = min(clearance(robot.configuration_from(
        {n: v for n, v in zip(s.name, s.position) if n in own})) for s in states[::5])
    assert closest > 0.0, f"a robot body {closest * 1e3:.1f} mm inside the table"


def summary_of(outcome) -> dict:
    """The run's figures that the golden file pins down."""
    return {"object": {"points": outcome.object_points, "regions": outcome.num_regions},
            "task": {"arm": outcome.arm, "contacts": len(outcome.contacts),
                     "execute": outcome.executed, "execute_code": outcome.execute_code},
            "solution": {"links": sorted(c["link"] for c in outcome.contacts)}}


def update_golden(name: str, outcome) -> None:
    path = FIXTURES / f"{name}.golden.json"
    g = json.loads(path.read_text())
    for key, value in summary_of(outcome).items():
        if key == "solution":  # allowed fingertips: the gripper's three
            value = {"links": [f"{outcome.arm}_gripper_finger{i}_finger_tip_link" for i in (1, 2, 3)]}
        g.setdefault(key, {}).update(value)
    path.write_text(json.dumps(g, indent=1) + "\n")


@pytest.mark.parametrize("name", BAGS)
def test_matches_the_golden_summary(runs, name):
    (outcome,) = runs[name][0]
    summary, g = summary_of(outcome), golden(name)
    assert summary["task"] == {k: g["task"][k] for k in summary["task"]}
    # which fingertips the planner picks may vary with the segmentation (Open3D's RANSAC
    # and DBSCAN are not bit-reproducible across runs); the golden lists those allowed
    assert set(summary["solution"]["links"]) <= set(g["solution"]["links"])
    assert summary["object"]["regions"] == g["object"]["regions"]
    assert abs(summary["object"]["points"] - g["object"]["points"]) <= 0.3 * g["object"]["points"]
