"""`unicontact robots [--json] [DESCRIPTION ...]`: list the bundled robots (interfaces.md
§2), or describe the given URDF / MJCF files the same way (what `--robot FILE` would load:
detected contact frames, dof).

JSON: a list of {"name", "urdf" (absolute path of the description, URDF or MJCF),
"floating_base", "contact_frames", "dof", "description"}, plus "format" ("urdf" |
"mjcf") for described files. Heavy imports happen inside the handler.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "robots", help="list the bundled robots",
        description="List the bundled robots (add one by dropping a URDF, plus an optional "
                    "YAML sidecar, into unicontact_planner/robots/data/).")
    parser.add_argument("--json", action="store_true", help="print a JSON list")
    parser.add_argument("descriptions", nargs="*", metavar="DESCRIPTION",
                        help="URDF or MJCF files to describe instead of the bundled robots")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from unicontact_perception.errors import UniContactError
    from unicontact_planner.robots import bundled_robots, load_robot

    try:
        if getattr(args, "descriptions", None):
            robots = []
            for path in args.descriptions:
                robot = load_robot(path)
                robots.append({"name": robot.name, "urdf": robot.urdf_path,
                               "floating_base": robot.floating_base,
                               "contact_frames": list(robot.contact_frames),
                               "dof": robot.dof, "description": robot.description,
                               "format": robot.description_format})
        else:
            robots = bundled_robots()
    except UniContactError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(robots, indent=2))
        return 0
    width = max(len(r["name"]) for r in robots)
    for r in robots:
        base = "floating" if r["floating_base"] else "fixed"
        print(f"{r['name']:<{width}}  dof {r['dof']:>2}  {base:<8}  "
              f"{len(r['contact_frames'])} contact frames  {r['description']}")
        print(f"{'':<{width}}  {r['urdf']}")
    return 0
