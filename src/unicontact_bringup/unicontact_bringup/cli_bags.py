"""`unicontact bags generate|check`: scene bags and the rosbag2 mcap validity check."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("bags", help="generate Kinect table-top scene bags; check bags",
                              description="rosbag2 mcap bags (interfaces.md §5).")
    sub = p.add_subparsers(dest="bags_command", metavar="ACTION")
    g = sub.add_parser("generate", help="render a table-top scene as MOVO records it")
    g.add_argument("--out", required=True, help="new bag folder (must not exist)")
    g.add_argument("--preset", default="ball_lift",
                   help="scene preset: ball_lift (QHD), ball_lift_sd (SD), box_push (QHD)")
    g.add_argument("--resolution", choices=("qhd", "sd"), help="override the preset's")
    g.add_argument("--frames", type=int, help="cloud frames (30 Hz burst)")
    g.add_argument("--duration", type=float, help="bag length [s] (/joint_states span)")
    g.add_argument("--tilt", type=float, help="head tilt [rad] (< 0 looks down)")
    g.add_argument("--seed", type=int, default=0, help="noise seed")
    g.add_argument("--no-execute", action="store_true", help="task requests without execution")
    g.add_argument("--no-tasks", action="store_true", help="camera + joint states only")
    g.set_defaults(func=_generate)
    c = sub.add_parser("check", help="is BAG a valid rosbag2 mcap bag (metadata vs file, "
                       "schemas, every message decodes)")
    c.add_argument("bag")
    c.add_argument("--shallow", action="store_true", help="skip per-message decoding")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=_check)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _generate(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .bags.presets import PRESETS
    from .bags.scene_bag import write_scene_bag

    if args.preset not in PRESETS:
        print(f"unknown preset '{args.preset}' (known: {', '.join(PRESETS)})", file=sys.stderr)
        return 2
    spec = PRESETS[args.preset]()
    over = {k: v for k, v in (("resolution", args.resolution), ("frames", args.frames),
                              ("duration_s", args.duration), ("tilt", args.tilt)) if v is not None}
    spec = replace(spec, seed=args.seed, **over)
    if args.no_tasks:
        spec = replace(spec, tasks=())
    elif args.no_execute:
        spec = replace(spec, tasks=tuple((t, replace(task, execute=False))
                                         for t, task in spec.tasks))
    try:
        summary = write_scene_bag(args.out, spec)
    except FileExistsError as exc:
        print(str(exc), file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1))
    return 0


def _check(args: argparse.Namespace) -> int:
    from .bags.check import check_bag

    report = check_bag(args.bag, deep=not args.shallow)
    if args.json:
        print(json.dumps(report.as_dict(), indent=1))
    else:
        print(f"{report.path}: {'valid' if report.ok else 'INVALID'} rosbag2 mcap bag, "
              f"{report.message_count} messages, {report.duration_s:.3f} s")
        for topic, info in report.topics.items():
            print(f"  {topic:50s} {info['type']:40s} {info['count']}")
        for problem in report.problems:
            print(f"  problem: {problem}")
    return 0 if report.ok else 1
