"""NetworkInitializer with the bundled weights: the pipeline's contract (the i-th index in
region region_set[i]), with or without a robot, through make_initializer."""

import numpy as np
import pytest

import helpers.reference_solvers as ref

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_perception.shapes import box_cloud
from unicontact_perception.wrench import tangent_basis
from unicontact_planner.proposals.initializers import make_initializer
from unicontact_planner.proposals.network import NetworkInitializer
from unicontact_planner.refine.config import RefineConfig, characteristic_length
from unicontact_planner.stages import feasible_region_sets
from unicontact_planner.robots import load_robot


@pytest.fixture(scope="module")
def scene():
    pts, nrm = box_cloud(2048, size=(0.08, 0.06, 0.05), rng=np.random.default_rng(0))
    cloud = ObjectCloud.create(pts, nrm, frame="object", com=np.zeros(3))
    return cloud, segment(cloud, SegmentationConfig(num_regions=16))


@pytest.mark.parametrize("robot", [None, "m_allegro", "panda_hand"])
def test_proposals_lie_in_their_regions(scene, robot):
    cloud, regions = scene
    init = NetworkInitializer(load_robot(robot) if robot else None)
    wrench = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    for region_set in [(0, 5, 9), (3, 3), (15, 2, 7)]:
        props = init.propose(cloud, regions, region_set, wrench, 3, np.random.default_rng(1))
        assert 1 <= len(props) <= 3
        for p in props:
            assert p.shape == (len(region_set),) and p.dtype == np.int64
            assert [int(regions.labels[i]) for i in p] == list(region_set)
            assert len(set(p.tolist())) == len(p)
        # deterministic for a given rng seed
        again = init.propose(cloud, regions, region_set, wrench, 3, np.random.default_rng(1))
        assert all(np.array_equal(a, b) for a, b in zip(props, again))


def test_make_initializer_and_bad_input(scene):
    cloud, regions = scene
    init = make_initializer("network")
    props = init.propose(cloud, regions, (1, 2, 3), np.ones(6), 2, np.random.default_rng(0))
    assert [int(regions.labels[i]) for i in props[0]] == [1, 2, 3]
    with pytest.raises(InvalidInput):
        init.propose(cloud, regions, (1, 99), np.ones(6), 2, np.random.default_rng(0))
    with pytest.raises(InvalidInput):
        init.propose(cloud, regions, (1, 2), np.full(6, np.nan), 2, np.random.default_rng(0))


def _reference_residual(cloud, idx, wrench, config):
    """(weighted residual, within tolerance) of the best edge-cone forces (cvxpy)."""
    p, n = cloud.points[idx], cloud.normals[idx]
    Gm = ref.grasp_matrix(p, tangent_basis(n), cloud.com)
    weights = config.weights(characteristic_length(p, cloud.com, config))
    value, f = ref.residual_qp(Gm, wrench, weights, config.mu_opt, config.num_edges, config.eta_opt,
                               config.f_max)
    err = Gm @ f - wrench
    within = (np.linalg.norm(err[:3]) <= config.tol_force
              and np.linalg.norm(err[3:]) <= config.tol_torque)
    return value, within


def test_ranked_proposals_are_the_raw_samples_best_first_by_a_reference_qp(scene):
    """candidates=12: the proposals are the network's own 12 draws (same rng), ordered by
    the wrench residual of an independent QP: tuples that produce the wrench first, in the
    network's order, then increasing residual; no dropped draw is better than a kept one."""
    cloud, regions = scene
    hand = load_robot("allegro")
    raw_init = NetworkInitializer(hand, candidates=0)
    ranked_init = NetworkInitializer(hand, candidates=12)
    wrench = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.03])   # lift with a twist [N; N m]
    config = RefineConfig()
    sets = feasible_region_sets(cloud, regions, wrench, 3, config.mu, 0, 8)
    assert sets
    checked_mixed = False
    for region_set in (s.regions for s in sets[:4]):
        raw = raw_init.propose(cloud, regions, region_set, wrench, 12, np.random.default_rng(5))
        ranked = ranked_init.propose(cloud, regions, region_set, wrench, 4,
                                     np.random.default_rng(5))
        raw_keys = [tuple(r.tolist()) for r in raw]
        positions = [raw_keys.index(tuple(r.tolist())) for r in ranked]   # each is a raw draw
        scores = {}
        for key in raw_keys:
            value, within = _reference_residual(cloud, np.array(key), wrench, config)
            scores[key] = 0.0 if within else value
        ranked_scores = [scores[raw_keys[i]] for i in positions]
        assert np.all(np.diff(ranked_scores) > -1e-6)       # increasing residual
        zero = [i for i, s in zip(positions, ranked_scores) if s == 0.0]
        assert zero == sorted(zero)                  # feasible ones keep the network's order
        dropped = [scores[k] for i, k in enumerate(raw_keys) if i not in positions]
        if len(ranked) == 4 and dropped:
            assert min(dropped) >= ranked_scores[-1] - 1e-6
        checked_mixed |= len({s == 0.0 for s in scores.values()}) == 2
    assert checked_mixed, "no region set mixed feasible and infeasible draws: weak test"
