"""A hand-built Panda pinch of a 6 x 5 x 4 cm box (result JSON, interfaces.md §2): the
fingers on the +-y faces, each pressing SQUEEZE and carrying half of a LIFT [N]
(18.4 deg from the normal, inside the cone of mu 0.5). Shared by the MuJoCo check's
tests and the benches that report its sim SR."""

from __future__ import annotations

import numpy as np

HALF = (0.03, 0.025, 0.02)   # box half sizes [m]; the fingers close along y
SQUEEZE, LIFT = 3.0, 2.0     # [N]


def pinch(sign: float = 1.0) -> dict:
    """The result JSON of the pinch (interfaces.md §2); sign -1 reverses every force."""
    w = HALF[1]
    left = sign * np.array([0.0, -SQUEEZE, LIFT / 2])
    right = sign * np.array([0.0, SQUEEZE, LIFT / 2])
    return {"success": True, "status": "SUCCESS", "robot": "panda_hand",
            # fingertip pads (45 mm above each finger's joint) at the box's centre height
            "base_pose": {"position": [0.0, 0.0, -0.1034], "orientation_xyzw": [0, 0, 0, 1]},
            "joint_positions": {"panda_finger_joint1": w, "panda_finger_joint2": w},
            "contacts": [
                {"position": [0.0, w, 0.0], "normal": [0.0, -1.0, 0.0], "force": left.tolist(),
                 "link": "panda_leftfinger", "link_point": [0.0, 0.0, 0.045], "region": 0},
                {"position": [0.0, -w, 0.0], "normal": [0.0, 1.0, 0.0], "force": right.tolist(),
                 "link": "panda_rightfinger", "link_point": [0.0, 0.0, 0.045], "region": 1}],
            "wrench_target": [0.0, 0.0, LIFT, 0.0, 0.0, 0.0]}
