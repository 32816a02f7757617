"""ROS message <-> core conversions for the perception node (and anyone else who needs them).

Import-light: no ROS import at module level. Functions take message instances (and, where
a nested type cannot be reached from an instance, import it lazily), so this module loads
in a ROS-free interpreter and the ROS-free core stays the one implementation:
- PointCloud2 <-> numpy goes through `cloud_io` (validated, duck-typed);
- `fill_point_cloud2`: a `cloud_io.CloudMessage` -> a sensor_msgs/PointCloud2 instance;
- `object_cloud_message`: ObjectCloud -> CloudMessage with x y z normal_x normal_y normal_z
  (float32, unorganised), the layout of SegmentedObject.cloud and SynthesizeContacts.cloud;
- `fill_segmented_object` / `segmented_object_from_msg`: SegmentedObject <-> (ObjectCloud,
  Regions); `regions_from_labels` rebuilds Regions (centroids, mean normals, features) from
  labels, so a receiver gets exactly what `segmentation.segment` returned;
- `fill_markers`: a MarkerArray for RViz: DELETEALL, the object points coloured by region,
  one arrow per region along its mean inward normal (ending on the region centroid).
"""

from __future__ import annotations

import colorsys
from dataclasses import replace
from typing import Any

import numpy as np

from .cloud_io import CloudMessage, build_cloud, cloud_frame_id, read_fields
from .errors import InvalidInput
from .object_cloud import ObjectCloud
from .segmentation import Regions, SegmentationConfig, contact_features

OBJECT_FIELDS = ("x", "y", "z", "normal_x", "normal_y", "normal_z")
# visualization_msgs/Marker constants (stable since ROS 1; no import needed).
ARROW, POINTS, ADD, DELETEALL = 0, 8, 0, 3


def stamp_to_sec(stamp: Any) -> float:
    """builtin_interfaces/Time -> float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def fill_point_cloud2(msg: Any, cloud: CloudMessage) -> Any:
    """Copy a CloudMessage into a sensor_msgs/PointCloud2 instance (header.frame_id too;
    the stamp is left to the caller). Returns msg."""
    from sensor_msgs.msg import PointField

    msg.height, msg.width = int(cloud.height), int(cloud.width)
    msg.fields = [PointField(name=f.name, offset=int(f.offset), datatype=int(f.datatype),
                             count=int(f.count)) for f in cloud.fields]
    msg.is_bigendian = bool(cloud.is_bigendian)
    msg.point_step, msg.row_step = int(cloud.point_step), int(cloud.row_step)
    msg.data = cloud.data
    msg.is_dense = bool(cloud.is_dense)
    if cloud.frame_id:
        msg.header.frame_id = cloud.frame_id
    return msg


def object_cloud_message(cloud: ObjectCloud) -> CloudMessage:
    """ObjectCloud -> float32 CloudMessage x y z normal_x normal_y normal_z (inward), [N]."""
    p = cloud.points.astype(np.float32)
    n = cloud.normals.astype(np.float32)
    arrays = dict(zip(OBJECT_FIELDS, (p[:, 0], p[:, 1], p[:, 2], n[:, 0], n[:, 1], n[:, 2])))
    return build_cloud(arrays, frame_id=cloud.frame)


def object_cloud_from_msg(cloud_msg: Any, com: np.ndarray | None = None,
                          frame: str | None = None) -> ObjectCloud:
    """PointCloud2 with x y z normal_* -> ObjectCloud (rows in message order; every row must
    be finite, so labels stay aligned). Raises InvalidInput."""
    f = read_fields(cloud_msg, OBJECT_FIELDS)
    cols = [np.asarray(f[k], dtype=np.float64).reshape(-1) for k in OBJECT_FIELDS]
    points, normals = np.stack(cols[:3], axis=1), np.stack(cols[3:], axis=1)
    return ObjectCloud.create(points, normals, frame=frame or cloud_frame_id(cloud_msg),
                              com=com)


def regions_from_labels(cloud: ObjectCloud, labels: np.ndarray, num_regions: int | None = None,
                        config: SegmentationConfig = SegmentationConfig()) -> Regions:
    """Regions of `cloud` from per-point labels (the same quantities `segment` computes)."""
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if labels.shape != (cloud.num_points,):
        raise InvalidInput(f"{labels.size} labels for {cloud.num_points} points",
                           labels=int(labels.size), points=cloud.num_points)
    k = int(labels.max()) + 1 if num_regions is None else int(num_regions)
    if labels.size and (labels.min() < 0 or labels.max() >= k):
        raise InvalidInput(f"labels must lie in [0, {k})", min=int(labels.min()),
                           max=int(labels.max()))
    sizes = np.bincount(labels, minlength=k)
    safe = np.maximum(sizes, 1)[:, None]
    centroids = np.stack([np.bincount(labels, cloud.points[:, i], k) for i in range(3)], 1) / safe
    mean_n = np.stack([np.bincount(labels, cloud.normals[:, i], k) for i in range(3)], 1) / safe
    norms = np.linalg.norm(mean_n, axis=1, keepdims=True)
    feats, length = contact_features(cloud, config)
    return Regions(labels=labels, num_regions=k, centroids=centroids,
                   normals=mean_n / np.where(norms > 1e-12, norms, 1.0), sizes=sizes,
                   features=feats, length_scale=length)


def fill_segmented_object(msg: Any, cloud: ObjectCloud, regions: Regions) -> Any:
    """Fill a unicontact_msgs/SegmentedObject instance (header.frame_id = cloud.frame; the
    stamp is the caller's: the source frame's stamp). Returns msg."""
    from unicontact_msgs.msg import ContactRegion

    if regions.labels.shape != (cloud.num_points,):
        raise InvalidInput("regions do not belong to this cloud")
    msg.header.frame_id = cloud.frame
    fill_point_cloud2(msg.cloud, object_cloud_message(cloud))
    msg.cloud.header = msg.header
    msg.labels = regions.labels.astype(np.int32).tolist()
    out = []
    for r in range(regions.num_regions):
        reg = ContactRegion(id=r, num_points=int(regions.sizes[r]))
        reg.centroid.x, reg.centroid.y, reg.centroid.z = map(float, regions.centroids[r])
        reg.mean_normal.x, reg.mean_normal.y, reg.mean_normal.z = map(float, regions.normals[r])
        out.append(reg)
    msg.regions = out
    msg.center_of_mass.x, msg.center_of_mass.y, msg.center_of_mass.z = map(float, cloud.com)
    msg.normals_estimated = bool(cloud.normals_estimated)
    return msg


def fill_scene(msg: Any, scene: Any) -> Any:
    """SegmentedObject's scene fields from a scene.SceneObject: support_plane (a, b, c, d),
    support_outline, obstacles (the clutter, float32 x y z), in the message frame."""
    from geometry_msgs.msg import Point

    msg.support_plane = [float(v) for v in scene.plane]
    msg.support_outline = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                           for p in scene.outline]
    clutter = np.asarray(scene.clutter, dtype=np.float32).reshape(-1, 3)
    fill_point_cloud2(msg.obstacles, build_cloud(
        {"x": clutter[:, 0], "y": clutter[:, 1], "z": clutter[:, 2]},
        frame_id=msg.header.frame_id))
    msg.obstacles.header = msg.header
    return msg


def segmented_object_from_msg(msg: Any) -> tuple[ObjectCloud, Regions]:
    """SegmentedObject -> (ObjectCloud with com = center_of_mass, Regions from the labels)."""
    com = np.array([msg.center_of_mass.x, msg.center_of_mass.y, msg.center_of_mass.z])
    cloud = object_cloud_from_msg(msg.cloud, com=com, frame=msg.header.frame_id or None)
    if msg.normals_estimated and not cloud.normals_estimated:
        cloud = replace(cloud, normals_estimated=True)
    return cloud, regions_from_labels(cloud, np.asarray(msg.labels),
                                      num_regions=len(msg.regions) or None)


def region_colors(num_regions: int) -> np.ndarray:
    """[S, 3] RGB in [0, 1], well separated (golden-ratio hue steps)."""
    return np.array([colorsys.hsv_to_rgb((0.618034 * r) % 1.0, 0.85, 0.95)
                     for r in range(num_regions)])


def fill_markers(array_msg: Any, marker_cls: type, cloud: ObjectCloud, regions: Regions,
                 header: Any, *, point_size: float = 0.005, arrow_length: float = 0.05,
                 lifetime_s: float = 0.0, ns: str = "unicontact") -> Any:
    """MarkerArray: DELETEALL, object points coloured by region (ns '<ns>/object'), one
    arrow per region (ns '<ns>/regions', id = region id). Sizes [m]. Returns array_msg."""
    clear = marker_cls(action=DELETEALL)
    clear.header = header
    pts = marker_cls(type=POINTS, action=ADD, id=0, ns=f"{ns}/object")
    pts.header = header
    pts.pose.orientation.w = 1.0
    pts.scale.x = pts.scale.y = float(point_size)
    pts.lifetime.sec = int(lifetime_s)
    pts.lifetime.nanosec = int(round((lifetime_s % 1.0) * 1e9))
    point_cls, color_cls = type(pts.pose.position), type(pts.color)
    colors = region_colors(regions.num_regions)
    palette = [color_cls(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=1.0) for c in colors]
    pts.points = [point_cls(x=float(x), y=float(y), z=float(z)) for x, y, z in cloud.points]
    pts.colors = [palette[int(label)] for label in regions.labels]
    markers = [clear, pts]
    for r in range(regions.num_regions):
        arrow = marker_cls(type=ARROW, action=ADD, id=r, ns=f"{ns}/regions")
        arrow.header, arrow.lifetime = header, pts.lifetime
        arrow.pose.orientation.w = 1.0
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.1 * arrow_length, 0.2 * arrow_length, 0.0
        end = regions.centroids[r]
        start = end - arrow_length * regions.normals[r]  # inward normal: arrow points in
        arrow.points = [point_cls(x=float(a), y=float(b), z=float(c)) for a, b, c in (start, end)]
        arrow.color = palette[r]
        markers.append(arrow)
    array_msg.markers = markers
    return array_msg
