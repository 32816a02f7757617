"""Issue 6: collision-free two-stage IK (paper §3.4), unicontact_planner.ik.solver.

Independent references: finite differences of forward kinematics, analytic signed distances
of spheres and boxes (never the KD-tree potential the solver uses), forward kinematics of
the returned configuration through RobotModel.point_positions, URDF joint limits.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.clouds import box_cloud, sphere_cloud
from helpers.ik_results import contact_positions, counted_mask

from unicontact_perception.errors import InvalidInput, NoIKSolution
from unicontact_planner.bench.ik import reachable_sphere_case
from unicontact_planner.ik.solver import IKConfig, PotentialField, solve_contact_ik
from unicontact_planner.ik.kinematics import PointKinematics
from unicontact_planner.robots import load_robot

HANDS = ["allegro", "panda_hand", "kinova_kg3", "m_allegro"]
CASES = 20


def box_signed_distance(points, centre, size) -> np.ndarray:
    d = np.abs(points - centre) - np.asarray(size) / 2
    return np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)


def test_point_jacobians_match_finite_differences():
    robot = load_robot("allegro")
    rng = np.random.default_rng(3)
    quat = rng.normal(size=4)
    q = robot.with_base_pose(robot.random_configuration(rng), [0.1, -0.2, 0.3],
                             quat / np.linalg.norm(quat))
    samples = robot.link_samples
    idx = rng.choice(len(samples.points), 12, replace=False)
    frames, local = samples.frame_ids[idx], samples.points[idx]
    kin = PointKinematics(robot.model)
    kin.update(q)
    J = kin.jacobians(frames, local)
    x0 = robot.point_positions(q, frames, local)
    np.testing.assert_allclose(kin.positions(frames, local), x0, atol=1e-12)
    eps = 1e-6
    for k in range(robot.model.nv):
        dq = np.zeros(robot.model.nv)
        dq[k] = eps
        fd = (robot.point_positions(robot.integrate(q, dq), frames, local) - x0) / eps
        np.testing.assert_allclose(J[:, :, k], fd, atol=2e-5)


def test_potential_matches_analytic_sphere_distance():
    centre, radius = np.array([0.1, 0.0, -0.05]), 0.05
    points, normals = sphere_cloud(4096, radius=radius, center=centre, rng=0)
    field = PotentialField(points, normals)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    depth = rng.uniform(-0.01, 0.01, size=200)  # > 0 inside
    query = centre + dirs * (radius - depth)[:, None]
    values = field.evaluate(query)
    # P = n.(l - p) is the signed depth up to the cloud's sampling (spacing ~2.8 mm)
    np.testing.assert_allclose(values.potential, depth, atol=3e-4)
    far = field.evaluate(centre[None] + np.array([[1.0, 0, 0]]))
    assert far.potential[0] < 0 and not far.evaluated[0]
    assert field.penetration(query) == pytest.approx(max(0.0, values.potential.max()))


@pytest.mark.parametrize("name", HANDS)
def test_random_reachable_contacts(name):
    robot = load_robot(name)
    config = IKConfig()
    rng = np.random.default_rng(11)
    K = min(3, len(robot.contact_frames))
    reached_one, successes = 0, 0
    for _ in range(CASES):
        case = reachable_sphere_case(robot, K, rng, num_points=2048,
                                     exclusion_radius=config.contact_exclusion_radius)
        result = solve_contact_ik(robot, case.contacts, case.normals, case.cloud_points,
                                  case.cloud_normals, config, rng=rng)
        stage_one_tips = contact_positions(robot, result.stage_one_q, result)
        reached_one += np.linalg.norm(stage_one_tips - case.contacts, axis=1).max() < 1e-3
        assert np.all(result.q >= robot.lower - 1e-9) and np.all(result.q <= robot.upper + 1e-9)
        if not result.success:
            continue
        successes += 1
        tips = contact_positions(robot, result.q, result)
        np.testing.assert_allclose(np.linalg.norm(tips - case.contacts, axis=1),
                                   result.reach_error, atol=1e-9)
        assert result.reach_error.max() < 1e-3
        assert np.linalg.norm(tips - stage_one_tips, axis=1).max() < 1e-3  # tips locked
        samples = robot.link_samples
        keep = counted_mask(robot, result, config)
        world = robot.point_positions(result.q, samples.frame_ids[keep], samples.points[keep])
        assert case.signed_distance(world).min() >= -1e-3  # <= 1 mm penetration
        # every link surface point lies on its link: FK of the reported point is the contact
        for link, p in zip(result.assignment, result.link_points):
            surface = robot.contact_surfaces[link]
            assert np.min(np.linalg.norm(surface.points - p, axis=1)) < 1e-12
        assert set(result.joint_positions) == set(robot.joint_names)
    assert reached_one >= 0.95 * CASES
    assert successes >= 0.9 * CASES


def test_paper_gradient_step_also_clears_the_object():
    robot = load_robot("allegro")
    config = IKConfig(stage_two_step="gradient")
    rng = np.random.default_rng(5)
    ok = 0
    for _ in range(6):
        case = reachable_sphere_case(robot, 3, rng)
        result = solve_contact_ik(robot, case.contacts, case.normals, case.cloud_points,
                                  case.cloud_normals, config, rng=rng)
        if result.success:
            ok += 1
            keep = counted_mask(robot, result, config)
            s = robot.link_samples
            world = robot.point_positions(result.q, s.frame_ids[keep], s.points[keep])
            assert case.signed_distance(world).min() >= -1e-3
    assert ok >= 5


def test_stage_two_pushes_the_palm_out_with_fingertips_locked():
    """Start from a case's own configuration with an extra ball pressed 5 mm into the palm
    from outside: stage two alone must clear it while the fingertips stay on their contacts
    (in most cases: a locked configuration can be a genuine local minimum)."""
    from unicontact_planner.ik.kinematics import tangent_bounds
    from unicontact_planner.ik.stage_one import ContactTask
    from unicontact_planner.ik.stage_two import counted_samples, stage_two

    robot = load_robot("allegro")
    config = IKConfig()
    rng = np.random.default_rng(100)
    s = robot.link_samples
    palm = np.flatnonzero(np.array(s.link_names) == "palm_link")
    kin = PointKinematics(robot.model)
    bounds = tangent_bounds(robot.model, robot.lower, robot.upper, config.joint_step,
                            config.base_translation_step, config.base_rotation_step)
    cleared = 0
    for _ in range(8):
        case = reachable_sphere_case(robot, 2, rng)
        world = robot.point_positions(case.q_true, s.frame_ids[palm], s.points[palm])
        outward = s.normals[palm] @ robot.frame_placement(case.q_true, "palm_link").rotation.T
        ball_r, depth = 0.025, 0.005
        centres = world + (ball_r - depth) * outward  # outside the palm, 5 mm into it
        far = np.linalg.norm(centres[:, None] - case.contacts[None], axis=2).min(1) > 0.04
        centre = centres[int(np.flatnonzero(far)[0])]
        ball_pts, ball_n = sphere_cloud(1024, radius=ball_r, center=tuple(centre), rng=0)
        field = PotentialField(np.vstack([case.cloud_points, ball_pts]),
                               np.vstack([case.cloud_normals, ball_n]))

        def sdf(x):
            return np.minimum(case.signed_distance(x),
                              np.linalg.norm(x - centre, axis=1) - ball_r)

        surf = [robot.contact_surfaces[f] for f in case.frames]
        fids = np.array([c.frame_id for c in surf])
        local = np.array([c.points[c.tip_index] for c in surf])
        task = ContactTask(fids, local, np.zeros_like(local), case.contacts, case.normals)
        samples = counted_samples(s, task, config)
        before = sdf(robot.point_positions(case.q_true, samples.frame_ids, samples.points))
        assert before.min() < -0.004  # the palm really starts inside the ball
        out = stage_two(robot, kin, bounds, field, task, samples, case.q_true, config)
        tips = robot.point_positions(out.q, fids, local)
        assert np.linalg.norm(tips - case.contacts, axis=1).max() < 1e-3  # always locked
        assert np.all(out.q >= robot.lower - 1e-9) and np.all(out.q <= robot.upper + 1e-9)
        if out.clear:
            cleared += 1
            after = sdf(robot.point_positions(out.q, samples.frame_ids, samples.points))
            assert after.min() >= -1e-3
    assert cleared >= 5


def test_unreachable_contacts_fail_with_reason():
    robot = load_robot("allegro")
    points, normals = sphere_cloud(2048, radius=0.5, center=(0, 0, 0), rng=0)
    contacts = np.array([[0.5, 0, 0], [-0.5, 0, 0]])  # 1 m apart: far beyond the hand
    result = solve_contact_ik(robot, contacts, -contacts / 0.5, points, normals)
    assert not result.success and result.failure_reason == "unreachable"
    assert result.reach_error.max() > 0.1
    with pytest.raises(NoIKSolution) as err:
        result.raise_for_failure()
    assert err.value.details["reason"] == "unreachable"


def test_contacts_beyond_the_finger_travel_fail_with_joint_limits():
    """Panda hand fingers open to 2 x 4 cm: 12 cm apart needs more prismatic travel."""
    robot = load_robot("panda_hand")
    points, normals = box_cloud(2048, size=(0.12, 0.04, 0.04), center=(0, 0, 0), rng=0)
    contacts = np.array([[0.06, 0, 0], [-0.06, 0, 0]])
    result = solve_contact_ik(robot, contacts, np.array([[-1.0, 0, 0], [1.0, 0, 0]]),
                              points, normals)
    assert not result.success and result.failure_reason == "joint_limits"
    assert np.all(result.q >= robot.lower - 1e-9) and np.all(result.q <= robot.upper + 1e-9)


def test_movo_right_reaches_box_on_table_within_limits():
    robot = load_robot("movo_right")
    config = IKConfig()
    centre, width = np.array([0.75, -0.2, 0.78]), 0.06
    size = np.array([width] * 3)
    points, normals = box_cloud(2048, size=tuple(size), center=tuple(centre), rng=0)
    x = centre[0] - width / 2 + 0.01  # near the front edge of the side faces
    contacts = np.array([[x, centre[1] - width / 2, centre[2]],
                         [x, centre[1] + width / 2, centre[2]]])
    inward = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    result = solve_contact_ik(robot, contacts, inward, points, normals, config)
    assert result.success, result.message
    tips = contact_positions(robot, result.q, result)
    assert np.linalg.norm(tips - contacts, axis=1).max() < 1e-3
    assert np.all(result.q >= robot.lower - 1e-9) and np.all(result.q <= robot.upper + 1e-9)
    for name, value in result.joint_positions.items():
        assert name in robot.joint_names and np.isfinite(value)
    s = robot.link_samples
    keep = counted_mask(robot, result, config)
    world = robot.point_positions(result.q, s.frame_ids[keep], s.points[keep])
    assert box_signed_distance(world, centre, size).min() >= -1e-3
    assert result.self_collisions == ()


def test_forced_assignment_is_used():
    robot = load_robot("panda_hand")
    rng = np.random.default_rng(4)
    case = reachable_sphere_case(robot, 2, rng)
    forced = tuple(reversed(case.frames))
    result = solve_contact_ik(robot, case.contacts, case.normals, case.cloud_points,
                              case.cloud_normals, assignment=forced)
    assert result.assignment == forced


@pytest.mark.parametrize("bad", [
    dict(contact_points=np.zeros((0, 3)), contact_normals=np.zeros((0, 3))),
    dict(contact_points=np.zeros((2, 2)), contact_normals=np.zeros((2, 2))),
    dict(contact_points=np.full((1, 3), np.nan), contact_normals=np.ones((1, 3))),
    dict(contact_points=np.zeros((1, 3)), contact_normals=np.zeros((1, 3))),
    dict(contact_points=np.zeros((5, 3)), contact_normals=np.ones((5, 3))),  # K > 4 links
    dict(contact_points=np.zeros((1, 3)), contact_normals=np.ones((1, 3)),
         assignment=["no_such_link"]),
])
def test_bad_input_is_rejected(bad):
    robot = load_robot("allegro")
    points, normals = sphere_cloud(256, radius=0.05, center=(0, 0, 0), rng=0)
    with pytest.raises(InvalidInput):
        solve_contact_ik(robot, object_points=points, object_normals=normals, **bad)


def test_bad_cloud_and_config_are_rejected():
    with pytest.raises(InvalidInput):
        PotentialField(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(InvalidInput):
        PotentialField(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(InvalidInput):
        IKConfig(reach_tolerance=0.0)
    with pytest.raises(InvalidInput):
        IKConfig(stage_two_step="newton")
    for bad in (dict(avoidance_weight=-1.0), dict(self_collision_target=-1e-3),
                dict(avoidance_stride=0), dict(roll_angles=0)):
        with pytest.raises(InvalidInput):
            IKConfig(**bad)
