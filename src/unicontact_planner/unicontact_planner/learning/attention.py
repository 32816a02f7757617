"""Multi-head attention with a key padding mask (robots have different numbers of
feature configurations, 2n+1), written out so it can be gradient-checked."""

from __future__ import annotations

import math

import torch
from torch import nn


def masked_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                     key_mask: torch.Tensor | None) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v over valid keys. q [B,H,N,d], k/v [B,H,T,d],
    key_mask [B,T] bool (True = valid; every row needs one valid key)."""
    scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])
    if key_mask is not None:
        scores = scores.masked_fill(~key_mask[:, None, None, :], float("-inf"))
    return torch.softmax(scores, dim=-1) @ v


class CrossAttention(nn.Module):
    """Queries (object point features) attend to keys/values (robot feature tokens)."""

    def __init__(self, dim: int, heads: int = 4) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not a multiple of heads {heads}")
        self.h = heads
        self.q, self.k, self.v, self.o = (nn.Linear(dim, dim) for _ in range(4))
        self.norm = nn.LayerNorm(dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        B, L, D = x.shape
        return x.view(B, L, self.h, D // self.h).transpose(1, 2)

    def forward(self, queries, tokens, key_mask=None):
        """queries [B,N,D], tokens [B,T,D], key_mask [B,T] -> [B,N,D] (residual + norm)."""
        att = masked_attention(self._split(self.q(queries)), self._split(self.k(tokens)),
                               self._split(self.v(tokens)), key_mask)
        B, H, N, d = att.shape
        return self.norm(queries + self.o(att.transpose(1, 2).reshape(B, N, H * d)))
