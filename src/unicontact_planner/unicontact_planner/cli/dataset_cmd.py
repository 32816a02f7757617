"""`unicontact dataset generate`: the procedural training set of the learned initializer.

    unicontact dataset generate --out data/learning --workers 2 --num-examples 6000
    unicontact dataset generate --source pipeline --out data/learning --num-examples 3000
Resumable (existing shards are kept and counted), sharded .npz files (learning/dataset.py).
"""

from __future__ import annotations

import argparse
import json


def add_generate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="directory of the shard files")
    parser.add_argument("--source", choices=("grasps", "pipeline"), default="grasps",
                        help="grasps: hierarchical grasp sampling (shard_XXXXX.npz); pipeline: "
                             "bench-style tasks the pipeline solved, verified "
                             "(pipeline_XXXXX.npz; learning/pipeline_examples.py)")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--num-examples", type=int, default=6000,
                        help="stop once this many examples exist (default %(default)s)")
    parser.add_argument("--hands", default="allegro,panda_hand,kinova_kg3",
                        help="training hands, comma-separated (never m_allegro)")
    parser.add_argument("--objects-per-shard", type=int, default=8,
                        help="objects (grasps) or tasks (pipeline) per shard")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="stop starting new shards after this many minutes")


def run_generate(args) -> int:
    from unicontact_perception.errors import UniContactError

    from ..learning.dataset import DatasetConfig, check_hands, generate

    try:
        hands = check_hands([h.strip() for h in args.hands.split(",") if h.strip()])
        config = DatasetConfig(hands=hands, objects_per_shard=args.objects_per_shard,
                               seed=args.seed)
        stats = generate(args.out, args.num_examples, args.workers, config,
                         None if args.max_minutes is None else 60.0 * args.max_minutes,
                         source=args.source)
    except UniContactError as exc:
        print(f"error: {exc}")
        return 2
    print(json.dumps(stats))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("dataset", help="training data of the learned initializer")
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION")
    gen = sub.add_parser("generate", help="generate (or resume) sharded procedural grasps")
    add_generate_arguments(gen)
    gen.set_defaults(func=run_generate)
