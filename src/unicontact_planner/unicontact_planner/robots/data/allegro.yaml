# Allegro right hand (Wonik Robotics, v4) from example-robot-data; primitive collision geometry.
urdf: package://example-robot-data/robots/allegro_hand_description/urdf/allegro_right_hand.urdf
floating_base: true
contact_frames: [link_3.0_tip, link_7.0_tip, link_11.0_tip, link_15.0_tip]
description: "Allegro right hand, 4 fingers x 4 joints (index, middle, ring, thumb), floating base"
# Finger flexion moves every tip along +x of its tip frame (checked with the Jacobian) and
# +z points out along the finger. Contact is made near the tip's end, 80 deg from the +x pad
# towards +z: touching with the +x pad lays the distal link along the surface, where stage
# two cannot lift it (the fingertip lock fixes it). Bench, 24 uniform tasks, heuristic init:
# SR 0.50 (+x pad) / 0.79 (55 deg) / 0.83 (70) / 0.875 (80) / 0.75 (90, the very end).
pad_direction: [0.17, 0.0, 0.98]
