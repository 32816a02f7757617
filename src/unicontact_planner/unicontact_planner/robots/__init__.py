"""Robot models from any URDF or MJCF (issues 3, 20): pinocchio kinematics, coal collision
geometry (convex bodies for every query), fingertip contact surfaces and link samples.

    from unicontact_planner.robots import load_robot, bundled_robots
    robot = load_robot("allegro")          # bundled name, URDF/MJCF path or URDF XML string

API as agreed in robot_api.md, with these small additions (no deviations):
- load_robot(..., *, locked_joints: dict[str, float] | None = None) overrides the joints a
  bundled robot freezes (MOVO: linear_joint 0.0 m, pan_joint 0, tilt_joint 0).
- RobotModel.joint_names also lists locked joints; joint_positions(q) reports them at their
  locked value; configuration_from() accepts them (they must equal the locked value).
- RobotModel.velocity_limits: {independent joint: URDF velocity limit [rad/s or m/s]};
  RobotModel.independent_joints; RobotModel.frame_id(name|id); RobotModel.description.
- neutral() is pinocchio's neutral configuration clamped into the joint limits.
- issue 20: RobotModel.convex_model (the convex bodies collision queries use),
  description_format ("urdf" | "mjcf"; urdf_path is then the MJCF file), excluded_pairs
  (link pairs the description never lets collide). All optional constructor fields.
  MJCF couplings (robots/couplings.py) use the existing JointInfo fields: followers have
  a leader/scaling/offset, joints they fix are locked.
Data files: see robots/README.md (setup.py package_data glob: "robots/data/*").
"""

from .loader import bundled_robots, detect_contact_frames, load_robot
from .model import ContactSurface, JointInfo, LinkSamples, RobotModel

__all__ = ["load_robot", "bundled_robots", "RobotModel", "ContactSurface", "LinkSamples",
           "JointInfo", "detect_contact_frames"]
