# Kinova KG-3 three-finger gripper alone (finger2/3 mimic finger1), floating base.
floating_base: true
contact_frames: [gripper_finger1_finger_tip_link, gripper_finger2_finger_tip_link, gripper_finger3_finger_tip_link]
description: "Kinova KG-3 three-finger gripper (MOVO model), floating base"
# The tip is a capsule along (-0.56, -0.83, 0) of its frame; finger flexion (+z joint) moves it
# along (0.83, -0.56, 0). Contact is made halfway between the two, in the flexion plane. Bench,
# 24 uniform tasks, heuristic init: SR 0.71 (toward the hand centre) / 0.75 (the default
# blend, robots/loader.py) / 0.71 (30 deg from the end) / 0.875 (45) / 0.83 (60); 0.125 with
# the opposite (outer) side.
pad_direction: [0.186, -0.982, 0.0]
