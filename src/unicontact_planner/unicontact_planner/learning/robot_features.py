"""Robot feature (paper §3.2): a point-cloud autoencoder over the robot's surface.

The robot is seen through its point cloud (RobotModel.robot_cloud, palm at the identity)
at its 2n+1 feature configurations (all joints mid-range, then each joint at its lower and
upper limit). The encoder (shared point MLP + max pool, PointNet) embeds each cloud into a
latent vector; the 2n+1 latents are the robot's feature tokens (keys/values of the
decoder's attention) and their max is the one robot vector. The decoder (MLP to P points)
exists to train the encoder: loss = symmetric Chamfer distance (mean squared nearest
neighbour distance both ways, in network units = 10 x metres).
Training clouds: the training hands at random configurations and their feature
configurations; m_allegro never (its clouds are the held-out test, with unseen random
configurations of the training hands).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .pointnet2 import mlp

SCALE = 10.0          # network units per metre
ROBOT_POINTS = 256    # points per robot cloud
LATENT = 64


def chamfer(a: torch.Tensor, b: torch.Tensor, squared: bool = True) -> torch.Tensor:
    """Symmetric Chamfer distance [B] between clouds a [B,P,3] and b [B,Q,3]."""
    d = torch.cdist(a, b)
    if squared:
        d = d ** 2
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


class PointCloudAE(nn.Module):
    def __init__(self, latent: int = LATENT, points: int = ROBOT_POINTS, width: int = 128):
        super().__init__()
        self.points = points
        self.point_mlp = mlp([3, 64, 128, width])
        self.to_latent = nn.Linear(width, latent)
        self.decoder = nn.Sequential(mlp([latent, 256, 256]), nn.Linear(256, points * 3))

    def encode(self, clouds: torch.Tensor) -> torch.Tensor:
        """clouds [B,P,3] (network units) -> latents [B,latent]."""
        return self.to_latent(self.point_mlp(clouds).max(dim=1).values)

    def forward(self, clouds: torch.Tensor) -> torch.Tensor:
        z = self.encode(clouds)
        return self.decoder(z).view(-1, self.points, 3)


def random_clouds(robot, count: int, rng: np.random.Generator, n: int = ROBOT_POINTS
                  ) -> np.ndarray:
    """[count,n,3] clouds [network units] at random joint configurations, palm at identity."""
    return np.stack([SCALE * robot.robot_cloud(robot.random_configuration(rng), n, rng)
                     for _ in range(count)]).astype(np.float32)


def feature_clouds(robot, n: int = ROBOT_POINTS) -> np.ndarray:
    """[2n+1, n, 3] clouds [network units] at the feature configurations (deterministic)."""
    return np.stack([SCALE * robot.robot_cloud(q, n)
                     for q in robot.feature_configurations()]).astype(np.float32)


def medoid_baseline(train: np.ndarray, test: np.ndarray, candidates: int = 24) -> float:
    """Trivial baseline: the one training cloud (of `candidates` random ones) with the
    lowest mean Chamfer to the training set, compared with every test cloud (mean)."""
    rng = np.random.default_rng(0)
    cand = torch.from_numpy(train[rng.choice(len(train), min(candidates, len(train)),
                                             replace=False)])
    ref = torch.from_numpy(train[rng.choice(len(train), min(96, len(train)), replace=False)])
    scores = [float(chamfer(c.expand(len(ref), -1, -1), ref).mean()) for c in cand]
    best = cand[int(np.argmin(scores))]
    t = torch.from_numpy(test)
    return float(chamfer(best.expand(len(t), -1, -1), t).mean())


def evaluate_ae(model: PointCloudAE, clouds: np.ndarray) -> float:
    """Mean squared Chamfer [network units^2] of the model's reconstructions."""
    model.eval()
    with torch.no_grad():
        x = torch.from_numpy(clouds)
        return float(chamfer(model(x), x).mean())


def train_autoencoder(hands=("allegro", "panda_hand", "kinova_kg3"), clouds_per_hand: int = 300,
                      steps: int = 800, batch: int = 16, seed: int = 0, device: str = "cpu",
                      progress: bool = True, held_out=("m_allegro",)) -> tuple[PointCloudAE, dict]:
    """Train the autoencoder; report held-out Chamfer vs the medoid baseline."""
    from tqdm import tqdm

    from ..robots import load_robot

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train, test = [], []
    for h in hands:
        robot = load_robot(h)
        train += [random_clouds(robot, clouds_per_hand, rng), feature_clouds(robot)]
        test.append(random_clouds(robot, 16, np.random.default_rng([seed, 99])))
    train_arr = np.concatenate(train)
    test_seen = np.concatenate(test)
    test_unseen = np.concatenate([feature_clouds(load_robot(h)) for h in held_out])
    model = PointCloudAE().to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    data = torch.from_numpy(train_arr).to(device)
    for _ in tqdm(range(steps), desc="robot autoencoder", disable=not progress):
        model.train()
        x = data[torch.randint(len(data), (batch,), device=device)]
        loss = chamfer(model(x), x).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model = model.cpu()
    stats = {"train_clouds": int(len(train_arr)),
             "chamfer_unseen_configs": evaluate_ae(model, test_seen),
             "chamfer_held_out_robot": evaluate_ae(model, test_unseen),
             "baseline_unseen_configs": medoid_baseline(train_arr, test_seen),
             "baseline_held_out_robot": medoid_baseline(train_arr, test_unseen),
             "units": "squared Chamfer, (10 x m)^2; x 1e4 mm^2"}
    return model, stats


def robot_tokens(model: PointCloudAE, robot) -> torch.Tensor:
    """The robot's feature tokens [2n+1, latent] (encoder of the feature clouds)."""
    model.eval()
    with torch.no_grad():
        return model.encode(torch.from_numpy(feature_clouds(robot)))
