"""Surface samples of coal collision shapes, and the fingertip (contact) surface model.

All points are returned with outward unit normals. Sampling is area-weighted and random
(seeded), then thinned by farthest-point sampling so a few dozen points cover a body evenly.
"""

from __future__ import annotations

import numpy as np

from unicontact_perception.errors import RobotModelError


def _sample_box(half: np.ndarray, n: int, rng: np.random.Generator):
    # Faces: +-x (area 4 hy hz), +-y, +-z.
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]]).repeat(2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    pts = rng.uniform(-1.0, 1.0, size=(n, 3)) * half
    pts[np.arange(n), axis] = sign * half[axis]
    nrm = np.zeros((n, 3))
    nrm[np.arange(n), axis] = sign
    return pts, nrm


def unit_or_none(v) -> np.ndarray | None:
    """v [3] scaled to unit length, or None when it is (nearly) zero."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def _unit_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _sample_sphere(r: float, n: int, rng: np.random.Generator):
    nrm = _unit_vectors(n, rng)
    return r * nrm, nrm


def _sample_cylinder(r: float, half_len: float, n: int, rng: np.random.Generator,
                     capsule: bool = False):
    """Cylinder (flat caps) or capsule (hemispherical caps) along local z."""
    side = 2 * np.pi * r * 2 * half_len
    caps = 4 * np.pi * r * r if capsule else 2 * np.pi * r * r
    on_side = rng.uniform(size=n) < side / (side + caps)
    pts, nrm = np.zeros((n, 3)), np.zeros((n, 3))
    k = int(on_side.sum())
    phi = rng.uniform(0, 2 * np.pi, size=k)
    nrm[on_side] = np.stack([np.cos(phi), np.sin(phi), np.zeros(k)], axis=1)
    pts[on_side] = r * nrm[on_side]
    pts[on_side, 2] = rng.uniform(-half_len, half_len, size=k)
    m = n - k
    if capsule:
        u = _unit_vectors(m, rng)
        pts[~on_side] = r * u + np.outer(np.sign(u[:, 2]), [0, 0, half_len])
        nrm[~on_side] = u
    else:
        rad = r * np.sqrt(rng.uniform(size=m))
        phi = rng.uniform(0, 2 * np.pi, size=m)
        sign = np.where(rng.uniform(size=m) < 0.5, 1.0, -1.0)
        pts[~on_side] = np.stack([rad * np.cos(phi), rad * np.sin(phi), sign * half_len], 1)
        nrm[~on_side] = np.stack([np.zeros(m), np.zeros(m), sign], 1)
    return pts, nrm


def sample_triangles(vertices: np.ndarray, tris: np.ndarray, n: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`n` area-uniform points [n,3] on a triangle mesh (vertices [V,3] [m], triangles
    [T,3]) and the unit normals [n,3] of their triangles, by the triangles' winding."""
    a, b, c = vertices[tris[:, 0]], vertices[tris[:, 1]], vertices[tris[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 1e-14
    if not keep.any():
        raise RobotModelError("collision mesh has no triangles with positive area")
    a, b, c, cross, area = a[keep], b[keep], c[keep], cross[keep], area[keep]
    idx = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.uniform(size=n)), rng.uniform(size=n)
    pts = ((1 - r1)[:, None] * a[idx] + (r1 * (1 - r2))[:, None] * b[idx]
           + (r1 * r2)[:, None] * c[idx])
    nrm = cross[idx] / (2 * area[idx])[:, None]
    return pts, nrm


def mesh_arrays(shape) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [V,3], triangles [T,3] int) of a coal BVH mesh (already scaled) or of a
    coal Convex (its triangulated hull, wound outward). The arrays are kept on the shape
    object (`_mesh_arrays`): the Python loop over coal's triangles runs once per shape."""
    import coal

    cached = getattr(shape, "_mesh_arrays", None)
    if cached is not None:
        return cached
    if isinstance(shape, coal.ConvexBase):
        verts = np.array(shape.points(), float).reshape(-1, 3)
        tris = np.array([[t[0], t[1], t[2]] for t in
                         (shape.polygons(i) for i in range(shape.num_polygons))], int)
        a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
        outward = np.einsum("ij,ij->i", np.cross(b - a, c - a),
                            (a + b + c) / 3.0 - verts.mean(axis=0)) >= 0
        tris = np.where(outward[:, None], tris, tris[:, ::-1])
    else:
        verts = np.array(shape.vertices(), float).reshape(-1, 3)
        tris = np.array([[t[0], t[1], t[2]] for t in
                         (shape.tri_indices(i) for i in range(shape.num_tris))], int)
    try:
        shape._mesh_arrays = (verts, tris)
    except AttributeError:
        pass
    return verts, tris


def is_mesh(shape) -> bool:
    """A triangle mesh or convex polytope (sampled through `mesh_arrays`)."""
    import coal

    return isinstance(shape, (coal.BVHModelBase, coal.ConvexBase))


def sample_shape(shape, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`n` random points [n,3] and outward normals [n,3] on a coal shape, in its own frame [m]."""
    import coal

    if isinstance(shape, coal.Box):
        return _sample_box(np.asarray(shape.halfSide, float), n, rng)
    if isinstance(shape, coal.Sphere):
        return _sample_sphere(float(shape.radius), n, rng)
    if isinstance(shape, coal.Capsule):
        return _sample_cylinder(float(shape.radius), float(shape.halfLength), n, rng, True)
    if isinstance(shape, coal.Cylinder):
        return _sample_cylinder(float(shape.radius), float(shape.halfLength), n, rng)
    if isinstance(shape, coal.Ellipsoid):
        radii = np.asarray(shape.radii, float)
        pts, nrm = _sample_sphere(1.0, 8 * n, rng)
        # area-uniform by rejection on the stretch factor |J^-T n| of the unit sphere map
        stretch = np.linalg.norm(nrm / radii, axis=1) * np.prod(radii)
        keep = np.flatnonzero(rng.uniform(size=len(pts)) * stretch.max() <= stretch)[:n]
        keep = np.resize(keep, n)
        normals = nrm[keep] / radii
        return pts[keep] * radii, normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if is_mesh(shape):
        return sample_triangles(*mesh_arrays(shape), n, rng)
    raise RobotModelError(f"unsupported collision shape {type(shape).__name__}",
                          shape=type(shape).__name__)


FPS_MAX = 256  # above this many, voxel thinning (O(n log n)) replaces the greedy O(n k) one


def voxel_thinning_indices(points: np.ndarray, k: int) -> np.ndarray:
    """About `k` (at most k) indices, one per occupied voxel: an even cover like
    farthest-point sampling, in O(n log n). The voxel edge is bisected to fit k."""
    lo, hi = 1e-9, float(np.ptp(points, axis=0).max()) + 1e-9
    best = np.arange(min(k, len(points)))
    for _ in range(30):
        h = 0.5 * (lo + hi)
        cells = np.floor((points - points.min(axis=0)) / h).astype(np.int64)
        span = cells.max(axis=0) + 1
        keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        _, first = np.unique(keys, return_index=True)
        if len(first) > k:
            lo = h
        else:
            hi, best = h, np.sort(first)
            if len(first) >= 0.97 * k:
                break
    return best


def farthest_point_indices(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Greedy farthest-point subset of `k` indices (deterministic given `start`); for
    k > FPS_MAX, voxel_thinning_indices."""
    k = min(k, len(points))
    if k > FPS_MAX:
        return voxel_thinning_indices(points, k)
    chosen = np.empty(k, int)
    chosen[0] = start
    dist = np.linalg.norm(points - points[start], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def even_surface_samples(shape, k: int, rng: np.random.Generator, oversample: int = 20
                         ) -> tuple[np.ndarray, np.ndarray]:
    """`k` evenly spread surface points + normals of a shape (its own frame)."""
    pts, nrm = sample_shape(shape, k * oversample, rng)
    idx = farthest_point_indices(pts, k)
    return pts[idx], nrm[idx]


def distal_surface(points: np.ndarray, normals: np.ndarray, distal_dir: np.ndarray,
                   distal_fraction: float = 0.5, max_backward: float = -0.6
                   ) -> np.ndarray:
    """Indices of the distal part of a finger link's surface (the fingertip).

    Keeps points in the last `distal_fraction` of the link's extent along `distal_dir`
    and drops those whose normal faces back toward the palm (n . d < `max_backward`).
    """
    d = distal_dir / np.linalg.norm(distal_dir)
    s = points @ d
    lo, hi = s.min(), s.max()
    keep = (s >= hi - distal_fraction * (hi - lo) - 1e-12) & (normals @ d >= max_backward)
    if not keep.any():
        keep = s >= hi - 1e-9
    return np.flatnonzero(keep)


def shape_area(shape) -> float:
    """Surface area of a coal shape [m^2]."""
    import coal

    if isinstance(shape, coal.Box):
        hx, hy, hz = np.asarray(shape.halfSide, float)
        return 8.0 * (hx * hy + hy * hz + hx * hz)
    if isinstance(shape, coal.Sphere):
        return 4.0 * np.pi * shape.radius ** 2
    if isinstance(shape, coal.Capsule):
        return 4.0 * np.pi * shape.radius ** 2 + 4.0 * np.pi * shape.radius * shape.halfLength
    if isinstance(shape, coal.Cylinder):
        return 2.0 * np.pi * shape.radius ** 2 + 4.0 * np.pi * shape.radius * shape.halfLength
    if isinstance(shape, coal.Ellipsoid):
        a, b, c = np.asarray(shape.radii, float)   # Knud Thomsen's formula (< 1.1 % error)
        p = 1.6075
        return float(4 * np.pi * ((a ** p * b ** p + a ** p * c ** p + b ** p * c ** p) / 3)
                     ** (1 / p))
    if is_mesh(shape):
        v, t = mesh_arrays(shape)
        return float(0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]],
                                                   v[t[:, 2]] - v[t[:, 0]]), axis=1).sum())
    raise RobotModelError(f"unsupported collision shape {type(shape).__name__}")


def inside_shape(shape, points: np.ndarray, margin: float = 1e-6) -> np.ndarray:
    """[N] bool: points strictly inside a primitive or convex body (shape frame). Triangle
    meshes: never (False)."""
    import coal

    p = np.asarray(points, float)
    if isinstance(shape, coal.Box):
        return np.all(np.abs(p) < np.asarray(shape.halfSide) - margin, axis=1)
    if isinstance(shape, coal.Sphere):
        return np.linalg.norm(p, axis=1) < shape.radius - margin
    if isinstance(shape, coal.Capsule):
        z = np.clip(p[:, 2], -shape.halfLength, shape.halfLength)
        return np.linalg.norm(p - np.outer(z, [0, 0, 1]), axis=1) < shape.radius - margin
    if isinstance(shape, coal.Cylinder):
        return ((np.abs(p[:, 2]) < shape.halfLength - margin)
                & (np.linalg.norm(p[:, :2], axis=1) < shape.radius - margin))
    if isinstance(shape, coal.Ellipsoid):
        return np.linalg.norm(p / np.asarray(shape.radii, float), axis=1) < 1.0 - margin / max(
            float(np.max(shape.radii)), 1e-12)
    if isinstance(shape, coal.ConvexBase):
        v, t = mesh_arrays(shape)
        a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        n = np.cross(b - a, c - a)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return np.all(p @ n.T - np.einsum("ij,ij->i", n, a) < -margin, axis=1)
    return np.zeros(len(p), bool)
