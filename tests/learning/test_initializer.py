"""NetworkInitializer with the bundled weights: the pipeline's contract (the i-th index in
region region_set[i]), with or without a robot, through make_initializer."""

import numpy as np
import pytest

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_perception.shapes import box_cloud
from unicontact_planner.initializers import make_initializer
from unicontact_planner.learning.initializer import NetworkInitializer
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
