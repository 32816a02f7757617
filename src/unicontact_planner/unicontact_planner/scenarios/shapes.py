"""Convex hulls, placed parts and unions of the benchmark set.

The primitives (Sphere, Box, Cylinder, Superquadric) are in unicontact_perception.shapes;
every shape here offers their interface, in its own local frame [m]:
    sdf(p [L,3]) -> [L]          signed distance, < 0 inside
    step(p [L,3]) -> [L]         a distance that never overshoots by more than ~0.2 mm, for
                                 sphere tracing (cheaper than sdf where that is costly)
    sample(n, rng) -> (points [n,3], outward unit normals [n,3]), area-uniform, exact normals
    extents() -> [3]             axis-aligned bounding box edge lengths in the local frame

Accuracy of sdf: ConvexHull exact (inside: the deepest facet plane; outside: exact
point-triangle distance). Union: outside exact (min of the exact parts); inside, the depth is the larger of the parts' own
depth and the distance to dense samples of the union's exposed surface, so that a point
near a concave seam is not reported shallower than it is (conservative for penetration).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull as _QHull

from unicontact_perception.shapes import MAX_DENSE, SAMPLES_PER_M2, SampledSurface


def _point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                             ) -> np.ndarray:
    """Exact distances [L,T] from points [L,3] to triangles (a, b, c) [T,3] (Ericson §5.1.5)."""
    P = p[:, None, :]
    ab, ac, ap = b - a, c - a, P - a
    d1, d2 = np.einsum("tk,ltk->lt", ab, ap), np.einsum("tk,ltk->lt", ac, ap)
    bp = P - b
    d3, d4 = np.einsum("tk,ltk->lt", ab, bp), np.einsum("tk,ltk->lt", ac, bp)
    cp = P - c
    d5, d6 = np.einsum("tk,ltk->lt", ab, cp), np.einsum("tk,ltk->lt", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = np.where(np.abs(va + vb + vc) > 1e-300, va + vb + vc, 1e-300)
    v, w = vb / denom, vc / denom                       # interior barycentrics by default
    # Regions in Ericson's order; later assignments only apply where earlier ones did not.
    region = np.zeros(va.shape, dtype=int)
    cases = [
        (d1 <= 0) & (d2 <= 0),                                        # vertex a
        (d3 >= 0) & (d4 <= d3),                                       # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),                            # edge ab
        (d6 >= 0) & (d5 <= d6),                                       # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),                            # edge ac
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),              # edge bc
    ]
    for k, mask in enumerate(cases, start=1):
        region = np.where((region == 0) & mask, k, region)
    safe = lambda x: np.where(np.abs(x) > 1e-300, x, 1e-300)  # noqa: E731
    t_ab, t_ac = d1 / safe(d1 - d3), d2 / safe(d2 - d6)
    t_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    v = np.select([region == 1, region == 2, region == 3, region == 4, region == 5, region == 6],
                  [0 * v, 1 + 0 * v, t_ab, 0 * v, 0 * v, 1 - t_bc], v)
    w = np.select([region == 1, region == 2, region == 3, region == 4, region == 5, region == 6],
                  [0 * w, 0 * w, 0 * w, 1 + 0 * w, t_ac, t_bc], w)
    closest = a + v[..., None] * ab + w[..., None] * ac
    return np.linalg.norm(P - closest, axis=2)


class ConvexHull:
    """Convex hull of points [m] (scipy / Qhull facets, outward normals)."""

    def __init__(self, points: np.ndarray) -> None:
        hull = _QHull(np.asarray(points, dtype=float))
        self.vertices = hull.points[hull.vertices]
        self.triangles = hull.points[hull.simplices]             # [T,3,3]
        self.planes = hull.equations                             # n . x + d <= 0 inside
        tri = self.triangles
        self.tri_areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0],
                                                       tri[:, 2] - tri[:, 0]), axis=1)

    def step(self, p: np.ndarray) -> np.ndarray:
        """Deepest facet plane: exact inside, a lower bound of the distance outside."""
        return (p @ self.planes[:, :3].T + self.planes[:, 3]).max(axis=1)

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.step(p) < 0

    def sdf(self, p: np.ndarray) -> np.ndarray:
        out = self.step(p)
        outside = out > 0
        if np.any(outside):
            tri = self.triangles
            q = p[outside]
            dist = np.concatenate([
                _point_triangle_distance(q[i:i + 2048], tri[:, 0], tri[:, 1], tri[:, 2]).min(1)
                for i in range(0, len(q), 2048)])
            out = out.copy()
            out[outside] = dist
        return out

    def area(self) -> float:
        return float(self.tri_areas.sum())

    def volume_centroid(self) -> np.ndarray:
        """Exact centroid of the solid: tetrahedra from an interior point to every facet."""
        o = self.vertices.mean(axis=0)
        a, b, c = self.triangles[:, 0], self.triangles[:, 1], self.triangles[:, 2]
        vol = np.abs(np.einsum("ij,ij->i", a - o, np.cross(b - o, c - o))) / 6
        return (vol[:, None] * (o + a + b + c) / 4).sum(0) / vol.sum()

    def sample(self, n: int, rng: np.random.Generator):
        idx = rng.choice(len(self.triangles), size=n, p=self.tri_areas / self.tri_areas.sum())
        u, v = rng.uniform(size=n), rng.uniform(size=n)
        flip = u + v > 1
        u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
        tri = self.triangles[idx]
        pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
        simplex_normals = self.planes[:, :3]
        # Qhull simplices map 1:1 onto `equations`: each triangle's facet normal.
        return pts, simplex_normals[idx]

    def extents(self) -> np.ndarray:
        return np.ptp(self.vertices, axis=0)


class Placed:
    """A shape moved by rotation R [3,3] and translation t [3]: p = R p_local + t."""

    def __init__(self, shape, rotation: np.ndarray, translation) -> None:
        self.shape, self.R, self.t = shape, np.asarray(rotation, float), np.asarray(translation, float)

    def _local(self, p: np.ndarray) -> np.ndarray:
        return (p - self.t) @ self.R

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return self.shape.sdf(self._local(p))

    def step(self, p: np.ndarray) -> np.ndarray:
        return self.shape.step(self._local(p))

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.shape.inside(self._local(p))

    def area(self) -> float:
        return self.shape.area()

    def sample(self, n: int, rng: np.random.Generator):
        pts, nrm = self.shape.sample(n, rng)
        return pts @ self.R.T + self.t, nrm @ self.R.T

    def extents(self) -> np.ndarray:
        pts, _ = self.sample(4000, np.random.default_rng(7))
        return np.ptp(pts, axis=0)


class Union:
    """Union of `Placed` parts (all in this union's local frame)."""

    def __init__(self, parts: list[Placed]) -> None:
        self.parts = parts
        self._dense: SampledSurface | None = None

    def _part_sdf(self, p: np.ndarray) -> np.ndarray:
        return np.stack([part.sdf(p) for part in self.parts], axis=1)   # [L, P]

    def step(self, p: np.ndarray) -> np.ndarray:
        return self._part_sdf(p).min(axis=1)

    def inside(self, p: np.ndarray) -> np.ndarray:
        return self.step(p) < 0

    def area(self) -> float:
        """Exposed area, by the fraction of each part's samples outside the other parts."""
        rng = np.random.default_rng(3)
        total = 0.0
        for k, part in enumerate(self.parts):
            pts, _ = part.sample(4000, rng)
            total += part.area() * float(np.mean(self._exposed(pts, k)))
        return total

    def _exposed(self, pts: np.ndarray, k: int) -> np.ndarray:
        others = [j for j in range(len(self.parts)) if j != k]
        if not others:
            return np.ones(len(pts), bool)
        return np.stack([self.parts[j].sdf(pts) for j in others], axis=1).min(axis=1) > 0

    def sample(self, n: int, rng: np.random.Generator):
        """Area-uniform on the exposed surface: parts by area, samples inside others rejected."""
        areas = np.array([part.area() for part in self.parts])
        out_p, out_n, have = [], [], 0
        while have < n:
            m = max(2 * n, 512)
            counts = rng.multinomial(m, areas / areas.sum())
            for k, (part, c) in enumerate(zip(self.parts, counts)):
                pts, nrm = part.sample(int(c), rng)
                keep = self._exposed(pts, k)
                out_p.append(pts[keep])
                out_n.append(nrm[keep])
                have += int(keep.sum())
        pts, nrm = np.concatenate(out_p), np.concatenate(out_n)
        order = rng.permutation(len(pts))[:n]          # mix the parts before truncating
        return pts[order], nrm[order]

    def dense(self) -> SampledSurface:
        if self._dense is None:
            m = int(min(MAX_DENSE, SAMPLES_PER_M2 * self.area()))
            self._dense = SampledSurface(*self.sample(m, np.random.default_rng(12345)), k=8)
        return self._dense

    def sdf(self, p: np.ndarray) -> np.ndarray:
        d = self.step(p)
        inside = d < 0
        if np.any(inside):
            d = d.copy()
            d[inside] = -np.maximum(-d[inside], self.dense().distance(p[inside]))
        return d

    def extents(self) -> np.ndarray:
        pts, _ = self.sample(6000, np.random.default_rng(7))
        return np.ptp(pts, axis=0)

    def monte_carlo_centroid(self, num_samples: int = 200_000, seed: int = 0) -> np.ndarray:
        """Volume centroid [m] of the solid (uniform solid), Monte-Carlo in the bounding box."""
        pts, _ = self.sample(6000, np.random.default_rng(7))
        lo, hi = pts.min(0), pts.max(0)
        q = np.random.default_rng(seed).uniform(lo, hi, size=(num_samples, 3))
        return q[self.step(q) < 0].mean(axis=0)
