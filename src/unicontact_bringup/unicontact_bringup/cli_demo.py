"""`unicontact demo [--out DIR]`: the graph on the bundled bag (unicontact_bringup.demo)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="run the whole graph on the bundled bag; write DIR/outputs and DIR/demo.png",
        description="Starts the node graph (segmentation, synthesis, joint commands, sim arm "
                    "driver) as processes, replays the bundled MOVO bag, prints stage times, "
                    "arm, contacts, forces and residual, records the outputs bag and draws a "
                    "figure.")
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (demo_out)")
    p.add_argument("--bag", type=Path, help="another scene bag instead of the bundled one")
    p.add_argument("--mode", choices=("in_process", "distributed"), default="in_process",
                   help="synthesis_node mode")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(args.out, args.bag, log=lambda s: print(s, flush=True), mode=args.mode)
