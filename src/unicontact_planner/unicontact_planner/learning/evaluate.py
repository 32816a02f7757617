"""Evaluation of the learned initializer (`unicontact eval`).

held_out_metrics: on examples of objects never trained on (and on the unseen hand's
    examples, generated the same way), each model picks K points for the example's
    region set (greedy); figures: hit rate (first contact within 1 cm of the true one),
    matched distance to the true contacts [mm] (best contact order), and the fraction of
    proposals that can produce the example's wrench at all (LP over friction-cone edges,
    bench.objects.conic_hull_feasible, mu 0.5), next to the uniform-in-region baseline.
inference_timing: ms per region set of NetworkInitializer.propose on bench clouds (2048
    points, S = 16, the pipeline's feasible region sets), p50 / p95.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import torch


def _matched_mm(pred: np.ndarray, true: np.ndarray) -> float:
    best = min(np.mean(np.linalg.norm(pred[list(p)] - true, axis=1))
               for p in itertools.permutations(range(len(true))))
    return 1e3 * float(best)


def predict(net, tokens, points, normals, labels, region_set, wrench, max_points=512,
            seed=0):
    """Greedy indices [K] of `net` for one example, on a seeded subset of max_points
    points (every region keeps >= 8), as NetworkInitializer does."""
    from .robot_features import SCALE

    keep = np.arange(len(points))
    if len(points) > max_points:
        rng = np.random.default_rng(seed)
        keep = np.unique(np.concatenate(
            [rng.choice(len(points), max_points, replace=False),
             *[rng.permutation(np.flatnonzero(labels == r))[:8] for r in np.unique(labels)]]))
    points, normals, labels = points[keep], normals[keep], labels[keep]
    xyz = torch.as_tensor(SCALE * points, dtype=torch.float32)[None]
    lab = torch.as_tensor(labels.astype(np.int64))[None]
    with torch.no_grad():
        h = net.encode(xyz, torch.as_tensor(normals, dtype=torch.float32)[None],
                       torch.as_tensor(wrench, dtype=torch.float32)[None],
                       torch.isin(lab, torch.as_tensor(region_set)), tokens[None],
                       torch.ones(1, len(tokens), dtype=torch.bool))
        return keep[net.select(h, xyz, lab, region_set, normals=torch.as_tensor(
            normals, dtype=torch.float32)[None]).numpy()[0]]


def held_out_metrics(models: dict, data: dict, examples: np.ndarray, tokens: dict,
                     mu: float = 0.5, seed: int = 0) -> dict:
    """models: name -> UniContactNet (or "random"). Returns name -> figures."""
    from ..scenarios.objects import conic_hull_feasible

    rng = np.random.default_rng(seed)
    out = {}
    for name, net in models.items():
        hits, dists, feas = [], [], []
        for e in examples:
            o, K = int(data["object"][e]), int(data["K"][e])
            p, n = data["points"][o].astype(np.float64), data["normals"][o].astype(np.float64)
            lab = data["labels"][o].astype(np.int64)
            true = data["contact_index"][e][:K]
            region_set = [int(r) for r in lab[true]]
            w = data["wrench"][e].astype(np.float64)
            if net == "random":
                pred = np.array([rng.choice(np.flatnonzero(lab == r)) for r in region_set])
            else:
                pred = predict(net, tokens[str(data["hand"][e])], p, n, lab, region_set, w)
            hits.append(np.linalg.norm(p[pred[0]] - p[true[0]]) < 0.01)
            dists.append(_matched_mm(p[pred], p[true]))
            feas.append(conic_hull_feasible(p[pred], n[pred], w, mu))
        out[name] = {"examples": int(len(examples)), "hit_1cm": float(np.mean(hits)),
                     "matched_mm": float(np.mean(dists)), "wrench_feasible": float(np.mean(feas))}
    return out


def inference_timing(robot_name: str = "allegro", num_tasks: int = 6, weights=None) -> dict:
    """ms per region set of NetworkInitializer.propose (3 proposals) on bench clouds."""
    from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
    from unicontact_perception.segmentation import SegmentationConfig, segment

    from ..scenarios.objects import bench_tasks
    from ..robots import load_robot
    from ..proposals.network import NetworkInitializer

    init = NetworkInitializer(load_robot(robot_name), weights=weights)
    times = []
    for task in bench_tasks(num_tasks, seed=7, partial_fraction=0.0):
        regions = segment(task.cloud, SegmentationConfig(num_regions=16))
        sets = [s for s in decide_region_sets(task.cloud, regions, task.wrench,
                                              RegionSetConfig(num_contacts=3),
                                              com=task.cloud.com).top(24) if s.feasible]
        rng = np.random.default_rng(0)
        for s in sets:
            t = time.perf_counter()
            init.propose(task.cloud, regions, s.regions, task.wrench, 3, rng)
            times.append(1e3 * (time.perf_counter() - t))
    return {"robot": robot_name, "region_sets": len(times),
            "p50_ms": float(np.percentile(times, 50)) if times else float("nan"),
            "p95_ms": float(np.percentile(times, 95)) if times else float("nan"),
            "max_ms": float(np.max(times)) if times else float("nan")}
