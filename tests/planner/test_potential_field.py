"""The object potential field (ik/potential_field.py) against the true signed distance of
bench boxes: on a closed cloud, Hoppe's validity test keeps points beyond an edge from
reading as inside, and loses none of the truly inside points; a single view keeps the
plain, conservative reading."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_planner.scenarios.objects import make_object
from unicontact_planner.ik.potential_field import PotentialField, is_closed_cloud


def _queries(obj, cloud, count=40000, seed=0):
    """Points uniform in the cloud's bounding box grown by 2 cm, with their true SDF [m]."""
    lo, hi = cloud.points.min(0) - 0.02, cloud.points.max(0) + 0.02
    q = np.random.default_rng(seed).uniform(lo, hi, size=(count, 3))
    return q, obj.signed_distance(q)


@pytest.mark.parametrize("seed", [1, 7])
def test_closed_cloud_reads_points_beyond_an_edge_as_outside(seed):
    obj = make_object("box", seed)
    cloud = obj.uniform_cloud(2048, seed=0)
    q, sdf = _queries(obj, cloud)
    tested = PotentialField(cloud.points, cloud.normals)
    plain = PotentialField(cloud.points, cloud.normals, closed=False)
    assert tested.closed and not plain.closed
    p_tested, p_plain = tested.evaluate(q).potential, plain.evaluate(q).potential
    outside, far, inside = sdf > 5e-3, sdf > 20e-3, sdf < -0.5e-3
    # the defect: far-outside points read as inside by the plain field
    assert np.sum(far & (p_plain > 0)) > 0
    assert np.sum(far & (p_tested > 0)) == 0
    assert np.sum(outside & (p_tested > 1.2e-3)) * 4 <= np.sum(outside & (p_plain > 1.2e-3))
    # nothing truly inside is lost, and the depth there is the plain one
    assert np.array_equal(p_tested[inside] > 0, p_plain[inside] > 0)
    np.testing.assert_allclose(p_tested[inside], p_plain[inside])


def test_single_view_is_open_and_keeps_the_plain_reading():
    obj = make_object("box", 7)
    view = obj.partial_cloud(2048, seed=0)
    assert not is_closed_cloud(view.normals)
    assert is_closed_cloud(obj.uniform_cloud(2048, seed=0).normals)
    q, _ = _queries(obj, view, count=5000)
    auto = PotentialField(view.points, view.normals)
    plain = PotentialField(view.points, view.normals, closed=False)
    assert not auto.closed
    np.testing.assert_array_equal(auto.evaluate(q).potential, plain.evaluate(q).potential)
