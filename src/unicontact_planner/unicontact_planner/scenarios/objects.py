"""The fixed, seeded benchmark object and task set (issue 7; procedural shapes only).

Objects (object frame = centre of mass at the origin, a random orientation; largest
bounding-box edge 6-14 cm in the shape's own frame, and at least one edge <= 7.5 cm so that
the smallest hand, the Panda gripper with its 8 cm stroke, can span the object):
    sphere, box, cylinder     exact signed distances
    superquadric              eps1, eps2 in [0.4, 1.3] (boxy to pinched)
    convex                    convex hull of 12-30 random points on an ellipsoid (scipy)
    union                     a non-convex union of 2-3 overlapping primitives (SDF = min)
Centre of mass = the volume centroid of a uniform solid: exact for the symmetric shapes
and the hull (tetrahedra), Monte-Carlo (200k points, fixed seed; ~0.1 mm) for unions.
Signed-distance accuracy: see scenarios/shapes.py.

Clouds (ObjectCloud, com = the true centre of mass = origin):
    uniform   area-uniform surface samples with exact inward normals (default 2048)
    partial   one view from a camera 0.8-1.0 m away: ray cast through Kinect v2 QHD pixels
              (fx = fy = 524.6, movo_facts.md §4.2) by sphere tracing the SDF, so
              self-occlusion is exact; Kinect v2 axial noise along each ray (Fankhauser
              et al. 2015, movo_facts.md §4.3: sigma_z = 1.5 - 0.5 z + 0.3 z^2 +
              0.1 z^1.5 theta^2 / (pi/2 - theta)^2 mm, ~1.3 mm at 0.9 m facing the camera);
              returns at incidence > 70 deg (sigma > 2.3 mm) are dropped (the
              sensor's edge / flying-pixel filters remove them); lateral pixel noise
              is not modelled; at most `n` points (a 6 cm object yields fewer); normals then estimated (estimate_inward_normals with
              the camera as viewpoint).
Wrenches (object frame, torque about the com; unicontact_planner.tasks):
    lift      mass 0.1-0.5 kg against gravity along the object frame's +z
    push      1-5 N along a random horizontal (x-y) direction
    twist     a pure torque 0.02-0.1 N m about a random axis
    combined  lift plus a torque 0.01-0.03 N m about a random axis
Everything is deterministic: object i depends only on (seed, i).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud, estimate_inward_normals
from unicontact_perception.shapes import Box, Cylinder, Sphere, Superquadric

from .. import tasks
from .shapes import ConvexHull, Placed, Union

KINDS = ("sphere", "box", "cylinder", "superquadric", "convex", "union")
TASK_NAMES = ("lift", "push", "twist", "combined")
SIZE_RANGE = (0.06, 0.14)     # [m] largest edge
MAX_NARROW = 0.075            # [m] the narrowest edge stays below this
KINECT_FX = 524.6             # [px] QHD focal length (movo_facts.md §4.2)
CAMERA_DISTANCE = (0.8, 1.0)  # [m]
MAX_INCIDENCE = np.deg2rad(70.0)


def kinect_axial_sigma(depth: np.ndarray, incidence: np.ndarray) -> np.ndarray:
    """Axial noise sigma [m] of Kinect v2 at optical depth [m] and incidence angle [rad]."""
    z, th = np.asarray(depth, float), np.asarray(incidence, float)
    mm = 1.5 - 0.5 * z + 0.3 * z ** 2 + 0.1 * z ** 1.5 * th ** 2 / (np.pi / 2 - th) ** 2
    return 1e-3 * mm


@dataclass(frozen=True)
class BenchObject:
    """A solid in its object frame (com at the origin). signed_distance(p [L,3]) -> [L] m,
    negative inside. size: the largest bounding-box edge [m] in the shape's own frame."""

    name: str
    kind: str
    size: float
    shape: Placed = field(repr=False, compare=False)

    @property
    def signed_distance(self) -> Callable[[np.ndarray], np.ndarray]:
        return self.shape.sdf

    @property
    def com(self) -> np.ndarray:
        return np.zeros(3)

    def uniform_cloud(self, n: int = 2048, seed: int = 0) -> ObjectCloud:
        """`n` area-uniform surface samples with exact inward normals."""
        if int(n) < 1:
            raise InvalidInput(f"cloud size must be >= 1, got {n}", n=n)
        pts, out = self.shape.sample(int(n), np.random.default_rng(seed))
        return ObjectCloud.create(pts, -out, frame="object", com=self.com)

    def partial_cloud(self, n: int = 2048, seed: int = 0, view: np.ndarray | None = None,
                      distance: float | None = None, noise: bool = True,
                      knn: int = 30) -> ObjectCloud:
        """A single-view Kinect-like cloud (see module doc). view: unit direction from the
        object to the camera (random if None); distance [m] (random 0.8-1.0 if None)."""
        rng = np.random.default_rng(seed)
        camera = camera_position(rng, view, distance)
        hits = render_view(self.shape, camera, self.size)
        points = kinect_returns(*hits, rng, n, noise, self.name)
        normals = estimate_inward_normals(points, viewpoint=camera, knn=knn)
        return ObjectCloud.create(points, normals, frame="object", com=self.com,
                                  normals_estimated=True)


def camera_position(rng: np.random.Generator, view: np.ndarray | None = None,
                    distance: float | None = None,
                    distance_range: tuple[float, float] = CAMERA_DISTANCE) -> np.ndarray:
    """A camera position [3] m about the object's centre: direction `view` (uniformly
    random if None) at `distance` (uniform in distance_range if None)."""
    view = rng.normal(size=3) if view is None else np.asarray(view, float)
    view = view / np.linalg.norm(view)
    distance = float(rng.uniform(*distance_range) if distance is None else distance)
    return distance * view


def kinect_returns(points: np.ndarray, true_normals: np.ndarray, ray_dirs: np.ndarray,
                   depth: np.ndarray, rng: np.random.Generator, n: int, noise: bool = True,
                   name: str = "object") -> np.ndarray:
    """What the sensor returns of the ray hits (points [H,3], outward normals [H,3], unit ray
    directions [H,3], optical depths [H] [m]): grazing returns dropped, axial noise along
    each ray, at most n points (seeded subsample). Raises InvalidInput below 10 points."""
    if len(points) < 10:
        raise InvalidInput(f"{name}: only {len(points)} points visible", n=len(points))
    cos_inc = np.einsum("ij,ij->i", -ray_dirs, true_normals)
    incidence = np.arccos(np.clip(cos_inc, -1, 1))
    keep = incidence < MAX_INCIDENCE
    points, ray_dirs, depth, incidence = points[keep], ray_dirs[keep], depth[keep], incidence[keep]
    if noise:
        sigma = kinect_axial_sigma(depth, incidence)
        points = points + rng.normal(size=len(points))[:, None] * sigma[:, None] * ray_dirs
    if len(points) > n:
        points = points[np.sort(rng.choice(len(points), size=int(n), replace=False))]
    return points


def camera_rays(camera: np.ndarray, radius: float, fx: float = KINECT_FX
                ) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions [R,3] (object frame) and camera-frame unit directions [R,3] (z =
    optical axis) of the pixels of a pinhole camera at `camera` [m] looking at the origin,
    only those whose rays pass within `radius` [m] of it (no others can hit an object
    inside that sphere)."""
    dist = float(np.linalg.norm(camera))
    z_axis = -camera / dist
    x_axis = np.cross(z_axis, [0.0, 0.0, 1.0] if abs(z_axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    half_px = int(np.ceil(fx * radius / np.sqrt(dist ** 2 - radius ** 2))) + 1
    u, v = np.meshgrid(np.arange(-half_px, half_px + 1), np.arange(-half_px, half_px + 1))
    d_cam = np.stack([u.ravel() / fx, v.ravel() / fx, np.ones(u.size)], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    dirs = d_cam @ np.stack([x_axis, y_axis, z_axis])   # camera -> object frame
    along = dirs @ -camera
    miss_dist = np.linalg.norm(-camera[None] - along[:, None] * dirs, axis=1)
    near = miss_dist < radius
    return dirs[near], d_cam[near]


def render_view(shape: Placed, camera: np.ndarray, size: float, fx: float = KINECT_FX,
                max_steps: int = 200):
    """Sphere-trace one ray per pixel toward the origin. Returns hit points [H,3], outward
    unit normals [H,3] (SDF gradient), ray directions [H,3] and optical depths [H] [m]."""
    radius = 0.5 * np.sqrt(3.0) * size * 1.05          # bounds the object about its com
    dirs, d_cam = camera_rays(camera, radius, fx)
    along = dirs @ -camera
    miss_dist = np.linalg.norm(-camera[None] - along[:, None] * dirs, axis=1)
    t = along - np.sqrt(radius ** 2 - miss_dist ** 2)   # entry into the bounding sphere
    t_far = along + radius
    active = np.ones(len(t), bool)
    hit = np.zeros(len(t), bool)
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        s = shape.step(camera + t[idx, None] * dirs[idx])
        close = s < 2e-5
        hit[idx[close]] = True
        active[idx[close]] = False
        t[idx[~close]] += np.maximum(s[~close], 1e-5)
        active[idx[t[idx] > t_far[idx]]] = False
    # Bisection on the exact inside test, from the last outside point into the solid.
    idx = np.flatnonzero(hit)
    lo, hi = t[idx] - 1e-4, t[idx] + 3e-3
    through = shape.inside(camera + hi[:, None] * dirs[idx])
    idx, lo, hi = idx[through], lo[through], hi[through]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        inside = shape.inside(camera + mid[:, None] * dirs[idx])
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    points = camera + lo[:, None] * dirs[idx]
    return points, surface_normals(shape, points), dirs[idx], lo * d_cam[idx, 2]


def surface_normals(shape: Placed, points: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """Outward unit normals [L,3] at surface points: central differences of the SDF."""
    grad = np.stack([shape.sdf(points + h * e) - shape.sdf(points - h * e) for e in np.eye(3)], 1)
    return grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)


def _dims(rng: np.random.Generator) -> np.ndarray:
    """Bounding-box edges [m]: largest in SIZE_RANGE, narrowest <= MAX_NARROW."""
    large = rng.uniform(*SIZE_RANGE)
    middle = rng.uniform(0.5, 1.0) * large
    narrow = rng.uniform(0.03, max(0.031, min(MAX_NARROW, middle)))
    return np.array([large, max(middle, narrow), narrow])


def _union_parts(rng: np.random.Generator, scale: float, params: list | None = None):
    """Parts of a random union at `scale`; params (unitless, drawn once) make it rescalable."""
    if params is None:
        params = []
        for k in range(int(rng.integers(2, 4))):
            params.append(dict(kind=str(rng.choice(["box", "cylinder", "sphere"])),
                               dims=rng.uniform(0.45, 1.0, size=3) * (1.0 if k == 0 else 0.7),
                               rot=Rotation.random(random_state=rng).as_matrix(),
                               anchor=rng.normal(size=3)))
    parts: list[Placed] = []
    for k, p in enumerate(params):
        d = scale * p["dims"]
        shape = {"box": lambda: Box(d), "cylinder": lambda: Cylinder(0.5 * d[0], d[2]),
                 "sphere": lambda: Sphere(0.5 * d[0])}[p["kind"]]()
        centre = np.zeros(3)
        if parts:  # centred on the surface of the union so far, so that they overlap
            u = Union(parts)
            pts, _ = u.sample(2000, np.random.default_rng(k))
            a = p["anchor"] / np.linalg.norm(p["anchor"])
            centre = pts[np.argmax(pts @ a)]
        parts.append(Placed(shape, p["rot"], centre))
    return parts, params


def make_object(kind: str, seed: int, name: str | None = None) -> BenchObject:
    """One bench object of `kind` (KINDS), deterministic from `seed`."""
    if kind not in KINDS:
        raise InvalidInput(f"unknown bench object kind '{kind}' (use {KINDS})", kind=kind)
    rng = np.random.default_rng(seed)
    dims = _dims(rng)
    com = np.zeros(3)
    if kind == "sphere":
        local = Sphere(0.5 * rng.uniform(0.06, MAX_NARROW))
    elif kind == "box":
        local = Box(dims)
    elif kind == "cylinder":
        height = dims[0]
        local = Cylinder(0.5 * rng.uniform(0.04, min(MAX_NARROW, height)), height)
    elif kind == "superquadric":
        local = Superquadric(0.5 * dims, rng.uniform(0.4, 1.3), rng.uniform(0.4, 1.3))
    elif kind == "convex":
        # Vertices on a random ellipsoid (blunter edges than Gaussian interior points).
        pts = rng.normal(size=(int(rng.integers(12, 31)), 3))
        pts /= np.linalg.norm(pts, axis=1, keepdims=True)
        pts = (pts - pts.min(0)) / np.ptp(pts, axis=0) * dims   # exact extents = dims
        local = ConvexHull(pts)
        com = local.volume_centroid()
    else:
        parts, params = _union_parts(rng, 1.0)
        extent = Union(parts).extents()
        parts, _ = _union_parts(rng, dims[0] / extent.max(), params)
        local = Union(parts)
        com = local.monte_carlo_centroid(seed=seed)
    R = Rotation.random(random_state=rng).as_matrix()
    shape = Placed(local, R, -R @ com)
    return BenchObject(name=name or f"{kind}_{seed}", kind=kind,
                       size=float(local.extents().max()), shape=shape)


def make_objects(num_objects: int, seed: int = 0) -> list[BenchObject]:
    """Object i has kind KINDS[i % 6] and depends only on (seed, i)."""
    return [make_object(KINDS[i % len(KINDS)], seed * 100_003 + i, f"{KINDS[i % len(KINDS)]}_{i}")
            for i in range(int(num_objects))]


def task_wrench(task_name: str, rng: np.random.Generator) -> np.ndarray:
    """A target wrench [6] (object frame, about the com at the origin) for a task name."""
    com = np.zeros(3)
    if task_name == "lift":
        return tasks.lift(rng.uniform(0.1, 0.5))
    if task_name == "push":
        phi = rng.uniform(0, 2 * np.pi)
        return tasks.push((np.cos(phi), np.sin(phi), 0.0), rng.uniform(1.0, 5.0))
    if task_name == "twist":
        return tasks.turn(rng.normal(size=3), com, rng.uniform(0.02, 0.1), com)
    if task_name == "combined":
        return tasks.lift(rng.uniform(0.1, 0.5)) + tasks.turn(rng.normal(size=3), com,
                                                             rng.uniform(0.01, 0.03), com)
    raise InvalidInput(f"unknown bench task '{task_name}' (use {TASK_NAMES})", task=task_name)


def conic_hull_feasible(points: np.ndarray, normals: np.ndarray, wrench: np.ndarray,
                        mu: float, com=(0.0, 0.0, 0.0), edges: int = 8,
                        max_points: int = 400) -> bool:
    """Can nonnegative friction-cone forces at (a subset of) the points sum to `wrench`?
    A necessary condition for any K-contact solution (LP over polyhedral cone edges)."""
    from scipy.optimize import linprog

    idx = np.random.default_rng(0).permutation(len(points))[:max_points]
    p, n = points[idx] - np.asarray(com, float), normals[idx]
    t1 = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    cols = []
    for a in np.linspace(0, 2 * np.pi, edges, endpoint=False):
        f = n + mu * (np.cos(a) * t1 + np.sin(a) * t2)
        cols.append(np.hstack([f, np.cross(p, f)]))
    A = np.vstack(cols).T
    res = linprog(np.ones(A.shape[1]), A_eq=A, b_eq=np.asarray(wrench, float), bounds=(0, None),
                  method="highs")
    return res.status == 0


def viewable_partial_cloud(obj: BenchObject, wrench: np.ndarray, n: int, seed: int,
                           mu: float = 0.4, max_views: int = 12) -> ObjectCloud:
    """A partial cloud whose visible surface, with its estimated normals, could produce the
    wrench at friction `mu` (below the bench's 0.5, a margin): views are drawn until the
    conic-hull test passes (a single view cannot lift or twist every object: contacts
    would be needed on the hidden side); after max_views, the last view."""
    for k in range(max_views):
        cloud = obj.partial_cloud(n, seed=seed + 7919 * k)
        if conic_hull_feasible(cloud.points, cloud.normals, wrench, mu):
            break
    return cloud


@dataclass(frozen=True)
class BenchTask:
    """One bench task; unpacks as (object, cloud, wrench, task_name)."""

    object: BenchObject
    cloud: ObjectCloud
    wrench: np.ndarray
    task_name: str
    partial: bool
    seed: int

    def __iter__(self):
        return iter((self.object, self.cloud, self.wrench, self.task_name))


def bench_tasks(num_objects: int, seed: int = 0, partial_fraction: float = 0.25,
                num_points: int = 2048) -> list[BenchTask]:
    """One task per object: wrench task TASK_NAMES[(i + i // 6) % 4] (so every kind meets
    every task), a partial cloud (viewable_partial_cloud: a view from which the wrench is
    plausible) for round(partial_fraction * num_objects) of them."""
    if not 0.0 <= partial_fraction <= 1.0:
        raise InvalidInput(f"partial_fraction must be in [0, 1], got {partial_fraction}")
    objects = make_objects(num_objects, seed)
    order = np.random.default_rng(seed).permutation(len(objects))
    partial = set(order[: int(round(partial_fraction * len(objects)))].tolist())
    out = []
    for i, obj in enumerate(objects):
        task_seed = seed * 100_003 + i
        rng = np.random.default_rng([task_seed, 1])
        name = TASK_NAMES[(i + i // len(KINDS)) % len(TASK_NAMES)]
        wrench = task_wrench(name, rng)
        cloud = (viewable_partial_cloud(obj, wrench, num_points, task_seed) if i in partial
                 else obj.uniform_cloud(num_points, seed=task_seed))
        out.append(BenchTask(obj, cloud, wrench, name, i in partial, task_seed))
    return out
