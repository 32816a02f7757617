"""sim_arm_driver alone, as a separate process with the bringup params file.

Checks the joint-state output (every MOVO joint on /joint_states at the configured values,
the per-group topics of movo_facts.md §1.2, ~100 Hz), trajectory following within the
Kinova driver velocity limits typed in from movo_facts.md §2.1, replacement of the running
trajectory by a new one, and that malformed commands are ignored while the node lives on.
Event-driven (issue #23): waits are on predicates (messages arrived, the arm arrived, the
driver logged that it ignored a command) with generous timeouts; the rate is asserted
from the messages' stamps, not from how many arrived in a wall-clock second.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402
from unicontact_bringup.graph import NodeGraph, config_file  # noqa: E402

CONFIG = config_file("control.yaml")
SIM = yaml.safe_load(CONFIG.read_text())["/**/sim_arm_driver"]["ros__parameters"]
ARM = ["shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
       "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint"]
DRIVER_VEL = np.array([0.6109] * 4 + [0.7854] * 3)       # movo_facts.md §2.1 [rad/s]
FINGER_VEL = 0.6374
STATE_TOPICS = ["/joint_states", "/movo/right_arm/joint_states", "/movo/left_arm/joint_states",
                "/movo/right_gripper/joint_states", "/movo/left_gripper/joint_states",
                "/movo/head/joint_states", "/movo/linear_actuator/joint_states"]
RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


class Recorder:
    def __init__(self):
        self.node = rclpy.create_node("sim_driver_test")
        self.lock = threading.Lock()
        self.msgs = {t: [] for t in STATE_TOPICS}
        for t in STATE_TOPICS:
            self.node.create_subscription(JointState, t, lambda m, t=t: self._on(t, m), RELIABLE)
        self.pub = {s: self.node.create_publisher(
            JointTrajectory, f"/movo/{s}_arm_controller/joint_trajectory", RELIABLE)
            for s in ("right", "left")}
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on(self, topic, msg):
        with self.lock:
            self.msgs[topic].append((time.monotonic(), msg))

    def since(self, topic, t0):
        with self.lock:
            return [(t, m) for t, m in self.msgs[topic] if t >= t0]

    def count(self, topic):
        with self.lock:
            return len(self.msgs[topic])

    def after(self, topic, n0):
        with self.lock:
            return list(self.msgs[topic][n0:])

    def arm(self, side):
        with self.lock:
            return np.array(self.msgs[f"/movo/{side}_arm/joint_states"][-1][1].position)


WAIT = 30.0  # [s] generous bound on every wait


def until(predicate, timeout=WAIT, what="the condition"):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
        time.sleep(0.01)


def stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture(scope="module")
def driver_graph():
    return {}


@pytest.fixture
def graph_log(driver_graph):
    return lambda: driver_graph["graph"]["sim_arm_driver"].log_text()


@pytest.fixture(scope="module")
def rec(tmp_path_factory, driver_graph):
    with NodeGraph(log_dir=tmp_path_factory.mktemp("sim_driver")) as g:
        driver_graph["graph"] = g
        g.add("unicontact_control", "sim_arm_driver", params_files=[CONFIG])
        g.wait_for_topics(["/joint_states"], timeout=30.0)
        rclpy.init()
        r = Recorder()
        deadline = time.monotonic() + 10.0
        while not all(r.msgs.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(r.msgs.values()), {t: len(v) for t, v in r.msgs.items()}
        yield r
        g.check_alive()
        r.executor.shutdown(timeout_sec=5.0)
        r.thread.join(timeout=5.0)
        r.node.destroy_node()
        rclpy.try_shutdown()
        assert g.stop(timeout=10.0) == {"sim_arm_driver": 0}     # clean exit on SIGINT


def test_joint_states_carry_every_movo_joint_at_about_100_hz(rec):
    n0 = rec.count("/joint_states")
    until(lambda: rec.count("/joint_states") >= n0 + 100, what="100 joint states")
    msgs = rec.after("/joint_states", n0)
    periods = np.diff([stamp(m) for _, m in msgs])
    assert np.all(periods > 0)
    # 100 Hz by the stamps: a starved process publishes late ticks, most are on time
    assert 0.008 <= float(np.median(periods)) <= 0.0125, np.median(periods)
    state = dict(zip(msgs[-1][1].name, msgs[-1][1].position))
    for side in ("right", "left"):
        assert np.allclose([state[f"{side}_{n}"] for n in ARM],
                           SIM["initial_positions"][f"{side}_arm"], atol=1e-9)
        for i in (1, 2, 3):
            assert state[f"{side}_gripper_finger{i}_joint"] == SIM["initial_positions"][
                f"{side}_gripper"][i - 1]
    assert state["linear_joint"] == SIM["linear_joint"]
    assert state["mid_body_joint"] == 0.5 * SIM["linear_joint"]
    assert state["pan_joint"] == SIM["pan_joint"] and state["tilt_joint"] == SIM["tilt_joint"]
    assert len(state) == 2 * (7 + 3) + 4
    head = rec.after("/movo/head/joint_states", 0)[-1][1]
    assert list(head.name) == ["pan_joint", "tilt_joint"]
    arm = rec.after("/movo/right_arm/joint_states", 0)[-1][1]
    assert list(arm.name) == [f"right_{n}" for n in ARM]


def test_follows_a_trajectory_within_the_driver_velocity_limits_and_replaces_it(rec):
    q0 = rec.arm("right")
    target = q0 + np.array([0.5, -0.3, 0.2, 0.4, -0.6, 0.3, 0.5])   # asks for >= 1 rad/s
    rec.pub["right"].publish(JointTrajectory(
        joint_names=[f"right_{n}" for n in reversed(ARM)],       # any joint order
        points=[JointTrajectoryPoint(positions=list(target[::-1]),
                                     time_from_start=Duration(nanosec=400_000_000))]))
    n0 = rec.count("/movo/right_arm/joint_states")
    until(lambda: np.allclose(rec.arm("right"), target, atol=1e-6), what="the arm at the target")
    until(lambda: rec.count("/movo/right_arm/joint_states") >= n0 + 20, what="joint states")
    msgs = rec.after("/movo/right_arm/joint_states", n0)
    stamps = np.array([stamp(m) for _, m in msgs])
    q = np.array([m.position for _, m in msgs])
    v = np.abs(np.diff(q, axis=0)) / np.diff(stamps)[:, None]
    # Rate limited to the Kinova driver limits (stamp jitter: 10 % slack), and used them.
    assert np.all(v.max(axis=0) <= DRIVER_VEL * 1.1), v.max(axis=0)
    assert np.all(v.max(axis=0) >= DRIVER_VEL * 0.8), v.max(axis=0)
    assert np.allclose(q[-1], target, atol=1e-6)               # arrived, holding
    # A new trajectory replaces the current one mid-way: the arm ends at the new target.
    back = q0 + np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    rec.pub["right"].publish(JointTrajectory(
        joint_names=[f"right_{n}" for n in ARM],
        points=[JointTrajectoryPoint(positions=list(target + 0.5 * (back - target)),
                                     time_from_start=Duration(sec=3))]))
    until(lambda: np.abs(rec.arm("right") - target).max() > 0.01, what="the arm moving")
    rec.pub["right"].publish(JointTrajectory(
        joint_names=[f"right_{n}" for n in ARM],
        points=[JointTrajectoryPoint(positions=list(back), time_from_start=Duration(sec=1))]))
    until(lambda: np.allclose(rec.arm("right"), back, atol=1e-6), what="the arm at the new target")
    assert np.allclose(rec.arm("left"), SIM["initial_positions"]["left_arm"], atol=1e-9)


def test_malformed_commands_are_ignored(rec, graph_log):
    before = rec.arm("left")
    ignored = graph_log().count("ignored trajectory")
    bad = [JointTrajectory(joint_names=["left_elbow_joint"], points=[JointTrajectoryPoint(
               positions=[0.0], time_from_start=Duration(sec=1))]),             # wrong joints
           JointTrajectory(joint_names=[f"left_{n}" for n in ARM], points=[JointTrajectoryPoint(
               positions=[float("nan")] * 7, time_from_start=Duration(sec=1))]),  # NaN
           JointTrajectory(joint_names=[f"left_{n}" for n in ARM], points=[JointTrajectoryPoint(
               positions=[0.0] * 6, time_from_start=Duration(sec=1))])]          # short
    for msg in bad:
        rec.pub["left"].publish(msg)
    until(lambda: graph_log().count("ignored trajectory") >= ignored + len(bad),
          what="the driver logging the ignored commands")
    n0 = rec.count("/movo/left_arm/joint_states")
    until(lambda: rec.count("/movo/left_arm/joint_states") >= n0 + 20, what="joint states")
    for _, m in rec.after("/movo/left_arm/joint_states", n0):  # it publishes, unmoved
        assert np.allclose(m.position, before, atol=1e-12)
    # Beyond the URDF limits: the state is clamped at the limit (2.809 rad elbow).
    target = before.copy()
    target[3] = 3.5
    rec.pub["left"].publish(JointTrajectory(
        joint_names=[f"left_{n}" for n in ARM],
        points=[JointTrajectoryPoint(positions=list(target), time_from_start=Duration(sec=1))]))
    until(lambda: rec.arm("left")[3] == pytest.approx(2.809, abs=1e-6),
          what="the elbow at its limit")
    n0 = rec.count("/movo/left_arm/joint_states")
    until(lambda: rec.count("/movo/left_arm/joint_states") >= n0 + 20, what="joint states")
    assert max(m.position[3] for _, m in rec.after("/movo/left_arm/joint_states", n0)) <= 2.809 + 1e-9
