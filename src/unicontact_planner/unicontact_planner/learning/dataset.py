"""The training set (paper §4): sharded .npz files of procedural grasps, resumable.

Two sources, one format. "grasps": one shard = `objects_per_shard` objects, each with its
cloud and segmentation and the grasps sampled on it (grasps.py) by one training hand,
file `shard_XXXXX.npz`. "pipeline": bench-style tasks the pipeline solved
(pipeline_examples.py), file `pipeline_XXXXX.npz`. Shards are written to a temporary
name, then renamed: a shard either exists complete or not at all, so an interrupted run
resumes by skipping existing shards. The arrays of a shard: shards.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from unicontact_perception.errors import InvalidInput

from .shards import (CONTACT_COUNTS, HELD_OUT_HANDS, KMAX, QMAX, SOURCES,  # noqa: F401
                     TRAIN_HANDS, DatasetConfig, ShardWriter, check_hands, shard_path)


def generate_shard(out_dir: str, shard: int, config: DatasetConfig) -> int:
    """Write one shard of hierarchical grasps (skipped if it exists); its example count."""
    from unicontact_perception.segmentation import SegmentationConfig, segment

    from ..robots import load_robot
    from .grasps import HandSampler, sample_grasps
    from .objects import KINDS, TrainingObject, hand_scaled_size

    path = shard_path(Path(out_dir), shard)
    if path.exists():
        return int(np.load(path)["K"].shape[0])
    rng = np.random.default_rng([config.seed, shard])
    writer = ShardWriter(config)
    for o in range(config.objects_per_shard):
        hand_name = config.hands[(shard * config.objects_per_shard + o) % len(config.hands)]
        robot = load_robot(hand_name)
        kind = KINDS[int(rng.integers(len(KINDS)))]
        obj = TrainingObject(kind, int(rng.integers(2**31)))
        size = hand_scaled_size(robot, rng)
        cloud = obj.cloud(config.num_points, size, rng)
        regions = segment(cloud, SegmentationConfig(num_regions=config.num_regions,
                                                    seed=int(rng.integers(2**31))))
        grasps = sample_grasps(HandSampler(robot), cloud.points, cloud.normals,
                               CONTACT_COUNTS[hand_name], rng)
        writer.add(cloud.points, cloud.normals, regions.labels, kind, size, hand_name, grasps)
    return writer.save(path)


def _shard_function(source: str):
    if source == "grasps":
        return generate_shard
    if source == "pipeline":
        from .pipeline_examples import generate_pipeline_shard
        return generate_pipeline_shard
    raise InvalidInput(f"unknown data source '{source}' (use {tuple(SOURCES)})", source=source)


def _worker(args) -> tuple[int, int]:
    out_dir, shard, config, source = args
    return shard, _shard_function(source)(out_dir, shard, config)


def generate(out_dir: str, num_examples: int, workers: int = 1,
             config: DatasetConfig = DatasetConfig(), max_seconds: float | None = None,
             progress: bool = True, allow_held_out: bool = False,
             source: str = "grasps") -> dict:
    """Shards 0, 1, ... of `source` (SOURCES: "grasps" = hierarchical grasp sampling,
    "pipeline" = pipeline_examples.py) until >= num_examples examples of it exist (or
    max_seconds has passed, finishing the shards in flight). Existing shards count and
    are kept (resume)."""
    import time
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm import tqdm

    check_hands(config.hands, allow_held_out)
    _shard_function(source)   # an unknown source: InvalidInput before any process starts
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    total, shard, counts = 0, 0, {}
    while shard_path(out, shard, source).exists():  # resume: count what is there
        counts[shard] = int(np.load(shard_path(out, shard, source))["K"].shape[0])
        total += counts[shard]
        shard += 1
    bar = tqdm(total=num_examples, initial=min(total, num_examples), unit="ex",
               disable=not progress, desc=f"dataset ({source})")
    with ProcessPoolExecutor(max_workers=max(1, int(workers))) as pool:
        pending = set()
        while True:
            timed_out = max_seconds is not None and time.perf_counter() - start > max_seconds
            while not timed_out and total < num_examples and len(pending) < max(1, workers):
                pending.add(pool.submit(_worker, (str(out), shard, config, source)))
                shard += 1
            if not pending:
                break
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                s, n = fut.result()
                counts[s] = n
                total += n
                bar.update(min(n, max(0, num_examples - bar.n)))
            if total >= num_examples:
                for fut in pending:
                    s, n = fut.result()
                    counts[s] = n
                    total += n
                break
    bar.close()
    return {"source": source, "examples": total, "shards": len(counts),
            "seconds": time.perf_counter() - start}


def load_dataset(data_dir: str) -> dict:
    """Every shard of a directory (both sources) concatenated; example `object` rows
    re-indexed. Adds `pipeline` [E] bool: the example comes from pipeline_examples.py
    (its wrench is the task's, not a function of sampled forces)."""
    files = [(f, source == "pipeline") for source, prefix in SOURCES.items()
             for f in sorted(Path(data_dir).glob(f"{prefix}_*.npz"))]
    if not files:
        raise InvalidInput(f"no shard files ({', '.join(p + '_*.npz' for p in SOURCES.values())})"
                           f" in {data_dir}", data=str(data_dir))
    parts = []
    for f, from_pipeline in files:
        part = dict(np.load(f))
        part["pipeline"] = np.full(len(part["K"]), from_pipeline)
        parts.append(part)
    out, offset = {}, 0
    for p in parts:
        p["object"] = p["object"] + offset
        offset += len(p["points"])
    for key in parts[0]:
        out[key] = np.concatenate([p[key] for p in parts])
    return out
