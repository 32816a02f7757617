"""`unicontact bench meshes`: shapes the bench set and the tuning never used, through the
batch path an outside evaluation calls (interfaces.md §2), checked against the meshes.

Objects: Open3D's primitive meshes (torus, cone, tetrahedron, octahedron, icosahedron;
6-12 cm; a torus has a hole, the polytopes sharp edges and vertices), each turned by a
seeded random rotation and centred at its volume centroid (the centre of mass of a
uniform solid). Clouds: 2048 area-uniform samples (own seeded sampling), written as
.npy N x 6 (exact inward normals) and N x 3 (normals left to the pipeline to estimate).
Wrenches (object frame, about the centre of mass): lift 0.3 kg, push 3 N horizontally,
twist 0.05 N m and lift 0.2 kg plus 0.02 N m, about seeded random directions.

Every task goes through `batch.BatchRunner` (what `synthesize --batch` runs); every
claimed success through bench/checks.py with the mesh itself (true normals) and its
signed distance (Open3D
RaycastingScene; the sign is the majority of 5 rays: one ray through an edge or vertex
of a polytope miscounts, which read a point 4.8 mm outside an icosahedron as inside).
Figures per hand: SR (verified), false successes, SR for N x 6 and N x 3 clouds, status
counts, total time p50 / p95 [ms], and sim SR (claimed successes MuJoCo holds / tasks,
simcheck.bench_sim: each task line carries its mesh, written as .obj); writes meshes.md
and meshes.json to --out-dir.

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .table1 import CONTACTS_PER_HAND, DEFAULT_HANDS

MESHES = ("torus", "cone", "tetrahedron", "octahedron", "icosahedron")
NUM_POINTS = 2048


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hands", default=",".join(DEFAULT_HANDS),
                        help="comma-separated robots (default %(default)s)")
    parser.add_argument("--out-dir", default="bench_out/meshes",
                        help="clouds, tasks, results, Markdown and JSON go here "
                             "(default %(default)s)")


def make_mesh(name: str, rng):
    """The Open3D primitive `name`, turned by a random rotation, centred at its volume
    centroid [m]."""
    import numpy as np
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    make = o3d.geometry.TriangleMesh
    mesh = {"torus": lambda: make.create_torus(0.045, 0.015, 40, 20),
            "cone": lambda: make.create_cone(0.035, 0.10, 40),
            "tetrahedron": lambda: make.create_tetrahedron(0.06),
            "octahedron": lambda: make.create_octahedron(0.05),
            "icosahedron": lambda: make.create_icosahedron(0.025)}[name]()
    mesh.rotate(Rotation.random(random_state=rng).as_matrix(), center=(0.0, 0.0, 0.0))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0     # signed tetrahedra
    mesh.translate(-((a + b + c) / 4.0 * volume[:, None]).sum(0) / volume.sum())
    return mesh


def sample_surface(mesh, n: int, rng):
    """n area-uniform points [n,3] on the mesh and their inward unit normals [n,3]."""
    import numpy as np

    from ..robots.surfaces import sample_triangles

    points, outward = sample_triangles(np.asarray(mesh.vertices), np.asarray(mesh.triangles),
                                       n, rng)
    return points, -outward


def mesh_signed_distance(mesh):
    """SDF(points [L,3]) -> [L] m, negative inside (majority sign of 5 rays)."""
    import numpy as np
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return lambda p: scene.compute_signed_distance(
        o3d.core.Tensor(np.asarray(p, dtype=np.float32)), nsamples=5).numpy().astype(float)


def make_tasks(out: Path, hands: list[str], seed: int) -> tuple[list[dict], dict]:
    """Batch task dictionaries (interfaces.md §2) and {mesh name: mesh}; writes the clouds."""
    import numpy as np
    import open3d as o3d

    rng = np.random.default_rng(seed)
    tasks, meshes = [], {}
    for name in MESHES:
        mesh = meshes[name] = make_mesh(name, rng)
        points, normals = sample_surface(mesh, NUM_POINTS, rng)
        np.save(out / f"{name}_6.npy", np.hstack([points, normals]))
        np.save(out / f"{name}_3.npy", points)
        o3d.io.write_triangle_mesh(str(out / f"{name}.obj"), mesh)
        h = rng.normal(size=2)
        h /= np.linalg.norm(h)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        wrenches = {"lift": [0, 0, 0.3 * 9.81, 0, 0, 0], "push": [3 * h[0], 3 * h[1], 0, 0, 0, 0],
                    "twist": [0, 0, 0, *(0.05 * axis)],
                    "combined": [0, 0, 0.2 * 9.81, *(0.02 * axis)]}
        for task_name, wrench in wrenches.items():
            for hand in hands:
                for columns in ("6", "3"):
                    tasks.append({"id": f"{name}/{task_name}/{hand}/{columns}",
                                  "cloud": str(out / f"{name}_{columns}.npy"),
                                  "wrench": [float(x) for x in wrench], "robot": hand,
                                  "contacts": CONTACTS_PER_HAND.get(hand, 3), "seed": seed,
                                  "mesh": str(out / f"{name}.obj")})
    return tasks, meshes


def run(args: argparse.Namespace) -> dict:
    import numpy as np

    from unicontact_perception.errors import InvalidInput

    from ..batch import BatchRunner
    from ..robots import load_robot
    from .checks import TriangleSurface, check_result

    hands = [h.strip() for h in args.hands.split(",") if h.strip()]
    if not hands:
        raise InvalidInput("--hands lists no robot")
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seed = int(getattr(args, "seed", 0) or 0)
    tasks, meshes = make_tasks(out, hands, seed)
    sdfs = {name: mesh_signed_distance(mesh) for name, mesh in meshes.items()}
    surfaces = {name: TriangleSurface(np.asarray(mesh.vertices), np.asarray(mesh.triangles))
                for name, mesh in meshes.items()}
    runner = BatchRunner()
    records, results = [], []
    for task in tasks:
        result = runner.run_task(task)
        results.append(result)
        mesh_name, task_name, hand, columns = task["id"].split("/")
        failures = []
        if result["success"]:
            robot = load_robot(hand)
            failures = check_result(result, robot.urdf_path, robot.floating_base,
                                    sdfs[mesh_name], num_contacts=task["contacts"],
                                    surface=surfaces[mesh_name]).failures
        records.append({"id": task["id"], "hand": hand, "columns": int(columns),
                        "status": result["status"], "claimed": bool(result["success"]),
                        "verified": bool(result["success"]) and not failures,
                        "failures": failures, "total_ms": result["timing_ms"]["total"],
                        "message": result.get("message", "")[:200]})
    from ..simcheck import bench_sim
    sim = bench_sim(results, tasks)
    per_hand = {}
    for hand in hands:
        mine = [r for r in records if r["hand"] == hand]
        status: dict[str, int] = {}
        for r in mine:
            status[r["status"]] = status.get(r["status"], 0) + 1
        per_hand[hand] = {
            "SR": float(np.mean([r["verified"] for r in mine])),
            "false_successes": sum(r["claimed"] and not r["verified"] for r in mine),
            "SR_normals_given": float(np.mean([r["verified"] for r in mine if r["columns"] == 6])),
            "SR_normals_estimated": float(np.mean([r["verified"] for r in mine
                                                   if r["columns"] == 3])),
            "total_ms_p50": float(np.percentile([r["total_ms"] for r in mine], 50)),
            "total_ms_p95": float(np.percentile([r["total_ms"] for r in mine], 95)),
            "n": len(mine), "status": status, "sim_SR": sim[hand]["sim_SR"],
            "sim_held": sim[hand]["sim_held"], "sim_n": sim[hand]["sim_n"]}
    totals = [r["total_ms"] for r in records]
    lines = [f"# Held-out meshes ({', '.join(MESHES)}; seed {seed})", "",
             "| hand | n | SR | sim SR | false succ. | SR N x 6 | SR N x 3 | total p50 [ms] "
             "| total p95 [ms] |", "|---|---|---|---|---|---|---|---|---|"]
    for hand, h in per_hand.items():
        lines.append(f"| {hand} | {h['n']} | {h['SR']:.2f} | {h['sim_SR']:.2f} | "
                     f"{h['false_successes']} | "
                     f"{h['SR_normals_given']:.2f} | {h['SR_normals_estimated']:.2f} | "
                     f"{h['total_ms_p50']:.1f} | {h['total_ms_p95']:.1f} |")
    lines += [""] + [f"- {hand}: status {h['status']}" for hand, h in per_hand.items()]
    figures = {"seed": seed, "meshes": list(MESHES), "hands": per_hand,
               "p50_ms": float(np.percentile(totals, 50)),
               "p95_ms": float(np.percentile(totals, 95))}
    (out / "meshes.md").write_text("\n".join(lines) + "\n")
    (out / "meshes.json").write_text(json.dumps({**figures, "records": records}, indent=1))
    figures["lines"] = lines + ["", f"wrote {out / 'meshes.md'}, meshes.json"]
    return figures
