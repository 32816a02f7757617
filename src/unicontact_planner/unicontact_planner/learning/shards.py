"""The training set's shard format (dataset.py writes it, train.py reads it). One shard
is one .npz file, written to a temporary name and then renamed: it exists complete or
not at all. Arrays (O objects, E examples, N points, KMAX = 4 contacts, QMAX = 32
configuration entries; float32 unless noted):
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
