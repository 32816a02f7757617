"""Dataset examples are physically consistent; the generator refuses the unseen hand and
resumes without redoing shards."""

import numpy as np
import pytest

from unicontact_perception.errors import InvalidInput
from unicontact_perception.wrench import cone_violation, net_wrench
from unicontact_planner.learning.dataset import (DatasetConfig, check_hands, generate,
                                                 load_dataset, shard_path)
from unicontact_planner.robots import load_robot


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    stats = generate(str(out), 4, workers=1, progress=False,
                     config=DatasetConfig(hands=("panda_hand", "kinova_kg3"),
                                          objects_per_shard=2, num_points=512, seed=3))
    return out, stats, load_dataset(str(out))


def test_unseen_hand_is_refused():
    with pytest.raises(InvalidInput):
        check_hands(["allegro", "m_allegro"])
    with pytest.raises(InvalidInput):
        generate("/nonexistent", 1, config=DatasetConfig(hands=("m_allegro",)))
    assert check_hands(["m_allegro"], allow_held_out=True) == ("m_allegro",)


def test_examples_are_physically_consistent(small_set):
    _, stats, d = small_set
    assert stats["examples"] >= 4 and len(d["K"]) == stats["examples"]
    for e in range(len(d["K"])):
        K, o = int(d["K"][e]), int(d["object"][e])
        robot = load_robot(str(d["hand"][e]))
        idx = d["contact_index"][e][:K]
        pts, nrm = d["points"][o].astype(float), d["normals"][o].astype(float)
        contacts, normals = pts[idx], nrm[idx]
        forces = d["forces"][e][:K].astype(float)
        # contact points are cloud (surface) points; the com is the origin (centred)
        assert np.allclose(d["contact_points"][e][:K], contacts, atol=1e-6)
        assert np.linalg.norm(pts.mean(0)) < 0.3 * np.ptp(pts, axis=0).max()
        # forces inside the true friction cone (mu 0.5), pushing into the object
        assert cone_violation(forces, normals, 0.5).max() < 1e-5
        assert np.all(np.einsum("ij,ij->i", forces, normals) > 0)
        # the stored wrench is the sum of the contact wrenches about the com
        assert np.allclose(net_wrench(contacts, forces), d["wrench"][e], atol=1e-5)
        # FK of the stored joints puts each finger's pad centre on its contact
        q = d["joints"][e][:int(d["nq"][e])].astype(float)
        assert np.allclose(q[:7], d["palm_pose"][e], atol=1e-6)
        for k, f in enumerate(d["fingers"][e][:K]):
            surf = robot.contact_surfaces[robot.contact_frames[int(f)]]
            tip = robot.point_positions(q, [surf.frame_id], surf.points[[surf.tip_index]])[0]
            assert np.linalg.norm(tip - contacts[k]) < 0.0025
        assert np.all(q >= robot.lower - 1e-6) and np.all(q <= robot.upper + 1e-6)
        # segmentation labels: one per point, in [0, S)
        assert d["labels"][o].min() >= 0 and d["labels"][o].max() < 16


def test_generation_resumes_without_redoing_shards(small_set):
    out, stats, _ = small_set
    first = shard_path(out, 0)
    mtime = first.stat().st_mtime_ns
    again = generate(str(out), stats["examples"], workers=1, progress=False,
                     config=DatasetConfig(hands=("panda_hand", "kinova_kg3"),
                                          objects_per_shard=2, num_points=512, seed=3))
    assert again["examples"] == stats["examples"] and again["shards"] == stats["shards"]
    assert first.stat().st_mtime_ns == mtime
