"""MuJoCo outcome check (unicontact_planner.simcheck, `unicontact simcheck`).

A Panda pinch of a 6 x 5 x 4 cm box built by hand (fingers on the +-y faces, each pressing
3 N and carrying half of a 2 N lift: 18.4 deg from the normal, inside the cone of mu 0.5)
must hold; the same pinch with every force reversed (fingers pulling away) must drop the
box, and so must the pinch with the wrench tripled (6 N of lift against 2 x 0.5 x 3 N of
friction). The command line runs the same check from files, with the object as a mesh.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from unicontact_perception.errors import InvalidInput
from unicontact_planner import simcheck
from unicontact_planner.cli import main as cli_main
from unicontact_planner.simcheck import Geom, SimConfig, simulate

from helpers.pinch import HALF, LIFT, SQUEEZE, pinch

BOX = [Geom("box", HALF)]


def test_the_pinch_is_a_valid_plan():
    """Independent of the simulator: the forces sum to the lift and lie in the cone."""
    result = pinch()
    F = np.array([c["force"] for c in result["contacts"]])
    P = np.array([c["position"] for c in result["contacts"]])
    np.testing.assert_allclose(np.concatenate([F.sum(0), np.cross(P, F).sum(0)]),
                               result["wrench_target"], atol=1e-12)
    for c in result["contacts"]:
        f, n = np.asarray(c["force"]), np.asarray(c["normal"])
        assert np.degrees(np.arccos(f @ n / np.linalg.norm(f))) < np.degrees(np.arctan(0.5))


def test_a_good_pinch_holds_and_a_reversed_or_overloaded_one_does_not():
    held = simulate(pinch(), "panda_hand", BOX, pinch()["wrench_target"], 0.5, np.zeros(3))
    assert held.held, held
    assert held.displacement_m < 1e-3 and held.rotation_deg < 1.0
    assert held.max_penetration_m < 1e-3
    assert 0.0 <= held.start_penetration_m <= held.max_penetration_m   # fingers start on the faces
    reversed_ = simulate(pinch(-1.0), "panda_hand", BOX, pinch()["wrench_target"], 0.5, np.zeros(3))
    assert not reversed_.held and reversed_.displacement_m > 0.01, reversed_
    overloaded = simulate(pinch(), "panda_hand", BOX, [0.0, 0.0, 3 * LIFT, 0.0, 0.0, 0.0], 0.5,
                          np.zeros(3))
    assert not overloaded.held and overloaded.displacement_m > 0.01, overloaded


def test_actuator_offsets_are_the_planned_forces_through_the_stiffness():
    """tau = J^T f by hand: each Panda finger slides along +-y of the hand, so its joint
    torque is -SQUEEZE (closing) and the target offset -SQUEEZE / kp."""
    config = SimConfig()
    model, data, _ = simcheck.build_scene(pinch(), "panda_hand", BOX, 0.5, config)
    offsets, kp = simcheck.actuator_targets(model, data, pinch(), config)
    np.testing.assert_allclose(kp, config.contact_stiffness * 1.0 ** 2)
    np.testing.assert_allclose(offsets, [-SQUEEZE / kp[0], -SQUEEZE / kp[1]], atol=1e-12)


def _write_case(tmp_path, sign=1.0):
    import trimesh

    mesh_path = tmp_path / "box.obj"
    trimesh.creation.box(extents=2 * np.asarray(HALF)).export(mesh_path)
    task = {"id": "pinch", "cloud": "unused.npy", "robot": "panda_hand", "contacts": 2,
            "wrench": pinch()["wrench_target"], "mu": 0.5, "mesh": "box.obj"}
    result = {**pinch(sign), "id": "pinch"}
    failed = {"id": "other", "success": False, "status": "NO_IK_SOLUTION"}
    (tmp_path / "tasks.jsonl").write_text(json.dumps(task) + "\n")
    (tmp_path / "results.jsonl").write_text(json.dumps(result) + "\n" + json.dumps(failed) + "\n")


@pytest.mark.parametrize("sign, held", [(1.0, True), (-1.0, False)])
def test_command_line_reports_each_claimed_success(tmp_path, capsys, sign, held):
    _write_case(tmp_path, sign)
    out = tmp_path / "sim.json"
    status = cli_main(["simcheck", str(tmp_path / "results.jsonl"), "--tasks",
                       str(tmp_path / "tasks.jsonl"), "--json", str(out)])
    figures = json.loads(out.read_text())
    assert status == (0 if held else 1)
    assert figures["n"] == 1 and figures["sim_SR"] == (1.0 if held else 0.0)
    entry = figures["results"][0]
    assert set(entry) >= {"id", "held", "displacement_m", "rotation_deg", "max_penetration_m"}
    assert entry["id"] == "pinch" and entry["held"] is held
    assert "sim SR" in capsys.readouterr().out


def test_command_line_bad_input_is_a_clear_error(tmp_path, capsys):
    status = cli_main(["simcheck", str(tmp_path / "missing.jsonl"), "--tasks",
                       str(tmp_path / "tasks.jsonl")])
    assert status == 2 and "not found" in capsys.readouterr().err
    _write_case(tmp_path)
    (tmp_path / "tasks.jsonl").write_text(json.dumps({"id": "pinch", "robot": "panda_hand",
                                                      "wrench": [0] * 6}) + "\n")
    figures = simcheck.check_files(tmp_path / "results.jsonl", tmp_path / "tasks.jsonl")
    assert figures["n"] == 0 and figures["skipped"][0]["id"] == "pinch"
    # a claimed success that cannot be simulated (its task has no mesh) is bad input, and
    # the JSON stays strict (sim_SR null, not NaN)
    out = tmp_path / "sim.json"
    status = cli_main(["simcheck", str(tmp_path / "results.jsonl"), "--tasks",
                       str(tmp_path / "tasks.jsonl"), "--json", str(out)])
    assert status == 2 and "skipped" in capsys.readouterr().out
    figures = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert figures["sim_SR"] is None and figures["n"] == 0
    (tmp_path / "tasks.jsonl").write_text(json.dumps({"id": "pinch", "robot": "no_such_robot",
                                                      "mesh": "box.obj", "wrench": [0] * 6}) + "\n")
    figures = simcheck.check_files(tmp_path / "results.jsonl", tmp_path / "tasks.jsonl")
    assert figures["n"] == 0 and "UnknownRobot" in figures["skipped"][0]["reason"]
    with pytest.raises(InvalidInput, match="not found"):
        simcheck.mesh_geoms(tmp_path / "nothing.obj")


def l_prism():
    """An L-shaped prism, 6 x 6 cm arms 2 cm wide, 2 cm thick (watertight trimesh)."""
    import trimesh

    outline = np.array([[0, 0], [6, 0], [6, 2], [2, 2], [2, 6], [0, 6]], float) * 0.01
    vertices = np.vstack([np.c_[outline, np.zeros(6)], np.c_[outline, np.full(6, 0.02)]])
    fan = [(0, i, i + 1) for i in range(1, 5)]            # the L is star-shaped from vertex 0
    faces = [(a, c, b) for a, b, c in fan] + [(a + 6, b + 6, c + 6) for a, b, c in fan]
    for i in range(6):
        j = (i + 1) % 6
        faces += [(i, j, j + 6), (i, j + 6, i + 6)]
    return trimesh.Trimesh(vertices, np.array(faces), process=True)


def test_non_convex_meshes_are_decomposed_once_and_cached(tmp_path, monkeypatch):
    """An L of two boxes is not convex: CoACD splits it; the parts' hull volume stays
    within 10 % of the L's own (a single convex hull would add the missing corner: 33 %),
    and the second call reads the cache file instead of decomposing."""
    import trimesh

    monkeypatch.setenv(simcheck.CACHE_ENV, str(tmp_path / "cache"))
    L = l_prism()
    assert L.is_watertight and L.volume == pytest.approx(0.06 * 0.02 * 0.02 + 0.02 * 0.04 * 0.02)
    path = tmp_path / "L.obj"
    L.export(path)
    geoms = simcheck.mesh_geoms(path)
    assert len(geoms) >= 2
    volume = sum(trimesh.Trimesh(g.vertices, g.faces).convex_hull.volume for g in geoms)
    true_volume = 0.06 * 0.02 * 0.02 + 0.02 * 0.04 * 0.02
    assert volume == pytest.approx(true_volume, rel=0.10)
    cached = list((tmp_path / "cache" / "coacd").glob("*.npz"))
    assert len(cached) == 1
    monkeypatch.setattr("coacd.run_coacd", lambda *a, **k: pytest.fail("decomposed twice"))
    again = simcheck.mesh_geoms(path)
    assert len(again) == len(geoms)
    box = tmp_path / "box.obj"
    trimesh.creation.box([0.02, 0.03, 0.04]).export(box)
    assert len(simcheck.mesh_geoms(box)) == 1        # convex: the mesh itself


def test_bench_shapes_become_exact_primitives():
    from unicontact_perception.shapes import Box, Cylinder, Sphere
    from unicontact_planner.scenarios.shapes import Placed, Union

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # 90 deg about z
    union = Union([Placed(Box([0.04, 0.02, 0.02]), np.eye(3), np.zeros(3)),
                   Placed(Cylinder(0.01, 0.05), R, np.array([0.0, 0.0, 0.02])),
                   Placed(Sphere(0.015), np.eye(3), np.array([0.02, 0.0, 0.0]))])
    geoms = simcheck.shape_geoms(Placed(union, np.eye(3), np.array([0.0, 0.0, 0.1])))
    assert [g.kind for g in geoms] == ["box", "cylinder", "sphere"]
    np.testing.assert_allclose(geoms[0].size, [0.02, 0.01, 0.01])
    np.testing.assert_allclose(geoms[1].size, [0.01, 0.025])
    np.testing.assert_allclose(geoms[1].pos, [0.0, 0.0, 0.12])
    np.testing.assert_allclose(geoms[1].quat, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(geoms[2].pos, [0.02, 0.0, 0.1])


def test_render_writes_frames_or_says_why_not(tmp_path):
    """--render in a fresh process (MUJOCO_GL is read when mujoco is imported): a PNG
    sequence where an offscreen GL backend exists, else a clear warning and the check
    still runs."""
    _write_case(tmp_path)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-c", "import sys; from unicontact_planner.cli import main; sys.exit(main())", "simcheck",
                           str(tmp_path / "results.jsonl"), "--tasks", str(tmp_path / "tasks.jsonl"),
                           "--render", str(tmp_path / "frames"), "--hold", "0.2"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    frames = sorted((tmp_path / "frames" / "pinch").glob("frame_*.png"))
    if frames:
        from PIL import Image

        assert len(frames) >= 10   # 0.2 s ramp + 0.2 s hold at 30 frames per second
        image = np.asarray(Image.open(frames[-1]))
        assert image.ndim == 3 and image.std() > 1.0   # not a blank frame
    else:
        assert "no offscreen OpenGL" in proc.stderr
