"""MOVO's head Kinect v2 as a sensor model: table-top scenes rendered as organised clouds.

ROS-free (numpy + Open3D RaycastingScene). Used by the scene-bag generator, the demo and
the tests (tests/helpers/clouds.kinect_tabletop_scene is a thin wrapper).

Geometry (movo_facts.md): pinhole intrinsics of §4.2 at QHD 960x540 (colour optical
frame, HD K halved, serial 007260663847) or SD 512x424 (IR optical frame, factory IR K);
camera pose from the URDF chain (scene.camera_pose_in_base: torso, pan, tilt) or given.
Points are in the camera optical frame (z forward, x right, y down); NaN = no return.

Depth noise (§4.3, Fankhauser et al. ICAR 2015 via a re-implementation):
  axial   sigma_z [mm] = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^1.5 theta^2 / (pi/2 - theta)^2
          (z [m] optical depth, theta the incidence angle between ray and surface normal),
          applied along the ray;
  lateral sigma_L = 1.6 px: each pixel's depth comes from a ray cast through a jittered
          image position, the point is back-projected through the pixel centre (as
          depth_image_proc does), so edges fray the way a real ToF sensor's do;
  quantisation: depth rounded to 1 mm (kinect2_bridge's 16UC1 depth images);
  flying pixels: at depth discontinuities a fraction of the pixels return a depth between
          the fore- and background (mixed ToF returns), on the pixel's ray;
  no return: ray misses, depth outside [min_depth, max_depth] (MOVO's bridge clips at
          0.1-12 m), grazing incidence above max_incidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InvalidInput
from .scene import camera_pose_in_base


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera [px]; frame = the optical frame the cloud is expressed in."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    frame: str

    def as_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


# movo_facts.md §4.2, example serial 007260663847 (QHD = HD colour K / 2; SD = factory IR K).
QHD = Intrinsics(960, 540, 524.6, 524.6, 472.2, 264.2, "movo_camera_color_optical_frame")
SD = Intrinsics(512, 424, 363.03, 363.14, 256.16, 204.38, "movo_camera_ir_optical_frame")
RESOLUTIONS = {"qhd": QHD, "sd": SD}


@dataclass(frozen=True)
class SceneItem:
    """One procedural object standing on the table. shape: box | cylinder | sphere |
    superquadric; dims [m]: box (sx, sy, sz), cylinder (radius, height), sphere (radius,),
    superquadric (a, b, c, eps1, eps2); xy [m] base_link; yaw [rad]; rgb 0..255."""

    shape: str
    dims: tuple
    xy: tuple[float, float]
    yaw: float = 0.0
    rgb: tuple[int, int, int] = (200, 60, 40)

    def half_height(self) -> float:
        d = self.dims
        if self.shape == "box":
            return d[2] / 2
        if self.shape == "cylinder":
            return d[1] / 2
        return d[0] if self.shape == "sphere" else d[2]  # superquadric: semi-axis c

    def center(self, table_height: float) -> np.ndarray:
        return np.array([self.xy[0], self.xy[1], table_height + self.half_height()])


@dataclass(frozen=True)
class TableScene:
    """A table (top at table_height [m], size x/y [m], centre xy in base_link), items on
    it, and optionally the floor (z = 0)."""

    items: tuple[SceneItem, ...] = ()
    table_height: float = 0.72
    table_size: tuple[float, float] = (0.8, 1.4)
    table_xy: tuple[float, float] = (1.0, 0.0)
    floor: bool = True
    table_rgb: tuple[int, int, int] = (150, 110, 70)
    floor_rgb: tuple[int, int, int] = (110, 110, 110)


@dataclass(frozen=True)
class NoiseModel:
    axial: bool = True
    axial_std: float | None = None  # [m] constant axial sigma instead of Fankhauser's
    lateral_px: float = 1.6         # [px] sigma of the lateral jitter; 0 = off
    flying_fraction: float = 0.3    # share of edge pixels that fly
    edge_jump: float = 0.04         # [m] neighbour depth step that makes an edge
    min_depth: float = 0.1          # [m] MOVO's kinect2_bridge clip (movo_facts §1.1)
    max_depth: float = 12.0         # [m]
    max_incidence: float = np.deg2rad(82.0)  # [rad] grazing rays return nothing
    depth_quantum: float = 0.001    # [m] depth image resolution (16UC1 mm); 0 = none

    @staticmethod
    def off() -> "NoiseModel":
        return NoiseModel(axial=False, lateral_px=0.0, flying_fraction=0.0, min_depth=0.0,
                          max_depth=np.inf, max_incidence=np.pi / 2, depth_quantum=0.0)


@dataclass(frozen=True)
class KinectFrame:
    """points [H, W, 3] float32 optical frame (NaN = no return); rgb [H, W] uint32
    0x00RRGGBB; labels [H, W] int (-1 none, 0 floor, 1 table, 2 + i item i);
    depth [H, W] [m] optical z; camera_pose 4x4 in base_link; the scene it shows."""

    points: np.ndarray
    rgb: np.ndarray
    labels: np.ndarray
    depth: np.ndarray
    camera_pose: np.ndarray
    intrinsics: Intrinsics
    scene: TableScene = field(repr=False)

    def item_mask(self, index: int) -> np.ndarray:
        return self.labels == 2 + index


def axial_sigma(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Fankhauser axial noise sigma [m] for optical depth z [m] and incidence theta [rad]."""
    z = np.asarray(z, float)
    theta = np.clip(np.asarray(theta, float), 0.0, np.pi / 2 - 1e-3)
    mm = 1.5 - 0.5 * z + 0.3 * z ** 2 + 0.1 * z ** 1.5 * theta ** 2 / (np.pi / 2 - theta) ** 2
    return 1e-3 * mm


def item_mesh(item: SceneItem, table_height: float):
    """Open3D legacy TriangleMesh of an item, placed (base_link)."""
    import open3d as o3d

    d = [float(v) for v in item.dims]
    if item.shape == "box":
        mesh = o3d.geometry.TriangleMesh.create_box(*d[:3])
        mesh.translate(-0.5 * np.asarray(d[:3]))
    elif item.shape == "cylinder":
        mesh = o3d.geometry.TriangleMesh.create_cylinder(d[0], d[1], resolution=48, split=2)
    elif item.shape == "sphere":
        mesh = o3d.geometry.TriangleMesh.create_sphere(d[0], resolution=32)
    elif item.shape == "superquadric":
        mesh = _superquadric_mesh(*d[:5])
    else:
        raise InvalidInput(f"unknown scene item shape '{item.shape}'", shape=item.shape)
    c, s = np.cos(item.yaw), np.sin(item.yaw)
    mesh.rotate(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), center=np.zeros(3))
    mesh.translate(item.center(table_height))
    return mesh


def _superquadric_mesh(a: float, b: float, c: float, e1: float, e2: float, n: int = 64):
    """Parametric superellipsoid surface (same implicit function as shapes.Superquadric)."""
    import open3d as o3d

    def spow(x, e):
        return np.sign(x) * np.abs(x) ** e

    eta = np.linspace(-np.pi / 2, np.pi / 2, n)
    om = np.linspace(-np.pi, np.pi, 2 * n, endpoint=False)
    E, O = np.meshgrid(eta, om, indexing="ij")
    v = np.stack([a * spow(np.cos(E), e1) * spow(np.cos(O), e2),
                  b * spow(np.cos(E), e1) * spow(np.sin(O), e2),
                  c * spow(np.sin(E), e1)], axis=-1).reshape(-1, 3)
    m = 2 * n
    tris = []
    for i in range(n - 1):
        for j in range(m):
            p, q = i * m + j, i * m + (j + 1) % m
            tris += [(p, q, q + m), (p, q + m, p + m)]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                     o3d.utility.Vector3iVector(np.array(tris)))
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerated_triangles()
    return mesh


def _slab(size: Sequence[float], center: Sequence[float]):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(np.asarray(center, float) - 0.5 * np.asarray(size, float))
    return mesh


def default_camera_pose(intrinsics: Intrinsics = QHD, torso: float = 0.0, pan: float = 0.0,
                        tilt: float = -0.6) -> np.ndarray:
    """Camera optical-frame pose in base_link from the head joints (tilt < 0 looks down)."""
    return camera_pose_in_base(intrinsics.frame, torso, pan, tilt)


def render(scene: TableScene, intrinsics: Intrinsics = QHD,
           camera_pose: np.ndarray | None = None, noise: NoiseModel = NoiseModel(),
           rng: int | np.random.Generator = 0) -> KinectFrame:
    """Ray cast the scene through the Kinect model (module doc)."""
    import open3d as o3d

    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    T = default_camera_pose(intrinsics) if camera_pose is None else np.asarray(camera_pose, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInput("camera_pose must be a finite 4x4 matrix")
    rc = o3d.t.geometry.RaycastingScene()
    t_mesh = o3d.t.geometry.TriangleMesh.from_legacy
    ids = {}
    if scene.floor:
        ids[rc.add_triangles(t_mesh(_slab((12.0, 12.0, 0.02), (0.0, 0.0, -0.01))))] = 0
    thick = 0.04
    ids[rc.add_triangles(t_mesh(_slab((*scene.table_size, thick),
                                      (*scene.table_xy, scene.table_height - thick / 2))))] = 1
    for i, item in enumerate(scene.items):
        ids[rc.add_triangles(t_mesh(item_mesh(item, scene.table_height)))] = 2 + i
    w, h = intrinsics.width, intrinsics.height
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uj, vj = u, v
    if noise.lateral_px > 0:
        uj = u + g.normal(0.0, noise.lateral_px, size=u.shape)
        vj = v + g.normal(0.0, noise.lateral_px, size=v.shape)
    # Ray direction with unit optical z: a hit at ray parameter t has depth z = t.
    d_cam = np.stack([(uj - intrinsics.cx) / intrinsics.fx, (vj - intrinsics.cy) / intrinsics.fy,
                      np.ones_like(uj)], axis=-1)
    d_base = d_cam @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], d_base.shape), d_base], axis=-1)
    hit = rc.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)))
    depth = hit["t_hit"].numpy().reshape(h, w).astype(np.float64)
    geom = hit["geometry_ids"].numpy().reshape(h, w)
    normals = hit["primitive_normals"].numpy().reshape(h, w, 3).astype(np.float64)
    valid = np.isfinite(depth)
    lut = np.full(max(ids) + 2 if ids else 1, -1, dtype=int)
    for gid, label in ids.items():
        lut[gid] = label
    labels = np.where(valid, lut[np.where(valid, geom, len(lut) - 1)], -1)
    ray_unit = d_base / np.linalg.norm(d_base, axis=-1, keepdims=True)
    cos_inc = np.abs(np.einsum("hwk,hwk->hw", normals, ray_unit))
    theta = np.arccos(np.clip(cos_inc, 0.0, 1.0))
    if noise.axial or noise.axial_std:
        sigma = (axial_sigma(np.where(valid, depth, 1.0), theta) if noise.axial_std is None
                 else noise.axial_std)
        depth = depth + np.where(valid, g.normal(size=depth.shape) * sigma, 0.0)
    if noise.flying_fraction > 0:
        depth = _flying_pixels(depth, valid, noise, g)
    valid &= (depth >= noise.min_depth) & (depth <= noise.max_depth) & (theta <= noise.max_incidence)
    depth = np.where(valid, depth, np.nan)
    labels = np.where(valid, labels, -1)
    if noise.depth_quantum > 0:  # kinect2_bridge publishes 16UC1 millimetres
        depth = np.round(depth / noise.depth_quantum) * noise.depth_quantum
    # depth_image_proc back-projects the pixel centre (u, v) with the registered depth, so
    # the lateral jitter shows up as depth taken from a neighbouring ray, as on the sensor.
    pixel_rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                           np.ones_like(u)], axis=-1)
    points = (pixel_rays * depth[..., None]).astype(np.float32)
    colours = [scene.floor_rgb, scene.table_rgb] + [it.rgb for it in scene.items]
    packed = np.array([(r << 16) | (gg << 8) | b for r, gg, b in colours], dtype=np.uint32)
    rgb = np.where(labels >= 0, packed[np.maximum(labels, 0)], 0).astype(np.uint32)
    return KinectFrame(points=points, rgb=rgb, labels=labels, depth=depth, camera_pose=T,
                       intrinsics=intrinsics, scene=scene)


def _flying_pixels(depth: np.ndarray, valid: np.ndarray, noise: NoiseModel,
                   g: np.random.Generator) -> np.ndarray:
    """Mixed returns at depth edges: depth between the pixel's and its farthest-differing
    4-neighbour's (a miss counts as far background, max_depth)."""
    far = np.where(valid, depth, min(noise.max_depth, 12.0))
    pad = np.pad(far, 1, mode="edge")
    neigh = np.stack([pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]])
    step = neigh - far[None]
    k = np.argmax(np.abs(step), axis=0)
    jump = np.take_along_axis(step, k[None], axis=0)[0]
    edge = valid & (np.abs(jump) > noise.edge_jump)
    fly = edge & (g.uniform(size=depth.shape) < noise.flying_fraction)
    mix = g.uniform(0.1, 0.9, size=depth.shape)
    return np.where(fly, far + mix * jump, depth)


def tabletop_scene(target: SceneItem, distractors: Sequence[SceneItem] = (),
                   **table) -> TableScene:
    """Convenience: the target first (label 2), then distractors."""
    return TableScene(items=(target, *distractors), **table)
