"""Refinement (paper §3.3): force QP vs cvxpy, position-force steps, infeasibility, margins."""

import argparse

import numpy as np
import pytest

from helpers.clouds import box_cloud, sphere_cloud
from helpers import reference_solvers as ref
from unicontact_perception.errors import InvalidInput
from unicontact_perception.wrench import (cone_violation, friction_cone_edges, net_wrench,
                                          tangent_basis)
from unicontact_planner.bench import refine as bench
from unicontact_planner.refine.trust_region import (EDGE_CLEARANCE, RefineConfig, RegionSurfaces,
                                                    refine, solve_contact_forces)
from unicontact_planner.refine.config import characteristic_length

BOX = (0.10, 0.06, 0.04)


def face_labels(normals):
    axis = np.argmax(np.abs(normals), axis=1)
    return 2 * axis + (normals[np.arange(len(axis)), axis] > 0)


def octant_labels(points):
    return (4 * (points[:, 0] > 0) + 2 * (points[:, 1] > 0) + (points[:, 2] > 0)).astype(np.int64)


def labelled_cloud(kind, n=1500, seed=0):
    if kind == "sphere":
        p, nrm = sphere_cloud(n, 0.05, rng=seed)
        return p, nrm, octant_labels(p)
    p, nrm = box_cloud(n, BOX, rng=seed)
    return p, nrm, face_labels(nrm).astype(np.int64)


def box_edge_distance(points, size=BOX):
    """[N] [m] distance of points on the box's faces to its nearest edge."""
    gap = np.sort(np.asarray(size) / 2 - np.abs(points), axis=1)   # [on-face 0, u, v]
    return gap[:, 1]


def feasible_instance(rng, kind, K, config):
    """Contacts in K distinct regions and a wrench their in-cone forces produce. Box
    contacts keep EDGE_CLEARANCE from the edges (closer, either face's normal is the
    surface's, and refinement treats the contact as uncertain)."""
    p, n, labels = labelled_cloud(kind, seed=int(rng.integers(1000)))
    clear = (np.ones(len(p), dtype=bool) if kind == "sphere"
             else box_edge_distance(p) > EDGE_CLEARANCE)
    regions = rng.choice(np.unique(labels), size=K, replace=False)
    idx = np.array([rng.choice(np.flatnonzero((labels == r) & clear)) for r in regions])
    coeffs = rng.uniform(0.0, 1.0, (K, config.num_edges))
    f_local = coeffs @ friction_cone_edges(config.mu, config.num_edges)
    f_local *= np.maximum(1.0, (config.eta + 0.1) / f_local[:, 2])[:, None]
    world = np.einsum("kij,kj->ki", tangent_basis(n[idx]), f_local)
    return p, n, labels, idx, net_wrench(p[idx], world, np.zeros(3))


def assert_valid_forces(result_forces, normals, config):
    fn = np.einsum("ij,ij->i", result_forces, normals)
    assert np.max(cone_violation(result_forces, normals, config.mu)) <= 1e-12
    assert np.all(fn >= config.eta_opt - 1e-12) and np.all(fn <= config.f_max + 1e-12)


def within_tolerance(res):
    return res.force < 1e-4 and res.torque < 1e-5


# --- fixed contacts: eq. (2) and the minimum-force problem against cvxpy -------------

def test_force_qp_agrees_with_cvxpy_on_100_random_cases():
    rng = np.random.default_rng(10)
    worst_residual = worst_force = 0.0
    for case in range(100):
        K = int(rng.integers(2, 5))
        config = RefineConfig(error_tolerance=False, eta=[0.0, 0.5][case % 2], f_max=10.0, mu=rng.uniform(0.2, 0.8))
        n = rng.normal(size=(K, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = -0.05 * n + rng.normal(scale=0.005, size=(K, 3))
        com = rng.normal(scale=0.01, size=3)
        if case % 3 == 0:
            w = np.concatenate([rng.normal(scale=5, size=3), rng.normal(scale=0.2, size=3)])
        else:
            f_local = rng.uniform(0, 1, (K, 8)) @ friction_cone_edges(config.mu, 8)
            f_local[:, :] *= np.maximum(1.0, 0.6 / f_local[:, 2])[:, None]
            w = net_wrench(p, np.einsum("kij,kj->ki", tangent_basis(n), f_local), com)
        ours = solve_contact_forces(p, n, w, com, config)
        Gm = ref.grasp_matrix(p, tangent_basis(n), com)
        weights = config.weights(characteristic_length(p, com, config))
        value, _ = ref.residual_qp(Gm, w, weights, config.mu, 8, config.eta, config.f_max)
        worst_residual = max(worst_residual, abs(ours.residual.weighted - value))
        assert_valid_forces(ours.forces, n, config)
        if case % 3 != 0:
            assert ours.feasible and ours.minimal and within_tolerance(ours.residual)
            f_value, f_ref = ref.min_force_qp(Gm, w, config.mu, 8, config.eta, config.f_max)
            worst_force = max(worst_force, np.max(np.abs(ours.forces_local.ravel() - f_ref)))
            assert np.sum(ours.forces_local ** 2) == pytest.approx(f_value, abs=1e-6)
        else:  # a random wrench: usually out of reach, and then reported so
            assert ours.feasible == (value < 1e-5)
            infeasible_seen = locals().get("infeasible_seen", 0) + (value > 1e-3)
    assert infeasible_seen >= 10
    assert worst_residual <= 1e-6
    assert worst_force <= 1e-6


def test_polyhedral_residual_is_bounded_below_by_the_circular_cone_socp():
    rng = np.random.default_rng(11)
    config = RefineConfig(error_tolerance=False, f_max=10.0)
    gaps = 0
    for _ in range(15):
        n = rng.normal(size=(3, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p, com = -0.05 * n, np.zeros(3)
        w = np.concatenate([rng.normal(scale=5, size=3), rng.normal(scale=0.2, size=3)])
        ours = solve_contact_forces(p, n, w, com, config)
        weights = config.weights(characteristic_length(p, com, config))
        socp = ref.circular_cone_residual(ref.grasp_matrix(p, tangent_basis(n), com), w, weights,
                                          config.mu, config.eta, config.f_max)
        inner = ref.circular_cone_residual(ref.grasp_matrix(p, tangent_basis(n), com), w, weights,
                                           config.mu * np.cos(np.pi / 8), config.eta, config.f_max)
        # true cone ⊇ polyhedral cone ⊇ the circular cone of its inner radius
        assert socp - 1e-7 <= ours.residual.weighted <= inner + 1e-7
        gaps += inner > socp + 1e-4
    assert gaps >= 5  # the sandwich is not trivial


# --- refinement on clouds ---------------------------------------------------------------

@pytest.mark.parametrize("kind", ["sphere", "box"])
def test_feasible_instances_converge_inside_the_true_cone(kind):
    rng = np.random.default_rng(12)
    config = RefineConfig(error_tolerance=False, eta=0.2, f_max=20.0)
    for _ in range(15):
        p, n, labels, idx, w = feasible_instance(rng, kind, int(rng.integers(2, 5)), config)
        r = refine(p, n, labels, idx, w, np.zeros(3), config)
        assert r.success and r.stop_reason == "converged" and r.status == "SUCCESS"
        assert within_tolerance(r.residual_after)
        assert_valid_forces(r.forces, r.normals, config)
        np.testing.assert_array_equal(r.positions, p[r.contact_indices])
        np.testing.assert_array_equal(labels[r.contact_indices], labels[idx])
        np.testing.assert_allclose(r.forces, np.einsum("kij,kj->ki", tangent_basis(r.normals),
                                                       r.forces_local), atol=1e-12)
        achieved = net_wrench(r.positions, r.forces, np.zeros(3))
        np.testing.assert_allclose(achieved, r.wrench_achieved, atol=1e-12)
        assert np.linalg.norm(achieved[:3] - w[:3]) == pytest.approx(r.residual_after.force, abs=1e-12)


def test_position_step_recovers_a_perturbed_box_pinch():
    # w = 0 with a squeeze (eta): the line between the two contacts must lie in both cones,
    # |offset| <= 0.1 m * mu. Start 30 mm offset (tilt 0.3 > mu = 0.2): forces alone fail.
    p, n = box_cloud(3000, BOX, rng=3)
    labels = face_labels(n)
    plus = np.flatnonzero(labels == 1)   # +x face, inward normal -x
    minus = np.flatnonzero(labels == 0)
    a = plus[np.argmin(np.linalg.norm(p[plus] - [0.05, 0.02, 0.0], axis=1))]
    b = minus[np.argmin(np.linalg.norm(p[minus] - [-0.05, -0.01, 0.0], axis=1))]
    config = RefineConfig(error_tolerance=False, mu=0.2, eta=1.0, f_max=20.0)
    r = refine(p, n, labels, np.array([a, b]), np.zeros(6), np.zeros(3), config)
    assert r.residual_before.weighted > 0.05
    assert r.success and within_tolerance(r.residual_after), r
    offset = np.linalg.norm((r.positions[0] - r.positions[1])[1:])
    assert offset <= 0.1 * 0.2 + 1e-9
    assert r.optimization_distance > 0.002
    assert np.array_equal(labels[r.contact_indices], [1, 0])
    assert_valid_forces(r.forces, r.normals, config)


def test_position_step_recovers_perturbed_optima_on_curved_and_flat_clouds():
    cases = bench.make_cases(seed=3, num_cases=45, num_points=2000, num_regions=8, f_max=20.0)
    config = RefineConfig(error_tolerance=False, f_max=20.0)
    needed = recovered = 0
    for _, p, n, labels, proposal, truth, w, com in cases:
        # the true contacts produce w exactly, the proposal not
        assert within_tolerance(solve_contact_forces(p[truth], n[truth], w, com, config).residual)
        r = refine(p, n, labels, proposal, w, com, config)
        assert_valid_forces(r.forces, r.normals, config)
        assert r.residual_after.weighted <= r.residual_before.weighted
        if not within_tolerance(r.residual_before):
            needed += 1
            recovered += r.success
            assert r.success == within_tolerance(r.residual_after)
    assert needed >= 20
    assert recovered >= 0.85 * needed


def test_infeasible_instances_are_reported_infeasible():
    p, n = box_cloud(1500, BOX, rng=4)
    top = np.flatnonzero(face_labels(n) == 4)  # z = +0.02, inward normal -z
    assert np.allclose(n[top], [0, 0, -1])
    labels = np.full(len(p), 9)  # the top face split in two regions
    labels[top] = np.where(p[top, 0] > 0, 1, 2)
    idx = np.array([top[np.argmax(p[top, 0])], top[np.argmin(p[top, 0])]])
    pull_up = np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0])  # the robot can only push down there
    config = RefineConfig(error_tolerance=False, f_max=20.0)
    r = refine(p, n, labels, idx, pull_up, np.zeros(3), config)
    assert not r.success and r.stop_reason == "infeasible" and r.status == "INFEASIBLE_WRENCH"
    assert r.residual_after.force == pytest.approx(5.0, abs=1e-6)
    assert_valid_forces(r.forces, r.normals, config)
    # a wrench beyond f_max can never be reached: never "solved" with out-of-cone forces
    rng = np.random.default_rng(13)
    for _ in range(6):
        q, m, lab, idx, w = feasible_instance(rng, "sphere", 3, config)
        r = refine(q, m, lab, idx, 50.0 * w / np.linalg.norm(w[:3]) * 20, np.zeros(3), config)
        assert not r.success and r.stop_reason != "converged" and r.status != "SUCCESS"
        assert_valid_forces(r.forces, r.normals, config)


# --- error tolerance: margins and force closure ----------------------------------------

def _box_contacts(p, labels, targets):
    out = []
    for label, t in targets:
        members = np.flatnonzero(labels == label)
        out.append(members[np.argmin(np.linalg.norm(p[members] - t, axis=1))])
    return np.array(out)


def test_error_tolerance_mode_certifies_force_closure_for_zero_wrench():
    p, n = box_cloud(3000, BOX, rng=5)
    labels = face_labels(n)
    idx = _box_contacts(p, labels, [(1, [0.05, 0.015, 0.01]), (1, [0.05, -0.015, -0.01]),
                                    (0, [-0.05, 0.012, -0.01]), (0, [-0.05, -0.012, 0.01])])
    labels = labels.copy()
    labels[idx] = [11, 12, 13, 14]  # one region each (single points: the contacts stay put)
    config = RefineConfig(error_tolerance=True, friction_margin=0.3, tolerance_eta=1.0)
    r = refine(p, n, labels, idx, np.zeros(6), np.zeros(3), config)
    assert r.success and within_tolerance(r.residual_after)
    fn = np.einsum("ij,ij->i", r.forces, r.normals)
    ft = np.linalg.norm(r.forces - fn[:, None] * r.normals, axis=1)
    assert np.all(fn >= 1.0 - 1e-9) and np.all(ft <= 0.35 * fn + 1e-9)
    assert r.wrench_margin > 0.0
    Gm = ref.grasp_matrix(r.positions, tangent_basis(r.normals), np.zeros(3))
    weights = config.weights(characteristic_length(p, np.zeros(3), config))
    rng = np.random.default_rng(14)
    for d in rng.normal(size=(25, 6)):
        small = 0.999 * r.wrench_margin * d / np.linalg.norm(weights * d)
        assert ref.achievable_lp(Gm, r.wrench_achieved + small, config.mu, config.num_edges)
        assert ref.achievable_lp(Gm, 100.0 * d, config.mu, config.num_edges)  # any wrench


def test_default_plans_every_force_inside_the_cone_of_0_8_mu():
    """The default (error-tolerance mode): a lift of a box by four face contacts returns
    forces whose angle to their normal is at most atan(0.8 mu) + 1e-6 (4.8 deg inside the
    true cone at mu 0.5) and that press by at least 0.1 N, with the wrench met; checked
    from the returned forces and normals, and the true cone alone would allow more."""
    p, n = box_cloud(3000, BOX, rng=5)
    labels = face_labels(n)
    idx = _box_contacts(p, labels, [(1, [0.05, 0.015, 0.01]), (1, [0.05, -0.015, -0.01]),
                                    (0, [-0.05, 0.012, -0.01]), (0, [-0.05, -0.012, 0.01])])
    config = RefineConfig()
    assert config.mu_opt == pytest.approx(0.8 * config.mu)
    wrench = np.array([0.0, 0.0, 6.0, 0.0, 0.0, 0.0])        # lift 6 N [N; N m]
    r = refine(p, n, labels, idx, wrench, np.zeros(3), config)
    assert r.success and within_tolerance(r.residual_after)
    achieved = np.concatenate([r.forces.sum(0), np.cross(r.positions, r.forces).sum(0)])
    assert np.allclose(achieved, wrench, atol=1e-3)
    fn = np.einsum("ij,ij->i", r.forces, r.normals)
    ft = np.linalg.norm(r.forces - fn[:, None] * r.normals, axis=1)
    assert np.all(fn >= 0.1 - 1e-9)
    assert np.all(np.arctan2(ft, fn) <= np.arctan(0.8 * config.mu) + 1e-6)


@pytest.mark.parametrize("margin", [0.0, 0.5, 0.9])
def test_friction_margin_bounds_every_force_angle(margin):
    """refine_stage's friction_margin M (the CLI's --friction-margin, a batch key, a node
    parameter) keeps every force within atan((1 - M) mu) of its normal; the same lift at
    M = 0 uses angles beyond the narrower cones (so the bound is not met by accident)."""
    from unicontact_perception.object_cloud import ObjectCloud
    from unicontact_planner.stages import refine_stage

    p, n = box_cloud(3000, BOX, rng=5)
    labels = face_labels(n)
    idx = _box_contacts(p, labels, [(1, [0.05, 0.015, 0.01]), (0, [-0.05, -0.012, 0.01])])
    cloud = ObjectCloud.create(p, n, com=np.zeros(3))
    wrench = np.array([0.0, 0.0, 6.0, 0.0, 0.0, 0.0])        # lift 6 N by two side contacts
    r = refine_stage(cloud, labels, idx, wrench, 0.5, friction_margin=margin)
    assert r.success, r.stop_reason
    fn = np.einsum("ij,ij->i", r.forces, r.normals)
    angles = np.arctan2(np.linalg.norm(r.forces - fn[:, None] * r.normals, axis=1), fn)
    assert np.all(angles <= np.arctan((1.0 - margin) * 0.5) + 1e-6)
    if margin == 0.0:   # minimum force: the lift rides the cone boundary
        assert np.max(angles) > np.arctan(0.8 * 0.5) + 1e-3


@pytest.mark.parametrize("bad", [-0.1, 0.95, float("nan"), "0.2", True])
def test_friction_margin_outside_0_to_0_9_is_invalid_input(bad):
    from unicontact_planner.refine.config import check_friction_margin

    with pytest.raises(InvalidInput, match="friction margin"):
        check_friction_margin(bad)
    if not isinstance(bad, (str, bool)):
        with pytest.raises(InvalidInput, match="friction_margin"):
            RefineConfig(friction_margin=bad)


def test_margin_is_zero_without_force_closure_and_the_lp_agrees():
    # two antipodal contacts on a sphere cannot resist torque about the line through them
    p = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, -0.05]])
    n = -p / 0.05
    config = RefineConfig(error_tolerance=True)
    sol = solve_contact_forces(p, n, np.zeros(6), np.zeros(3), config)
    assert sol.feasible and sol.wrench_margin == 0.0
    Gm = ref.grasp_matrix(p, tangent_basis(n), np.zeros(3))
    assert not ref.achievable_lp(Gm, np.array([0, 0, 0, 0, 0, 0.01]), config.mu, 8)
    assert ref.achievable_lp(Gm, np.array([0, 0, 0, 0.001, 0, 0]), config.mu, 8)


def test_margin_certifies_a_ball_around_a_nonzero_target():
    rng = np.random.default_rng(15)
    config = RefineConfig(error_tolerance=True, f_max=50.0)
    p, n, labels, idx, w = feasible_instance(rng, "sphere", 4, RefineConfig(mu=0.3, eta=1.2))
    sol = solve_contact_forces(p[idx], n[idx], w, np.zeros(3), config)
    assert sol.feasible and sol.wrench_margin > 0.0
    Gm = ref.grasp_matrix(p[idx], tangent_basis(n[idx]), np.zeros(3))
    weights = config.weights(characteristic_length(p[idx], np.zeros(3), config))
    for d in rng.normal(size=(20, 6)):
        delta = 0.999 * sol.wrench_margin * d / np.linalg.norm(weights * d)
        assert ref.achievable_lp(Gm, w + delta, config.mu, 8)


# --- pieces and contracts -----------------------------------------------------------

def test_shape_operator_of_a_sphere_is_minus_identity_over_radius():
    p, n = sphere_cloud(3000, 0.05, rng=6)
    surfaces = RegionSurfaces(p, n, octant_labels(p))
    for i in [0, 100, 2000]:
        R = tangent_basis(n[i:i + 1])[0]
        S = surfaces.shape_operator(int(octant_labels(p)[i]), i, R)
        np.testing.assert_allclose(S, -np.eye(2) / 0.05, atol=2.0)  # 20 1/m, 10 %


def test_bad_inputs_raise_invalid_input():
    p, n, labels = labelled_cloud("box", n=300)
    w, c = np.zeros(6), np.zeros(3)
    with pytest.raises(InvalidInput, match="out of range"):
        refine(p, n, labels, np.array([0, 300]), w, c)
    with pytest.raises(InvalidInput, match="non-empty"):
        refine(p, n, labels, np.array([], dtype=int), w, c)
    with pytest.raises(InvalidInput, match="wrench"):
        refine(p, n, labels, np.array([0, 1]), np.zeros(5), c)
    with pytest.raises(InvalidInput, match="one normal and one label"):
        refine(p, n, labels[:-1], np.array([0, 1]), w, c)
    bad = p.copy()
    bad[3, 0] = np.nan
    with pytest.raises(InvalidInput, match="finite"):
        refine(bad, n, labels, np.array([0, 1]), w, c)
    with pytest.raises(InvalidInput, match="f_max"):
        RefineConfig(eta=5.0, f_max=1.0)
    with pytest.raises(InvalidInput, match="s_min"):
        RefineConfig(s0=1e-5)
    with pytest.raises(InvalidInput, match="mu"):
        RefineConfig(mu=-1.0)


def test_bench_module_reports_the_contract_figures():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0)
    bench.add_arguments(parser)
    figures = bench.run(parser.parse_args(["--cases", "6", "--points", "800"]))
    assert {"p50_ms", "p95_ms", "lines", "iterations_p50", "success_rate"} <= set(figures)
    assert 0 < figures["p50_ms"] <= figures["p95_ms"] and figures["n"] == 6
    assert figures["force_error_after_mean"] <= figures["force_error_before_mean"]


# --- sub-resolution polish (two contacts need positions between cloud points) --------
def test_two_contact_lift_needs_and_gets_the_continuous_polish():
    """Two point contacts lifting a sphere: the contacts' chord must pass through the com's
    vertical to ~0.1 mm, which no pair of 2 mm spaced cloud points does. The discrete loop
    alone stops above tolerance; with the polish the wrench is met, every contact stays in
    the tangent plane of its cloud point within polish_radius, and the forces (checked by
    an independent wrench sum and cone test) produce the target."""
    p, n = sphere_cloud(2048, 0.03, rng=3)
    labels = octant_labels(p)
    i, j = int(np.argmax(p[:, 0])), int(np.argmin(p[:, 0]))
    wrench = np.array([0.0, 0.0, 4.5, 0.0, 0.0, 0.0])
    discrete = refine(p, n, labels, np.array([i, j]), wrench, np.zeros(3),
                      RefineConfig(polish_radius=0.0))
    assert not discrete.success
    config = RefineConfig()
    result = refine(p, n, labels, np.array([i, j]), wrench, np.zeros(3), config)
    assert result.success
    achieved = net_wrench(result.positions, result.forces, np.zeros(3))
    assert np.linalg.norm(achieved[:3] - wrench[:3]) < 1e-4
    assert np.linalg.norm(achieved[3:] - wrench[3:]) < 1e-5
    assert np.max(cone_violation(result.forces, result.normals, config.mu)) <= 1e-12
    base = p[result.contact_indices]
    offset = result.positions - base
    assert np.max(np.linalg.norm(offset, axis=1)) <= config.polish_radius + 1e-12
    assert np.max(np.abs(np.einsum("ij,ij->i", offset, n[result.contact_indices]))) < 1e-12


def two_plates(half: float = 0.02, spacing: float = 0.004):
    """The x = +-half faces of a cube as a grid cloud (a partial view: no other face),
    inward normals, one region per plate."""
    ticks = np.arange(-half, half + 1e-9, spacing)
    y, z = (g.ravel() for g in np.meshgrid(ticks, ticks))
    points, normals = [], []
    for side in (1.0, -1.0):
        points.append(np.column_stack([np.full_like(y, side * half), y, z]))
        normals.append(np.tile([-side, 0.0, 0.0], (len(y), 1)))
    labels = np.repeat([0, 1], len(y)).astype(np.int64)
    return np.vstack(points), np.vstack(normals), labels


def test_tangent_hull_is_where_the_cloud_is():
    """A plate corner's hull admits the moves into the plate and none off it (checked in
    world coordinates against the plate's extent); an interior point keeps any 2 mm move."""
    from unicontact_planner.refine.trust_region import _inside_hull

    p, n, labels = two_plates()
    surfaces = RegionSurfaces(p, n, labels)
    plate = np.flatnonzero(labels == 0)
    corner = plate[np.argmin(p[plate, 1] + p[plate, 2])]      # (y, z) = (-half, -half)
    centre = plate[np.argmin(np.linalg.norm(p[plate, 1:], axis=1))]
    rng = np.random.default_rng(0)
    for index in (corner, centre):
        frame = tangent_basis(n[index][None])[0]
        A, b = surfaces.tangent_hull(int(index), frame)
        for angle in rng.uniform(0, 2 * np.pi, 64):
            move = 0.002 * np.array([np.cos(angle), np.sin(angle)])
            kept = _inside_hull(move, A, b)
            world = p[index] + frame[:, :2] @ kept
            assert np.all(np.abs(world[1:]) <= 0.02 + 1e-12)       # never off the plate
            inward = frame[:, :2] @ move
            if index == centre or (inward[1] > 0 and inward[2] > 0):
                np.testing.assert_allclose(kept, move, atol=1e-12)  # inside: untouched


def test_polish_stops_at_the_edge_of_the_sampled_surface():
    """Lift by two contacts on the plates with a roll torque that needs their chord 5 mm
    beyond the plates' edge (torque_x = f * y_chord): the refinement pushes both contacts
    to the edge and the polish, which would slide them on into the air, stops there. Each
    returned contact lies on its plate (the true surface), and the residual is that of
    the best chord on the plates: an independent reference QP gives the same residual
    there and a larger one a grid step inside."""
    half, f = 0.02, 10.0
    p, n, labels = two_plates(half)
    wrench = np.array([0.0, 0.0, f, f * (half + 0.005), 0.0, 0.0])
    per_plate = int(np.sum(labels == 0))
    start = [int(np.argmin(np.linalg.norm(p[labels == k][:, 1:], axis=1))) + k * per_plate
             for k in (0, 1)]
    config = RefineConfig()
    result = refine(p, n, labels, np.array(start), wrench, np.zeros(3), config)
    assert not result.success and result.stop_reason == "step_too_small"
    assert np.allclose(np.abs(result.positions[:, 0]), half, atol=1e-12)
    assert np.max(np.abs(result.positions[:, 1:])) <= half + 1e-12   # on the plates
    assert np.allclose(result.positions[:, 1], half, atol=1e-6)      # at their edge
    weights = config.weights(characteristic_length(p, np.zeros(3), config))

    def reference(positions):
        Gm = ref.grasp_matrix(positions, tangent_basis(result.normals), np.zeros(3))
        return ref.residual_qp(Gm, wrench, weights, config.mu, 8, config.eta, config.f_max)[0]

    assert result.residual_after.weighted == pytest.approx(reference(result.positions), abs=1e-6)
    inside = result.positions - [0.0, 0.004, 0.0]
    assert reference(inside) > result.residual_after.weighted + 1e-3


def creased_plates(half: float = 0.02, spacing: float = 0.004, flap: float = 0.012,
                   bend: float = np.radians(30.0)):
    """two_plates, each continued past y = half by a flap bent `bend` [rad] towards the
    object (a crease, like a low-poly mesh's facet edge between cloud samples). Returns
    the cloud, labels (the flat plates 0 and 1, the flaps 2 and 3) and the true inward
    normal of the surface at a point (plate or flap by its y)."""
    p, n, labels = two_plates(half, spacing)
    t = np.arange(spacing, flap + 1e-9, spacing)
    zs = np.arange(-half, half + 1e-9, spacing)
    points, normals, flap_labels = [p], [n], [labels]
    for k, side in enumerate((1.0, -1.0)):
        tt, zz = (g.ravel() for g in np.meshgrid(t, zs))
        points.append(np.column_stack([side * (half - tt * np.sin(bend)),
                                       half + tt * np.cos(bend), zz]))
        normals.append(np.tile([-side * np.cos(bend), -np.sin(bend), 0.0], (len(tt), 1)))
        flap_labels.append(np.full(len(tt), 2 + k))

    def true_normal(x: np.ndarray) -> np.ndarray:
        side = np.sign(x[0])
        if x[1] <= half + 1e-12:
            return np.array([-side, 0.0, 0.0])
        return np.array([-side * np.cos(bend), -np.sin(bend), 0.0])

    return np.vstack(points), np.vstack(normals), np.concatenate(flap_labels), true_normal


def test_polish_does_not_slide_across_a_crease():
    """Issue #22: the roll torque of test_polish_stops_at_the_edge_of_the_sampled_surface
    wants the two contacts' chord 5 mm past the plates' edge, where the surface now bends
    by 30 deg (sampled every 4 mm: the crease lies between samples, as a facet edge does).
    Held to their plates (regions), the contacts may still slide continuously in the
    polish; a contact that slid past the crease keeping the plate's normal would have its
    force judged against the flap's normal. The contacts stop at the crease; every
    returned normal is the true normal at the returned position, within the polish
    tolerance, and every force lies inside the true cone there (an independent test)."""
    from unicontact_planner.refine.trust_region import polish_normal_tolerance

    half, f = 0.02, 10.0
    p, n, labels, true_normal = creased_plates(half)
    wrench = np.array([0.0, 0.0, f, f * (half + 0.005), 0.0, 0.0])
    start = [int(np.flatnonzero(labels == k)[np.argmin(np.linalg.norm(
        p[labels == k][:, 1:], axis=1))]) for k in (0, 1)]
    config = RefineConfig()
    result = refine(p, n, labels, np.array(start), wrench, np.zeros(3), config)
    assert np.allclose(result.positions[:, 1], half, atol=1e-6)   # stopped at the crease
    truth = np.array([true_normal(x) for x in result.positions])
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", truth, result.normals), -1, 1)))
    assert np.all(angle <= np.degrees(polish_normal_tolerance(config)) + 1e-9), angle
    assert np.max(cone_violation(result.forces, truth, config.mu)) <= 1e-9


def test_polish_turns_the_normal_on_a_curved_surface():
    """On a sphere (exact normals) the polish slides contacts off their cloud points and
    returns the normal the sphere has there (to 5 % of the turn), not the one of the point
    it slid from."""
    p, n = sphere_cloud(2048, 0.03, rng=3)
    labels = octant_labels(p)
    i, j = int(np.argmax(p[:, 0])), int(np.argmin(p[:, 0]))
    wrench = np.array([0.0, 0.0, 4.5, 0.0, 0.0, 0.0])
    result = refine(p, n, labels, np.array([i, j]), wrench, np.zeros(3), RefineConfig())
    assert result.success
    slid = np.linalg.norm(result.positions - p[result.contact_indices], axis=1)
    assert slid.max() > 2e-4                          # the polish moved them
    truth = -result.positions / np.linalg.norm(result.positions, axis=1, keepdims=True)
    held = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", truth, n[result.contact_indices]),
                                        -1, 1)))
    error = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", truth, result.normals), -1, 1)))
    assert np.all(error <= 0.05 * np.maximum(held, 1.0)), (error, held)


def test_normal_noise_is_the_scatter_not_the_curvature():
    """RegionSurfaces.normal_noise: ~0 for exact normals on a sphere (curved: its shape
    operators explain the neighbours), and of the order of the scatter when each normal
    is tilted at random by 4 deg (the median angle between two such normals is ~5.6 deg:
    sqrt(2) x 4; the estimate compares a noisy normal with a model fitted to noisy ones)."""
    p, n = sphere_cloud(2048, 0.03, rng=3)
    labels = octant_labels(p)
    assert np.degrees(RegionSurfaces(p, n, labels).normal_noise()) < 0.1
    rng = np.random.default_rng(0)
    tilt = rng.normal(size=n.shape)
    tilt -= np.einsum("ij,ij->i", tilt, n)[:, None] * n
    tilt /= np.linalg.norm(tilt, axis=1, keepdims=True)
    noisy = np.cos(np.radians(4.0)) * n + np.sin(np.radians(4.0)) * tilt
    noise = np.degrees(RegionSurfaces(p, noisy, labels).normal_noise())
    assert 3.0 < noise < 8.0, noise


# --- normal uncertainty (refine step 7) ---------------------------------------------------

def _noisy_box_with_estimated_normals(rng, half=(0.03, 0.02, 0.04), n=2000, noise=0.001):
    """Area-uniform samples of a box surface, 1 mm position noise, normals estimated as a
    sensor pipeline does (PCA over 30 neighbours); with the true face normals."""
    from unicontact_perception.object_cloud import estimate_inward_normals

    half = np.asarray(half)
    areas = 4 * np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    axes = rng.choice(3, size=n, p=areas / areas.sum())
    signs = rng.choice([-1.0, 1.0], size=n)
    points = rng.uniform(-half, half, size=(n, 3))
    points[np.arange(n), axes] = signs * half[axes]
    true = np.zeros((n, 3))
    true[np.arange(n), axes] = -signs
    noisy = points + rng.normal(scale=noise, size=points.shape)
    return noisy, estimate_inward_normals(noisy, knn=30), true


def test_normal_uncertainty_flags_blurred_box_edges_and_spares_a_noisy_sphere():
    """RegionSurfaces.normal_uncertainty against the true normals: on a noisy box whose
    normals were estimated (blurred across its edges), most points whose estimate is more
    than 25 deg off get at least 5 deg, few good points do; on a noisy sphere's estimated
    normals (curved everywhere, no edge) almost none does; exact normals have none."""
    rng = np.random.default_rng(3)
    points, estimated, true = _noisy_box_with_estimated_normals(rng)
    error = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", estimated, true), -1, 1)))
    u = np.degrees(RegionSurfaces(points, estimated, np.zeros(len(points), int))
                   .normal_uncertainty())
    assert (error > 25).sum() > 100          # the blur is real
    assert np.mean(u[error > 25] >= 5) > 0.7
    assert np.mean(u[error < 5] >= 5) < 0.06

    from unicontact_perception.object_cloud import estimate_inward_normals
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sphere = 0.03 * d + rng.normal(scale=0.001, size=d.shape)
    u = RegionSurfaces(sphere, estimate_inward_normals(sphere, knn=30),
                       np.zeros(len(sphere), int)).normal_uncertainty()
    assert np.mean(np.degrees(u) >= 5) < 0.01

    p, n, labels = labelled_cloud("box")      # a faceted solid's exact normals
    u = RegionSurfaces(p, n, labels).normal_uncertainty()
    near_edge = box_edge_distance(p) < EDGE_CLEARANCE
    assert near_edge.sum() >= 5                # the crease rule is exercised
    np.testing.assert_allclose(u[near_edge], np.pi / 2, atol=1e-9)   # either face's normal
    # beyond the clearance (and 1 um of rounding) none
    assert np.all(u[box_edge_distance(p) > EDGE_CLEARANCE + 1e-6] == 0.0)
    # a smooth solid's exact normals (its uneven sampling alone gives up to 0.8 deg)
    p, n = sphere_cloud(2048, 0.03, rng=3)
    assert np.all(RegionSurfaces(p, n, octant_labels(p)).normal_uncertainty() == 0.0)


def test_per_contact_cones_bound_each_force():
    """ContactForceSolver(cone_mu=...): each force inside its own cone (circular test),
    the wrench still met where feasible; cone_mu = mu_opt everywhere is the default."""
    from unicontact_planner.refine.force_qp import ContactForceSolver

    config = RefineConfig()
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])
    p = -0.03 * n
    frames = tangent_basis(n)
    from unicontact_perception.wrench import wrench_basis
    G = wrench_basis(p, n, np.zeros(3), frames=frames)
    w = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    weights = config.weights(characteristic_length(p, np.zeros(3), config))
    default = ContactForceSolver(3, config).solve(G, frames, w, weights)
    same = ContactForceSolver(3, config, cone_mu=[config.mu_opt] * 3).solve(G, frames, w, weights)
    np.testing.assert_allclose(same.forces, default.forces, atol=1e-9)
    cone_mu = np.array([0.1, 0.0, config.mu_opt])
    narrowed = ContactForceSolver(3, config, cone_mu=cone_mu).solve(G, frames, w, weights)
    assert narrowed.feasible
    local = narrowed.forces_local
    assert np.all(np.linalg.norm(local[:, :2], axis=1) <= cone_mu * local[:, 2] + 1e-9)
    achieved = net_wrench(p, narrowed.forces, np.zeros(3))
    assert np.linalg.norm(achieved - w) < 1e-4
    with pytest.raises(InvalidInput):
        ContactForceSolver(3, config, cone_mu=[0.1, -0.1, 0.2])


def test_forces_stay_in_the_true_cone_when_one_normal_is_off(monkeypatch):
    """Two plates pinched for a lift whose torque puts 4/5 of the weight on contact i;
    normals scattered 2 deg (an estimate), and the
    normal of one contact point tilted 20 deg upward, against all its neighbours (a bad
    estimate). Planned in that normal's cone, the lifting force leans ~42 deg from the
    true plate normal (outside its 26.6 deg cone: the control below). With the
    uncertainty, that contact's cone shrinks by its excess disagreement and every force
    stays within atan(mu) of the true normals."""
    points, true, labels = two_plates(spacing=0.002)
    rng = np.random.default_rng(4)
    tilt = rng.normal(size=true.shape)
    tilt -= np.einsum("ij,ij->i", tilt, true)[:, None] * true
    tilt /= np.linalg.norm(tilt, axis=1, keepdims=True)
    normals = np.cos(np.radians(2.0)) * true + np.sin(np.radians(2.0)) * tilt
    left = np.flatnonzero(labels == 0)
    i = int(left[np.argmin(np.linalg.norm(points[left, 1:], axis=1))])
    j = int(np.flatnonzero(labels == 1)[np.argmin(np.linalg.norm(points[labels == 1, 1:], axis=1))])
    a = np.radians(20.0)
    normals[i] = np.cos(a) * true[i] + np.sin(a) * np.array([0.0, 0.0, 1.0])
    # tau_y = -x_i f_iz - x_j f_jz with x = +-0.02 m, f_iz = 1.2 N, f_jz = 0.3 N
    wrench = np.array([0.0, 0.0, 1.5, 0.0, -0.02 * (1.2 - 0.3), 0.0])
    config = RefineConfig(polish_radius=0.0)

    def plan(surfaces):
        return refine(points, normals, labels, np.array([i, j]), wrench, np.zeros(3), config,
                      surfaces=surfaces)

    def angles_to_true(result):
        f = result.forces / np.linalg.norm(result.forces, axis=1, keepdims=True)
        cos = np.einsum("ij,ij->i", f, true[result.contact_indices])
        return np.degrees(np.arccos(np.clip(cos, -1, 1)))

    surfaces = RegionSurfaces(points, normals, labels)
    assert np.degrees(surfaces.normal_uncertainty()[i]) > 15
    result = plan(surfaces)
    assert result.success and list(result.contact_indices) == [i, j]
    assert within_tolerance(result.residual_after)
    assert np.max(angles_to_true(result)) <= np.degrees(np.arctan(config.mu))
    assert np.max(cone_violation(result.forces, result.normals, config.mu)) <= 1e-12

    blind = RegionSurfaces(points, normals, labels)
    monkeypatch.setattr(blind, "normal_uncertainty", lambda: np.zeros(len(points)))
    control = plan(blind)
    assert control.success
    assert np.max(angles_to_true(control)) > np.degrees(np.arctan(config.mu)) + 5


def test_a_contact_whose_normal_may_be_off_by_the_whole_cone_is_refused(monkeypatch):
    """Step 7 at its limit, on the two plates (exact normals), pushed along contact i's
    normal (forces along the normals would do): a contact whose normal uncertainty u
    leaves nothing of its planning cone (u >= atan(mu_opt)) cannot press along its normal
    either (the true normal may be u away): the refinement stops "normal_uncertain". Just
    below the limit it converges, the force at that contact within atan(mu_opt) - u of
    its normal."""
    points, normals, labels = two_plates(spacing=0.002)
    left = np.flatnonzero(labels == 0)
    i = int(left[np.argmin(np.linalg.norm(points[left, 1:], axis=1))])
    right = np.flatnonzero(labels == 1)
    j = int(right[np.argmin(np.linalg.norm(points[right, 1:], axis=1))])
    wrench = 1.5 * np.concatenate([normals[i], np.zeros(3)])
    config = RefineConfig(polish_radius=0.0)
    limit = float(np.arctan(config.mu_opt))

    def plan(u_i):
        surfaces = RegionSurfaces(points, normals, labels)
        u = np.zeros(len(points))
        u[i] = u_i
        monkeypatch.setattr(surfaces, "normal_uncertainty", lambda: u)
        return refine(points, normals, labels, np.array([i, j]), wrench, np.zeros(3), config,
                      surfaces=surfaces)

    refused = plan(limit + 1e-3)
    assert not refused.success and refused.stop_reason == "normal_uncertain"
    margin = np.radians(3.0)
    kept = plan(limit - margin)
    assert kept.success and list(kept.contact_indices) == [i, j]
    f = kept.forces[0] / np.linalg.norm(kept.forces[0])
    angle = float(np.arccos(np.clip(f @ kept.normals[0], -1.0, 1.0)))
    assert angle <= margin + 1e-6
    assert within_tolerance(kept.residual_after)


def test_minimum_force_is_kept_when_its_residual_ties_to_solver_precision():
    """The minimum-force QP holds the residual QP's achieved wrench as equalities, so the
    two residuals tie to solver precision; the decision must not hang on the last bit."""
    from unicontact_planner.refine.force_qp import WrenchResidual, keeps_minimum_force

    config = RefineConfig()
    residual = WrenchResidual(force=0.0, torque=5e-6, weighted=1.7e-4)
    for worse_by in (-1e-15, 0.0, 1e-16, 1e-12):
        tied = WrenchResidual(force=0.0, torque=5e-6, weighted=1.7e-4 + worse_by)
        assert keeps_minimum_force(residual, tied, config), worse_by
    assert not keeps_minimum_force(residual, WrenchResidual(0.0, 5e-6, 1.7e-4 + 1e-6), config)
    assert not keeps_minimum_force(residual, WrenchResidual(0.0, 2e-5, 1.7e-4), config)


def test_two_contact_push_with_a_residual_returns_the_minimum_forces():
    """A pinch cannot make torque about its own chord: with a small such torque in the
    target (within tolerance) the residual is non-zero, and the forces returned must be the
    minimum-norm ones for the achieved wrench (cvxpy reference), in every orientation (the
    old exact tie-break kept them in about half of these, by the last bits)."""
    from scipy.spatial.transform import Rotation
    from unicontact_perception.wrench import wrench_basis
    from unicontact_planner.refine.force_qp import ContactForceSolver

    config = RefineConfig()
    rng = np.random.default_rng(4)
    com = np.zeros(3)
    for case in range(20):
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        half = rng.uniform(0.02, 0.05)
        p = np.array([[-half, 0.0, 0.0], [half, 0.0, 0.0]]) @ R.T
        n = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]) @ R.T
        angle = rng.uniform(0, 2 * np.pi)
        push = rng.uniform(0.5, 4.0) * np.array([0.0, np.cos(angle), np.sin(angle)]) @ R.T
        chord_torque = np.array([rng.uniform(2e-6, 8e-6), 0.0, 0.0]) @ R.T
        w = np.concatenate([push, chord_torque])
        frames = tangent_basis(n)
        G = wrench_basis(p, n, com, frames=frames)
        weights = config.weights(characteristic_length(p, com, config))
        ours = ContactForceSolver(2, config).solve(G, frames, w, weights)
        assert ours.feasible and ours.residual.weighted > 1e-7, case
        assert ours.minimal, case
        Gm = ref.grasp_matrix(p, frames, com)
        _, f_ref = ref.min_force_qp(Gm, ours.wrench_achieved, config.mu_opt, config.num_edges,
                                    config.eta_opt, config.f_max)
        np.testing.assert_allclose(ours.forces_local.ravel(), f_ref, atol=1e-6, err_msg=case)


def _area_uniform_samples(vertices: np.ndarray, triangles: np.ndarray, n: int,
                          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform samples of a triangle mesh [m] and their faces' outward normals."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face = rng.choice(len(triangles), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    points = ((1 - s)[:, None] * a[face] + (s * (1 - r2))[:, None] * b[face]
              + (s * r2)[:, None] * c[face])
    return points, cross[face] / np.linalg.norm(cross[face], axis=1, keepdims=True)


def test_normals_estimated_from_exact_samples_carry_the_facets_they_cannot_see():
    """A low-poly torus (Open3D's 40 x 20 facets, `bench meshes`' own), 2048 exact samples
    (about a facet apart), normals estimated from the points: the smooth estimate is up to
    half a facet's turn off the facet's normal, often more than the friction margin's
    room (atan 0.5 - atan 0.4). With exact_points, the uncertainty covers that excess at
    nearly every such point; without it (noisy points, where the term would only count
    the noise), almost none."""
    import open3d as o3d

    from unicontact_perception.object_cloud import estimate_inward_normals

    torus = o3d.geometry.TriangleMesh.create_torus(0.045, 0.015, 40, 20)
    torus.orient_triangles()
    torus.compute_triangle_normals()
    vertices, triangles = np.asarray(torus.vertices), np.asarray(torus.triangles)
    points, outward = _area_uniform_samples(vertices, triangles, 2048, np.random.default_rng(0))
    estimated = estimate_inward_normals(points, knn=30)
    error = np.arccos(np.clip(np.einsum("ij,ij->i", estimated, -outward), -1, 1))
    room = np.arctan(0.5) - np.arctan(0.4)
    beyond = error > room
    assert beyond.mean() > 0.3                      # the facets are real
    labels = np.zeros(len(points), int)
    u = RegionSurfaces(points, estimated, labels, normals_estimated=True,
                       exact_points=True).normal_uncertainty()
    assert np.mean(u[beyond] >= error[beyond] - room) > 0.9
    assert np.mean(u < np.arctan(0.4)) > 0.9        # most points keep a cone
    blind = RegionSurfaces(points, estimated, labels, normals_estimated=True).normal_uncertainty()
    assert np.mean(blind[beyond] >= error[beyond] - room) < 0.1


def test_contacts_outside_their_narrowed_cones_move_to_where_the_forces_fit():
    """A pinch lifting a 3 cm ball with both contacts 18 deg above its equator: the squeeze
    needs a friction ratio above tan 18 deg, inside the planning cone (mu_opt 0.4,
    21.8 deg, linearized) but not inside the cones narrowed by the normals' doubt (taken
    as estimated from exact samples: ~5 deg between neighbours). The forces at those contacts cannot
    reach the lift in the narrowed cones, so the refinement runs again in them and moves
    the contacts down until they can; every force ends inside its final point's narrowed
    cone."""
    from unicontact_planner.refine.force_qp import ContactForceSolver
    from unicontact_planner.refine.trust_region import uncertain_cone_mu
    from unicontact_perception.wrench import tangent_basis, wrench_basis

    radius, tilt = 0.03, np.radians(18.0)
    # symmetric under a half turn about z, so the pair's lift has no torque to meet
    half, half_normals = sphere_cloud(1024, radius, rng=3)
    turn = np.array([-1.0, -1.0, 1.0])
    points, normals = np.vstack([half, half * turn]), np.vstack([half_normals, half_normals * turn])
    labels = (points[:, 0] < 0).astype(int)
    surfaces = RegionSurfaces(points, normals, labels, normals_estimated=True,
                              exact_points=True)
    first = int(np.argmin(np.linalg.norm(
        half - radius * np.array([np.cos(tilt), 0.0, np.sin(tilt)]), axis=1)))
    start = np.array([first, first + len(half)])
    wrench = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    config = RefineConfig(polish_radius=0.0)
    weights = config.weights(characteristic_length(points, np.zeros(3), config))
    u = surfaces.normal_uncertainty()
    assert np.all(np.degrees(u[start]) > 3.0)

    def reaches(indices, cone_mu):
        frames = tangent_basis(normals[indices])
        G = wrench_basis(points[indices], normals[indices], np.zeros(3), frames=frames)
        return ContactForceSolver(2, config, cone_mu=cone_mu).solve(
            G, frames, wrench, weights).feasible

    assert reaches(start, None)                                        # the planning cones
    assert not reaches(start, uncertain_cone_mu(u[start], config))     # the narrowed ones
    result = refine(points, normals, labels, start, wrench, np.zeros(3), config,
                    surfaces=surfaces)
    assert result.success, result.stop_reason
    assert within_tolerance(result.residual_after)
    assert not np.array_equal(result.contact_indices, start)
    final = result.contact_indices
    local = np.einsum("kji,kj->ki", tangent_basis(normals[final]), result.forces)
    angle = np.arctan2(np.linalg.norm(local[:, :2], axis=1), local[:, 2])
    assert np.all(angle <= np.arctan(config.mu_opt) - u[final] + 1e-6)
