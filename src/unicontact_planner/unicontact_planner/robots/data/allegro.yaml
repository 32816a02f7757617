# Allegro right hand (Wonik Robotics, v4) from example-robot-data; primitive collision geometry.
urdf: package://example-robot-data/robots/allegro_hand_description/urdf/allegro_right_hand.urdf
floating_base: true
contact_frames: [link_3.0_tip, link_7.0_tip, link_11.0_tip, link_15.0_tip]
description: "Allegro right hand, 4 fingers x 4 joints (index, middle, ring, thumb), floating base"
# Finger flexion moves every tip along +x of its tip frame (checked with the Jacobian), so the pad faces +x.
pad_direction: [1.0, 0.0, 0.0]
