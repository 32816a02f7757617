"""joint_command_node + sim_arm_driver as separate processes (installed executables,
params from src/unicontact_bringup/config/control.yaml).

A contact set is made from MOVO's fingertip pads near the driver's start pose (forward
kinematics, forces along the inward normals) and executed on both arms at once. The four
trajectory topics are recorded and checked against the MOVO URDF read here with
xml.etree (position limits minus the configured margins, velocities by finite differences
of the points), the final state against the last commanded point, the squeeze offset
against J^T f / K with finite-difference Jacobians. Stop, cancel, pre-empt, stale state,
tracking error, out-of-limit, moving-arm start and bad inputs give their error codes and
the node keeps answering; bad params files make the nodes exit non-zero at start-up.
Every wait is on an event with a generous timeout (issue #23): the arm moving or at rest
is judged over a number of /joint_states messages, not over wall-clock windows; "nothing
was published" is proved by order: /unicontact/stop then publishes a hold on every command
topic, and the node publishes in order on each, so the first message after a refusal
must be that hold.
Scene (issue #23): with a table top or clutter where the approach starts (placed by
forward kinematics of the fingertips), the goal is refused with SCENE_COLLISION and
nothing is published; with the table far below, it executes.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Point, Vector3  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402
from helpers.ros_graph import check_node_names  # noqa: E402
from unicontact_bringup.graph import NodeGraph, config_file  # noqa: E402
from unicontact_msgs.action import ExecuteContacts  # noqa: E402
from unicontact_msgs.msg import Contact, ErrorCode  # noqa: E402

from unicontact_planner.robots import load_robot  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
URDF = REPO / "src/unicontact_planner/unicontact_planner/robots/data/movo.urdf"
CONFIG = config_file("control.yaml")
CFG = yaml.safe_load(CONFIG.read_text())
JCN, SIM = (CFG[f"/**/{name}"]["ros__parameters"] for name in ("joint_command_node",
                                                               "sim_arm_driver"))
ARM = ["shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
       "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint"]
FINGERS = ["gripper_finger1_joint", "gripper_finger2_joint", "gripper_finger3_joint"]
TOPICS = [f"/movo/{s}_{k}_controller/joint_trajectory" for s in ("right", "left")
          for k in ("arm", "gripper")]
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
WAIT = 30.0   # [s] generous bound on every wait on the nodes
DELTA = np.array([-0.2, 0.15, 0.1, 0.25, -0.2, 0.2, 0.1])   # contact pose - start pose [rad]
FINGER = 0.5
FORCE = 2.0   # [N] per contact, along the inward normal
OWN = "published_by_the_test"   # header.frame_id of trajectories the test sends itself


def own_trajectory(joints, positions, duration: Duration) -> JointTrajectory:
    msg = JointTrajectory(joint_names=list(joints), points=[JointTrajectoryPoint(
        positions=[float(x) for x in positions], time_from_start=duration)])
    msg.header.frame_id = OWN
    return msg


def urdf_limits():
    """{joint: (lower, upper, velocity)} straight from the URDF text."""
    out = {}
    for j in ET.parse(URDF).getroot().iter("joint"):
        lim = j.find("limit")
        if lim is not None and j.get("type") in ("revolute", "prismatic"):
            out[j.get("name")] = (float(lim.get("lower")), float(lim.get("upper")),
                                  float(lim.get("velocity")))
    return out


LIMITS = urdf_limits()


def names(side):
    return [f"{side}_{n}" for n in ARM], [f"{side}_{n}" for n in FINGERS]


def contact_set(side, delta=DELTA, finger=FINGER, force=FORCE):
    """ContactSet msg: fingertip pads of `side` at start + delta, forces into the object."""
    from unicontact_msgs.msg import ContactSet

    robot = load_robot(f"movo_{side}")
    arm_names, finger_names = names(side)
    q_arm = np.array(SIM["initial_positions"][f"{side}_arm"]) + delta
    q = robot.configuration_from(dict(zip(arm_names + finger_names[:1], list(q_arm) + [finger])))
    msg = ContactSet(robot=f"movo_{side}")
    msg.header.frame_id = "base_link"
    msg.base_pose.orientation.w = 1.0
    joints = robot.joint_positions(q)
    msg.joint_state.name, msg.joint_state.position = list(joints), list(joints.values())
    for link in robot.contact_frames:
        surf = robot.contact_surfaces[link]
        lp, n_local = surf.points[surf.tip_index], surf.normals[surf.tip_index]
        place = robot.frame_placement(q, link)
        p, n = place.act(lp), place.rotation @ n_local
        msg.contacts.append(Contact(position=Point(x=p[0], y=p[1], z=p[2]),
                                    normal=Vector3(x=n[0], y=n[1], z=n[2]),
                                    force=Vector3(x=force * n[0], y=force * n[1], z=force * n[2]),
                                    link=link, link_point=Point(x=lp[0], y=lp[1], z=lp[2])))
    return msg, robot, q


class Client:
    """Test-side node spun in a background thread: recorder, action and service clients."""

    def __init__(self):
        self.node = rclpy.create_node("joint_command_test_client")
        self.lock = threading.Lock()
        self.state, self.state_t, self.traj, self.diag = {}, 0.0, {t: [] for t in TOPICS}, []
        self.history = collections.deque(maxlen=3000)     # 30 s of /joint_states
        self.state_seq = 0                                 # /joint_states received
        self.diag_seq = 0
        self.node.create_subscription(JointState, "/joint_states", self._on_state, RELIABLE)
        for topic in TOPICS:
            self.node.create_subscription(JointTrajectory, topic,
                                          lambda m, t=topic: self._on_traj(t, m), RELIABLE)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      self._on_diag, 10)
        self.pub = {t: self.node.create_publisher(JointTrajectory, t, RELIABLE) for t in TOPICS}
        self.action = ActionClient(self.node, ExecuteContacts, "/unicontact/execute_contacts")
        self.stop = self.node.create_client(Trigger, "/unicontact/stop")
        self.publishing = self.node.create_client(SetBool, "/sim_arm_driver/set_publishing")
        self.params = self.node.create_client(SetParameters, "/sim_arm_driver/set_parameters")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_diag(self, msg):
        with self.lock:
            self.diag.append(msg)
            self.diag_seq += 1

    def _on_state(self, msg):
        with self.lock:
            self.state = dict(zip(msg.name, msg.position))
            self.state_t = time.monotonic()
            self.state_seq += 1
            self.history.append((self.state_seq, self.state))

    def until(self, predicate, timeout=WAIT, what="the condition"):
        """Wait (polling) until predicate() holds; fail after `timeout` [s]."""
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f"{what}: not within {timeout} s"
            time.sleep(0.01)

    def arm_stale_reported(self, since_seq: int) -> bool:
        """A joint_command_node /diagnostics newer than since_seq reports a stale arm."""
        with self.lock:
            newer = list(self.diag)[-(self.diag_seq - since_seq):] if self.diag_seq > since_seq else []
        return any(s.level != DiagnosticStatus.OK for d in newer for s in d.status
                   if s.name.startswith("joint_command_node"))

    def command_node_has_state(self) -> bool:
        """The newest joint_command_node /diagnostics has every arm at level OK."""
        with self.lock:
            newest = next((d for d in reversed(self.diag) if any(
                s.name.startswith("joint_command_node") for s in d.status)), None)
        return newest is not None and all(s.level == DiagnosticStatus.OK
                                          for s in newest.status
                                          if s.name.startswith("joint_command_node"))

    def _on_traj(self, topic, msg):
        if msg.header.frame_id == OWN:   # what this test commands the driver directly
            return
        with self.lock:
            self.traj[topic].append((time.monotonic(), msg))

    def q(self, side):
        arm, fingers = names(side)
        with self.lock:
            return np.array([self.state[n] for n in arm + fingers])

    def count(self):
        with self.lock:
            return {t: len(v) for t, v in self.traj.items()}

    def wait(self, future, timeout):
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, f"no answer within {timeout} s"
            time.sleep(0.01)
        return future.result()

    def in_executor(self, fn, timeout=10.0):
        """Run `fn` in the spinning thread and wait for the future it returns. rclpy's
        ActionClient.*_async register their future after sending the request, so the
        answer can be dropped when another thread spins (ros2/rclpy#1123; the fix, #1517,
        is not in this rclpy): calling them from the executor thread avoids the race."""
        task = self.executor.create_task(fn)
        return self.wait(self.wait(task, timeout), timeout)

    def send(self, contacts, side, speed=1.0, hold=0.3, feedback=None):
        goal = ExecuteContacts.Goal(contacts=contacts, arm=side, speed_scale=speed,
                                    hold_time_sec=hold)
        callback = (lambda m: feedback.append(m.feedback)) if feedback is not None else None
        handle = self.in_executor(lambda: self.action.send_goal_async(
            goal, feedback_callback=callback))
        assert handle.accepted
        return handle

    def result(self, handle, timeout=30.0):
        return self.in_executor(handle.get_result_async, timeout).result

    def cancel(self, handle):
        return self.in_executor(handle.cancel_goal_async, 5.0)

    def call(self, client, request, timeout=5.0):
        assert client.wait_for_service(timeout_sec=timeout)
        return self.wait(client.call_async(request), timeout)

    def set_velocity_scale(self, value):
        p = Parameter(name="velocity_scale", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        assert self.call(self.params, SetParameters.Request(parameters=[p])).results[0].successful

    def settled(self, side, messages=20):
        """Largest motion [rad] of `side` over the next `messages` /joint_states."""
        arm, fingers = names(side)
        with self.lock:
            seq0 = self.state_seq
        self.until(lambda: self.state_seq >= seq0 + messages, WAIT, "joint states")
        with self.lock:
            q = np.array([[h[n] for n in arm + fingers] for k, h in self.history if k > seq0])
        return float(np.abs(q - q[0]).max())

    def moved_from(self, side, q0, by):
        return float(np.abs(self.q(side) - q0).max()) > by

    def wait_at_rest(self, side, tol=1e-3):
        self.until(lambda: self.settled(side) < tol, WAIT, f"the {side} arm at rest")

    def wait_for_new(self, before, n=1):
        """Until every command topic has `n` messages more than `before`."""
        self.until(lambda: all(c >= before[t] + n for t, c in self.count().items()),
                   WAIT, "command messages")


TEST_STATE_TIMEOUT = 1.5  # [s]
TEST_SCENE_MAX_AGE = 6.0  # [s] (shipped 60 s): test_a_stale_scene_refuses_goals waits it out


def test_shipped_state_timeout_is_the_specified_one():
    assert JCN["joint_state_max_age_s"] == 0.5   # issue 9: stale /joint_states > 0.5 s


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    with NodeGraph(log_dir=tmp_path_factory.mktemp("control_graph")) as g:
        # The shipped watchdog (0.5 s, test_shipped_state_timeout_is_the_specified_one)
        # can trip when a 2-core CI machine starves the sim driver; here it is 1.5 s.
        override = tmp_path_factory.mktemp("control_params") / "override.yaml"
        override.write_text(yaml.safe_dump({"/**/joint_command_node": {"ros__parameters": {
            "joint_state_max_age_s": TEST_STATE_TIMEOUT,
            "scene_max_age_s": TEST_SCENE_MAX_AGE}}}))
        g.add("unicontact_control", "sim_arm_driver", params_files=[CONFIG])
        g.add("unicontact_control", "joint_command_node", params_files=[CONFIG, override])
        g.wait_for_services(["/unicontact/stop", "/sim_arm_driver/set_publishing",
                             "/unicontact/execute_contacts/_action/send_goal"], timeout=30.0)
        yield g
        g.check_alive()                      # nothing died during the tests
        codes = g.stop(timeout=10.0)
        assert codes == {"sim_arm_driver": 0, "joint_command_node": 0}, codes  # clean SIGINT


def test_names_in_the_root_namespace_are_those_of_interfaces_md(graph):
    for node in ("joint_command_node", "sim_arm_driver"):
        check_node_names(graph, node)


@pytest.fixture(scope="module")
def client(graph):
    rclpy.init()
    c = Client()
    assert c.action.wait_for_server(timeout_sec=20.0)
    deadline = time.monotonic() + 10.0
    while not c.state and time.monotonic() < deadline:
        time.sleep(0.05)
    assert c.state, "no /joint_states from sim_arm_driver"
    # The test client seeing /joint_states does not mean joint_command_node does (DDS
    # matches each reader separately; seen once: the first goal refused with "no
    # /joint_states received yet"). Its /diagnostics says when both arms have a state.
    deadline = time.monotonic() + 15.0
    while not c.command_node_has_state() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert c.command_node_has_state(), "joint_command_node reports no fresh /joint_states"
    yield c
    c.executor.shutdown(timeout_sec=5.0)
    c.thread.join(timeout=5.0)
    c.node.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture(scope="module")
def sets():
    """Contact sets built once, before any timing-sensitive step (building one loads the
    robot model: seconds on a loaded machine)."""
    return {"right": contact_set("right"), "left": contact_set("left"),
            "right_half": contact_set("right", delta=DELTA * 0.5)}


@pytest.fixture(autouse=True)
def home(request):
    """Every test starts with both arms resting at the driver's initial pose (commanded
    straight to the sim driver), so no test depends on where the previous one ended."""
    if "client" not in request.fixturenames:
        yield
        return
    c = request.getfixturevalue("client")
    for side in ("right", "left"):
        arm, fingers = names(side)
        for topic, joints, key in ((f"/movo/{side}_arm_controller/joint_trajectory", arm, "arm"),
                                   (f"/movo/{side}_gripper_controller/joint_trajectory",
                                    fingers, "gripper")):
            c.pub[topic].publish(own_trajectory(joints, SIM["initial_positions"][f"{side}_{key}"],
                                                Duration(nanosec=100_000_000)))
    home_q = {s: np.array(SIM["initial_positions"][f"{s}_arm"] +
                          SIM["initial_positions"][f"{s}_gripper"]) for s in ("right", "left")}
    deadline = time.monotonic() + 15.0
    while any(np.abs(c.q(s) - home_q[s]).max() > 1e-6 for s in home_q):
        assert time.monotonic() < deadline, "arms did not return home"
        time.sleep(0.05)
    yield


def _fd_jacobian(robot, q, link, lp, eps=1e-6):
    fid = robot.frame_id(link)
    cols = []
    for i in range(robot.model.nv):
        dq = np.zeros(robot.model.nv)
        dq[i] = eps
        cols.append((robot.point_positions(robot.integrate(q, dq), [fid], [lp])[0] -
                     robot.point_positions(robot.integrate(q, -dq), [fid], [lp])[0]) / (2 * eps))
    return np.array(cols).T


def check_commanded(msg, margin_arm, margin_finger):
    """Every point inside URDF limits minus margin (a start already inside the margin band,
    e.g. fingers fully open at 0 rad, may only move out of it); FD and reported velocities
    within the URDF velocity limits. Returns the max velocity / limit ratio."""
    lo = np.array([LIMITS[n][0] for n in msg.joint_names])
    hi = np.array([LIMITS[n][1] if n in LIMITS else 0 for n in msg.joint_names])
    vel = np.array([LIMITS[n][2] for n in msg.joint_names])
    margin = np.array([margin_finger if "finger" in n else margin_arm for n in msg.joint_names])
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    q = np.array([p.positions for p in msg.points])
    v = np.array([p.velocities for p in msg.points])
    lo, hi = np.minimum(lo + margin, q[0]), np.maximum(hi - margin, q[0])
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    fd = np.abs(np.diff(q, axis=0) / np.diff(t)[:, None])
    assert np.all(fd <= vel * (1 + 1e-6)) and np.all(np.abs(v) <= vel * (1 + 1e-6))
    return float(max((fd / vel).max(), (np.abs(v) / vel).max()))


def test_execute_on_both_arms_stays_in_limits_and_reaches_the_plan(client, graph, sets):
    before = client.count()
    start = {s: client.q(s) for s in ("right", "left")}
    feedback = {s: [] for s in ("right", "left")}
    t_start = time.monotonic()
    with client.lock:
        client.history.clear()
    handles = {s: client.send(sets[s][0], s, speed=1.0, hold=0.3, feedback=feedback[s])
               for s in ("right", "left")}
    results = {s: client.result(h, 40.0) for s, h in handles.items()}
    elapsed = time.monotonic() - t_start
    for side, res in results.items():
        assert res.error_code == ErrorCode.SUCCESS, res.error_message
        assert 0.0 < res.max_tracking_error < JCN["arm_path_tolerance"]
    client.wait_for_new(before)   # published before the results; delivery may lag them
    ratios, driver_ratios, final_errors = [], [], []
    with client.lock:
        new = {t: client.traj[t][before[t]:] for t in TOPICS}
    for side in ("right", "left"):
        arm_t, grip_t = (f"/movo/{side}_arm_controller/joint_trajectory",
                         f"/movo/{side}_gripper_controller/joint_trajectory")
        assert len(new[arm_t]) == 1 and len(new[grip_t]) == 1   # one trajectory each
        arm_msg, grip_msg = new[arm_t][0][1], new[grip_t][0][1]
        margins = JCN["arm_limit_margin"], JCN["gripper_limit_margin"]
        ratios += [check_commanded(arm_msg, *margins), check_commanded(grip_msg, *margins)]
        first = np.array(list(arm_msg.points[0].positions) + list(grip_msg.points[0].positions))
        assert np.abs(first - start[side]).max() <= JCN["start_tolerance"]
        last = np.array(list(arm_msg.points[-1].positions) + list(grip_msg.points[-1].positions))
        final = client.q(side)
        final_errors.append(float(np.abs(final - last).max()))
        assert final_errors[-1] <= JCN["goal_tolerance"]
        driver = np.array([0.6109] * 4 + [0.7854] * 3 + [0.6374] * 3)   # movo_facts §2
        v = np.abs(np.hstack([[p.velocities for p in arm_msg.points],
                              [p.velocities for p in grip_msg.points]]))
        driver_ratios.append(float((v / driver).max()))
        assert driver_ratios[-1] <= 1.0 + 1e-6
        # The squeeze point (where the arm rests before the hold) = contact + K^-1 J^T f.
        _, robot, q_c = sets[side]
        k = np.array([JCN["arm_stiffness"]] * 7 + [JCN["finger_stiffness"]])
        tau = sum(_fd_jacobian(robot, q_c, c.link, np.array([c.link_point.x, c.link_point.y,
                                                              c.link_point.z])).T @
                  np.array([c.force.x, c.force.y, c.force.z]) for c in sets[side][0].contacts)
        q_squeeze = np.concatenate([q_c[:7], [q_c[7]] * 3]) + np.concatenate(
            [tau[:7] / k[:7], [tau[7] / k[7]] * 3])
        commanded = np.hstack([[p.positions for p in arm_msg.points],
                               [p.positions for p in grip_msg.points]])
        assert np.abs(commanded - q_squeeze).max(axis=1).min() < 1e-6
        q_contact = np.concatenate([q_c[:7], [q_c[7]] * 3])
        assert np.abs(commanded - q_contact).max(axis=1).min() < 1e-6
        # ... and the measured arm went through both (the sim has no object to stop it).
        arm_names, finger_names = names(side)
        with client.lock:
            measured = np.array([[h[n] for n in arm_names + finger_names]
                                 for _, h in client.history])
        for target in (q_contact, q_squeeze):
            assert np.abs(measured - target).max(axis=1).min() < JCN["goal_tolerance"]
        phases = [f.phase for f in feedback[side]]
        seen = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p]
        assert seen == ["approach", "contact", "squeeze", "hold", "retreat"], seen
        # The retreat backed the contacts out of the object (FK at the final state).
        fids = [robot.frame_id(c.link) for c in sets[side][0].contacts]
        lps = np.array([[c.link_point.x, c.link_point.y, c.link_point.z]
                        for c in sets[side][0].contacts])
        q_final = robot.configuration_from(dict(zip(robot.joint_names[:8], final[:8])))
        moved = robot.point_positions(q_final, fids, lps) - robot.point_positions(q_c, fids, lps)
        normals = np.array([[c.normal.x, c.normal.y, c.normal.z] for c in sets[side][0].contacts])
        assert np.all(np.einsum("ij,ij->i", moved, -normals) > 0.3 * JCN["retreat_distance"])
    print(f"\nmax commanded velocity / URDF limit {max(ratios):.3f}, / driver limit "
          f"{max(driver_ratios):.3f}; max tracking error during the run "
          f"{[round(float(r.max_tracking_error), 4) for r in results.values()]} rad; final "
          f"error {[round(e, 5) for e in final_errors]} rad; execution {elapsed:.1f} s")
    assert max(ratios) > 0.5   # the planner did use the speed it was given


def assert_nothing_published_since(client, before):
    """/unicontact/stop publishes a hold (one point) on every command topic; the node
    publishes in order on each topic, so any trajectory sent since `before` comes first."""
    assert client.call(client.stop, Trigger.Request()).success
    client.wait_for_new(before)
    with client.lock:
        first = {t: client.traj[t][before[t]][1] for t in TOPICS}
    assert all(len(m.points) == 1 for m in first.values()), \
        "a refused goal published a trajectory"


def _refused(client, contacts, side, code, **kw):
    before = client.count()
    res = client.result(client.send(contacts, side, **kw), 15.0)
    assert res.error_code == code, res.error_message
    assert res.failed_phase == "validate" and res.error_message
    assert_nothing_published_since(client, before)
    return res


def test_out_of_limit_goal_is_refused(client):
    upper_elbow = LIMITS["right_elbow_joint"][1]
    start = np.array(SIM["initial_positions"]["right_arm"])
    delta = DELTA.copy()
    delta[3] = upper_elbow - 0.5 * JCN["arm_limit_margin"] - start[3]   # inside the margin
    msg, _, _ = contact_set("right", delta=delta)
    res = _refused(client, msg, "right", ErrorCode.LIMIT_VIOLATION)
    assert "right_elbow_joint" in res.error_message


def test_nan_and_malformed_goals_are_refused(client):
    msg, _, _ = contact_set("right")
    bad = msg.joint_state.position
    bad[3] = math.nan
    _refused(client, msg, "right", ErrorCode.INVALID_INPUT)
    msg, _, _ = contact_set("right")
    msg.contacts[1].normal.y = math.nan
    _refused(client, msg, "right", ErrorCode.INVALID_INPUT)
    msg, _, _ = contact_set("right")
    _refused(client, msg, "right", ErrorCode.INVALID_INPUT, speed=math.nan)
    _refused(client, msg, "middle", ErrorCode.INVALID_INPUT)
    _refused(client, msg, "left", ErrorCode.INVALID_INPUT)           # right set, left arm
    msg.joint_state.name[0] = "no_such_joint"
    _refused(client, msg, "right", ErrorCode.INVALID_INPUT)


def test_moving_arm_start_is_refused(client, sets):
    arm_t = "/movo/right_arm_controller/joint_trajectory"
    q0 = client.q("right")
    goal = q0[:7] + np.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0, 0.0])     # 0.4 rad/s for 3 s
    client.pub[arm_t].publish(own_trajectory(names("right")[0], goal, Duration(sec=3)))
    client.until(lambda: client.moved_from("right", q0, 2 * JCN["start_tolerance"]),
                 what="the arm moving")
    res = _refused(client, sets["right"][0], "right", ErrorCode.START_STATE_MISMATCH)
    assert "moving" in res.error_message


def test_stale_joint_states_are_refused(client, graph, sets):
    with client.lock:
        seq = client.diag_seq
    assert client.call(client.publishing, SetBool.Request(data=False)).success
    try:   # until the node itself reports the state stale on /diagnostics
        client.until(lambda: client.arm_stale_reported(seq), what="a stale report")
        _refused(client, sets["left"][0], "left", ErrorCode.ROBOT_STATE_STALE)
        with client.lock:
            ages = [float(kv.value) for d in list(client.diag)[-2:] for s in d.status
                    for kv in s.values if kv.key == "state_age_s" and kv.value != "none"]
        assert ages and max(ages) > TEST_STATE_TIMEOUT, ages
    finally:
        assert client.call(client.publishing, SetBool.Request(data=True)).success
    client.until(client.command_node_has_state, what="fresh state again")


def _executing(client, side, feedback, q0):
    """Until the goal reports execution and the arm has moved."""
    client.until(lambda: bool(feedback) and client.moved_from(side, q0, 1e-3),
                 what=f"the {side} goal executing")


def test_state_going_stale_during_execution_aborts(client, sets):
    feedback, q0 = [], client.q("left")
    handle = client.send(sets["left"][0], "left", speed=0.5, feedback=feedback)
    _executing(client, "left", feedback, q0)
    assert client.call(client.publishing, SetBool.Request(data=False)).success
    try:
        res = client.result(handle, 10.0)
    finally:
        assert client.call(client.publishing, SetBool.Request(data=True)).success
    assert res.error_code == ErrorCode.ROBOT_STATE_STALE, res.error_message
    client.wait_at_rest("left")       # held


def test_stop_halts_both_arms(client, sets):
    before = client.count()
    feedback = {s: [] for s in ("right", "left")}
    q0 = {s: client.q(s) for s in feedback}
    handles = {s: client.send(sets[s][0], s, speed=0.5, feedback=feedback[s])
               for s in ("right", "left")}
    for s in handles:
        _executing(client, s, feedback[s], q0[s])   # moving
    response = client.call(client.stop, Trigger.Request())
    assert response.success, response.message
    for h in handles.values():
        res = client.result(h, 5.0)
        assert res.error_code == ErrorCode.STOPPED, res.error_message
    client.wait_at_rest("right")
    client.wait_at_rest("left")
    client.wait_for_new(before, 2)   # trajectory + hold on each


def test_cancel_holds_the_arm(client, sets):
    feedback, q0 = [], client.q("right")
    handle = client.send(sets["right"][0], "right", speed=0.5, feedback=feedback)
    _executing(client, "right", feedback, q0)
    client.cancel(handle)
    res = client.result(handle, 5.0)
    assert res.error_code == ErrorCode.CANCELED, res.error_message
    client.wait_at_rest("right")


def test_new_goal_preempts_the_old_one(client, sets):
    feedback, q0 = [], client.q("right")
    first = client.send(sets["right"][0], "right", speed=0.5, feedback=feedback)
    _executing(client, "right", feedback, q0)
    second = client.send(sets["right_half"][0], "right", speed=1.0, hold=0.1)
    res1 = client.result(first, 5.0)
    assert res1.error_code == ErrorCode.PREEMPTED, res1.error_message
    res2 = client.result(second, 30.0)
    assert res2.error_code == ErrorCode.SUCCESS, res2.error_message


def test_arm_that_cannot_follow_aborts_with_tracking_error(client, sets):
    client.set_velocity_scale(0.2)
    try:
        handle = client.send(sets["left"][0], "left", speed=1.0)
        res = client.result(handle, 20.0)
    finally:
        client.set_velocity_scale(1.0)
    assert res.error_code == ErrorCode.TRACKING_ERROR, res.error_message
    assert res.max_tracking_error > JCN["arm_path_tolerance"]
    assert res.failed_phase in ("approach", "contact", "squeeze", "hold", "retreat")
    client.wait_at_rest("left")


BAD_PARAMS = [
    ("joint_command_node", {"joint_state_max_age_s": -1.0}),
    ("joint_command_node", {"arm_path_tolerance": 0.0}),     # 0 would mean "unchecked"
    ("sim_arm_driver", {"initial_positions.right_arm": [0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0]}),
    ("sim_arm_driver", {"rate_hz": "fast"}),
]


def test_bad_params_files_fail_at_start_up(graph, tmp_path):
    """All bad files at once (start-up dominates), each node on a domain of its own."""
    base = int(os.environ["ROS_DOMAIN_ID"])
    with contextlib.ExitStack() as stack:
        procs = []
        for i, (node, override) in enumerate(BAD_PARAMS):
            g = stack.enter_context(NodeGraph(log_dir=tmp_path / str(i)))
            params = yaml.safe_load(CONFIG.read_text())
            section = params[f"/**/{node}"]["ros__parameters"]
            for key, value in override.items():
                head, _, tail = key.partition(".")
                if tail:
                    section[head][tail] = value
                else:
                    section[key] = value
            bad = tmp_path / f"bad_{i}.yaml"
            bad.write_text(yaml.safe_dump(params))
            procs.append(g.add("unicontact_control", node, params_files=[bad],
                               env={"ROS_DOMAIN_ID": str((base + 1 + i) % 100)}))
        for (node, override), proc in zip(BAD_PARAMS, procs):
            code = proc.wait(timeout=30.0)
            assert code != 0, (override, proc.log_text())
            assert "param" in proc.log_text().lower() and list(override)[0].split(".")[0] in \
                proc.log_text(), proc.log_text()


def _scene_msg(plane=None, outline=(), clutter=None):
    from unicontact_msgs.msg import SegmentedObject

    from unicontact_perception.cloud_io import xyz_to_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2

    msg = SegmentedObject()
    msg.header.frame_id = "base_link"
    msg.header.stamp = rclpy.clock.Clock().now().to_msg()
    if plane is not None:
        msg.support_plane = [float(v) for v in plane]
    msg.support_outline = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in outline]
    if clutter is not None:
        fill_point_cloud2(msg.obstacles, xyz_to_cloud(np.asarray(clutter, np.float32),
                                                      frame_id="base_link"))
    return msg


def _scene_value(client, key: str) -> str | None:
    """The newest value of `key` in joint_command_node's /diagnostics, None before one."""
    with client.lock:
        for d in reversed(client.diag):
            for status in d.status:
                if status.name.startswith("joint_command_node"):
                    values = {kv.key: kv.value for kv in status.values}
                    if key in values:
                        return values[key]
    return None


def _scene_seq(client) -> int:
    value = _scene_value(client, "scene_seq")
    return -1 if value is None else int(value)


def _publish_scene(client, publisher, msg):
    before = _scene_seq(client)
    publisher.publish(msg)
    deadline = time.monotonic() + 20.0
    while _scene_seq(client) <= before:   # the node has taken it (its /diagnostics say so)
        assert time.monotonic() < deadline, "joint_command_node did not report the scene"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def scene_publisher(client):
    """The latched scene topic, as the segmentation node offers it. Not destroyed here:
    destroying it under the client's spinning executor races in rclpy; the client's
    node takes it down after its executor has stopped."""
    from rclpy.qos import DurabilityPolicy
    from unicontact_msgs.msg import SegmentedObject

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return client.node.create_publisher(SegmentedObject, "/unicontact/object", latched)


def test_motions_through_the_scene_are_refused(client, sets, scene_publisher):
    publisher = scene_publisher
    msg, robot, _ = sets["right"]
    arm, fingers = names("right")
    home = robot.configuration_from(dict(zip(arm + fingers[:1], client.q("right")[:8])))
    tips = np.array([robot.frame_placement(home, link).translation
                     for link in robot.contact_frames])
    square = lambda z, c=tips.mean(axis=0)[:2], r=0.4: [  # noqa: E731
        (c[0] - r, c[1] - r, z), (c[0] + r, c[1] - r, z), (c[0] + r, c[1] + r, z),
        (c[0] - r, c[1] + r, z)]
    try:
        z = tips[:, 2].max() + 0.01  # the fingertips start 1 cm under the table top
        _publish_scene(client, publisher, _scene_msg([0, 0, 1, -z], square(z)))
        res = _refused(client, msg, "right", ErrorCode.SCENE_COLLISION)
        assert "approach" in res.error_message and "support" in res.error_message
        clutter = tips[0] + np.random.default_rng(0).normal(scale=0.005, size=(50, 3))
        _publish_scene(client, publisher, _scene_msg(clutter=clutter))
        res = _refused(client, msg, "right", ErrorCode.SCENE_COLLISION)
        assert "clutter" in res.error_message
        low = 0.1  # a table far below the arm: nothing in the way
        _publish_scene(client, publisher, _scene_msg([0, 0, 1, -low], square(low, r=1.0)))
        result = client.result(client.send(msg, "right", speed=1.0, hold=0.1), 40.0)
        assert result.error_code == ErrorCode.SUCCESS, result.error_message
    finally:
        _publish_scene(client, publisher, _scene_msg())  # no scene for what follows


def _scene_age(client) -> float:
    value = _scene_value(client, "scene_age_s")
    return -1.0 if value in (None, "none") else float(value)


def test_a_stale_scene_refuses_goals(client, sets, scene_publisher):
    """Once a scene was received, a goal is never run unchecked because it aged: SENSOR_STALE,
    nothing published (the goal itself is clear of that scene: a table far below)."""
    msg, _, _ = sets["right"]
    low, r = 0.1, 1.0
    _publish_scene(client, scene_publisher, _scene_msg(
        [0, 0, 1, -low], [(-r, -r, low), (r, -r, low), (r, r, low), (-r, r, low)]))
    deadline = time.monotonic() + 3 * TEST_SCENE_MAX_AGE
    while _scene_age(client) <= TEST_SCENE_MAX_AGE + 0.5:  # the node says it aged
        assert time.monotonic() < deadline, "joint_command_node did not age the scene"
        time.sleep(0.1)
    res = _refused(client, msg, "right", ErrorCode.SENSOR_STALE)
    assert "scene" in res.error_message and "old" in res.error_message
