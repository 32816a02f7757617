"""The training set (paper §4): sharded .npz files of procedural grasps, resumable.

One shard = `objects_per_shard` objects, each with its cloud and segmentation and the
grasps sampled on it (grasps.py) by one training hand. Shard file `shard_XXXXX.npz`
(written to a temporary name, then renamed: a shard either exists complete or not at all,
so an interrupted run resumes by skipping existing shards). Arrays (O objects, E examples,
N points, KMAX = 4 contacts, QMAX = 32 configuration entries; float32 unless noted):
    points [O,N,3] m, normals [O,N,3] inward, labels [O,N] int16 (S regions), object_kind
    [O] str, object_size [O] m,
    object [E] int32 (row of the object), hand [E] str, K [E] int8,
    palm_pose [E,7] (x y z qx qy qz qw, object frame), joints [E,QMAX] (pinocchio q,
    zero padded; q[:7] = palm pose), nq [E], contact_index [E,KMAX] int32 (-1 padded),
    contact_points [E,KMAX,3] m (cloud points), fingertips [E,KMAX,3] m (FK pad centres),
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


def shard_path(out_dir: Path, shard: int) -> Path:
    return Path(out_dir) / f"shard_{shard:05d}.npz"


def generate_shard(out_dir: str, shard: int, config: DatasetConfig) -> int:
    """Write one shard (skipped if it exists); returns its number of examples."""
    from unicontact_perception.segmentation import SegmentationConfig, segment

    from ..robots import load_robot
    from .grasps import HandSampler, sample_grasps
    from .objects import KINDS, TrainingObject, hand_scaled_size

    path = shard_path(Path(out_dir), shard)
    if path.exists():
        return int(np.load(path)["K"].shape[0])
    rng = np.random.default_rng([config.seed, shard])
    objs: dict[str, list] = {k: [] for k in ("points", "normals", "labels", "object_kind",
                                             "object_size")}
    ex: dict[str, list] = {k: [] for k in ("object", "hand", "K", "palm_pose", "joints", "nq",
                                           "contact_index", "contact_points", "fingertips",
                                           "fingers", "forces", "wrench")}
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
        if not grasps:
            continue
        row = len(objs["points"])
        for key, value in (("points", cloud.points), ("normals", cloud.normals),
                           ("labels", regions.labels.astype(np.int16)),
                           ("object_kind", kind), ("object_size", size)):
            objs[key].append(value)
        for g in grasps:
            K = len(g.contact_indices)
            pad = lambda a, fill=0.0: np.concatenate(  # noqa: E731
                [a, np.full((KMAX - K, *a.shape[1:]), fill, dtype=a.dtype)])
            joints = np.zeros(QMAX)
            joints[:len(g.q)] = g.q
            ex["object"].append(row)
            ex["hand"].append(hand_name)
            ex["K"].append(K)
            ex["palm_pose"].append(g.q[:7])
            ex["joints"].append(joints)
            ex["nq"].append(len(g.q))
            ex["contact_index"].append(pad(g.contact_indices.astype(np.int32), -1))
            ex["contact_points"].append(pad(cloud.points[g.contact_indices]))
            ex["fingertips"].append(pad(g.tips))
            ex["fingers"].append(pad(g.fingers.astype(np.int8), -1))
            ex["forces"].append(pad(g.forces))
            ex["wrench"].append(g.wrench)
    arrays = {}
    for key, values in {**objs, **ex}.items():
        arr = np.asarray(values)
        if arr.dtype == np.float64:
            arr = arr.astype(np.float32)
        if key in ("object_kind", "hand"):
            arr = np.asarray(values, dtype="U16")
        arrays[key] = arr
    if not ex["K"]:  # keep the shard (resume skips it) with empty arrays of the right rank
        arrays = _empty(config)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return len(ex["K"])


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


def _worker(args) -> tuple[int, int]:
    out_dir, shard, config = args
    return shard, generate_shard(out_dir, shard, config)


def generate(out_dir: str, num_examples: int, workers: int = 1,
             config: DatasetConfig = DatasetConfig(), max_seconds: float | None = None,
             progress: bool = True, allow_held_out: bool = False) -> dict:
    """Shards 0, 1, ... until >= num_examples examples exist (or max_seconds has passed,
    finishing the shards in flight). Existing shards count and are kept (resume)."""
    import time
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm import tqdm

    check_hands(config.hands, allow_held_out)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    total, shard, counts = 0, 0, {}
    while shard_path(out, shard).exists():  # resume: count what is there
        counts[shard] = int(np.load(shard_path(out, shard))["K"].shape[0])
        total += counts[shard]
        shard += 1
    bar = tqdm(total=num_examples, initial=min(total, num_examples), unit="ex",
               disable=not progress, desc="dataset")
    with ProcessPoolExecutor(max_workers=max(1, int(workers))) as pool:
        pending = set()
        while True:
            timed_out = max_seconds is not None and time.perf_counter() - start > max_seconds
            while not timed_out and total + 0 < num_examples and len(pending) < max(1, workers):
                pending.add(pool.submit(_worker, (str(out), shard, config)))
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
    return {"examples": total, "shards": len(counts), "seconds": time.perf_counter() - start}


def load_dataset(data_dir: str) -> dict:
    """All shards of a directory concatenated; example `object` rows re-indexed."""
    files = sorted(Path(data_dir).glob("shard_*.npz"))
    if not files:
        raise InvalidInput(f"no shard_*.npz files in {data_dir}", data=str(data_dir))
    parts = [dict(np.load(f)) for f in files]
    out, offset = {}, 0
    for p in parts:
        p["object"] = p["object"] + offset
        offset += len(p["points"])
    for key in parts[0]:
        out[key] = np.concatenate([p[key] for p in parts])
    return out
