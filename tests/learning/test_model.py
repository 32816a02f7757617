"""UniContactNet: shapes, masking (a selected point is always in its region), permutation
of the input points, and that the loss trains (tiny model)."""

import numpy as np
import pytest
import torch

from unicontact_planner.learning.model import UniContactNet, pad_tokens


def _example(n=128, seed=0, regions=8, dtype=torch.float64):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, 3))
    normals = -xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
    labels = rng.integers(regions, size=n)
    labels[:regions] = np.arange(regions)
    return (torch.as_tensor(xyz, dtype=dtype)[None], torch.as_tensor(normals, dtype=dtype)[None],
            torch.as_tensor(labels)[None])


def _net(seed=0, **kw):
    torch.manual_seed(seed)
    return UniContactNet(dim=16, heads=2, **kw).double().eval()


def _tokens(T=5, latent=64, dtype=torch.float64):
    g = torch.Generator().manual_seed(3)
    tok, mask = pad_tokens([torch.randn(T, latent, generator=g, dtype=dtype),
                            torch.randn(2, latent, generator=g, dtype=dtype)])
    return tok[:1], mask[:1]


def _encode(net, xyz, normals, labels, region_set, wrench):
    tok, mask = _tokens()
    set_mask = torch.isin(labels, torch.as_tensor(region_set))
    return net.encode(xyz, normals, wrench, set_mask, tok, mask)


def test_shapes_and_selected_points_lie_in_their_regions():
    net = _net()
    xyz, normals, labels = _example()
    wrench = torch.tensor([[0.0, 0, 1, 0.01, 0, 0]], dtype=torch.float64)
    for region_set in [(0, 3, 5), (2, 2, 2), (7, 1)]:
        h = _encode(net, xyz, normals, labels, region_set, wrench)
        assert h.shape == (1, 128, 16)
        gen = torch.Generator().manual_seed(0)
        picks = net.select(h.expand(4, -1, -1), xyz.expand(4, -1, -1), labels.expand(4, -1),
                           region_set, generator=gen)
        assert picks.shape == (4, len(region_set))
        for row in picks:
            assert [int(labels[0, i]) for i in row] == list(region_set)
            assert len(set(row.tolist())) == len(region_set)  # repeated region: distinct points


@pytest.mark.parametrize("pair_features", [False, True])
def test_permuting_input_points_permutes_the_selection(pair_features):
    net = _net(1, pair_features=pair_features)
    xyz, normals, labels = _example(seed=2)
    wrench = torch.tensor([[1.0, 0.5, 0.2, 0.0, 0.02, 0.0]], dtype=torch.float64)
    region_set = (1, 4, 6)
    picks = net.select(_encode(net, xyz, normals, labels, region_set, wrench), xyz, labels,
                       region_set, normals=normals)[0]
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(5))
    h_p = _encode(net, xyz[:, perm], normals[:, perm], labels[:, perm], region_set, wrench)
    picks_p = net.select(h_p, xyz[:, perm], labels[:, perm], region_set,
                         normals=normals[:, perm])[0]
    assert torch.equal(perm[picks_p], picks)
    h = _encode(net, xyz, normals, labels, region_set, wrench)
    assert torch.allclose(h_p, h[:, perm], atol=1e-10)


def test_whole_cloud_ablation_ignores_regions():
    net = _net(use_regions=False)
    xyz, normals, labels = _example()
    wrench = torch.tensor([[0.0, 0, 1, 0, 0, 0]], dtype=torch.float64)
    h1 = _encode(net, xyz, normals, labels, (0, 1), wrench)
    h2 = _encode(net, xyz, normals, labels, (5, 6), wrench)
    assert torch.allclose(h1, h2)  # the region mask is not an input


@pytest.mark.parametrize("pair_features", [False, True])
def test_loss_is_finite_and_training_lowers_it(pair_features):
    torch.manual_seed(0)
    net = UniContactNet(dim=16, heads=2, pair_features=pair_features).double().train()
    xyz, normals, labels = _example(n=64)
    wrench = torch.tensor([[0.0, 0, 1, 0, 0, 0]], dtype=torch.float64)
    targets = torch.tensor([[int(np.flatnonzero(labels[0].numpy() == r)[0]) for r in (0, 1, 2)]])
    regions = labels[0, targets[0]][None]
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        h = _encode(net, xyz, normals, labels, (0, 1, 2), wrench)
        loss = net.loss(h, xyz, labels, regions, targets, normals=normals)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all()
    assert losses[-1] < 0.5 * losses[0]
    net.eval()
    h = _encode(net, xyz, normals, labels, (0, 1, 2), wrench)
    picks = net.select(h, xyz, labels, (0, 1, 2), normals=normals)[0]
    d = (xyz[0, picks] - xyz[0, targets[0]]).norm(dim=1)
    assert float(d.max()) < 0.3  # overfit: it picks (near) the taught points


@pytest.mark.parametrize("pair_features", [False, True])
def test_step_scores_are_the_score_mlp_on_the_concatenated_features(pair_features):
    """step_logits applies the score MLP's first layer per block (point part once per
    region set): the same scores as the MLP on [h, context, dmin, in-region(, pairs)],
    and a batch sharing one [1,N,D] encoding selects what the expanded encoding selects."""
    net = _net(2, pair_features=pair_features)
    xyz, normals, labels = _example(seed=4)
    wrench = torch.tensor([[0.3, -1.0, 2.0, 0.01, 0.0, 0.02]], dtype=torch.float64)
    region_set = (2, 5, 5)
    h = _encode(net, xyz, normals, labels, region_set, wrench)
    B = 4
    chosen = torch.zeros(B, 128, dtype=torch.bool)
    first, second = torch.tensor([3, 9, 17, 40]), torch.tensor([50, 60, 70, 80])
    chosen[torch.arange(B), first] = True
    chosen[torch.arange(B), second] = True
    region_mask = (labels == 5).expand(B, -1)
    d = torch.cdist(xyz, xyz).expand(B, -1, -1)
    dmin = torch.where(chosen[:, None, :], d, torch.full_like(d, 1e6)).min(-1).values
    count = chosen.sum(1, keepdim=True).double()
    mean = (h * chosen[..., None]).sum(1) / count
    ctx = net.context(torch.cat([mean, count], -1))
    blocks = [h.expand(B, -1, -1), ctx[:, None].expand(B, 128, -1),
              dmin.clamp(max=2.0)[..., None], region_mask[..., None].double()]
    xyz_b, normals_b = xyz.expand(B, -1, -1), normals.expand(B, -1, -1)
    pairs = None
    if pair_features:
        pairs = net.update_pairs(None, xyz_b, normals_b, first, 0)
        pairs = net.update_pairs(pairs, xyz_b, normals_b, second, 1)
        blocks.append(pairs)
    reference = net.score(torch.cat(blocks, -1)).squeeze(-1)
    allowed = region_mask & ~chosen
    reference = reference.masked_fill(~allowed, float("-inf"))
    got = net.step_logits(h, xyz_b, region_mask, chosen, pairs=pairs)
    assert torch.equal(torch.isinf(got), torch.isinf(reference))
    finite = torch.isfinite(reference)
    assert torch.allclose(got[finite], reference[finite], atol=1e-12)
    # scoring only the points some row may take (what select does) changes nothing
    columns = torch.nonzero(region_mask.any(0)).squeeze(1)
    assert len(columns) < 128
    assert torch.equal(net.step_logits(h, xyz_b, region_mask, chosen, pairs=pairs,
                                       columns=columns), got)
    g1, g2 = (torch.Generator().manual_seed(7) for _ in range(2))
    shared = net.select(h, xyz_b, labels.expand(B, -1), region_set, generator=g1,
                        normals=normals_b)
    expanded = net.select(h.expand(B, -1, -1), xyz_b, labels.expand(B, -1), region_set,
                          generator=g2, normals=normals_b)
    assert torch.equal(shared, expanded)
    assert all(int(labels[0, i]) == r for row in shared for i, r in zip(row, region_set))


def test_pair_features_are_the_rigid_invariants_of_each_chosen_point():
    """update_pairs against a direct computation: distance (capped), normal cosine and
    offset along the chosen point's normal, a presence bit; slots past PAIR_SLOTS and
    invalid rows leave the features unchanged."""
    from unicontact_planner.learning.model import FAR, PAIR_FEATURES, PAIR_SLOTS

    xyz, normals, _ = _example(n=64, seed=6)
    xyz, normals = xyz.expand(2, -1, -1), normals.expand(2, -1, -1)
    idx = torch.tensor([5, 11])
    pairs = UniContactNet.update_pairs(None, xyz, normals, idx, 1)
    assert pairs.shape == (2, 64, PAIR_SLOTS * PAIR_FEATURES)
    for b in range(2):
        c, n_c = xyz[b, idx[b]].numpy(), normals[b, idx[b]].numpy()
        rel = xyz[b].numpy() - c
        expected = np.c_[np.minimum(np.linalg.norm(rel, axis=1), FAR), normals[b].numpy() @ n_c,
                         np.clip(rel @ n_c, -FAR, FAR), np.ones(64)]
        assert np.allclose(pairs[b, :, PAIR_FEATURES:2 * PAIR_FEATURES].numpy(), expected)
    assert torch.all(pairs[..., :PAIR_FEATURES] == 0) and torch.all(pairs[..., 2 * PAIR_FEATURES:] == 0)
    assert torch.equal(UniContactNet.update_pairs(pairs, xyz, normals, idx, PAIR_SLOTS), pairs)
    masked = UniContactNet.update_pairs(None, xyz, normals, idx, 0, torch.tensor([True, False]))
    assert torch.all(masked[1] == 0) and torch.all(masked[0, :, 3] == 1)
