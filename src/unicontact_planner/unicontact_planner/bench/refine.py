"""`unicontact bench refine`: time and error drop of the refinement (paper §3.3).

A fixed, seeded set of perturbed proposals: on a sphere, an ellipsoid and a box cloud
(analytic inward normals; S Voronoi regions on the curved clouds, one per box face), K in {3, 4} contacts are drawn in distinct
regions; the target wrench is placed near the boundary of what those contacts can produce
(90 % of the way from an interior wrench to the extreme wrench in a random direction,
found by an LP over the polyhedral cone with f_n <= f_max), so that moving the contacts
matters; each contact is then moved to another point of its region 2-8 mm away (--perturb-mm). The
timing covers the whole refinement call (KD-trees, QPs, projections), not IK.

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cases", type=int, default=200, help="number of perturbed proposals (default 200)")
    parser.add_argument("--points", type=int, default=2000, help="cloud size (default 2000)")
    parser.add_argument("--regions", type=int, default=8, help="regions per cloud (default 8)")
    parser.add_argument("--f-max", type=float, default=20.0, help="max normal force [N] (default 20)")
    parser.add_argument("--perturb-mm", type=float, nargs=2, default=(2.0, 8.0), metavar=("MIN", "MAX"),
                        help="distance range [mm] of the perturbed contacts from the true ones (default 2 8)")


def fibonacci_sphere(n: int, radius: float):
    """Points [n, 3] evenly on a sphere about the origin, inward normals [n, 3]."""
    import numpy as np
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z ** 2)
    unit = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return radius * unit, -unit


def ellipsoid_cloud(n: int, axes):
    """Points on the ellipsoid with semi-axes `axes` [m], inward normals (-gradient)."""
    import numpy as np
    unit, _ = fibonacci_sphere(n, 1.0)
    axes = np.asarray(axes, dtype=float)
    points = unit * axes
    normals = -points / axes ** 2
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def box_cloud(n: int, size):
    """Points on the faces of an axis-aligned box of edge lengths `size` [m], inward normals."""
    import numpy as np
    size = np.asarray(size, dtype=float)
    half = size / 2.0
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    pts, nrm = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        per_face = max(4, int(round(n * areas[axis] / (2.0 * areas.sum()))))
        side = int(np.ceil(np.sqrt(per_face * size[u] / size[v])))
        other = int(np.ceil(per_face / side))
        gu = (np.arange(side) + 0.5) / side * size[u] - half[u]
        gv = (np.arange(other) + 0.5) / other * size[v] - half[v]
        grid_u, grid_v = [g.ravel() for g in np.meshgrid(gu, gv)]
        for sign in (1.0, -1.0):
            p = np.zeros((grid_u.size, 3))
            p[:, u], p[:, v], p[:, axis] = grid_u, grid_v, sign * half[axis]
            m = np.zeros_like(p)
            m[:, axis] = -sign
            pts.append(p)
            nrm.append(m)
    return np.concatenate(pts), np.concatenate(nrm)


def face_labels(normals):
    """Region label per point of `box_cloud`: one region per face (6)."""
    import numpy as np
    axis = np.argmax(np.abs(normals), axis=1)
    return (2 * axis + (normals[np.arange(len(axis)), axis] > 0)).astype(np.int64)


def voronoi_labels(points, num_regions: int, rng):
    """Region label per point: nearest of `num_regions` farthest-point seeds."""
    import numpy as np
    seeds = [int(rng.integers(points.shape[0]))]
    dist = np.linalg.norm(points - points[seeds[0]], axis=1)
    for _ in range(num_regions - 1):
        seeds.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[seeds[-1]], axis=1))
    d = np.linalg.norm(points[:, None, :] - points[seeds][None, :, :], axis=2)
    return np.argmin(d, axis=1).astype(np.int64)


def boundary_wrench(points, normals, com, mu, num_edges, f_max, weights, rng, fraction=0.9):
    """A wrench [6] `fraction` of the way from an interior one to the extreme one in a random
    (weighted) direction, over f in the polyhedral cone of `mu` with f_n <= f_max."""
    import numpy as np
    from scipy.optimize import linprog
    from unicontact_perception.wrench import edge_wrenches
    E = edge_wrenches(points, normals, mu, num_edges, com).reshape(-1, 6).T  # 6 x K k_f
    K = points.shape[0]
    interior = E @ rng.uniform(0.1, 1.0, E.shape[1]) * (0.3 * f_max / num_edges)
    direction = rng.normal(size=6)
    A_ub = np.kron(np.eye(K), np.ones((1, num_edges)))  # normal force of each contact
    lp = linprog(-(direction * weights) @ E, A_ub=A_ub, b_ub=np.full(K, f_max), bounds=(0, None),
                 method="highs")
    if lp.status != 0:
        raise RuntimeError(f"boundary LP failed: {lp.message}")
    return interior + fraction * (E @ lp.x - interior)


def perturbed_proposal(points, labels, truth, rng, near=0.003, far=0.015):
    """Each true contact moved to a random point of its region at distance [near, far] [m]."""
    import numpy as np
    out = []
    for i in truth:
        members = np.flatnonzero(labels == labels[i])
        d = np.linalg.norm(points[members] - points[i], axis=1)
        ring = members[(d >= near) & (d <= far)]
        out.append(int(rng.choice(ring)) if ring.size else int(members[np.argmax(d <= far)]))
    return np.array(out, dtype=np.int64)


def make_cases(seed: int, num_cases: int, num_points: int, num_regions: int, f_max: float,
               near: float = 0.002, far: float = 0.008):
    """The fixed list of (name, points, normals, labels, proposal, truth, wrench, com)."""
    import numpy as np
    from unicontact_planner.refine.config import RefineConfig, characteristic_length
    rng = np.random.default_rng(seed)
    clouds = {"sphere": fibonacci_sphere(num_points, 0.05),
              "ellipsoid": ellipsoid_cloud(num_points, (0.06, 0.04, 0.03)),
              "box": box_cloud(num_points, (0.10, 0.06, 0.04))}
    # Regions are smooth patches, as a segmentation gives: Voronoi cells on the curved
    # clouds, faces on the box.
    labelled = {name: (p, n, face_labels(n) if name == "box" else voronoi_labels(p, num_regions, rng))
                for name, (p, n) in clouds.items()}
    config = RefineConfig(f_max=f_max)
    cases = []
    for c in range(num_cases):
        name = list(labelled)[c % len(labelled)]
        points, normals, labels = labelled[name]
        K = int(rng.integers(3, 5))
        regions = rng.choice(np.unique(labels), size=K, replace=False)
        truth = np.array([int(rng.choice(np.flatnonzero(labels == r))) for r in regions])
        com = np.zeros(3)
        weights = config.weights(characteristic_length(points, com, config))
        wrench = boundary_wrench(points[truth], normals[truth], com, config.mu, config.num_edges,
                                 f_max, weights, rng)
        proposal = perturbed_proposal(points, labels, truth, rng, near, far)
        cases.append((name, points, normals, labels, proposal, truth, wrench, com))
    return cases


def run(args: argparse.Namespace) -> dict:
    import numpy as np
    from unicontact_planner.refine.trust_region import RefineConfig, refine
    cases = make_cases(args.seed, args.cases, args.points, args.regions, args.f_max,
                       1e-3 * args.perturb_mm[0], 1e-3 * args.perturb_mm[1])
    config = RefineConfig(f_max=args.f_max)
    refine(*cases[0][1:4], cases[0][4], cases[0][6], cases[0][7], config)  # warm-up (imports, JIT of BLAS paths)
    results = [refine(points, normals, labels, proposal, wrench, com, config)
               for _, points, normals, labels, proposal, _, wrench, com in cases]
    t = np.array([r.time_ms for r in results])
    it = np.array([r.iterations for r in results])
    before_f = np.array([r.residual_before.force for r in results])
    before_t = np.array([r.residual_before.torque for r in results])
    after_f = np.array([r.residual_after.force for r in results])
    after_t = np.array([r.residual_after.torque for r in results])
    needed = np.array([not (r.residual_before.force <= config.tol_force and r.residual_before.torque <= config.tol_torque)
                       for r in results])
    success = np.array([r.success for r in results])
    od = np.array([r.optimization_distance for r in results])
    reasons = {reason: int(sum(r.stop_reason == reason for r in results))
               for reason in ("converged", "infeasible", "max_iterations", "step_too_small")}
    k_sizes = np.array([len(r.contact_indices) for r in results])
    figures = {
        "p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)),
        "n": len(results), "K": sorted(set(k_sizes.tolist())),
        "iterations_p50": float(np.percentile(it, 50)), "iterations_p95": float(np.percentile(it, 95)),
        "iterations_max": int(it.max()),
        "needed_position_step": int(needed.sum()),
        "force_error_before_mean": float(before_f.mean()), "torque_error_before_mean": float(before_t.mean()),
        "force_error_after_mean": float(after_f.mean()), "torque_error_after_mean": float(after_t.mean()),
        "force_error_after_max_success": float(after_f[success].max()) if success.any() else None,
        "torque_error_after_max_success": float(after_t[success].max()) if success.any() else None,
        "success_rate": float(success.mean()), "OD_mean_m": float(od.mean()), "stop_reasons": reasons,
        "p50_ms_needing_step": float(np.percentile(t[needed], 50)) if needed.any() else None,
    }
    lines = [
        f"refine: {len(results)} perturbed proposals (K in {figures['K']}, {args.points} points, "
        f"{args.regions} regions, f_max {args.f_max} N, mu {config.mu}), "
        f"{needed.sum()} not reachable by forces alone",
        f"  wrench error before: force {before_f.mean():.3g} N (median {np.median(before_f):.3g}), "
        f"torque {before_t.mean():.3g} N m (median {np.median(before_t):.3g})",
        f"  wrench error after:  force {after_f.mean():.3g} N (median {np.median(after_f):.3g}), "
        f"torque {after_t.mean():.3g} N m (median {np.median(after_t):.3g})",
        f"  success {100 * success.mean():.1f} %   stop reasons {reasons}",
        f"  iterations p50 {figures['iterations_p50']:.0f} p95 {figures['iterations_p95']:.0f} "
        f"max {figures['iterations_max']}   OD mean {1e3 * od.mean():.2f} mm",
        f"  time: all p50 {figures['p50_ms']:.3f} ms p95 {figures['p95_ms']:.3f} ms; "
        f"needing a position step p50 {figures['p50_ms_needing_step'] or 0.0:.3f} ms",
    ]
    figures["lines"] = lines
    return figures
