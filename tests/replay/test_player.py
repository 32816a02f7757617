"""The bag player without the graph: timing (--rate), --loop, topic selection, remapping,
recording its own output (it subscribes to what it publishes), malformed task requests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from unicontact_bringup.bags.bagio import BagReader
from unicontact_bringup.bags.check import check_bag
from unicontact_bringup.bags.replay import RESULT_OUT, BagPlayer, ReplayOptions

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "tests" / "fixtures" / "bags" / "ball_lift_sd"


def play(tmp_path, name, **kw):
    out = tmp_path / name
    opt = ReplayOptions(record=out, log=lambda s: None, settle_s=0.3, run_tasks=False, **kw)
    BagPlayer(opt).play(BAG)
    return out


def log_times(bag, topic):
    """Receive times [s]."""
    return np.array([m.log_time for m in BagReader(bag).messages(topics=[topic])]) * 1e-9


def send_times(bag, topic):
    """Publish (send) times [s]."""
    return np.array([m.publish_time for m in BagReader(bag).messages(topics=[topic])]) * 1e-9


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_original_timing_scaled_by_rate(tmp_path, rate):
    out = play(tmp_path, f"r{rate}", rate=rate, topics=["/joint_states"],
               record_topics=["/joint_states"])
    t = send_times(out, "/joint_states")
    assert len(t) == 51
    span = t[-1] - t[0]
    # 0.5 s of 100 Hz joint states: never faster than the bag (scaled). The player's own
    # sleeps overshoot on a loaded 2-core machine, so the upper bound only catches a
    # player that ignores the rate.
    assert 0.5 / rate - 0.05 < span < 0.5 / rate + 1.0
    assert check_bag(out).ok


def test_rate_zero_plays_back_to_back_and_loop_repeats(tmp_path):
    out = play(tmp_path, "fast", rate=0.0, loop=True, loops=3, topics=["/joint_states"],
               record_topics=["/joint_states"])
    t = log_times(out, "/joint_states")
    assert len(t) == 3 * 51
    # When the player sent them (the recorded DDS source timestamps; receipt times carry
    # the recorder's own stalls on a loaded machine, above 1 s on a busy 2-core one):
    # three 0.5 s bags at their own timing would take 1.5 s, back to back a few ms.
    sent = send_times(out, "/joint_states")
    assert np.all(np.diff(sent) >= 0) and np.all(sent <= t + 1e-3)
    assert sent[-1] - sent[0] < 0.5


def test_remap_and_exclude(tmp_path):
    out = play(tmp_path, "remap", rate=0.0, exclude=["/joint_states"],
               remap={"/movo_camera/point_cloud/points": "/kinect2/qhd/points"},
               record_topics=["/kinect2/qhd/points", "/joint_states"])
    topics = BagReader(out).topics()
    assert "/joint_states" in topics  # recorded topic exists (its type is known) ...
    counts = check_bag(out).topics
    assert counts["/joint_states"]["count"] == 0              # ... but nothing was played
    assert counts["/kinect2/qhd/points"]["count"] == 1
    original = [m.data for m in BagReader(BAG).messages(topics=["/movo_camera/point_cloud/points"])]
    replayed = [m.data for m in BagReader(out).messages(topics=["/kinect2/qhd/points"])]
    assert replayed == original                               # raw bytes, unchanged


def test_malformed_task_request_is_reported_and_playback_goes_on(tmp_path):
    from std_msgs.msg import String

    from unicontact_bringup.bags.bagio import BagWriter

    bag = tmp_path / "bad"
    with BagWriter(bag) as w:
        w.write("/unicontact/task_request", String(data="{not json"), 10**18)
        w.write("/unicontact/task_request", String(data='{"wrench": [1, 2]}'), 10**18 + 10**6)
        w.write("/joint_states_probe", String(data="after"), 10**18 + 2 * 10**6)
    out = tmp_path / "out"
    player = BagPlayer(ReplayOptions(record=out, log=lambda s: None, settle_s=0.3,
                                     record_topics=["/joint_states_probe"]))
    outcomes = player.play(bag)
    assert [o.error_code for o in outcomes] == [-1, -1]
    assert all(o.stage == "request" and "bad task request" in o.message for o in outcomes)
    results = [json.loads(m.deserialize().data) for m in BagReader(out).messages(topics=[RESULT_OUT])]
    assert [r["error_code"] for r in results] == [-1, -1]
    assert check_bag(out).topics["/joint_states_probe"]["count"] == 1
