"""`unicontact train`: train UniContactNet (and its robot autoencoder) from a dataset.

    unicontact train --data data/learning --out data/learning/checkpoint.pt [--resume]
    unicontact train --from-scratch     # dataset + training + bundled weights, one command
--from-scratch generates (or resumes) the grasp set for --dataset-minutes and the pipeline
examples for --pipeline-minutes, trains for --train-minutes (or --steps) and exports the
weights to the bundled path (learning/weights/unicontact_net.pt), see docs/learning.md.
"""

from __future__ import annotations

import argparse
import json

DEFAULT_DATA = "data/learning"
DEFAULT_CKPT = "data/learning/checkpoint.pt"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default=DEFAULT_DATA, help="dataset directory")
    parser.add_argument("--out", default=DEFAULT_CKPT, help="checkpoint file")
    parser.add_argument("--resume", action="store_true", help="continue from --out")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--ae-steps", type=int, default=800)
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="stop training (checkpoint kept) after this many minutes")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (default 1: the dataset and others share the CPU)")
    parser.add_argument("--no-regions", action="store_true",
                        help="paper Q5 ablation: whole-cloud model without region sets")
    parser.add_argument("--no-pair-features", action="store_true",
                        help="selection without the chosen points' pair features")
    parser.add_argument("--ae-from", default=None,
                        help="reuse the robot autoencoder of this checkpoint / weights file")
    parser.add_argument("--export", default=None, help="also write weights-only file here")
    parser.add_argument("--from-scratch", action="store_true",
                        help="generate the dataset, train, export to the bundled weights")
    parser.add_argument("--workers", type=int, default=2, help="dataset processes")
    parser.add_argument("--num-examples", type=int, default=12000,
                        help="grasp-set examples (--from-scratch)")
    parser.add_argument("--dataset-minutes", type=float, default=15.0)
    parser.add_argument("--pipeline-examples", type=int, default=6000,
                        help="pipeline examples (--from-scratch)")
    parser.add_argument("--pipeline-minutes", type=float, default=25.0)
    parser.add_argument("--train-minutes", type=float, default=35.0)
    parser.add_argument("--pipeline-fraction", type=float, default=0.5,
                        help="share of each batch drawn from pipeline examples")


def run(args) -> int:
    from ..learning.train import TrainConfig, export_weights, train

    stats = {}
    if args.from_scratch:
        from ..learning.dataset import DatasetConfig, generate
        from ..proposals.network import WEIGHTS

        stats["dataset"] = generate(args.data, args.num_examples, args.workers, DatasetConfig(),
                                    60.0 * args.dataset_minutes)
        stats["pipeline_examples"] = generate(args.data, args.pipeline_examples, args.workers,
                                              DatasetConfig(), 60.0 * args.pipeline_minutes,
                                              source="pipeline")
        args.export = args.export or str(WEIGHTS)
        args.max_minutes = args.max_minutes or args.train_minutes
    config = TrainConfig(steps=args.steps, batch=args.batch, lr=args.lr, device=args.device,
                         ae_steps=args.ae_steps, max_minutes=args.max_minutes,
                         threads=args.threads, use_regions=not args.no_regions,
                         ae_from=args.ae_from, pipeline_fraction=args.pipeline_fraction,
                         pair_features=not args.no_pair_features)
    stats["train"] = train(args.data, args.out, config, resume=args.resume)
    if args.export:
        export_weights(args.out, args.export)
        stats["weights"] = args.export
    print(json.dumps(stats, indent=1, default=str))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("train", help="train the learned contact initializer")
    add_arguments(parser)
    parser.set_defaults(func=run)
