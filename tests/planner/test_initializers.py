"""Hand shape templates and the robot-aware heuristic initializer (proposals/initializers.py)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers.clouds import object_cloud
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_planner.proposals.hand_templates import (hand_templates, matcher, pair_features, place)
from unicontact_planner.proposals.initializers import make_initializer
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
    from unicontact_planner.proposals.initializers import HeuristicInitializer
    from unicontact_planner.ik.potential_field import PotentialField
    from unicontact_planner.scenarios.objects import make_object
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


def test_parallel_jaw_pair_is_matched_on_distance_alone(kg3):
    """The Panda's pads keep one angle in every template (own angle computation), the
    KG-3's do not; so a Panda pair is matched on its distance alone (tilting a normal
    changes nothing, and the cost is the own distance-only formula), a KG-3 triple on all
    its features (tilting a normal costs)."""
    from unicontact_planner.proposals.hand_templates import DISTANCE_SCALE, rigid_frame_pairs

    def angle_range(templates, f, g):
        cos = np.sum(templates.pad_normals[:, f] * templates.pad_normals[:, g], axis=1)
        return np.ptp(np.degrees(np.arccos(np.clip(cos, -1, 1))))

    panda = hand_templates(load_robot("panda_hand"))
    assert angle_range(panda, 0, 1) < 1.0 and rigid_frame_pairs(panda.pad_normals) == {
        frozenset((0, 1))}
    kg3_templates = hand_templates(kg3)
    assert min(angle_range(kg3_templates, f, g) for f, g in ((0, 1), (0, 2), (1, 2))) > 1.0
    assert rigid_frame_pairs(kg3_templates.pad_normals) == set()

    points = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    tilt = np.radians(40.0)
    flat = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    tilted = np.array([[-1.0, 0.0, 0.0], [np.cos(tilt), np.sin(tilt), 0.0]])
    costs = [matcher(panda, 2).match(points[None], n[None])[0][0] for n in (flat, tilted)]
    widths = np.linalg.norm(panda.pads[:, 0] - panda.pads[:, 1], axis=1)
    own = np.min(((0.04 - widths) / DISTANCE_SCALE) ** 2)
    assert costs[0] == pytest.approx(own, abs=1e-9) and costs[1] == pytest.approx(own, abs=1e-9)

    m = 7
    pts, nrm = kg3_templates.pads[m], kg3_templates.pad_normals[m]
    turned = nrm.copy()
    turned[0] = Rotation.from_rotvec([0.0, 0.0, tilt]).apply(nrm[0])
    before, after = (matcher(kg3_templates, 3).match(pts[None], n[None])[0][0]
                     for n in (nrm, turned))
    assert before < 1e-9 and after > 0.05   # no template faces the turned normal


def test_pipeline_names_the_hand_when_no_proposal_fits_it(tmp_path):
    """A hand whose fingers splay outward cannot bring its fingertips within the width of a
    2.4 cm ball (own check over its templates): the ball can be lifted, but the heuristic
    proposes nothing, and the result says the hand, not the wrench, is the problem."""
    from helpers.clouds import sphere_cloud
    from helpers.urdf_factory import write_primitive_hand_urdf

    from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
    urdf = write_primitive_hand_urdf(tmp_path / "stiff_hand.urdf", 3, joint_limits=(-0.3, -0.25))
    hand = load_robot(str(urdf))
    pads = hand_templates(hand).pads
    closest = min(np.linalg.norm(pads[:, a] - pads[:, b], axis=1).min()
                  for a in range(3) for b in range(a + 1, 3))
    radius = 0.012
    assert closest > 2 * radius + 0.03   # every pair misses by > 3 cm: misfit > 9 per pair
    points, normals = sphere_cloud(2048, radius=radius, center=(0, 0, 0), rng=0)
    cloud = ObjectCloud.create(points, normals, frame="object", com=np.zeros(3))
    # a generous budget: every stage checks the deadline (issue #23), and on a loaded
    # machine the initializer's empty pass over the feasible sets can outlast 3 s
    result = ContactSynthesizer(hand, SynthesisConfig(num_contacts=3, time_budget_s=600.0)
                                ).synthesize(cloud, np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0]),
                                             seed=1)
    assert not result.success and result.attempts == 0
    assert result.status == "NO_IK_SOLUTION" and result.failed_stage == "initialization"
    assert "fits the hand" in result.message
