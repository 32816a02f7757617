"""`unicontact bench field`: how well cloud signed-distance readings (potential_field.py)
read the true signed distance near the surface, on the dev objects only; the objects,
queries, figures and readings are defined in bench/field_readings.py. Prints one table row
per reading, cloud type (closed / view) and split (edge / smooth / all), the time per
query of each reading relative to the nearest-point reading, and the timing at scale.

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse

READING_NAMES = ("nearest", "imls", "field", "field_spatial", "winding_field",
                 "winding_imls")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--per-kind", type=int, default=2,
                        help="bench objects per shape kind (default %(default)s)")
    parser.add_argument("--queries", type=int, default=6000,
                        help="band queries per cloud (default %(default)s)")
    parser.add_argument("--readings", default="nearest,field",
                        help="comma-separated readings from " + ", ".join(READING_NAMES)
                             + " (default %(default)s)")
    parser.add_argument("--no-meshes", action="store_true",
                        help="bench objects only (skip the Open3D primitives)")
    parser.add_argument("--scale-queries", type=int, default=100_000,
                        help="queries per call of the timing at scale (0: skip; default "
                             "%(default)s)")


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from unicontact_perception.errors import InvalidInput

    from .field_readings import (BAND, READINGS, SCALE_REPEATS, evaluate_readings,
                                 make_cases, summarise, time_at_scale)

    names = [n.strip() for n in args.readings.split(",") if n.strip()]
    unknown = [n for n in names if n not in READINGS]
    if unknown or not names:
        raise InvalidInput(f"unknown readings {unknown} (use {READING_NAMES})",
                           readings=args.readings)
    if "nearest" not in names:
        names.insert(0, "nearest")     # the timing reference
    seed = int(getattr(args, "seed", 0) or 0)
    cases = make_cases(seed, args.per_kind, meshes=not args.no_meshes)
    out = evaluate_readings(cases, names, args.queries, seed)
    figures: dict = {"seed": seed, "queries_per_cloud": args.queries,
                     "cases": [f"{c.name}/{c.cloud}" for c in cases], "readings": {}}
    lines = [f"# Cloud signed-distance readings vs the exact SDF (band +-{BAND * 1e3:.0f} mm; "
             f"{len(cases)} clouds x {args.queries} queries; seed {seed})", "",
             "| reading | cloud | split | n | false inside | false outside | unseen free "
             "| p50 [mm] | p95 [mm] | max [mm] |", "|---|---|---|---|---|---|---|---|---|---|"]
    reference = out["time"]["nearest"]
    for name in names:
        figures["readings"][name] = {}
        for cloud, splits in out["readings"][name].items():
            for split in ("edge", "smooth", "all"):
                parts = (splits["edge"] + splits["smooth"]) if split == "all" else splits[split]
                s = summarise(parts)
                figures["readings"][name].setdefault(cloud, {})[split] = s
                lines.append(
                    f"| {name} | {cloud} | {split} | {s['n']} | "
                    f"{s['false_inside_rate']:.4f} ({s['false_inside']}/{s['outside']}) | "
                    f"{s['false_outside_rate']:.4f} ({s['false_outside']}/{s['inside']}) | "
                    + (f"{s['unseen_free_rate']:.3f} | " if cloud == "view" else "- | ")
                    + f"{s['err_p50_mm']:.3f} | {s['err_p95_mm']:.3f} | {s['err_max_mm']:.2f} |")
        mine = out["time"][name]
        figures["readings"][name]["time_ratio"] = float(
            sum(mine.values()) / sum(reference[i] for i in mine))
    lines.append("")
    per_query = {name: 1e6 * sum(t.values()) / (args.queries * len(t))
                 for name, t in out["time"].items() if t}
    ratio = {name: figures["readings"][name]["time_ratio"] for name in per_query}
    lines.append("time per query [us] (ratio to nearest on the same clouds and queries, same "
                 "run): " + ", ".join(f"{name} {t:.2f} ({ratio[name]:.2f}x)"
                                      for name, t in per_query.items()))
    if args.scale_queries > 0:
        scale = time_at_scale(cases, args.scale_queries, seed)
        figures["at_scale"] = scale
        lines += ["", f"at scale ({args.scale_queries} queries per call, min of "
                  f"{SCALE_REPEATS} alternating runs): | cloud | N | build nearest / field "
                  "[ms] | evaluate nearest / field [ms] | ratio |"]
        lines += [f"| {r['case']}/{r['cloud']} | {r['points']} | {r['build_nearest_ms']:.1f} / "
                  f"{r['build_field_ms']:.1f} | {r['evaluate_nearest_ms']:.0f} / "
                  f"{r['evaluate_field_ms']:.0f} | {r['ratio']:.2f}x |" for r in scale]
    main = "field" if "field" in names else names[-1]
    per_call_ms = 1e3 * np.array(list(out["time"][main].values())) * (1e4 / args.queries)
    figures.update({"time_per_query_us": per_query,
                    "p50_ms": float(np.percentile(per_call_ms, 50)),
                    "p95_ms": float(np.percentile(per_call_ms, 95)),
                    "timing": f"{main}.evaluate, per 1e4 queries",
                    "lines": lines})
    return figures
