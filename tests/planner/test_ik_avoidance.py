"""Issue 7: object-aware IK pieces (stage-one avoidance, one-sided stage two, free rolls of
two-contact fits, placed-hand depth in the candidate ranking, self-collision rows).

Independent references: finite differences of the potential along the configuration,
the rigid-motion algebra of a roll about an axis, analytic sphere signed distances (the
object, and two overlapping fingertip spheres for the self-collision rows).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from helpers.clouds import sphere_cloud

from unicontact_planner.ik.solver import IKConfig, PotentialField, solve_contact_ik
from unicontact_planner.ik.kinematics import PointKinematics
from unicontact_planner.ik.seeds import rolled
from unicontact_planner.ik.stage_one import _avoidance_rows
from unicontact_planner.ik.stage_two import SampleSet, _null_space_step
from unicontact_planner.robots import load_robot


def test_avoidance_rows_are_the_potential_rate_by_finite_differences():
    robot = load_robot("allegro")
    rng = np.random.default_rng(2)
    q = robot.with_base_pose(robot.mid_configuration(), [0.0, 0.0, 0.09], [0, 0, 0, 1.0])
    samples = robot.link_samples
    kin = PointKinematics(robot.model)
    kin.update(q)
    world = kin.positions(samples.frame_ids, samples.points)
    # a ball through the hand: some samples inside, so there are rows
    centre = world.mean(axis=0)
    points, normals = sphere_cloud(4096, radius=0.04, center=centre, rng=0)
    field = PotentialField(points, normals)
    counted = SampleSet(samples.frame_ids, samples.points, np.full(len(samples.points), 1e-3))
    config = IKConfig(overshoot=5e-4)
    rows, targets = _avoidance_rows(kin, field, counted, config)
    values = field.evaluate(world)
    active = np.flatnonzero(values.potential + 1e-3 > 0)
    assert len(active) > 20 and rows.shape == (len(active), robot.model.nv)
    np.testing.assert_allclose(targets, -(values.potential[active] + 1e-3 + 5e-4), atol=1e-12)
    eps = 1e-6
    for k in rng.choice(robot.model.nv, 8, replace=False):
        dq = np.zeros(robot.model.nv)
        dq[k] = eps
        moved = robot.point_positions(robot.integrate(q, dq), samples.frame_ids[active],
                                      samples.points[active])
        # the nearest point (and its plane) held, P moves by n . dl
        rate = np.einsum("ij,ij->i", values.normals[active],
                         moved - world[active]) / eps
        np.testing.assert_allclose(rows[:, k], rate, atol=2e-5)


def test_one_sided_stage_two_step_leaves_clear_samples_alone():
    config = IKConfig()
    nv = 3
    J_t = np.zeros((0, nv))
    A = np.eye(nv)
    # sample 0 is 1 mm too deep; sample 1 could still rise 0.3 mm; sample 2 is 2 mm deep
    r = np.array([1e-3, -3e-4, 2e-3])
    dq = _null_space_step(J_t, np.zeros(0), A, r, config)
    np.testing.assert_allclose(dq, [-1e-3, 0.0, -2e-3], atol=1e-6)
    # coupled: moving the violating sample out would push the clear one in past its slack;
    # the step stops the clear one at its limit instead of pulling it in further
    A = np.array([[1.0, 0.0], [-1.0, 1.0]])
    r = np.array([1e-3, -3e-4])
    dq = _null_space_step(np.zeros((0, 2)), np.zeros(0), A, r, replace(config, field_damping=1e-12))
    assert A[0] @ dq <= -r[0] + 1e-6
    assert A[1] @ dq <= -r[1] + 1e-6


def test_rolled_fits_turn_about_the_chord_and_keep_its_points():
    rng = np.random.default_rng(4)
    contacts = rng.normal(scale=0.03, size=(2, 3))
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    R0 = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R0 *= np.sign(np.linalg.det(R0))
    t0 = rng.normal(scale=0.05, size=3)
    fits = [(0.01, (0, 1), R0, t0, np.zeros(7))]
    out = rolled(fits, contacts, normals, roll_angles=8)
    assert len(out) == 7
    chord = (contacts[1] - contacts[0]) / np.linalg.norm(contacts[1] - contacts[0])
    angles = []
    for res, sigma, R, t, _ in out:
        assert res > 0.01 and sigma == (0, 1)
        # the relative motion (R R0^T, ...) fixes both contacts and rotates about the chord
        rel_R = R @ R0.T
        rel_t = t - rel_R @ t0
        np.testing.assert_allclose(contacts @ rel_R.T + rel_t, contacts, atol=1e-12)
        np.testing.assert_allclose(rel_R @ chord, chord, atol=1e-12)
        angles.append(np.degrees(np.arccos(np.clip((np.trace(rel_R) - 1) / 2, -1, 1))))
    np.testing.assert_allclose(sorted(angles), [45, 45, 90, 90, 135, 135, 180], atol=1e-6)


def test_object_aware_ik_solves_reachable_ball_grasps_at_least_as_often():
    """The pipeline's IK settings (avoidance while reaching, placed-hand depth in the
    ranking, one-sided stage two) against the paper's (object ignored until stage two) on
    balls grasped at random reachable contacts; judged by the analytic sphere distance."""
    from unicontact_planner.bench.ik import reachable_sphere_case
    from unicontact_planner.stages import PIPELINE_IK

    robot = load_robot("allegro")
    paper = replace(PIPELINE_IK, avoidance_weight=0.0, rank_by_penetration=False)
    wins = {"paper": 0, "pipeline": 0}
    rng = np.random.default_rng(21)
    cases = [reachable_sphere_case(robot, 3, rng, num_points=2048) for _ in range(8)]
    for name, config in (("paper", paper), ("pipeline", PIPELINE_IK)):
        for case in cases:
            result = solve_contact_ik(robot, case.contacts, case.normals, case.cloud_points,
                                      case.cloud_normals, config, rng=np.random.default_rng(0))
            if not result.success:
                continue
            s = robot.link_samples
            keep = np.ones(len(s.points), bool)
            for link, point in zip(result.assignment, result.link_points):
                fid = robot.contact_surfaces[link].frame_id
                keep &= ~((s.frame_ids == fid) & (np.linalg.norm(s.points - point, axis=1)
                                                  < config.contact_exclusion_radius))
            world = robot.point_positions(result.q, s.frame_ids[keep], s.points[keep])
            assert case.signed_distance(world).min() >= -1.2e-3
            wins[name] += 1
    assert wins["pipeline"] >= wins["paper"] and wins["pipeline"] >= 6, wins


def _overlapping_tip_spheres(robot, rng):
    """A configuration where two fingertip spheres overlap by 1-4 mm, and those two."""
    import pinocchio as pin

    objs = robot.collision_model.geometryObjects
    spheres = [i for i, g in enumerate(objs) if type(g.geometry).__name__ == "Sphere"]
    pairs = set(robot._collision_pairs(True))
    data, gdata = robot.model.createData(), pin.GeometryData(robot.collision_model)
    for _ in range(20000):
        q = robot.random_configuration(rng)
        pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, q)
        for a in spheres:
            for b in spheres:
                if (a, b) not in pairs:
                    continue
                ca, cb = gdata.oMg[a].translation, gdata.oMg[b].translation
                gap = (np.linalg.norm(cb - ca) - objs[a].geometry.radius
                       - objs[b].geometry.radius)
                if -4e-3 < gap < -1e-3:
                    return q, a, b
    raise AssertionError("no overlapping fingertip spheres found")


def test_self_contacts_match_the_analytic_sphere_overlap_and_its_rate():
    import pinocchio as pin

    from unicontact_planner.ik.stage_two import _self_rows

    robot = load_robot("allegro")
    q, a, b = _overlapping_tip_spheres(robot, np.random.default_rng(7))
    objs = robot.collision_model.geometryObjects
    ra, rb = objs[a].geometry.radius, objs[b].geometry.radius
    frames = {objs[a].parentFrame, objs[b].parentFrame}

    def analytic(q):
        data, gdata = robot.model.createData(), pin.GeometryData(robot.collision_model)
        pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, q)
        ca, cb = gdata.oMg[a].translation, gdata.oMg[b].translation
        return np.linalg.norm(cb - ca) - ra - rb, ca, cb

    d, ca, cb = analytic(q)
    contacts = robot.self_contacts(q, overlap=5e-4)
    mine = [i for i in range(len(contacts.distances))
            if {contacts.frames_a[i], contacts.frames_b[i]} == frames]
    assert len(mine) == 1
    i = mine[0]
    assert contacts.distances[i] == pytest.approx(d, abs=1e-6)
    n = (cb - ca) / np.linalg.norm(cb - ca)
    sign = 1.0 if contacts.frames_a[i] == objs[a].parentFrame else -1.0
    np.testing.assert_allclose(contacts.normals[i], sign * n, atol=1e-6)
    # rows: A dq is minus the rate of the distance (finite differences of the analytic one)
    kin = PointKinematics(robot.model)
    kin.update(q)
    config = IKConfig()
    A, r = _self_rows(kin, contacts, config, robot.model.nv)
    assert r[i] == pytest.approx(-(d + config.self_collision_target), abs=1e-6)
    eps = 1e-6
    for k in range(robot.model.nv):
        dq = np.zeros(robot.model.nv)
        dq[k] = eps
        rate = (analytic(robot.integrate(q, dq))[0] - d) / eps
        assert -A[i, k] == pytest.approx(rate, abs=2e-4)


def test_ik_stage_work_is_fixed_and_the_callers_deadline_only_cuts_it():
    from unicontact_planner.stages import IKStage

    robot = load_robot("allegro")
    stage = IKStage(robot)
    points, normals = sphere_cloud(1024, radius=0.03, center=np.zeros(3), rng=0)
    field = PotentialField(points, normals)
    # contacts 40 cm apart: no row can reach them, so the batch runs all its iterations
    contacts = np.array([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0], [0.0, 0.2, 0.0]])
    inward = -contacts / np.linalg.norm(contacts, axis=1, keepdims=True)
    unlimited, failure = stage.solve(contacts, inward, field, seed=0)
    assert failure and stage._batch.iterations_run == stage.batch_config.iterations
    again, _ = stage.solve(contacts, inward, field, seed=0)
    # Same input, same answer, to rounding: proxsuite's AVX2/AVX-512 builds sum in an order
    # that depends on where their work buffers fall in memory (the same box QP solved 10
    # times in one process differs in the last bits for 22 of 60 QPs of this very solve;
    # the SSE build for none), so repeats agree to ~1e-15, not bit for bit.
    np.testing.assert_allclose(unlimited.q, again.q, rtol=0.0, atol=1e-9)
    limited, failure = stage.solve(contacts, inward, field, seed=0, time_left=0.0)
    assert failure and stage._batch.iterations_run == 1
