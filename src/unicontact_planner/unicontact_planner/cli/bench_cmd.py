"""`unicontact bench NAME [--json OUT]`: benchmarks that print numbers and write JSON.

Each benchmark module defines
    add_arguments(parser) -> None     its own options
    run(args) -> dict                 figures; must contain "p50_ms", "p95_ms" (its main
                                      timing) and "lines" (list[str], the printed table);
                                      may contain "exit_status" (non-zero: the bench
                                      failed, e.g. `hands` on an INTERNAL_ERROR)
This command adds "machine" (CPU model, threads) and writes the JSON (interfaces.md §4).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
from pathlib import Path

BENCHES = {
    "regions": "unicontact_perception.bench.regions",
    "segmentation_node": "unicontact_bringup.bench_segmentation_node",
    "scene": "unicontact_perception.bench.scene",
    "refine": "unicontact_planner.bench.refine",
    "ik": "unicontact_planner.bench.ik",
    "table1": "unicontact_planner.bench.table1",
    "meshes": "unicontact_planner.bench.meshes",
    "hands": "unicontact_planner.bench.hands",
    "ros": "unicontact_bringup.bench_ros_roundtrip",
    "faults": "unicontact_bringup.fault_bench",
    "env": "unicontact_bringup.env_bench",
}


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        threads = len(os.sched_getaffinity(0))
    except AttributeError:
        threads = os.cpu_count() or 1
    return {"cpu": cpu, "threads": threads, "python": platform.python_version()}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark: " + ", ".join(BENCHES))
    bench_parsers = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, module_name in BENCHES.items():
        sub = bench_parsers.add_parser(name, help=f"benchmark {name}")
        sub.add_argument("--json", metavar="OUT", help="write the figures as JSON to OUT")
        sub.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        sub.set_defaults(func=_run, bench_module=module_name)
        try:
            importlib.import_module(module_name).add_arguments(sub)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            sub.description = "(not available in this build)"


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(args.bench_module)
    figures = module.run(args)
    status = int(figures.pop("exit_status", 0))
    figures["machine"] = machine_info()
    for line in figures.pop("lines", []):
        print(line)
    print(f"p50 {figures['p50_ms']:.3f} ms   p95 {figures['p95_ms']:.3f} ms   "
          f"({figures['machine']['cpu']}, {figures['machine']['threads']} threads)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(figures, indent=2, default=float))
        print(f"wrote {args.json}")
    if status:
        print(f"bench {args.bench} failed (exit status {status})")
    return status
