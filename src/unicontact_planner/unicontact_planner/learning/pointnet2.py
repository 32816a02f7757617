"""PointNet++ pieces in plain PyTorch (Qi et al. 2017): no custom CUDA ops.

Shapes: B batch, N points, M centroids, k neighbours, C channels.
Order independence: farthest point sampling starts at the point farthest from the cloud's
centroid (not at index 0) and the ball query takes the k nearest points within the
radius (not the first k in memory), so permuting the input points permutes nothing but
ties. Points outside the radius are replaced by the nearest one (the centroid itself).
"""

from __future__ import annotations

import torch
from torch import nn


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Indices [B,M] of M farthest-point samples of xyz [B,N,3]."""
    B, N, _ = xyz.shape
    m = min(int(m), N)
    idx = torch.zeros(B, m, dtype=torch.long, device=xyz.device)
    centre = xyz.mean(dim=1, keepdim=True)
    far = torch.argmax(((xyz - centre) ** 2).sum(-1), dim=1)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    rows = torch.arange(B, device=xyz.device)
    for i in range(m):
        idx[:, i] = far
        d = ((xyz - xyz[rows, far][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = torch.argmax(dist, dim=1)
    return idx


def gather_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """values [B,N,C] at idx [B,...] -> [B,...,C]."""
    B = values.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(values, 1, flat[..., None].expand(-1, -1, values.shape[-1]))
    return out.reshape(*idx.shape, values.shape[-1])


def ball_query(radius: float, k: int, xyz: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Indices [B,M,k] of the k nearest points of xyz [B,N,3] to each centre [B,M,3]
    within `radius`; slots beyond the radius repeat the nearest point."""
    d = torch.cdist(centres, xyz)                                  # [B,M,N]
    k = min(int(k), xyz.shape[1])
    dist, idx = torch.topk(d, k, dim=-1, largest=False)            # sorted ascending
    return torch.where(dist <= radius, idx, idx[..., :1].expand_as(idx))


def mlp(channels: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        layers.append(nn.Linear(channels[i], channels[i + 1]))
        if i < len(channels) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """FPS centroids, ball-query groups, shared MLP on [relative xyz / radius, features],
    max over each group. num_centroids None = one group of every point (global)."""

    def __init__(self, num_centroids: int | None, radius: float, k: int, in_ch: int,
                 channels: list[int]) -> None:
        super().__init__()
        self.m, self.radius, self.k = num_centroids, float(radius), int(k)
        self.mlp = mlp([in_ch + 3, *channels])

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor,
                geometry: tuple[torch.Tensor, torch.Tensor] | None = None):
        """xyz [B,N,3], feats [B,N,C]; geometry = (centre idx [B,M], group idx [B,M,k])
        precomputed by `geometry()` (it depends on xyz only). -> (new_xyz, new_feats)."""
        if self.m is None:
            rel = xyz - xyz.mean(dim=1, keepdim=True)
            h = self.mlp(torch.cat([rel / self.radius, feats], -1)).max(dim=1).values
            return xyz.mean(dim=1, keepdim=True), h[:, None, :]
        centre_idx, group_idx = geometry if geometry is not None else self.geometry(xyz)
        centres = gather_points(xyz, centre_idx)
        rel = (gather_points(xyz, group_idx) - centres[:, :, None, :]) / self.radius
        h = self.mlp(torch.cat([rel, gather_points(feats, group_idx)], -1))
        return centres, h.max(dim=2).values

    def geometry(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        centre_idx = farthest_point_sample(xyz, self.m)
        centres = gather_points(xyz, centre_idx)
        return centre_idx, ball_query(self.radius, self.k, xyz, centres)


def interpolation_weights(xyz: torch.Tensor, coarse: torch.Tensor, k: int = 3):
    """Inverse-distance weights [B,N,k] and indices [B,N,k] of the k nearest coarse points."""
    d = torch.cdist(xyz, coarse)
    k = min(k, coarse.shape[1])
    dist, idx = torch.topk(d, k, dim=-1, largest=False)
    w = 1.0 / (dist + 1e-8)
    return w / w.sum(-1, keepdim=True), idx


class FeaturePropagation(nn.Module):
    """Coarse features interpolated to the fine points (3-NN inverse distance), concatenated
    with the fine skip features, shared MLP."""

    def __init__(self, in_ch: int, channels: list[int]) -> None:
        super().__init__()
        self.mlp = mlp([in_ch, *channels])

    def forward(self, fine_feats, coarse_feats, weights_idx):
        w, idx = weights_idx
        up = (gather_points(coarse_feats, idx) * w[..., None]).sum(dim=2)
        return self.mlp(torch.cat([fine_feats, up], -1))
