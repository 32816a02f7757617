"""`unicontact synthesize`: one contact set, or a batch of tasks (interfaces.md §2).

Single:  unicontact synthesize --cloud PATH --wrench FX FY FZ TX TY TZ --robot NAME_OR_URDF
             --contacts K [--contact-frames F1,F2] [--mu 0.5] [--friction-margin 0.2]
             [--seed N] [--com X Y Z] [--init network|random] [--json OUT]
         or a task instead of --wrench: --task lift --mass 0.5 | --task push --direction X Y Z
             --force F | --task pull --direction ... --force F | --task turn --axis X Y Z
             --point X Y Z --torque T
Batch:   unicontact synthesize --batch TASKS.jsonl --out RESULTS.jsonl [--friction-margin M]
             (M: the margin of task lines without a "friction_margin" key)
Exit status: 0 success; 1 the task failed (result says why); 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_SUCCESS, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("synthesize", help="synthesize contacts, forces and joint values",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cloud", help=".npy (N x 6 xyz + inward normal, or N x 3), .ply or .pcd")
    p.add_argument("--wrench", nargs=6, type=float, metavar=("FX", "FY", "FZ", "TX", "TY", "TZ"),
                   help="wrench the robot applies [N, N m], object frame, torque about --com")
    p.add_argument("--robot", help="bundled robot name (unicontact robots) or a URDF path")
    p.add_argument("--contacts", type=int, help="number of contacts K")
    p.add_argument("--contact-frames", help="comma-separated contact links (default: detected)")
    p.add_argument("--mu", type=float, default=0.5, help="friction coefficient (default 0.5)")
    p.add_argument("--friction-margin", type=float, default=None, metavar="M",
                   help="plan forces in the cones of mu x (1 - M), 0-0.9 (default 0.2), so "
                        "they stay inside the true cone under normal and friction errors")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--com", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="centre of mass [m] (default: the frame origin)")
    p.add_argument("--init", choices=("heuristic", "random", "network"), default="heuristic",
                   help="contact initializer: heuristic (robot-aware, default), random "
                        "(uniform in the regions), network (UniContactNet)")
    p.add_argument("--json", metavar="OUT", help="write the result JSON to OUT")
    p.add_argument("--batch", metavar="TASKS.jsonl", help="run every task line of a JSONL file")
    p.add_argument("--out", metavar="RESULTS.jsonl", help="batch results (one line per task)")
    p.add_argument("--time-budget", type=float, default=None,
                   help="wall-clock cap per task [s] (default 60, pipeline.DEFAULT_TIME_CAP_S; "
                        "0 = none; the work budget, not the clock, decides the result below it)")
    tasks = p.add_argument_group("task instead of --wrench")
    tasks.add_argument("--task", choices=("lift", "push", "pull", "turn"))
    tasks.add_argument("--mass", type=float, help="lift: mass [kg]")
    tasks.add_argument("--up", nargs=3, type=float, default=(0.0, 0.0, 1.0), help="lift: up direction")
    tasks.add_argument("--direction", nargs=3, type=float, help="push/pull: direction")
    tasks.add_argument("--force", type=float, help="push/pull: force [N]")
    tasks.add_argument("--axis", nargs=3, type=float, help="turn: joint axis")
    tasks.add_argument("--point", nargs=3, type=float, help="turn: a point on the axis [m]")
    tasks.add_argument("--torque", type=float, help="turn: torque about the axis [N m]")
    p.set_defaults(func=run)


def _task_wrench(args: argparse.Namespace, com) -> list[float]:
    from unicontact_perception.errors import InvalidInput
    from unicontact_planner import tasks

    def need(*names: str) -> None:
        missing = [n for n in names if getattr(args, n) is None]
        if missing:
            raise InvalidInput(f"--task {args.task} needs " + ", ".join("--" + m for m in missing))

    if args.task == "lift":
        need("mass")
        return tasks.lift(args.mass, up=args.up).tolist()
    if args.task in ("push", "pull"):
        need("direction", "force")
        return getattr(tasks, args.task)(args.direction, args.force).tolist()
    need("axis", "point", "torque")
    return tasks.turn(args.axis, args.point, args.torque, com=com).tolist()


def _task_from_args(args: argparse.Namespace) -> dict:
    from unicontact_perception.errors import InvalidInput

    missing = [flag for flag, value in (("--cloud", args.cloud), ("--robot", args.robot),
                                        ("--contacts", args.contacts)) if value is None]
    if args.wrench is None and args.task is None:
        missing.append("--wrench (or --task)")
    if missing:
        raise InvalidInput("missing " + ", ".join(missing))
    com = list(args.com) if args.com else [0.0, 0.0, 0.0]
    wrench = list(args.wrench) if args.wrench else _task_wrench(args, com)
    task = {"cloud": args.cloud, "wrench": wrench, "robot": args.robot, "contacts": args.contacts,
            "mu": args.mu, "seed": args.seed, "com": com, "init": args.init}
    if args.friction_margin is not None:
        task["friction_margin"] = args.friction_margin
    if args.contact_frames:
        task["contact_frames"] = [f.strip() for f in args.contact_frames.split(",") if f.strip()]
    return task


def run(args: argparse.Namespace) -> int:
    from unicontact_perception.errors import InvalidInput, UniContactError

    from ..batch import BatchRunner
    from ..pipeline import DEFAULT_TIME_CAP_S

    try:
        runner = BatchRunner(DEFAULT_TIME_CAP_S if args.time_budget is None else args.time_budget,
                             friction_margin=args.friction_margin)
    except InvalidInput as exc:
        print(f"error [{exc.status}]: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.batch:
        if not args.out:
            print("error: --batch needs --out RESULTS.jsonl", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            counts = runner.run_file(Path(args.batch), Path(args.out))
        except (OSError, InvalidInput) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        print(f"{counts['success']}/{counts['total']} tasks succeeded; results in {args.out}")
        return EXIT_SUCCESS
    try:
        task = _task_from_args(args)
        result = runner.run_task(task, raise_errors=True)
    except (UniContactError, OSError) as exc:
        status = getattr(exc, "status", "INVALID_INPUT")
        print(f"error [{status}]: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    text = json.dumps(result, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text if not args.json else _summary(result))
    return EXIT_SUCCESS if result["success"] else EXIT_FAILED


def _summary(result: dict) -> str:
    head = f"{result['status']}: {result['robot']}"
    if not result["success"]:
        return f"{head}: {result['message']}"
    err = result["wrench_error"]
    return (f"{head}: {len(result['contacts'])} contacts, wrench error {err['force']:.2e} N / "
            f"{err['torque']:.2e} N m, OD {result['optimization_distance'] * 1e3:.1f} mm, "
            f"{result['timing_ms']['total']:.0f} ms")

