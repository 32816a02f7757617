"""`unicontact bench faults [--runs N] [--json OUT]`: fault injection against the real
joint_command_node (issue #23).

Starts joint_command_node and sim_arm_driver as processes (installed executables, the
shipped control.yaml) on a private ROS domain, then runs N randomized runs (seeded), each
one goal on a random arm from its home pose with a random contact set (MOVO fingertip
pads at home + a random joint offset, forces into the object) and one fault:

  nominal        no fault (a reference)
  stale_state    the driver stops publishing before the goal
  nan_state      the driver stops and NaN joint states are published instead
  off_start      the arm is moving (commanded past the node) when the goal arrives
  out_of_limit   a contact configuration beyond a joint limit (inside the margin)
  nan_plan       a NaN in the plan
  driver_stops   the driver stops publishing mid-trajectory
  nan_mid        NaN joint states mid-trajectory (the driver silent)
  preempt        a second goal for the same arm mid-trajectory
  stop           /unicontact/stop mid-trajectory
  cancel         the client cancels mid-trajectory

Every JointTrajectory the node publishes is recorded and audited independently
(unicontact_control.audit: URDF limits minus margins and URDF velocities read here,
the start against the state this bench observed at publication; a motion from a stale,
NaN or off-start state counts too). Figures: "runs", "unsafe_commands" (must be 0),
"commands" audited, "outcomes" {result status: count}, "faults" {fault: {status: count}},
"unexpected" (runs whose status is not one the fault should give), and p50_ms / p95_ms
of the reaction time: fault injection (or goal, for refusals) to the goal's result.
Bounded in time: each run has its own timeouts, the bench stops starting runs after
--time-limit seconds (the runs done are reported).
"""

from __future__ import annotations

import math
import os
import tempfile
import threading
import time
from collections import Counter, defaultdict

import numpy as np

FAULTS = ("nominal", "stale_state", "nan_state", "off_start", "out_of_limit", "nan_plan",
          "driver_stops", "nan_mid", "preempt", "stop", "cancel")
EXPECTED = {
    "nominal": {"SUCCESS", "LIMIT_VIOLATION", "INVALID_INPUT"},
    "stale_state": {"ROBOT_STATE_STALE"},
    "nan_state": {"INVALID_INPUT"},
    "off_start": {"START_STATE_MISMATCH", "SUCCESS"},   # SUCCESS: at rest by the rest check
    "out_of_limit": {"LIMIT_VIOLATION"},
    "nan_plan": {"INVALID_INPUT"},
    "driver_stops": {"ROBOT_STATE_STALE", "SUCCESS"},   # SUCCESS: the end came first
    "nan_mid": {"INVALID_INPUT", "ROBOT_STATE_STALE", "SUCCESS"},
    "preempt": {"PREEMPTED", "SUCCESS"},
    "stop": {"STOPPED", "SUCCESS"},
    "cancel": {"CANCELED", "SUCCESS"},
}
OWN = "fault_bench"   # header.frame_id of what the bench commands the driver itself
WAIT = 30.0           # [s] generous bound of every wait on the node


def add_arguments(parser) -> None:
    parser.add_argument("--runs", type=int, default=50, help="fault runs (default 50)")
    parser.add_argument("--time-limit", type=float, default=1800.0,
                        help="no new run after this many seconds (default 1800)")


def _percentiles(values) -> tuple[float, float]:
    if not values:
        return 0.0, 0.0
    a = np.asarray(values, float)
    return float(np.percentile(a, 50)), float(np.percentile(a, 95))


def run(args) -> dict:
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import yaml

    from .graph import NodeGraph, config_file

    control = config_file("control.yaml")
    cfg = yaml.safe_load(control.read_text())
    jcn, sim = (cfg[f"/**/{k}"]["ros__parameters"] for k in ("joint_command_node",
                                                               "sim_arm_driver"))
    started = time.monotonic()
    with NodeGraph(log_dir=tempfile.mkdtemp(prefix="bench_faults_")) as graph:
        graph.add("unicontact_control", "sim_arm_driver", params_files=[control])
        graph.add("unicontact_control", "joint_command_node", params_files=[control])
        graph.wait_for_services(["/unicontact/stop", "/sim_arm_driver/set_publishing",
                                 "/unicontact/execute_contacts/_action/send_goal"],
                                timeout=120.0)
        bench = _Bench(jcn, sim)
        try:
            records = bench.run(args.runs, args.seed, started + args.time_limit)
            graph.check_alive()
            audit = bench.audit()
        finally:
            bench.close()
    outcomes = Counter(r["status"] for r in records)
    faults: dict[str, Counter] = defaultdict(Counter)
    for r in records:
        faults[r["fault"]][r["status"]] += 1
    unexpected = [r for r in records if r["status"] not in EXPECTED[r["fault"]]]
    p50, p95 = _percentiles([r["reaction_ms"] for r in records
                             if math.isfinite(r["reaction_ms"])])
    figures = {"p50_ms": p50, "p95_ms": p95, "runs": len(records),
               "runs_asked": args.runs, "unsafe_commands": len(audit["unsafe"]),
               "commands": audit["commands"], "holds": audit["holds"],
               "outcomes": dict(outcomes), "faults": {k: dict(v) for k, v in faults.items()},
               "unexpected": len(unexpected), "unsafe": audit["unsafe"][:20],
               "unexpected_runs": unexpected[:20],
               "wall_s": time.monotonic() - started}
    lines = [f"joint_command_node fault injection: {len(records)} runs "
             f"({figures['wall_s']:.0f} s), {audit['commands']} commands audited "
             f"({audit['holds']} holds)",
             f"  unsafe commands: {figures['unsafe_commands']}   unexpected outcomes: "
             f"{figures['unexpected']}"]
    for fault in FAULTS:
        if fault in faults:
            counts = ", ".join(f"{s} {n}" for s, n in sorted(faults[fault].items()))
            lines.append(f"  {fault:13s} {counts}")
    lines.append(f"  reaction time (fault or goal -> result): p50 {p50:.0f} ms, p95 {p95:.0f} ms")
    figures["lines"] = lines
    return figures


class _Bench:
    """The test-side node (spun by a background executor) and the runs."""

    def __init__(self, jcn: dict, sim: dict) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger
        from trajectory_msgs.msg import JointTrajectory
        from unicontact_msgs.action import ExecuteContacts

        from unicontact_control.arms import SIDES, arm_spec
        from unicontact_control.audit import AuditLimits, StateLog

        self.jcn, self.sim = jcn, sim
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("fault_bench", context=self.context)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.states = StateLog()
        self.state: dict[str, float] = {}
        self.commands: list[tuple[str, object]] = []
        self.diag_ok = False
        self.nan_seen = 0
        self.specs = {s: arm_spec(s) for s in SIDES}
        self.topics = [g.command_topic for s in self.specs.values() for g in (s.arm, s.gripper)]
        self.node.create_subscription(JointState, "/joint_states", self._on_state, reliable)
        for topic in self.topics:
            self.node.create_subscription(JointTrajectory, topic,
                                          lambda m, t=topic: self._on_command(t, m), reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.pub = {t: self.node.create_publisher(JointTrajectory, t, reliable)
                    for t in self.topics}
        self.state_pub = self.node.create_publisher(JointState, "/joint_states", reliable)
        self.action = ActionClient(self.node, ExecuteContacts, "/unicontact/execute_contacts")
        self.stop_client = self.node.create_client(Trigger, "/unicontact/stop")
        self.publishing = self.node.create_client(SetBool, "/sim_arm_driver/set_publishing")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self._ExecuteContacts, self._SetBool, self._Trigger = ExecuteContacts, SetBool, Trigger
        self._JointState = JointState
        import xml.etree.ElementTree as ET

        from unicontact_planner.robots import load_robot

        # URDF limits read here from the file (not from the node's model): both arms
        urdf = {j.get("name"): j.find("limit") for j in
                ET.parse(load_robot("movo").urdf_path).getroot().iter("joint")}
        names, lower, upper, velocity = [], [], [], []
        for spec in self.specs.values():
            for group, margin in ((spec.arm, jcn["arm_limit_margin"]),
                                  (spec.gripper, jcn["gripper_limit_margin"])):
                for name in group.joint_names:
                    limit = urdf[name]
                    names.append(name)
                    lower.append(float(limit.get("lower")) + margin)
                    upper.append(float(limit.get("upper")) - margin)
                    velocity.append(float(limit.get("velocity")))
        self.limits = AuditLimits(tuple(names), np.array(lower), np.array(upper),
                                  np.array(velocity), jcn["joint_state_max_age_s"],
                                  jcn["start_tolerance"], jcn["start_delay_s"])
        self.home = {s: np.array(sim["initial_positions"][f"{s}_arm"] +
                                 sim["initial_positions"][f"{s}_gripper"]) for s in SIDES}
        self.robots = {s: load_robot(f"movo_{s}") for s in SIDES}
        if not self.action.wait_for_server(timeout_sec=WAIT):
            raise TimeoutError("no /unicontact/execute_contacts action server")
        self._until(lambda: self.diag_ok, 60.0, "joint_command_node reports fresh joint states")

    # ----- recording ----------------------------------------------------------------
    def _on_state(self, msg) -> None:
        now = time.time()
        positions = dict(zip(msg.name, msg.position))
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self.lock:
            self.states.add(stamp, now, positions)
            if all(math.isfinite(v) for v in positions.values()):
                self.state.update(positions)
            else:
                self.nan_seen += 1

    def _on_command(self, topic, msg) -> None:
        if msg.header.frame_id != OWN:
            with self.lock:
                self.commands.append((topic, msg))

    def _on_diag(self, msg) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus

        statuses = [s for s in msg.status if s.name.startswith("joint_command_node")]
        if statuses:
            self.diag_ok = all(s.level == DiagnosticStatus.OK for s in statuses)

    def q(self, side: str) -> np.ndarray:
        spec = self.specs[side]
        with self.lock:
            return np.array([self.state.get(n, np.nan)
                             for n in spec.arm.joint_names + spec.gripper.joint_names])

    @staticmethod
    def _until(predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: not within {timeout} s")
            time.sleep(0.01)

    # ----- calls (from the executor thread: ros2/rclpy#1123) --------------------------
    def _wait(self, future, timeout: float):
        self._until(future.done, timeout, "an answer")
        return future.result()

    def _in_executor(self, fn, timeout: float = WAIT):
        task = self.executor.create_task(fn)
        return self._wait(self._wait(task, timeout), timeout)

    def send(self, contacts, side: str, speed: float = 1.0, hold: float = 0.1,
             feedback: list | None = None):
        goal = self._ExecuteContacts.Goal(contacts=contacts, arm=side, speed_scale=speed,
                                          hold_time_sec=hold)
        callback = (lambda m: feedback.append(m.feedback.phase)) if feedback is not None else None
        handle = self._in_executor(lambda: self.action.send_goal_async(
            goal, feedback_callback=callback))
        if not handle.accepted:
            raise RuntimeError("goal rejected")
        return handle

    def result(self, handle, timeout: float = 60.0):
        return self._in_executor(handle.get_result_async, timeout).result

    def call(self, client, request, timeout: float = 10.0):
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"service {client.srv_name} not available")
        return self._wait(client.call_async(request), timeout)

    def set_driver_publishing(self, on: bool) -> None:
        self.call(self.publishing, self._SetBool.Request(data=on))

    # ----- scenario pieces ----------------------------------------------------------
    def own_trajectory(self, side: str, q10: np.ndarray, seconds: float) -> None:
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        spec = self.specs[side]
        for group, values in ((spec.arm, q10[:7]), (spec.gripper, q10[7:])):
            msg = JointTrajectory(joint_names=list(group.joint_names), points=[
                JointTrajectoryPoint(positions=[float(v) for v in values],
                                     time_from_start=Duration(sec=int(seconds), nanosec=int(
                                         (seconds % 1) * 1e9)))])
            msg.header.frame_id = OWN
            self.pub[group.command_topic].publish(msg)

    def go_home(self) -> None:
        for side in self.specs:
            self.own_trajectory(side, self.home[side], 0.1)
        self._until(lambda: all(np.abs(self.q(s) - self.home[s]).max() < 1e-4
                                for s in self.specs), WAIT, "arms back home")
        self._until(lambda: self.diag_ok, WAIT, "fresh joint states at joint_command_node")

    def contact_set(self, side: str, rng, beyond_limit: bool = False, nan: bool = False):
        """ContactSet: fingertip pads of `side` at home + a random offset (module doc)."""
        from geometry_msgs.msg import Point, Vector3
        from unicontact_msgs.msg import Contact, ContactSet

        robot, spec = self.robots[side], self.specs[side]
        delta = rng.uniform(-0.12, 0.12, 7)
        q_arm = self.home[side][:7] + delta
        if beyond_limit:  # an arm joint inside its limit margin
            j = int(rng.integers(7))
            name = spec.arm.joint_names[j]
            k = self.limits.names.index(name)
            margin = self.jcn["arm_limit_margin"]
            q_arm[j] = (self.limits.upper[k] + 0.5 * margin if q_arm[j] > 0
                        else self.limits.lower[k] - 0.5 * margin)
        finger = float(rng.uniform(0.2, 0.6))
        q = robot.configuration_from(dict(zip(spec.model_joints, list(q_arm) + [finger])))
        msg = ContactSet(robot=f"movo_{side}")
        msg.header.frame_id = "base_link"
        msg.base_pose.orientation.w = 1.0
        joints = robot.joint_positions(q)
        msg.joint_state.name, msg.joint_state.position = list(joints), list(joints.values())
        if nan:
            msg.joint_state.position[int(rng.integers(7))] = float("nan")
        force = float(rng.uniform(0.5, 3.0))
        for link in robot.contact_frames:
            surf = robot.contact_surfaces[link]
            lp, n_local = surf.points[surf.tip_index], surf.normals[surf.tip_index]
            place = robot.frame_placement(q, link)
            p, n = place.act(lp), place.rotation @ n_local
            msg.contacts.append(Contact(position=Point(x=p[0], y=p[1], z=p[2]),
                                        normal=Vector3(x=n[0], y=n[1], z=n[2]),
                                        force=Vector3(x=force * n[0], y=force * n[1],
                                                      z=force * n[2]),
                                        link=link, link_point=Point(x=lp[0], y=lp[1], z=lp[2])))
        return msg

    def nan_states(self, stop: threading.Event) -> threading.Thread:
        """Publish NaN /joint_states for every MOVO arm joint at 100 Hz until `stop`."""
        names = [n for s in self.specs.values()
                 for n in s.arm.joint_names + s.gripper.joint_names]

        def loop():
            while not stop.wait(0.01):
                msg = self._JointState(name=names, position=[float("nan")] * len(names))
                msg.header.stamp = self.node.get_clock().now().to_msg()
                self.state_pub.publish(msg)
        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        return thread

    def wait_moving(self, feedback: list, timeout: float = WAIT) -> None:
        """Until the goal's feedback says it executes (a phase after validation)."""
        self._until(lambda: bool(feedback), timeout, "execution feedback")

    # ----- one run ------------------------------------------------------------------
    def one(self, fault: str, side: str, rng) -> dict:
        from unicontact_perception.errors import ERROR_CODES

        status_of = {v: k for k, v in ERROR_CODES.items()}
        self.go_home()
        contacts = self.contact_set(side, rng, beyond_limit=fault == "out_of_limit",
                                    nan=fault == "nan_plan")
        feedback: list[str] = []
        stop_nan = threading.Event()
        extra = None
        paused = False
        try:
            if fault in ("stale_state", "nan_state"):
                self.set_driver_publishing(False)
                paused = True
                if fault == "nan_state":  # NaN flowing (as the node gets them) ...
                    seen = self.nan_seen
                    self.nan_states(stop_nan)
                    self._until(lambda: self.nan_seen >= seen + 10, WAIT, "NaN states")
                else:  # ... or the node reporting its state stale
                    self._until(lambda: not self.diag_ok, WAIT, "the node to see it stale")
            if fault == "off_start":
                moving = self.home[side].copy()
                moving[3] += 0.8 if moving[3] < 0 else -0.8
                self.own_trajectory(side, moving, 2.0)
                start_q = self.q(side)
                self._until(lambda: np.abs(self.q(side) - start_q).max() > 0.02, WAIT,
                            "the arm moving")
            t_fault = time.monotonic()
            handle = self.send(contacts, side, speed=1.0, hold=0.1, feedback=feedback)
            if fault in ("driver_stops", "nan_mid", "preempt", "stop", "cancel"):
                try:
                    self.wait_moving(feedback, timeout=WAIT)
                except TimeoutError:
                    pass  # refused before moving: the outcome says why
                time.sleep(float(rng.uniform(0.0, 0.6)))
                t_fault = time.monotonic()
                if fault in ("driver_stops", "nan_mid"):
                    self.set_driver_publishing(False)
                    paused = True
                    if fault == "nan_mid":
                        self.nan_states(stop_nan)
                elif fault == "preempt":
                    extra = self.send(self.contact_set(side, rng), side, speed=1.0, hold=0.1)
                elif fault == "stop":
                    self.call(self.stop_client, self._Trigger.Request())
                else:
                    self._in_executor(handle.cancel_goal_async, 10.0)
            result = self.result(handle, 120.0)
            reaction_ms = (time.monotonic() - t_fault) * 1e3
            if extra is not None:
                self.result(extra, 120.0)
        finally:
            stop_nan.set()
            if paused:
                self.set_driver_publishing(True)
        return {"fault": fault, "side": side, "status": status_of.get(result.error_code,
                                                                      str(result.error_code)),
                "phase": result.failed_phase, "reaction_ms": reaction_ms,
                "message": result.error_message[:200]}

    def run(self, runs: int, seed: int, stop_at: float) -> list[dict]:
        rng = np.random.default_rng(seed)
        for side in self.specs:  # warm-up (not counted): the node loads each arm's model
            try:
                self.one("nominal", side, rng)
            except TimeoutError:
                pass
        records = []
        for _ in range(runs):
            if time.monotonic() > stop_at:
                break
            fault = FAULTS[int(rng.integers(len(FAULTS)))]
            side = ("right", "left")[int(rng.integers(2))]
            try:
                records.append(self.one(fault, side, rng))
            except (TimeoutError, RuntimeError) as exc:  # the bench's own wait ran out
                records.append({"fault": fault, "side": side, "status": "BENCH_TIMEOUT",
                                "phase": "", "reaction_ms": float("nan"),
                                "message": str(exc)[:200]})
        self.go_home()
        return records

    def audit(self) -> dict:
        from unicontact_control.audit import audit_command

        with self.lock:
            commands = list(self.commands)
        unsafe, holds = [], 0
        for topic, msg in commands:
            times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
            positions = [list(p.positions) for p in msg.points]
            velocities = [list(p.velocities) for p in msg.points] \
                if all(len(p.velocities) for p in msg.points) else []
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            holds += len(times) == 1
            if len(times) > 1 and stamp == 0.0:
                unsafe.append({"topic": topic, "problems": ["motion without a start stamp"]})
                continue
            problems = audit_command(list(msg.joint_names), times, positions, velocities,
                                     stamp, self.states, self.limits)
            if problems:
                unsafe.append({"topic": topic, "stamp": stamp, "problems": problems})
        return {"commands": len(commands), "holds": holds, "unsafe": unsafe}

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
