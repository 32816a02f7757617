"""`unicontact bench regions`: time the enumerate-and-decide step of region sets (§3.1).

Main timing: decide_region_sets (enumerate all C(S+K-1, K) multisets, decide eq. (1),
rank) on procedural 2048-point object clouds (sphere, box, cylinder, superquadric) with
S = 16, K = 3 (816 sets), mu = 0.5, k_f = 8, for three target wrenches (a lift, a push
with twist, and w = 0 = force closure). Segmentation is timed separately. Scaling rows
vary S, K and points per region one at a time around the default.
Top-level imports stay light (the CLI imports this module for --help).
"""

from __future__ import annotations

import argparse
import time

WRENCHES = {
    "lift": (0.0, 0.0, 9.81, 0.0, 0.0, 0.0),
    "push_twist": (2.0, 1.0, 3.0, 0.05, -0.10, 0.02),
    "closure": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=int, default=2048, help="points per object cloud")
    parser.add_argument("--regions", type=int, default=16, help="S (default 16)")
    parser.add_argument("--contacts", type=int, default=3, help="K (default 3)")
    parser.add_argument("--points-per-region", type=int, default=8,
                        help="generator points sampled per region (default 8)")
    parser.add_argument("--repeats", type=int, default=10,
                        help="timed runs per shape and wrench (default 10)")
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling rows")


def _percentiles(samples_ms: list[float]) -> tuple[float, float]:
    import numpy as np

    return float(np.percentile(samples_ms, 50)), float(np.percentile(samples_ms, 95))


def _time_decide(cloud, regions, wrench, config, repeats: int) -> tuple[list[float], object]:
    from ..region_sets import decide_region_sets

    decide_region_sets(cloud, regions, wrench, config)  # warm-up (imports, caches)
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = decide_region_sets(cloud, regions, wrench, config)
        times.append((time.perf_counter() - t0) * 1e3)
    return times, result


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from ..object_cloud import ObjectCloud
    from ..region_sets import RegionSetConfig
    from ..segmentation import SegmentationConfig, segment
    from ..shapes import SHAPES

    seed = int(getattr(args, "seed", 0))
    clouds = {}
    for k, (name, factory) in enumerate(SHAPES.items()):
        pts, nrm = factory(args.points, rng=seed + k)
        clouds[name] = ObjectCloud.create(pts, nrm, frame="object", com=np.zeros(3))

    def regions_for(cloud, S):
        return segment(cloud, SegmentationConfig(num_regions=S, seed=seed))

    seg_ms, all_ms, rows = [], [], {}
    base_cfg = RegionSetConfig(num_contacts=args.contacts,
                               points_per_region=args.points_per_region, seed=seed)
    lines = [f"region sets: {args.points} points, S={args.regions}, K={args.contacts}, "
             f"{args.points_per_region} points/region, mu={base_cfg.mu}, k_f={base_cfg.num_edges}",
             f"{'shape':<13}{'wrench':<12}{'sets':>6}{'feasible':>9}{'nnls':>6}"
             f"{'p50 ms':>9}{'p95 ms':>9}"]
    for name, cloud in clouds.items():
        t0 = time.perf_counter()
        regions = regions_for(cloud, args.regions)
        seg_ms.append((time.perf_counter() - t0) * 1e3)
        for wname, w in WRENCHES.items():
            times, res = _time_decide(cloud, regions, np.array(w), base_cfg, args.repeats)
            all_ms += times
            p50, p95 = _percentiles(times)
            rows[f"{name}/{wname}"] = {"p50_ms": p50, "p95_ms": p95, "sets": len(res.sets),
                                       "feasible": int(res.feasible.sum()),
                                       "nnls_calls": res.nnls_calls,
                                       "subsets": res.num_subsets}
            lines.append(f"{name:<13}{wname:<12}{len(res.sets):>6}{int(res.feasible.sum()):>9}"
                         f"{res.nnls_calls:>6}{p50:>9.2f}{p95:>9.2f}")
    p50, p95 = _percentiles(all_ms)
    seg50, _ = _percentiles(seg_ms)
    lines.append(f"all: p50 {p50:.2f} ms, p95 {p95:.2f} ms over {len(all_ms)} runs "
                 f"(target p50 <= 50 ms); segmentation (k-means) p50 {seg50:.1f} ms")
    figures = {"p50_ms": p50, "p95_ms": p95, "segmentation_p50_ms": seg50, "cases": rows,
               "config": {"points": args.points, "S": args.regions, "K": args.contacts,
                          "points_per_region": args.points_per_region, "mu": base_cfg.mu,
                          "num_edges": base_cfg.num_edges, "repeats": args.repeats}}
    if not args.no_scaling:
        scaling, more = _scaling(clouds, regions_for, args, base_cfg, seed)
        figures["scaling"] = scaling
        lines += more
    figures["lines"] = lines
    return figures


def _scaling(clouds, regions_for, args, base_cfg, seed) -> tuple[dict, list[str]]:
    """p50 over (box, superquadric) x (lift, push_twist) varying one parameter at a time."""
    from dataclasses import replace

    import numpy as np

    reps = max(3, args.repeats // 3)
    picked = [clouds["box"], clouds["superquadric"]]
    wrenches = [np.array(WRENCHES["lift"]), np.array(WRENCHES["push_twist"])]
    region_cache: dict = {}

    def measure(S, cfg):
        times, sets, calls = [], 0, []
        for i, cloud in enumerate(picked):
            regions = region_cache.setdefault((i, S), regions_for(cloud, S))
            for w in wrenches:
                t, res = _time_decide(cloud, regions, w, cfg, reps)
                times += t
                sets, calls = len(res.sets), calls + [res.nnls_calls]
        return {"p50_ms": _percentiles(times)[0], "sets": sets,
                "nnls_calls_mean": float(np.mean(calls))}

    out: dict = {"S": [], "K": [], "points_per_region": []}
    lines = ["scaling (box + superquadric, lift + push_twist; one parameter varied):",
             f"{'param':<20}{'value':>6}{'sets':>7}{'nnls':>7}{'p50 ms':>9}"]
    for S in (8, 16, 24, 32):
        out["S"].append({"S": S, **measure(S, base_cfg)})
    for K in (1, 2, 3, 4):
        out["K"].append({"K": K, **measure(args.regions, replace(base_cfg, num_contacts=K))})
    for m in (4, 8, 16, 32):
        out["points_per_region"].append(
            {"points_per_region": m, **measure(args.regions, replace(base_cfg, points_per_region=m))})
    for key, rows in out.items():
        for row in rows:
            lines.append(f"{key:<20}{row[key]:>6}{row['sets']:>7}{row['nnls_calls_mean']:>7.0f}"
                         f"{row['p50_ms']:>9.2f}")
    return out, lines
