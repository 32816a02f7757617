"""NetworkInitializer: UniContactNet proposals for the pipeline (proposals/initializers.py "network").

    init = NetworkInitializer(robot)        # robot: RobotModel (or None, see below)
    init.propose(cloud, regions, region_set, wrench, num_proposals, rng)
        -> [array [K] of cloud indices], the i-th inside region region_set[i]
Tuple 0 is the greedy selection; the others are sampled from the network's distribution
(Gumbel-max with a seed drawn from `rng`), duplicates dropped. With `candidates` > 0,
that many tuples are drawn and the proposals are the best of them by wrench residual
(residual_ranking.rank_by_residual: tuples that already produce the wrench first, in the
network's order): the network has not learned wrench feasibility well (docs/learning.md),
the force QP checks it in ~0.5 ms per tuple. candidates=0 gives the network's raw tuples.
Clouds larger than `max_points` are subsampled (seeded; every region of the set keeps
points), which also bounds the time per region set. Per-cloud work (subsample, FPS, ball
query, interpolation weights) is cached for the last cloud, so the region sets of one
synthesis call share it. Without a robot, the tokens of all training hands together are
used (a robot-agnostic proposal; the pipeline should pass its robot).
Weights: learning/weights/unicontact_net.pt (bundled), or `weights=` a checkpoint path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from unicontact_perception.errors import InvalidInput

from .residual_ranking import rank_by_residual
from ..learning.model import UniContactNet
from ..learning.robot_features import SCALE, PointCloudAE, robot_tokens

WEIGHTS = Path(__file__).resolve().parents[1] / "learning" / "weights" / "unicontact_net.pt"
_LOADED: dict[str, tuple] = {}


def load_weights(path: str | Path = WEIGHTS) -> tuple[PointCloudAE, UniContactNet, dict]:
    """(autoencoder, network, checkpoint dict) from a weights / checkpoint file (cached)."""
    key = str(Path(path).resolve())
    if key not in _LOADED:
        if not Path(path).exists():
            raise ImportError(f"no trained weights at {path} (run `unicontact train "
                              "--from-scratch`, docs/learning.md)")
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        ae = PointCloudAE()
        ae.load_state_dict(ckpt["ae"])
        net = UniContactNet(**ckpt["net_config"])
        net.load_state_dict(ckpt["net"])
        _LOADED[key] = (ae.eval(), net.eval(), ckpt)
    return _LOADED[key]


class NetworkInitializer:
    name = "network"

    def __init__(self, robot=None, weights: str | Path | None = None, max_points: int = 512,
                 threads: int | None = 1, candidates: int = 12) -> None:
        self.ae, self.net, self.ckpt = load_weights(weights or WEIGHTS)
        self.max_points = int(max_points)
        self.candidates = int(candidates)
        self.threads = threads
        self._tokens_cache: dict[str, torch.Tensor] = {}
        self._cloud_key = None
        self._cloud_state: dict = {}
        self.set_robot(robot)

    def set_robot(self, robot) -> None:
        """Use this RobotModel's feature tokens (None: every training hand's together)."""
        from ..robots import load_robot

        if robot is None:
            name = "+".join(self.ckpt["hands"])
            if name not in self._tokens_cache:
                self._tokens_cache[name] = torch.cat(
                    [robot_tokens(self.ae, load_robot(h)) for h in self.ckpt["hands"]])
        else:
            name = f"{robot.name}@{id(robot)}"
            if name not in self._tokens_cache:
                self._tokens_cache[name] = robot_tokens(self.ae, robot)
        self.robot = robot
        self.tokens = self._tokens_cache[name]

    def _prepare(self, cloud, regions, rng_seed: int) -> dict:
        key = (id(cloud), id(regions), cloud.num_points)
        if key != self._cloud_key:
            n = cloud.num_points
            if n > self.max_points:
                rng = np.random.default_rng(rng_seed)
                keep = rng.choice(n, self.max_points, replace=False)
                # every region keeps >= 8 points (or all it has)
                extra = [rng.permutation(regions.members(r))[:8]
                         for r in range(regions.num_regions)]
                keep = np.unique(np.concatenate([keep, *extra]))
            else:
                keep = np.arange(n)
            xyz = torch.as_tensor(SCALE * (cloud.points[keep] - cloud.com), dtype=torch.float32)[None]
            self._cloud_state = dict(
                keep=keep, xyz=xyz, labels=torch.as_tensor(regions.labels[keep])[None],
                normals=torch.as_tensor(cloud.normals[keep], dtype=torch.float32)[None],
                geometry=self.net.geometry(xyz))
            self._cloud_key = key
        return self._cloud_state

    def propose(self, cloud, regions, region_set, wrench, num_proposals, rng):
        region_set = tuple(int(r) for r in region_set)
        if not region_set or any(r < 0 or r >= regions.num_regions for r in region_set):
            raise InvalidInput(f"region set {region_set} does not index the "
                               f"{regions.num_regions} regions")
        w = np.asarray(wrench, dtype=np.float64).reshape(-1)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise InvalidInput("target wrench must be 6 finite numbers")
        num = max(1, int(num_proposals))
        seed = int(rng.integers(2**31))
        old_threads = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(self.threads)
        try:
            with torch.no_grad():
                st = self._prepare(cloud, regions, seed)
                labels = st["labels"]
                set_mask = torch.isin(labels, torch.as_tensor(region_set))
                tok = self.tokens[None]
                h = self.net.encode(st["xyz"], st["normals"],
                                    torch.as_tensor(w, dtype=torch.float32)[None], set_mask, tok,
                                    torch.ones(1, len(self.tokens), dtype=torch.bool),
                                    st["geometry"])
                B = max(num, self.candidates)
                gen = torch.Generator().manual_seed(seed)
                picks = self.net.select(h, st["xyz"].expand(B, -1, -1),
                                        labels.expand(B, -1), region_set, generator=gen,
                                        normals=st["normals"].expand(B, -1, -1))
        finally:
            torch.set_num_threads(old_threads)
        out, seen = [], set()
        for row in picks.numpy():
            idx = st["keep"][row].astype(np.int64)
            if tuple(idx) not in seen:
                seen.add(tuple(idx))
                out.append(idx)
        if self.candidates <= 0:
            return out[:num]
        return rank_by_residual(cloud, out, w, num)
