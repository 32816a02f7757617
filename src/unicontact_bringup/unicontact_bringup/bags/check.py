"""Is a folder a valid rosbag2 mcap bag (Jazzy)? `check_bag(path) -> CheckReport`.

Checks, each failure one line in `problems`:
- metadata.yaml: version >= 5 (9 = Jazzy), storage_identifier mcap, the files listed in
  relative_file_paths and files[] exist and agree;
- metadata vs the mcap files: total and per-file message counts, starting time and
  duration against the mcap statistics; the topic set, each topic's type (= schema
  name), message count, serialization_format cdr, offered QoS list, type hash (vs the
  channel's topic_type_hash and, where the type is installed here, the local RIHS01);
- mcap: profile ros2; channels cdr; schemas ros2msg; every schema parses (mcap_ros2's
  own .msg parser, independent of rclpy) and every message decodes with it; where the type
  is installed here, every message also deserializes with rclpy and survives a serialize /
  deserialize round trip; every log time inside the metadata's time range.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from . import schemas

QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"}


@dataclass
class CheckReport:
    path: str
    problems: list[str] = field(default_factory=list)
    topics: dict[str, dict] = field(default_factory=dict)  # {topic: {type, count}}
    message_count: int = 0
    duration_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"path": self.path, "ok": self.ok, "problems": self.problems,
                "message_count": self.message_count, "duration_s": self.duration_s,
                "topics": self.topics}


def check_bag(path: str | Path, deep: bool = True) -> CheckReport:
    """Validate the bag (module doc). deep=False skips per-message decoding."""
    path = Path(path)
    report = CheckReport(str(path))
    bad = report.problems.append
    meta_file = path / "metadata.yaml"
    if not meta_file.is_file():
        bad("no metadata.yaml")
        return report
    try:
        meta = yaml.safe_load(meta_file.read_text())["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        bad(f"metadata.yaml does not parse as rosbag2_bagfile_information: {exc}")
        return report
    if int(meta.get("version", 0)) < 5:
        bad(f"metadata version {meta.get('version')} < 5 (no files[] section)")
    if meta.get("storage_identifier") != "mcap":
        bad(f"storage_identifier is {meta.get('storage_identifier')!r}, not 'mcap'")
    rel = list(meta.get("relative_file_paths") or [])
    files_meta = {f.get("path"): f for f in meta.get("files") or []}
    if not rel:
        bad("relative_file_paths is empty")
    if set(rel) != set(files_meta):
        bad(f"relative_file_paths {rel} != files[] paths {sorted(files_meta)}")
    stats_total, start, end, channels = 0, None, None, {}
    for name in rel:
        f = path / name
        if not f.is_file():
            bad(f"storage file {name} missing")
            continue
        try:
            per = _check_mcap(f, report, deep)
        except Exception as exc:  # a corrupt file: report, do not crash the checker
            bad(f"{name}: cannot read mcap: {type(exc).__name__}: {exc}")
            continue
        stats_total += per["count"]
        start = per["start"] if start is None else min(start, per["start"])
        end = per["end"] if end is None else max(end, per["end"])
        for topic, (type_name, count, ch_meta) in per["channels"].items():
            prev = channels.get(topic)
            channels[topic] = (type_name, count + (prev[1] if prev else 0), ch_meta)
        fm = files_meta.get(name, {})
        if fm and int(fm.get("message_count", -1)) != per["count"]:
            bad(f"files[{name}].message_count {fm.get('message_count')} != {per['count']} in file")
        if fm and per["count"]:
            if int(fm["starting_time"]["nanoseconds_since_epoch"]) != per["start"]:
                bad(f"files[{name}].starting_time != first message log time {per['start']}")
            if int(fm["duration"]["nanoseconds"]) != per["end"] - per["start"]:
                bad(f"files[{name}].duration != last - first log time")
    if int(meta.get("message_count", -1)) != stats_total:
        bad(f"message_count {meta.get('message_count')} != {stats_total} messages in the files")
    if start is not None:
        if int(meta["starting_time"]["nanoseconds_since_epoch"]) != start:
            bad("starting_time != the first message's log time")
        if int(meta["duration"]["nanoseconds"]) != end - start:
            bad("duration != last - first log time")
        report.duration_s = (end - start) * 1e-9
    _check_topics(meta, channels, bad)
    report.message_count = stats_total
    report.topics = {t: {"type": v[0], "count": v[1]} for t, v in sorted(channels.items())}
    return report


def _check_topics(meta: dict, channels: dict, bad) -> None:
    listed = {}
    for entry in meta.get("topics_with_message_count") or []:
        tm = entry.get("topic_metadata", {})
        listed[tm.get("name")] = (tm, int(entry.get("message_count", -1)))
    if set(listed) != set(channels):
        bad(f"topics in metadata {sorted(listed)} != channels in mcap {sorted(channels)}")
    for topic, (tm, count) in listed.items():
        if topic not in channels:
            continue
        type_name, n, ch_meta = channels[topic]
        if tm.get("type") != type_name:
            bad(f"{topic}: metadata type {tm.get('type')} != schema name {type_name}")
        if count != n:
            bad(f"{topic}: metadata message_count {count} != {n} in the file")
        if tm.get("serialization_format") != "cdr":
            bad(f"{topic}: serialization_format {tm.get('serialization_format')!r} != 'cdr'")
        qos = tm.get("offered_qos_profiles")
        if isinstance(qos, str):  # version <= 8 wrote a YAML string
            qos = yaml.safe_load(qos) if qos else []
        if not isinstance(qos, list) or any(not QOS_KEYS <= set(q) for q in qos):
            bad(f"{topic}: offered_qos_profiles is not a list of QoS profiles")
        want = tm.get("type_description_hash", "")
        if ch_meta.get("topic_type_hash", want) != want:
            bad(f"{topic}: type_description_hash != the channel's topic_type_hash")
        try:
            local = schemas.type_hash(type_name)
        except schemas.SchemaError:
            local = ""
        if local and want and local != want:
            bad(f"{topic}: type hash {want} != installed {type_name} {local}")


def _check_mcap(f: Path, report: CheckReport, deep: bool) -> dict:
    from mcap.reader import make_reader
    from mcap_ros2._dynamic import generate_dynamic

    bad = report.problems.append
    with open(f, "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        if header.profile != "ros2":
            bad(f"{f.name}: mcap profile {header.profile!r} != 'ros2'")
        if summary is None or summary.statistics is None:
            bad(f"{f.name}: no summary/statistics section")
            return {"count": 0, "start": 0, "end": 0, "channels": {}}
        decoders, rclpy_types = {}, {}
        for sid, schema in summary.schemas.items():
            if schema.encoding != "ros2msg":
                bad(f"schema {schema.name}: encoding {schema.encoding!r} != 'ros2msg'")
                continue
            try:
                decoders[sid] = generate_dynamic(schema.name, schema.data.decode())[schema.name]
            except Exception as exc:
                bad(f"schema {schema.name} does not resolve: {type(exc).__name__}: {exc}")
            try:
                rclpy_types[sid] = schemas.message_class(schema.name)
            except schemas.SchemaError:
                pass  # a type not installed here: the mcap_ros2 decode still checks it
        channels, counts = {}, {}
        for cid, ch in summary.channels.items():
            if ch.message_encoding != "cdr":
                bad(f"{ch.topic}: message encoding {ch.message_encoding!r} != 'cdr'")
            schema = summary.schemas.get(ch.schema_id)
            if schema is None:
                bad(f"{ch.topic}: channel schema {ch.schema_id} missing")
                continue
            channels[ch.topic] = (schema.name, int(summary.statistics.channel_message_counts
                                                   .get(cid, 0)), dict(ch.metadata))
        stats = summary.statistics
        n = 0
        if deep:
            from rclpy.serialization import deserialize_message, serialize_message

            fh.seek(0)
            for schema, channel, message in make_reader(fh).iter_messages():
                n += 1
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if not stats.message_start_time <= message.log_time <= stats.message_end_time:
                    bad(f"{channel.topic}: log time {message.log_time} outside the statistics")
                try:
                    if schema.id in decoders:
                        decoders[schema.id](message.data)
                    cls = rclpy_types.get(schema.id)
                    if cls is not None:
                        msg = deserialize_message(message.data, cls)
                        # Compare messages, not bytes: CDR alignment padding is unspecified.
                        if deserialize_message(serialize_message(msg), cls) != msg:
                            bad(f"{channel.topic}: message {n} does not survive a round trip")
                except Exception as exc:
                    bad(f"{channel.topic}: message {n} does not decode: {type(exc).__name__}")
            if n != stats.message_count:
                bad(f"{f.name}: {n} messages read != statistics {stats.message_count}")
            for topic, (t, c, m) in channels.items():
                if counts.get(topic, 0) != c:
                    bad(f"{topic}: {counts.get(topic, 0)} messages read != statistics {c}")
        return {"count": int(stats.message_count), "start": int(stats.message_start_time),
                "end": int(stats.message_end_time), "channels": channels}
