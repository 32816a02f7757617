"""UniContactNet: shapes, masking (a selected point is always in its region), permutation
of the input points, and that the loss trains (tiny model)."""

import numpy as np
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


def test_permuting_input_points_permutes_the_selection():
    net = _net(1)
    xyz, normals, labels = _example(seed=2)
    wrench = torch.tensor([[1.0, 0.5, 0.2, 0.0, 0.02, 0.0]], dtype=torch.float64)
    region_set = (1, 4, 6)
    picks = net.select(_encode(net, xyz, normals, labels, region_set, wrench), xyz, labels,
                       region_set)[0]
    perm = torch.randperm(128, generator=torch.Generator().manual_seed(5))
    h_p = _encode(net, xyz[:, perm], normals[:, perm], labels[:, perm], region_set, wrench)
    picks_p = net.select(h_p, xyz[:, perm], labels[:, perm], region_set)[0]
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


def test_loss_is_finite_and_training_lowers_it():
    torch.manual_seed(0)
    net = UniContactNet(dim=16, heads=2).double().train()
    xyz, normals, labels = _example(n=64)
    wrench = torch.tensor([[0.0, 0, 1, 0, 0, 0]], dtype=torch.float64)
    targets = torch.tensor([[int(np.flatnonzero(labels[0].numpy() == r)[0]) for r in (0, 1, 2)]])
    regions = labels[0, targets[0]][None]
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(20):
        h = _encode(net, xyz, normals, labels, (0, 1, 2), wrench)
        loss = net.loss(h, xyz, labels, regions, targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all()
    assert losses[-1] < 0.5 * losses[0]
    net.eval()
    h = _encode(net, xyz, normals, labels, (0, 1, 2), wrench)
    picks = net.select(h, xyz, labels, (0, 1, 2))[0]
    d = (xyz[0, picks] - xyz[0, targets[0]]).norm(dim=1)
    assert float(d.max()) < 0.3  # overfit: it picks (near) the taught points
