"""sim_arm_driver: a stand-in for MOVO's arm and gripper controllers (tests, demo).

Subscribes (reliable) to the four JointTrajectory command topics
`movo/{right,left}_{arm,gripper}_controller/joint_trajectory`, integrates each group at
`rate_hz` (100 Hz) within the Kinova driver velocity limits and the URDF position limits
(`unicontact_control.sim`), and publishes `joint_states` (every MOVO joint; torso and head
at their fixed parameter values) plus the per-group topics of movo_facts.md §1.2
(`movo/<side>_arm/joint_states`, `movo/<side>_gripper/joint_states`,
`movo/head/joint_states`, `movo/linear_actuator/joint_states`). Names are relative: in the
root namespace these are /movo/..., /joint_states (interfaces.md §3).
Fault injection for tests: service `~/set_publishing` (std_srvs/SetBool) pauses or resumes
all joint-state output (the simulation keeps running); parameter `velocity_scale` may be
lowered at run time (an arm that cannot follow: tracking errors).
"""

from __future__ import annotations

import sys
import threading

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from unicontact_control.arms import all_groups
from unicontact_control.sim import make_trajectory, step
from unicontact_perception.errors import InvalidInput
from unicontact_perception.nodes.toolkit import (COMMAND_QOS, RELIABLE, Param, UniContactNode,
                                                 relative, run_node)

# Joint-state publishers are reliable (as joint_state_broadcaster's): they match reliable
# and best-effort subscribers (toolkit.JOINT_STATE_QOS) alike.
STATE_QOS = RELIABLE
DEFAULT_ARM = [-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1]   # MoveIt "homed", right arm


def _now(node: Node) -> float:
    return node.get_clock().now().nanoseconds * 1e-9


def _params() -> tuple[Param, ...]:
    def number(name: str, default: float, lo: float, hi: float, doc: str, **kw) -> Param:
        return Param(name, default, doc, lo, hi, dynamic_typing=True, **kw)

    groups = [number("rate_hz", 100.0, 10.0, 1000.0, "integration and publishing rate [Hz]"),
              number("velocity_scale", 1.0, 0.01, 1.0, "fraction of the driver velocity "
                     "limits the sim can reach (settable at run time: a slow arm for "
                     "tracking tests)", read_only=False)]
    for g in all_groups():
        default = (DEFAULT_ARM if g.side == "right" else [-v for v in DEFAULT_ARM]) \
            if g.kind == "arm" else [0.0] * 3
        groups.append(number(f"initial_positions.{g.side}_{g.kind}", default, list(g.lower),
                             list(g.upper), f"start positions of {g.joint_names} [rad]",
                             length=len(g.joint_names)))
    return (*groups,
            number("linear_joint", 0.0, 0.0, 0.472, "fixed torso height [m]"),
            number("pan_joint", 0.0, -1.5708, 1.5708, "fixed head pan [rad]"),
            number("tilt_joint", 0.0, -1.5708, 1.5708, "fixed head tilt [rad]"))


class SimArmDriver(UniContactNode):
    def __init__(self) -> None:
        super().__init__("sim_arm_driver", _params())
        self.rate_hz = self.p["rate_hz"]
        scale = self.p["velocity_scale"]
        self.groups = all_groups()
        self.q, self.qd, self.vmax, self.active = {}, {}, {}, {}
        for g in self.groups:
            init = self.p[f"initial_positions.{g.side}_{g.kind}"]
            key = (g.side, g.kind)
            self.q[key] = np.array(init)
            self.qd[key] = np.zeros(len(init))
            self.vmax[key] = g.velocity * scale
            self.active[key] = None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.body = {name: self.p[name] for name in ("linear_joint", "pan_joint", "tilt_joint")}
        self.body["mid_body_joint"] = 0.5 * self.body["linear_joint"]  # URDF mimic x0.5
        self._lock = threading.Lock()
        self._publishing = True
        for g in self.groups:
            self.create_subscription(JointTrajectory, relative(g.command_topic),
                                     lambda msg, g=g: self._on_command(g, msg), COMMAND_QOS)
        self.pub_all = self.create_publisher(JointState, "joint_states", STATE_QOS)
        self.pub_group = {(g.side, g.kind): self.create_publisher(
            JointState, relative(g.state_topic), STATE_QOS) for g in self.groups}
        self.pub_head = self.create_publisher(JointState, "movo/head/joint_states", STATE_QOS)
        self.pub_torso = self.create_publisher(JointState, "movo/linear_actuator/joint_states",
                                               STATE_QOS)
        self.create_service(SetBool, "~/set_publishing", self._on_set_publishing)
        self._last_tick = _now(self)
        self.create_timer(1.0 / self.rate_hz, self._tick)
        self.get_logger().info(f"simulating {len(self.groups)} controllers at {self.rate_hz} Hz")

    def _on_set_parameters(self, params):
        for p in params:
            if p.name == "velocity_scale":
                if isinstance(p.value, bool) or not isinstance(p.value, (int, float)) or \
                        not 0.01 <= p.value <= 1.0:
                    return SetParametersResult(successful=False,
                                               reason="velocity_scale must be in [0.01, 1]")
                with self._lock:
                    for g in self.groups:
                        self.vmax[(g.side, g.kind)] = g.velocity * float(p.value)
        return SetParametersResult(successful=True)

    def _on_set_publishing(self, request, response):
        self._publishing = bool(request.data)
        response.success, response.message = True, f"publishing={self._publishing}"
        return response

    def _on_command(self, group, msg: JointTrajectory) -> None:
        key = (group.side, group.kind)
        now = _now(self)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        try:
            times = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]
            positions = [list(p.positions) for p in msg.points]
            with self._lock:
                traj = make_trajectory(group.joint_names, msg.joint_names, times, positions,
                                       stamp if stamp > 0 else now, now, self.q[key])
                self.active[key] = traj
        except (InvalidInput, ValueError) as exc:
            self.get_logger().warning(f"{group.command_topic}: ignored trajectory: {exc}")

    def _tick(self) -> None:
        # One clock for integration and stamps, so |dq| / d(stamp) <= v_max holds exactly.
        # A late tick integrates the time it missed (an arm keeps moving while this process
        # is starved of CPU); a long stall (> 0.25 s, e.g. a suspended process) does not.
        stamp_time = self.get_clock().now()
        now = stamp_time.nanoseconds * 1e-9
        dt = float(np.clip(now - self._last_tick, 0.0, 0.25))
        self._last_tick = now
        with self._lock:
            for g in self.groups:
                key = (g.side, g.kind)
                traj = self.active[key]
                if traj is None or dt <= 0.0:
                    self.qd[key][:] = 0.0
                    continue
                q_new = step(self.q[key], traj.desired(now), self.vmax[key], dt,
                             g.lower, g.upper)
                self.qd[key] = (q_new - self.q[key]) / dt
                self.q[key] = q_new
            if not self._publishing:
                return
            stamp = stamp_time.to_msg()
            names, positions, velocities = [], [], []
            for g in self.groups:
                key = (g.side, g.kind)
                msg = JointState(name=list(g.joint_names), position=self.q[key].tolist(),
                                 velocity=self.qd[key].tolist())
                msg.header.stamp = stamp
                self.pub_group[key].publish(msg)
                names += list(g.joint_names)
                positions += self.q[key].tolist()
                velocities += self.qd[key].tolist()
        everything = JointState(name=names + list(self.body),
                                position=positions + list(self.body.values()),
                                velocity=velocities + [0.0] * len(self.body))
        everything.header.stamp = stamp
        self.pub_all.publish(everything)
        head = JointState(name=["pan_joint", "tilt_joint"],
                          position=[self.body["pan_joint"], self.body["tilt_joint"]])
        head.header.stamp = stamp
        self.pub_head.publish(head)
        torso = JointState(name=["linear_joint"], position=[self.body["linear_joint"]])
        torso.header.stamp = stamp
        self.pub_torso.publish(torso)


def main(args=None) -> int:
    return run_node(SimArmDriver, args)


if __name__ == "__main__":
    sys.exit(main())
