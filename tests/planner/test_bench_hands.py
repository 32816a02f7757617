"""`bench hands` (bench/hands.py) and `unicontact robots FILE`: the descriptions it runs,
its figures' arithmetic and the command's exit status on an internal error."""

from __future__ import annotations

import argparse
import json
import re
import sys
import types

import pytest

from unicontact_planner.bench import hands
from unicontact_planner.cli import bench_cmd, robots_cmd
from unicontact_planner.scenarios.third_party import AssetUnavailable


def test_robosuite_gripper_adds_radian_compiler_only_when_missing():
    try:
        composed = hands.robosuite_gripper("robotiq_gripper_85.xml")
        own = hands.robosuite_gripper("inspire_right_hand.xml")
    except AssetUnavailable as exc:
        pytest.skip(f"third-party asset unavailable: {exc}")
    text = composed.read_text()
    source = (own.parent / "robotiq_gripper_85.xml").read_text()
    assert "<compiler" not in source and len(re.findall(r"<compiler\b", text)) == 1
    assert 'angle="radian"' in text and f'meshdir="{own.parent}"' in text
    # nothing else changes: removing the added line gives the file back
    assert re.sub(r"\n  <compiler [^>]*/>", "", text, count=1) == source
    assert own.name == "inspire_right_hand.xml" and own.parent.name == "grippers"


def _record(hand, status, verified, ms, message=""):
    return {"hand": hand, "status": status, "verified": verified, "claimed": verified,
            "failures": [], "total_ms": ms, "message": message}


def test_summary_counts_and_percentiles():
    records = [_record("h", "SUCCESS", True, 10.0), _record("h", "SUCCESS", True, 30.0),
               _record("h", "NO_IK_SOLUTION", False, 20.0, "IK failed: collision"),
               _record("h", "INTERNAL_ERROR", False, 40.0, "ValueError: boom")]
    s = hands._summary(records)
    assert s["SR"] == 0.5 and s["n"] == 4 and s["internal_errors"] == 1
    assert s["total_ms_p50"] == 25.0 and abs(s["total_ms_p95"] - 38.5) < 1e-9
    assert s["status"] == {"SUCCESS": 2, "NO_IK_SOLUTION": 1, "INTERNAL_ERROR": 1}
    assert {m["message"] for m in s["top_failures"]} == {"IK failed: collision",
                                                          "ValueError: boom"}


def test_bench_command_exit_status_follows_the_bench(monkeypatch, tmp_path, capsys):
    fake = types.ModuleType("fake_bench")
    outcome = {"exit_status": 1}
    fake.run = lambda args: {"p50_ms": 1.0, "p95_ms": 2.0, "lines": ["table"], **outcome}
    monkeypatch.setitem(sys.modules, "fake_bench", fake)
    args = argparse.Namespace(bench_module="fake_bench", bench="hands",
                              json=str(tmp_path / "out.json"))
    assert bench_cmd._run(args) == 1
    written = json.loads((tmp_path / "out.json").read_text())
    assert "exit_status" not in written and {"p50_ms", "p95_ms", "machine"} <= set(written)
    outcome.clear()
    assert bench_cmd._run(args) == 0
    assert "hands" in bench_cmd.BENCHES


def test_robots_command_describes_a_file(tmp_path, capsys):
    from helpers.urdf_factory import write_primitive_hand_urdf

    path = write_primitive_hand_urdf(tmp_path / "hand3.urdf", num_fingers=3, phalanges=2)
    parser = argparse.ArgumentParser()
    robots_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["robots", "--json", str(path)])
    assert args.func(args) == 0
    listing = json.loads(capsys.readouterr().out)
    assert len(listing) == 1 and listing[0]["format"] == "urdf" and listing[0]["dof"] == 6
    assert sorted(listing[0]["contact_frames"]) == ["finger0_tip", "finger1_tip", "finger2_tip"]
