"""Issue 20: MJCF descriptions and contact-frame detection on third-party hands.

Third-party descriptions (never vendored): robosuite 1.5.2's MJCF grippers and hands,
pybullet 3.2.7's franka_panda URDF, fetched by scenarios/third_party.py; a test skips
with the AssetUnavailable reason when they cannot be had. Independent references:
MuJoCo's own compiler and mj_kinematics (body poses, joint ranges, collision geoms), the
body tree as MuJoCo reports it, the hands' finger counts from their hardware.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from unicontact_perception.errors import RobotModelError
from unicontact_planner.batch import BatchRunner
from unicontact_planner.scenarios.checks import check_result
from unicontact_planner.bench.hands import (ROBOSUITE_EXTRA, ROBOSUITE_GRIPPERS,
                                            third_party_description)
from unicontact_planner.robots import load_robot
from unicontact_planner.scenarios.third_party import AssetUnavailable, pybullet_data

# Fingers of each hand that can move under its description's couplings (its hardware,
# except robosuite's Robotiq 3F, whose middle finger its couplings lock: see
# test_robots_couplings.py); MuJoCo 3.3 refuses two of robosuite's files
# (robotiq_gripper_85.xml repeats a mesh name, xarm7_gripper.xml has an attribute its
# schema refuses; pinocchio's parser reads both). Robosuite's Jaco is refused: its
# couplings contradict its joint ranges (test_robots_couplings.py).
FINGERS = {"robotiq_2f85": 2, "robotiq_2f140": 2, "robotiq_3f": 2,
           "panda_mjcf": 2, "rethink": 2, "xarm": 2, "bd_jaw": 1, "inspire_right": 5,
           "fourier_right": 5, "inspire_left": 5, "fourier_left": 5}
MUJOCO_REFUSES = {"robotiq_2f85", "xarm"}
REFUSED = {"jaco_3f"}


def _description(name: str) -> str:
    try:
        return str(third_party_description(name))
    except AssetUnavailable as exc:
        pytest.skip(f"third-party asset unavailable: {exc}")


def _mj_model(path: str):
    return mujoco.MjModel.from_xml_path(path)


def _body_name(m, b: int) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)


def _pose(rot, pos) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, pos
    return out


# ----- MJCF loading agrees with MuJoCo ---------------------------------------------------
@pytest.mark.parametrize("name", sorted(set(ROBOSUITE_GRIPPERS) - MUJOCO_REFUSES - REFUSED))
def test_mjcf_kinematics_limits_and_collision_bodies_agree_with_mujoco(name):
    path = _description(name)
    robot = load_robot(path)
    m = _mj_model(path)
    assert robot.description_format == "mjcf" and robot.floating_base
    # joint ranges in MuJoCo's coordinates (qpos), also for joints with a `ref`; joints
    # in an equality or a tendon: test_robots_couplings.py
    coupled = {int(m.eq_obj1id[e]) for e in range(m.neq) if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT}
    coupled |= {int(m.eq_obj2id[e]) for e in range(m.neq) if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT}
    coupled |= {int(m.wrap_objid[w]) for w in range(m.nwrap)
                if m.wrap_type[w] == mujoco.mjtWrap.mjWRAP_JOINT}
    for j in range(m.njnt):
        if j in coupled:
            continue
        jname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        info = next(i for i in robot.independent_joints if i.name == jname)
        lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi))
        assert np.allclose([robot.lower[info.idx_q], robot.upper[info.idx_q]], [lo, hi])
    # forward kinematics: every body, relative to the root body, at random joint values
    rng = np.random.default_rng(0)
    data = mujoco.MjData(m)
    root = next(b for b in range(1, m.nbody) if m.body_parentid[b] == 0)
    for _ in range(20):
        q = robot.random_configuration(rng)
        q = robot.with_base_pose(q, rng.normal(size=3), rng.normal(size=4))
        values = robot.joint_positions(q)
        for j in range(m.njnt):
            data.qpos[m.jnt_qposadr[j]] = values[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
        mujoco.mj_kinematics(m, data)
        base = robot.frame_placement(q, robot.model.frames[robot.frame_id(_body_name(m, root))].name)
        to_base = _pose(base.rotation, base.translation) @ np.linalg.inv(
            _pose(data.xmat[root].reshape(3, 3), data.xpos[root]))
        for b in range(1, m.nbody):
            if _body_name(m, b) is None:
                continue
            expect = to_base @ _pose(data.xmat[b].reshape(3, 3), data.xpos[b])
            got = robot.frame_placement(q, _body_name(m, b))
            assert np.allclose(got.translation, expect[:3, 3], atol=1e-9)
            assert np.allclose(got.rotation, expect[:3, :3], atol=1e-9)
    # collision bodies: MuJoCo's colliding geoms (contype or conaffinity), per body
    mj_count: dict[str, int] = {}
    for g in range(m.ngeom):
        if m.geom_contype[g] or m.geom_conaffinity[g]:
            mj_count[_body_name(m, m.geom_bodyid[g])] = mj_count.get(
                _body_name(m, m.geom_bodyid[g]), 0) + 1
    ours: dict[str, int] = {}
    for obj in robot.collision_model.geometryObjects:
        link = robot.model.frames[obj.parentFrame].name
        ours[link] = ours.get(link, 0) + 1
    assert ours == mj_count


def test_handwritten_mjcf_with_degrees_ref_and_meshes_matches_mujoco(tmp_path):
    """A file using MJCF's defaults (angle in degrees, euler, a joint ref, a class
    default, an unlimited hinge, a mesh geom with scale, a capsule from fromto)."""
    import trimesh

    trimesh.creation.box(extents=(0.02, 0.01, 0.04)).export(tmp_path / "pad.stl")
    (tmp_path / "hand.xml").write_text("""
<mujoco model="handwritten">
  <asset><mesh name="pad" file="pad.stl" scale="1 1 1.5"/></asset>
  <default><default class="finger"><joint axis="1 0 0" range="-10 80"/></default></default>
  <worldbody>
    <body name="palm" pos="0.3 0 0" euler="0 0 30">
      <geom type="box" size="0.04 0.04 0.01"/>
      <body name="f1" pos="0 0.03 0.01" euler="10 0 0">
        <joint name="j1" class="finger" ref="20"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.05" size="0.008"/>
        <body name="f1_tip" pos="0 0 0.05">
          <joint name="j1b" axis="0 1 0"/>
          <geom type="mesh" mesh="pad" pos="0 0 0.02"/>
        </body>
      </body>
      <body name="f2" pos="0 -0.03 0.01" quat="0 0 0 1">
        <joint name="j2" class="finger"/>
        <geom type="sphere" size="0.01" pos="0 0 0.03"/>
        <geom type="box" size="0.01 0.01 0.01" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
</mujoco>""")
    path = str(tmp_path / "hand.xml")
    robot = load_robot(path)
    m = _mj_model(path)
    j1 = next(i for i in robot.independent_joints if i.name == "j1")
    assert np.allclose([robot.lower[j1.idx_q], robot.upper[j1.idx_q]], np.radians([-10, 80]))
    j1b = next(i for i in robot.independent_joints if i.name == "j1b")
    assert np.allclose([robot.lower[j1b.idx_q], robot.upper[j1b.idx_q]], [-np.pi, np.pi])
    assert sorted(robot.contact_frames) == ["f1_tip", "f2"]
    data = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = robot.random_configuration(rng)
        values = robot.joint_positions(q)
        for j in range(m.njnt):
            data.qpos[m.jnt_qposadr[j]] = values[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
        mujoco.mj_kinematics(m, data)
        root = _pose(data.xmat[1].reshape(3, 3), data.xpos[1])
        for b in range(1, m.nbody):
            expect = np.linalg.inv(root) @ _pose(data.xmat[b].reshape(3, 3), data.xpos[b])
            got = robot.frame_placement(q, _body_name(m, b))
            assert np.allclose(got.translation, expect[:3, 3], atol=1e-9)
            assert np.allclose(got.rotation, expect[:3, :3], atol=1e-9)
        # the mesh pad (scaled 1.5 along z) as MuJoCo places it: its hull's extent
        g = next(g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH)
        M = np.linalg.inv(root) @ _pose(data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g])
        verts = m.mesh_vert[m.mesh_vertadr[m.geom_dataid[g]]:][:m.mesh_vertnum[m.geom_dataid[g]]]
        world = verts @ M[:3, :3].T + M[:3, 3]
        pad = robot.point_positions(q, np.full(len(robot.contact_surfaces["f1_tip"].points),
                                               robot.frame_id("f1_tip")),
                                    robot.contact_surfaces["f1_tip"].points)
        assert np.all(pad.min(axis=0) >= world.min(axis=0) - 1e-6)
        assert np.all(pad.max(axis=0) <= world.max(axis=0) + 1e-6)
    assert np.isclose(np.ptp(verts[:, 2]), 0.06)


def test_missing_mjcf_mesh_is_invalid_input_naming_the_file(tmp_path):
    (tmp_path / "gone.xml").write_text("""
<mujoco><asset><mesh name="m" file="meshes/not_here.stl"/></asset>
  <worldbody><body name="palm"><geom type="box" size="0.02 0.02 0.02"/>
    <body name="f"><joint name="j" axis="1 0 0" range="0 1"/><geom type="mesh" mesh="m"/>
    </body></body></worldbody></mujoco>""")
    with pytest.raises(RobotModelError, match="not_here.stl"):
        load_robot(str(tmp_path / "gone.xml"))
    result = BatchRunner().run_task({"cloud": str(tmp_path / "none.npy"),
                                     "wrench": [0, 0, 1, 0, 0, 0],
                                     "robot": str(tmp_path / "gone.xml"), "contacts": 2})
    assert result["status"] == "INVALID_INPUT"


# ----- contact frames on third-party hands --------------------------------------------------
def _xml_bodies(path: str) -> dict[str, dict]:
    """{body: {"parent", "joints" (own hinge/slide count), "children"}} from the XML's
    nested <body> elements (ElementTree, no compiler)."""
    import xml.etree.ElementTree as ET

    out: dict[str, dict] = {}

    def walk(element, parent):
        for body in element.findall("body"):
            name = body.get("name")
            joints = [j for j in body.findall("joint") if j.get("type", "hinge") in
                      ("hinge", "slide")]
            out[name] = {"parent": parent, "joints": len(joints),
                         "children": [b.get("name") for b in body.findall("body")]}
            walk(body, name)

    walk(ET.parse(path).getroot().find("worldbody"), None)
    return out


@pytest.mark.parametrize("name", sorted(FINGERS))
def test_contact_frames_of_third_party_hands_are_their_fingertips(name):
    """Structural facts from the XML's body tree: one contact frame per finger of the
    hardware (a one-jaw gripper: the jaw and the body it closes against), each fingertip
    a leaf body below at least one hinge or slide, no two on one chain; parallel jaws'
    default pads face each other."""
    path = _description(name)
    robot = load_robot(path)
    frames = robot.contact_frames
    fingers = FINGERS[name]
    assert len(frames) == max(fingers, 2)
    bodies = _xml_bodies(path)

    def chain(b):
        out = []
        while b is not None:
            out.append(b)
            b = bodies[b]["parent"]
        return out

    tips = [f for f in frames if any(bodies[c]["joints"] for c in chain(f))]
    assert len(tips) == fingers
    for f in tips:
        assert not bodies[f]["children"], f"{f} is not a distal (leaf) body"
    for a in tips:
        for c in tips:
            assert a == c or a not in chain(c)
    for extra in set(frames) - set(tips):   # the one-jaw gripper's fixed jaw
        jaw_root = next(b for b in reversed(chain(tips[0])) if bodies[b]["joints"])
        assert extra in chain(jaw_root)[1:]
    if len(frames) == 2 and name != "robotiq_3f":   # the 3F's movable two sit side by side
        q = robot.mid_configuration()
        points, normals = [], []
        for f in frames:
            s = robot.contact_surfaces[f]
            M = robot.frame_placement(q, f)
            points.append(M.act(s.points[s.tip_index]))
            normals.append(M.rotation @ s.normals[s.tip_index])
        gap = points[1] - points[0]
        assert normals[0] @ gap > 0 and normals[1] @ -gap > 0, "pads do not face each other"


def test_pybullet_panda_urdf_and_a_jointless_finger():
    try:
        root = pybullet_data()
    except AssetUnavailable as exc:
        pytest.skip(f"third-party asset unavailable: {exc}")
    robot = load_robot(str(root / "franka_panda" / "panda.urdf"))
    assert sorted(robot.contact_frames) == ["panda_leftfinger", "panda_rightfinger"]
    # 7 arm joints + panda_finger_joint1 (panda_finger_joint2 mimics it)
    assert robot.dof == 8 and robot.description_format == "urdf"
    with pytest.raises(RobotModelError, match="no contact frames"):
        load_robot(str(root / "gripper" / "wsg50_one_motor_gripper_left_finger.urdf"))


# ----- end to end: never an internal error; the checker's MuJoCo path -------------------------
def _icosahedron_task(tmp_path):
    from unicontact_planner.bench.meshes import make_mesh, sample_surface

    rng = np.random.default_rng(0)
    mesh = make_mesh("icosahedron", rng)
    points, normals = sample_surface(mesh, 1024, rng)
    np.save(tmp_path / "ico.npy", np.hstack([points, normals]))
    return mesh, {"cloud": str(tmp_path / "ico.npy"), "wrench": [0, 0, 2.0, 0, 0, 0],
                  "seed": 0}


@pytest.mark.slow
def test_third_party_descriptions_never_end_internal_error(tmp_path):
    mesh, task = _icosahedron_task(tmp_path)
    runner = BatchRunner(time_budget_s=1.5)
    names = sorted(set(ROBOSUITE_GRIPPERS) | set(ROBOSUITE_EXTRA))
    for name in names:
        path = _description(name)
        try:
            contacts = min(3, len(load_robot(path).contact_frames))
        except RobotModelError:
            assert name in REFUSED
            contacts = 3
        result = runner.run_task({**task, "robot": path, "contacts": contacts})
        assert result["status"] != "INTERNAL_ERROR", (name, result["message"])
        assert name not in REFUSED or result["status"] == "INVALID_INPUT"


def test_checker_uses_mujoco_kinematics_for_mjcf(tmp_path):
    """A claimed success of an MJCF gripper passes the checker (MuJoCo's FK), and the
    same result with one finger joint moved fails its reach check."""
    from unicontact_planner.bench.meshes import mesh_signed_distance

    robot = load_robot(_description("panda_mjcf"))
    mesh, task = _icosahedron_task(tmp_path)
    sdf = mesh_signed_distance(mesh)
    for wrench in ([0, 0, 2.0, 0, 0, 0], [0, 2.0, 0, 0, 0, 0], [2.0, 0, 0, 0, 0, 0]):
        result = BatchRunner().run_task({**task, "wrench": wrench, "robot": robot.urdf_path,
                                         "contacts": 2})
        if result["success"]:
            break
    assert result["success"], result["message"]
    assert check_result(result, robot.urdf_path, True, sdf, num_contacts=2).ok
    moved = {**result, "joint_positions": dict(result["joint_positions"])}
    moved["joint_positions"]["finger_joint1"] += 0.01
    report = check_result(moved, robot.urdf_path, True, sdf, num_contacts=2)
    assert "reach" in report.failed_checks
