"""The batched contact IK (ik/batch.py, stages.IKStage) checked against independent geometry:
pinocchio forward kinematics for the reach, exact signed distances of the objects for the
penetration, coal for self-collision, the URDF limits."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from unicontact_planner.ik.batch import fit_spheres
from unicontact_planner.bench.ik import reachable_sphere_case
from unicontact_planner.ik.solver import PotentialField, default_collisions, solve_contact_ik
from unicontact_planner.robots import load_robot
from unicontact_planner.stages import PIPELINE_IK, IKStage, VERIFY_PENETRATION

TRUE_DEPTH_LIMIT = 2e-3   # interfaces.md §2: no robot geometry deeper than this [m]


def _dense_world(robot, stage, q):
    return robot.point_positions(q, stage._verify.frame_ids, stage._verify.points)


def _reach(robot, ik, contacts):
    frames = [robot.contact_surfaces[name].frame_id for name in ik.assignment]
    tips = robot.point_positions(ik.q, frames, ik.link_points)
    return np.linalg.norm(tips - contacts, axis=1)


def _within_limits(robot, q):
    return bool(np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9))


@pytest.mark.parametrize("name,K", [("allegro", 3), ("kinova_kg3", 3), ("panda_hand", 2)])
def test_reachable_contacts_are_reached_clear_of_the_true_object(name, K):
    robot = load_robot(name)
    stage = IKStage(robot)
    rng = np.random.default_rng(0)
    solved = 0
    for trial in range(4):
        case = reachable_sphere_case(robot, K, rng)
        field = PotentialField(case.cloud_points, case.cloud_normals)
        ik, failure = stage.solve(case.contacts, case.normals, field, seed=trial)
        if failure:
            continue
        solved += 1
        assert _reach(robot, ik, case.contacts).max() < 1e-3
        assert _within_limits(robot, ik.q)
        depth = -case.signed_distance(_dense_world(robot, stage, ik.q)).min()
        assert depth < TRUE_DEPTH_LIMIT
        ignored = default_collisions(robot)
        assert not [p for p in robot.self_collisions(ik.q) if p not in ignored]
    assert solved >= 3


def test_same_input_gives_the_same_rows_and_a_deadline_only_stops_early():
    robot = load_robot("allegro")
    stage = IKStage(robot)
    case = reachable_sphere_case(robot, 3, np.random.default_rng(5))
    field = PotentialField(case.cloud_points, case.cloud_normals)
    first, failure_a = stage.solve(case.contacts, case.normals, field, seed=3)
    second, failure_b = stage.solve(case.contacts, case.normals, field, seed=3)
    assert failure_a == failure_b
    np.testing.assert_array_equal(first.q, second.q)
    # the batch itself: the same seeds give the same rows; a deadline only cuts it short
    import time

    from unicontact_planner.ik.batch_seeds import floating_seeds
    from unicontact_planner.stages import GridPenetration

    env = stage.environment(field)

    def rows(deadline=None):
        seeds = floating_seeds(robot, stage._templates, case.contacts, case.normals,
                               GridPenetration(env, field), 32, np.random.default_rng(3),
                               body_samples=stage._rank_samples)
        return stage._batch.solve(case.contacts, case.normals, env, seeds, deadline=deadline)

    rows_a, rows_b = rows(), rows()
    full = stage._batch.iterations_run
    for a, b in zip(rows_a, rows_b, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
    rows(deadline=time.perf_counter())
    assert stage._batch.iterations_run == 1 < full


def test_every_row_stays_within_the_joint_limits():
    robot = load_robot("kinova_kg3")
    stage = IKStage(robot)
    case = reachable_sphere_case(robot, 3, np.random.default_rng(7))
    field = PotentialField(case.cloud_points, case.cloud_normals)
    env = stage.environment(field)
    from unicontact_planner.ik.batch_seeds import floating_seeds
    seeds = floating_seeds(robot, stage._templates, case.contacts, case.normals, field, 32,
                           np.random.default_rng(0))
    rows = stage._batch.solve(case.contacts, case.normals, env, seeds)
    assert rows and all(_within_limits(robot, row.q) for row in rows)


def test_self_collision_spheres_lie_inside_the_link():
    rng = np.random.default_rng(0)
    half = np.array([0.03, 0.01, 0.008])
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = rng.uniform(-half, half, size=(400, 3))
            p[:, axis] = sign * half[axis]
            faces.append(p)
    points = np.concatenate(faces)
    centres, radii = fit_spheres(points, 3)
    inside_depth = np.min(half - np.abs(centres), axis=1)     # distance to the nearest face
    assert np.all(radii <= inside_depth + 5e-4)     # samples ~1.5 mm apart on each face
    assert np.all(radii > 0.4 * half.min()) and radii.max() > 0.85 * half.min()


def _cup_case():
    """A cup (7 mm wall) and three contacts pinching its wall from inside and outside."""
    ring = trimesh.creation.annulus(r_min=0.033, r_max=0.040, height=0.072, sections=64)
    ring.apply_translation([0, 0, 0.004])
    base = trimesh.creation.cylinder(radius=0.040, height=0.008, sections=64)
    base.apply_translation([0, 0, -0.036])
    mesh = trimesh.util.concatenate([ring, base])
    points, face = trimesh.sample.sample_surface_even(mesh, 3000, seed=0)
    normals = -mesh.face_normals[face]
    contacts = np.array([[0.040, 0.0, 0.02], [0.033, 0.0, 0.02], [0.0, 0.040, 0.02]])
    inward = np.array([[-1.0, 0, 0], [1.0, 0, 0], [0, -1.0, 0]])
    return mesh, points, normals, contacts, inward


def test_a_hand_reaching_into_a_concave_object_is_solved_where_the_paper_ik_fails():
    mesh, points, normals, contacts, inward = _cup_case()
    import open3d as o3d

    from unicontact_planner.bench.meshes import mesh_signed_distance

    sdf = mesh_signed_distance(o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces)))

    def true_depth(world):     # the cup is watertight; sdf < 0 inside
        return float(-np.min(sdf(world)))

    robot = load_robot("allegro")
    stage = IKStage(robot)
    field = PotentialField(points, normals)
    paper = solve_contact_ik(robot, contacts, inward, config=PIPELINE_IK, field=field,
                             rng=np.random.default_rng(0))
    assert not paper.success or true_depth(_dense_world(robot, stage, paper.q)) > 2e-3
    ik, failure = stage.solve(contacts, inward, field, seed=0)
    assert not failure, failure
    assert _reach(robot, ik, contacts).max() < 1e-3
    assert true_depth(_dense_world(robot, stage, ik.q)) < VERIFY_PENETRATION
    assert _within_limits(robot, ik.q)


def test_adaptation_moves_a_contact_to_its_regions_point_nearest_the_clear_row():
    from helpers.clouds import sphere_cloud

    from unicontact_planner.ik.solver import IKResult
    from unicontact_planner.refine.trust_region import RegionSurfaces
    from unicontact_planner.stages import ADAPT_SNAP, adapted_contacts

    robot = load_robot("panda_hand")
    radius = 0.03
    points, normals = sphere_cloud(2048, radius=radius, center=np.zeros(3), rng=0)
    labels = (points[:, 0] > 0).astype(np.int64)            # regions x <= 0 and x > 0
    surfaces = RegionSurfaces(points, normals, labels)
    name = robot.contact_frames[0]
    frame = robot.contact_surfaces[name].frame_id
    link_point = robot.contact_surfaces[name].points[0]
    spot = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1]) * (radius + 0.003)
    q0 = robot.with_base_pose(robot.mid_configuration(), np.zeros(3), [0, 0, 0, 1])
    tip0 = robot.point_positions(q0, [frame], link_point[None])[0]

    def placed(offset):        # the hand moved so its link point sits at spot + offset
        return robot.with_base_pose(q0, spot + offset - tip0, [0, 0, 0, 1])

    region = np.flatnonzero(labels == 1)
    start = int(region[np.argmax(np.linalg.norm(points[region] - spot, axis=1))])

    contacts = np.array([start])   # the refined contact's cloud index
    def failed(q):
        return IKResult(False, q, np.zeros(3), np.array([0, 0, 0, 1.0]), {}, (name,),
                        link_point[None], np.array([np.inf]), np.nan, (0, 0), 0.0,
                        "unreachable", 1, (), q, "", clear_q=q,
                        clear_link_points=link_point[None], clear_assignment=(name,))

    moved = adapted_contacts(robot, failed(placed(np.zeros(3))), contacts, surfaces, labels)
    nearest = region[np.argmin(np.linalg.norm(points[region] - spot, axis=1))]
    assert moved is not None and moved.tolist() == [nearest]
    far = placed(spot / np.linalg.norm(spot) * (ADAPT_SNAP + 0.01))
    assert adapted_contacts(robot, failed(far), contacts, surfaces, labels) is None
    no_row = failed(placed(np.zeros(3)))
    object.__setattr__(no_row, "clear_q", None)
    assert adapted_contacts(robot, no_row, contacts, surfaces, labels) is None


def test_batched_rigid_fit_equals_the_fit_one_set_at_a_time():
    from unicontact_planner.ik.seeds import kabsch, kabsch_batch

    rng = np.random.default_rng(0)
    src, src_dirs = rng.normal(size=(20, 3, 3)), rng.normal(size=(20, 3, 3))
    dst, dst_dirs = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    R, t, residual = kabsch_batch(src, dst, src_dirs, dst_dirs, 0.05)
    for a in range(20):
        R1, t1, r1 = kabsch(src[a], dst, np.ones(3), src_dirs[a], dst_dirs, 0.05)
        np.testing.assert_allclose(R[a], R1, atol=1e-12)
        np.testing.assert_allclose(t[a], t1, atol=1e-12)
        assert residual[a] == pytest.approx(r1, abs=1e-12)
        assert np.linalg.det(R[a]) == pytest.approx(1.0)



def _sphere_cloud(radius: float, n: int = 800) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci samples of a sphere at the origin [m] and their inward normals."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    outward = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z],
                       axis=1)
    return radius * outward, -outward


def test_a_floating_hands_palm_inside_the_object_counts_as_penetration():
    """The palm of a floating hand hangs on the base joint alone: its samples must count
    (they once did not: only links below an actuated joint did)."""
    from dataclasses import replace

    from unicontact_planner.ik.batch import BatchContactIK, Seeds

    robot = load_robot("panda_hand")
    stage = IKStage(robot)
    radius = 0.025
    points, normals = _sphere_cloud(radius)
    env = stage.environment(PotentialField(points, normals))
    palm = robot.model.getFrameId("panda_hand")
    q = robot.with_base_pose(robot.neutral(), np.zeros(3), [0, 0, 0, 1])
    dense = robot.point_positions(q, stage._verify.frame_ids, stage._verify.points)
    far = dense[np.argmin(dense[:, 2])]   # the back of the palm (the fingers point along +z)
    # the sphere's centre on the back of the palm: palm samples inside, the fingers not
    q = robot.with_base_pose(robot.neutral(), -far, [0, 0, 0, 1])
    world = robot.point_positions(q, stage._verify.frame_ids, stage._verify.points)
    inside = np.linalg.norm(world, axis=1) < radius
    assert inside[stage._verify.frame_ids == palm].any()
    assert not inside[stage._verify.frame_ids != palm].any()
    frames = [robot.contact_surfaces[f].frame_id for f in robot.contact_frames]
    tips = np.stack([robot.point_positions(q, [fid], robot.contact_surfaces[f].points[
        [robot.contact_surfaces[f].tip_index]])[0] for f, fid in zip(robot.contact_frames, frames)])
    # one step of at most a micrometre: the row is scored where it starts
    tiny = replace(stage.batch_config, iterations=1, halving=(), joint_step=1e-6,
                   base_translation_step=1e-6, base_rotation_step=1e-6)
    batch = BatchContactIK(robot, tiny)
    rows = batch.solve(tips, -tips / np.linalg.norm(tips, axis=1, keepdims=True), env,
                       Seeds(qs=q[None], assignments=[(0, 1)]))
    counted = robot.point_positions(rows[0].q, batch.samples.frames, batch.samples.local)
    deepest = radius - np.linalg.norm(counted, axis=1).min()   # the exact sphere's depth
    assert deepest > 5e-3
    assert abs(rows[0].penetration - deepest) < 1e-3          # the grid's error


def test_the_finish_clears_what_passes_between_the_coarse_samples():
    """A small ball pressed 4 mm into the back of a Panda hand's palm, between the batch's
    coarse samples (~2 cm apart there): they do not see it, the dense samples of the
    exact check do. Without the finish the row stays in the ball; with it, the row ends
    clear of the exact ball with its fingertips still on their targets."""
    from unicontact_planner.ik.batch import BatchContactIK, Seeds

    robot = load_robot("panda_hand")
    stage = IKStage(robot)
    palm = robot.model.getFrameId("panda_hand")
    q = robot.with_base_pose(robot.neutral(), np.zeros(3), [0, 0, 0, 1])
    dense_palm = stage._verify.points[stage._verify.frame_ids == palm]
    coarse = BatchContactIK(robot, stage.batch_config).samples
    coarse_palm = coarse.local[coarse.frames == palm]
    # the back of the palm (fingers along +z): the dense sample farthest from every coarse one
    back = dense_palm[dense_palm[:, 2] < dense_palm[:, 2].min() + 1e-3]
    gap = np.linalg.norm(back[:, None] - coarse_palm[None], axis=2).min(axis=1)
    foot = back[np.argmax(gap)]
    radius, depth = 0.008, 0.004
    centre = foot + np.array([0.0, 0.0, radius - depth])   # 4 mm inside, towards +z
    points, normals = _sphere_cloud(radius, 400)
    env = stage.environment(PotentialField(points + centre, normals))
    frames = [robot.contact_surfaces[f].frame_id for f in robot.contact_frames]
    tips = np.stack([robot.point_positions(q, [fid], robot.contact_surfaces[f].points[
        [robot.contact_surfaces[f].tip_index]])[0] for f, fid in zip(robot.contact_frames, frames)])
    normals_in = np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    seeds = Seeds(qs=q[None], assignments=[(0, 1)])

    def exact_depth(batch):
        rows = batch.solve(tips, normals_in, env, seeds)
        world = robot.point_positions(rows[0].q, stage._verify.frame_ids, stage._verify.points)
        return rows[0], radius - np.linalg.norm(world - centre, axis=1).min()

    coarse_row, coarse_depth = exact_depth(BatchContactIK(robot, stage.batch_config))
    assert coarse_depth > 3e-3        # the coarse samples never saw the ball
    finished_row, finished_depth = exact_depth(stage._batch)
    assert finished_depth < stage.batch_config.penetration_tolerance
    assert finished_row.reach_error.max() < stage.batch_config.reach_tolerance
    assert finished_row.penetration < stage.batch_config.penetration_tolerance


def _box(size, xyz) -> str:
    return (f'<collision><origin xyz="{xyz}"/><geometry><box size="{size}"/></geometry>'
            '</collision>')


# Two fingers closing along x, each with a pad welded on (a fixed joint, as MJCF pad
# bodies are): the pad's face 0.4 mm proud of its finger's, so a finger lies within the
# 1.5 mm clearance of other links whenever its pad touches.
WELDED_PAD_URDF = f"""<robot name="welded_pads">
  <link name="palm">{_box("0.08 0.03 0.02", "0 0 0")}</link>
  <link name="left_finger">{_box("0.01 0.02 0.04", "0 0 0.02")}</link>
  <link name="right_finger">{_box("0.01 0.02 0.04", "0 0 0.02")}</link>
  <link name="left_pad">{_box("0.004 0.016 0.016", "0.0034 0 0.02")}</link>
  <link name="right_pad">{_box("0.004 0.016 0.016", "-0.0034 0 0.02")}</link>
  <joint name="left" type="prismatic"><parent link="palm"/><child link="left_finger"/>
    <origin xyz="-0.03 0 0.01"/><axis xyz="1 0 0"/>
    <limit lower="-0.01" upper="0.02" effort="1" velocity="1"/></joint>
  <joint name="right" type="prismatic"><parent link="palm"/><child link="right_finger"/>
    <origin xyz="0.03 0 0.01"/><axis xyz="1 0 0"/>
    <limit lower="-0.02" upper="0.01" effort="1" velocity="1"/></joint>
  <joint name="left_weld" type="fixed"><parent link="left_finger"/><child link="left_pad"/></joint>
  <joint name="right_weld" type="fixed"><parent link="right_finger"/><child link="right_pad"/></joint>
</robot>"""


def test_a_pad_welded_to_its_finger_lets_the_finger_touch_with_it():
    """The batch holds other links 1.5 mm clear, but a link welded to a contact link (one
    rigid body in the joint frame) touches as the contact link does: a pinch of a 3 cm
    box with the pads flat on its faces is feasible, exactly clear by the dense check."""
    from unicontact_planner.ik.batch import Seeds

    robot = load_robot(WELDED_PAD_URDF, contact_frames=["left_pad", "right_pad"])
    stage = IKStage(robot)
    half = 0.015
    box = trimesh.creation.box(extents=(2 * half, 0.04, 0.04))
    box.apply_translation([0.0, 0.0, 0.04])
    points, face = trimesh.sample.sample_surface(box, 3000, seed=0)
    env = stage.environment(PotentialField(points, -box.face_normals[face]))
    finger = {robot.model.getFrameId(n) for n in ("left_finger", "right_finger")}
    on_finger = np.isin(stage._batch.samples.frames, sorted(finger))
    assert on_finger.any() and stage._batch.samples.on_contact_link.numpy()[on_finger].all()
    # pads' faces on the box's faces: finger joint at 0.0096 (x = -0.03 + q + 0.0054)
    q = robot.with_base_pose(robot.neutral(), np.zeros(3), [0, 0, 0, 1])
    q[7:] = [half - 0.0246, 0.0246 - half]
    contacts = np.array([[-half, 0.0, 0.04], [half, 0.0, 0.04]])
    rows = stage._batch.solve(contacts, np.array([[1.0, 0, 0], [-1.0, 0, 0]]), env,
                              Seeds(qs=q[None], assignments=[(0, 1)]))
    best = rows[0]
    assert best.feasible(stage.batch_config)
    world = robot.point_positions(best.q, stage._verify.frame_ids, stage._verify.points)
    # the box's exact depth: the smallest distance to a face, for points inside it
    depth = np.min(np.array([half, 0.02, 0.02]) - np.abs(world - [0.0, 0.0, 0.04]), axis=1)
    assert depth.max() < 1.2e-3
