# Allegro right hand with the ring finger (joints 8.0-11.0) removed by a URDF edit (paper §4).
floating_base: true
contact_frames: [link_3.0_tip, link_7.0_tip, link_15.0_tip]
description: "Allegro right hand without the ring finger (index, middle, thumb), floating base"
# Finger flexion moves every tip along +x of its tip frame (checked with the Jacobian) and
# +z points out along the finger. Contact is made near the tip's end, 80 deg from the +x pad
# towards +z: touching with the +x pad lays the distal link along the surface, where stage
# two cannot lift it (the fingertip lock fixes it). Bench, 24 uniform tasks, heuristic init:
# SR 0.50 (+x pad) / 0.79 (55 deg) / 0.83 (70) / 0.875 (80) / 0.75 (90, the very end).
pad_direction: [0.17, 0.0, 0.98]
