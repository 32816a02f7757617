"""Joint-limit margins of the planner's robot model (sidecar `joint_limit_margins`).

The execution node (unicontact_control) refuses joint targets within 0.05 rad of MOVO's
arm limits and 0.02 rad of its finger limits; the planner must plan inside the URDF
limits narrowed by the sidecar's margins. Independent references: URDF XML parsed here
with ElementTree, margins restated here from the sidecar's documented rule (last matching
glob wins), mimic relations solved by hand, the execution node's own limit check.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from helpers.clouds import box_cloud
from helpers.ik_results import contact_positions
from helpers.urdf_factory import primitive_hand_urdf

from unicontact_perception.errors import RobotModelError
from unicontact_planner.robots import load_robot
from unicontact_planner.robots.catalog import bundled_specs
from unicontact_planner.robots.model import JointInfo, narrowed_limits

MOVO = ["movo_right", "movo_left", "movo"]
MOVO_ARM_MARGIN, MOVO_FINGER_MARGIN = 0.06, 0.03   # data/movo*.yaml
LOCKED_MOVO = {"linear_joint", "mid_body_joint", "pan_joint", "tilt_joint"}


def xml_joints(path) -> dict[str, dict]:
    """{joint: {type, lower, upper, mimic: (leader, multiplier, offset) | None}}."""
    out = {}
    for j in ET.parse(path).getroot().findall("joint"):
        lim, mim = j.find("limit"), j.find("mimic")
        out[j.get("name")] = dict(
            type=j.get("type"),
            lower=float(lim.get("lower", 0)) if lim is not None else None,
            upper=float(lim.get("upper", 0)) if lim is not None else None,
            mimic=None if mim is None else (mim.get("joint"),
                                            float(mim.get("multiplier", 1)),
                                            float(mim.get("offset", 0))))
    return out


def movo_margin(joint: str) -> float:
    return MOVO_FINGER_MARGIN if "gripper_finger" in joint else MOVO_ARM_MARGIN


def write_hand(tmp_path: Path, stem: str, sidecar: str | None, **kwargs) -> Path:
    urdf = tmp_path / f"{stem}.urdf"
    urdf.write_text(primitive_hand_urdf(num_fingers=2, phalanges=2, **kwargs))
    if sidecar is not None:
        urdf.with_suffix(".yaml").write_text(sidecar)
    return urdf


def planning_range(robot, joint: str) -> tuple[float, float]:
    j = next(j for j in robot.independent_joints if j.name == joint)
    return float(robot.lower[j.idx_q]), float(robot.upper[j.idx_q])


# ----- (a) MOVO: every independent joint = URDF range narrowed by its margin ----------------
def test_movo_sidecars_declare_the_margins():
    specs = bundled_specs()
    for name in MOVO:
        assert specs[name].limit_margins == (("*", MOVO_ARM_MARGIN),
                                             ("*gripper_finger*", MOVO_FINGER_MARGIN))
    # more than the execution node keeps (control.yaml / PlanParams defaults)
    from unicontact_control.plan import PlanParams

    assert MOVO_ARM_MARGIN > PlanParams().arm_margin
    assert MOVO_FINGER_MARGIN > PlanParams().gripper_margin


@pytest.mark.parametrize("name", MOVO)
def test_movo_planning_ranges_are_urdf_ranges_minus_margin(name):
    robot = load_robot(name)
    xml = xml_joints(robot.urdf_path)
    sides = 2 if name == "movo" else 1
    assert len(robot.independent_joints) == 8 * sides
    fingers = [j.name for j in robot.independent_joints if "gripper_finger" in j.name]
    assert len(fingers) == sides      # finger1 per side; finger2/3 are its mimic followers
    for j in robot.independent_joints:
        x = xml[j.name]
        assert x["type"] == "revolute" and x["mimic"] is None
        m = movo_margin(j.name)
        assert abs(robot.lower[j.idx_q] - (x["lower"] + m)) < 1e-12, j.name
        assert abs(robot.upper[j.idx_q] - (x["upper"] - m)) < 1e-12, j.name
        # the pinocchio model (which unicontact_control.arms reads) keeps the URDF's
        assert robot.model.lowerPositionLimit[j.idx_q] == pytest.approx(x["lower"], abs=1e-12)
        assert robot.model.upperPositionLimit[j.idx_q] == pytest.approx(x["upper"], abs=1e-12)
        assert robot.full_lower[j.idx_q] == pytest.approx(x["lower"], abs=1e-12)
    # Torso / head stay locked at their sidecar values (no margin moves them).
    jp = robot.joint_positions(robot.mid_configuration())
    for joint in LOCKED_MOVO:
        assert jp[joint] == 0.0
    # Everything the planner generates stays inside the URDF limits minus margin, the
    # mimic fingers included: mid, random, the 2n+1 feature configurations (which sit on
    # the planning limits), neutral, and a clamp of a configuration at the URDF limits.
    rng = np.random.default_rng(0)
    qs = [robot.mid_configuration(), robot.neutral()]
    qs += [robot.random_configuration(rng) for _ in range(50)]
    qs += list(robot.feature_configurations())
    qs += [robot.clamp(np.array(robot.model.lowerPositionLimit)),
           robot.clamp(np.array(robot.model.upperPositionLimit))]
    for q in qs:
        for joint, value in robot.joint_positions(q).items():
            if joint in LOCKED_MOVO:
                continue
            x, m = xml[joint], movo_margin(joint)
            assert x["lower"] + m - 1e-12 <= value <= x["upper"] - m + 1e-12, (joint, value)


# ----- (b) bad margins ----------------------------------------------------------------------
@pytest.mark.parametrize("value", [
    '{"*": -0.1}', '{"*": .nan}', '{"*": .inf}', '{"*": "0.1"}', '{"*": true}',
    '{1: 0.1}', '{"": 0.1}', "[0.1]", "0.05", '["*", 0.1]',
])
def test_bad_margins_are_refused(tmp_path, value):
    urdf = write_hand(tmp_path, "badhand", f"joint_limit_margins: {value}\n")
    with pytest.raises(RobotModelError) as err:
        load_robot(str(urdf))
    assert "joint_limit_margins" in err.value.message and "badhand" in err.value.message
    assert err.value.details["key"] == "joint_limit_margins"


def test_absent_or_null_margins_keep_the_urdf_ranges(tmp_path):
    for stem, side in (("nomargin", None), ("nullmargin", "joint_limit_margins:\n"),
                       ("zeromargin", 'joint_limit_margins: {"*": 0}\n')):
        urdf = write_hand(tmp_path, stem, side)
        robot = load_robot(str(urdf))
        for j in robot.independent_joints:
            assert planning_range(robot, j.name) == (-0.3, 1.4)


# ----- (c) a URDF path with a sidecar: last matching pattern wins, cache follows it ------
def test_urdf_path_sidecar_margins_last_match_wins(tmp_path):
    specific_last = write_hand(tmp_path, "hand_a",
                               'joint_limit_margins: {"*": 0.1, "finger0_*": 0.2}\n')
    generic_last = write_hand(tmp_path, "hand_b",
                              'joint_limit_margins: {"finger0_*": 0.2, "*": 0.1}\n')
    lo, hi = -0.3, 1.4
    for path, expect in ((specific_last, {"finger0": 0.2, "finger1": 0.1}),
                         (generic_last, {"finger0": 0.1, "finger1": 0.1})):
        robot = load_robot(str(path))
        xml = xml_joints(path)
        assert {j.name for j in robot.independent_joints} == set(xml) - {
            n for n, x in xml.items() if x["type"] == "fixed"}
        for j in robot.independent_joints:
            m = expect[j.name.split("_")[0]]
            assert xml[j.name]["lower"] == lo and xml[j.name]["upper"] == hi
            got = planning_range(robot, j.name)
            assert abs(got[0] - (lo + m)) < 1e-12 and abs(got[1] - (hi - m)) < 1e-12, j.name
    # Editing the sidecar changes the model: the cache key includes it.
    before = load_robot(str(specific_last))
    sidecar = specific_last.with_suffix(".yaml")
    sidecar.write_text('joint_limit_margins: {"*": 0.05}\n')
    stat = sidecar.stat()
    os.utime(sidecar, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    after = load_robot(str(specific_last))
    assert after is not before
    for j in after.independent_joints:
        got = planning_range(after, j.name)
        assert abs(got[0] - (lo + 0.05)) < 1e-12 and abs(got[1] - (hi - 0.05)) < 1e-12


# ----- (d) IK on MOVO lands inside the margins; the checker keeps the URDF's limits -------
def test_movo_ik_result_is_inside_the_margins_and_checker_keeps_urdf_limits():
    from unicontact_control.arms import arm_spec
    from unicontact_control.plan import PlanParams
    from unicontact_control.safety import check_limits
    from unicontact_planner.scenarios.checks import _RobotGeometry, read_urdf_joints
    from unicontact_planner.ik.solver import IKConfig, solve_contact_ik

    robot = load_robot("movo_right")
    xml = xml_joints(robot.urdf_path)
    # Same reachable pair as tests/planner/test_ik.py (box on a table, side faces).
    centre, width = np.array([0.75, -0.2, 0.78]), 0.06
    points, normals = box_cloud(2048, size=(width,) * 3, center=tuple(centre), rng=0)
    x = centre[0] - width / 2 + 0.01
    contacts = np.array([[x, centre[1] - width / 2, centre[2]],
                         [x, centre[1] + width / 2, centre[2]]])
    inward = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    result = solve_contact_ik(robot, contacts, inward, points, normals, IKConfig())
    assert result.success, result.message
    assert np.linalg.norm(contact_positions(robot, result.q, result) - contacts,
                          axis=1).max() < 1e-3
    assert np.all(result.q >= robot.lower - 1e-9) and np.all(result.q <= robot.upper + 1e-9)
    for joint, value in result.joint_positions.items():
        if joint not in LOCKED_MOVO:
            x_, m = xml[joint], movo_margin(joint)
            assert x_["lower"] + m - 1e-9 <= value <= x_["upper"] - m + 1e-9, (joint, value)
    # What the execution node checks (nodes/execution.py `_vectors` + `check_limits`).
    spec, params = arm_spec("right"), PlanParams()
    names = spec.arm.joint_names + spec.gripper.joint_names
    margin = np.array([params.arm_margin] * 7 + [params.gripper_margin] * 3)
    lower = np.concatenate([spec.arm.lower, spec.gripper.lower])
    upper = np.concatenate([spec.arm.upper, spec.gripper.upper])
    assert np.allclose(lower, [xml[n]["lower"] for n in names], atol=1e-12)
    assert np.allclose(upper, [xml[n]["upper"] for n in names], atol=1e-12)
    check_limits("ik result", names, [result.joint_positions[n] for n in names],
                 lower, upper, margin)
    # The independent checker reads the URDF's own limits (XML and its own pinocchio model).
    checker = _RobotGeometry.get(robot.urdf_path, False)
    want = {n: (x_["lower"], x_["upper"]) for n, x_ in xml.items()
            if x_["type"] in ("revolute", "prismatic")}
    assert checker.joints.limits == want == read_urdf_joints(robot.urdf_path).limits
    for jid in range(1, checker.model.njoints):
        name, joint = checker.model.names[jid], checker.model.joints[jid]
        if name in want and joint.nq == 1:
            assert checker.model.lowerPositionLimit[joint.idx_q] == pytest.approx(
                want[name][0], abs=1e-12)
            assert checker.model.upperPositionLimit[joint.idx_q] == pytest.approx(
                want[name][1], abs=1e-12)


# ----- (e) mimic followers stay inside their own range minus margin -------------------------
def expected_leader_range(lo, hi, m_leader, f_lo, f_hi, m_follower, s, o):
    """{l in [lo + m_l, hi - m_l] : f_lo + m_f <= s l + o <= f_hi - m_f}, by hand."""
    a, b = (f_lo + m_follower - o) / s, (f_hi - m_follower - o) / s
    if s < 0:
        a, b = b, a
    return max(lo + m_leader, a), min(hi - m_leader, b)


@pytest.mark.parametrize("scaling,offset,bites", [(1.5, 0.0, True), (-1.5, 0.5, True),
                                                  (0.8, 0.1, False)])
def test_mimic_follower_stays_inside_its_narrowed_range(tmp_path, scaling, offset, bites):
    stem = f"mimic_{'n' if scaling < 0 else 'p'}{abs(scaling):g}".replace(".", "_")
    urdf = write_hand(tmp_path, stem, 'joint_limit_margins: {"*": 0.05, "*_joint1": 0.1}\n',
                      mimic_distal=True, mimic_multiplier=scaling, mimic_offset=offset)
    robot = load_robot(str(urdf))
    xml = xml_joints(urdf)
    followers = {n: x["mimic"] for n, x in xml.items() if x["mimic"]}
    assert set(followers) == {"finger0_joint1", "finger1_joint1"}
    for follower, (leader, s, o) in followers.items():
        lo, hi = xml[leader]["lower"], xml[leader]["upper"]
        f_lo, f_hi = xml[follower]["lower"], xml[follower]["upper"]
        want = expected_leader_range(lo, hi, 0.05, f_lo, f_hi, 0.1, s, o)
        got = planning_range(robot, leader)
        assert abs(got[0] - want[0]) < 1e-12 and abs(got[1] - want[1]) < 1e-12, leader
        assert (got[1] - got[0] < hi - lo - 0.1 - 1e-9) == bites
        # the leader's whole narrowed range keeps the follower inside its own
        j = next(j for j in robot.independent_joints if j.name == leader)
        q = robot.mid_configuration()
        for value in np.linspace(*got, 101):
            q[j.idx_q] = value
            f = robot.joint_positions(q)[follower]
            assert abs(f - (s * value + o)) < 1e-12
            assert f_lo + 0.1 - 1e-12 <= f <= f_hi - 0.1 + 1e-12, (follower, value, f)
            assert lo + 0.05 - 1e-12 <= value <= hi - 0.05 + 1e-12
    rng = np.random.default_rng(1)
    for _ in range(100):
        jp = robot.joint_positions(robot.random_configuration(rng))
        for follower in followers:
            assert -0.3 + 0.1 - 1e-12 <= jp[follower] <= 1.4 - 0.1 + 1e-12


def test_narrowing_never_inverts_a_range():
    margins = (("*", 0.06),)
    lower, upper = np.array([0.0, 0.0, -1.0]), np.array([0.1, 1.0, 1.0])
    joints = [JointInfo("narrow", 0), JointInfo("leader", 1),
              JointInfo("follower", 1, leader="leader", scaling=1.0, offset=0.0),
              JointInfo("free", 2)]
    # "narrow" is narrower than 2 * margin: pinned at its midpoint. "leader" [0, 1]
    # -> [0.06, 0.94]; its follower's own range [0.9, 2.0] -> [0.96, 1.94]: no leader value
    # keeps both margins, so it is pinned in the middle of the conflict (0.95), still inside
    # both true ranges.
    lo, hi = narrowed_limits(joints, lower, upper, margins, {"follower": (0.9, 2.0)})
    assert lo[0] == hi[0] == pytest.approx(0.05)
    assert lo[1] == hi[1] == pytest.approx(0.95)
    assert (lo[2], hi[2]) == pytest.approx((-0.94, 0.94))
    # no margins: nothing changes (and the inputs are never modified)
    lo, hi = narrowed_limits(joints, lower, upper, (), {"follower": (0.9, 2.0)})
    assert np.array_equal(lo, lower) and np.array_equal(hi, upper)
    assert np.array_equal(lower, [0.0, 0.0, -1.0]) and np.array_equal(upper, [0.1, 1.0, 1.0])
    # unbounded and continuous joints are left alone
    inf = np.array([-np.inf, -1.0, -1.0]), np.array([np.inf, 1.0, 1.0])
    lo, hi = narrowed_limits([JointInfo("unbounded", 0), JointInfo("cont", 1, nq=2)],
                             *inf, margins, {})
    assert np.array_equal(lo, inf[0]) and np.array_equal(hi, inf[1])
    assert math.isinf(lo[0])
