"""Contact-aware segmentation (paper §3.1): cluster points by their contact feature.

Feature of point i (paper: c_i = [p_i, n_i, p_i x n_i], Euclidean distance):
    c_i = [ w_p (p_i - com) / L,  w_n n_i,  w_t ((p_i - com) x n_i) / L ]      (9-vector)
with L = the cloud radius (largest |p_i - com|) [m]. Dividing positions and moments by L
makes the three blocks dimensionless and of comparable range (each has norm <= 1), so
no block dominates by the choice of units or object size; w_p, w_n, w_t (default 1)
re-weight them. Moments are taken about com, the same reference as the wrenches.

Clustering is k-means (scipy kmeans2, k-means++ seeding with a seeded Generator, then
Lloyd iterations), restarted `restarts` times from seeds derived from `seed`, keeping the
lowest within-region sum of squares (k-means has local minima: one run often merges two
faces of a box). Labels are deterministic for a given seed. Empty clusters are re-seeded
at the point farthest from its centroid, so exactly S regions come out.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .deadline import Deadline, check_deadline
from .errors import InvalidInput
from .limits import check_regions
from .object_cloud import ObjectCloud


@dataclass(frozen=True)
class SegmentationConfig:
    num_regions: int = 16  # S
    seed: int = 0
    position_weight: float = 1.0
    normal_weight: float = 1.0
    torque_weight: float = 1.0
    iterations: int = 20  # Lloyd iterations per k-means run (inertia within ~1% of 50)
    restarts: int = 4  # k-means runs from different seeds; the lowest inertia wins


@dataclass(frozen=True)
class Regions:
    """S contact regions of an ObjectCloud.

    labels [N] int in [0, S); centroids [S, 3] m (mean position, cloud frame); normals
    [S, 3] (normalised mean inward normal); sizes [S] points per region; features [N, 9]
    (scaled, see module doc); length_scale L [m].
    """

    labels: np.ndarray
    num_regions: int
    centroids: np.ndarray
    normals: np.ndarray
    sizes: np.ndarray
    features: np.ndarray
    length_scale: float

    def members(self, region: int) -> np.ndarray:
        """Point indices of one region."""
        return np.flatnonzero(self.labels == region)


def contact_features(cloud: ObjectCloud, config: SegmentationConfig = SegmentationConfig()
                     ) -> tuple[np.ndarray, float]:
    """Scaled contact features [N, 9] and the length scale L [m] (module doc)."""
    r = cloud.points - cloud.com
    length = float(np.max(np.linalg.norm(r, axis=1)))
    if not length > 0:
        length = 1.0  # a single point or coincident points: positions carry no information
    feats = np.hstack([config.position_weight * r / length,
                       config.normal_weight * cloud.normals,
                       config.torque_weight * np.cross(r, cloud.normals) / length])
    return feats, length


def _kmeans(feats: np.ndarray, k: int, seed: np.random.SeedSequence, iterations: int
            ) -> tuple[np.ndarray, np.ndarray]:
    from scipy.cluster.vq import kmeans2

    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # empty clusters are handled below
        centroids, labels = kmeans2(feats, k, iter=iterations, minit="++", rng=rng)
        for _ in range(k):  # re-seed empty clusters, at most k times
            counts = np.bincount(labels, minlength=k)
            empty = np.flatnonzero(counts == 0)
            if empty.size == 0:
                break
            dist = np.linalg.norm(feats - centroids[labels], axis=1)
            far = np.argsort(-dist)[:empty.size]
            centroids[empty] = feats[far]
            centroids, labels = kmeans2(feats, centroids, iter=iterations, minit="matrix")
    return centroids, labels


def segment(cloud: ObjectCloud, config: SegmentationConfig = SegmentationConfig(),
            deadline: Deadline | None = None) -> Regions:
    """Cluster `cloud` into config.num_regions contact regions (deterministic per seed).

    Raises InvalidInput if S < 1 or S > limits.MAX_REGIONS, if the cloud has fewer points
    than regions, or if it has fewer distinct feature vectors than regions (k-means cannot
    make S non-empty groups); errors.Timeout once `deadline` passes (checked between
    k-means restarts).
    """
    k = config.num_regions
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise InvalidInput(f"number of regions S must be an integer >= 1, got {k}", S=k)
    n = cloud.num_points
    if n < k:
        raise InvalidInput(f"cloud has {n} points, fewer than the {k} regions requested",
                           n=n, S=int(k))
    check_regions(k)
    check_deadline(deadline, "segmentation")
    feats, length = contact_features(cloud, config)
    distinct = np.unique(np.round(feats, 12), axis=0).shape[0]
    if distinct < k:
        raise InvalidInput(f"cloud has only {distinct} distinct contact features, fewer than "
                           f"the {k} regions requested", distinct=distinct, S=int(k))
    if k == 1:
        labels = np.zeros(n, dtype=np.int64)
    else:
        best = np.inf
        for child in np.random.SeedSequence(config.seed).spawn(max(1, config.restarts)):
            check_deadline(deadline, "segmentation")
            centroids, run = _kmeans(feats, int(k), child, config.iterations)
            inertia = float(np.sum((feats - centroids[run]) ** 2))
            if inertia < best:
                best, labels = inertia, run.astype(np.int64)
    sizes = np.bincount(labels, minlength=k)
    if np.any(sizes == 0):  # only if re-seeding failed on pathological duplicates
        raise InvalidInput("k-means left empty regions; reduce S", S=int(k),
                           empty=int(np.sum(sizes == 0)))
    centroids = np.stack([cloud.points[labels == j].mean(axis=0) for j in range(k)])
    mean_n = np.stack([cloud.normals[labels == j].mean(axis=0) for j in range(k)])
    norms = np.linalg.norm(mean_n, axis=1, keepdims=True)
    return Regions(labels=labels, num_regions=int(k), centroids=centroids,
                   normals=mean_n / np.where(norms > 1e-12, norms, 1.0), sizes=sizes,
                   features=feats, length_scale=length)
