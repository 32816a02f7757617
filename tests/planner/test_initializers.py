"""Hand shape templates and the robot-aware heuristic initializer (initializers.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers.clouds import object_cloud
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_planner.hand_templates import (hand_templates, matcher, pair_features, place)
from unicontact_planner.initializers import make_initializer
from unicontact_planner.robots import load_robot
from unicontact_planner.robots.surfaces import voxel_thinning_indices


@pytest.fixture(scope="module")
def kg3():
    return load_robot("kinova_kg3")


def test_pair_features_are_invariant_to_rigid_motion():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(3, 3)) * 0.05
    n = rng.normal(size=(3, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = Rotation.random(random_state=1).as_matrix()
    a = np.concatenate(pair_features(p, n))
    b = np.concatenate(pair_features(p @ R.T + [0.3, -0.2, 0.1], n @ R.T))
    np.testing.assert_allclose(a, b, atol=1e-12)
    d, _, _ = pair_features(p, n)
    assert d[0] == pytest.approx(np.linalg.norm(p[1] - p[0]))


def test_template_pads_are_forward_kinematics_and_match_themselves(kg3):
    """The pads stored for a template are where pinocchio FK puts the pad centres; a tuple
    made of a template's own pads (moved rigidly) matches with ~0 misfit, and `place`
    recovers the rigid motion."""
    templates = hand_templates(kg3)
    m = 7
    q = templates.configs[m]
    for f, name in enumerate(templates.frames):
        s = kg3.contact_surfaces[name]
        world = kg3.point_positions(q, np.array([s.frame_id]), s.points[s.tip_index][None])[0]
        np.testing.assert_allclose(templates.pads[m, f], world, atol=1e-12)
    R = Rotation.random(random_state=2).as_matrix()
    t = np.array([0.1, 0.0, -0.05])
    amap = np.array([2, 0, 1])
    pts = templates.pads[m, amap] @ R.T + t
    nrm = templates.pad_normals[m, amap] @ R.T
    cost, best, best_map = matcher(templates, 3).match(pts[None], nrm[None])
    assert cost[0] < 1e-9
    R_fit, t_fit = place(templates, int(best[0]), best_map[0], pts, nrm)
    placed = templates.pads[best[0], best_map[0]] @ R_fit.T + t_fit
    np.testing.assert_allclose(placed, pts, atol=1e-9)


def test_heuristic_proposals_lie_in_their_regions_and_fit_the_hand(kg3):
    """Each proposal has contact i in region region_set[i]; its pair distances are within
    the hand's reach (max template pad distance), unlike many uniform tuples."""
    cloud = object_cloud("box", 1500, rng=0)
    regions = segment(cloud, SegmentationConfig(num_regions=8, seed=0))
    wrench = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    heuristic = make_initializer("heuristic", kg3)
    templates = hand_templates(kg3)
    reach = max(np.linalg.norm(templates.pads[:, a] - templates.pads[:, b], axis=1).max()
                for a in range(3) for b in range(3))
    rng = np.random.default_rng(0)
    proposed = 0
    for region_set in [(0, 1, 2), (0, 3, 5), (1, 1, 4)]:
        for idx in heuristic.propose(cloud, regions, region_set, wrench, 3, rng):
            proposed += 1
            assert [int(regions.labels[i]) for i in idx] == list(region_set)
            assert len(set(idx.tolist())) == 3
            d = np.linalg.norm(cloud.points[idx][:, None] - cloud.points[idx][None], axis=2)
            assert d.max() <= reach + 0.01
    assert proposed > 0


def test_unknown_initializer_and_missing_robot_are_invalid_input():
    from unicontact_perception.errors import InvalidInput
    with pytest.raises(InvalidInput):
        make_initializer("heuristic")
    with pytest.raises(InvalidInput):
        make_initializer("nope")


def test_voxel_thinning_covers_the_surface_evenly():
    """At most k points, at least 90% of k, and every raw point within about one voxel
    of a kept one (an even cover, as farthest-point sampling gives)."""
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(20000, 3))
    raw /= np.linalg.norm(raw, axis=1, keepdims=True)
    idx = voxel_thinning_indices(raw, 1000)
    assert 900 <= len(idx) <= 1000
    from scipy.spatial import cKDTree
    gaps, _ = cKDTree(raw[idx]).query(raw)
    spacing = np.sqrt(4 * np.pi / len(idx))
    assert gaps.max() < 1.5 * spacing


def _placed_depth(templates, K, cloud, idx, field):
    """Depth [m] of the best-matching template placed on a tuple (own matching call)."""
    pts, nrm = cloud.points[idx], cloud.normals[idx]
    _, m, a = (x[0] for x in matcher(templates, K).match(pts[None], nrm[None]))
    R, t = place(templates, int(m), a, pts, nrm)
    return field.penetration(templates.body[int(m)] @ R.T + t)


def test_rigid_hand_gets_no_proposal_its_template_cannot_clear(kg3):
    """The KG-3 (nv - 3K = 0 joints to spare) is never proposed contacts whose placed
    template lies deeper than max_rigid_depth; without the limit, some such tuples rank
    among the proposals on the same input (so the limit is what removes them)."""
    from unicontact_planner.initializers import HeuristicInitializer
    from unicontact_planner.potential_field import PotentialField
    from unicontact_planner.bench.objects import make_object
    cloud = make_object("union", 5).uniform_cloud(2048, seed=0)   # a non-convex union
    regions = segment(cloud, SegmentationConfig(num_regions=8, seed=0))
    field = PotentialField(cloud.points, cloud.normals)
    templates = hand_templates(kg3)
    limited = HeuristicInitializer(kg3)
    unlimited = HeuristicInitializer(kg3, max_rigid_depth=np.inf)
    depths = {"limited": [], "unlimited": []}
    sets = [(a, b, c) for a in range(8) for b in range(a, 8) for c in range(b, 8)][:40]
    for name, init in (("limited", limited), ("unlimited", unlimited)):
        rng = np.random.default_rng(0)
        for wrench in ([0.0, 0.0, 2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.05, 0.0, 0.0]):
            for region_set in sets:
                for idx in init.propose(cloud, regions, region_set, np.array(wrench), 3, rng):
                    depths[name].append(_placed_depth(templates, 3, cloud, idx, field))
    assert depths["limited"] and max(depths["limited"]) <= limited.max_rigid_depth + 1e-12
    assert max(depths["unlimited"]) > limited.max_rigid_depth


def test_parallel_jaw_gets_no_proposal_its_pads_cannot_touch_flat():
    """Panda gripper: every proposal's two normals are within max_pad_mismatch of the
    pads' fixed angle (antiparallel), by an own angle computation; without the limit,
    proposals beyond it are made on the same input."""
    from unicontact_planner.bench.objects import make_object
    from unicontact_planner.initializers import HeuristicInitializer
    panda = load_robot("panda_hand")
    cloud = make_object("convex", 16).uniform_cloud(2048, seed=0)
    regions = segment(cloud, SegmentationConfig(num_regions=8, seed=0))
    sets = [(a, b) for a in range(8) for b in range(a, 8)]
    angles = {}
    for name, init in (("limited", HeuristicInitializer(panda)),
                       ("unlimited", HeuristicInitializer(panda, max_pad_mismatch=np.inf))):
        rng = np.random.default_rng(0)
        angles[name] = []
        for region_set in sets:
            for idx in init.propose(cloud, regions, region_set, np.array([0, 0, 2.0, 0, 0, 0]),
                                    3, rng):
                n = cloud.normals[idx]
                cos = n[0] @ n[1] / np.linalg.norm(n[0]) / np.linalg.norm(n[1])
                angles[name].append(180.0 - np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert angles["limited"] and max(angles["limited"]) <= 30.0 + 0.5  # pads ~180 deg apart
    assert max(angles["unlimited"]) > 30.0 + 0.5


def test_pipeline_names_the_hand_when_no_proposal_fits_it():
    """A single view of a box pushed sideways: region sets can produce the wrench, but no
    pair of visible normals is near antiparallel, so the parallel jaw gets no proposal;
    the result says the hand, not the wrench, is the problem."""
    from unicontact_planner.bench.objects import make_object, task_wrench, viewable_partial_cloud
    from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
    obj = make_object("box", 1)
    wrench = task_wrench("push", np.random.default_rng([1, 1]))
    cloud = viewable_partial_cloud(obj, wrench, 2048, 1)
    normals = cloud.normals / np.linalg.norm(cloud.normals, axis=1, keepdims=True)
    assert (normals @ normals.T).min() > np.cos(np.radians(150.0))  # no antiparallel pair
    result = ContactSynthesizer("panda_hand", SynthesisConfig(num_contacts=2)).synthesize(
        cloud, wrench, seed=1)
    assert not result.success and result.attempts == 0
    assert result.status == "NO_IK_SOLUTION" and result.failed_stage == "initialization"
    assert "fits the hand" in result.message
