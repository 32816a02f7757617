"""Contact-aware segmentation (paper §3.1): features, determinism, regions, errors."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.clouds import box_cloud, object_cloud
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig, contact_features, segment


def test_features_match_definition_and_scaling():
    cloud = object_cloud("superquadric", 300, rng=4, center=(0.1, -0.2, 0.3))
    feats, L = contact_features(cloud)
    r = cloud.points - cloud.com
    assert L == pytest.approx(np.max(np.linalg.norm(r, axis=1)))
    i = 17
    expected = np.r_[r[i] / L, cloud.normals[i], np.cross(r[i], cloud.normals[i]) / L]
    np.testing.assert_allclose(feats[i], expected, atol=1e-12)
    for block in (feats[:, :3], feats[:, 3:6], feats[:, 6:]):  # comparable: each norm <= 1
        assert np.max(np.linalg.norm(block, axis=1)) <= 1 + 1e-12
    weighted, _ = contact_features(cloud, SegmentationConfig(torque_weight=2.0))
    np.testing.assert_allclose(weighted[:, 6:], 2 * feats[:, 6:])


def test_deterministic_given_seed_and_regions_consistent():
    cloud = object_cloud("cylinder", 800, rng=1)
    a = segment(cloud, SegmentationConfig(num_regions=16, seed=3))
    b = segment(cloud, SegmentationConfig(num_regions=16, seed=3))
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.num_regions == 16 and a.sizes.sum() == cloud.num_points and np.all(a.sizes > 0)
    for k in range(16):
        members = a.members(k)
        np.testing.assert_allclose(a.centroids[k], cloud.points[members].mean(axis=0))
        mean_n = cloud.normals[members].mean(axis=0)
        np.testing.assert_allclose(a.normals[k], mean_n / np.linalg.norm(mean_n))
    # Converged k-means: (nearly) every point is nearest to its own region's feature mean.
    means = np.stack([a.features[a.labels == k].mean(axis=0) for k in range(16)])
    nearest = np.argmin(np.linalg.norm(a.features[:, None] - means[None], axis=2), axis=1)
    assert np.mean(nearest == a.labels) > 0.98


def test_box_faces_become_separate_regions():
    pts, nrm = box_cloud(1200, size=(0.2, 0.15, 0.1), rng=2)
    cloud = ObjectCloud.create(pts, nrm, com=np.zeros(3))
    regions = segment(cloud, SegmentationConfig(num_regions=6, seed=0))
    face_of_region = []
    for k in range(6):  # each region holds exactly one face (one normal)
        normals = np.unique(np.round(cloud.normals[regions.members(k)], 6), axis=0)
        assert normals.shape[0] == 1, (k, normals)
        face_of_region.append(tuple(normals[0]))
    assert len(set(face_of_region)) == 6


def test_segmentation_errors():
    cloud = object_cloud("sphere", 10, rng=0)
    with pytest.raises(InvalidInput, match="fewer than the 11 regions"):
        segment(cloud, SegmentationConfig(num_regions=11))
    with pytest.raises(InvalidInput, match="S must be"):
        segment(cloud, SegmentationConfig(num_regions=0))
    dup = ObjectCloud.create(np.repeat([[0.0, 0, 0.05]], 8, axis=0),
                             np.repeat([[0.0, 0, -1]], 8, axis=0), com=np.zeros(3))
    with pytest.raises(InvalidInput, match="distinct"):
        segment(dup, SegmentationConfig(num_regions=2))
