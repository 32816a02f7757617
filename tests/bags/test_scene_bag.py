"""Scene bags as MOVO records them: topics, frames, layout, rates, tasks; the committed
fixtures are valid and are what the generator makes."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from unicontact_bringup.bags.bagio import BagReader
from unicontact_bringup.bags.check import check_bag
from unicontact_bringup.bags.presets import PRESETS, SD_BALL_RADIUS, SD_TARGET_XY
from unicontact_bringup.bags.scene_bag import TaskRequest, write_scene_bag
from unicontact_perception.cloud_io import cloud_to_xyz, read_fields
from unicontact_perception.scene import SceneConfig, extract_object

REPO = Path(__file__).resolve().parents[2]
FIXTURES = sorted((REPO / "tests" / "fixtures" / "bags").glob("*/metadata.yaml"))
DEMO_BAG = REPO / "src" / "unicontact_bringup" / "bags" / "ball_lift"
MOVO_JOINTS = {f"{s}_{j}" for s in ("right", "left") for j in (
    "shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
    "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint",
    "gripper_finger1_joint", "gripper_finger2_joint", "gripper_finger3_joint")} | {
    "linear_joint", "mid_body_joint", "pan_joint", "tilt_joint"}


@pytest.fixture(scope="module")
def sd_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "bag"
    spec = replace(PRESETS["ball_lift_sd"](), frames=2, seed=5)
    write_scene_bag(path, spec)
    return path


def test_generated_bag_is_valid_and_has_movo_topics(sd_bag):
    report = check_bag(sd_bag)
    assert report.ok, report.problems
    assert report.topics == {
        "/joint_states": {"type": "sensor_msgs/msg/JointState", "count": 51},
        "/movo_camera/point_cloud/points": {"type": "sensor_msgs/msg/PointCloud2", "count": 2},
        "/unicontact/task_request": {"type": "std_msgs/msg/String", "count": 1}}


def test_cloud_is_an_organised_kinect2_bridge_cloud(sd_bag):
    msgs = [m.deserialize() for m in BagReader(sd_bag).messages(
        topics=["/movo_camera/point_cloud/points"])]
    for msg in msgs:
        assert (msg.height, msg.width) == (424, 512)
        assert msg.header.frame_id == "movo_camera_ir_optical_frame"
        assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
            ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)]
        assert msg.point_step == 32 and msg.row_step == 32 * 512 and not msg.is_dense
        xyz = cloud_to_xyz(msg)
        finite = np.isfinite(xyz[..., 2])
        assert 0.2 < finite.mean() < 0.95
        assert np.all(np.isnan(xyz[~finite]))
        assert np.all(xyz[finite][:, 2] >= 0.1)           # the bridge's min_depth
        # depth quantised to 1 mm (16UC1 depth image)
        z = xyz[finite][:, 2]
        np.testing.assert_allclose(z * 1000, np.round(z * 1000), atol=2e-3)
    a, b = (cloud_to_xyz(m)[..., 2] for m in msgs)
    both = np.isfinite(a) & np.isfinite(b)
    assert 0 < np.mean(a[both] != b[both])               # independent noise per frame
    rgb = read_fields(msgs[0], ["rgb"])["rgb"].view(np.uint32)
    assert len(np.unique(rgb)) >= 4                       # floor, table, ball, box colours


def test_joint_states_at_100_hz_with_every_movo_joint_and_the_render_head_pose(sd_bag):
    msgs = list(BagReader(sd_bag).messages(topics=["/joint_states"]))
    times = np.array([m.log_time for m in msgs])
    np.testing.assert_allclose(np.diff(times), 10_000_000, atol=1)
    js = msgs[0].deserialize()
    assert set(js.name) == MOVO_JOINTS and len(js.name) == len(js.position)
    q = dict(zip(js.name, js.position))
    assert q["tilt_joint"] == pytest.approx(-0.6) and q["linear_joint"] == 0.0
    assert q["mid_body_joint"] == 0.5 * q["linear_joint"]
    stamp = js.header.stamp.sec * 10**9 + js.header.stamp.nanosec
    assert stamp == msgs[0].log_time


def test_cloud_and_head_joints_agree_on_where_the_ball_is(sd_bag):
    """Extracting with the head pose from /joint_states finds the ball where it was put."""
    reader = BagReader(sd_bag)
    js = next(reader.messages(topics=["/joint_states"])).deserialize()
    q = dict(zip(js.name, js.position))
    cloud = next(reader.messages(topics=["/movo_camera/point_cloud/points"])).deserialize()
    task = TaskRequest.from_json(next(reader.messages(
        topics=["/unicontact/task_request"])).deserialize().data)
    config = SceneConfig(torso=q["linear_joint"], pan=q["pan_joint"], tilt=q["tilt_joint"])
    obj = extract_object(cloud, config, target_point=task.target_point)
    (r,), (x, y) = SD_BALL_RADIUS, SD_TARGET_XY
    centre = np.array([x, y, 0.72 + r])
    dist = np.linalg.norm(obj.cloud.points - centre, axis=1)
    assert np.median(np.abs(dist - r)) < 0.004            # points on the ball's surface
    assert abs(-obj.plane[3] / obj.plane[2] - 0.72) < 0.005  # the table top height


def test_task_request_json_round_trip_and_validation():
    task = TaskRequest(id="x", contacts=2, wrench=(1, 2, 3, 4, 5, 6), target_point=(1, 2, 3))
    assert TaskRequest.from_json(task.to_json()) == replace(
        task, wrench=(1.0, 2.0, 3.0, 4.0, 5.0, 6.0), target_point=(1.0, 2.0, 3.0))
    assert TaskRequest.from_json('{"id": "y", "extra": 1}').id == "y"   # unknown keys ignored
    for bad in ("[1]", "not json", '{"wrench": [1, 2]}', '{"wrench": [0,0,"nan",0,0,0]}',
                '{"contacts": 0}', '{"target_point": [1, 2]}'):
        with pytest.raises(ValueError):
            TaskRequest.from_json(bad)


@pytest.mark.parametrize("meta", FIXTURES + [DEMO_BAG / "metadata.yaml"],
                         ids=lambda p: p.parent.name)
def test_committed_bags_are_valid_and_small(meta):
    bag = meta.parent
    report = check_bag(bag)
    assert report.ok, report.problems
    assert sum(f.stat().st_size for f in bag.iterdir()) <= 5 * 1024 * 1024
    assert "/unicontact/task_request" in report.topics


@pytest.mark.parametrize("bag", [DEMO_BAG] + [m.parent for m in FIXTURES
                                              if m.parent.name in PRESETS],
                         ids=lambda p: p.name)
def test_committed_bags_are_what_the_generator_makes(bag, tmp_path):
    """Regenerate from the preset of the same name: same topics, counts, joint values,
    tasks, and clouds equal up to float noise (ray casting may differ in the last bit)."""
    fresh = tmp_path / "fresh"
    write_scene_bag(fresh, PRESETS[bag.name]())
    old, new = BagReader(bag), BagReader(fresh)
    assert old.topics() == new.topics()
    a, b = list(old.messages()), list(new.messages())
    assert [(m.topic, m.log_time) for m in a] == [(m.topic, m.log_time) for m in b]
    for ma, mb in zip(a, b):
        if ma.topic.endswith("points"):
            pa, pb = cloud_to_xyz(ma.deserialize()), cloud_to_xyz(mb.deserialize())
            same = (np.isnan(pa) & np.isnan(pb)) | (np.abs(pa - pb) < 1e-3)
            assert same.mean() > 0.999
        else:
            assert ma.deserialize() == mb.deserialize()
