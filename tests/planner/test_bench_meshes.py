"""`bench meshes` (bench/meshes.py): its objects, clouds and mesh signed distance, against
independent geometry (a tetrahedron's centroid is its vertex mean; a polytope's inside is
the intersection of its faces' half-spaces)."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_planner.bench.meshes import make_mesh, mesh_signed_distance, sample_surface


def _half_space_depth(mesh, points):
    """max over faces of n_out . (p - vertex): < 0 exactly inside a convex polytope [m]."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, v[f[:, 0]])
    return (points @ normals.T - offsets).max(axis=1)


def test_tetrahedron_is_centred_at_its_volume_centroid():
    mesh = make_mesh("tetrahedron", np.random.default_rng(0))
    np.testing.assert_allclose(np.asarray(mesh.vertices).mean(axis=0), 0.0, atol=1e-12)


def test_signed_distance_sign_matches_the_half_spaces_of_a_polytope():
    rng = np.random.default_rng(1)
    for name in ("octahedron", "icosahedron", "tetrahedron"):
        mesh = make_mesh(name, rng)
        sdf = mesh_signed_distance(mesh)
        query = rng.uniform(-0.06, 0.06, size=(20000, 3))
        depth = _half_space_depth(mesh, query)
        clear = np.abs(depth) > 2e-4               # float32 rays: skip the surface itself
        assert np.array_equal(sdf(query[clear]) < 0, depth[clear] < 0), name
        # magnitude inside: the distance to the nearest face plane
        inside = depth < -2e-4
        np.testing.assert_allclose(sdf(query[inside]), depth[inside], atol=1e-5)


def test_surface_samples_lie_on_the_mesh_with_inward_normals():
    rng = np.random.default_rng(2)
    for name in ("torus", "cone"):
        mesh = make_mesh(name, rng)
        points, normals = sample_surface(mesh, 500, rng)
        sdf = mesh_signed_distance(mesh)
        assert np.abs(sdf(points)).max() < 1e-5
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
        # 0.1 mm along the normal is inside (but for points that close to a sharp rim);
        # on the torus, whose tube is 15 mm thick, so is 1 mm
        assert np.mean(sdf(points + 1e-4 * normals) < 0) > 0.98
        if name == "torus":
            assert np.all(sdf(points + 1e-3 * normals) < 0)


# ---------------------------------------------------------------- --set dev / heldout phases


def test_ik_failure_class_reads_the_reason():
    from unicontact_planner.bench.meshes import ik_failure_class

    assert ik_failure_class("time budget 3.0 s spent; furthest failure: NO_IK_SOLUTION IK "
                            "failed: collision: could not move the robot out of the object "
                            "(penetration 4 mm)") == "collision"
    assert ik_failure_class("IK failed: joint_limits: q3 at its bound") == "joint_limits"
    assert ik_failure_class("furthest failure: NO_IK_SOLUTION robot 1.6 mm inside the "
                            "object (limit 1.2 mm)") == "dense_penetration"
    assert ik_failure_class("no set of 3 contact regions can produce the wrench") is None


def _failure_line(task_id, total_ms, ik_ms=0.0, status="TIMED_OUT", message=""):
    return {"id": task_id, "success": False, "status": status, "message": message,
            "timing_ms": {"total": total_ms, "ik": ik_ms}}


def test_written_tasks_are_evaluated_and_compared_from_result_files(tmp_path):
    import argparse
    import json

    from unicontact_planner.bench import meshes as bench
    from unicontact_planner.scenarios.meshes import our_mesh, prepare

    obj = prepare(our_mesh("cube"), seed=0)
    from unicontact_planner.bench.mesh_tasks import write_tasks

    tasks, meta = write_tasks(tmp_path, [obj], [], ["allegro"], 0, "dev")
    assert len(tasks) == 8            # 4 wrenches x 2 views x 1 hand
    lines = [json.loads(s) for s in (tmp_path / "tasks.jsonl").read_text().splitlines()]
    assert lines == tasks
    for task in lines:
        assert {"id", "cloud", "wrench", "robot", "contacts", "seed", "mesh"} <= set(task)
        assert task["contacts"] == 3 and np.load(task["cloud"]).shape[1] == 6
    # a full cloud of a cube can lift, push and twist: feasible region sets exist
    full = [m for m in meta["tasks"].values() if m["view"] == "full"]
    assert all(m["feasible_region_set"] and m["conic_hull"] for m in full)

    # results produced elsewhere: two timed out, one with an IK message, the rest missing
    ids = [t["id"] for t in tasks]
    old = [_failure_line(ids[0], 1000.0), _failure_line(
        ids[1], 3000.0, message="furthest failure: NO_IK_SOLUTION IK failed: collision: x")]
    new = [dict(r, timing_ms={"total": 2 * r["timing_ms"]["total"], "ik": 0.0}) for r in old]
    for name, rows in (("old", old), ("new", new)):
        (tmp_path / f"{name}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    args = argparse.Namespace(compare=None, results=str(tmp_path / "old.jsonl"), tasks=None,
                              out_dir=str(tmp_path / "eval"), seed=0, hands="allegro",
                              object_set="dev", write_tasks=None, time_budget=None, limit=None)
    figures = bench.run(args)
    hand = figures["hands"]["allegro"]
    assert hand["n"] == 8 and hand["SR"] == 0.0 and hand["false_successes"] == 0
    assert hand["status"] == {"MISSING": 6, "TIMED_OUT": 2}
    assert hand["ik_failures"] == {"collision": 1}
    assert hand["total_ms_p50"] == pytest.approx(2000.0)
    args.results, args.compare = None, [str(tmp_path / "old.jsonl"), str(tmp_path / "new.jsonl")]
    ratios = bench.run(args)["compare"]["allegro"]
    assert ratios["p50_ratio"] == pytest.approx(2.0) and ratios["p95_ratio"] == pytest.approx(2.0)
    assert ratios["old"]["SR"] == ratios["new"]["SR"] == 0.0


def test_default_set_is_the_original_primitives_bench():
    import argparse

    from unicontact_planner.bench.meshes import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([])
    assert args.object_set == "primitives" and args.time_budget is None and args.limit is None


def test_sim_sr_counts_the_claimed_successes_mujoco_holds(tmp_path):
    """evaluate() drops each claimed success into MuJoCo (the task's mesh): the hand-built
    good pinch holds, the same pinch with its forces reversed does not, a failed task is
    not simulated; sim SR = held / tasks, nan without the check (--no-sim)."""
    import trimesh

    from helpers.pinch import HALF, pinch
    from unicontact_planner.bench import meshes as bench

    mesh = tmp_path / "box.obj"
    trimesh.creation.box(extents=2 * np.asarray(HALF)).export(mesh)
    ids = ["box/lift/panda_hand/full", "box/lift/panda_hand/single", "box/push/panda_hand/full"]
    tasks = [{"id": i, "cloud": "unused.npy", "wrench": pinch()["wrench_target"],
              "robot": "panda_hand", "contacts": 2, "seed": 0, "mesh": str(mesh)} for i in ids]
    meta = {"tasks": {i: {"object": "box", "hand": "panda_hand", "view": i.split("/")[-1],
                          "K": 2} for i in ids}}
    sdfs = {"box": lambda p: np.max(np.abs(np.asarray(p)) - np.asarray(HALF), axis=1)}
    results = {ids[0]: pinch(), ids[1]: pinch(-1.0), ids[2]: _failure_line(ids[2], 10.0)}
    records = bench.evaluate(tasks, meta, sdfs, results)
    assert [r["sim_held"] for r in records] == [True, False, None]
    figures = bench.hand_figures(records)
    assert figures["sim_SR"] == pytest.approx(1 / 3)
    assert figures["sim_SR_full"] == pytest.approx(1 / 2) and figures["sim_SR_single"] == 0.0
    unsimulated = bench.evaluate(tasks, meta, sdfs, results, sim=False)
    assert [r["sim_held"] for r in unsimulated] == [None] * 3
    assert np.isnan(bench.hand_figures(unsimulated)["sim_SR"])
