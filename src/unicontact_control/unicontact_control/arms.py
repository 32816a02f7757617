"""MOVO arm and gripper specs: joint names, limits, velocity/acceleration limits.

Position limits and URDF velocity limits are read from the bundled MOVO URDF
(`unicontact_planner.robots.load_robot("movo_<side>")`); the planning velocity limit of
each joint is min(URDF, Kinova driver) (movo_facts.md §2.1/§2.2: driver 35 deg/s for
joints 1-4, 45 deg/s for 5-7, fingers 0.6374 rad/s); accelerations are MoveIt's
`max_acceleration` 1.0 rad/s^2 for all (movo_facts.md §2.1, no driver value is known).
Units: [rad], [rad/s], [rad/s^2].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from unicontact_perception.errors import InvalidInput

SIDES = ("right", "left")
ARM_JOINT_SUFFIXES = ("shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint",
                      "elbow_joint", "wrist_spherical_1_joint", "wrist_spherical_2_joint",
                      "wrist_3_joint")
FINGER_JOINT_SUFFIXES = ("gripper_finger1_joint", "gripper_finger2_joint",
                         "gripper_finger3_joint")
# Kinova driver limits (kinova_api_wrapper.py via movo_facts.md): large / small actuators.
DRIVER_ARM_VELOCITY = (0.6109, 0.6109, 0.6109, 0.6109, 0.7854, 0.7854, 0.7854)
DRIVER_FINGER_VELOCITY = 0.6374
MAX_ACCELERATION = 1.0
# Joints outside the arms that /joint_states carries (torso, its mimic panel, head).
BODY_JOINTS = ("linear_joint", "mid_body_joint", "pan_joint", "tilt_joint")


@dataclass(frozen=True)
class GroupSpec:
    """One controller: the 7 arm joints or the 3 fingers of one side."""

    side: str
    kind: str                    # "arm" | "gripper"
    joint_names: tuple[str, ...]
    lower: np.ndarray            # URDF position limits
    upper: np.ndarray
    urdf_velocity: np.ndarray    # URDF <limit velocity>
    velocity: np.ndarray         # planning / driver limit = min(URDF, driver)
    acceleration: np.ndarray

    @property
    def command_topic(self) -> str:
        return f"/movo/{self.side}_{self.kind}_controller/joint_trajectory"

    @property
    def state_topic(self) -> str:
        return f"/movo/{self.side}_{self.kind}/joint_states"


@dataclass(frozen=True)
class ArmSpec:
    """Arm + gripper of one side, and the model-level view the planner uses.

    `model_joints` are the RobotModel's independent joints (7 arm joints + finger1; the
    URDF makes finger2/3 mimic finger1, so the gripper is commanded with finger1's value
    on all three fingers)."""

    side: str
    robot_name: str
    arm: GroupSpec
    gripper: GroupSpec

    @property
    def model_joints(self) -> tuple[str, ...]:
        return self.arm.joint_names + self.gripper.joint_names[:1]

    def model_to_groups(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[8] model vector -> ([7] arm, [3] gripper) command vectors."""
        q = np.asarray(q, float)
        return q[:7].copy(), np.full(3, q[7])

    def groups_to_model(self, arm: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        """Measured ([7], [3]) -> [8] model vector (finger1 stands for the gripper)."""
        return np.concatenate([np.asarray(arm, float), np.asarray(gripper, float)[:1]])

    @property
    def model_lower(self) -> np.ndarray:
        return np.concatenate([self.arm.lower, self.gripper.lower[:1]])

    @property
    def model_upper(self) -> np.ndarray:
        return np.concatenate([self.arm.upper, self.gripper.upper[:1]])

    @property
    def model_velocity(self) -> np.ndarray:
        return np.concatenate([self.arm.velocity, self.gripper.velocity[:1]])

    @property
    def model_acceleration(self) -> np.ndarray:
        return np.concatenate([self.arm.acceleration, self.gripper.acceleration[:1]])


def _urdf_limits(robot, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model = robot.model
    lo, hi, vel = [], [], []
    for name in names:
        # Mimic fingers have no q entry in the model: they share finger1's range (URDF).
        leader = name if model.existJointName(name) and name in robot.velocity_limits \
            else name.replace("finger2", "finger1").replace("finger3", "finger1")
        jmodel = model.joints[model.getJointId(leader)]
        lo.append(float(model.lowerPositionLimit[jmodel.idx_q]))
        hi.append(float(model.upperPositionLimit[jmodel.idx_q]))
        vel.append(float(robot.velocity_limits[leader]))
    return np.array(lo), np.array(hi), np.array(vel)


@lru_cache(maxsize=4)
def arm_spec(side: str) -> ArmSpec:
    """The spec of MOVO's `side` ("right" | "left") arm; `InvalidInput` for anything else."""
    if side not in SIDES:
        raise InvalidInput(f"unknown arm '{side}' (expected one of {list(SIDES)})", arm=side)
    from unicontact_planner.robots import load_robot

    robot = load_robot(f"movo_{side}")
    groups = []
    for kind, suffixes, driver in (("arm", ARM_JOINT_SUFFIXES, np.array(DRIVER_ARM_VELOCITY)),
                                   ("gripper", FINGER_JOINT_SUFFIXES,
                                    np.full(3, DRIVER_FINGER_VELOCITY))):
        names = tuple(f"{side}_{s}" for s in suffixes)
        lo, hi, vel = _urdf_limits(robot, names)
        groups.append(GroupSpec(side, kind, names, lo, hi, vel, np.minimum(vel, driver),
                                np.full(len(names), MAX_ACCELERATION)))
    return ArmSpec(side, robot.name, groups[0], groups[1])


def all_groups() -> list[GroupSpec]:
    """The four controllers in a fixed order: right arm, right gripper, left arm, left
    gripper."""
    out = []
    for side in SIDES:
        spec = arm_spec(side)
        out += [spec.arm, spec.gripper]
    return out
