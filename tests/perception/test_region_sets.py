"""Region-set feasibility (paper eq. 1) against independent scipy linprog formulations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from helpers.clouds import object_cloud, sphere_cloud
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.region_sets import (RegionSet, RegionSetConfig, cone_contains,
                                               decide_region_sets, enumerate_region_sets)
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_perception.wrench import tangent_basis


def generators(cloud: ObjectCloud, ids: np.ndarray, mu: float, k_f: int) -> np.ndarray:
    """Unscaled edge wrenches [len(ids) * k_f, 6] built here from the definition:
    edge j of point i is R_i (mu cos θ_j, mu sin θ_j, 1), wrench [f; (p - com) x f]."""
    R = tangent_basis(cloud.normals[ids])
    theta = 2 * np.pi * np.arange(k_f) / k_f
    local = np.stack([mu * np.cos(theta), mu * np.sin(theta), np.ones(k_f)], axis=1)
    out = []
    for Ri, p in zip(R, cloud.points[ids]):
        f = local @ Ri.T
        out.append(np.hstack([f, np.cross(p - cloud.com, f)]))
    return np.vstack(out)


def lp_contains(G: np.ndarray, w: np.ndarray) -> bool:
    """w ∈ cone(rows of G)?  Feasibility LP: G^T a = w, a >= 0."""
    res = linprog(np.zeros(G.shape[0]), A_eq=G.T, b_eq=w, bounds=(0, None), method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


def lp_force_closure(G: np.ndarray) -> bool:
    """cone(G) = R^6 iff every ±e_k is in the cone."""
    return all(lp_contains(G, s * e) for e in np.eye(6) for s in (1.0, -1.0))


def lp_equilibrium(G: np.ndarray) -> bool:
    """Some a >= 0 with sum a = 1 and G^T a = 0."""
    A = np.vstack([G.T, np.ones((1, G.shape[0]))])
    b = np.zeros(7)
    b[6] = 1.0
    res = linprog(np.zeros(G.shape[0]), A_eq=A, b_eq=b, bounds=(0, None), method="highs")
    return res.status == 0


def set_generators(cloud, decisions, regions_tuple, mu, k_f):
    ids = np.concatenate([decisions.samples[r] for r in sorted(set(regions_tuple))])
    return generators(cloud, ids, mu, k_f)


def test_agrees_with_linprog_on_random_cases():
    rng = np.random.default_rng(7)
    shapes = ["sphere", "box", "cylinder", "superquadric"]
    agree, feasible_count, total, solves, subsets = 0, 0, 0, 0, 0
    for case in range(14):
        cloud = object_cloud(shapes[case % 4], 96, rng=case)
        regions = segment(cloud, SegmentationConfig(num_regions=5, seed=case))
        mu = float(rng.uniform(0.2, 0.8))
        K = (3, 2, 1, 3, 2, 3)[case % 6]
        cfg = RegionSetConfig(num_contacts=K, mu=mu, num_edges=6, points_per_region=4)
        if case % 2 == 0:  # a wrench some sets can make: positive mix of one region's edges
            probe = decide_region_sets(cloud, regions, np.ones(6), cfg)
            pick = rng.choice(5, size=1)
            G = set_generators(cloud, probe, tuple(pick), mu, 6)
            w = rng.uniform(0.0, 1.0, G.shape[0]) @ G
        else:
            w = rng.normal(size=6) * np.array([5, 5, 5, 1.0, 1.0, 1.0])
        d = decide_region_sets(cloud, regions, w, cfg)
        solves, subsets = solves + d.nnls_calls, subsets + d.num_subsets
        for row, ok in zip(d.sets, d.feasible):
            expected = lp_contains(set_generators(cloud, d, tuple(row), mu, 6), w)
            agree += expected == bool(ok)
            feasible_count += expected
            total += 1
    assert total >= 200
    assert 0.3 * total <= feasible_count <= 0.7 * total  # both classes well represented
    assert agree == total
    assert solves < 0.8 * subsets  # the certificate screening decided part of them


@pytest.mark.parametrize("rule, reference", [("force_closure", lp_force_closure),
                                             ("equilibrium", lp_equilibrium)])
def test_zero_wrench_rules_agree_with_linprog(rule, reference):
    outcomes = []
    for case in range(3):
        cloud = object_cloud(["sphere", "box", "superquadric"][case], 80, rng=case)
        regions = segment(cloud, SegmentationConfig(num_regions=4, seed=case))
        cfg = RegionSetConfig(num_contacts=2, points_per_region=3, num_edges=6,
                              zero_wrench=rule)
        d = decide_region_sets(cloud, regions, np.zeros(6), cfg)
        for row, ok in zip(d.sets, d.feasible):
            expected = reference(set_generators(cloud, d, tuple(row), cfg.mu, 6))
            assert bool(ok) == expected, (case, row)
            outcomes.append(expected)
    assert any(outcomes) and not all(outcomes)


def single_point_cloud(p, n) -> tuple[ObjectCloud, object]:
    cloud = ObjectCloud.create(np.array([p], float), np.array([n], float), com=np.zeros(3))
    return cloud, segment(cloud, SegmentationConfig(num_regions=1))


def test_one_contact_pushes_but_cannot_pull():
    cloud, regions = single_point_cloud((0, 0, 0.05), (0, 0, -1))  # top of a sphere
    cfg = RegionSetConfig(num_contacts=1)
    push = decide_region_sets(cloud, regions, np.array([0, 0, -2.0, 0, 0, 0]), cfg)
    pull = decide_region_sets(cloud, regions, np.array([0, 0, 2.0, 0, 0, 0]), cfg)
    assert push.feasible.tolist() == [True] and pull.feasible.tolist() == [False]
    # Inside the friction cone (tangential 0.4 of normal 1, mu 0.5): still feasible.
    f = np.array([0.4 * np.cos(0.3), 0.4 * np.sin(0.3), -1.0])
    w = np.hstack([f, np.cross([0, 0, 0.05], f)])
    assert decide_region_sets(cloud, regions, w, cfg).feasible[0]
    f_out = np.array([0.7, 0.0, -1.0])  # outside mu = 0.5
    w_out = np.hstack([f_out, np.cross([0, 0, 0.05], f_out)])
    assert not decide_region_sets(cloud, regions, w_out, cfg).feasible[0]


def test_point_contact_cannot_twist_about_its_normal():
    cloud, regions = single_point_cloud((0, 0, 0.05), (0, 0, -1))
    for K in (1, 2, 3):  # the same point repeated adds nothing
        d = decide_region_sets(cloud, regions, np.array([0, 0, 0, 0, 0, 1.0]),
                               RegionSetConfig(num_contacts=K))
        assert not d.feasible.any()


def test_two_opposed_sphere_contacts_balance_with_positive_normal_forces():
    r = 0.05
    points = np.array([[0, 0, r], [0, 0, -r]])
    normals = -points / r
    cloud = ObjectCloud.create(points, normals, com=np.zeros(3))
    regions = segment(cloud, SegmentationConfig(num_regions=2))
    cfg = RegionSetConfig(num_contacts=2, zero_wrench="equilibrium")
    d = decide_region_sets(cloud, regions, np.zeros(6), cfg)
    opposed = [i for i, s in enumerate(d.sets) if tuple(s) == (0, 1)][0]
    assert d.feasible[opposed] and not d.feasible[[i != opposed for i in range(3)]].any()
    # The squeeze itself, independently: unit normal-force total, zero net wrench.
    G = generators(cloud, np.array([0, 1]), cfg.mu, cfg.num_edges)
    A = np.vstack([G.T, np.ones((1, G.shape[0]))])
    res = linprog(np.zeros(G.shape[0]), A_eq=A, b_eq=np.r_[np.zeros(6), 1.0],
                  bounds=(0, None), method="highs")
    a = res.x.reshape(2, cfg.num_edges)
    assert np.all(a.sum(axis=1) > 0.1)  # both normal forces positive
    np.testing.assert_allclose(G.T @ res.x, 0, atol=1e-9)
    # Point contacts cannot resist a twist about the line joining them: not force closure.
    closure = decide_region_sets(cloud, regions, np.zeros(6),
                                 RegionSetConfig(num_contacts=2, zero_wrench="force_closure"))
    assert not closure.feasible.any()


def test_three_spread_patches_reach_force_closure():
    cloud = object_cloud("sphere", 400, rng=3)
    regions = segment(cloud, SegmentationConfig(num_regions=6, seed=0))
    d = decide_region_sets(cloud, regions, np.zeros(6), RegionSetConfig(num_contacts=3))
    singles = [i for i, s in enumerate(d.sets) if len(set(s)) == 1]
    assert not d.feasible[singles].any()  # one patch only pushes
    assert d.feasible.sum() > 0
    best = d.order[0]
    G = set_generators(cloud, d, tuple(d.sets[best]), 0.5, 8)
    assert lp_force_closure(G)


def test_monotone_ranked_and_margin_bounds_exact_capacity():
    cloud = object_cloud("box", 512, rng=1, size=(0.2, 0.1, 0.15))
    regions = segment(cloud, SegmentationConfig(num_regions=8, seed=1))
    w = np.array([0.0, 0.0, 9.81, 0.1, 0.0, 0.0])
    cfg = RegionSetConfig(num_contacts=3, points_per_region=6)
    d = decide_region_sets(cloud, regions, w, cfg)
    decided = {frozenset(s.tolist()): bool(f) for s, f in zip(d.sets, d.feasible)}
    for subset, ok in decided.items():  # more regions never lose feasibility
        if ok:
            assert all(decided[sup] for sup in decided if subset <= sup)
    feas = d.feasible[d.order]
    assert np.all(feas[:feas.sum()]) and not np.any(feas[feas.sum():])
    assert np.all(np.diff(d.margin[d.order][:feas.sum()]) <= 0)
    assert np.all(d.margin[d.feasible] > 0) and np.all(d.margin[~d.feasible] == 0)
    # margin >= exact capacity 1 / min{sum a : G^T a = ŵ, a >= 0} in the scaled space.
    L = cloud.radius
    scale = np.r_[np.ones(3), np.full(3, 1 / L)]
    w_hat = w * scale / np.linalg.norm(w * scale)
    for i in d.order[:10]:
        G = set_generators(cloud, d, tuple(d.sets[i]), cfg.mu, cfg.num_edges) * scale
        res = linprog(np.ones(G.shape[0]), A_eq=G.T, b_eq=w_hat, bounds=(0, None),
                      method="highs")
        assert d.margin[i] >= 1.0 / res.fun - 1e-9


def test_enumerate_top_n_counts_and_overrides():
    cloud = object_cloud("cylinder", 300, rng=2)
    regions = segment(cloud, SegmentationConfig(num_regions=6))
    w = np.array([0, 0, 5.0, 0, 0, 0])
    top = enumerate_region_sets(cloud, regions, w, K=2, mu=0.4, num_edges=6, top_n=5)
    assert len(top) == 5 and all(isinstance(s, RegionSet) and len(s.regions) == 2 for s in top)
    full = decide_region_sets(cloud, regions, w,
                              RegionSetConfig(num_contacts=2, mu=0.4, num_edges=6))
    assert len(full.sets) == len(list(itertools.combinations_with_replacement(range(6), 2)))
    assert [s.regions for s in top] == [tuple(full.sets[i]) for i in full.order[:5]]
    again = enumerate_region_sets(cloud, regions, w, K=2, mu=0.4, num_edges=6, top_n=5)
    assert again == top  # deterministic


def test_cone_contains_single_decision():
    G = np.array([[1.0, 0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0, 0]])
    ok, x, res = cone_contains(G, np.array([2.0, 3.0, 0, 0, 0, 0]))
    assert ok and res < 1e-12
    np.testing.assert_allclose(x, [2.0, 3.0])
    assert not cone_contains(G, np.array([-1.0, 0, 0, 0, 0, 0]))[0]


def test_bad_inputs_raise_typed_errors():
    cloud = object_cloud("sphere", 64, rng=0)
    regions = segment(cloud, SegmentationConfig(num_regions=4))
    w = np.array([0, 0, 1.0, 0, 0, 0])
    for K in (0, -1, 1.5):
        with pytest.raises(InvalidInput, match="K"):
            decide_region_sets(cloud, regions, w, RegionSetConfig(num_contacts=K))
    with pytest.raises(InvalidInput, match="wrench"):
        decide_region_sets(cloud, regions, np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(InvalidInput, match="wrench"):
        decide_region_sets(cloud, regions, np.zeros(3))
    with pytest.raises(InvalidInput, match="zero_wrench"):
        decide_region_sets(cloud, regions, w, RegionSetConfig(zero_wrench="maybe"))
    other = object_cloud("sphere", 65, rng=1)
    with pytest.raises(InvalidInput, match="regions"):
        decide_region_sets(other, regions, w)
    with pytest.raises(InvalidInput, match="max_sets"):
        decide_region_sets(cloud, regions, w, RegionSetConfig(num_contacts=3, max_sets=10))
    with pytest.raises(InvalidInput, match="fewer than"):
        segment(cloud, SegmentationConfig(num_regions=65))
    p, _ = sphere_cloud(4, rng=0)
    with pytest.raises(InvalidInput, match="zero"):
        ObjectCloud.create(p, np.zeros((4, 3)))
