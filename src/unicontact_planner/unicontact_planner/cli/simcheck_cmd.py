"""`unicontact simcheck`: MuJoCo outcome of each claimed success (interfaces.md §6).

    unicontact simcheck RESULTS.jsonl --tasks TASKS.jsonl [--json OUT] [--render DIR]

RESULTS.jsonl: `synthesize --batch` output (result lines with "id"); TASKS.jsonl: its task
lines, each with a "mesh" key (the object's true shape: .obj / .stl / .ply in the cloud's
frame, metres; relative paths from the tasks file's folder). Each claimed success is
simulated (unicontact_planner.simcheck): held = the object moves < 1 cm and turns
< 10 deg under -wrench for 1 s, and no robot link is deeper than 2 mm in it.
Prints one line per success and sim SR; --json writes {"sim_SR", "n", "results":
[{"id", "held", "displacement_m", "rotation_deg", "max_penetration_m",
"start_penetration_m", "message"}], "skipped"}
(strict JSON: sim_SR null when n = 0, a diverged run's figures null);
--render DIR writes a PNG sequence per result (offscreen GL: MUJOCO_GL=egl by default,
osmesa where set; without one the images are skipped with a message).
Exit status: 0 every simulated success held (or none was claimed); 1 some did not; 2 bad
input (unreadable files, or claimed successes of which none could be simulated).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

EXIT_HELD, EXIT_NOT_HELD, EXIT_BAD_INPUT = 0, 1, 2


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("simcheck", help="MuJoCo outcome of claimed successes",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", metavar="RESULTS.jsonl", help="synthesize --batch results")
    p.add_argument("--tasks", required=True, metavar="TASKS.jsonl",
                   help="the batch's task lines (each with a \"mesh\")")
    p.add_argument("--json", metavar="OUT", help="write the figures as JSON")
    p.add_argument("--render", metavar="DIR", help="PNG frames per result under DIR/<id>/")
    p.add_argument("--hold", type=float, default=1.0, help="seconds the wrench is held (default 1)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from unicontact_perception.errors import UniContactError

    if args.render:
        from ..simcheck import prepare_offscreen_gl
        prepare_offscreen_gl()   # before mujoco is imported
    from ..simcheck import RenderUnavailable, SimConfig, check_files

    try:
        config = SimConfig(hold_s=args.hold)
        try:
            figures = check_files(Path(args.results), Path(args.tasks), config,
                                  Path(args.render) if args.render else None, log=print)
        except RenderUnavailable as exc:
            print(f"warning: {exc}; simulating without images", file=sys.stderr)
            figures = check_files(Path(args.results), Path(args.tasks), config, None, log=print)
    except (UniContactError, OSError) as exc:
        print(f"error [{getattr(exc, 'status', 'INVALID_INPUT')}]: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for item in figures["skipped"]:
        print(f"{item['id']}: skipped: {item['reason']}")
    sr = figures["sim_SR"]
    print((f"sim SR {sr:.3f}" if figures["n"] else "sim SR n/a")
          + f" over {figures['n']} claimed successes"
          + (f" ({len(figures['skipped'])} skipped)" if figures["skipped"] else ""))
    if args.json:
        # strict JSON: no claimed success simulated -> "sim_SR": null
        out = {**figures, "sim_SR": sr if figures["n"] else None}
        Path(args.json).write_text(json.dumps(out, indent=1, allow_nan=False) + "\n")
    if figures["n"] == 0:
        # nothing claimed: nothing to fail; claims that could not be simulated: bad input
        return EXIT_BAD_INPUT if figures["skipped"] else EXIT_HELD
    return EXIT_HELD if not math.isnan(sr) and sr == 1.0 else EXIT_NOT_HELD
