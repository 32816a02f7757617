"""`unicontact eval`: held-out figures of the learned initializer (learning/evaluate.py).

    unicontact eval --data data/learning [--unseen-data data/learning_m_allegro]
                    [--weights W] [--ablation ABLATION_CKPT] [--timing] [--json OUT]
Prints the robot autoencoder's held-out Chamfer (from the weights), hit rate / matched
distance / wrench-feasible fraction on validation objects (grasp set and pipeline tasks
separately; and the unseen hand), for the network, the ablation (whole cloud, no region
sets; paper Q5) and the uniform baseline, and the inference time per region set.
"""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default="data/learning", help="training dataset (its "
                        "validation objects are used)")
    parser.add_argument("--unseen-data", default=None, help="a dataset of the unseen hand "
                        "(generated with `unicontact eval --make-unseen DIR`)")
    parser.add_argument("--make-unseen", default=None, metavar="DIR",
                        help="first generate a small m_allegro evaluation set into DIR")
    parser.add_argument("--weights", default=None, help="default: the bundled weights")
    parser.add_argument("--ablation", default=None, help="checkpoint of a --no-regions model")
    parser.add_argument("--num", type=int, default=200, help="examples per set")
    parser.add_argument("--timing", action="store_true", help="inference ms per region set")
    parser.add_argument("--json", default=None, help="write the figures here")


def run(args) -> int:
    import numpy as np

    from ..learning.dataset import DatasetConfig, generate, load_dataset
    from ..learning.evaluate import held_out_metrics, inference_timing
    from ..proposals.network import WEIGHTS, load_weights
    from ..learning.robot_features import robot_tokens
    from ..learning.train import split_by_source, split_examples
    from ..robots import load_robot

    ae, net, ckpt = load_weights(args.weights or WEIGHTS)
    out = {"autoencoder": ckpt["ae_stats"], "train_examples": ckpt.get("num_examples"),
           "steps": ckpt.get("step")}
    models = {"network": net, "random": "random"}
    if args.ablation:
        models["ablation_no_regions"] = load_weights(args.ablation)[1]
    tokens = {h: robot_tokens(ae, load_robot(h)) for h in
              ("allegro", "panda_hand", "kinova_kg3", "m_allegro")}
    data = load_dataset(args.data)
    _, val = split_examples(data, ckpt["train_config"]["val_objects"],
                            ckpt["train_config"]["seed"])
    for source, idx in split_by_source(data, val).items():
        idx = idx[np.random.default_rng(0).permutation(len(idx))[:args.num]]
        key = "validation_objects" if source == "grasps" else "validation_pipeline_tasks"
        out[key] = held_out_metrics(models, data, idx, tokens)
    if args.make_unseen:
        generate(args.make_unseen, args.num, 1, DatasetConfig(hands=("m_allegro",), seed=99),
                 allow_held_out=True)
        args.unseen_data = args.make_unseen
    if args.unseen_data:
        d2 = load_dataset(args.unseen_data)
        idx = np.random.default_rng(0).permutation(len(d2["K"]))[:args.num]
        out["unseen_hand_m_allegro"] = held_out_metrics(models, d2, idx, tokens)
    if args.timing:
        out["inference"] = {h: inference_timing(h, weights=args.weights) for h in
                            ("allegro", "m_allegro")}
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("eval", help="evaluate the learned contact initializer")
    add_arguments(parser)
    parser.set_defaults(func=run)
