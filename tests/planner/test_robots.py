"""Issue 3: robot models from any URDF (unicontact_planner.robots).

Independent references: URDF XML parsed here with ElementTree, MOVO forward kinematics
composed by hand from movo_facts.md numbers (numpy only), finite differences, coal
distances, analytic box containment.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import coal
import numpy as np
import pinocchio as pin
import pytest
from helpers.urdf_factory import primitive_hand_urdf, write_primitive_hand_urdf

from unicontact_perception.errors import RobotModelError, UnknownRobot
from unicontact_planner.robots import bundled_robots, load_robot
from unicontact_planner.robots import build_urdfs
from unicontact_planner.robots.catalog import DATA_DIR, bundled_specs, joint_margin

BUNDLED = ["allegro", "m_allegro", "panda_hand", "kinova_kg3", "movo_right", "movo_left",
           "movo"]


def urdf_joints(path) -> dict[str, ET.Element]:
    root = ET.fromstring(open(path).read())
    return {j.get("name"): j for j in root.findall("joint")}


def fd_point_jacobian(robot, q, fids, pts, eps=1e-6):
    out = np.zeros((len(pts), 3, robot.model.nv))
    for i in range(robot.model.nv):
        dq = np.zeros(robot.model.nv)
        dq[i] = eps
        out[:, :, i] = (robot.point_positions(robot.integrate(q, dq), fids, pts)
                        - robot.point_positions(robot.integrate(q, -dq), fids, pts)) / (2 * eps)
    return out


def shape_sdf(shape, p):
    """Signed distance of point p (shape frame) to a coal shape [m]: exact formulas for
    box / sphere / cylinder; meshes via coal (0 on or inside)."""
    if isinstance(shape, coal.Box):
        q = np.abs(p) - np.asarray(shape.halfSide)
        return np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0)
    if isinstance(shape, coal.Sphere):
        return np.linalg.norm(p) - shape.radius
    if isinstance(shape, coal.Cylinder):
        q = np.array([np.linalg.norm(p[:2]) - shape.radius, abs(p[2]) - shape.halfLength])
        return np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0.0)
    return coal.distance(shape, coal.Transform3s(), coal.Sphere(1e-9),
                         coal.Transform3s(np.eye(3), p), coal.DistanceRequest(),
                         coal.DistanceResult())


def body_distances(robot, frame_id, local_points):
    """Signed distance of link-frame points to the union of that link's collision bodies."""
    frame = robot.model.frames[frame_id]
    poses = [(o.geometry, frame.placement.inverse() * o.placement)
             for o in robot.collision_model.geometryObjects if o.parentFrame == frame_id]
    return np.array([min(shape_sdf(g, m.actInv(p)) for g, m in poses) for p in local_points])


# ----- bundled robots -------------------------------------------------------------------
def test_listing_matches_interfaces_contract():
    listing = bundled_robots()
    assert sorted(r["name"] for r in listing) == sorted(BUNDLED)
    for r in listing:
        assert set(r) == {"name", "urdf", "floating_base", "contact_frames", "dof",
                          "description"}
        assert r["urdf"].startswith("/") and open(r["urdf"]).read().lstrip().startswith("<")
        json.dumps(r)
    by = {r["name"]: r for r in listing}
    assert by["movo_right"]["floating_base"] is False and by["allegro"]["floating_base"]
    assert {n: by[n]["dof"] for n in BUNDLED} == {
        "allegro": 16, "m_allegro": 12, "panda_hand": 1, "kinova_kg3": 3, "movo_right": 8,
        "movo_left": 8, "movo": 16}


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_robot_loads_with_urdf_limits(name):
    robot = load_robot(name)
    joints = urdf_joints(robot.urdf_path)
    assert robot.model.nv == robot.dof + (6 if robot.floating_base else 0)
    for frame in robot.contact_frames:
        assert robot.model.existFrame(frame)
        surf = robot.contact_surfaces[frame]
        assert surf.frame_id == robot.model.getFrameId(frame) and len(surf.points) >= 1
        assert np.allclose(np.linalg.norm(surf.normals, axis=1), 1.0)
    # Every non-fixed URDF joint is reported; independent ones carry the URDF limits (the
    # planning range: narrowed by the sidecar's joint_limit_margins, if any).
    assert set(robot.joint_names) == {n for n, j in joints.items() if j.get("type") != "fixed"}
    margins = bundled_specs()[name].limit_margins
    for j in robot.independent_joints:
        limit = joints[j.name].find("limit")
        m = joint_margin(margins, j.name) or 0.0
        assert robot.full_lower[j.idx_q] == pytest.approx(float(limit.get("lower")), abs=1e-9)
        assert robot.lower[j.idx_q] == pytest.approx(float(limit.get("lower")) + m, abs=1e-9)
        assert robot.upper[j.idx_q] == pytest.approx(float(limit.get("upper")) - m, abs=1e-9)
        assert robot.velocity_limits[j.name] == pytest.approx(float(limit.get("velocity")))
    assert load_robot(name) is robot   # cached


def test_m_allegro_has_three_fingers_and_no_ring_finger():
    robot = load_robot("m_allegro")
    ring = {f"joint_{k}.0" for k in (8, 9, 10, 11)}
    assert len(robot.contact_frames) == 3 and "link_11.0_tip" not in robot.contact_frames
    assert not ring & set(robot.joint_names)
    assert not ring & set(urdf_joints(robot.urdf_path))
    full = load_robot("allegro")
    assert set(full.joint_names) - set(robot.joint_names) == ring
    assert robot.dof == 12


def test_committed_urdfs_equal_generator_output():
    for fname, text in build_urdfs.generated_urdfs().items():
        assert (DATA_DIR / fname).read_text() == text, f"regenerate {fname} (build_urdfs)"


# ----- MOVO forward kinematics vs. a hand-composed chain (movo_facts.md) --------------------
def rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def tf(xyz, angles):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rpy(*angles), xyz
    return t


def rot_z(q):
    return tf((0, 0, 0), (0, 0, q))


def movo_right_ee_by_hand(q, torso=0.0):
    pa, pm = 3.14159265, 3.14159   # xacro pi of the arm / mounting files (facts §3.1, §3.4)
    t = tf((0, 0, 0.0762), (0, 0, 0)) @ tf((0.0771402, 0, 0.3938763 + torso), (0, 0, 0))
    t = t @ tf((0.0261046, -0.13335, 0.2799937), (-pm / 2, 0, -pm / 2))
    origins = [((0, 0, 0.0625), (0, pa, 0)), ((0, 0, -0.11875), (pa / 2, 0, 0)),
               ((0, -0.205, 0), (-pa / 2, 0, 0)), ((0, 0, -0.205), (-pa / 2, 0, 0)),
               ((0, 0.2073, -0.0114), (pa / 2, pa, 0)), ((0, 0, -0.10375), (-pa / 2, 0, 0)),
               ((0, 0.10375, 0), (pa / 2, pa, 0))]
    for (xyz, ang), qi in zip(origins, q):
        t = t @ tf(xyz, ang) @ rot_z(qi)
    return t @ tf((0, 0, -0.160), (pa, pa / 2, 0))


def test_movo_fk_matches_hand_composed_chain():
    robot = load_robot("movo_right")
    arm = [f"right_{n}" for n in ("shoulder_pan_joint", "shoulder_lift_joint",
                                  "arm_half_joint", "elbow_joint", "wrist_spherical_1_joint",
                                  "wrist_spherical_2_joint", "wrist_3_joint")]
    rng = np.random.default_rng(3)
    configs = [np.zeros(7)] + [rng.uniform(-2.0, 2.0, 7) for _ in range(4)]
    for qa in configs:
        q = robot.configuration_from(dict(zip(arm, qa)))
        got = robot.frame_placement(q, "right_ee_link")
        ref = movo_right_ee_by_hand(qa)
        assert np.allclose(got.translation, ref[:3, 3], atol=1e-6)
        assert np.allclose(got.rotation, ref[:3, :3], atol=1e-6)
    # movo_facts §3.4: straight arm at q = 0, torso 0 -> right ee_link ~ (1.269, -0.133, 0.761).
    ee0 = robot.frame_placement(robot.neutral(), "right_ee_link").translation
    assert np.allclose(ee0, [1.269, -0.133, 0.761], atol=1e-3)
    raised = load_robot("movo_right", locked_joints={"linear_joint": 0.3})
    ee_up = raised.frame_placement(raised.neutral(), "right_ee_link").translation
    assert np.allclose(ee_up, movo_right_ee_by_hand(np.zeros(7), 0.3)[:3, 3], atol=1e-6)
    locked = raised.joint_positions(raised.neutral())
    assert locked["linear_joint"] == 0.3 and locked["mid_body_joint"] == pytest.approx(0.15)


# ----- Jacobians, mimic joints ------------------------------------------------------------
@pytest.fixture(scope="module")
def mimic_hand(tmp_path_factory):
    path = write_primitive_hand_urdf(tmp_path_factory.mktemp("hand") / "mimic_hand.urdf",
                                     num_fingers=3, phalanges=3, mimic_distal=True)
    return load_robot(str(path))


@pytest.mark.parametrize("name", ["allegro", "panda_hand", "movo_right", "mimic_hand"])
def test_point_jacobians_match_finite_differences(name, mimic_hand):
    robot = mimic_hand if name == "mimic_hand" else load_robot(name)
    rng = np.random.default_rng(7)
    ls = robot.link_samples
    pick = rng.choice(len(ls.points), size=min(80, len(ls.points)), replace=False)
    for _ in range(3):
        q = robot.random_configuration(rng)
        if robot.floating_base:
            quat = rng.normal(size=4)
            q = robot.with_base_pose(q, rng.normal(size=3), quat / np.linalg.norm(quat))
        jac = robot.point_jacobians(q, ls.frame_ids[pick], ls.points[pick])
        ref = fd_point_jacobian(robot, q, ls.frame_ids[pick], ls.points[pick])
        assert jac.shape == (len(pick), 3, robot.model.nv)
        assert np.abs(jac - ref).max() < 1e-6


def test_mimic_joints_follow_leader_in_every_configuration(mimic_hand):
    joints = urdf_joints(mimic_hand.urdf_path)
    rules = {n: (j.find("mimic").get("joint"), float(j.find("mimic").get("multiplier")),
                 float(j.find("mimic").get("offset")))
             for n, j in joints.items() if j.find("mimic") is not None}
    assert len(rules) == 6 and mimic_hand.dof == 3
    rng = np.random.default_rng(0)
    qs = [mimic_hand.neutral(), mimic_hand.mid_configuration(),
          mimic_hand.random_configuration(rng), mimic_hand.clamp(np.full(mimic_hand.model.nq, 9.0)),
          mimic_hand.integrate(mimic_hand.mid_configuration(), rng.normal(size=9)),
          mimic_hand.configuration_from({"finger1_joint0": 0.7}), *mimic_hand.feature_configurations()]
    for q in qs:
        jp = mimic_hand.joint_positions(q)
        for follower, (leader, mult, off) in rules.items():
            assert jp[follower] == pytest.approx(mult * jp[leader] + off, abs=1e-12)
        # and the kinematics obey it: distal link relative to its parent = origin * rot(-y)
        rel = (mimic_hand.frame_placement(q, "finger0_link1").inverse()
               * mimic_hand.frame_placement(q, "finger0_link2"))
        ref = pin.SE3(np.eye(3), np.array([0, 0, 0.04])) * pin.SE3(
            pin.exp3(np.array([0, -1.0, 0]) * jp["finger0_joint2"]), np.zeros(3))
        assert np.allclose(rel.homogeneous, ref.homogeneous, atol=1e-12)
    with pytest.raises(Exception, match="mimic"):
        mimic_hand.configuration_from({"finger0_joint0": 0.2, "finger0_joint1": 1.0})
    # The MOVO arm's KG-3 mimics finger1 (MOVO URDF); the stand-alone hand does not.
    arm = load_robot("movo_right")
    jp = arm.joint_positions(arm.random_configuration(rng))
    assert (jp["right_gripper_finger2_joint"] == jp["right_gripper_finger3_joint"]
            == jp["right_gripper_finger1_joint"])
    kg3 = load_robot("kinova_kg3")
    jp = kg3.joint_positions(kg3.random_configuration(rng))
    assert len({jp[f"gripper_finger{n}_joint"] for n in (1, 2, 3)}) == 3


def test_feature_configurations_are_the_2n_plus_1_of_the_paper():
    robot = load_robot("m_allegro")
    feats = robot.feature_configurations()
    mid = robot.mid_configuration()
    assert feats.shape == (2 * robot.dof + 1, robot.model.nq)
    assert np.allclose(feats[0], mid)
    for i, j in enumerate(robot.independent_joints):
        for row, value in ((feats[1 + 2 * i], robot.lower[j.idx_q]),
                           (feats[2 + 2 * i], robot.upper[j.idx_q])):
            expect = mid.copy()
            expect[j.idx_q] = value
            assert np.allclose(row, expect)


# ----- surfaces ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["allegro", "panda_hand", "kinova_kg3"])
def test_samples_lie_on_collision_surfaces_with_outward_normals(name):
    robot = load_robot(name)
    ls = robot.link_samples
    assert len(ls.points) >= 20 * robot.collision_model.ngeoms // 2
    rng = np.random.default_rng(1)
    for idx in rng.choice(len(ls.points), size=40, replace=False):
        fid, p, n = int(ls.frame_ids[idx]), ls.points[idx], ls.normals[idx]
        assert abs(body_distances(robot, fid, [p])[0]) < 1e-6
        assert body_distances(robot, fid, [p + 1e-3 * n])[0] > 1e-5   # outward
        assert ls.is_contact_link[idx] == (ls.link_names[idx] in robot.contact_frames)
    for frame, surf in robot.contact_surfaces.items():
        dist = body_distances(robot, surf.frame_id, surf.points)
        assert np.abs(dist).max() < 1e-6
    # default contact of the panda = pad centre on the inner face, facing the other finger
    if name == "panda_hand":
        left = robot.contact_surfaces["panda_leftfinger"]
        assert np.allclose(left.normals[left.tip_index], [0, -1, 0], atol=1e-9)
        assert 0.036 < left.points[left.tip_index][2] < 0.0545


def test_robot_cloud_is_on_the_surface_and_deterministic():
    robot = load_robot("kinova_kg3")
    q = robot.with_base_pose(robot.mid_configuration(), [0.1, 0.2, 0.3], [0, 0, 0.6, 0.8])
    cloud = robot.robot_cloud(q, num_points=256)
    assert cloud.shape == (256, 3) and np.allclose(cloud, robot.robot_cloud(q, 256))
    other = robot.robot_cloud(q, 256, rng=np.random.default_rng(0))
    assert other.shape == (256, 3) and not np.allclose(other, cloud)
    # every cloud point lies on the surface of some collision body, in world
    data, gdata = robot.model.createData(), pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, q)
    for p in cloud[::4]:
        d = min(abs(shape_sdf(o.geometry, m.actInv(p)))
                for o, m in zip(robot.collision_model.geometryObjects, gdata.oMg))
        assert d < 1e-6


def test_self_collisions_detect_arm_in_chassis():
    robot = load_robot("movo_right")
    assert robot.self_collisions(robot.neutral()) == []
    q = robot.configuration_from({"right_shoulder_pan_joint": 1.2,
                                  "right_shoulder_lift_joint": 1.57})   # arm points down
    # independent check: some arm sample lies inside the chassis box (analytic)
    world = robot.point_positions(q, robot.link_samples.frame_ids, robot.link_samples.points)
    arm = np.array([n.startswith("right_") for n in robot.link_samples.link_names])
    centre, half = np.array([0, 0, 0.0762 + 0.16]), np.array([0.35, 0.28, 0.16])
    inside = np.all(np.abs(world[arm] - centre) < half, axis=1)
    assert inside.any()
    pairs = robot.self_collisions(q)
    assert any("base_chassis_link" in p for p in pairs)


# ----- unseen URDFs -----------------------------------------------------------------------
def test_unseen_primitive_hand_from_file_and_string(tmp_path):
    path = write_primitive_hand_urdf(tmp_path / "hand4.urdf", num_fingers=4, phalanges=2)
    for source in (str(path), primitive_hand_urdf(4, 2)):
        robot = load_robot(source)
        assert robot.floating_base and robot.dof == 8
        assert sorted(robot.contact_frames) == [f"finger{i}_tip" for i in range(4)]
        # default pad point faces the hand's centre (fingers are spread around z)
        q = robot.mid_configuration()
        for f, s in robot.contact_surfaces.items():
            normal_w = robot.frame_placement(q, f).rotation @ s.normals[s.tip_index]
            tip_w = robot.frame_placement(q, f).translation
            assert normal_w[:2] @ -tip_w[:2] > 0
    fixed = load_robot(str(path), floating_base=False, contact_frames=["finger0_tip"])
    assert not fixed.floating_base and fixed.contact_frames == ["finger0_tip"]
    assert fixed.model.nq == 8


def test_unseen_allegro_without_thumb(tmp_path):
    path = tmp_path / "allegro_no_thumb.urdf"
    path.write_text(build_urdfs.allegro_without(build_urdfs.ALLEGRO_THUMB_ROOT,
                                                "allegro_no_thumb", "thumb"))
    robot = load_robot(str(path))
    assert sorted(robot.contact_frames) == ["link_11.0_tip", "link_3.0_tip", "link_7.0_tip"]
    assert robot.dof == 12 and robot.floating_base
    # No sidecar: the rounded tips touch halfway between the hand's centre and out along
    # the finger (from the tip's parent joint), not with the side facing the centre.
    q = robot.mid_configuration()
    tips = {f: robot.frame_placement(q, f).translation for f in robot.contact_frames}
    centre = np.mean(list(tips.values()), axis=0)
    for f, s in robot.contact_surfaces.items():
        normal_w = robot.frame_placement(q, f).rotation @ s.normals[s.tip_index]
        inward = (centre - tips[f]) / np.linalg.norm(centre - tips[f])
        parent_joint = robot.frame_placement(q, f.replace("_tip", "")).translation
        distal = (tips[f] - parent_joint) / np.linalg.norm(tips[f] - parent_joint)
        halfway = (inward + distal) / np.linalg.norm(inward + distal)
        assert np.degrees(np.arccos(normal_w @ halfway)) < 15.0
        assert np.degrees(np.arccos(normal_w @ inward)) > 25.0


def test_sidecar_yaml_sets_contact_frames(tmp_path):
    path = write_primitive_hand_urdf(tmp_path / "side.urdf")
    (tmp_path / "side.yaml").write_text("floating_base: false\ncontact_frames: [finger1_tip]\n")
    robot = load_robot(str(path))
    assert robot.contact_frames == ["finger1_tip"] and not robot.floating_base


# ----- bad input --------------------------------------------------------------------------
def test_bad_inputs_raise_typed_errors_naming_the_problem(tmp_path):
    with pytest.raises(UnknownRobot, match="no_such_robot"):
        load_robot("no_such_robot")
    missing = write_primitive_hand_urdf(tmp_path / "m.urdf", mesh_filename="meshes/gone.stl")
    with pytest.raises(RobotModelError, match="gone.stl"):
        load_robot(str(missing))
    with pytest.raises(RobotModelError, match="package://nopkg/palm.stl"):
        load_robot(primitive_hand_urdf(mesh_filename="package://nopkg/palm.stl"))
    with pytest.raises(RobotModelError, match="malformed"):
        load_robot(primitive_hand_urdf()[:-40])
    bad_link = primitive_hand_urdf().replace('<parent link="finger0_link0"/>',
                                             '<parent link="nowhere"/>')
    with pytest.raises(RobotModelError, match="nowhere"):
        load_robot(bad_link)
    with pytest.raises(RobotModelError, match="finger9_tip"):
        load_robot("allegro", contact_frames=["link_3.0_tip", "finger9_tip"])
    robot = load_robot("allegro")
    with pytest.raises(Exception, match="unknown joints"):
        robot.configuration_from({"joint_99": 0.0})
    with pytest.raises(Exception, match="fixed base"):
        load_robot("movo_right").with_base_pose(load_robot("movo_right").neutral(),
                                                [0, 0, 0], [0, 0, 0, 1])
    assert set(bundled_specs()) == set(BUNDLED)
