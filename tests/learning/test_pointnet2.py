"""PointNet++ pieces and masked attention: against brute force, gradcheck in float64."""

import numpy as np
import pytest
import torch

from unicontact_planner.learning.attention import CrossAttention, masked_attention
from unicontact_planner.learning.pointnet2 import (SetAbstraction, ball_query,
                                                   farthest_point_sample, gather_points,
                                                   interpolation_weights)


def _cloud(n=200, seed=0, dtype=torch.float64):
    return torch.as_tensor(np.random.default_rng(seed).normal(size=(2, n, 3)), dtype=dtype)


def test_fps_is_farthest_point_order_and_permutation_free():
    xyz = _cloud()
    idx = farthest_point_sample(xyz, 16)
    for b in range(2):
        p = xyz[b].numpy()
        # reference: start farthest from the centroid, then greedy max-min distance
        ref = [int(np.argmax(np.linalg.norm(p - p.mean(0), axis=1)))]
        d = np.linalg.norm(p - p[ref[0]], axis=1)
        for _ in range(15):
            ref.append(int(np.argmax(d)))
            d = np.minimum(d, np.linalg.norm(p - p[ref[-1]], axis=1))
        assert idx[b].tolist() == ref
    perm = torch.randperm(200, generator=torch.Generator().manual_seed(1))
    idx_p = farthest_point_sample(xyz[:, perm], 16)
    assert torch.equal(perm[idx_p], idx)  # same points picked, in the same order


def test_ball_query_matches_brute_force():
    xyz = _cloud()
    centres = xyz[:, :10]
    idx = ball_query(0.8, 8, xyz, centres).numpy()
    for b in range(2):
        p = xyz[b].numpy()
        for m in range(10):
            d = np.linalg.norm(p - p[m], axis=1)
            inside = set(np.argsort(d)[:8][np.sort(d)[:8] <= 0.8].tolist())
            got = idx[b, m]
            assert inside <= set(got.tolist())
            assert all(d[g] <= 0.8 or g == np.argmin(d) for g in got)


def test_gather_and_set_abstraction_gradcheck():
    xyz = _cloud(12)[:1]
    feats = torch.randn(1, 12, 2, dtype=torch.float64, requires_grad=True)
    idx = ball_query(1.0, 3, xyz, xyz[:, :4])
    assert torch.autograd.gradcheck(lambda f: gather_points(f, idx), (feats,))
    sa = SetAbstraction(4, 1.0, 3, 2, [3]).double()
    geo = sa.geometry(xyz)
    assert torch.autograd.gradcheck(lambda f: sa(xyz, f, geo)[1], (feats,))
    w, i = interpolation_weights(xyz, xyz[:, :4])
    assert torch.allclose(w.sum(-1), torch.ones(1, 12, dtype=torch.float64))


def test_masked_attention_gradcheck_and_mask():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(2, 1, 3, 4, dtype=torch.float64, generator=g, requires_grad=True)
    k = torch.randn(2, 1, 6, 4, dtype=torch.float64, generator=g, requires_grad=True)
    v = torch.randn(2, 1, 6, 4, dtype=torch.float64, generator=g, requires_grad=True)
    mask = torch.tensor([[True] * 6, [True, True, True, False, False, False]])
    assert torch.autograd.gradcheck(lambda a, b, c: masked_attention(a, b, c, mask), (q, k, v))
    out = masked_attention(q, k, v, mask)
    # masked keys have no influence: changing them leaves the output unchanged
    k2, v2 = k.detach().clone(), v.detach().clone()
    k2[1, :, 3:] += 5.0
    v2[1, :, 3:] -= 7.0
    assert torch.allclose(masked_attention(q, k2, v2, mask)[1], out[1])
    # reference: softmax over the valid keys only
    ref = torch.softmax(q[1] @ k[1, :, :3].transpose(-1, -2) / 2.0, -1) @ v[1, :, :3]
    assert torch.allclose(out[1], ref)
    att = CrossAttention(8, heads=2).double()
    x = torch.randn(2, 3, 8, dtype=torch.float64, generator=g)
    t = torch.randn(2, 6, 8, dtype=torch.float64, generator=g)
    assert att(x, t, mask).shape == (2, 3, 8)


def test_attention_rejects_bad_heads():
    with pytest.raises(ValueError):
        CrossAttention(10, heads=4)
