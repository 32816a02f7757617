"""UniContactNet (paper §3.2): which point of each region of a region set to touch.

Encoder: PointNet++ set abstraction over per-point inputs
    [xyz * SCALE (3), inward normal (3), target wrench direction (6, repeated), mask (1)]
(mask = the point lies in a region of the set; all zeros in the whole-cloud ablation),
levels N (512) -> 128 -> 32 -> global, then feature propagation back to every point ([B,N,D]).
Decoder: multi-head cross attention, object point features as queries, the robot's
feature tokens (robot_features.py, one per feature configuration, padded + masked) as keys
and values. Selection, one contact per step k (the k-th region of the set): a score per
point from [its feature, a context of the points already chosen (mean feature, count),
its distance to the nearest chosen point, its in-region bit]; points outside region k
(and points already chosen) are masked out, so the selected point is always in its
region. Training: teacher forcing with the dataset's contacts; loss = cross entropy
against a soft target (a Gaussian of SIGMA around the true contact, restricted to the
region), averaged over steps (docs/learning.md).
"""

from __future__ import annotations

import torch
from torch import nn

from .attention import CrossAttention
from .pointnet2 import FeaturePropagation, SetAbstraction, interpolation_weights, mlp
from .robot_features import LATENT, SCALE

POINT_IN = 13
SIGMA = 0.05          # soft-target width [network units] = 5 mm
FAR = 2.0             # distance feature when nothing is chosen yet [network units]
TORQUE_LENGTH = 0.1   # [m]: torque / TORQUE_LENGTH is comparable with force


def wrench_direction(wrench: torch.Tensor) -> torch.Tensor:
    """[B,6] -> unit [B,6] of (force, torque / 0.1 m): only the direction matters here."""
    w = torch.cat([wrench[:, :3], wrench[:, 3:] / TORQUE_LENGTH], dim=1)
    return w / w.norm(dim=1, keepdim=True).clamp_min(1e-9)


class UniContactNet(nn.Module):
    def __init__(self, dim: int = 64, heads: int = 4, use_regions: bool = True,
                 latent: int = LATENT) -> None:
        super().__init__()
        self.use_regions = use_regions
        self.config = dict(dim=dim, heads=heads, use_regions=use_regions, latent=latent)
        self.sa1 = SetAbstraction(128, 0.25, 16, POINT_IN, [32, 32, 64])
        self.sa2 = SetAbstraction(32, 0.6, 16, 64, [64, 64, 128])
        self.sa3 = SetAbstraction(None, 1.0, 0, 128, [128, 256])
        self.fp2 = FeaturePropagation(64 + 128 + 256, [128, 128])
        self.fp1 = FeaturePropagation(POINT_IN + 128, [64, dim])
        self.tokens = nn.Linear(latent, dim)
        self.attend = CrossAttention(dim, heads)
        self.context = mlp([dim + 1, dim])
        self.score = nn.Sequential(mlp([2 * dim + 2, 64, 32]), nn.Linear(32, 1))

    # ----- encoder ------------------------------------------------------------------
    def geometry(self, xyz: torch.Tensor) -> dict:
        """Everything that depends on the points only (cacheable per cloud)."""
        g1 = self.sa1.geometry(xyz)
        from .pointnet2 import gather_points
        l1 = gather_points(xyz, g1[0])
        g2 = self.sa2.geometry(l1)
        l2 = gather_points(l1, g2[0])
        return dict(g1=g1, g2=g2, up2=interpolation_weights(l1, l2),
                    up1=interpolation_weights(xyz, l1))

    def encode(self, xyz, normals, wrench, set_mask, robot_tokens, token_mask, geometry=None):
        """xyz [B,N,3] (network units), normals [B,N,3], wrench [B,6] (N, N m), set_mask
        [B,N] bool, robot_tokens [B,T,latent], token_mask [B,T] -> features [B,N,D]."""
        B, N, _ = xyz.shape
        geometry = geometry or self.geometry(xyz)
        mask = set_mask.to(xyz.dtype) if self.use_regions else torch.zeros_like(xyz[..., 0])
        w = wrench_direction(wrench)[:, None, :].expand(B, N, 6)
        f0 = torch.cat([xyz, normals, w, mask[..., None]], -1)
        l1, f1 = self.sa1(xyz, f0, geometry["g1"])
        l2, f2 = self.sa2(l1, f1, geometry["g2"])
        _, g = self.sa3(l2, f2)
        h1 = self.fp2(torch.cat([f1, g.expand(-1, f1.shape[1], -1)], -1), f2, geometry["up2"])
        h0 = self.fp1(f0, h1, geometry["up1"])
        return self.attend(h0, self.tokens(robot_tokens), token_mask)

    # ----- selection ----------------------------------------------------------------
    def step_logits(self, h, xyz, region_mask, chosen, dmin=None):
        """Scores [B,N] for the next contact; region_mask [B,N] bool (allowed points),
        chosen [B,N] bool (already selected), dmin [B,N] distance to the nearest chosen
        point (`update_distance`; None = computed here). Disallowed points get -inf; a
        row whose region is exhausted may repeat a chosen point of the region."""
        count = chosen.sum(1, keepdim=True).to(h.dtype)
        mean = (h * chosen[..., None]).sum(1) / count.clamp_min(1.0)
        ctx = self.context(torch.cat([mean, count], -1))
        if dmin is None:
            big = torch.full_like(xyz[..., 0], 1e6)
            d = torch.cdist(xyz, xyz)
            dmin = torch.where(chosen[:, None, :], d, big[:, None, :]).min(-1).values
        dmin = dmin.clamp(max=FAR)
        x = torch.cat([h, ctx[:, None].expand_as(h), dmin[..., None],
                       region_mask[..., None].to(h.dtype)], -1)
        logits = self.score(x).squeeze(-1)
        allowed = region_mask & ~chosen
        allowed = torch.where(allowed.any(1, keepdim=True), allowed, region_mask)
        return logits.masked_fill(~allowed, float("-inf"))

    @staticmethod
    def update_distance(dmin, xyz, idx, valid=None):
        """dmin [B,N] after choosing point idx [B] (rows where valid)."""
        rows = torch.arange(len(idx), device=xyz.device)
        d = (xyz - xyz[rows, idx][:, None]).norm(dim=-1)
        new = torch.minimum(dmin, d)
        return new if valid is None else torch.where(valid[:, None], new, dmin)

    def loss(self, h, xyz, labels, regions_seq, targets):
        """Teacher-forced soft cross entropy. labels [B,N] region per point, regions_seq
        [B,K] region of each step (-1 = padding), targets [B,K] point index (-1 pad)."""
        B, N = labels.shape
        chosen = torch.zeros(B, N, dtype=torch.bool, device=h.device)
        rows = torch.arange(B, device=h.device)
        total, steps = h.new_zeros(()), 0
        dmin = torch.full_like(xyz[..., 0], FAR)
        for k in range(regions_seq.shape[1]):
            valid = targets[:, k] >= 0
            if not valid.any():
                break
            if self.use_regions:
                region_mask = labels == regions_seq[:, k:k + 1]
            else:
                region_mask = torch.ones_like(labels, dtype=torch.bool)
            region_mask = region_mask | ~valid[:, None]
            logits = self.step_logits(h, xyz, region_mask, chosen, dmin)
            t = targets[:, k].clamp_min(0)
            dist2 = ((xyz - xyz[rows, t][:, None]) ** 2).sum(-1)
            soft = torch.exp(-dist2 / (2 * SIGMA ** 2)).masked_fill(~torch.isfinite(logits), 0.0)
            soft[rows, t] += 1e-6
            soft = soft / soft.sum(1, keepdim=True)
            logp = torch.log_softmax(logits, -1).masked_fill(~torch.isfinite(logits), 0.0)
            step_loss = -(soft * logp).sum(1)
            total = total + (step_loss * valid).sum() / valid.sum().clamp_min(1)
            steps += 1
            chosen = chosen.clone()
            chosen[rows[valid], t[valid]] = True
            dmin = self.update_distance(dmin, xyz, t, valid)
        return total / max(steps, 1)

    @torch.no_grad()
    def select(self, h, xyz, labels, region_set, generator=None, greedy_first: bool = True):
        """Sequential selection for a batch of proposals. region_set: list of K region ids
        (shared by the batch). Row 0 greedy (if greedy_first), others sampled (Gumbel-max
        with `generator`). Returns indices [B,K]."""
        B, N = labels.shape
        chosen = torch.zeros(B, N, dtype=torch.bool, device=h.device)
        rows = torch.arange(B, device=h.device)
        picks = []
        dmin = torch.full_like(xyz[..., 0], FAR)
        for r in region_set:
            mask = (labels == int(r)) if self.use_regions else torch.ones_like(labels, dtype=torch.bool)
            logits = self.step_logits(h, xyz, mask, chosen, dmin)
            if B > 1 or not greedy_first:
                u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype)
                gumbel = -torch.log(-torch.log(u.clamp(1e-12, 1 - 1e-12)))
                if greedy_first:
                    gumbel[0] = 0.0
                logits = logits + gumbel
            idx = logits.argmax(1)
            picks.append(idx)
            chosen = chosen.clone()
            chosen[rows, idx] = True
            dmin = self.update_distance(dmin, xyz, idx)
        return torch.stack(picks, 1)


def pad_tokens(token_list: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Robot token sets of different lengths -> [B,Tmax,latent] and mask [B,Tmax]."""
    T = max(len(t) for t in token_list)
    out = token_list[0].new_zeros(len(token_list), T, token_list[0].shape[1])
    mask = torch.zeros(len(token_list), T, dtype=torch.bool)
    for i, t in enumerate(token_list):
        out[i, :len(t)] = t
        mask[i, :len(t)] = True
    return out, mask


__all__ = ["UniContactNet", "pad_tokens", "wrench_direction", "SCALE"]
