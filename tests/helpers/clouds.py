"""Object clouds with exact inward normals and a synthetic Kinect table-top scene.

Shapes (re-exported from unicontact_perception.shapes; each returns (points [N, 3] m,
inward unit normals [N, 3]), deterministic given rng):
    sphere_cloud(n, radius, center, rng)         box_cloud(n, size, center, rng)
    cylinder_cloud(n, radius, height, center, rng)
    superquadric_cloud(n, axes, eps1, eps2, center, rng)
object_cloud(kind, n, rng, **shape_kwargs) -> ObjectCloud with com = the shape centre.

kinect_tabletop_scene(...) -> KinectScene: a box on a table seen by MOVO's head Kinect,
rendered by unicontact_perception.kinect_model (Open3D ray casting through a QHD pinhole
camera, movo_facts.md §4.2); organised camera-frame cloud with NaN where a ray hits
nothing, optional constant axial noise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.shapes import (SHAPES, box_cloud, cylinder_cloud, sphere_cloud,
                                          superquadric_cloud)

__all__ = ["sphere_cloud", "box_cloud", "cylinder_cloud", "superquadric_cloud",
           "object_cloud", "KinectScene", "kinect_tabletop_scene", "head_camera_pose",
           "QHD_INTRINSICS"]

QHD_INTRINSICS = {"width": 960, "height": 540, "fx": 524.6, "fy": 524.6, "cx": 472.2,
                  "cy": 264.2}
RGB_OPTICAL_AT_ZERO = (0.310, -0.095, 1.061)  # movo_facts.md §3.4 derived table [m]


def object_cloud(kind: str = "sphere", n: int = 512, rng: int | np.random.Generator = 0,
                 frame: str = "object", **shape_kwargs) -> ObjectCloud:
    """ObjectCloud of a procedural shape; com = the shape centre (uniform solid)."""
    points, normals = SHAPES[kind](n, rng=rng, **shape_kwargs)
    center = np.asarray(shape_kwargs.get("center", (0.0, 0.0, 0.0)), dtype=float)
    return ObjectCloud.create(points, normals, frame=frame, com=center)


def head_camera_pose(pitch_down: float = 0.7,
                     position: tuple[float, float, float] = RGB_OPTICAL_AT_ZERO) -> np.ndarray:
    """4x4 optical-frame pose in base_link, composed by hand: the zero-pose axes (optical
    z -> +x, x -> -y, y -> -z) pitched down by `pitch_down` [rad] about base -y."""
    z = np.array([np.cos(pitch_down), 0.0, -np.sin(pitch_down)])
    x = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = position
    return T


@dataclass(frozen=True)
class KinectScene:
    """points [H, W, 3] float32 camera optical frame (NaN = no return); box_mask [H, W]
    pixels on the box; camera_pose 4x4 in base_link; the box as built (base_link)."""

    points: np.ndarray
    box_mask: np.ndarray
    camera_pose: np.ndarray
    box_size: np.ndarray
    box_center: np.ndarray
    table_height: float


def kinect_tabletop_scene(box_size=(0.16, 0.10, 0.12), box_xy=(0.80, -0.10),
                          box_yaw: float = 0.0, table_height: float = 0.72,
                          table_size=(0.8, 1.4), table_xy=(1.0, 0.0),
                          extra_box: tuple | None = None,
                          camera_pose: np.ndarray | None = None, noise_std: float = 0.0,
                          rng: int | np.random.Generator = 0, intrinsics=QHD_INTRINSICS
                          ) -> KinectScene:
    """Render the scene (sizes [m]) with unicontact_perception.kinect_model (no floor,
    constant axial noise noise_std [m], no lateral noise or flying pixels); the box stands
    on the table top at box_xy. extra_box = (size, xy): a second box (a distractor)."""
    from unicontact_perception import kinect_model as km

    T = head_camera_pose() if camera_pose is None else np.asarray(camera_pose, float)
    items = [km.SceneItem("box", tuple(box_size), tuple(box_xy), yaw=box_yaw)]
    if extra_box is not None:
        size, xy = extra_box
        items.append(km.SceneItem("box", tuple(size), tuple(xy)))
    scene = km.TableScene(items=tuple(items), table_height=table_height,
                          table_size=tuple(table_size), table_xy=tuple(table_xy), floor=False)
    cam = km.Intrinsics(**intrinsics, frame="kinect2_rgb_optical_frame")
    noise = replace(km.NoiseModel.off(), axial_std=noise_std or None)
    frame = km.render(scene, cam, T, noise, rng)
    return KinectScene(points=frame.points, box_mask=frame.item_mask(0), camera_pose=T,
                       box_size=np.asarray(box_size, float),
                       box_center=items[0].center(table_height), table_height=float(table_height))
