# Allegro right hand with the ring finger (joints 8.0-11.0) removed by a URDF edit (paper §4).
floating_base: true
contact_frames: [link_3.0_tip, link_7.0_tip, link_15.0_tip]
description: "Allegro right hand without the ring finger (index, middle, thumb), floating base"
# Finger flexion moves every tip along +x of its tip frame (checked with the Jacobian), so the pad faces +x.
pad_direction: [1.0, 0.0, 0.0]
