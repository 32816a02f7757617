"""Signed distance of the object (and the scene around it) on a grid, for the batched IK.

Built once per cloud: the potential field's reading P(x) (ik/potential_field.py: the distance
behind the tangent plane of the nearest cloud point, with Hoppe's validity test on closed
clouds) is evaluated on a regular grid over the cloud's box grown by `margin`, and stored as
d = -P (positive outside, negative inside) with its central-difference gradient. Lookups are
trilinear in torch, so B x L link samples cost one gather per corner.

Single views: the plain reading of an open cloud puts every point behind the visible patch
inside (P > 0 there): unseen space is not free space. Points beyond `reach` of the surface
read as `reach` away (the potential field's truncation); outside the grid they read as
`far` with zero gradient, which only the batch sees: the pipeline's acceptance re-checks
every result with the exact potential field.

Obstacles (a fixed-base arm on a table): a support plane n.x + c >= 0 (free side) and scene
points; `EnvironmentSDF` is the minimum of the object's and the obstacles' distances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from unicontact_perception.errors import InvalidInput
from unicontact_perception.scene_steps import support_box

from .potential_field import PotentialField

DEFAULT_MARGIN = 0.015     # [m] grid beyond the cloud box: farther links read free
MIN_SPACING = 2.0e-3       # [m]
MAX_CELLS_PER_AXIS = 40    # finer grids cost more to build than the batch gains
MAX_SCENE_CELLS_PER_AXIS = 64


def disc_distance(height, lateral, radius: float, thickness: float):
    """Signed distance [m] of points at `height` above a disc's top face and `lateral` from
    its axis to the solid disc (top at height 0, bottom at -thickness, `radius` [m]); numpy
    or torch arrays alike."""
    lib = torch if isinstance(height, torch.Tensor) else np
    vertical = abs(height + 0.5 * thickness) - 0.5 * thickness
    radial = lateral - radius
    zero = 0.0 * vertical
    inside = lib.minimum(lib.maximum(vertical, radial), zero)
    outside = lib.sqrt(lib.maximum(vertical, zero) ** 2 + lib.maximum(radial, zero) ** 2)
    return inside + outside


def box_distance(local, half, lib=np):
    """Signed distance [m] of points `local` [..., 3] (in the box's frame, centre 0) to a
    solid box of half extents `half` [3] [m]; numpy or torch alike."""
    q = lib.abs(local) - half
    zero = 0.0 * q
    outside = lib.sqrt((lib.maximum(q, zero) ** 2).sum(-1))
    inside = lib.minimum(q.max(-1) if lib is np else q.max(-1).values, zero[..., 0])
    return outside + inside


def box_gradient(local: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Gradient [..., 3] (box frame) of box_distance at `local` [..., 3]."""
    q = local.abs() - half
    sign = torch.where(local >= 0, 1.0, -1.0).to(local.dtype)
    excess = q.clamp_min(0)
    norm = torch.linalg.norm(excess, dim=-1, keepdim=True)
    outside = sign * excess / norm.clamp_min(1e-12)
    inside = sign * torch.nn.functional.one_hot(q.argmax(-1), 3).to(local.dtype)
    return torch.where(norm > 0, outside, inside)


@dataclass(frozen=True)
class Obstacles:
    """Scene geometry to keep the robot clear of, in the object/cloud frame.

    support_plane: (normal [3] unit, offset [m]) with n.x + offset >= 0 the free side, or
    None. It stands for a table top: a solid disc `support_thickness` [m] thick below the
    plane and `support_radius` [m] in radius (measured in the plane) around
    `support_centre` [3] [m] (the object), read as the disc's exact signed distance, so a
    link inside it is pushed out the nearest way (up, down or sideways) and an arm cannot
    reach up through the table; beyond the disc it is no obstacle.
    support_box: (half extents [3], rotation [3x3] (columns: the box axes), centre [3])
    [m] of the table itself when its outline is known (perception's support_outline; the
    box unicontact_control checks the motion against, grown by the clearance): then the
    support is that box instead of the disc.
    points: [M, 3] scene points (table, clutter) [m], empty for none; radius [m]: the
    clearance each scene point claims around it.
    """

    support_plane: tuple[np.ndarray, float] | None = None
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radius: float = 0.005
    support_centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    support_radius: float = 0.4
    support_thickness: float = 0.25
    support_box: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def plane_distance(self, world: np.ndarray) -> np.ndarray:
        """Signed distance [L] [m] of world points [L, 3] to the support (its box, else its
        disc; < 0: inside)."""
        if self.support_box is not None:
            half, R, centre = self.support_box
            return box_distance((np.asarray(world) - centre) @ R, half)
        n, c = self.support_plane
        height = world @ n + c
        offset = world - self.support_centre
        lateral = np.linalg.norm(offset - np.outer(offset @ n, n), axis=1)
        return disc_distance(height, lateral, self.support_radius, self.support_thickness)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(pts)):
            raise InvalidInput("obstacle points contain NaN/inf")
        object.__setattr__(self, "points", pts)
        if self.support_plane is not None:
            n, c = self.support_plane
            n = np.asarray(n, dtype=float).reshape(3)
            norm = np.linalg.norm(n)
            if not (np.isfinite(norm) and norm > 1e-9 and np.isfinite(c)):
                raise InvalidInput("support plane needs a finite non-zero normal and offset",
                                   plane=[*n.tolist(), c])
            object.__setattr__(self, "support_plane", (n / norm, float(c) / norm))
        if not self.radius >= 0:
            raise InvalidInput(f"obstacle radius must be >= 0, got {self.radius}")
        centre = np.asarray(self.support_centre, dtype=float).reshape(3)
        if not (np.all(np.isfinite(centre)) and self.support_radius > 0
                and self.support_thickness > 0):
            raise InvalidInput("support slab needs a finite centre and radius, thickness > 0")
        object.__setattr__(self, "support_centre", centre)
        if self.support_box is not None:
            half, R, box_centre = (np.asarray(a, dtype=float) for a in self.support_box)
            if not (half.shape == (3,) and R.shape == (3, 3) and box_centre.shape == (3,)
                    and np.all(np.isfinite(half)) and np.all(half > 0) and np.all(
                        np.isfinite(box_centre)) and np.allclose(R.T @ R, np.eye(3), atol=1e-6)):
                raise InvalidInput("support box needs half extents > 0 [3], a rotation and a "
                                   "finite centre")
            if self.support_plane is None:
                raise InvalidInput("a support box needs its support plane")
            object.__setattr__(self, "support_box", (half, R, box_centre))

    @property
    def empty(self) -> bool:
        return self.support_plane is None and len(self.points) == 0


SCENE_CLEARANCE = 0.01  # [m] kept from the scene: joint_command_node refuses 5 mm, plus sampling
SUPPORT_BOX_THICKNESS = 0.04  # [m] the table top's depth, as unicontact_control models it


def scene_obstacles(plane, points, centre, clearance: float = SCENE_CLEARANCE,
                    outline=None) -> Obstacles | None:
    """Obstacles from a scene as perception reports it (SegmentedObject's scene fields),
    keeping the robot `clearance` [m] from it: the support plane raised by the clearance,
    every scene point claiming it as its radius.

    plane: (a, b, c, d) [4] with a x + b y + c z + d = 0 [m] and (a, b, c) toward the free
    side, or empty; points: [M, 3] scene points [m] (clutter), possibly empty; centre [3]
    [m]: the object, centre of the support disc (Obstacles); outline: [P, 3] the support's
    convex footprint [m] (P >= 3: the table is the box under it, as unicontact_control
    checks, grown by the clearance; else the disc). None when plane and points are empty.
    InvalidInput on a malformed plane, non-finite points, or an object below the plane
    (a plane whose normal points into the table)."""
    plane = np.asarray(plane, dtype=float).reshape(-1)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    centre = np.asarray(centre, dtype=float).reshape(3)
    if not (np.isfinite(clearance) and clearance >= 0):
        raise InvalidInput(f"scene clearance must be >= 0 [m], got {clearance}")
    if plane.size == 0 and len(points) == 0:
        return None
    support = box = None
    if plane.size:
        norm = np.linalg.norm(plane[:3]) if plane.size == 4 else np.nan
        if not (plane.size == 4 and np.all(np.isfinite(plane)) and 0.5 < norm < 2.0):
            raise InvalidInput("support_plane must be (a, b, c, d): 4 finite numbers with a "
                               f"unit normal, got {plane.tolist()}")
        n, d = plane[:3] / norm, plane[3] / norm
        if centre @ n + d < -clearance:
            raise InvalidInput(f"the object (centre {np.round(centre, 4).tolist()} m) lies "
                               f"{-(centre @ n + d):.3f} m below the support plane: its "
                               "normal must point to the free side", plane=plane.tolist())
        support = (n, d - clearance)
        box = _grown_support_box(np.r_[n, d], outline, clearance)
    return Obstacles(support_plane=support, points=points, radius=float(clearance),
                     support_centre=centre, support_box=box)


def _grown_support_box(plane: np.ndarray, outline, clearance: float):
    """The support's box under `outline` [P, 3] (perception's support_box), grown by the
    clearance [m]; None for fewer than 3 outline points or a degenerate (flat) outline."""
    outline = np.zeros((0, 3)) if outline is None else np.asarray(outline, float).reshape(-1, 3)
    if len(outline) < 3:
        return None
    if not np.all(np.isfinite(outline)):
        raise InvalidInput("support_outline has non-finite points")
    half, R, centre = support_box(plane, outline, SUPPORT_BOX_THICKNESS)
    return (half + clearance, R, centre) if np.min(half[:2]) > 1e-6 else None


def transform_scene(plane, points, T: np.ndarray, outline=None):
    """(plane [4] or empty, points [M, 3][, outline [P, 3]]) expressed in another frame,
    given T = the pose (4x4) of their frame in it: x' = R x + t, so n' = R n and
    d' = d - n'.t; the outline is returned only when given."""
    R, t = np.asarray(T, float)[:3, :3], np.asarray(T, float)[:3, 3]
    plane = np.asarray(plane, dtype=float).reshape(-1)
    if plane.size == 4:
        n = R @ plane[:3]
        plane = np.array([*n, plane[3] - n @ t])
    moved = np.asarray(points, dtype=float).reshape(-1, 3) @ R.T + t
    if outline is None:
        return plane, moved
    return plane, moved, np.asarray(outline, dtype=float).reshape(-1, 3) @ R.T + t


class GridSDF:
    """A scalar field on a regular grid with trilinear lookups of value and gradient.

    origin [3] [m] (the grid's lowest corner), spacing [m], values [nx, ny, nz] [m];
    `far` is what points outside the grid read (gradient zero there).
    """

    def __init__(self, origin: np.ndarray, spacing: float, values: np.ndarray, far: float,
                 dtype: torch.dtype = torch.float64, device="cpu") -> None:
        self.origin_np = np.asarray(origin, dtype=float)
        self.spacing = float(spacing)
        self.shape = tuple(int(s) for s in values.shape)
        self.far = float(far)
        gradient = np.stack(np.gradient(values, self.spacing), axis=0)       # [3, nx, ny, nz]
        # grid_sample indexes (x, y, z) as (W, H, D): volumes stored as [1, C, nz, ny, nx];
        # float32 lookups (the batch's precision need is far below a cell)
        as_volume = lambda a: torch.as_tensor(  # noqa: E731
            np.ascontiguousarray(a.transpose(0, 3, 2, 1))[None], dtype=torch.float32,
            device=device)
        self.values = as_volume(values[None])
        self.gradients = as_volume(gradient)
        self.origin = torch.as_tensor(self.origin_np, dtype=dtype, device=device)
        self.upper = self.origin + torch.as_tensor(
            (np.array(self.shape) - 1) * self.spacing, dtype=dtype, device=device)
        self.scale = 2.0 / (self.upper - self.origin)

    def _sample(self, volume: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        grid = ((flat - self.origin) * self.scale - 1.0).to(torch.float32).reshape(1, -1, 1, 1, 3)
        out = torch.nn.functional.grid_sample(volume, grid, mode="bilinear",
                                              padding_mode="border", align_corners=True)
        return out.reshape(volume.shape[1], -1).T.to(flat.dtype)              # [N, C]

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """d [...] at points x [..., 3] [m] (no gradient)."""
        flat = x.reshape(-1, 3)
        inside = ((flat >= self.origin) & (flat <= self.upper)).all(dim=-1)
        d = self._sample(self.values, flat)[:, 0]
        return torch.where(inside, d, torch.full_like(d, self.far)).reshape(x.shape[:-1])

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """Gradient [..., 3] of d at x [..., 3] (zero outside the grid)."""
        flat = x.reshape(-1, 3)
        inside = ((flat >= self.origin) & (flat <= self.upper)).all(dim=-1)
        grad = self._sample(self.gradients, flat)
        return torch.where(inside[:, None], grad, torch.zeros_like(grad)).reshape(x.shape)

    def query(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(d [...], gradient [..., 3]) at points x [..., 3] [m]."""
        return self.value(x), self.gradient(x)

    def near(self, centres: torch.Tensor, radii: torch.Tensor) -> torch.Tensor:
        """[...] bool: whether spheres (centres [..., 3], radii [...]) [m] reach the grid."""
        closest = torch.maximum(torch.minimum(centres, self.upper), self.origin)
        return torch.linalg.norm(centres - closest, dim=-1) < radii


def grid_spacing(extent: float) -> float:
    """Cell size [m] for a box of largest side `extent` [m] (margins included)."""
    return max(MIN_SPACING, extent / (MAX_CELLS_PER_AXIS - 1))


def object_sdf(field: PotentialField, margin: float = DEFAULT_MARGIN,
               dtype: torch.dtype = torch.float64, device="cpu") -> GridSDF:
    """The object's signed distance (module doc) from its potential field."""
    lower = field.points.min(axis=0) - margin
    upper = field.points.max(axis=0) + margin
    spacing = grid_spacing(float(np.max(upper - lower)))
    counts = np.maximum(np.ceil((upper - lower) / spacing).astype(int) + 1, 2)
    axes = [lower[k] + spacing * np.arange(counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = -field.evaluate(grid).potential.reshape(counts)
    return GridSDF(lower, spacing, values, far=field.reach, dtype=dtype, device=device)


def scene_sdf(obstacles: Obstacles, around: tuple[np.ndarray, np.ndarray],
              spacing: float = 0.01, dtype: torch.dtype = torch.float64,
              device="cpu") -> GridSDF | None:
    """Distance [m] to the nearest scene point less obstacles.radius, on a grid over the box
    `around` (lower [3], upper [3]) [m], at least `spacing` [m] apart and at most
    MAX_SCENE_CELLS_PER_AXIS per axis (an arm's reach spans a metre: the batch steers by
    this field, the exact check measures the points themselves); distances beyond a few
    cells read as that bound. None without scene points in that box."""
    from scipy.spatial import cKDTree

    lower, upper = (np.asarray(a, dtype=float) for a in around)
    pts = obstacles.points
    pts = pts[np.all((pts >= lower - obstacles.radius) & (pts <= upper + obstacles.radius),
                     axis=1)]
    if len(pts) == 0:
        return None
    spacing = max(spacing, float(np.max(upper - lower)) / (MAX_SCENE_CELLS_PER_AXIS - 1))
    counts = np.maximum(np.ceil((upper - lower) / spacing).astype(int) + 1, 2)
    axes = [lower[k] + spacing * np.arange(counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    bound = 4.0 * spacing + obstacles.radius
    distance = np.minimum(cKDTree(pts).query(grid, distance_upper_bound=bound)[0], bound)
    return GridSDF(lower, spacing, (distance - obstacles.radius).reshape(counts),
                   far=bound - obstacles.radius, dtype=dtype, device=device)


class EnvironmentSDF:
    """min(object distance, support-plane distance, scene distance) and the gradient of the
    minimum (module doc). `scene` covers the box `scene_box` (lower, upper) [m]."""

    def __init__(self, object_field: GridSDF, obstacles: Obstacles | None = None,
                 scene_box: tuple[np.ndarray, np.ndarray] | None = None,
                 dtype: torch.dtype = torch.float64, device="cpu") -> None:
        self.object = object_field
        self.plane = None
        self.scene = None
        if obstacles is not None and not obstacles.empty:
            if obstacles.support_plane is not None:
                n, c = obstacles.support_plane
                self.plane = (torch.as_tensor(n, dtype=dtype, device=device), float(c))
                self.plane_centre = torch.as_tensor(obstacles.support_centre, dtype=dtype,
                                                    device=device)
                self.plane_radius = float(obstacles.support_radius)
                self.plane_thickness = float(obstacles.support_thickness)
                self.box = None if obstacles.support_box is None else tuple(
                    torch.as_tensor(a, dtype=dtype, device=device)
                    for a in obstacles.support_box)
            if len(obstacles.points) and scene_box is not None:
                self.scene = scene_sdf(obstacles, scene_box, dtype=dtype, device=device)

    @property
    def has_obstacles(self) -> bool:
        return self.plane is not None or self.scene is not None

    def _plane_geometry(self, x: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(height above the disc's top [...], distance from its axis [...], unit direction
        away from the axis [..., 3]) of points x [..., 3] [m]."""
        n, c = self.plane
        height = x @ n + c
        offset = x - self.plane_centre
        radial = offset - (offset @ n)[..., None] * n
        lateral = torch.linalg.norm(radial, dim=-1)
        return height, lateral, radial / lateral.clamp_min(1e-12)[..., None]

    def _plane_distance(self, x: torch.Tensor) -> torch.Tensor:
        """The support's signed distance (Obstacles.plane_distance) in torch."""
        if self.box is not None:
            half, R, centre = self.box
            return box_distance((x - centre) @ R, half, lib=torch)
        height, lateral, _ = self._plane_geometry(x)
        return disc_distance(height, lateral, self.plane_radius, self.plane_thickness)

    def _plane_gradient(self, x: torch.Tensor) -> torch.Tensor:
        """Gradient [..., 3] of the support's signed distance at x [..., 3] [m]."""
        if self.box is not None:
            half, R, centre = self.box
            return box_gradient((x - centre) @ R, half) @ R.T
        height, lateral, away = self._plane_geometry(x)
        n = self.plane[0].expand_as(away)
        half = 0.5 * self.plane_thickness
        vertical = (height + half).abs() - half
        radial = lateral - self.plane_radius
        up = torch.where((height + half >= 0)[..., None], n, -n)
        excess = torch.stack([vertical.clamp_min(0), radial.clamp_min(0)], dim=-1)
        norm = torch.linalg.norm(excess, dim=-1, keepdim=True)
        outside = (excess[..., :1] * up + excess[..., 1:] * away) / norm.clamp_min(1e-12)
        inside = torch.where((vertical >= radial)[..., None], up, away)
        return torch.where(norm > 0, outside, inside)

    def near(self, centres: torch.Tensor, radii: torch.Tensor) -> torch.Tensor:
        """[...] bool: spheres (centres [..., 3], radii [...]) [m] that may read < 0 here."""
        out = self.object.near(centres, radii)
        if self.plane is not None:
            out = out | (self._plane_distance(centres) < radii)
        if self.scene is not None:
            out = out | self.scene.near(centres, radii)
        return out

    def value(self, x: torch.Tensor) -> torch.Tensor:
        """d [...] at x [..., 3] [m]: the smallest of the object's and the obstacles'."""
        return self._which(x)[0]

    def _which(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(d [...], source [...]: 0 object, 1 plane, 2 scene)."""
        d = self.object.value(x)
        source = torch.zeros(d.shape, dtype=torch.long, device=d.device)
        if self.plane is not None:
            dp = self._plane_distance(x)
            source = torch.where(dp < d, 1, source)
            d = torch.minimum(d, dp)
        if self.scene is not None:
            ds = self.scene.value(x)
            source = torch.where(ds < d, 2, source)
            d = torch.minimum(d, ds)
        return d, source

    def query(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(d [...], gradient [..., 3]) at x [..., 3] [m], the gradient of the minimum."""
        d, source = self._which(x)
        return d, self.gradient(x, source)

    def gradient(self, x: torch.Tensor, source: torch.Tensor | None = None) -> torch.Tensor:
        """Gradient [..., 3] of the minimum at x (source from `_which`, else recomputed)."""
        if source is None:
            source = self._which(x)[1]
        grad = self.object.gradient(x)
        if self.plane is not None:
            grad = torch.where((source == 1)[..., None], self._plane_gradient(x), grad)
        if self.scene is not None and bool((source == 2).any()):
            grad = torch.where((source == 2)[..., None], self.scene.gradient(x), grad)
        return grad


def obstacle_depths(obstacles: Obstacles, world: np.ndarray) -> np.ndarray:
    """Depth [L] [m] of each world point [L, 3] inside the support or within the scene
    points' radius (<= 0: clear; -inf without obstacles), exact (no grid)."""
    from scipy.spatial import cKDTree

    world = np.asarray(world, dtype=float).reshape(-1, 3)
    depth = np.full(len(world), -np.inf)
    if obstacles.support_plane is not None:
        depth = np.maximum(depth, -obstacles.plane_distance(world))
    if len(obstacles.points):
        depth = np.maximum(depth, obstacles.radius - cKDTree(obstacles.points).query(world)[0])
    return depth


def obstacle_depth(obstacles: Obstacles, world: np.ndarray) -> float:
    """Deepest of world points [L, 3] [m] in the obstacles (obstacle_depths; <= 0: all
    clear)."""
    return float(np.max(obstacle_depths(obstacles, world), initial=-np.inf))


def approachable(points: np.ndarray, normals: np.ndarray, obstacles: Obstacles | None,
                 distance: float, steps: int = 6) -> np.ndarray:
    """[N] bool: cloud points a fingertip can come to along the point's normal, as
    execution approaches a contact (from `distance` [m] out, along -n): the segment
    p - s n, s in [0, distance], clear of the obstacles (their clearance included).
    All True without obstacles. The bottom of an object on a table is not approachable."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if obstacles is None or obstacles.empty or len(points) == 0:
        return np.ones(len(points), dtype=bool)
    s = np.linspace(0.0, float(distance), max(int(steps), 2))
    samples = points[:, None, :] - s[None, :, None] * np.asarray(normals, float)[:, None, :]
    depth = obstacle_depths(obstacles, samples.reshape(-1, 3))
    return np.all(depth.reshape(len(points), -1) <= 0.0, axis=1)


def robot_reach(robot) -> float:
    """Half the diagonal of the box around the robot's link samples at its mid
    configuration [m] (how far from the object a link may be while it touches)."""
    world = robot.point_positions(robot.mid_configuration(), robot.link_samples.frame_ids,
                                  robot.link_samples.points)
    return float(0.5 * np.linalg.norm(np.ptp(world, axis=0)))
