"""Pipeline examples: contacts the pipeline itself turned into verified solutions.

The hierarchical grasps (grasps.py) say where a hand can touch an object, and the wrench
is whatever their random forces sum to. They do not say which touches the refinement and
the IK can finish for a given target wrench on a noisy single-view cloud, which is what
the initializer is for. Each example here is one bench-style task on a training hand:
    object   a bench-generator shape (bench/objects.py kinds), seeds from SEED_OFFSET on,
             so no bench object (seeds seed * 100003 + i) and no grasp-set object
             (learning/objects.py) is one of them
    cloud    uniform (exact normals) or, with probability `PARTIAL_FRACTION`, a single
             Kinect-like view (estimated normals), as the bench draws them
    wrench   lift / push / twist / combined (bench/objects.task_wrench)
solved by ContactSynthesizer with the heuristic initializer and K = table1's K for the
hand, and kept only when the independent checker (bench/checks.py: own FK, wrench sum,
cones, penetration against the exact signed distance) accepts it. The example's contacts
are the final (refined) contacts, each snapped to the nearest point of the stored cloud;
its forces, joints and palm pose are the solution's. The stored cloud is the task cloud
(com at the origin) subsampled to `num_points` with the snapped contacts kept (a smaller
cloud is filled by repeating points), segmented like the grasp set.
The wrench is the task's: training never replaces it with one of resampled forces.
M-Allegro is refused like everywhere in the training data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .shards import DatasetConfig, ShardWriter, check_hands, shard_path
from .grasps import Grasp

SEED_OFFSET = 3_000_000_019   # above the grasp set's (1_000_000_007 + [0, 2**31))
PARTIAL_FRACTION = 0.25       # as bench table1's default
TASK_POINTS = 2048            # cloud size the tasks are drawn at (table1's default)


def stored_cloud(points: np.ndarray, normals: np.ndarray, contacts: np.ndarray, n: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points [n,3], normals [n,3], contact indices [K]) of a cloud subsampled to n points
    that keeps the cloud point nearest to each contact [K,3] m (repeats fill a smaller
    cloud); the contact indices point at those kept points."""
    nearest = cKDTree(points).query(contacts)[1]
    nearest_unique = np.unique(nearest)
    rest = np.setdiff1d(np.arange(len(points)), nearest_unique)
    fill = rng.choice(rest, n - len(nearest_unique), replace=len(rest) < n - len(nearest_unique))
    order = rng.permutation(n)
    keep = np.concatenate([nearest_unique, fill])[order]
    position = np.argsort(order)   # where each entry went (a kept contact point is unique)
    return points[keep], normals[keep], position[np.searchsorted(nearest_unique, nearest)]


def solved_example(robot, synth, task, K: int, config: DatasetConfig,
                   rng: np.random.Generator):
    """(points, normals, labels, Grasp) of one task the pipeline solved and the checker
    accepted, or None."""
    from unicontact_perception.segmentation import SegmentationConfig, segment
    from unicontact_perception.object_cloud import ObjectCloud

    from ..scenarios.checks import check_result

    result = synth.synthesize(task.cloud, task.wrench, seed=task.seed)
    if not result.success:
        return None
    report = check_result(result.to_json(), robot.urdf_path, robot.floating_base,
                          task.object.signed_distance, mu=result.mu, com=task.cloud.com,
                          num_contacts=K)
    if report.failures:
        return None
    com = np.asarray(task.cloud.com, dtype=float)
    contacts = np.array([c.position for c in result.contacts]) - com
    points, normals, index = stored_cloud(task.cloud.points - com, task.cloud.normals,
                                          contacts, config.num_points, rng)
    cloud = ObjectCloud.create(points, normals, frame="object", com=np.zeros(3))
    labels = segment(cloud, SegmentationConfig(num_regions=config.num_regions,
                                               seed=int(rng.integers(2**31)))).labels
    q = robot.configuration_from(result.joint_positions, result.base_position - com,
                                 result.base_orientation_xyzw)
    frames = list(robot.contact_frames)
    fingers = np.array([frames.index(c.link) if c.link in frames else -1
                        for c in result.contacts])
    grasp = Grasp(q=q, contact_indices=index, fingers=fingers, tips=contacts,
                  forces=np.array([c.force for c in result.contacts]),
                  wrench=np.asarray(result.wrench_target, dtype=float))
    return points, normals, labels, grasp


_SYNTHESIZERS: dict[str, tuple] = {}   # per worker process: built once (~1 s each)


def _synthesizer(hand: str):
    """(robot, K, ContactSynthesizer with the heuristic initializer) for a training hand."""
    from ..scenarios.hands import CONTACTS_PER_HAND
    from ..pipeline import ContactSynthesizer, SynthesisConfig
    from ..robots import load_robot

    if hand not in _SYNTHESIZERS:
        robot = load_robot(hand)
        K = CONTACTS_PER_HAND.get(hand, 3)
        _SYNTHESIZERS[hand] = (robot, K, ContactSynthesizer(
            robot, SynthesisConfig(num_contacts=K, init="heuristic")))
    return _SYNTHESIZERS[hand]


def generate_pipeline_shard(out_dir: str, shard: int, config: DatasetConfig) -> int:
    """Write one shard of `objects_per_shard` tasks (skipped if it exists); its count of
    verified examples."""
    from ..scenarios.objects import (KINDS, TASK_NAMES, BenchTask, make_object, task_wrench,
                                     viewable_partial_cloud)

    check_hands(config.hands)
    path = shard_path(Path(out_dir), shard, "pipeline")
    if path.exists():
        return int(np.load(path)["K"].shape[0])
    rng = np.random.default_rng([config.seed, shard, 1])
    writer = ShardWriter(config)
    for t in range(config.objects_per_shard):
        number = shard * config.objects_per_shard + t
        hand = config.hands[number % len(config.hands)]
        robot, K, synth = _synthesizer(hand)
        task_seed = SEED_OFFSET + config.seed * 100_003 + number
        kind = KINDS[int(rng.integers(len(KINDS)))]
        obj = make_object(kind, task_seed, f"{kind}_{number}")
        name = TASK_NAMES[int(rng.integers(len(TASK_NAMES)))]
        wrench = task_wrench(name, np.random.default_rng([task_seed, 1]))
        partial = bool(rng.random() < PARTIAL_FRACTION)
        cloud = (viewable_partial_cloud(obj, wrench, TASK_POINTS, task_seed) if partial
                 else obj.uniform_cloud(TASK_POINTS, seed=task_seed))
        solved = solved_example(robot, synth, BenchTask(obj, cloud, wrench, name, partial,
                                                        task_seed), K, config, rng)
        if solved is not None:
            points, normals, labels, grasp = solved
            writer.add(points, normals, labels, kind, float(np.ptp(points, axis=0).max()),
                       hand, [grasp])
    return writer.save(path)
