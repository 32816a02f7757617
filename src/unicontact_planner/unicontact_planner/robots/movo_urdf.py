"""Writers of the KG-3 and MOVO URDFs (data/kinova_kg3.urdf, data/movo*.urdf).

Kinematics (joint origins, axes, limits, velocity limits, mounting) are restated from
shared/specs/movo_facts.md §2.1-2.3, §3.1, §3.3, §3.4 (Kinova's kinova-movo URDF, commit
9f515fa). Collision geometry is ours: cylinders / spheres / boxes sized to the real links.
"""

from __future__ import annotations

import numpy as np

PI_ARM = "3.14159265"     # xacro pi in jaco_7dof.urdf.xacro (§3.1)
PI_MOUNT = "3.14159"      # pi written in kg3_gripper / movo.urdf.xacro (§3.3, §3.4)
PI2_ARM = "1.570796325"
PI2_MOUNT = "1.570795"
KG3_DISTAL_LENGTH = 0.040  # UNVERIFIED (no source gives it numerically; §3.3)
KG3_FINGER_RADIUS = 0.009
FINGER_LIMIT = 0.986111027

# (name, parent, child, xyz, rpy, lower, upper, velocity, effort) — movo_facts §2.1, §3.1.
ARM_JOINTS = [
    ("shoulder_pan_joint", "base_link", "shoulder_link", "0 0 0.0625", f"0 {PI_ARM} 0",
     -np.pi, np.pi, 0.69115, 18000),
    ("shoulder_lift_joint", "shoulder_link", "arm_half_1_link", "0 0 -0.11875",
     f"{PI2_ARM} 0 0", -2.238, 2.238, 0.69115, 30000.5),
    ("arm_half_joint", "arm_half_1_link", "arm_half_2_link", "0 -0.205 0",
     f"-{PI2_ARM} 0 0", -np.pi, np.pi, 0.69115, 30000.5),
    ("elbow_joint", "arm_half_2_link", "forearm_link", "0 0 -0.205", f"-{PI2_ARM} 0 0",
     -2.809, 2.809, 0.69115, 18000),
    ("wrist_spherical_1_joint", "forearm_link", "wrist_spherical_1_link", "0 0.2073 -0.0114",
     f"{PI2_ARM} {PI_ARM} 0", -np.pi, np.pi, 0.92153, 60000.8),
    ("wrist_spherical_2_joint", "wrist_spherical_1_link", "wrist_spherical_2_link",
     "0 0 -0.10375", f"-{PI2_ARM} 0 0", -2.78, 2.78, 0.92153, 60000.8),
    ("wrist_3_joint", "wrist_spherical_2_link", "wrist_3_link", "0 0.10375 0",
     f"{PI2_ARM} {PI_ARM} 0", -np.pi, np.pi, 0.92153, 60000.8),
]
# Link radii of our collision cylinders (Jaco2 tubes: ~9 cm near the shoulder, ~7 cm wrist).
ARM_RADII = {"base_link": 0.045, "shoulder_link": 0.045, "arm_half_1_link": 0.045,
             "arm_half_2_link": 0.045, "forearm_link": 0.035, "wrist_spherical_1_link": 0.035,
             "wrist_spherical_2_link": 0.035}
# (finger, xyz, rpy) — movo_facts §3.3; finger2/3 mimic finger1 (§2.2).
KG3_FINGERS = [
    (1, "-0.0027954 0.031318 -0.11464", "1.4676 -0.0092813 -1.7501"),
    (2, "0.022289 -0.027253 -0.11471", f"{PI2_MOUNT} 0 1.7555"),
    (3, "-0.022284 -0.027223 -0.11473", f"{PI2_MOUNT} 0 1.3861"),
]
KG3_TIP_OFFSET = np.array([-0.0245981, -0.036051, 0.0])


def _vec(v) -> str:
    return " ".join(f"{x:.8g}" for x in v)


def _rpy_z_to(u: np.ndarray) -> str:
    """URDF rpy rotating local z onto unit vector u (for cylinders along a segment)."""
    import pinocchio as pin

    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    axis, c = np.cross(z, u), float(z @ u)
    if np.linalg.norm(axis) < 1e-12:
        rot = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        rot = pin.exp3(axis / np.linalg.norm(axis) * np.arccos(np.clip(c, -1, 1)))
    return _vec(pin.rpy.matrixToRpy(rot))


def _cylinder(start, end, radius: float) -> str:
    start, end = np.asarray(start, float), np.asarray(end, float)
    seg = end - start
    return (f'<collision><origin xyz="{_vec((start + end) / 2)}" rpy="{_rpy_z_to(seg)}"/>'
            f'<geometry><cylinder radius="{radius}" length="{np.linalg.norm(seg):.6g}"/>'
            '</geometry></collision>')


def _sphere(centre, radius: float) -> str:
    return (f'<collision><origin xyz="{_vec(centre)}" rpy="0 0 0"/><geometry>'
            f'<sphere radius="{radius}"/></geometry></collision>')


def _box(centre, size) -> str:
    return (f'<collision><origin xyz="{_vec(centre)}" rpy="0 0 0"/><geometry>'
            f'<box size="{_vec(size)}"/></geometry></collision>')


def _link(name: str, *collisions: str) -> str:
    return f'<link name="{name}">{"".join(collisions)}</link>'


def _joint(name, kind, parent, child, xyz, rpy, limits=None, axis="0 0 1", mimic=None) -> str:
    out = (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
           f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>')
    if kind != "fixed":
        lo, hi, vel, eff = limits
        out += (f'<axis xyz="{axis}"/><limit lower="{lo:.8g}" upper="{hi:.8g}" '
                f'velocity="{vel}" effort="{eff}"/>')
    if mimic:
        out += f'<mimic joint="{mimic}" multiplier="1" offset="0"/>'
    return out + "</joint>"


def kg3_parts(prefix: str, parent: str | None, independent_fingers: bool = False) -> list[str]:
    """KG-3 links/joints. `parent`: link the gripper base mounts on (None = it is the root).

    `independent_fingers`: each finger its own joint, as the hardware actuates them (one
    motor per finger; the driver reports all three on their own, movo_facts §2.2). The
    MOVO URDF couples finger2/3 to finger1 by mimic; the stand-alone hand model does not,
    so contact synthesis can close each finger onto its own contact."""
    base = f"{prefix}gripper_base_link"
    u = KG3_TIP_OFFSET / np.linalg.norm(KG3_TIP_OFFSET)
    r = KG3_FINGER_RADIUS
    # Hand body: wrist end at z = 0 to just short of the knuckle plane (z = -0.115).
    parts = [_link(base, _cylinder([0, 0, 0], [0, 0, -0.098], 0.044))]
    if parent is not None:
        parts.append(_joint(f"{prefix}gripper_base_joint", "fixed", parent, base,
                            "-0.16 0 0", f"-{PI_MOUNT} {PI2_MOUNT} 0"))
    lead = f"{prefix}gripper_finger1_joint"
    for n, xyz, rpy in KG3_FINGERS:
        knuckle = f"{prefix}gripper_finger{n}_knuckle_link"
        tip = f"{prefix}gripper_finger{n}_finger_tip_link"
        parts.append(_link(knuckle, _cylinder(0.2 * KG3_TIP_OFFSET, KG3_TIP_OFFSET, r)))
        parts.append(_joint(f"{prefix}gripper_finger{n}_joint", "revolute", base, knuckle,
                            xyz, rpy, (0.0, FINGER_LIMIT, 1.0, 3.0),
                            mimic=None if n == 1 or independent_fingers else lead))
        tip_end = (KG3_DISTAL_LENGTH - r) * u
        parts.append(_link(tip, _cylinder([0, 0, 0], tip_end, r), _sphere(tip_end, r)))
        parts.append(_joint(f"{prefix}gripper_finger{n}_finger_tip_joint", "fixed", knuckle,
                            tip, _vec(KG3_TIP_OFFSET), "0 0 0"))
    return parts


def arm_parts(side: str) -> list[str]:
    p = f"{side}_"
    parts = [_joint(f"{p}kinova_joint", "fixed", "linear_actuator_link", f"{p}base_link",
                    f"0.0261046 {'-' if side == 'right' else ''}0.13335 0.2799937",
                    f"-{PI2_MOUNT} 0 -{PI2_MOUNT}")]
    for name, parent, child, xyz, rpy, lo, hi, vel, eff in ARM_JOINTS:
        end = np.array([float(x) for x in xyz.split()])
        parts.append(_link(f"{p}{parent}", _cylinder([0, 0, 0], end, ARM_RADII[parent])))
        parts.append(_joint(f"{p}{name}", "revolute", f"{p}{parent}", f"{p}{child}", xyz, rpy,
                            (lo, hi, vel, eff)))
    parts.append(_link(f"{p}wrist_3_link", _cylinder([0, 0, 0], [0, 0, -0.02], 0.035)))
    parts.append(_link(f"{p}ee_link"))
    parts.append(_joint(f"{p}ee_fixed_joint", "fixed", f"{p}wrist_3_link", f"{p}ee_link",
                        "0 0 -0.160", f"{PI_ARM} {PI2_ARM} 0"))
    return parts + kg3_parts(p, f"{p}ee_link")


def body_parts() -> list[str]:
    """Base, torso lift, head and Kinect (movo_facts §2.3, §3.4); boxes are our estimates."""
    pi2 = PI2_MOUNT
    return [
        _link("base_link"),
        _link("base_chassis_link", _box([0, 0, 0.16], [0.70, 0.56, 0.32])),
        _joint("base_chassis_joint", "fixed", "base_link", "base_chassis_link", "0 0 0.0762",
               "0 0 0"),
        _link("linear_actuator_fixed_link", _box([-0.02, 0, 0.50], [0.16, 0.14, 0.36])),
        _joint("linear_actuator_fixed_joint", "fixed", "base_chassis_link",
               "linear_actuator_fixed_link", "0 0 0", "0 0 0"),
        _link("linear_actuator_link", _box([-0.05, 0, 0.20], [0.13, 0.17, 0.30])),
        _joint("linear_joint", "prismatic", "linear_actuator_fixed_link",
               "linear_actuator_link", "0.0771402 0 0.3938763", "0 0 0",
               (0.0, 0.472, 0.20, 1000)),
        _link("mid_body_link", _box([0.0, 0, 0.10], [0.20, 0.40, 0.04])),
        _joint("mid_body_joint", "prismatic", "linear_actuator_fixed_link", "mid_body_link",
               "0.0771402 0 0.3938763", "0 0 0", (0.0, 0.2545608, 0.20, 1000),
               mimic="linear_joint").replace('multiplier="1"', 'multiplier="0.5"'),
        _link("pan_base_link"),
        _joint("pan_base_joint", "fixed", "linear_actuator_link", "pan_base_link",
               "0.19735 0 0.3449888", "0 0 0"),
        _link("pan_link", _cylinder([0, 0, 0], [0, 0, -0.06], 0.03)),
        _joint("pan_joint", "revolute", "pan_base_link", "pan_link", "0 0 0.05525",
               f"{PI_MOUNT} 0 0", (-np.pi / 2, np.pi / 2, 0.907571, 7.0)),
        _link("tilt_link"),
        _joint("tilt_joint", "revolute", "pan_link", "tilt_link", "0 0.026 -0.09075",
               f"-{pi2} {pi2} 0", (-np.pi / 2, np.pi / 2, 0.907571, 7.0)),
        # Kinect v2 body ~0.25 x 0.066 x 0.067 m (long side along y) behind its IR/RGB lenses.
        _link("kinect2_link", _box([-0.009, -0.064, 0.042], [0.066, 0.25, 0.067])),
        _joint("kinect2_joint", "fixed", "tilt_link", "kinect2_link",
               "0.05825 -0.0105875 -0.026", f"-{pi2} 0 -{pi2}"),
    ]


_NOTE = """
  {name}: written for UniContact from the published kinematic parameters restated in
  shared/specs/movo_facts.md (Kinova kinova-movo URDF/xacro, commit 9f515fa):
  arm joint origins/axes/limits/velocity limits §2.1 + §3.1 (xacro pi = 3.14159265),
  KG-3 finger joints §2.2 + §3.3 (finger tips fixed; on the arms finger2/3 mimic finger1 as
  in the MOVO URDF, the stand-alone kinova_kg3 moves each finger on its own like the hardware),
  mounting §3.4 (pi = 3.14159), torso/head §2.3.
  Approximations (ours, not from Kinova): all collision geometry (cylinders, spheres, boxes
  sized to the real links), no inertias/visuals, KG-3 distal phalanx length
  {distal} m (UNVERIFIED: no source gives it), assumed collinear with the proximal.
  Generated by unicontact_planner.robots.build_urdfs; do not edit by hand.
"""


def _document(name: str, parts: list[str]) -> str:
    import xml.etree.ElementTree as ET

    from .urdf_text import to_text

    root = ET.fromstring(f'<robot name="{name}">{"".join(parts)}</robot>')
    root.insert(0, ET.Comment(_NOTE.format(name=name, distal=KG3_DISTAL_LENGTH)))
    return '<?xml version="1.0"?>\n' + to_text(root) + "\n"


def kg3_urdf() -> str:
    return _document("kinova_kg3", kg3_parts("", None, independent_fingers=True))


def movo_urdf(sides: tuple[str, ...]) -> str:
    name = "movo" if len(sides) == 2 else f"movo_{sides[0]}"
    parts = body_parts()
    for side in sides:
        parts += arm_parts(side)
    return _document(name, parts)
