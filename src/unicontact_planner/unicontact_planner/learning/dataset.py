"""The training set (paper §4): sharded .npz files of procedural grasps, resumable.

Two sources, one format. "grasps": one shard = `objects_per_shard` objects, each with its
cloud and segmentation and the grasps sampled on it (grasps.py) by one training hand,
file `shard_XXXXX.npz`. "pipeline": bench-style tasks the pipeline solved
(pipeline_examples.py), file `pipeline_XXXXX.npz`. Shards are written to a temporary
name, then renamed: a shard either exists complete or not at all, so an interrupted run
resumes by skipping existing shards. Arrays (O objects, E examples,
N points, KMAX = 4 contacts, QMAX = 32 configuration entries; float32 unless noted):
    points [O,N,3] m, normals [O,N,3] inward, labels [O,N] int16 (S regions), object_kind
    [O] str, object_size [O] m,
    object [E] int32 (row of the object), hand [E] str, K [E] int8,
    palm_pose [E,7] (x y z qx qy qz qw, object frame), joints [E,QMAX] (pinocchio q,
    zero padded; q[:7] = palm pose), nq [E], contact_index [E,KMAX] int32 (-1 padded),
    contact_points [E,KMAX,3] m (cloud points), fingertips [E,KMAX,3] m (FK pad centres;
    pipeline examples: the solution's contact points),
    fingers [E,KMAX] int8 (index into robot.contact_frames), forces [E,KMAX,3] N (world),
    wrench [E,6] (sum of forces and torques about the com = origin) [N; N m].
The unseen hand (m_allegro) is refused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from unicontact_perception.errors import InvalidInput

TRAIN_HANDS = ("allegro", "panda_hand", "kinova_kg3")
HELD_OUT_HANDS = ("m_allegro",)
CONTACT_COUNTS = {"panda_hand": (2,), "kinova_kg3": (2, 3), "allegro": (2, 3), "m_allegro": (2, 3)}
KMAX, QMAX = 4, 32


@dataclass(frozen=True)
class DatasetConfig:
    hands: tuple[str, ...] = TRAIN_HANDS
    num_points: int = 1024
    num_regions: int = 16
    objects_per_shard: int = 8
    seed: int = 0


def check_hands(hands, allow_held_out: bool = False) -> tuple[str, ...]:
    """Validated training hands (m_allegro only with allow_held_out: evaluation sets)."""
    hands = tuple(hands)
    bad = [h for h in hands if h in HELD_OUT_HANDS]
    if bad and not allow_held_out:
        raise InvalidInput(f"{bad} is the unseen hand: it is never in the training data",
                           hands=list(hands))
    unknown = [h for h in hands if h not in CONTACT_COUNTS]
    if unknown or not hands:
        raise InvalidInput(f"hands must be among {tuple(CONTACT_COUNTS)}, got {list(hands)}")
    return hands


SOURCES = {"grasps": "shard", "pipeline": "pipeline"}  # data source -> shard file prefix


def shard_path(out_dir: Path, shard: int, source: str = "grasps") -> Path:
    return Path(out_dir) / f"{SOURCES[source]}_{shard:05d}.npz"


class ShardWriter:
    """Collects objects (cloud, segmentation) and their grasps (grasps.Grasp), then writes
    one shard atomically with the arrays of the module docstring."""

    def __init__(self, config: DatasetConfig) -> None:
        self.config = config
        self.objs: dict[str, list] = {k: [] for k in ("points", "normals", "labels",
                                                      "object_kind", "object_size")}
        self.ex: dict[str, list] = {k: [] for k in (
            "object", "hand", "K", "palm_pose", "joints", "nq", "contact_index",
            "contact_points", "fingertips", "fingers", "forces", "wrench")}

    def add(self, points, normals, labels, kind: str, size: float, hand: str, grasps) -> None:
        """One object [N] points with its grasps (all on `hand`); nothing without grasps."""
        if not grasps:
            return
        row = len(self.objs["points"])
        for key, value in (("points", points), ("normals", normals),
                           ("labels", np.asarray(labels).astype(np.int16)),
                           ("object_kind", kind), ("object_size", size)):
            self.objs[key].append(value)
        for g in grasps:
            K = len(g.contact_indices)
            pad = lambda a, fill=0.0: np.concatenate(  # noqa: E731
                [a, np.full((KMAX - K, *a.shape[1:]), fill, dtype=a.dtype)])
            joints = np.zeros(QMAX)
            joints[:len(g.q)] = g.q
            for key, value in (
                    ("object", row), ("hand", hand), ("K", K), ("palm_pose", g.q[:7]),
                    ("joints", joints), ("nq", len(g.q)),
                    ("contact_index", pad(np.asarray(g.contact_indices, np.int32), -1)),
                    ("contact_points", pad(np.asarray(points)[g.contact_indices])),
                    ("fingertips", pad(g.tips)),
                    ("fingers", pad(np.asarray(g.fingers, np.int8), -1)),
                    ("forces", pad(g.forces)), ("wrench", g.wrench)):
                self.ex[key].append(value)

    def save(self, path: Path) -> int:
        """Write the shard (an empty one keeps its place for resume); its example count."""
        arrays = {}
        for key, values in {**self.objs, **self.ex}.items():
            arr = np.asarray(values)
            if arr.dtype == np.float64:
                arr = arr.astype(np.float32)
            if key in ("object_kind", "hand"):
                arr = np.asarray(values, dtype="U16")
            arrays[key] = arr
        if not self.ex["K"]:
            arrays = _empty(self.config)
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
        return len(self.ex["K"])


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


def _empty(config: DatasetConfig) -> dict:
    n = config.num_points
    f = np.float32
    return dict(points=np.zeros((0, n, 3), f), normals=np.zeros((0, n, 3), f),
                labels=np.zeros((0, n), np.int16), object_kind=np.zeros(0, "U16"),
                object_size=np.zeros(0, f), object=np.zeros(0, np.int32),
                hand=np.zeros(0, "U16"), K=np.zeros(0, np.int64), palm_pose=np.zeros((0, 7), f),
                joints=np.zeros((0, QMAX), f), nq=np.zeros(0, np.int64),
                contact_index=np.zeros((0, KMAX), np.int32),
                contact_points=np.zeros((0, KMAX, 3), f), fingertips=np.zeros((0, KMAX, 3), f),
                fingers=np.zeros((0, KMAX), np.int8), forces=np.zeros((0, KMAX, 3), f),
                wrench=np.zeros((0, 6), f))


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
