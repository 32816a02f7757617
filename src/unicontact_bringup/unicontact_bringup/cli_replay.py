"""`unicontact replay BAG`: play a rosbag2 mcap bag into the live graph (bags/replay.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="play a bag into the live graph, run its task requests, record outputs",
        description="Play a rosbag2 mcap bag (ours or `ros2 bag record -s mcap` from the robot) "
                    "into the running node graph with its original timing; task requests in "
                    "the bag (or --task) are sent as service calls.")
    p.add_argument("bag", help="bag folder (metadata.yaml + .mcap) or a .mcap file")
    p.add_argument("--rate", type=float, default=1.0,
                   help="playback speed factor; 0 = as fast as the graph accepts (default 1)")
    p.add_argument("--loop", action="store_true", help="play the bag again and again")
    p.add_argument("--loops", type=int, default=0, help="with --loop: this many times (0 = forever)")
    p.add_argument("--topics", nargs="+", help="play only these topics")
    p.add_argument("--exclude", nargs="+", default=[], help="do not play these topics")
    p.add_argument("--remap", nargs="+", default=[], metavar="OLD:=NEW",
                   help="publish OLD on NEW, e.g. /kinect2/qhd/points:=/movo_camera/point_cloud/points")
    p.add_argument("--record", type=Path, help="new bag folder for the outputs")
    p.add_argument("--record-topics", nargs="+", help="topics to record (default: object, "
                   "trajectories, /joint_states)")
    p.add_argument("--task", action="append", default=[], metavar="JSON",
                   help='extra task request, e.g. \'{"id":"t","robot":"movo_right",'
                        '"contacts":3,"wrench":[0,0,2,0,0,0],"target_point":[0.75,-0.25,0.78]}\'')
    p.add_argument("--no-tasks", action="store_true", help="only publish; call no services")
    p.add_argument("--wait-for", nargs="+", default=None, metavar="TOPIC",
                   help="wait (10 s max) until these topics have a subscriber before playing "
                        "(default with --start-graph: the camera topic)")
    ex = p.add_mutually_exclusive_group()
    ex.add_argument("--execute", dest="execute", action="store_true", default=None,
                    help="execute every solution")
    ex.add_argument("--no-execute", dest="execute", action="store_false",
                    help="execute none (default: as each task request says)")
    p.add_argument("--start-graph", action="store_true",
                   help="start the node graph with the sim arm driver first (offline); the "
                        "bag's /joint_states then seed the simulator instead of being played")
    p.add_argument("--json", type=Path, help="write the task outcomes as JSON")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .bags.replay import DEFAULT_RECORD, BagPlayer, ReplayOptions
    from .bags.scene_bag import TaskRequest

    try:
        tasks = [TaskRequest.from_json(t) for t in args.task]
        remap = dict(r.split(":=", 1) for r in args.remap)
    except ValueError as exc:
        print(f"bad argument: {exc}", file=sys.stderr)
        return 2
    if args.rate < 0:
        print("--rate must be >= 0", file=sys.stderr)
        return 2
    exclude = list(args.exclude) + (["/joint_states"] if args.start_graph else [])
    opt = ReplayOptions(rate=args.rate, loop=args.loop, loops=args.loops, topics=args.topics,
                        exclude=exclude, remap=remap, record=args.record,
                        record_topics=args.record_topics or DEFAULT_RECORD, tasks=tasks,
                        run_tasks=not args.no_tasks, execute=args.execute,
                        wait_for=args.wait_for if args.wait_for is not None else
                        (["/movo_camera/point_cloud/points"] if args.start_graph else []),
                        log=lambda s: print(s, flush=True))
    if args.start_graph:
        from .graph import NodeGraph
        from .replay_graph import start_replay_graph

        with NodeGraph() as graph:
            print(f"[replay] starting the graph (logs in {graph.log_dir})", flush=True)
            start_replay_graph(graph, args.bag)
            outcomes = BagPlayer(opt).play(args.bag)
    else:
        outcomes = BagPlayer(opt).play(args.bag)
    if args.json:
        from dataclasses import asdict
        args.json.write_text(json.dumps([asdict(o) for o in outcomes], indent=1))
    failed = [o for o in outcomes if not o.success]
    print(f"[replay] {len(outcomes)} task(s), {len(failed)} failed", flush=True)
    return 1 if failed else 0
