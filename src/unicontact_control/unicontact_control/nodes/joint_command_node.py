"""joint_command_node: executes a ContactSet on one MOVO arm, safely.

Action `/unicontact/execute_contacts` (unicontact_msgs/action/ExecuteContacts): phases
approach -> contact -> squeeze -> hold -> retreat (targets: `unicontact_control.plan`),
time-parameterised within the MOVO velocity/acceleration limits times `speed_scale`
(`unicontact_control.trajectory`), published as one JointTrajectory per controller
(`/movo/<side>_arm_controller/joint_trajectory`, `/movo/<side>_gripper_controller/...`,
reliable QoS), then monitored against `/joint_states` until the retreat is reached.
Every name is relative (the ones here are those in the root namespace, interfaces.md §3;
under `-r __ns:=/robot2` they are /robot2/...), but /diagnostics.

What "start state" means here (the decision of issue #9): the ContactSet's `joint_state`
is the *target* (contact configuration), not a start. Every trajectory is built from the
measured state, so its first point always equals a measurement; what can go wrong is that
the arm moves between that measurement and the command (another controller, a pre-empted
goal still decelerating, someone pushing the arm). The node therefore (1) waits up to
`start_settle_timeout_s` for the arm to be at rest: two measurements
`start_check_window_s` apart within `start_tolerance` (0.01 rad); (2) plans from that
measurement; (3) just before publishing compares the newest measurement with the plan's
first point and refuses with START_STATE_MISMATCH if any joint is off by > 0.01 rad. No
message field is added.

Goal fields: `speed_scale` in (0, 1] scales the velocity limits (accelerations by its
square); 0 means `default_speed_scale`. `hold_time_sec` 0 means `default_hold_time_s`.

Refusals (result error code, nothing published): unknown arm, unknown/missing joints,
NaN/inf anywhere, bad speed_scale/hold_time -> INVALID_INPUT; a phase target or any
sampled trajectory point outside URDF limits minus margin -> LIMIT_VIOLATION (a start
already inside the margin band, e.g. fingers fully open at 0 rad, may move out of the
band, never deeper into it); `/joint_states` older than
`joint_state_max_age_s` (by receipt time) -> ROBOT_STATE_STALE; moving arm -> START_STATE_
MISMATCH. During execution: tracking error above the explicit tolerances (widened by the
squeeze offset in squeeze/hold/retreat, which a gripper stalled on the object keeps) ->
TRACKING_ERROR; stale state -> ROBOT_STATE_STALE; `/unicontact/stop` -> STOPPED; a new
goal for the same arm -> PREEMPTED; cancel -> CANCELED. Every abort commands a hold at the
measured position (at the current set point when the state is stale). Refusals report
failed_phase "validate"; other failures the phase they happened in.

Scene (issue #23): the newest SegmentedObject on `scene_topic` (default
/unicontact/object, reliable transient-local: the segmentation node's latched output)
carries the support plane, its outline and the clutter around the object, in base_link.
When one younger than `scene_max_age_s` (by arrival) is known, the planned approach
and retreat are checked against it (unicontact_control.scene_check, coal). When the
straight approach from the measured state passes through the scene, the arm goes there
through a collision-free transit instead (unicontact_control.transit: OMPL RRT-Connect
within transit_max_checks state checks, states transit_clearance clearer), checked the
same way;
a goal whose approach or retreat still passes within `scene_clearance` of the table or
clutter (or whose start is inside it) is refused with SCENE_COLLISION, nothing
published. Without a scene the motion is not checked, unless `require_scene` (then
SENSOR_STALE). A scene older than `scene_max_age_s` is SENSOR_STALE whatever
`require_scene` says: once the table was seen, a plan never runs unchecked because that
view aged. /diagnostics reports the scene.
"""

from __future__ import annotations

import sys
import threading

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from unicontact_control.arms import SIDES, arm_spec
from unicontact_control.scene_check import PathChecker, SceneCheckConfig, scene_from_msg
from unicontact_msgs.action import ExecuteContacts
from unicontact_msgs.msg import SegmentedObject
from unicontact_perception.errors import SensorStale, UniContactError
from unicontact_perception.nodes.toolkit import (COMMAND_QOS, DIAGNOSTICS_TOPIC,
                                                 JOINT_STATE_QOS, LATCHED_QOS, RELIABLE, Param,
                                                 ParameterError, UniContactNode, relative,
                                                 run_node)

from .diagnostics import diagnostics_msg
from .execution import ExecutionConfig, GoalContext, run_goal
from .messages import hold_msg
# name: (default, lo, hi, doc), all numbers (a params file's `1` reads as 1.0). Tolerances
# are explicit and > 0 (stock Kinova configs leave them 0, which means unchecked).
NUMBERS = {
    "joint_state_max_age_s": (0.5, 0.01, 5.0, "max age of /joint_states [s]"),
    "start_tolerance": (0.01, 1e-4, 0.1, "max start-state drift [rad]"),
    "start_settle_timeout_s": (1.0, 0.05, 10.0, "wait for the arm to be at rest [s]"),
    "start_check_window_s": (0.1, 0.01, 1.0, "rest test window [s]"),
    "arm_limit_margin": (0.05, 0.0, 0.5, "kept from arm URDF limits [rad]"),
    "gripper_limit_margin": (0.02, 0.0, 0.2, "kept from finger URDF limits [rad]"),
    "arm_path_tolerance": (0.1, 1e-3, 1.0, "max arm tracking error [rad]"),
    "gripper_path_tolerance": (0.15, 1e-3, 1.0, "max finger tracking error [rad]"),
    "goal_tolerance": (0.02, 1e-4, 0.5, "max final error [rad]"),
    "goal_time_tolerance_s": (1.0, 0.0, 10.0, "time after the end to converge [s]"),
    "monitor_rate_hz": (50.0, 5.0, 500.0, "tracking check rate [Hz]"),
    "point_period_s": (0.05, 0.005, 0.5, "trajectory point spacing [s]"),
    "start_delay_s": (0.05, 0.0, 1.0, "header stamp lead over now [s]"),
    "default_speed_scale": (0.5, 0.01, 1.0, "used when a goal's speed_scale is 0"),
    "default_hold_time_s": (1.0, 0.0, 60.0, "used when a goal's hold_time_sec is 0 [s]"),
    "max_hold_time_s": (30.0, 0.0, 600.0, "longest hold accepted [s]"),
    "approach_distance": (0.05, 0.0, 0.3, "approach offset along the normals [m]"),
    "retreat_distance": (0.08, 0.0, 0.3, "retreat offset along the normals [m]"),
    "scene_clearance": (0.005, 0.0, 0.2, "approach / retreat keep this far from the "
                        "table and clutter [m]"),
    "scene_max_age_s": (60.0, 0.0, 3600.0, "an older scene refuses goals "
                          "(SENSOR_STALE) [s]"),
    "table_thickness": (0.04, 0.001, 1.0, "the support's box under its plane [m]"),
    "transit_max_checks": (30000, 100, 1e7, "state checks a collision-free transit to the "
                           "approach may spend when the straight one hits the scene"),
    "transit_time_limit_s": (120.0, 0.1, 600.0, "safety cap on planning a transit [s]"),
    "transit_clearance": (0.003, 0.0, 0.2, "transit states keep this much more than "
                          "scene_clearance from the scene [m]"),
    "arm_stiffness": (150.0, 1.0, 1e5, "joint stiffness K of arm joints [N m/rad]"),
    "finger_stiffness": (2.0, 0.01, 1e3, "stiffness K of the coupled finger DOF [N m/rad]"),
    "max_squeeze_offset": (0.3, 0.0, 1.0, "largest compliance offset accepted [rad]"),
    "preempt_timeout_s": (2.0, 0.1, 10.0, "wait for a pre-empted goal to end [s]"),
    "diagnostics_period_s": (1.0, 0.1, 10.0, "/diagnostics period [s]"),
}
PARAMS = (
    *(Param(name, float(default), doc, lo, hi, dynamic_typing=True)
      for name, (default, lo, hi, doc) in NUMBERS.items()),
    Param("require_scene", False, "refuse goals while no fresh scene is known"),
    Param("scene_topic", "unicontact/object", "SegmentedObject with the scene (support, "
          "clutter)"),
)
NOT_EXECUTION = ("diagnostics_period_s", "table_thickness", "require_scene", "scene_topic")


class JointCommandNode(UniContactNode):
    def __init__(self) -> None:
        super().__init__("joint_command_node", PARAMS)
        values = self.p
        if values["goal_tolerance"] > values["arm_path_tolerance"]:
            raise ParameterError("parameter 'goal_tolerance' must not exceed "
                                 "arm_path_tolerance")
        self.config = ExecutionConfig(**{k: v for k, v in values.items()
                                         if k not in NOT_EXECUTION})
        self.scene_config = SceneCheckConfig(clearance=values["scene_clearance"],
                                             table_thickness=values["table_thickness"])
        self.require_scene = values["require_scene"]
        scene_topic = values["scene_topic"]
        self._scene = None                  # (Scene, arrival [s], sequence number)
        self._scene_seq, self._scene_error = 0, ""
        self._checkers: dict[tuple, PathChecker] = {}
        self.specs = {side: arm_spec(side) for side in SIDES}
        self._lock = threading.Lock()            # guards _state, _active
        self._publish_lock = threading.RLock()   # orders hold vs. trajectory publications
        self._state: dict[str, tuple] = {}       # side -> (arm[7], gripper[3], t_rx, seq)
        self._seq = 0
        self._active: dict[str, GoalContext] = {}
        self._last_error = {side: 0.0 for side in SIDES}
        self.pubs = {}
        for spec in self.specs.values():
            for g in (spec.arm, spec.gripper):
                # keyed by the root-namespace name (execution.py), published relative
                self.pubs[g.command_topic] = self.create_publisher(
                    JointTrajectory, relative(g.command_topic), COMMAND_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_state,
                                 JOINT_STATE_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self.create_subscription(SegmentedObject, scene_topic, self._on_scene, LATCHED_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, "unicontact/stop", self._on_stop,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self._action = ActionServer(
            self, ExecuteContacts, "unicontact/execute_contacts", self._execute,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT,
            callback_group=ReentrantCallbackGroup())
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RELIABLE)
        self.create_timer(values["diagnostics_period_s"], self._publish_diagnostics,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info("ready: /unicontact/execute_contacts, /unicontact/stop")

    # ----- measured state -----------------------------------------------------------
    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joint_state(self, msg: JointState) -> None:
        if len(msg.name) != len(msg.position):
            return
        index = {n: i for i, n in enumerate(msg.name)}
        t_rx = self.now()
        # The measurement time is the header stamp when it is plausible (not in the future,
        # younger than the stale limit), else the receipt time; staleness uses receipt.
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        t_meas = stamp if -0.01 <= t_rx - stamp <= self.config.joint_state_max_age_s else t_rx
        with self._lock:
            self._seq += 1
            for side, spec in self.specs.items():
                names = spec.arm.joint_names + spec.gripper.joint_names
                if all(n in index for n in names):
                    q = np.array([msg.position[index[n]] for n in names], float)
                    self._state[side] = (q[:7], q[7:], t_rx, self._seq, t_meas)

    def measured(self, side: str):
        """(arm[7], gripper[3], age [s], seq, measurement time [s]) or None before the
        first message."""
        with self._lock:
            s = self._state.get(side)
        if s is None:
            return None
        return s[0], s[1], self.now() - s[2], s[3], s[4]

    # ----- scene ------------------------------------------------------------------
    def _on_scene(self, msg: SegmentedObject) -> None:
        try:
            scene = scene_from_msg(msg)
        except UniContactError as exc:  # kept out: a scene we cannot read checks nothing
            with self._lock:
                self._scene_seq += 1
                self._scene, self._scene_error = None, str(exc)
            self.get_logger().warning(f"scene ignored: {exc}")
            return
        with self._lock:
            self._scene_seq += 1
            self._scene, self._scene_error = (scene, self.now(), self._scene_seq), ""
            self._checkers.clear()

    def scene_checker(self, side: str) -> PathChecker | None:
        """The checker of `side` against the newest scene; None when none was ever received
        (SensorStale instead when require_scene); SensorStale when the newest is older than
        scene_max_age_s."""
        with self._lock:
            entry = self._scene
        if entry is None:
            if self.require_scene:
                raise SensorStale("no scene on the scene topic (require_scene)")
            return None
        age = self.now() - entry[1]
        if age > self.config.scene_max_age_s:
            # the world was seen once: a plan must not run unchecked because that view aged
            raise SensorStale(f"the scene is {age:.1f} s old (> scene_max_age_s "
                              f"{self.config.scene_max_age_s} s): segment the object again",
                              age_s=age)
        scene, _, seq = entry
        if scene.empty:
            return None
        key = (side, seq)
        with self._lock:
            checker = self._checkers.get(key)
        if checker is None:
            from unicontact_planner.robots import load_robot

            checker = PathChecker(load_robot(self.specs[side].robot_name), scene,
                                  self.scene_config)
            with self._lock:
                if self._scene is not None and self._scene[2] == seq:
                    self._checkers[key] = checker
        return checker

    def _scene_values(self) -> dict:
        with self._lock:
            entry, seq, error = self._scene, self._scene_seq, self._scene_error
        if entry is None:
            return {"seq": seq, "age_s": "none", "error": error}
        scene, t_rx, _ = entry
        return {"seq": seq, "age_s": f"{self.now() - t_rx:.3f}",
                "support": str(scene.plane is not None and len(scene.outline) >= 3).lower(),
                "clutter_points": len(scene.clutter), "error": error}

    # ----- commands ---------------------------------------------------------------
    def publish_hold(self, side: str, at: np.ndarray | None = None) -> bool:
        """Hold arm and gripper of `side` at `at` [10] or the newest measured position."""
        if at is None:
            m = self.measured(side)
            at = None if m is None else np.concatenate([m[0], m[1]])
        if at is None or not np.all(np.isfinite(at)):
            self.get_logger().error(f"cannot hold the {side} arm: no valid joint state")
            return False
        spec = self.specs[side]
        with self._publish_lock:
            self.pubs[spec.arm.command_topic].publish(hold_msg(spec.arm.joint_names, at[:7]))
            self.pubs[spec.gripper.command_topic].publish(
                hold_msg(spec.gripper.joint_names, at[7:]))
        return True

    def publish_if_active(self, ctx: GoalContext, msgs: dict[str, JointTrajectory]) -> bool:
        """Publish only while `ctx` is still the arm's live goal (no stop/pre-empt since)."""
        with self._publish_lock:
            if ctx.interrupted() or ctx.handle.is_cancel_requested:
                return False
            for topic, msg in msgs.items():
                self.pubs[topic].publish(msg)
        return True

    def _on_stop(self, _request, response):
        held = []
        with self._lock:
            active = list(self._active.values())
        for ctx in active:
            ctx.stopped.set()
        with self._publish_lock:  # no trajectory can slip in between the two arms' holds
            for side in SIDES:
                if self.publish_hold(side):
                    held.append(side)
        response.success = len(held) == len(SIDES)
        response.message = f"holding {held}; stopped {len(active)} goal(s)"
        self.get_logger().warning(f"/unicontact/stop: {response.message}")
        return response

    # ----- goals ------------------------------------------------------------------
    def register(self, ctx: GoalContext) -> GoalContext | None:
        """Make `ctx` the arm's goal; returns the goal it pre-empts (already signalled)."""
        with self._lock:
            old = self._active.get(ctx.side)
            self._active[ctx.side] = ctx
        if old is not None:
            old.preempted.set()
        return old

    def unregister(self, ctx: GoalContext) -> None:
        with self._lock:
            if self._active.get(ctx.side) is ctx:
                del self._active[ctx.side]
            self._last_error[ctx.side] = ctx.max_error
        ctx.done.set()

    def _execute(self, goal_handle):
        return run_goal(self, goal_handle, ExecuteContacts.Result(),
                        ExecuteContacts.Feedback)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            active = {side: ctx.phase for side, ctx in self._active.items()}
            last = dict(self._last_error)
        ages = {side: (None if (m := self.measured(side)) is None else m[2]) for side in SIDES}
        self._diag_pub.publish(diagnostics_msg(self.get_clock().now().to_msg(), ages, active,
                                               last, self.config.joint_state_max_age_s,
                                               self._scene_values()))


def main(args=None) -> int:
    return run_node(JointCommandNode, args, threads=8)


if __name__ == "__main__":
    sys.exit(main())
