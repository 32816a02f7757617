"""rosbag2 mcap writer/reader round trip and the validity checker.

Independent references: the mcap_ros2 decoder (its own .msg parser and CDR reader, not
rclpy) decodes what rclpy serialized; metadata.yaml is compared with the mcap summary
read through the plain `mcap` reader; the type hashes with the generated .json files.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from unicontact_bringup.bags import schemas
from unicontact_bringup.bags.bagio import SENSOR_QOS, BagReader, BagWriter
from unicontact_bringup.bags.check import check_bag

T0 = 1_700_000_000 * 10**9


def sample_messages():
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import String

    from unicontact_perception.cloud_io import build_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2

    xyz = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    xyz[0, 1] = np.nan
    cloud = fill_point_cloud2(PointCloud2(), build_cloud(
        {"x": xyz[..., 0], "y": xyz[..., 1], "z": xyz[..., 2]}, frame_id="cam"))
    out = [("/cloud", cloud, T0 + 5)]
    for i in range(10):
        js = JointState(name=["a", "b"], position=[0.1 * i, -0.2 * i], velocity=[], effort=[])
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(T0 + i * 10_000_000, 10**9)
        out.append(("/joint_states", js, T0 + i * 10_000_000))
    out.append(("/task", String(data=json.dumps({"id": "t"})), T0 + 50_000_000))
    return out


@pytest.fixture
def bag(tmp_path) -> Path:
    path = tmp_path / "bag"
    with BagWriter(path) as w:
        w.add_topic("/cloud", "sensor_msgs/msg/PointCloud2", [SENSOR_QOS])
        for topic, msg, t in sample_messages():
            w.write(topic, msg, t)
    return path


def test_round_trip_messages_and_order(bag):
    reader = BagReader(bag)
    assert reader.topics() == {"/cloud": "sensor_msgs/msg/PointCloud2",
                               "/joint_states": "sensor_msgs/msg/JointState",
                               "/task": "std_msgs/msg/String"}
    got = list(reader.messages())
    want = sorted(sample_messages(), key=lambda m: m[2])
    assert [m.log_time for m in got] == [t for _, _, t in want]
    for m, (topic, msg, _) in zip(got, want):
        assert m.topic == topic
        back = m.deserialize()
        if topic == "/cloud":  # NaN != NaN: compare the bytes and layout
            assert bytes(back.data) == bytes(msg.data) and back.fields == msg.fields
            assert (back.height, back.width, back.is_dense) == (2, 3, False)
        else:
            assert back == msg
    only = list(reader.messages(topics=["/task"]))
    assert len(only) == 1 and json.loads(only[0].deserialize().data) == {"id": "t"}
    assert [m.publish_time for m in got] == [m.log_time for m in got]  # none given


def test_publish_time_is_the_given_send_time(tmp_path):
    from std_msgs.msg import String

    from mcap.reader import make_reader

    with BagWriter(tmp_path / "b") as w:
        w.write("/a", String(data="x"), T0 + 7, publish_time_ns=T0 + 3)
        w.write("/a", String(data="y"), T0 + 9)
    assert [(m.log_time, m.publish_time) for m in BagReader(tmp_path / "b").messages()] == [
        (T0 + 7, T0 + 3), (T0 + 9, T0 + 9)]
    with open(next((tmp_path / "b").glob("*.mcap")), "rb") as fh:  # as any mcap reader sees it
        assert [(m.log_time, m.publish_time) for _, _, m in make_reader(fh).iter_messages()] \
            == [(T0 + 7, T0 + 3), (T0 + 9, T0 + 9)]


def test_metadata_is_rosbag2_v9_and_matches_the_file(bag):
    from mcap.reader import make_reader

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy"
    (rel,) = meta["relative_file_paths"]
    assert (bag / rel).is_file() and meta["files"][0]["path"] == rel
    with open(bag / rel, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    stats = summary.statistics
    assert meta["message_count"] == stats.message_count == 12
    assert meta["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time == T0
    assert meta["duration"]["nanoseconds"] == stats.message_end_time - T0 == 90_000_000
    by_topic = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    channels = {c.topic: c for c in summary.channels.values()}
    for name, entry in by_topic.items():
        tm = entry["topic_metadata"]
        ch = channels[name]
        assert tm["type"] == summary.schemas[ch.schema_id].name
        assert summary.schemas[ch.schema_id].encoding == "ros2msg"
        assert ch.message_encoding == "cdr" and tm["serialization_format"] == "cdr"
        assert entry["message_count"] == stats.channel_message_counts[ch.id]
        assert isinstance(tm["offered_qos_profiles"], list)        # v9: a YAML list
        assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == tm["offered_qos_profiles"]
        assert ch.metadata["topic_type_hash"] == tm["type_description_hash"]
        assert tm["type_description_hash"].startswith("RIHS01_")
    assert by_topic["/cloud"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert "&id" not in (bag / "metadata.yaml").read_text()  # no YAML anchors


def test_type_hash_is_the_generated_one():
    from ament_index_python.packages import get_package_share_directory

    data = json.loads((Path(get_package_share_directory("sensor_msgs")) / "msg"
                       / "JointState.json").read_text())
    want = [h["hash_string"] for h in data["type_hashes"]
            if h["type_name"] == "sensor_msgs/msg/JointState"]
    assert schemas.type_hash("sensor_msgs/msg/JointState") == want[0]


def test_schema_text_resolves_with_an_independent_decoder():
    from mcap_ros2._dynamic import generate_dynamic
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    text = schemas.message_definition("sensor_msgs/msg/JointState")
    assert text.startswith("# This is a message that holds data")
    assert text.count("MSG: std_msgs/Header\n") == 1
    assert text.count("MSG: builtin_interfaces/Time\n") == 1
    js = JointState(name=["j1", "j2"], position=[1.5, -2.25], velocity=[0.5], effort=[])
    js.header.frame_id = "base_link"
    js.header.stamp.sec, js.header.stamp.nanosec = 12, 345
    decoded = generate_dynamic("sensor_msgs/msg/JointState", text)["sensor_msgs/msg/JointState"](
        serialize_message(js))
    assert decoded.name == ["j1", "j2"] and list(decoded.position) == [1.5, -2.25]
    assert list(decoded.velocity) == [0.5] and decoded.header.frame_id == "base_link"
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (12, 345)


def test_checker_accepts_a_good_bag(bag):
    report = check_bag(bag)
    assert report.ok, report.problems
    assert report.message_count == 12
    assert report.topics["/joint_states"] == {"type": "sensor_msgs/msg/JointState", "count": 10}


def _edit_meta(bag: Path, edit) -> None:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    edit(meta["rosbag2_bagfile_information"])
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))


@pytest.mark.parametrize("edit, expect", [
    (lambda m: m.update(message_count=13), "message_count"),
    (lambda m: m["topics_with_message_count"][1].update(message_count=3), "message_count 3"),
    (lambda m: m["topics_with_message_count"][0]["topic_metadata"].update(
        type="sensor_msgs/msg/Image"), "schema name"),
    (lambda m: m["topics_with_message_count"].pop(), "topics in metadata"),
    (lambda m: m["starting_time"].update(nanoseconds_since_epoch=T0 - 1), "starting_time"),
    (lambda m: m["duration"].update(nanoseconds=1), "duration"),
    (lambda m: m.update(storage_identifier="sqlite3"), "storage_identifier"),
    (lambda m: m["topics_with_message_count"][0]["topic_metadata"].update(
        type_description_hash="RIHS01_" + "0" * 64), "type"),
    (lambda m: m.update(relative_file_paths=["missing.mcap"]), "missing"),
])
def test_checker_finds_inconsistent_metadata(bag, edit, expect):
    _edit_meta(bag, edit)
    report = check_bag(bag)
    assert not report.ok
    assert any(expect in p for p in report.problems), report.problems


def test_checker_reports_a_truncated_file_without_crashing(bag):
    (f,) = bag.glob("*.mcap")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    report = check_bag(bag)
    assert not report.ok and any("cannot read mcap" in p or "summary" in p
                                 for p in report.problems)


def test_checker_finds_a_schema_that_does_not_resolve(tmp_path):
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from unicontact_bringup.bags.bagio import TopicInfo, write_metadata

    path = tmp_path / "broken"
    path.mkdir()
    with open(path / "broken_0.mcap", "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"strin data\nfoo/Bar x")
        cid = w.register_channel("/s", "cdr", sid, {"offered_qos_profiles": ""})
        w.add_message(cid, T0, serialize_message(String(data="x")), T0)
        w.finish()
    write_metadata(path, ["broken_0.mcap"], [TopicInfo("/s", "std_msgs/msg/String", [], "", 1)],
                   T0, T0)
    report = check_bag(path)
    assert any("does not resolve" in p for p in report.problems), report.problems


def test_writer_refuses_an_existing_folder(tmp_path):
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path)


def test_unknown_type_is_a_clear_error(tmp_path):
    w = BagWriter(tmp_path / "b")
    with pytest.raises(schemas.SchemaError):
        w.add_topic("/x", "no_such_pkg/msg/Nothing")
    w.close()
    shutil.rmtree(tmp_path / "b")
