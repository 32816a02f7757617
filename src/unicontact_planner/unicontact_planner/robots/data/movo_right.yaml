# MOVO (base + torso + right Jaco2 7-DOF arm + KG-3), fixed at base_link. Torso and head are
# locked out of the model (defaults below; override with load_robot(..., locked_joints=...)).
floating_base: false
contact_frames: [right_gripper_finger1_finger_tip_link, right_gripper_finger2_finger_tip_link, right_gripper_finger3_finger_tip_link]
locked_joints: {linear_joint: 0.0, pan_joint: 0.0, tilt_joint: 0.0}  # mid_body_joint (mimic) follows
# unicontact_control refuses targets within 0.05 rad of the arm limits and 0.02 rad of the
# finger limits (PlanParams arm_margin / gripper_margin); the planner keeps a little more.
joint_limit_margins: {"*": 0.06, "*gripper_finger*": 0.03}
description: "Kinova MOVO right arm (Jaco2 7-DOF + KG-3, finger2/3 mimic finger1), fixed base at base_link, torso 0 m"
# The KG-3 tip is a capsule along (-0.56, -0.83, 0) of its frame; finger flexion (+z joint) moves it
# along (0.83, -0.56, 0). Contact is made halfway between the two, in the flexion plane. Bench,
# 24 uniform tasks, heuristic init: SR 0.71 (toward the hand centre) / 0.75 (the default
# blend, robots/loader.py) / 0.71 (30 deg from the end) / 0.875 (45) / 0.83 (60); 0.125 with
# the opposite (outer) side.
pad_direction: [0.186, -0.982, 0.0]
