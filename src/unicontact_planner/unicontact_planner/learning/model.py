"""UniContactNet (paper §3.2): which point of each region of a region set to touch.

Encoder: PointNet++ set abstraction over per-point inputs
    [xyz * SCALE (3), inward normal (3), target wrench direction (6, repeated), mask (1)]
(mask = the point lies in a region of the set; all zeros in the whole-cloud ablation),
levels N (512) -> 128 -> 32 -> global, then feature propagation back to every point ([B,N,D]).
Decoder: multi-head cross attention, object point features as queries, the robot's
feature tokens (robot_features.py, one per feature configuration, padded + masked) as keys
and values. Selection, one contact per step k (the k-th region of the set): a score per
point from [its feature, a context of the points already chosen (mean feature, count),
its distance to the nearest chosen point, its in-region bit, and with `pair_features` its
rigid-motion invariants relative to each of the first PAIR_SLOTS chosen points: distance,
normal cosine, offset along that point's normal]; points outside region k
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
PAIR_SLOTS = 3        # chosen points with explicit pair features (the dataset's KMAX - 1)
PAIR_FEATURES = 4     # per slot: distance, normal cosine, offset along its normal, present


def wrench_direction(wrench: torch.Tensor) -> torch.Tensor:
    """[B,6] -> unit [B,6] of (force, torque / 0.1 m): only the direction matters here."""
    w = torch.cat([wrench[:, :3], wrench[:, 3:] / TORQUE_LENGTH], dim=1)
    return w / w.norm(dim=1, keepdim=True).clamp_min(1e-9)


class UniContactNet(nn.Module):
    def __init__(self, dim: int = 64, heads: int = 4, use_regions: bool = True,
                 latent: int = LATENT, pair_features: bool = False) -> None:
        super().__init__()
        self.use_regions = use_regions
        self.pair_features = pair_features
        self.config = dict(dim=dim, heads=heads, use_regions=use_regions, latent=latent,
                           pair_features=pair_features)
        self.sa1 = SetAbstraction(128, 0.25, 16, POINT_IN, [32, 32, 64])
        self.sa2 = SetAbstraction(32, 0.6, 16, 64, [64, 64, 128])
        self.sa3 = SetAbstraction(None, 1.0, 0, 128, [128, 256])
        self.fp2 = FeaturePropagation(64 + 128 + 256, [128, 128])
        self.fp1 = FeaturePropagation(POINT_IN + 128, [64, dim])
        self.tokens = nn.Linear(latent, dim)
        self.attend = CrossAttention(dim, heads)
        self.context = mlp([dim + 1, dim])
        pairs = PAIR_SLOTS * PAIR_FEATURES if pair_features else 0
        self.score = nn.Sequential(mlp([2 * dim + 2 + pairs, 64, 32]), nn.Linear(32, 1))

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
    def point_scores(self, h: torch.Tensor) -> torch.Tensor:
        """The point-feature part of the score MLP's first layer, with its bias: [..,N,64].
        It does not depend on the step, so `select` computes it once per region set."""
        first = self.score[0][0]
        return nn.functional.linear(h, first.weight[:, :h.shape[-1]], first.bias)

    def step_logits(self, h, xyz, region_mask, chosen, dmin=None, point_part=None,
                    pairs=None, columns=None):
        """Scores [B,N] for the next contact; region_mask [B,N] bool (allowed points),
        chosen [B,N] bool (already selected), dmin [B,N] distance to the nearest chosen
        point (`update_distance`; None = computed here), point_part = point_scores(h)
        (None = computed here), pairs [B,N,PAIR_SLOTS*PAIR_FEATURES] (`update_pairs`; None =
        nothing chosen; used with pair_features), columns [M] (None = all): the only
        points scored, the others get -inf (select passes the points some row may take,
        so the MLP skips the rest of the cloud). h may be [1,N,D] for a batch that shares
        it. Disallowed points get -inf; a row whose region is exhausted may repeat a chosen
        point of the region. The score MLP sees [h, context, dmin, in-region(, pairs)]; its
        first layer is applied per block (the same sum as on the concatenation)."""
        count = chosen.sum(1, keepdim=True).to(h.dtype)
        mean = (h * chosen[..., None]).sum(1) / count.clamp_min(1.0)
        ctx = self.context(torch.cat([mean, count], -1))
        if dmin is None:
            big = torch.full_like(xyz[..., 0], 1e6)
            d = torch.cdist(xyz, xyz)
            dmin = torch.where(chosen[:, None, :], d, big[:, None, :]).min(-1).values
        dmin = dmin.clamp(max=FAR)
        D = h.shape[-1]
        weight = self.score[0][0].weight
        if point_part is None:
            point_part = self.point_scores(h)

        def at(t):
            return t if columns is None else t[:, columns]

        x = (at(point_part) + (ctx @ weight[:, D:2 * D].T)[:, None]
             + at(dmin)[..., None] * weight[:, 2 * D]
             + at(region_mask)[..., None].to(h.dtype) * weight[:, 2 * D + 1])
        if self.pair_features and pairs is not None:
            x = x + at(pairs) @ weight[:, 2 * D + 2:].T
        scores = self.score[1](self.score[0][1:](x)).squeeze(-1)
        if columns is None:
            logits = scores
        else:
            logits = scores.new_full(region_mask.shape, float("-inf"))
            logits[:, columns] = scores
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

    def _check_normals(self, normals) -> None:
        if self.pair_features and normals is None:
            raise ValueError("this UniContactNet has pair features: pass the points' normals")

    @staticmethod
    def update_pairs(pairs, xyz, normals, idx, slot: int, valid=None):
        """pairs [B,N,PAIR_SLOTS*PAIR_FEATURES] (None = zeros) with slot `slot` set to every
        point's features relative to chosen point idx [B] (rows where valid): distance
        (network units, at most FAR), cosine of the two inward normals, offset along the
        chosen point's normal (within +-FAR), 1. These are the rigid-motion invariants a
        hand template is matched on (proposals/hand_templates.py). Slots past PAIR_SLOTS are dropped."""
        B, N, _ = xyz.shape
        if pairs is None:
            pairs = xyz.new_zeros(B, N, PAIR_SLOTS * PAIR_FEATURES)
        if slot >= PAIR_SLOTS:
            return pairs
        rows = torch.arange(B, device=xyz.device)
        rel = xyz - xyz[rows, idx][:, None]
        n_c = normals[rows, idx][:, None]
        feats = torch.stack([rel.norm(dim=-1).clamp(max=FAR), (normals * n_c).sum(-1),
                             (rel * n_c).sum(-1).clamp(-FAR, FAR),
                             torch.ones_like(rel[..., 0])], -1)
        if valid is not None:
            feats = feats * valid[:, None, None].to(feats.dtype)
        start = slot * PAIR_FEATURES
        return torch.cat([pairs[..., :start], feats, pairs[..., start + PAIR_FEATURES:]], -1)

    def loss(self, h, xyz, labels, regions_seq, targets, normals=None):
        """Teacher-forced soft cross entropy. labels [B,N] region per point, regions_seq
        [B,K] region of each step (-1 = padding), targets [B,K] point index (-1 pad);
        normals [B,N,3] (needed with pair_features)."""
        self._check_normals(normals)
        B, N = labels.shape
        chosen = torch.zeros(B, N, dtype=torch.bool, device=h.device)
        rows = torch.arange(B, device=h.device)
        total, steps = h.new_zeros(()), 0
        dmin = torch.full_like(xyz[..., 0], FAR)
        pairs = None
        for k in range(regions_seq.shape[1]):
            valid = targets[:, k] >= 0
            if not valid.any():
                break
            if self.use_regions:
                region_mask = labels == regions_seq[:, k:k + 1]
            else:
                region_mask = torch.ones_like(labels, dtype=torch.bool)
            region_mask = region_mask | ~valid[:, None]
            logits = self.step_logits(h, xyz, region_mask, chosen, dmin, pairs=pairs)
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
            if self.pair_features:
                pairs = self.update_pairs(pairs, xyz, normals, t, k, valid)
        return total / max(steps, 1)

    @torch.no_grad()
    def select(self, h, xyz, labels, region_set, generator=None, greedy_first: bool = True,
               normals=None):
        """Sequential selection for a batch of proposals. region_set: list of K region ids
        (shared by the batch); h [B,N,D] or [1,N,D] (one encoding shared by the batch);
        normals [B,N,3] (needed with pair_features). Row 0 greedy (if greedy_first),
        others sampled (Gumbel-max with `generator`). Returns indices [B,K]."""
        self._check_normals(normals)
        B, N = labels.shape
        chosen = torch.zeros(B, N, dtype=torch.bool, device=h.device)
        rows = torch.arange(B, device=h.device)
        picks = []
        dmin = torch.full_like(xyz[..., 0], FAR)
        point_part = self.point_scores(h)
        pairs = None
        for k, r in enumerate(region_set):
            mask = (labels == int(r)) if self.use_regions else torch.ones_like(labels, dtype=torch.bool)
            columns = torch.nonzero(mask.any(0)).squeeze(1)   # points some row may take
            logits = self.step_logits(h, xyz, mask, chosen, dmin, point_part, pairs, columns)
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
            if self.pair_features:
                pairs = self.update_pairs(pairs, xyz, normals, idx, k)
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
