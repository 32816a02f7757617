"""`unicontact bench ik`: two-stage IK (paper §3.4) on random reachable contact sets.

Cases: a configuration of the robot is sampled; K of its fingertip pad points become the
contacts, on a sphere through them whose surface the rest of the robot does not enter
(`reachable_sphere_case`); the IK starts from its own seeds (the sampled configuration is
not given to it). Figures per robot: success rate, reach error, penetration and time
(both stages together, including the KD-tree build). Top-level imports stay light
(argparse/stdlib); numpy, pinocchio etc. are imported inside the functions.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

DEFAULT_ROBOTS = ("allegro", "m_allegro", "panda_hand", "kinova_kg3", "movo_right")


@dataclass(frozen=True)
class SphereCase:
    """A reachable contact set on an object made of K spheres (world frame) [m].

    Sphere i touches contact link i at its pad point, tangent there (its centre lies along
    the pad's outward normal), so the contact normal is well defined and the pad faces the
    object. q_true: the configuration the case was made from; frames: contact link per
    contact; contacts/normals [K,3] (inward); centres [K,3], radii [K]; cloud_points /
    cloud_normals [N,3]: the union's surface (points inside another sphere removed)."""

    q_true: Any
    frames: tuple
    contacts: Any
    normals: Any
    centres: Any
    radii: Any
    cloud_points: Any
    cloud_normals: Any

    def signed_distance(self, points):
        """Analytic signed distance [L] of points [L,3] to the union (< 0 inside) [m]."""
        import numpy as np

        d = np.linalg.norm(points[:, None, :] - self.centres[None], axis=2) - self.radii
        return d.min(axis=1)


def fibonacci_sphere(num_points: int, centre, radius: float):
    """Evenly spread points on a sphere and their inward normals [N,3]."""
    import numpy as np

    i = np.arange(num_points) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / num_points)
    theta = np.pi * (1.0 + 5.0 ** 0.5) * i
    out = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    return np.asarray(centre) + radius * out, -out


def grasp_like_configuration(robot, rng, spread=(0.2, 0.85)):
    """Random joints drawn from the inner part of each finite range (base at identity)."""
    import numpy as np

    q = robot.random_configuration(rng)
    finite = np.isfinite(robot.lower) & np.isfinite(robot.upper) & (robot.upper - robot.lower < 50)
    if robot.floating_base:
        finite[:7] = False
    u = rng.uniform(*spread, size=len(q))
    q[finite] = robot.lower[finite] + u[finite] * (robot.upper[finite] - robot.lower[finite])
    return robot.clamp(q)


def reachable_sphere_case(robot, num_contacts: int, rng, num_points: int = 2048,
                          clearance: float = 2e-3, exclusion_radius: float = 0.012,
                          radius_range=(0.012, 0.035), max_tries: int = 2000) -> SphereCase:
    """Random reachable contacts on a sphere-union object touched only at the pads."""
    import numpy as np

    from unicontact_planner.ik.solver import default_collisions

    surfaces = robot.contact_surfaces
    samples = robot.link_samples
    allowed = default_collisions(robot)
    for _ in range(max_tries):
        q = grasp_like_configuration(robot, rng)
        frames = tuple(str(f) for f in rng.choice(robot.contact_frames, size=num_contacts,
                                                  replace=False))
        fids = np.array([surfaces[f].frame_id for f in frames])
        local = np.array([surfaces[f].points[surfaces[f].tip_index] for f in frames])
        local_n = np.array([surfaces[f].normals[surfaces[f].tip_index] for f in frames])
        tips = robot.point_positions(q, fids, local)
        rot = np.stack([robot.frame_placement(q, int(f)).rotation for f in fids])
        pads = np.einsum("kij,kj->ki", rot, local_n)
        radii = rng.uniform(*radius_range, size=num_contacts)
        centres = tips + radii[:, None] * pads
        case = SphereCase(q, frames, tips, pads, centres, radii, None, None)
        keep = np.ones(len(samples.points), dtype=bool)
        for f, p in zip(fids, local):
            keep &= ~((samples.frame_ids == f)
                      & (np.linalg.norm(samples.points - p, axis=1) < exclusion_radius))
        X = robot.point_positions(q, samples.frame_ids[keep], samples.points[keep])
        if np.min(case.signed_distance(X)) < clearance:
            continue
        gaps = np.linalg.norm(tips[:, None] - centres[None], axis=2) - radii
        np.fill_diagonal(gaps, np.inf)
        if gaps.min() < clearance:
            continue  # a contact would sit inside another sphere
        if any(p not in allowed for p in robot.self_collisions(q)):
            continue
        counts = np.full(num_contacts, num_points // num_contacts)
        counts[: num_points - counts.sum()] += 1
        pts, nrm = [], []
        for c, r, n in zip(centres, radii, counts):
            p, nn = fibonacci_sphere(int(n), c, r)
            pts.append(p)
            nrm.append(nn)
        pts, nrm = np.vstack(pts), np.vstack(nrm)
        outside = case.signed_distance(pts) > -1e-9
        return SphereCase(q, frames, tips, pads, centres, radii, pts[outside], nrm[outside])
    raise RuntimeError(f"no reachable sphere case for {robot.name} with K={num_contacts}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", default=",".join(DEFAULT_ROBOTS),
                        help="comma-separated robot names (default: %(default)s)")
    parser.add_argument("--cases", type=int, default=30, help="cases per robot")
    parser.add_argument("--points", type=int, default=2048, help="object cloud size")
    parser.add_argument("--contacts", type=int, default=3,
                        help="contacts per case (capped at the robot's contact links)")


def _percentiles(values) -> dict:
    import numpy as np

    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from unicontact_planner.ik.solver import IKConfig, solve_contact_ik
    from unicontact_planner.robots import load_robot

    config = IKConfig()
    figures: dict = {"robots": {}, "cloud_points": args.points}
    lines = [f"{'robot':12s} {'n':>4s} {'SR':>6s} {'reach p50/max mm':>17s} "
             f"{'pen p50/max mm':>15s} {'time p50/p95 ms':>16s}  failures"]
    headline = None
    for name in [r.strip() for r in args.robots.split(",") if r.strip()]:
        robot = load_robot(name)
        rng = np.random.default_rng(args.seed)
        K = min(args.contacts, len(robot.contact_frames))
        times, reach, pen, ok, reasons = [], [], [], 0, {}
        solve_contact_ik(robot, *_warmup(robot, K, rng, args.points), config)
        for _ in range(args.cases):
            case = reachable_sphere_case(robot, K, rng, num_points=args.points,
                                         exclusion_radius=config.contact_exclusion_radius)
            res = solve_contact_ik(robot, case.contacts, case.normals, case.cloud_points,
                                   case.cloud_normals, config, rng=rng)
            times.append(res.time_ms)
            reach.append(float(res.reach_error.max()) * 1e3)
            pen.append(res.max_penetration * 1e3)
            ok += res.success
            reasons[str(res.failure_reason)] = reasons.get(str(res.failure_reason), 0) + 1
        t, r, p = _percentiles(times), _percentiles(reach), _percentiles(pen)
        figures["robots"][name] = {"n": args.cases, "contacts": K,
                                   "success_rate": ok / args.cases, "time_ms": t,
                                   "reach_error_mm": r, "penetration_mm": p,
                                   "outcomes": reasons}
        lines.append(f"{name:12s} {args.cases:4d} {ok / args.cases:6.2f} "
                     f"{r['p50']:8.3f}/{r['max']:8.3f} {p['p50']:7.3f}/{p['max']:7.3f} "
                     f"{t['p50']:8.2f}/{t['p95']:7.2f}  {reasons}")
        if headline is None or name == "allegro":
            headline = t
    figures["p50_ms"] = headline["p50"] if headline else 0.0
    figures["p95_ms"] = headline["p95"] if headline else 0.0
    figures["headline_robot"] = "allegro" if "allegro" in figures["robots"] else (
        next(iter(figures["robots"]), None))
    figures["lines"] = lines
    return figures


def _warmup(robot, K, rng, num_points):
    case = reachable_sphere_case(robot, K, rng, num_points=num_points)
    return case.contacts, case.normals, case.cloud_points, case.cloud_normals
