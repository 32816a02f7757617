"""`unicontact bench meshes`: shapes the tuning never used, through the batch path an
outside evaluation calls (interfaces.md §2), every claimed success checked against the
true mesh (bench/checks.py with the mesh's signed distance) and, unless --no-sim, dropped
into MuJoCo (simcheck.simulate_claim; "sim SR" = claimed successes MuJoCo holds / tasks,
beside the verified SR). docs/benchmarks.md.

--set primitives (default; the original bench; clouds and wrenches as before, task lines
plus "mesh", the mesh as .obj for the MuJoCo check):
Open3D's primitive meshes (torus, cone, tetrahedron, octahedron, icosahedron; 6-12 cm; a
torus has a hole, the polytopes sharp edges and vertices), each turned by a seeded random
rotation and centred at its volume centroid (the centre of mass of a uniform solid).
Clouds: 2048 area-uniform samples (own seeded sampling), written as .npy N x 6 (exact
inward normals) and N x 3 (normals left to the pipeline to estimate). Wrenches (object
frame, about the centre of mass): lift 0.3 kg, push 3 N horizontally, twist 0.05 N m and
lift 0.2 kg plus 0.02 N m, about seeded random directions. The mesh's signed distance:
Open3D RaycastingScene, sign the majority of 5 rays (one ray through an edge or vertex of
a polytope miscounts, which read a point 4.8 mm outside an icosahedron as inside).
Figures per hand: SR (verified), sim SR, false successes, SR for N x 6 and N x 3 clouds,
status counts, total time p50 / p95 [ms].

--set dev | heldout: third-party meshes (scenarios/meshes.py: robosuite and pybullet_data
objects, random_urdfs; the fixed DEV / HELDOUT split), each as a full N x 6 cloud and a
single-view Kinect-like cloud, lift / push / twist / lift_tilt wrenches (bench/mesh_tasks.py).
Figures per hand: verified SR on full clouds, on single views, and on the single views
whose visible surface can produce the wrench (a feasible region set exists: the bench's
own computation, not the result's), sim SR on full clouds and on single views, false
successes, status counts, IK failure classes, total time p50 / p95 per task, IK time p50
over solved tasks.

Phases: default = write the tasks, run them (batch.BatchRunner, what `synthesize --batch`
runs), evaluate; --write-tasks DIR only writes DIR/tasks.jsonl (+ clouds/, meshes/,
bench.json); --results R.jsonl [--tasks DIR] evaluates results produced elsewhere (e.g. by
an older checkout's `synthesize --batch DIR/tasks.jsonl`); --compare OLD.jsonl NEW.jsonl
[--tasks DIR] evaluates both and prints SR and timing ratios (new / old). Writes meshes.md
and meshes.json to --out-dir.

Top-level imports stay light (argparse/stdlib): `unicontact --help` imports this module.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import sys
import time
from pathlib import Path

from ..scenarios.hands import CONTACTS_PER_HAND, DEFAULT_HANDS

MESHES = ("torus", "cone", "tetrahedron", "octahedron", "icosahedron")
NUM_POINTS = 2048
SETS = ("primitives", "dev", "heldout")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hands", default=",".join(DEFAULT_HANDS),
                        help="comma-separated robots (default %(default)s)")
    parser.add_argument("--out-dir", default="bench_out/meshes",
                        help="clouds, tasks, results, Markdown and JSON go here "
                             "(default %(default)s)")
    parser.add_argument("--set", dest="object_set", choices=SETS, default="primitives",
                        help="object set (default %(default)s: the original five Open3D "
                             "primitives; dev: for development and tuning; heldout: never "
                             "tuned on; docs/benchmarks.md)")
    parser.add_argument("--write-tasks", metavar="DIR",
                        help="only write DIR/tasks.jsonl, clouds, meshes and bench.json")
    parser.add_argument("--tasks", metavar="DIR",
                        help="the task directory --results / --compare refer to (default: "
                             "the results file's directory if it holds bench.json, else "
                             "--out-dir)")
    parser.add_argument("--results", metavar="RESULTS.jsonl",
                        help="evaluate these results (batch output lines with 'id') instead "
                             "of running the tasks")
    parser.add_argument("--compare", nargs=2, metavar=("OLD.jsonl", "NEW.jsonl"),
                        help="evaluate two result files on the same tasks; print ratios")
    parser.add_argument("--time-budget", type=float, default=None,
                        help="per-task wall-clock cap [s] for the batch runner (default: "
                             "BatchRunner's; 0 = no cap)")
    parser.add_argument("--no-sim", action="store_true",
                        help="skip the MuJoCo outcome check (the sim SR columns read nan)")
    parser.add_argument("--limit", type=int, default=None,
                        help="dev / heldout: only the first N objects of the set")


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


# ---------------------------------------------------------------- building the tasks


def _hands(args) -> list[str]:
    from unicontact_perception.errors import InvalidInput

    hands = [h.strip() for h in args.hands.split(",") if h.strip()]
    if not hands:
        raise InvalidInput("--hands lists no robot")
    return hands


def _primitive_meta(tasks: list[dict]) -> dict[str, dict]:
    meta = {}
    for task in tasks:
        name, kind, hand, columns = task["id"].split("/")
        meta[task["id"]] = {"object": name, "source": "open3d", "wrench": kind,
                            "view": columns, "hand": hand, "K": task["contacts"]}
    return meta


def build_tasks(set_name: str, out: Path, hands: list[str], seed: int,
                limit: int | None = None) -> tuple[list[dict], dict, dict]:
    """(tasks, bench metadata, {object: signed distance}) of a set, written under `out`
    (tasks.jsonl, bench.json, clouds, meshes)."""
    out.mkdir(parents=True, exist_ok=True)
    if set_name == "primitives":
        tasks, meshes = make_tasks(out, hands, seed)
        with (out / "tasks.jsonl").open("w") as f:
            for task in tasks:
                f.write(json.dumps(task) + "\n")
        bench = {"set": "primitives", "seed": seed, "hands": hands,
                 "objects": [{"name": n} for n in MESHES], "dropped": [],
                 "tasks": _primitive_meta(tasks)}
        (out / "bench.json").write_text(json.dumps(bench, indent=1))
        return tasks, bench, {name: mesh_signed_distance(m) for name, m in meshes.items()}
    from unicontact_perception.errors import InvalidInput

    from ..scenarios.meshes import object_set
    from .mesh_tasks import write_tasks

    if limit is not None and limit < 1:
        raise InvalidInput(f"--limit must be >= 1, got {limit}")
    objects, dropped = object_set(set_name, seed, limit)
    tasks, bench = write_tasks(out, objects, dropped, hands, seed, set_name)
    return tasks, bench, {o.name: o.signed_distance for o in objects}


def load_tasks(directory: Path, hands_hint: list[str] | None = None
               ) -> tuple[list[dict], dict, dict]:
    """(tasks, bench metadata, {object: signed distance}) of a written task directory."""
    import tempfile

    from unicontact_perception.errors import InvalidInput

    bench_path = directory / "bench.json"
    if not bench_path.is_file():
        raise InvalidInput(f"{directory} holds no bench.json (write it with --write-tasks)",
                           path=str(directory))
    bench = json.loads(bench_path.read_text())
    tasks = [json.loads(line) for line in (directory / "tasks.jsonl").read_text().splitlines()
             if line.strip()]
    if bench["set"] == "primitives":   # the meshes are rebuilt exactly as make_tasks built them
        with tempfile.TemporaryDirectory() as tmp:
            _, meshes = make_tasks(Path(tmp), bench["hands"], bench["seed"])
        return tasks, bench, {n: mesh_signed_distance(m) for n, m in meshes.items()}
    from .mesh_tasks import load_solid

    return tasks, bench, {o["name"]: load_solid(o).signed_distance for o in bench["objects"]}


# ---------------------------------------------------------------- running and evaluating


def run_tasks(tasks: list[dict], results_path: Path, time_budget: float | None) -> None:
    """Every task through one BatchRunner; results.jsonl lines as `synthesize --batch`."""
    from ..batch import BatchRunner

    runner = BatchRunner() if time_budget is None else BatchRunner(time_budget_s=time_budget)
    start = time.perf_counter()
    with results_path.open("w") as out:
        for i, task in enumerate(tasks, start=1):
            result = runner.run_task(task)
            result["id"] = task["id"]
            out.write(json.dumps(result) + "\n")
            out.flush()
            if len(tasks) > 100 and i % 50 == 0:
                print(f"  {i}/{len(tasks)} tasks, {time.perf_counter() - start:.0f} s",
                      file=sys.stderr, flush=True)


def read_results(path: Path) -> dict[str, dict]:
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            result = json.loads(line)
            out[str(result.get("id"))] = result
    return out


def ik_failure_class(message: str) -> str | None:
    """The IK stage's failure named in a result message: the REASON of "IK failed: REASON:
    ..." (e.g. collision, joint_limits), or "dense_penetration" for an IK solution whose
    densely sampled surface stayed too deep in the cloud ("robot X mm inside the object
    (limit ...)"); None when the message names no IK failure."""
    match = re.search(r"IK failed: ([^:(]+)", message or "")
    if match:
        return match.group(1).strip()
    return "dense_penetration" if re.search(r"mm inside the object \(limit", message or "") \
        else None


def evaluate(tasks: list[dict], bench: dict, sdfs: dict, results: dict[str, dict],
             sim: bool = True) -> list[dict]:
    """One record per task: the result's status and timings, the checker's verdict and,
    with `sim`, whether MuJoCo holds a claimed success ("sim_held",
    simcheck.simulate_claim on the task's "mesh"; None when not claimed or not simulated)."""
    from ..robots import load_robot
    from ..simcheck import simulate_claim
    from ..scenarios.checks import check_result

    records = []
    for task in tasks:
        meta = bench["tasks"][task["id"]]
        result = results.get(task["id"])
        if result is None:
            records.append({**meta, "id": task["id"], "status": "MISSING", "claimed": False,
                            "verified": False, "failures": [], "total_ms": math.nan,
                            "ik_ms": math.nan, "message": "no result line", "ik_failure": None,
                            "sim_held": None})
            continue
        failures = []
        if result.get("success"):
            robot = load_robot(meta["hand"])
            failures = check_result(result, robot.urdf_path, robot.floating_base,
                                    sdfs[meta["object"]], mu=float(task.get("mu", 0.5)),
                                    num_contacts=task["contacts"]).failures
        held = None
        if result.get("success") and sim and task.get("mesh"):
            held = bool(simulate_claim(result, meta["hand"], task["mesh"], task["wrench"],
                                       float(task.get("mu", 0.5)),
                                       task.get("com") or [0.0, 0.0, 0.0],
                                       result_id=task["id"]).held)
        timing = result.get("timing_ms") or {}
        message = result.get("message", "") or ""
        records.append({**meta, "id": task["id"], "status": result.get("status", "?"),
                        "claimed": bool(result.get("success")),
                        "verified": bool(result.get("success")) and not failures,
                        "failures": failures, "total_ms": float(timing.get("total", math.nan)),
                        "ik_ms": float(timing.get("ik", math.nan)), "message": message[:200],
                        "ik_failure": ik_failure_class(message), "sim_held": held})
    return records


def _rate(records) -> float:
    return float(sum(r["verified"] for r in records) / len(records)) if records else math.nan


def _sim_rate(records) -> float:
    """Claimed successes MuJoCo holds / tasks (NaN when no claimed success was simulated)."""
    if not records or all(r.get("sim_held") is None for r in records if r["claimed"]):
        return math.nan
    return float(sum(bool(r.get("sim_held")) for r in records) / len(records))


def _pct(values, q: float) -> float:
    import numpy as np

    values = [v for v in values if not math.isnan(v)]
    return float(np.percentile(values, q)) if values else math.nan


def _counts(values) -> dict:
    out: dict = {}
    for v in values:
        if v is not None:
            out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def primitive_figures(records: list[dict], hands: list[str], seed: int) -> dict:
    """The original bench's figures and table (unchanged keys and layout)."""
    per_hand = {}
    for hand in hands:
        mine = [r for r in records if r["hand"] == hand]
        per_hand[hand] = {
            "SR": _rate(mine),
            "false_successes": sum(r["claimed"] and not r["verified"] for r in mine),
            "SR_normals_given": _rate([r for r in mine if r["view"] == "6"]),
            "SR_normals_estimated": _rate([r for r in mine if r["view"] == "3"]),
            "total_ms_p50": _pct([r["total_ms"] for r in mine], 50),
            "total_ms_p95": _pct([r["total_ms"] for r in mine], 95),
            "n": len(mine), "status": _counts(r["status"] for r in mine),
            "sim_SR": _sim_rate(mine)}
    lines = [f"# Held-out meshes ({', '.join(MESHES)}; seed {seed})", "",
             "| hand | n | SR | sim SR | false succ. | SR N x 6 | SR N x 3 | total p50 [ms] "
             "| total p95 [ms] |", "|---|---|---|---|---|---|---|---|---|"]
    for hand, h in per_hand.items():
        lines.append(f"| {hand} | {h['n']} | {h['SR']:.2f} | {h['sim_SR']:.2f} | "
                     f"{h['false_successes']} | "
                     f"{h['SR_normals_given']:.2f} | {h['SR_normals_estimated']:.2f} | "
                     f"{h['total_ms_p50']:.1f} | {h['total_ms_p95']:.1f} |")
    lines += [""] + [f"- {hand}: status {h['status']}" for hand, h in per_hand.items()]
    return {"seed": seed, "meshes": list(MESHES), "hands": per_hand,
            "p50_ms": _pct([r["total_ms"] for r in records], 50),
            "p95_ms": _pct([r["total_ms"] for r in records], 95), "lines": lines}


def hand_figures(mine: list[dict]) -> dict:
    full = [r for r in mine if r["view"] == "full"]
    single = [r for r in mine if r["view"] == "single"]
    feasible = [r for r in single if r.get("feasible_region_set")]
    failed_checks = _counts(f.split(":", 1)[0] for r in mine for f in r["failures"])
    return {"n": len(mine), "SR": _rate(mine), "SR_full": _rate(full),
            "SR_single": _rate(single), "SR_single_feasible": _rate(feasible),
            "sim_SR": _sim_rate(mine), "sim_SR_full": _sim_rate(full),
            "sim_SR_single": _sim_rate(single),
            "n_full": len(full), "n_single": len(single), "n_single_feasible": len(feasible),
            "n_full_feasible": sum(bool(r.get("feasible_region_set")) for r in full),
            "claimed_SR": (sum(r["claimed"] for r in mine) / len(mine)) if mine else math.nan,
            "false_successes": sum(r["claimed"] and not r["verified"] for r in mine),
            "failed_checks": failed_checks,
            "status": _counts(r["status"] for r in mine),
            "ik_failures": _counts(r["ik_failure"] for r in mine if not r["claimed"]),
            "total_ms_p50": _pct([r["total_ms"] for r in mine], 50),
            "total_ms_p95": _pct([r["total_ms"] for r in mine], 95),
            "ik_ms_p50_solved": _pct([r["ik_ms"] for r in mine if r["claimed"]], 50)}


def mesh_figures(records: list[dict], bench: dict) -> dict:
    hands = bench["hands"]
    per_hand = {h: hand_figures([r for r in records if r["hand"] == h]) for h in hands}
    overall = hand_figures(records)
    objects = [o["name"] for o in bench["objects"]]
    lines = [f"# bench meshes --set {bench['set']} ({len(objects)} objects, "
             f"{len(bench['dropped'])} dropped; seed {bench['seed']}; mu 0.5)", "",
             "| hand | n | SR full | SR single | SR single feasible (n) | sim SR full "
             "| sim SR single | false succ. | total p50 [ms] | total p95 [ms] "
             "| IK p50 solved [ms] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for hand, h in [*per_hand.items(), ("all", overall)]:
        lines.append(f"| {hand} | {h['n']} | {h['SR_full']:.2f} | {h['SR_single']:.2f} | "
                     f"{h['SR_single_feasible']:.2f} ({h['n_single_feasible']}) | "
                     f"{h['sim_SR_full']:.2f} | {h['sim_SR_single']:.2f} | "
                     f"{h['false_successes']} | {h['total_ms_p50']:.0f} | "
                     f"{h['total_ms_p95']:.0f} | {h['ik_ms_p50_solved']:.0f} |")
    lines += ["", "Status counts, IK failure classes (unsolved tasks whose message names an "
              "IK failure) and checks the checker rejected:", ""]
    for hand, h in per_hand.items():
        lines.append(f"- {hand}: status {h['status']}; IK failures {h['ik_failures']}; "
                     f"rejected checks {h['failed_checks'] or '{}'}")
    if bench["dropped"]:
        lines += ["", "Dropped meshes: " + "; ".join(d["reason"] for d in bench["dropped"])]
    return {"set": bench["set"], "seed": bench["seed"], "objects": objects,
            "dropped": bench["dropped"], "hands": per_hand, "all": overall,
            "p50_ms": overall["total_ms_p50"], "p95_ms": overall["total_ms_p95"],
            "lines": lines}


def figures_of(records: list[dict], bench: dict) -> dict:
    if bench["set"] == "primitives":
        return primitive_figures(records, bench["hands"], bench["seed"])
    return mesh_figures(records, bench)


def _ratio(new: float, old: float) -> float:
    return new / old if old and not math.isnan(old) and not math.isnan(new) else math.nan


def compare(tasks: list[dict], bench: dict, sdfs: dict, old_path: Path, new_path: Path) -> dict:
    """SR of each file and new / old ratios of total p50, p95 and IK p50 per solved task."""
    old = evaluate(tasks, bench, sdfs, read_results(old_path), sim=False)
    new = evaluate(tasks, bench, sdfs, read_results(new_path), sim=False)
    rows = {}
    for hand in [*bench["hands"], "all"]:
        o, n = ([r for r in recs if hand in ("all", r["hand"])] for recs in (old, new))
        fo, fn = hand_figures(o), hand_figures(n)
        rows[hand] = {"old": {k: fo[k] for k in ("SR", "SR_full", "SR_single",
                                                 "SR_single_feasible", "false_successes",
                                                 "total_ms_p50", "total_ms_p95",
                                                 "ik_ms_p50_solved")},
                      "new": {k: fn[k] for k in ("SR", "SR_full", "SR_single",
                                                 "SR_single_feasible", "false_successes",
                                                 "total_ms_p50", "total_ms_p95",
                                                 "ik_ms_p50_solved")},
                      "p50_ratio": _ratio(fn["total_ms_p50"], fo["total_ms_p50"]),
                      "p95_ratio": _ratio(fn["total_ms_p95"], fo["total_ms_p95"]),
                      "ik_p50_solved_ratio": _ratio(fn["ik_ms_p50_solved"],
                                                    fo["ik_ms_p50_solved"])}
    lines = [f"# bench meshes --compare on --set {bench['set']} ({len(tasks)} tasks)",
             f"old: {old_path}", f"new: {new_path}", "",
             "| hand | SR full old / new | SR single old / new | SR single feasible old / new "
             "| false succ. old / new | total p50 new/old | total p95 new/old "
             "| IK p50 solved new/old |", "|---|---|---|---|---|---|---|---|"]
    for hand, r in rows.items():
        o, n = r["old"], r["new"]
        lines.append(f"| {hand} | {o['SR_full']:.2f} / {n['SR_full']:.2f} | "
                     f"{o['SR_single']:.2f} / {n['SR_single']:.2f} | "
                     f"{o['SR_single_feasible']:.2f} / {n['SR_single_feasible']:.2f} | "
                     f"{o['false_successes']} / {n['false_successes']} | "
                     f"{r['p50_ratio']:.3f} | {r['p95_ratio']:.3f} | "
                     f"{r['ik_p50_solved_ratio']:.3f} |")
    return {"set": bench["set"], "compare": rows, "p50_ms": rows["all"]["new"]["total_ms_p50"],
            "p95_ms": rows["all"]["new"]["total_ms_p95"], "lines": lines}


def _task_dir(args, results: Path | None) -> Path:
    if args.tasks:
        return Path(args.tasks)
    if results is not None and (results.parent / "bench.json").is_file():
        return results.parent
    return Path(args.out_dir)


def _write(out: Path, figures: dict, records: list[dict] | None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "meshes.md").write_text("\n".join(figures["lines"]) + "\n")
    body = {k: v for k, v in figures.items() if k != "lines"}
    if records is not None:
        body["records"] = records
    (out / "meshes.json").write_text(json.dumps(body, indent=1, default=float))
    figures["lines"] = figures["lines"] + ["", f"wrote {out / 'meshes.md'}, meshes.json"]


def run(args: argparse.Namespace) -> dict:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    seed = int(getattr(args, "seed", 0) or 0)
    out = Path(args.out_dir)
    if args.compare:
        old, new = (Path(p) for p in args.compare)
        tasks, bench, sdfs = load_tasks(_task_dir(args, new))
        figures = compare(tasks, bench, sdfs, old, new)
        _write(out, figures, None)
        return figures
    if args.results:
        results = Path(args.results)
        tasks, bench, sdfs = load_tasks(_task_dir(args, results))
        records = evaluate(tasks, bench, sdfs, read_results(results),
                           sim=not getattr(args, "no_sim", False))
        figures = figures_of(records, bench)
        _write(out, figures, records)
        return figures
    hands = _hands(args)
    target = Path(args.write_tasks) if args.write_tasks else out
    tasks, bench, sdfs = build_tasks(args.object_set, target, hands, seed, args.limit)
    if args.write_tasks:
        lines = [f"wrote {len(tasks)} tasks ({len(bench['objects'])} objects, "
                 f"{len(bench['dropped'])} dropped) to {target / 'tasks.jsonl'}; run them "
                 f"with `unicontact synthesize --batch {target / 'tasks.jsonl'} --out R.jsonl`"
                 f", evaluate with `unicontact bench meshes --results R.jsonl --tasks {target}`"]
        lines += [f"dropped: {d['reason']}" for d in bench["dropped"]]
        return {"set": args.object_set, "tasks": len(tasks), "p50_ms": math.nan,
                "p95_ms": math.nan, "lines": lines}
    results_path = out / "results.jsonl"
    run_tasks(tasks, results_path, args.time_budget)
    records = evaluate(tasks, bench, sdfs, read_results(results_path),
                       sim=not getattr(args, "no_sim", False))
    figures = figures_of(records, bench)
    _write(out, figures, records)
    return figures
