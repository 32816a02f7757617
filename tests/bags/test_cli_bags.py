"""`unicontact bags generate|check` and `unicontact replay --help` through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from unicontact_planner.cli import main

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "bags" / "ball_lift_sd"


def test_generate_then_check(tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["bags", "generate", "--out", str(out), "--preset", "ball_lift_sd",
                 "--seed", "3", "--no-execute"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["topics"]["/movo_camera/point_cloud/points"] == 1
    assert summary["tasks"][0]["execute"] is False and summary["resolution"] == "sd"
    assert main(["bags", "check", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["message_count"] == 53
    assert main(["bags", "generate", "--out", str(out)]) == 1        # never overwrites
    assert main(["bags", "generate", "--out", str(tmp_path / "x"), "--preset", "nope"]) == 2


def test_check_fails_on_a_broken_bag(tmp_path, capsys):
    import shutil

    bag = tmp_path / "bag"
    shutil.copytree(FIXTURE, bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["message_count"] += 1
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert main(["bags", "check", str(bag)]) == 1
    assert "INVALID" in capsys.readouterr().out
    assert main(["bags", "check", str(FIXTURE)]) == 0


def test_replay_rejects_bad_arguments(capsys):
    assert main(["replay", str(FIXTURE), "--task", "{not json"]) == 2
    assert main(["replay", str(FIXTURE), "--rate", "-1"]) == 2
