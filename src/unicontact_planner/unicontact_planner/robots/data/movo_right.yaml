# MOVO (base + torso + right Jaco2 7-DOF arm + KG-3), fixed at base_link. Torso and head are
# locked out of the model (defaults below; override with load_robot(..., locked_joints=...)).
floating_base: false
contact_frames: [right_gripper_finger1_finger_tip_link, right_gripper_finger2_finger_tip_link, right_gripper_finger3_finger_tip_link]
locked_joints: {linear_joint: 0.0, pan_joint: 0.0, tilt_joint: 0.0}  # mid_body_joint (mimic) follows
description: "Kinova MOVO right arm (Jaco2 7-DOF + KG-3, finger2/3 mimic finger1), fixed base at base_link, torso 0 m"
