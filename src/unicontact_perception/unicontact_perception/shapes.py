"""Procedural solids: signed distances, area-uniform surface samples, object clouds.

Primitive solids (Sphere, Box, Cylinder, Superquadric) work in their own local frame [m]:
    sdf(p [L,3]) -> [L]          signed distance, < 0 inside
    step(p [L,3]) -> [L]         a distance that never overshoots by more than ~0.2 mm, for
                                 sphere tracing (cheaper than sdf where that is costly)
    sample(n, rng) -> (points [n,3], outward unit normals [n,3]), area-uniform, exact normals
    extents() -> [3]             axis-aligned bounding box edge lengths in the local frame
Accuracy of sdf: Sphere, Box, Cylinder exact; Superquadric: sign exact (inside-outside
function), magnitude from dense area-uniform surface samples with a point-to-plane
correction (~0.1 mm near the surface, <= the sample spacing ~1 mm far away).

The cloud factories (sphere_cloud, box_cloud, cylinder_cloud, superquadric_cloud; SHAPES
by name) sample a primitive centred at `center` [m] and return (points [N, 3] m, inward
unit normals [N, 3]). Deterministic given `rng` (a numpy Generator or seed). Hulls and
unions for the benchmark set are in unicontact_planner.scenarios.shapes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from .errors import InvalidInput

ArrayPair = tuple[np.ndarray, np.ndarray]

SAMPLES_PER_M2 = 1.5e6   # dense-surface density for sampled distances (1.5 per mm^2)
MAX_DENSE = 300_000


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _sphere_dirs(n: int, rng: np.random.Generator) -> np.ndarray:
    return _unit(rng.normal(size=(n, 3)))


class SampledSurface:
    """Unsigned distance to a surface given by dense samples with outward normals.

    Within NEAR_BAND of the nearest sample, the distance to the tangent plane of the
    nearest sample (k=1; smooth surfaces: second-order error in the sampling gap) or the
    smallest of the k nearest samples' plane distances (k>1: at creases and box edges a
    sample of the same face is among them); farther away the Euclidean distance (an upper
    bound, within the sampling gap of the truth).
    """

    NEAR_BAND = 3e-3  # [m]

    def __init__(self, points: np.ndarray, normals: np.ndarray, k: int = 1) -> None:
        self.points, self.normals, self.k = points, normals, int(k)
        self.tree = cKDTree(points)
        d, _ = self.tree.query(points[: min(len(points), 4000)], k=2)
        self.spacing = float(np.mean(d[:, 1]))

    def distance(self, p: np.ndarray) -> np.ndarray:
        d, i = self.tree.query(p, k=self.k)
        if self.k == 1:
            d, i = d[:, None], i[:, None]
        plane = np.abs(np.einsum("ijk,ijk->ij", p[:, None, :] - self.points[i], self.normals[i]))
        return np.where(d[:, 0] < self.NEAR_BAND, plane.min(axis=1), d[:, 0])


class Sphere:
    def __init__(self, radius: float) -> None:
        self.radius = float(radius)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p, axis=1) - self.radius

    step = sdf

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.sdf(p) < 0

    def area(self) -> float:
        return 4 * np.pi * self.radius ** 2

    def sample(self, n: int, rng: np.random.Generator):
        d = _sphere_dirs(n, rng)
        return self.radius * d, d

    def extents(self) -> np.ndarray:
        return np.full(3, 2 * self.radius)


class Box:
    def __init__(self, size) -> None:
        self.half = 0.5 * np.asarray(size, dtype=float)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p) - self.half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)

    step = sdf

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.sdf(p) < 0

    def area(self) -> float:
        h = self.half
        return 8 * (h[0] * h[1] + h[1] * h[2] + h[0] * h[2])

    def sample(self, n: int, rng: np.random.Generator):
        h = self.half
        areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])
        axis = rng.choice(3, size=n, p=areas / areas.sum())
        sign = rng.choice([-1.0, 1.0], size=n)
        pts = rng.uniform(-1, 1, size=(n, 3)) * h
        rows = np.arange(n)
        pts[rows, axis] = sign * h[axis]
        normals = np.zeros((n, 3))
        normals[rows, axis] = sign
        return pts, normals

    def extents(self) -> np.ndarray:
        return 2 * self.half


class Cylinder:
    """Axis z, closed, `radius`, `height` [m]."""

    def __init__(self, radius: float, height: float) -> None:
        self.radius, self.half_height = float(radius), 0.5 * float(height)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        d = np.stack([np.linalg.norm(p[:, :2], axis=1) - self.radius,
                      np.abs(p[:, 2]) - self.half_height], axis=1)
        return np.minimum(d.max(axis=1), 0) + np.linalg.norm(np.maximum(d, 0), axis=1)

    step = sdf

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.sdf(p) < 0

    def area(self) -> float:
        return 2 * np.pi * self.radius * (2 * self.half_height) + 2 * np.pi * self.radius ** 2

    def sample(self, n: int, rng: np.random.Generator):
        r, hh = self.radius, self.half_height
        side, cap = 2 * np.pi * r * 2 * hh, np.pi * r ** 2
        part = rng.choice(3, size=n, p=np.array([side, cap, cap]) / (side + 2 * cap))
        theta = rng.uniform(0, 2 * np.pi, size=n)
        rad = np.where(part == 0, r, r * np.sqrt(rng.uniform(0, 1, size=n)))
        z = np.where(part == 0, rng.uniform(-hh, hh, size=n), np.where(part == 1, -hh, hh))
        pts = np.stack([rad * np.cos(theta), rad * np.sin(theta), z], axis=1)
        normals = np.where((part == 0)[:, None],
                           np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1),
                           np.stack([np.zeros(n), np.zeros(n), np.where(part == 1, -1.0, 1.0)], 1))
        return pts, normals

    def extents(self) -> np.ndarray:
        return np.array([2 * self.radius, 2 * self.radius, 2 * self.half_height])


class Superquadric:
    """(|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1, semi-axes (a, b, c) [m]."""

    def __init__(self, axes, eps1: float, eps2: float) -> None:
        self.axes = np.asarray(axes, dtype=float)
        self.e1, self.e2 = float(eps1), float(eps2)
        self._dense: SampledSurface | None = None

    def inside_outside(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p) / self.axes
        g = q[:, 0] ** (2 / self.e2) + q[:, 1] ** (2 / self.e2)
        return g ** (self.e2 / self.e1) + q[:, 2] ** (2 / self.e1)

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.inside_outside(p) < 1.0

    def _gradient(self, p: np.ndarray) -> np.ndarray:
        a, e1, e2 = self.axes, self.e1, self.e2
        q = np.abs(p) / a
        g = q[:, 0] ** (2 / e2) + q[:, 1] ** (2 / e2) + 1e-300
        common = (2 / e1) * g ** (e2 / e1 - 1)
        gx = common * q[:, 0] ** (2 / e2 - 1) / a[0]
        gy = common * q[:, 1] ** (2 / e2 - 1) / a[1]
        gz = (2 / e1) * q[:, 2] ** (2 / e1 - 1) / a[2]
        return np.sign(p) * np.stack([gx, gy, gz], axis=1)

    def sample(self, n: int, rng: np.random.Generator):
        """Radial projection of uniform directions (the solid is star-shaped), made
        area-uniform by rejection with the area element r^2 / cos(direction, normal)."""
        w_max = 1.2 * self._area_weights(_sphere_dirs(20000, np.random.default_rng(1)))[2].max()
        out_p, out_n, have = [], [], 0
        while have < n:
            p, normal, weight = self._area_weights(_sphere_dirs(max(4 * n, 1024), rng))
            keep = rng.uniform(0, 1, size=len(p)) < weight / w_max
            out_p.append(p[keep])
            out_n.append(normal[keep])
            have += int(keep.sum())
        return np.concatenate(out_p)[:n], np.concatenate(out_n)[:n]

    def _area_weights(self, u: np.ndarray):
        """Surface points along unit directions u, their outward normals and the area
        element per solid angle r^2 / cos(u, n)."""
        r = self.inside_outside(u) ** (-self.e1 / 2)   # F is homogeneous of degree 2/e1
        p = r[:, None] * u
        normal = _unit(self._gradient(p))
        return p, normal, r ** 2 / np.maximum(np.einsum("ij,ij->i", u, normal), 1e-3)

    def area(self) -> float:
        return float(4 * np.pi * np.mean(self._area_weights(
            _sphere_dirs(20000, np.random.default_rng(0)))[2]))

    def dense(self) -> SampledSurface:
        if self._dense is None:
            m = int(min(MAX_DENSE, SAMPLES_PER_M2 * self.area()))
            self._dense = SampledSurface(*self.sample(m, np.random.default_rng(12345)))
        return self._dense

    def sdf(self, p: np.ndarray) -> np.ndarray:
        sign = np.where(self.inside_outside(p) < 1.0, -1.0, 1.0)
        return sign * self.dense().distance(p)

    def step(self, p: np.ndarray) -> np.ndarray:
        d = self.sdf(p)
        return d - np.sign(d) * 0.5 * self.dense().spacing

    def extents(self) -> np.ndarray:
        return 2 * self.axes


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _check(n: int, *sizes: float) -> None:
    if int(n) < 1:
        raise InvalidInput(f"need at least 1 point, got {n}", n=n)
    if not all(np.isfinite(s) and s > 0 for s in sizes):
        raise InvalidInput(f"shape sizes must be finite and > 0, got {sizes}", sizes=sizes)


def _inward_cloud(shape, n: int, center: Sequence[float], rng) -> ArrayPair:
    points, outward = shape.sample(int(n), _rng(rng))
    return points + np.asarray(center, float), -outward


def sphere_cloud(n: int, radius: float = 0.05, center: Sequence[float] = (0.0, 0.0, 0.0),
                 rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Uniform samples on a sphere of `radius` [m]; inward normal = -(p - c)/r."""
    _check(n, radius)
    return _inward_cloud(Sphere(radius), n, center, rng)


def box_cloud(n: int, size: Sequence[float] = (0.1, 0.1, 0.1),
              center: Sequence[float] = (0.0, 0.0, 0.0),
              rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Area-uniform samples on an axis-aligned box with edge lengths `size` [m]."""
    _check(n, *(0.5 * np.asarray(size, float)))
    return _inward_cloud(Box(size), n, center, rng)


def cylinder_cloud(n: int, radius: float = 0.04, height: float = 0.12,
                   center: Sequence[float] = (0.0, 0.0, 0.0),
                   rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Area-uniform samples on a closed cylinder, axis z, `radius`, `height` [m]."""
    _check(n, radius, height)
    return _inward_cloud(Cylinder(radius, height), n, center, rng)


def superquadric_cloud(n: int, axes: Sequence[float] = (0.05, 0.04, 0.06),
                       eps1: float = 0.5, eps2: float = 0.5,
                       center: Sequence[float] = (0.0, 0.0, 0.0),
                       rng: np.random.Generator | int | None = 0) -> ArrayPair:
    """Area-uniform samples on a superellipsoid with semi-axes `axes` [m] (Superquadric)."""
    _check(n, *(float(v) for v in axes), eps1, eps2)
    return _inward_cloud(Superquadric(axes, eps1, eps2), n, center, rng)


SHAPES = {
    "sphere": sphere_cloud,
    "box": box_cloud,
    "cylinder": cylinder_cloud,
    "superquadric": superquadric_cloud,
}
