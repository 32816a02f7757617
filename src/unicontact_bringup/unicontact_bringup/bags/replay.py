"""Play a rosbag2 mcap bag into the live graph, run its task requests, record what comes out.

    player = BagPlayer(ReplayOptions(rate=1.0, record=Path("out"), log=print))
    results = player.play("tests/fixtures/bags/sd_cylinder_lift")   # [TaskOutcome]

Playback: every message is published raw (CDR bytes, no decode) on its topic (after
`remap`), at its original spacing divided by `rate` (rate 0 = back to back, as fast as the
graph accepts); `topics` / `exclude` select topics; `loop` repeats the bag `loops` times
(0 = until interrupted). Publishers are reliable (a reliable publisher matches reliable and
best-effort subscribers; a best-effort 8 MB cloud is easily lost whole), with the depth
and durability the bag recorded.

Task requests (/unicontact/task_request, std_msgs/String JSON: scene_bag.TaskRequest, or
`tasks` given here) are not just published: the player pauses and, like a task planner,
calls /unicontact/segment_object (newest frame, the task's target point) and
/unicontact/synthesize_contacts with the object it got, then, if the task says so,
/unicontact/execute_contacts on the chosen arm. Each call has a timeout; a failure is
logged with its error code and playback goes on (the time spent is not played back late).

Recording (`record` = a new bag folder): generic raw subscriptions to `record_topics`
(types from RECORD_TYPES or discovered in the graph) written as received, plus what the
player itself got back: /unicontact/replay/object (SegmentedObject), .../solution
(ContactSet) and .../result (String JSON of TaskOutcome). A topic the player both plays and
records is drained before the recording closes: the player waits (at most drain_timeout_s)
until its recorder has received as many messages as it published there, then settle_s more
for what the graph answers (a fixed settle alone loses the tail of a back-to-back playback
on a loaded machine: seen 90 of 153).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .bagio import RELIABLE_QOS, BagReader, BagWriter
from .outcome import (EXECUTE_ACTION, OBJECT_OUT, RESULT_OUT, SEGMENT_SRV,  # noqa: F401
                      SOLUTION_OUT, SYNTH_SRV, TaskOutcome)
from .scene_bag import TASK_TOPIC, TaskRequest

TRAJECTORY_TOPICS = tuple(f"/movo/{side}_{kind}_controller/joint_trajectory"
                          for side in ("right", "left") for kind in ("arm", "gripper"))
RECORD_TYPES = {"/unicontact/object": "unicontact_msgs/msg/SegmentedObject",
                "/joint_states": "sensor_msgs/msg/JointState",
                "/unicontact/markers": "visualization_msgs/msg/MarkerArray",
                "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                **{t: "trajectory_msgs/msg/JointTrajectory" for t in TRAJECTORY_TOPICS}}
DEFAULT_RECORD = ("/unicontact/object", *TRAJECTORY_TOPICS, "/joint_states")


@dataclass
class ReplayOptions:
    rate: float = 1.0
    loop: bool = False
    loops: int = 0                       # with loop: 0 = forever
    topics: Sequence[str] | None = None  # None = all
    exclude: Sequence[str] = ()
    remap: dict = field(default_factory=dict)
    record: Path | None = None
    record_topics: Sequence[str] = DEFAULT_RECORD
    tasks: Sequence[TaskRequest] = ()    # extra tasks, run after the bag's
    run_tasks: bool = True
    execute: bool | None = None          # None: as each task says
    service_wait_s: float = 60.0
    segment_timeout_s: float = 30.0
    synth_timeout_s: float = 900.0      # the first MOVO request builds the model
    execute_timeout_s: float = 120.0
    settle_s: float = 0.5                # after playback, keep recording this long [s]
    drain_timeout_s: float = 10.0        # most to wait for the recorder to catch up [s]
    wait_for: Sequence[str] = ()         # topics that need a subscriber before playing
    wait_for_timeout_s: float = 10.0
    min_discovery_s: float = 0.5
    log: Callable[[str], None] = print


class BagPlayer:
    """One replay session (module doc); play() may be called more than once."""

    def __init__(self, options: ReplayOptions = ReplayOptions()) -> None:
        self.opt = options
        self.outcomes: list[TaskOutcome] = []

    # -- setup -----------------------------------------------------------------------
    def _start(self, topic_types: dict[str, str], qos_of: dict[str, dict]) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        from .ros_helpers import make_qos

        self._ctx = rclpy.Context()
        rclpy.init(context=self._ctx)
        self.node = rclpy.create_node("unicontact_replay", context=self._ctx)
        self._executor = MultiThreadedExecutor(num_threads=2, context=self._ctx)
        self._executor.add_node(self.node)
        self._halt = threading.Event()
        self._spin = threading.Thread(target=self._spin_until_halted, daemon=True)
        self._spin.start()
        from . import schemas

        self._pubs = {}
        for topic, type_name in topic_types.items():
            try:
                cls = schemas.message_class(type_name)
            except schemas.SchemaError:  # e.g. movo_msgs in a robot bag: not installed here
                self.opt.log(f"[replay] not playing {topic}: type {type_name} not installed")
                continue
            out = self.opt.remap.get(topic, topic)
            # depth >= 64: back-to-back playback (rate 0) must not overwrite unacked samples
            self._pubs[topic] = self.node.create_publisher(
                cls, out, make_qos(qos_of.get(topic), reliable=True, min_depth=64))
        self._writer, self._lock = None, threading.Lock()
        self._published: dict[str, int] = {}  # output topic -> messages published
        self.last_played: dict[str, object] = {}  # bag topic -> its last BagMessage played
        self._recorded: dict[str, int] = {}   # topic -> messages recorded
        if self.opt.record is not None:
            self._writer = BagWriter(self.opt.record)
            self._subscribe_outputs()

    def _spin_until_halted(self) -> None:
        # spin_once in a loop, so _stop can end it before shutting the executor down
        # (Executor.shutdown() under a running spin() races in rclpy).
        while not self._halt.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def _wait_for_subscribers(self) -> None:
        """Before the first message: every topic in wait_for has a matched subscriber
        (else a volatile sample published now is lost), and discovery has had
        min_discovery_s to match the others."""
        deadline = time.monotonic() + self.opt.wait_for_timeout_s
        time.sleep(self.opt.min_discovery_s)
        # A topic this player records is matched by its own recorder: wait for that too,
        # from both ends (DDS matches writer and reader separately; a reader that has not
        # matched the writer yet drops its samples).
        recorders = {sub.topic_name: sub for sub in getattr(self, "_subs", [])}
        wanted = list(self.opt.wait_for) + [t for t in self._pubs
                                            if self.opt.remap.get(t, t) in recorders]
        pending = [t for t in dict.fromkeys(wanted) if t in self._pubs]

        def matched(topic: str) -> bool:
            recorder = recorders.get(self.opt.remap.get(topic, topic))
            return (self._pubs[topic].get_subscription_count() > 0
                    and (recorder is None or recorder.get_publisher_count() > 0))

        # A recorded topic that the graph's nodes publish (the arm driver's /joint_states):
        # its recorder must have matched them, or a short playback records none of it.
        played = {self.opt.remap.get(t, t) for t in self._pubs}
        outside = [t for t, sub in recorders.items()
                   if t not in played and self.node.count_publishers(t) > 0]
        while (pending or outside) and time.monotonic() < deadline:
            pending = [t for t in pending if not matched(t)]
            outside = [t for t in outside if recorders[t].get_publisher_count() == 0]
            time.sleep(0.05)
        for topic in pending:
            self.opt.log(f"[replay] warning: nobody subscribes to {topic} after "
                         f"{self.opt.wait_for_timeout_s} s; playing anyway")
        for topic in outside:
            self.opt.log(f"[replay] warning: not yet recording {topic} after "
                         f"{self.opt.wait_for_timeout_s} s; playing anyway")

    def _subscribe_outputs(self) -> None:
        from . import schemas
        from .ros_helpers import make_qos

        wanted = list(dict.fromkeys(self.opt.record_topics))
        types = {t: RECORD_TYPES[t] for t in wanted if t in RECORD_TYPES}
        deadline = time.monotonic() + 2.0
        while any(t not in types for t in wanted) and time.monotonic() < deadline:
            for name, tys in self.node.get_topic_names_and_types():
                if name in wanted and name not in types and tys:
                    types[name] = tys[0]
            time.sleep(0.1)
        self._subs = []
        for topic in wanted:
            if topic not in types:
                self.opt.log(f"[replay] not recording {topic}: its type is unknown")
                continue
            self._writer.add_topic(topic, types[topic], [RELIABLE_QOS])
            qos = make_qos({"reliability": "reliable", "durability":
                            "transient_local" if topic == "/unicontact/object" else "volatile",
                            "depth": 1000}, reliable=True)
            self._subs.append(self.node.create_subscription(
                schemas.message_class(types[topic]), topic,
                lambda data, info, t=topic: self._record(t, data, sent_ns=info.get(
                    "source_timestamp")), qos, raw=True))

    def _record(self, topic: str, data, type_name: str | None = None,
                sent_ns: int | None = None) -> None:
        """Write one message: log time = now, publish time = sent_ns (the DDS source
        timestamp [ns]) when known."""
        if self._writer is None:
            return
        with self._lock:
            self._writer.write(topic, data, time.time_ns(), type_name=type_name,
                               publish_time_ns=sent_ns or None)
            self._recorded[topic] = self._recorded.get(topic, 0) + 1

    def _undrained(self) -> dict[str, tuple[int, int]]:
        """{topic: (recorded, published)} for played-and-recorded topics still behind."""
        recording = {sub.topic_name for sub in getattr(self, "_subs", [])}
        with self._lock:
            return {t: (self._recorded.get(t, 0), n) for t, n in self._published.items()
                    if t in recording and self._recorded.get(t, 0) < n}

    def _drain(self) -> None:
        deadline = time.monotonic() + self.opt.drain_timeout_s
        while self._undrained() and time.monotonic() < deadline:
            time.sleep(0.02)
        for topic, (got, sent) in self._undrained().items():
            self.opt.log(f"[replay] warning: recorded {got} of the {sent} messages played "
                         f"on {topic} after {self.opt.drain_timeout_s} s")

    def _stop(self) -> None:
        import rclpy

        if self._writer is not None:
            self._drain()
        if self.opt.settle_s > 0:
            time.sleep(self.opt.settle_s)
        self._halt.set()
        self._spin.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)
        if self._writer is not None:
            with self._lock:
                self._writer.close()
                self._writer = None

    # -- playback --------------------------------------------------------------------
    def play(self, bag: str | Path) -> list[TaskOutcome]:
        reader = BagReader(bag)
        topic_types = {t: ty for t, ty in reader.topics().items() if self._selected(t)}
        qos_of = {}
        for entry in (reader.metadata or {}).get("topics_with_message_count", []):
            q = entry["topic_metadata"].get("offered_qos_profiles") or []
            qos_of[entry["topic_metadata"]["name"]] = q[0] if isinstance(q, list) and q else None
        self._start(topic_types, qos_of)
        try:
            self._wait_for_subscribers()
            n = 0
            while True:
                self._play_once(reader, set(self._pubs))
                n += 1
                if not self.opt.loop or (self.opt.loops and n >= self.opt.loops):
                    break
            for task in self.opt.tasks:
                self._run_task(task)
        finally:
            self._stop()
        return self.outcomes

    def _selected(self, topic: str) -> bool:
        if topic in self.opt.exclude:
            return False
        return self.opt.topics is None or topic in self.opt.topics or topic == TASK_TOPIC

    def _play_once(self, reader: BagReader, topics: set[str]) -> None:
        t_bag0, wall0 = None, time.monotonic()
        for m in reader.messages(topics=sorted(topics)):
            if t_bag0 is None:
                t_bag0 = m.log_time
            if self.opt.rate > 0:
                delay = wall0 + (m.log_time - t_bag0) * 1e-9 / self.opt.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self._pubs[m.topic].publish(m.data)
            self.last_played[m.topic] = m
            out = self.opt.remap.get(m.topic, m.topic)
            self._published[out] = self._published.get(out, 0) + 1
            if m.topic == TASK_TOPIC and self.opt.run_tasks:
                started = time.monotonic()
                self._run_task_message(m)
                wall0 += time.monotonic() - started  # the pause is not made up afterwards

    def _run_task_message(self, m) -> None:
        from std_msgs.msg import String

        try:
            task = TaskRequest.from_json(m.deserialize().data)
        except Exception as exc:  # a malformed request: reported, playback goes on
            out = TaskOutcome(id="?", stage="request", error_code=-1,
                              message=f"bad task request: {exc}")
            self.opt.log(f"[replay] task ?: INVALID_INPUT bad task request: {exc}")
            self.outcomes.append(out)
            self._record(RESULT_OUT, String(data=json.dumps(asdict(out))))
            return
        self._run_task(task)

    def _run_task(self, task: TaskRequest) -> None:
        from std_msgs.msg import String

        from .tasks_client import run_task

        out = run_task(self, task)
        self.outcomes.append(out)
        self._record(RESULT_OUT, String(data=json.dumps(asdict(out))))
