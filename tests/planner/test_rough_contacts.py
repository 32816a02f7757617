"""Contacts on the points smoothing leaves noisy (edges of a noisy cloud) are refused:
such points are where the smoothed cloud is off the true surface by more than the 2 mm
of interfaces.md §2 (object_cloud.smoothing_with_edges, stages.rough_contact_message)."""

from __future__ import annotations

import numpy as np

from unicontact_perception.object_cloud import smoothing_with_edges
from unicontact_planner.bench.objects import make_object, task_wrench, viewable_partial_cloud
from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
from unicontact_planner.stages import bounded_cloud, rough_contact_message


def _bench_view(kind: str, index: int, task: str):
    """Bench task `index` of seed 0 as bench_tasks builds it, with a single-view cloud."""
    obj = make_object(kind, index)
    wrench = task_wrench(task, np.random.default_rng([index, 1]))
    return obj, viewable_partial_cloud(obj, wrench, 2048, index), wrench


def test_rough_points_are_the_unsmoothed_ones_and_the_unreliable_ones():
    obj, cloud, _ = _bench_view("cylinder", 20, "combined")
    smoothed, noise, rough = smoothing_with_edges(cloud, 16)
    assert noise > 0 and 0 < rough.sum() < 0.2 * len(rough)
    unchanged = np.all(smoothed.points == cloud.points, axis=1)
    np.testing.assert_array_equal(rough, unchanged)
    off = np.abs(obj.signed_distance(smoothed.points))
    assert off[rough].max() > 2e-3 >= np.quantile(off[~rough], 0.999)
    clean = obj.uniform_cloud(1024, seed=0)
    assert not smoothing_with_edges(clean, 16)[2].any()


def test_message_names_the_rough_contacts():
    rough = np.array([False, True, False, True])
    assert rough_contact_message([0, 2], rough) == ""
    assert "[1, 3]" in rough_contact_message([1, 2, 3], rough)


def test_accepted_single_view_contacts_avoid_rough_points_and_lie_on_the_surface():
    """The bench's one false success of this kind (KG-3, random proposals, a contact on an
    edge point 2.5 mm off the true cylinder): now no accepted contact is on a rough point,
    and every contact is within the 2 mm of interfaces.md §2."""
    obj, cloud, wrench = _bench_view("cylinder", 20, "combined")
    config = SynthesisConfig(num_contacts=3, init="random")
    result = ContactSynthesizer("kinova_kg3", config).synthesize(cloud, wrench, seed=20)
    worked, _, rough = bounded_cloud(cloud, config, 20)
    if result.success:
        positions = np.array([c.position for c in result.contacts])
        nearest = np.argmin(np.linalg.norm(worked.points[None] - positions[:, None], axis=2),
                            axis=1)
        assert not rough[nearest].any()
        assert np.abs(obj.signed_distance(positions)).max() <= 2e-3
    else:
        assert result.status in ("NO_IK_SOLUTION", "OPTIMIZATION_FAILED", "TIMED_OUT")
