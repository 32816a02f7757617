# Franka hand + two fingers cut out of example-robot-data's panda.urdf.
floating_base: true
contact_frames: [panda_leftfinger, panda_rightfinger]
description: "Franka Emika Panda parallel gripper (finger_joint2 mimics finger_joint1), floating base"
