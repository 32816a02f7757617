"""MJCF joint couplings (robots/couplings.py) against MuJoCo's own constraint evaluation.

Independent references: MuJoCo's engine (mj_fwdPosition: the residual efc_pos of every
equality row, tendon lengths ten_length, the constraint Jacobians efc_J / ten_J), an LP
over MuJoCo's linear constraints for the feasible interval of every joint (scipy HiGHS),
and mj_kinematics for body poses. Third-party descriptions are robosuite 1.5.2's grippers
(fetched, never vendored; a test skips with the AssetUnavailable reason without them).
"""

from __future__ import annotations

import itertools
import re

import mujoco
import numpy as np
import pytest
from scipy.optimize import linprog

from unicontact_perception.errors import RobotModelError
from unicontact_planner.scenarios.checks import _RobotGeometry, check_result
from unicontact_planner.bench.hands import third_party_description
from unicontact_planner.robots import load_robot
from unicontact_planner.scenarios.third_party import AssetUnavailable

HAND = """
<mujoco model="coupled">
  <compiler angle="radian"/>
  <asset>{assets}</asset>
  <default>
    <geom contype="1" conaffinity="1"/>
    <default class="cpl"><equality solref="0.01 1"/></default>
  </default>
  <worldbody>
    <body name="palm">
      <geom type="box" size="0.04 0.04 0.01"/>
      <body name="a1_link" pos="0 0.03 0.01">
        <joint name="a1" axis="1 0 0" range="-0.5 1.2" ref="0.2"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.04" size="0.008"/>
        <body name="a2_link" pos="0 0 0.04">
          <joint name="a2" axis="1 0 0" range="-0.5 1.5"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.03" size="0.007"/>
          <body name="a3_link" pos="0 0 0.03">
            <joint name="a3" axis="1 0 0" range="-2 2" ref="-0.1"/>
            <geom type="box" size="0.008 0.004 0.012" pos="0 0 0.012"/>
          </body>
        </body>
      </body>
      <body name="b1_link" pos="0 -0.03 0.01" quat="0 0 0 1">
        <joint name="b1" axis="1 0 0" range="-0.3 1.0"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.04" size="0.008"/>
        <body name="b2_link" pos="0 0 0.04">
          <joint name="b2" axis="0 1 0" range="-1 1"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.03" size="0.007"/>
          <body name="b3_link" pos="0 0 0.03">
            <joint name="b3" type="slide" axis="0 0 1" range="0 0.02"/>
            <geom type="box" size="0.008 0.004 0.012" pos="0 0 0.012"/>
          </body>
        </body>
      </body>
      <body name="c1_link" pos="0.03 0 0.01">
        <joint name="c1" axis="0 1 0" range="-1 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.04" size="0.008"/>
        <body name="c2_link" pos="0 0 0.04">
          <joint name="c2" axis="0 1 0" range="-1 1"/>
          <geom type="box" size="0.008 0.004 0.012" pos="0 0 0.012"/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="t_a23"><joint joint="a2" coef="1"/><joint joint="a3" coef="-2"/></fixed>
    <fixed name="t_b" limited="true" range="0.0999 0.1001">
      <joint joint="b1" coef="0.5"/><joint joint="b3" coef="10"/></fixed>
    <fixed name="t_c" range="-0.5 0.5"><joint joint="c1" coef="1"/><joint joint="c2" coef="1"/></fixed>
  </tendon>
  <equality>
    <joint joint1="a2" joint2="a1" polycoef="{poly}"/>
    <tendon tendon1="t_a23" class="cpl"/>
    {extra}
  </equality>
  <actuator><position joint="a1"/><position joint="c1"/><motor tendon="t_b"/></actuator>
</mujoco>
"""
# a2 - a2_0 = 0.1 - 0.8 (a1 - a1_0) (a joint equality with refs and an offset); a3 follows
# a2 through the tendon equality (a chain: a3's root leader is a1); b3 (slide) follows b1
# (hinge) through a tendon with a 2e-4-wide range; t_c (c1 + c2 in [-0.5, 0.5]) is a
# two-joint limit: the planner's box must lie inside it.
LINEAR = "0.1 -0.8 0 0 0"


def _in_degrees(text: str) -> str:
    """The same hand with compiler angle="degree": hinge ranges and refs in degrees
    (polycoef, tendon coefficients and ranges stay in qpos units, as MuJoCo reads them)."""
    def convert(match):
        line = match.group(0)
        if 'type="slide"' in line:
            return line
        line = re.sub(r'range="([^"]+)"', lambda r: 'range="{}"'.format(
            " ".join(f"{np.degrees(float(v)):.12g}" for v in r.group(1).split())), line)
        return re.sub(r'ref="([^"]+)"', lambda r: f'ref="{np.degrees(float(r.group(1))):.12g}"',
                      line)

    text = text.replace('angle="radian"', 'angle="degree"')
    return re.sub(r"<joint name=[^>]*>", convert, text)


def _write(tmp_path, poly=LINEAR, extra="", duplicate_asset=False, name="hand.xml",
           degrees=False):
    assets = ""
    if duplicate_asset:   # MuJoCo refuses repeated asset names (as robosuite's 2F-85 file)
        import trimesh

        trimesh.creation.box(extents=(0.01, 0.01, 0.01)).export(tmp_path / "cube.stl")
        assets = '<mesh name="cube" file="cube.stl"/><mesh name="cube" file="cube.stl"/>'
    path = tmp_path / name
    text = HAND.format(assets=assets, poly=poly, extra=extra)
    path.write_text(_in_degrees(text) if degrees else text)
    return str(path)


def _description(name: str) -> str:
    try:
        return str(third_party_description(name))
    except AssetUnavailable as exc:
        pytest.skip(f"third-party asset unavailable: {exc}")


def _scalar_joints(m) -> list[int]:
    return [j for j in range(m.njnt) if m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE,
                                                           mujoco.mjtJoint.mjJNT_SLIDE)]


def _set_qpos(m, data, values: dict[str, float]) -> None:
    data.qpos[:] = m.qpos0
    for j in _scalar_joints(m):
        data.qpos[m.jnt_qposadr[j]] = values[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)]


def _linear_constraints(m, narrow: float = 1e-3):
    """MuJoCo's couplings of a model without free joints as linear constraints in qpos
    (all of robosuite's and this test's are linear): equality rows E q = e (residual
    efc_pos + efc_J (q - qpos0) from MuJoCo at qpos0), tendons narrower than `narrow`
    held at their midpoint among them, other limited tendons lo <= T q + t0 <= hi."""
    assert m.nq == m.nv == m.njnt
    data = mujoco.MjData(m)
    mujoco.mj_fwdPosition(m, data)
    eq = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    J = data.efc_J.reshape(data.nefc, m.nv)[eq]
    E, e = J, J @ m.qpos0 - data.efc_pos[eq]
    ten_J = data.ten_J.reshape(m.ntendon, m.nv)
    t0 = data.ten_length - ten_J @ m.qpos0
    limits = []
    for t in range(m.ntendon):
        if not m.tendon_limited[t]:
            continue
        lo, hi = m.tendon_range[t]
        if hi - lo < narrow:
            E = np.vstack([E, ten_J[t]])
            e = np.append(e, 0.5 * (lo + hi) - t0[t])
        else:
            limits.append((ten_J[t], t0[t], lo, hi))
    return E, e, limits


def _feasible_intervals(m):
    """{joint: (min, max)} over MuJoCo's linear couplings, tendon limits and joint ranges
    (an LP per bound), or None when nothing satisfies them all."""
    E, e, limits = _linear_constraints(m)
    A_ub = [row for J, t0, lo, hi in limits for row in (J, -J)]
    b_ub = [v for J, t0, lo, hi in limits for v in (hi - t0, -(lo - t0))]
    bounds = [tuple(m.jnt_range[j]) if m.jnt_limited[j] else (-np.pi, np.pi)
              for j in range(m.njnt)]
    out = {}
    for j in range(m.njnt):
        ends = []
        for sign in (1.0, -1.0):
            c = np.zeros(m.nv)
            c[j] = sign
            res = linprog(c, A_ub=np.array(A_ub) if A_ub else None,
                          b_ub=np.array(b_ub) if b_ub else None, A_eq=E if len(E) else None,
                          b_eq=e if len(E) else None, bounds=bounds, method="highs")
            if res.status == 2:
                return None
            ends.append(sign * res.fun)
        out[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] = tuple(ends)
    return out


def _feasible_dimension(m, intervals) -> int:
    """Dimension of the feasible set: joints with room to move minus the rank of the
    equality rows restricted to them."""
    E, _, _ = _linear_constraints(m)
    moving = [j for j in range(m.njnt)
              if np.ptp(intervals[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)]) > 1e-9]
    rows = E[:, moving]
    rows = rows[np.abs(rows).max(axis=1) > 1e-12] if len(rows) else rows
    return len(moving) - (np.linalg.matrix_rank(rows, tol=1e-9) if len(rows) else 0)


def _our_interval(robot, name: str) -> tuple[float, float]:
    """The values our model lets a joint take: its range, its leader's range mapped
    through the mimic relation, or its locked value."""
    info = next(j for j in robot.joints if j.name == name)
    if info.locked_value is not None:
        return info.locked_value, info.locked_value
    if info.leader is None:
        return float(robot.lower[info.idx_q]), float(robot.upper[info.idx_q])
    lo, hi = _our_interval(robot, info.leader)
    ends = sorted([info.scaling * lo + info.offset, info.scaling * hi + info.offset])
    return ends[0], ends[1]


def _pose(rot, pos) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, pos
    return out


def _check_against_mujoco(robot, m, configurations: int = 30, seed: int = 0) -> None:
    """At random configurations of our model: MuJoCo's equality residuals are zero
    (<= 1e-9), limited tendons inside their ranges, and our body poses (relative to the
    root body) equal mj_kinematics'."""
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(m)
    root = next(b for b in range(1, m.nbody) if m.body_parentid[b] == 0)
    root_name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, root)
    for _ in range(configurations):
        q = robot.random_configuration(rng)
        q = robot.with_base_pose(q, rng.normal(size=3), rng.normal(size=4))
        values = robot.joint_positions(q)
        assert set(values) == {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
                               for j in _scalar_joints(m)}
        _set_qpos(m, data, values)
        mujoco.mj_fwdPosition(m, data)
        eq = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        assert np.all(np.abs(data.efc_pos[eq]) <= 1e-9), data.efc_pos[eq]
        for t in range(m.ntendon):
            if m.tendon_limited[t]:
                lo, hi = m.tendon_range[t]
                assert lo - 1e-9 <= data.ten_length[t] <= hi + 1e-9
        for j in _scalar_joints(m):
            if m.jnt_limited[j]:
                v = data.qpos[m.jnt_qposadr[j]]
                assert m.jnt_range[j][0] - 1e-9 <= v <= m.jnt_range[j][1] + 1e-9
        base = robot.frame_placement(q, root_name)
        to_base = _pose(base.rotation, base.translation) @ np.linalg.inv(
            _pose(data.xmat[root].reshape(3, 3), data.xpos[root]))
        for b in range(1, m.nbody):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
            expect = to_base @ _pose(data.xmat[b].reshape(3, 3), data.xpos[b])
            got = robot.frame_placement(q, name)
            assert np.allclose(got.translation, expect[:3, 3], atol=1e-9)
            assert np.allclose(got.rotation, expect[:3, :3], atol=1e-9)


def _synthetic_result(robot, values: dict[str, float]) -> dict:
    """A result carrying `values` as joint_positions, one zero-force contact at a
    fingertip (only the coupling check matters here)."""
    link = robot.contact_frames[0]
    s = robot.contact_surfaces[link]
    q = robot.neutral()
    point = robot.frame_placement(q, link).act(s.points[s.tip_index])
    return {"success": True, "wrench_target": [0.0] * 6, "joint_positions": values,
            "base_pose": {"position": [0.0, 0.0, 0.0], "orientation_xyzw": [0, 0, 0, 1]},
            "contacts": [{"position": point.tolist(), "normal": [0.0, 0.0, 1.0],
                          "force": [0.0, 0.0, 0.0], "link": link,
                          "link_point": s.points[s.tip_index].tolist()}]}


def _far_sphere(points):
    return np.linalg.norm(np.asarray(points) - [10.0, 0, 0], axis=-1) - 0.01


def _coupling_failures(robot, values, path=None) -> list[str]:
    report = check_result(_synthetic_result(robot, values), path or robot.urdf_path,
                          robot.floating_base, _far_sphere)
    return [f for f in report.failures if f.startswith("coupling")]


# ----- a hand-written MJCF ----------------------------------------------------------------
@pytest.mark.parametrize("degrees", [False, True])
def test_handwritten_couplings_match_mujoco(tmp_path, degrees):
    path = _write(tmp_path, degrees=degrees)
    robot = load_robot(path)
    m = mujoco.MjModel.from_xml_path(path)
    leaders = {j.name: j.leader for j in robot.joints}
    assert leaders == {"a1": None, "a2": "a1", "a3": "a1", "b1": None, "b2": None,
                       "b3": "b1", "c1": None, "c2": None}
    intervals = _feasible_intervals(m)
    # 8 joints, 3 independent equalities (MuJoCo's equality rows + the narrow tendon)
    assert robot.dof == _feasible_dimension(m, intervals) == 5
    for name, (lo, hi) in intervals.items():
        ours = _our_interval(robot, name)
        if name in ("c1", "c2"):   # the two-joint tendon limit: a box inside the polytope
            assert lo - 1e-9 <= ours[0] < ours[1] <= hi + 1e-9
        else:                      # exactly the feasible interval of every other joint
            assert np.allclose(ours, (lo, hi), atol=1e-7), (name, ours, (lo, hi))
    assert np.allclose(_our_interval(robot, "a1"), (-0.5, 0.95))   # a2 <= 1.5 via a1
    assert np.allclose(_our_interval(robot, "b1"), (-0.2, 0.2))    # b3 in [0, 0.02]
    # every corner of the (c1, c2) box keeps t_c inside its range, one of them on it
    (c1, c2) = (_our_interval(robot, "c1"), _our_interval(robot, "c2"))
    sums = [a + b for a, b in itertools.product(c1, c2)]
    assert min(sums) >= -0.5 - 1e-9 and max(sums) <= 0.5 + 1e-9
    assert np.isclose(max(np.abs(sums)), 0.5)
    _check_against_mujoco(robot, m)


def test_checker_rejects_a_follower_off_its_coupling_on_both_paths(tmp_path):
    """MuJoCo's path (efc_pos, ten_length) and the XML path (a twin file MuJoCo refuses
    for a repeated asset name) agree: the model's own values pass, a follower moved off
    its equality, off the narrow tendon or past the two-joint tendon limit fails, and an
    unreported joint fails."""
    path = _write(tmp_path)
    twin = _write(tmp_path, duplicate_asset=True, name="twin.xml")
    with pytest.raises(ValueError):
        mujoco.MjModel.from_xml_path(twin)
    robot = load_robot(path)
    assert type(_RobotGeometry.get(path, True)).__name__ == "_MujocoGeometry"
    assert type(_RobotGeometry.get(twin, True)).__name__ == "_PinocchioMjcfGeometry"
    rng = np.random.default_rng(3)
    for _ in range(5):
        values = robot.joint_positions(robot.random_configuration(rng))
        for file in (path, twin):
            assert _coupling_failures(robot, values, file) == []
            for joint, delta in (("a3", 0.01), ("a2", -0.01), ("b3", 0.001)):
                moved = {**values, joint: values[joint] + delta}
                assert _coupling_failures(robot, moved, file), (file, joint)
            past = {**values, "c1": 0.3, "c2": 0.3}
            assert any("t_c" in f for f in _coupling_failures(robot, past, file))
            gone = {k: v for k, v in values.items() if k != "b3"}
            assert any("missing" in f for f in _coupling_failures(robot, gone, file))


def test_uncodable_couplings_are_refused_naming_the_joints(tmp_path):
    with pytest.raises(RobotModelError, match=r"couples a2 and a1 by a non-linear"):
        load_robot(_write(tmp_path, poly="0 1 0.5 0 0", name="poly.xml"))
    # c2 = -(b2 + c1): a function of two joints, which a mimic joint cannot follow
    three = ('<tendon tendon1="t3"/></equality><tendon><fixed name="t3">'
             '<joint joint="b2" coef="1"/><joint joint="c1" coef="1"/>'
             '<joint joint="c2" coef="1"/></fixed></tendon><equality>')
    with pytest.raises(RobotModelError, match=r"joint 'c2'.*2 joints"):
        load_robot(_write(tmp_path, extra=three, name="three.xml"))
    # b2 held at 1.5 (without joint2: b2 = b2_0 + a0), outside its range [-1, 1]
    with pytest.raises(RobotModelError, match=r"'b2' at 1\.5.*outside its range"):
        load_robot(_write(tmp_path, extra='<joint joint1="b2" polycoef="1.5 0 0 0 0"/>',
                          name="held.xml"))
    # c1 = c2 + 3: no value of c2 keeps both in [-1, 1]
    with pytest.raises(RobotModelError, match=r"contradict the joint ranges.*c2"):
        load_robot(_write(tmp_path, extra='<joint joint1="c1" joint2="c2" polycoef="3 1 0 0 0"/>',
                          name="apart.xml"))


def test_held_joint_and_inactive_equality(tmp_path):
    """A joint equality without joint2 locks the joint at ref + a0; an inactive equality
    changes nothing (MuJoCo ignores it too)."""
    extra = ('<joint joint1="b2" polycoef="0.4 0 0 0 0"/>'
             '<joint joint1="c2" joint2="c1" polycoef="0 2 0 0 0" active="false"/>')
    path = _write(tmp_path, extra=extra)
    robot = load_robot(path)
    info = {j.name: j for j in robot.joints}
    assert info["b2"].locked_value == pytest.approx(0.4) and info["c2"].leader is None
    m = mujoco.MjModel.from_xml_path(path)
    assert robot.dof == _feasible_dimension(m, _feasible_intervals(m)) == 4
    _check_against_mujoco(robot, m, configurations=10)


# ----- robosuite's coupled grippers ----------------------------------------------------------
@pytest.mark.parametrize("name,dof", [("robotiq_2f140", 2), ("robotiq_3f", 1)])
def test_robosuite_couplings_match_mujoco(name, dof):
    """Every joint's set of values in our model is exactly its feasible interval under
    MuJoCo's couplings (an LP over MuJoCo's constraint rows), the DOF is the feasible
    set's dimension, and configurations satisfy MuJoCo's equalities with FK equal to
    mj_kinematics. The 3F's phalanx couplings (j1 + j2 = 0, j2 - 2 j3 = 0 with all three
    in [0, pi]) leave its phalanges no motion: only the scissor joint moves."""
    path = _description(name)
    robot = load_robot(path)
    m = mujoco.MjModel.from_xml_path(path)
    intervals = _feasible_intervals(m)
    assert intervals is not None
    assert robot.dof == _feasible_dimension(m, intervals) == dof
    for joint, expect in intervals.items():
        assert np.allclose(_our_interval(robot, joint), expect, atol=1e-7), joint
    _check_against_mujoco(robot, m)


def test_robosuite_jaco_couplings_contradict_its_ranges():
    """Jaco's tendon equalities hold 0.4 (q - 1.1) - 0.4 (q_distal + 0.5) = 0 (lengths at
    qpos0 = refs), i.e. q_distal = q - 1.6, with q in [0, 1.51] and q_distal in [0, 2]:
    no configuration satisfies MuJoCo's constraints (the LP is infeasible), so loading it
    is refused, naming the joints."""
    path = _description("jaco_3f")
    assert _feasible_intervals(mujoco.MjModel.from_xml_path(path)) is None
    with pytest.raises(RobotModelError, match=r"joint_thumb.*joint_thumb_distal"):
        load_robot(path)


def test_robosuite_2f85_tendon_limits_and_xarm_joint_equality():
    """MuJoCo refuses both files; the XML says: 2F-85 tendons finger - 3 inner_finger +
    inner_knuckle in [-1, 1] (a three-joint limit: every corner of our box satisfies it),
    xArm left_driver = right_driver. The checker (XML path) rejects a value off either."""
    path85 = _description("robotiq_2f85")
    robot = load_robot(path85)
    assert robot.dof == 6    # no equality: the tendon limit only narrows the box
    for side, lead in (("left", "finger_joint"), ("right", "right_outer_knuckle_joint")):
        box = [_our_interval(robot, j) for j in (lead, f"{side}_inner_finger_joint",
                                                 f"{side}_inner_knuckle_joint")]
        assert np.allclose(box[0], (0.0, 0.8))      # the actuated joint keeps its range
        lengths = [a - 3 * b + c for a, b, c in itertools.product(*box)]
        assert min(lengths) >= -1 - 1e-9 and max(lengths) <= 1 + 1e-9
    rng = np.random.default_rng(0)
    values = robot.joint_positions(robot.random_configuration(rng))
    assert _coupling_failures(robot, values) == []
    bent = {**values, "left_inner_finger_joint": -0.8, "finger_joint": 0.8,
            "left_inner_knuckle_joint": 0.8}    # length 4 > 1
    assert any("finger2_12_cpl" in f for f in _coupling_failures(robot, bent))

    xarm = load_robot(_description("xarm"))
    info = {j.name: j for j in xarm.joints}
    assert info["right_driver_joint"].leader == "left_driver_joint"
    assert info["right_driver_joint"].scaling == 1.0 and info["right_driver_joint"].offset == 0
    values = xarm.joint_positions(xarm.random_configuration(rng))
    assert values["right_driver_joint"] == values["left_driver_joint"]
    assert _coupling_failures(xarm, values) == []
    moved = {**values, "right_driver_joint": values["right_driver_joint"] + 0.01}
    assert any("left_driver_joint" in f for f in _coupling_failures(xarm, moved))
