"""The demo figure from an outputs bag (no graph): it draws what the bags hold.

A hand-made outputs bag: the object = true ball surface points (3 regions), a ContactSet
with two contacts and forces, movo_right at its neutral joints. The PNG must exist, be
the expected size, and hold red force-arrow pixels and black contact pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from unicontact_bringup.bags.bagio import BagWriter
from unicontact_bringup.bags.replay import OBJECT_OUT, SOLUTION_OUT
from unicontact_bringup.demo_plot import write_demo_png

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "tests" / "fixtures" / "bags" / "ball_lift_sd"


def outputs_bag(path: Path) -> Path:
    from unicontact_msgs.msg import Contact, ContactSet, SegmentedObject

    from unicontact_perception.cloud_io import build_cloud
    from unicontact_perception.ros_conversions import fill_point_cloud2
    from unicontact_planner.robots import load_robot

    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = (np.array([0.75, -0.25, 0.755]) + 0.035 * d).astype(np.float32)
    obj = SegmentedObject()
    obj.header.frame_id = "base_link"
    fill_point_cloud2(obj.cloud, build_cloud({"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2]},
                                             frame_id="base_link"))
    obj.labels = (np.arange(500) % 3).tolist()
    sol = ContactSet(robot="movo_right")
    sol.header.frame_id = "base_link"
    robot = load_robot("movo_right")
    joints = robot.joint_positions(robot.neutral())
    sol.joint_state.name, sol.joint_state.position = list(joints), [float(v) for v in joints.values()]
    for y, fy in ((-0.285, 1.0), (-0.215, -1.0)):
        c = Contact(link="right_gripper_finger1_finger_tip_link")
        c.position.x, c.position.y, c.position.z = 0.75, y, 0.755
        c.force.y, c.force.z = fy, 0.98
        sol.contacts.append(c)
    with BagWriter(path) as w:
        w.write(OBJECT_OUT, obj, 10**18)
        w.write(SOLUTION_OUT, sol, 10**18 + 1)
    return path


def test_png_shows_cloud_object_contacts_forces_and_robot(tmp_path):
    import matplotlib.image as mpimg

    out = outputs_bag(tmp_path / "outputs")
    png = tmp_path / "demo.png"
    drawn = write_demo_png(BAG, out, png, title="test")
    assert drawn["object_points"] == 500 and drawn["regions"] == 3 and drawn["contacts"] == 2
    assert drawn["scene_points"] > 10000 and drawn["robot_points"] > 1000
    img = mpimg.imread(png)
    assert img.shape[:2] == (770, 1540)
    rgb = img[..., :3]
    red = (rgb[..., 0] > 0.8) & (rgb[..., 1] < 0.2) & (rgb[..., 2] < 0.2)
    black = rgb.max(axis=-1) < 0.1
    right = np.s_[:, img.shape[1] // 2:]
    assert red[right].sum() > 50         # force arrows in the close-up
    assert black[right].sum() > 50       # contact markers (and text)
