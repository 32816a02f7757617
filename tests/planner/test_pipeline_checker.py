"""The independent checker (bench/checks.py) against the pipeline and against corruption.

1. Zero false successes: on a small bench subset per hand, every result the pipeline calls
   successful passes every physical check of interfaces.md §2 (true SDF, own FK).
2. The checker is not a rubber stamp: a valid result built by hand (a configuration of the
   robot, an object of spheres touching its pads, forces in the cones, the target = their
   wrench) passes, and each corruption of it is caught by the check it breaks.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from helpers.physical_checks import check_result
from unicontact_planner.scenarios.checks import read_urdf_joints
from unicontact_planner.bench.ik import reachable_sphere_case
from unicontact_planner.scenarios.objects import bench_tasks
from unicontact_planner.scenarios.hands import CONTACTS_PER_HAND
from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
from unicontact_planner.robots import load_robot

HANDS = ("panda_hand", "kinova_kg3", "allegro", "m_allegro")
MU = 0.5


@pytest.fixture(scope="module")
def subset():
    return bench_tasks(8, seed=7, partial_fraction=0.25, num_points=1024)


@pytest.mark.parametrize("hand", HANDS)
def test_no_false_successes_on_bench_subset(subset, hand):
    robot = load_robot(hand)
    K = CONTACTS_PER_HAND[hand]
    # the work budget decides; the wall-clock cap only guards against a hang
    synth = ContactSynthesizer(robot, SynthesisConfig(num_contacts=K, time_budget_s=60.0))
    claimed, rejected = 0, []
    for task in subset:
        result = synth.synthesize(task.cloud, task.wrench, seed=task.seed)
        if not result.success:
            continue
        claimed += 1
        report = check_result(result.to_json(), robot.urdf_path, robot.floating_base,
                              task.object.signed_distance, mu=MU, com=task.cloud.com,
                              num_contacts=K)
        if not report.ok:
            rejected.append((task.object.name, task.task_name, report.failures))
    assert claimed >= 1, f"{hand}: no success at all on {len(subset)} tasks (the check is void)"
    assert not rejected, f"{hand}: {len(rejected)}/{claimed} claimed successes fail: {rejected}"


def _valid_result(hand: str, seed: int):
    """A physically valid result by construction, accepted by the checker."""
    robot = load_robot(hand)
    K = CONTACTS_PER_HAND[hand]
    rng = np.random.default_rng(seed)
    for _ in range(30):
        case = reachable_sphere_case(robot, K, rng, num_points=512)
        # Forces: normal push plus a tangential part at 60 % of the cone, all [N].
        forces = []
        for n in case.normals:
            t = np.cross(n, rng.normal(size=3))
            t /= np.linalg.norm(t)
            forces.append(2.0 * n + 0.6 * MU * 2.0 * t)
        forces = np.array(forces)
        com = case.centres.mean(axis=0)
        wrench = np.concatenate([forces.sum(0), np.cross(case.contacts - com, forces).sum(0)])
        position, quat = robot.base_pose(case.q_true)
        contacts = []
        for frame, p, n, f in zip(case.frames, case.contacts, case.normals, forces):
            link_point = robot.frame_placement(case.q_true, frame).actInv(p)
            contacts.append({"position": p.tolist(), "normal": n.tolist(), "force": f.tolist(),
                             "link": frame, "link_point": np.asarray(link_point).tolist(),
                             "region": 0})
        result = {"success": True, "status": "SUCCESS", "robot": hand,
                  "base_pose": {"position": position.tolist(), "orientation_xyzw": quat.tolist()},
                  "joint_positions": robot.joint_positions(case.q_true), "contacts": contacts,
                  "wrench_target": wrench.tolist(), "wrench_achieved": wrench.tolist()}
        report = check_result(result, robot.urdf_path, robot.floating_base, case.signed_distance,
                              mu=MU, com=com, num_contacts=K)
        if report.ok:
            return robot, result, case, com
    raise AssertionError(f"no valid hand-built case for {hand}: {report.failures}")


def _check(robot, result, case, com):
    return check_result(result, robot.urdf_path, robot.floating_base, case.signed_distance,
                        mu=MU, com=com, num_contacts=len(case.frames))


@pytest.mark.parametrize("hand", ("kinova_kg3", "allegro"))
def test_checker_catches_each_corruption(hand):
    robot, good, case, com = _valid_result(hand, seed=1)
    assert _check(robot, good, case, com).ok

    def corrupted(edit):
        bad = copy.deepcopy(good)
        edit(bad)
        return _check(robot, bad, case, com)

    # 1. A contact moved 5 mm along its surface tangent: the fingertip no longer reaches it.
    n0 = np.asarray(good["contacts"][0]["normal"])
    tangent = np.cross(n0, [1.0, 0.0, 0.0] if abs(n0[0]) < 0.9 else [0.0, 1.0, 0.0])
    tangent /= np.linalg.norm(tangent)

    def shift(r):
        r["contacts"][0]["position"] = (np.asarray(r["contacts"][0]["position"]) + 5e-3 * tangent).tolist()
    assert "reach" in corrupted(shift).failed_checks

    # 2. A force turned out of the cone (|f_t| = 2 mu f_n), target updated to match: only
    #    the cone check can see it.
    def out_of_cone(r):
        f = np.asarray(r["contacts"][0]["force"])
        fn = f @ n0
        r["contacts"][0]["force"] = (fn * n0 + 2 * MU * fn * tangent).tolist()
        F = np.array([c["force"] for c in r["contacts"]])
        P = np.array([c["position"] for c in r["contacts"]])
        r["wrench_target"] = np.concatenate([F.sum(0), np.cross(P - com, F).sum(0)]).tolist()
    assert corrupted(out_of_cone).failed_checks == ["cone", "true_cone"]

    # 3. A joint just outside its URDF limit.
    name, (lo, hi) = next(iter(read_urdf_joints(robot.urdf_path).limits.items()))

    def beyond_limit(r):
        r["joint_positions"][name] = hi + 0.05
    assert "limits" in corrupted(beyond_limit).failed_checks

    # 4. The whole hand pushed 6 mm into the object along contact 0's inward normal.
    def push_in(r):
        r["base_pose"]["position"] = (np.asarray(r["base_pose"]["position"]) + 6e-3 * n0).tolist()
    assert "penetration" in corrupted(push_in).failed_checks

    # 5. Target wrench off by 0.05 N; 6. a normal flipped outward.
    def off_target(r):
        r["wrench_target"][0] += 0.05
    assert corrupted(off_target).failed_checks == ["wrench"]

    def flipped_normal(r):
        r["contacts"][1]["normal"] = (-np.asarray(r["contacts"][1]["normal"])).tolist()
    assert {"normal", "cone"} <= set(corrupted(flipped_normal).failed_checks)

    # 7. A contact lifted 3 mm off the surface, fingertip data unchanged.
    def lifted(r):
        r["contacts"][2]["position"] = (np.asarray(r["contacts"][2]["position"])
                                        - 3e-3 * np.asarray(r["contacts"][2]["normal"])).tolist()
    assert "surface" in corrupted(lifted).failed_checks

    # 8. Normal and force of contact 0 turned together by 20 deg, away from the true normal
    #    (target updated): inside the cone of the reported normal, the reported normal
    #    still points into the object, but the force is 10 deg outside the true cone
    #    (16.7 + 20 deg from the true normal, the cone 26.6 deg): only true_cone sees it.
    f0 = np.asarray(good["contacts"][0]["force"])
    t0 = f0 - (f0 @ n0) * n0
    axis = np.cross(n0, t0 / np.linalg.norm(t0))
    angle = np.radians(20.0)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    turn = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K

    def turned_normal(r):
        r["contacts"][0]["normal"] = (turn @ n0).tolist()
        r["contacts"][0]["force"] = (turn @ f0).tolist()
        F = np.array([c["force"] for c in r["contacts"]])
        P = np.array([c["position"] for c in r["contacts"]])
        r["wrench_target"] = np.concatenate([F.sum(0), np.cross(P - com, F).sum(0)]).tolist()
    report = corrupted(turned_normal)
    assert report.failed_checks == ["true_cone"], report.failures
    assert report.figures["true_cone_margin_deg_min"] == pytest.approx(
        np.degrees(np.arctan(MU)) - np.degrees(np.arctan(0.6 * MU)) - 20.0, abs=0.05)


def test_checker_catches_inconsistent_mimic_joint():
    robot, good, case, com = _valid_result("panda_hand", seed=2)
    mimic = read_urdf_joints(robot.urdf_path).mimic
    assert mimic, "panda_hand's finger 2 mimics finger 1"
    follower = next(iter(mimic))
    bad = copy.deepcopy(good)
    bad["joint_positions"][follower] += 0.05
    assert "mimic" in _check(robot, bad, case, com).failed_checks
