"""rosbag2 mcap bags without rosbag2: a folder with metadata.yaml (version 9, Jazzy) and one
.mcap file, as `ros2 bag record -s mcap` writes them.

MCAP layout (rosbag2_storage_mcap): profile "ros2"; one schema per type (name
`pkg/msg/Type`, encoding `ros2msg`, the full definition text of schemas.py); one channel
per topic (message encoding `cdr`, metadata `offered_qos_profiles` (YAML text) and
`topic_type_hash` (RIHS01)); messages with log_time = receive time and publish_time = send
time (the DDS source timestamp where the writer is given it, else the receive time) [ns];
chunked, zstd-compressed (the `zstd_small` preset: 4 MiB chunks); a "rosbag2" metadata
record with ROS_DISTRO. Messages are CDR bytes from rclpy.serialization.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from . import schemas

INFINITE = {"sec": 9223372036, "nsec": 854775807}  # rmw "infinite" duration as rosbag2 writes it


def qos_profile(reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
                history: str = "keep_last") -> dict:
    """One offered QoS profile in rosbag2's v9 YAML form."""
    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
            "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
            "avoid_ros_namespace_conventions": False}


SENSOR_QOS = qos_profile("best_effort", "volatile", 5)
RELIABLE_QOS = qos_profile("reliable", "volatile", 10)
LATCHED_QOS = qos_profile("reliable", "transient_local", 1)


@dataclass
class TopicInfo:
    name: str
    type: str
    qos: list[dict]
    type_hash: str
    count: int = 0


class BagWriter:
    """Write a rosbag2 mcap bag: `with BagWriter(dir) as w: w.write(topic, msg, t_ns)`.

    The folder must not exist (like ros2 bag record). Topics are added on first write
    (type from the message) or explicitly with add_topic (type name + QoS).
    """

    def __init__(self, path: str | os.PathLike, compression: str = "zstd",
                 chunk_size: int = 4 * 1024 * 1024) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag folder {self.path} exists already, not overwriting")
        self.path.mkdir(parents=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self._stream = open(self.path / self.file_name, "wb")
        comp = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE,
                "lz4": CompressionType.LZ4}[compression]
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=comp)
        self._mcap.start(profile="ros2", library="unicontact_bringup.bags (mcap-python)")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.topics: dict[str, TopicInfo] = {}
        self._t0: int | None = None
        self._t1 = 0
        self._closed = False

    def add_topic(self, name: str, type_name: str, qos: Sequence[dict] = (RELIABLE_QOS,)) -> None:
        if name in self.topics:
            return
        type_name = schemas.normalise(type_name)
        if type_name not in self._schemas:
            text = schemas.message_definition(type_name)
            self._schemas[type_name] = self._mcap.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode())
        info = TopicInfo(name, type_name, [dict(q) for q in qos], schemas.type_hash(type_name))
        self._channels[name] = self._mcap.register_channel(
            topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": yaml.safe_dump(info.qos, sort_keys=False).strip(),
                      "topic_type_hash": info.type_hash})
        self.topics[name] = info

    def write(self, topic: str, msg: Any, t_ns: int, type_name: str | None = None,
              publish_time_ns: int | None = None) -> None:
        """msg: a rosidl message (serialized here) or CDR bytes (then type_name or a prior
        add_topic is needed). t_ns: receive time [ns since epoch] (the log time);
        publish_time_ns: when the publisher sent it (the DDS source timestamp, as rosbag2
        records it) [ns], default t_ns."""
        from rclpy.serialization import serialize_message

        if topic not in self.topics:
            if isinstance(msg, (bytes, bytearray, memoryview)) and type_name is None:
                raise ValueError(f"raw bytes for new topic {topic} need type_name")
            self.add_topic(topic, type_name or schemas.type_name_of(msg))
        data = bytes(msg) if isinstance(msg, (bytes, bytearray, memoryview)) \
            else serialize_message(msg)
        t_ns = int(t_ns)
        info = self.topics[topic]
        publish_ns = t_ns if publish_time_ns is None else int(publish_time_ns)
        self._mcap.add_message(self._channels[topic], log_time=t_ns, data=data,
                               publish_time=publish_ns, sequence=info.count)
        info.count += 1
        self._t0 = t_ns if self._t0 is None else min(self._t0, t_ns)
        self._t1 = max(self._t1, t_ns)

    def close(self) -> Path:
        if self._closed:
            return self.path
        self._mcap.add_metadata("rosbag2", {"ROS_DISTRO": "jazzy"})
        self._mcap.finish()
        self._stream.close()
        self._closed = True
        write_metadata(self.path, [self.file_name], list(self.topics.values()),
                       self._t0 or 0, self._t1)
        return self.path

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_metadata(path: Path, files: list[str], topics: list[TopicInfo], t0: int,
                   t1: int) -> None:
    """metadata.yaml, version 9 (rosbag2 Jazzy), one storage file."""
    total = sum(t.count for t in topics)
    duration = {"nanoseconds": max(0, t1 - t0)}
    start = {"nanoseconds_since_epoch": int(t0)}
    info = {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": duration,
        "starting_time": start,
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                "offered_qos_profiles": t.qos,
                                "type_description_hash": t.type_hash},
             "message_count": t.count} for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": list(files),
        "files": [{"path": f, "starting_time": start, "duration": duration,
                   "message_count": total} for f in files],
        "custom_data": None,
        "ros_distro": "jazzy",
    }
    with open(path / "metadata.yaml", "w") as fh:
        yaml.dump({"rosbag2_bagfile_information": info}, fh, Dumper=_NoAliases, sort_keys=False)


class _NoAliases(yaml.SafeDumper):
    """Write repeated dicts out in full (rosbag2 writes no YAML anchors)."""

    def ignore_aliases(self, data) -> bool:
        return True


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type: str
    log_time: int  # receive time [ns]
    data: bytes
    publish_time: int = 0  # send time [ns] (rosbag2: the DDS source timestamp)

    def deserialize(self) -> Any:
        from rclpy.serialization import deserialize_message

        return deserialize_message(self.data, schemas.message_class(self.type))


class BagReader:
    """Read a rosbag2 mcap bag folder (or a bare .mcap file): metadata, topics, messages."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            meta_file = self.path / "metadata.yaml"
            if not meta_file.is_file():
                raise FileNotFoundError(f"{self.path} has no metadata.yaml")
            self.metadata = yaml.safe_load(meta_file.read_text())["rosbag2_bagfile_information"]
            if self.metadata.get("storage_identifier") != "mcap":
                raise ValueError(f"{self.path}: storage '{self.metadata.get('storage_identifier')}'"
                                 " is not mcap")
            self.files = [self.path / f for f in self.metadata["relative_file_paths"]]
        elif self.path.suffix == ".mcap":
            self.metadata, self.files = None, [self.path]
        else:
            raise FileNotFoundError(f"{self.path} is neither a bag folder nor an .mcap file")

    def topics(self) -> dict[str, str]:
        """{topic: type} from the mcap channels (all files)."""
        out = {}
        for f in self.files:
            summary = _summary(f)
            for ch in summary.channels.values():
                out[ch.topic] = summary.schemas[ch.schema_id].name
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order (per file; files in metadata order)."""
        from mcap.reader import make_reader

        wanted = None if topics is None else set(topics)
        for f in self.files:
            with open(f, "rb") as fh:
                reader = make_reader(fh)
                for schema, channel, message in reader.iter_messages(
                        topics=None if wanted is None else sorted(wanted), log_time_order=True):
                    yield BagMessage(channel.topic, schema.name if schema else "",
                                     message.log_time, bytes(message.data),
                                     message.publish_time)

    def first_and_last(self) -> tuple[int, int]:
        """[ns] log-time range from the files' statistics."""
        starts, ends = [], []
        for f in self.files:
            stats = _summary(f).statistics
            starts.append(stats.message_start_time)
            ends.append(stats.message_end_time)
        return min(starts), max(ends)


def _summary(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        raise ValueError(f"{path}: mcap file has no summary section (unfinished recording?)")
    return summary
