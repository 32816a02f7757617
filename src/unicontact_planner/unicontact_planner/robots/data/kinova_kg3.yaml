# Kinova KG-3 three-finger gripper alone (finger2/3 mimic finger1), floating base.
floating_base: true
contact_frames: [gripper_finger1_finger_tip_link, gripper_finger2_finger_tip_link, gripper_finger3_finger_tip_link]
description: "Kinova KG-3 three-finger gripper (MOVO model), floating base"
