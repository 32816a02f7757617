"""`unicontact synthesize` single and batch modes (interfaces.md §2), checked independently."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers.physical_checks import check_result

RESULT_KEYS = {"success", "status", "message", "robot", "base_pose", "joint_positions", "contacts",
               "wrench_target", "wrench_achieved", "wrench_error", "optimization_distance", "timing_ms"}
CONTACT_KEYS = {"position", "normal", "force", "link", "link_point", "region", "friction_margin_deg"}
TIMING_KEYS = {"segmentation", "region_sets", "initialization", "optimization", "ik", "total"}
RADIUS = 0.04


def _unicontact(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["unicontact", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def sphere_npy(tmp_path_factory) -> Path:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(2048, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    path = tmp_path_factory.mktemp("clouds") / "sphere.npy"
    np.save(path, np.hstack([RADIUS * d, -d]))
    return path


def _sphere_sdf(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points, axis=1) - RADIUS


def test_single_task_result_is_complete_and_physically_valid(sphere_npy, tmp_path):
    out = tmp_path / "result.json"
    done = _unicontact("synthesize", "--cloud", str(sphere_npy), "--task", "lift", "--mass", "0.2",
                       "--robot", "kinova_kg3", "--contacts", "3", "--seed", "0", "--json", str(out))
    assert done.returncode == 0, done.stderr + done.stdout
    result = json.loads(out.read_text())
    assert RESULT_KEYS <= result.keys() and result["success"] and result["status"] == "SUCCESS"
    assert len(result["contacts"]) == 3 and all(CONTACT_KEYS <= c.keys() for c in result["contacts"])
    assert TIMING_KEYS <= result["timing_ms"].keys()
    np.testing.assert_allclose(result["wrench_target"], [0, 0, 0.2 * 9.80665, 0, 0, 0])
    from unicontact_planner.robots import load_robot
    robot = load_robot("kinova_kg3")
    assert set(robot.joint_names) <= result["joint_positions"].keys()
    report = check_result(result, robot.urdf_path, True, _sphere_sdf, mu=0.5)
    assert report.ok, report.failures
    _assert_friction_margins(result, mu=0.5, margin=0.2)


def _assert_friction_margins(result: dict, mu: float, margin: float) -> None:
    """friction_margin_deg = atan(mu) - angle(force, normal), recomputed here, and every
    force within atan(mu (1 - margin)) of its normal (interfaces.md §6)."""
    for c in result["contacts"]:
        f, n = np.asarray(c["force"]), np.asarray(c["normal"])
        angle = np.arccos(np.clip(f @ n / np.linalg.norm(f) / np.linalg.norm(n), -1, 1))
        assert c["friction_margin_deg"] == pytest.approx(np.degrees(np.arctan(mu) - angle), abs=1e-9)
        assert angle <= np.arctan(mu * (1 - margin)) + 1e-6


def test_friction_margin_option_narrows_the_planning_cones_and_bad_values_exit_2(sphere_npy, tmp_path):
    out = tmp_path / "result.json"
    done = _unicontact("synthesize", "--cloud", str(sphere_npy), "--task", "lift", "--mass", "0.2",
                       "--robot", "kinova_kg3", "--contacts", "3", "--friction-margin", "0.5",
                       "--json", str(out))
    assert done.returncode == 0, done.stderr + done.stdout
    result = json.loads(out.read_text())
    _assert_friction_margins(result, mu=0.5, margin=0.5)
    assert min(c["friction_margin_deg"] for c in result["contacts"]) >= \
        np.degrees(np.arctan(0.5) - np.arctan(0.25)) - 1e-6
    for mode in (("--cloud", str(sphere_npy), "--task", "lift", "--mass", "0.2",
                  "--robot", "kinova_kg3", "--contacts", "3"),
                 ("--batch", str(tmp_path / "never_read.jsonl"), "--out", str(tmp_path / "r.jsonl"))):
        bad = _unicontact("synthesize", *mode, "--friction-margin", "0.95")
        assert bad.returncode == 2 and "friction margin" in bad.stderr, bad.stderr


def test_bad_input_exits_non_zero_with_a_message(sphere_npy, tmp_path):
    nan_cloud = tmp_path / "nan.npy"
    np.save(nan_cloud, np.full((100, 6), np.nan))
    cases = [
        ("--cloud", str(tmp_path / "missing.npy"), "--wrench", "0", "0", "1", "0", "0", "0",
         "--robot", "allegro", "--contacts", "3"),
        ("--cloud", str(nan_cloud), "--wrench", "0", "0", "1", "0", "0", "0", "--robot", "allegro",
         "--contacts", "3"),
        ("--cloud", str(sphere_npy), "--wrench", "0", "0", "1", "0", "0", "0", "--robot", "no_such_hand",
         "--contacts", "3"),
        ("--cloud", str(sphere_npy), "--wrench", "0", "0", "nan", "0", "0", "0", "--robot", "allegro",
         "--contacts", "3"),
        ("--cloud", str(sphere_npy), "--wrench", "0", "0", "1", "0", "0", "0", "--robot", "allegro",
         "--contacts", "0"),
    ]
    for args in cases:
        done = _unicontact("synthesize", *args)
        assert done.returncode == 2, (args, done.stdout, done.stderr)
        assert done.stderr.startswith("error [") and len(done.stderr) > 20


def test_batch_runs_every_line_and_bad_tasks_become_failures(sphere_npy, tmp_path):
    tasks = [
        {"id": "good", "cloud": str(sphere_npy), "wrench": [0, 0, 1.0, 0, 0, 0], "robot": "kinova_kg3",
         "contacts": 3, "seed": 0, "extra_key": "ignored"},
        {"id": "unknown-robot", "cloud": str(sphere_npy), "wrench": [0, 0, 1, 0, 0, 0],
         "robot": "no_such_hand", "contacts": 3},
        {"id": "no-wrench", "cloud": str(sphere_npy), "robot": "allegro", "contacts": 3},
        {"id": "bad-margin", "cloud": str(sphere_npy), "wrench": [0, 0, 1, 0, 0, 0],
         "robot": "kinova_kg3", "contacts": 3, "friction_margin": 0.95},
        {"id": "text-margin", "cloud": str(sphere_npy), "wrench": [0, 0, 1, 0, 0, 0],
         "robot": "kinova_kg3", "contacts": 3, "friction_margin": "big"},
    ]
    tasks_path, out = tmp_path / "tasks.jsonl", tmp_path / "results.jsonl"
    tasks_path.write_text("\n".join(json.dumps(t) for t in tasks) + "\nnot json\n")
    # a generous wall-clock cap: the work budget decides, however loaded the machine
    done = _unicontact("synthesize", "--batch", str(tasks_path), "--out", str(out),
                       "--time-budget", "60")
    assert done.returncode == 0, done.stderr
    results = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["id"] for r in results] == ["good", "unknown-robot", "no-wrench", "bad-margin",
                                          "text-margin", 6]
    assert results[0]["success"] and RESULT_KEYS <= results[0].keys()
    assert [r["status"] for r in results[1:]] == ["UNKNOWN_ROBOT"] + ["INVALID_INPUT"] * 4
    assert "friction margin" in results[3]["message"] and "friction margin" in results[4]["message"]
    assert all(not r["success"] and r["message"] for r in results[1:])


def test_batch_margin_is_the_default_of_lines_without_the_key(sphere_npy):
    """BatchRunner(friction_margin=M) (synthesize --batch --friction-margin M) hands M to
    the pipeline for a line without the key and the line's own value otherwise."""
    from unicontact_planner.batch import BatchRunner
    from unicontact_planner.pipeline import SynthesisResult

    seen = []

    class Recorder:
        def synthesize(self, cloud, wrench, **kwargs):
            seen.append(kwargs["friction_margin"])
            return SynthesisResult(False, "INFEASIBLE_WRENCH", "recorded", robot="allegro")

    line = {"cloud": str(sphere_npy), "wrench": [0, 0, 1, 0, 0, 0], "robot": "allegro",
            "contacts": 3}
    for default, task, expected in ((0.5, line, 0.5), (0.5, {**line, "friction_margin": 0.1}, 0.1),
                                    (None, line, None)):
        runner = BatchRunner(friction_margin=default)
        runner.synthesizer = lambda robot, frames: Recorder()
        assert runner.run_task(task)["status"] == "INFEASIBLE_WRENCH"
        assert seen[-1] == expected
