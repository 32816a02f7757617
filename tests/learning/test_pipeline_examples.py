"""Pipeline examples (learning/pipeline_examples.py): every stored example is a physically
valid solution of its task (wrench balance, FK of the stored joints on the contacts,
contacts on the stored cloud), the loader marks them, and training never replaces their
wrench with one of resampled forces."""

import json

import numpy as np
import pytest
import torch

from unicontact_perception.errors import InvalidInput
from unicontact_perception.wrench import net_wrench
from unicontact_planner.scenarios.checks import FORCE_TOL, TORQUE_TOL
from unicontact_planner.learning.dataset import DatasetConfig, generate, load_dataset
from unicontact_planner.learning.pipeline_examples import stored_cloud
from unicontact_planner.learning.train import Batches, TrainConfig, draw_batch, split_by_source
from unicontact_planner.robots import load_robot

HANDS = ("allegro", "panda_hand")


@pytest.fixture(scope="module")
def mixed_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("pipe")
    config = DatasetConfig(hands=HANDS, objects_per_shard=3, num_points=512, seed=5)
    pipe = generate(str(out), 2, workers=1, progress=False, config=config, source="pipeline")
    grasps = generate(str(out), 2, workers=1, progress=False, config=config)
    return pipe, grasps, load_dataset(str(out)), out


def test_examples_are_verified_solutions_of_their_tasks(mixed_set):
    pipe, _, d, _ = mixed_set
    from_pipeline = np.flatnonzero(d["pipeline"])
    assert pipe["examples"] >= 2 and len(from_pipeline) == pipe["examples"]
    for e in from_pipeline:
        K, o = int(d["K"][e]), int(d["object"][e])
        hand = str(d["hand"][e])
        robot = load_robot(hand)
        assert hand in HANDS and K == (2 if hand == "panda_hand" else 3)
        pts = d["points"][o].astype(float)
        idx = d["contact_index"][e][:K]
        exact = d["fingertips"][e][:K].astype(float)     # the solution's contacts
        forces = d["forces"][e][:K].astype(float)
        # the solution's forces produce the task wrench about the com (the origin)
        achieved = net_wrench(exact, forces)
        assert np.linalg.norm(achieved[:3] - d["wrench"][e][:3]) < FORCE_TOL + 1e-5
        assert np.linalg.norm(achieved[3:] - d["wrench"][e][3:]) < TORQUE_TOL + 1e-6
        # each target is the stored point nearest to its solution contact
        assert np.allclose(d["contact_points"][e][:K], pts[idx], atol=1e-6)
        nearest = np.linalg.norm(pts[None] - exact[:, None], axis=2).min(1)
        assert np.allclose(np.linalg.norm(pts[idx] - exact, axis=1), nearest, atol=1e-6)
        assert nearest.max() < 0.004
        # FK of the stored configuration puts a pad of each contact's finger on it
        q = d["joints"][e][:int(d["nq"][e])].astype(float)
        assert np.allclose(q[:7], d["palm_pose"][e], atol=1e-6)
        for k, f in enumerate(d["fingers"][e][:K]):
            surf = robot.contact_surfaces[robot.contact_frames[int(f)]]
            pad = robot.point_positions(q, [surf.frame_id] * len(surf.points), surf.points)
            assert np.linalg.norm(pad - exact[k], axis=1).min() < 0.003
        assert np.all(q >= robot.lower - 1e-6) and np.all(q <= robot.upper + 1e-6)
        assert d["labels"][o].min() >= 0 and d["labels"][o].max() < 16


def test_stored_cloud_keeps_the_nearest_points_and_fills_small_clouds():
    rng = np.random.default_rng(0)
    points, normals = rng.normal(size=(300, 3)), rng.normal(size=(300, 3))
    contacts = points[[4, 250, 4]] + 1e-4          # two contacts nearest the same point
    for n in (128, 512):                           # subsampled, then filled by repeats
        p, nrm, idx = stored_cloud(points, normals, contacts, n, rng)
        assert p.shape == (n, 3) and nrm.shape == (n, 3)
        assert np.allclose(p[idx], points[[4, 250, 4]])
        assert np.allclose(nrm[idx], normals[[4, 250, 4]])
        assert idx[0] == idx[2]


def test_unseen_hand_is_refused(tmp_path):
    with pytest.raises(InvalidInput):
        generate(str(tmp_path), 1, config=DatasetConfig(hands=("m_allegro",)),
                 source="pipeline")
    with pytest.raises(InvalidInput):
        generate(str(tmp_path), 1, source="meshes")


def test_training_keeps_a_task_wrench_and_mixes_the_sources(mixed_set):
    """Augmented batches rotate a pipeline example's wrench (norms unchanged) but never
    replace it; grasp examples get new cone forces about half the time."""
    _, _, d, _ = mixed_set
    idx = np.arange(len(d["K"]))
    batches = Batches(d, {h: torch.zeros(1, 64) for h in HANDS}, idx, points=128)
    rng = np.random.default_rng(0)

    def norms(w):
        w = np.asarray(w, float).reshape(-1, 6)
        return np.c_[np.linalg.norm(w[:, :3], axis=1), np.linalg.norm(w[:, 3:], axis=1)]

    changed = {True: 0, False: 0}
    for _ in range(12):
        inp, _ = batches.make(idx, rng, True, None)
        same = np.all(np.isclose(norms(inp["wrench"].numpy()), norms(d["wrench"]),
                                 rtol=1e-4, atol=1e-6), axis=1)
        for e in idx:
            changed[bool(d["pipeline"][e])] += int(not same[e])
    assert changed[True] == 0 and changed[False] > 0
    # a batch draws round(fraction * batch) pipeline examples when both sources exist
    sources = split_by_source(d, idx)
    assert set(sources) == {"grasps", "pipeline"}
    batch = draw_batch(sources, TrainConfig(batch=16, pipeline_fraction=0.25), rng)
    assert len(batch) == 16 and int(d["pipeline"][batch].sum()) == 4


def test_training_on_both_sources_validates_each_and_resumes(mixed_set, tmp_path):
    """A few steps on the mixed set: the checkpoint's history reports both sources'
    validation figures, and --resume continues from the saved step."""
    from unicontact_planner.proposals.network import WEIGHTS
    from unicontact_planner.learning.train import split_examples, train

    _, _, d, data_dir = mixed_set
    out = tmp_path / "ckpt.pt"
    config = TrainConfig(steps=4, batch=4, points=128, checkpoint_every=2, dim=16,
                         ae_from=str(WEIGHTS), val_objects=0.5)
    first = train(str(data_dir), str(out), config, progress=False)
    assert first["steps"] == 4
    history = torch.load(out, weights_only=False)["history"]
    assert [h["step"] for h in history] == [2, 4]
    _, val = split_examples(d, config.val_objects, config.seed)
    expected = {"grasps": {"val_loss", "val_hit_1cm"},
                "pipeline": {"pipeline_val_loss", "pipeline_val_hit_1cm"}}
    sources = split_by_source(d, val)
    if len(sources) == 1:      # a single source reports under the plain keys
        expected = {next(iter(sources)): {"val_loss", "val_hit_1cm"}}
    keys = set().union(*(expected[source] for source in sources))
    assert keys <= set(history[-1]) and all(np.isfinite(history[-1][k]) for k in keys)
    again = train(str(data_dir), str(out), TrainConfig(**{**config.__dict__, "steps": 6}),
                  resume=True, progress=False)
    assert again["steps"] == 6
    assert [h["step"] for h in torch.load(out, weights_only=False)["history"]] == [2, 4, 6]


def test_dataset_cli_writes_pipeline_shards_and_refuses_the_unseen_hand(tmp_path, capsys):
    from unicontact_planner.cli import main

    out = tmp_path / "cli"
    assert main(["dataset", "generate", "--source", "pipeline", "--out", str(out),
                 "--num-examples", "1", "--objects-per-shard", "2", "--hands", "allegro",
                 "--seed", "4"]) == 0
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    files = sorted(out.glob("pipeline_*.npz"))
    assert stats["source"] == "pipeline" and stats["shards"] == len(files) >= 1
    assert stats["examples"] == len(load_dataset(str(out))["K"]) >= 1
    assert not list(out.glob("shard_*.npz"))
    assert main(["dataset", "generate", "--source", "pipeline", "--out", str(out),
                 "--hands", "m_allegro"]) == 2
    assert "unseen hand" in capsys.readouterr().out
