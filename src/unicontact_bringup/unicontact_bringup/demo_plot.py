"""The demo figure (matplotlib, Agg): what the graph saw and what it planned, in base_link.

Left: the Kinect cloud (input bag, first frame, transformed with the head chain of the
bag's /joint_states), the robot at its solution (RobotModel link samples at the solution
joints), the object. Right: close-up of the segmented object coloured by contact region,
the contacts (black) and the force arrows (red, scaled), viewed from the camera's side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


VIEW_BOX = ((0.0, -0.7, 0.45), (1.4, 0.7, 1.35))  # [m] base_link: MOVO's front table-top


def _scene_cloud(bag: Path, max_points: int = 30000):
    from unicontact_perception.cloud_io import cloud_frame_id, cloud_to_xyz, read_fields
    from unicontact_perception.scene import camera_pose_in_base

    from .bags.bagio import BagReader
    from .bags.scene_bag import CLOUD_TOPIC

    reader = BagReader(bag)
    head = {"linear_joint": 0.0, "pan_joint": 0.0, "tilt_joint": 0.0}
    for m in reader.messages(topics=["/joint_states"]):
        js = m.deserialize()
        head.update({k: v for k, v in zip(js.name, js.position) if k in head})
        break
    for m in reader.messages(topics=[CLOUD_TOPIC]):
        msg = m.deserialize()
        xyz = cloud_to_xyz(msg, organised=False, remove_nans=True)
        rgb = read_fields(msg, ["rgb"])["rgb"].reshape(-1)
        finite = np.all(np.isfinite(cloud_to_xyz(msg, organised=False)), axis=1)
        rgb = rgb[finite].view(np.uint32)
        T = camera_pose_in_base(cloud_frame_id(msg), head["linear_joint"], head["pan_joint"],
                                head["tilt_joint"])
        base = xyz @ T[:3, :3].T + T[:3, 3]
        colour = np.stack([(rgb >> 16) & 255, (rgb >> 8) & 255, rgb & 255], axis=1) / 255.0
        keep = np.all((base >= VIEW_BOX[0]) & (base <= VIEW_BOX[1]), axis=1)  # no floor, walls
        base, colour = base[keep], colour[keep]
        idx = np.random.default_rng(0).choice(len(base), min(max_points, len(base)), replace=False)
        return base[idx], colour[idx]
    return np.zeros((0, 3)), np.zeros((0, 3))


def _outputs(outputs: Path):
    from .bags.bagio import BagReader
    from .bags.replay import OBJECT_OUT, SOLUTION_OUT

    obj = sol = None
    for m in BagReader(outputs).messages(topics=[OBJECT_OUT, SOLUTION_OUT]):
        if m.topic == OBJECT_OUT:
            obj = m.deserialize()
        else:
            sol = m.deserialize()
    return obj, sol


def _robot_points(solution, max_points: int = 6000) -> np.ndarray:
    from unicontact_planner.robots import load_robot

    joints = dict(zip(solution.joint_state.name, solution.joint_state.position))
    # MOVO arm models lock torso and head at the values the planner used (in joint_state)
    locked = {k: joints[k] for k in ("linear_joint", "pan_joint", "tilt_joint") if k in joints}
    robot = load_robot(solution.robot, locked_joints=locked or None)
    q = robot.configuration_from({k: v for k, v in joints.items() if k in robot.joint_names})
    s = robot.link_samples
    idx = np.random.default_rng(0).choice(len(s.points), min(max_points, len(s.points)),
                                          replace=False)
    return robot.point_positions(q, s.frame_ids[idx], s.points[idx])


def _equal_axes(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def write_demo_png(input_bag: Path, outputs: Path, png: Path, title: str = "") -> dict:
    """Draw the figure; returns what it drew (counts) for the caller's log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from unicontact_perception.cloud_io import read_fields

    from .bags.bagio import BagReader  # noqa: F401  (import check before plotting)

    scene, colour = _scene_cloud(input_bag)
    obj, sol = _outputs(outputs)
    fig = plt.figure(figsize=(14, 7), dpi=110)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(*scene.T, c=colour, s=0.3, depthshade=False)
    drawn = {"scene_points": int(len(scene))}
    pts = None
    if obj is not None:
        f = read_fields(obj.cloud, ["x", "y", "z"])
        pts = np.stack([f["x"], f["y"], f["z"]], axis=-1).reshape(-1, 3).astype(float)
        labels = np.asarray(obj.labels, dtype=int)
        drawn["object_points"], drawn["regions"] = int(len(pts)), int(labels.max() + 1)
    if sol is not None and sol.contacts:
        robot = _robot_points(sol)
        robot = robot[np.all((robot >= VIEW_BOX[0]) & (robot <= VIEW_BOX[1]), axis=1)]
        ax.scatter(*robot.T, c="0.25", s=0.4, depthshade=False, label=f"{sol.robot} at solution")
        drawn["robot_points"] = int(len(robot))
    ax.view_init(elev=25, azim=-150)
    _equal_axes(ax, np.array(VIEW_BOX))
    ax.set_title("Kinect cloud (base_link) and the robot at its solution", fontsize=10)
    if sol is not None and sol.contacts:
        ax.legend(loc="upper left", fontsize=8, markerscale=10)
    bx = fig.add_subplot(1, 2, 2, projection="3d")
    if pts is not None:
        cmap = matplotlib.colormaps["tab20"]
        bx.scatter(*pts.T, c=cmap(labels % 20), s=4, depthshade=False)
    if sol is not None and sol.contacts:
        p = np.array([[c.position.x, c.position.y, c.position.z] for c in sol.contacts])
        fv = np.array([[c.force.x, c.force.y, c.force.z] for c in sol.contacts])
        scale = 0.05 / max(np.linalg.norm(fv, axis=1).max(), 1e-9)  # longest arrow 5 cm
        bx.scatter(*p.T, c="k", s=60, depthshade=False, label="contacts")
        bx.quiver(*p.T, *(fv * scale).T, color="red", linewidth=2, arrow_length_ratio=0.25,
                  label=f"forces (longest {np.linalg.norm(fv, axis=1).max():.2f} N)")
        for c, q in zip(sol.contacts, p):
            bx.text(*q, f" {c.link.replace('right_gripper_', '').replace('left_gripper_', '')}",
                    fontsize=7)
        bx.legend(loc="upper left", fontsize=8)
        drawn["contacts"] = int(len(p))
        bx.set_title(f"object, {drawn.get('regions', 0)} contact regions, contacts and forces; "
                     f"residual {sol.force_error:.1e} N / {sol.torque_error:.1e} N m", fontsize=10)
    if pts is not None:
        _equal_axes(bx, np.concatenate([pts, pts.mean(0) + [[0.06, 0.06, 0.06], [-0.06, -0.06, -0.06]]]))
    bx.view_init(elev=30, azim=-160)
    fig.suptitle(title or "unicontact demo", fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.95))  # room for the suptitle
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return drawn
