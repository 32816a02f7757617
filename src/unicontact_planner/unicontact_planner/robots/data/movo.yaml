# MOVO with both arms (control side), fixed at base_link; torso and head locked.
floating_base: false
contact_frames: [right_gripper_finger1_finger_tip_link, right_gripper_finger2_finger_tip_link, right_gripper_finger3_finger_tip_link, left_gripper_finger1_finger_tip_link, left_gripper_finger2_finger_tip_link, left_gripper_finger3_finger_tip_link]
locked_joints: {linear_joint: 0.0, pan_joint: 0.0, tilt_joint: 0.0}  # mid_body_joint (mimic) follows
description: "Kinova MOVO, both Jaco2 7-DOF arms + KG-3 grippers, fixed base at base_link, torso 0 m"
