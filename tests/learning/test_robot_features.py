"""Chamfer distance against brute force; the bundled autoencoder reconstructs held-out
robot clouds (the unseen m_allegro, unseen configurations) better than the mean-shape
(medoid) baseline."""

import numpy as np
import torch

from unicontact_planner.proposals.network import WEIGHTS, load_weights
from unicontact_planner.learning.robot_features import (chamfer, evaluate_ae, feature_clouds,
                                                        medoid_baseline, random_clouds)
from unicontact_planner.robots import load_robot


def test_chamfer_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 30, 3)), rng.normal(size=(2, 20, 3))
    d = np.linalg.norm(a[:, :, None] - b[:, None], axis=-1) ** 2
    ref = d.min(2).mean(1) + d.min(1).mean(1)
    got = chamfer(torch.as_tensor(a), torch.as_tensor(b)).numpy()
    assert np.allclose(got, ref)
    assert np.allclose(chamfer(torch.as_tensor(a), torch.as_tensor(a)).numpy(), 0.0)


def test_bundled_autoencoder_beats_mean_shape_on_held_out_clouds():
    assert WEIGHTS.exists(), "bundled weights missing: run `unicontact train --from-scratch`"
    ae, _, _ = load_weights()
    rng = np.random.default_rng(123)
    train = np.concatenate([random_clouds(load_robot(h), 20, rng)
                            for h in ("allegro", "panda_hand", "kinova_kg3")])
    held_robot = feature_clouds(load_robot("m_allegro"))
    held_cfg = random_clouds(load_robot("allegro"), 8, np.random.default_rng(7))
    for held in (held_robot, held_cfg):
        assert evaluate_ae(ae, held) < 0.7 * medoid_baseline(train, held)
