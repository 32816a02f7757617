"""Numeric steps of scene.extract_object, written for 0.5 M-point Kinect QHD frames.

The whole frame is touched by elementwise passes over its x, y, z columns only (float32
for a Kinect; no [N, 3] @ R matmul: BLAS gemm with an inner size of 3 is slow, and on a
loaded machine its threads make it catastrophically slow): a strided subsample for the
plane, then one height-above-plane pass. NaN rows drop out of every comparison for free
(NaN compares False). Only small point sets (the plane sample, the points above the
support, the object) reach Open3D, as float64 base_link points.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .cloud_io import read_fields
from .errors import InvalidInput, ObjectNotFound
from .object_cloud import finite_rows


def xyz_columns(cloud: Any) -> tuple[list[np.ndarray], tuple[int, ...]]:
    """Flat x, y, z columns [N] (the cloud's float dtype, float32 for a Kinect) and the
    cloud's point-grid shape ([H, W] organised, [N] or [1, N] unorganised)."""
    if hasattr(cloud, "fields"):
        f = read_fields(cloud, ("x", "y", "z"))
        shape = f["x"].shape
        if len(shape) != 2:  # a field with count > 1 is not a position
            raise InvalidInput("x, y, z fields must be scalars", shape=shape)
        cols = [np.ascontiguousarray(f[k]).reshape(-1) for k in "xyz"]
    else:
        a = np.asarray(cloud)
        if a.ndim < 2 or a.shape[-1] != 3:
            raise InvalidInput(f"cloud must be [N, 3] or [H, W, 3], got {a.shape}",
                               shape=a.shape)
        if a.dtype not in (np.float32, np.float64):
            a = a.astype(np.float64)
        shape = a.shape[:-1]
        cols = [a[..., i].reshape(-1) for i in range(3)]
    if cols[0].size == 0:
        raise InvalidInput("cloud has 0 points", n=0)
    if not all(np.issubdtype(c.dtype, np.floating) for c in cols):
        cols = [c.astype(np.float64) for c in cols]
    return cols, tuple(shape)


def linear_columns(cols: list[np.ndarray], coef: Any, offset: float) -> np.ndarray:
    """coef . p + offset per row [N], in the columns' dtype (Python-float coefficients keep
    float32; one scratch buffer instead of a temporary per term)."""
    with np.errstate(invalid="ignore", over="ignore"):  # inf rows: NaN, dropped later
        out = cols[0] * float(coef[0])
        tmp = np.multiply(cols[1], float(coef[1]))
        out += tmp
        np.multiply(cols[2], float(coef[2]), out=tmp)
        out += tmp
        out += float(offset)
    return out


def gather_base(cols: list[np.ndarray], idx: np.ndarray, T: np.ndarray) -> np.ndarray:
    """[len(idx), 3] float64 base-frame points T (R p + t) of the rows idx."""
    p = [c[idx].astype(np.float64) for c in cols]
    return np.stack([linear_columns(p, T[i, :3], T[i, 3]) for i in range(3)], axis=1)


def in_box(points: np.ndarray, lo: Any, hi: Any) -> np.ndarray:
    """bool [N]: rows of points [N, 3] inside the closed box [lo, hi] [m]; False for NaN."""
    return np.all((points >= np.asarray(lo, float)) & (points <= np.asarray(hi, float)), axis=1)


def plane_sample(cols: list[np.ndarray], T: np.ndarray, lo: Any, hi: Any,
                 target: int) -> np.ndarray:
    """At most `target` (0: all) workspace points [n, 3] m base_link, an even subsample.

    The box test runs on a strided frame subsample first; only when that holds under a
    tenth of target workspace points (a small workspace share) is the whole frame tested.
    Raises InvalidInput (no finite point), ObjectNotFound (none inside the box)."""
    n = cols[0].size
    step = -(-n // target) if target else 1
    p = gather_base(cols, np.arange(0, n, step), T)
    p = p[in_box(p, lo, hi)]
    if step > 1 and p.shape[0] < target // 10:
        inside = np.ones(n, dtype=bool)
        for i in range(3):  # the whole frame, one base coordinate at a time
            x = linear_columns(cols, T[i, :3], T[i, 3])
            inside &= (x >= float(lo[i])) & (x <= float(hi[i]))
        kept = np.flatnonzero(inside)
        p = gather_base(cols, kept[::max(1, -(-kept.size // target))], T)
    if p.shape[0] == 0:
        finite_rows(np.stack(cols, axis=1))  # InvalidInput when nothing is finite
        raise ObjectNotFound("no points inside the workspace box")
    return p


REFIT_ROUNDS = 20  # most least-squares refits on the way to the fixed point


def _plane_fit(q: np.ndarray) -> np.ndarray:
    """Least-squares plane (a, b, c, d) of points q [M, 3], unit normal pointing up."""
    centre = q.mean(axis=0)
    d = q - centre
    normal = np.linalg.eigh(np.einsum("ni,nj->ij", d, d))[1][:, 0]  # smallest eigenvalue
    normal = normal if normal[2] > 0 else -normal
    return np.append(normal, -normal @ centre)


def support_plane(points: np.ndarray, distance: float, iterations: int, max_tilt: float,
                  seed: int) -> np.ndarray:
    """Near-horizontal RANSAC plane (Open3D) of points [N, 3] m, refit by least squares on
    its inliers until the inliers (within `distance` of the refit plane) stop changing:
    that fixed point does not depend on which sample RANSAC drew (Open3D's threads draw
    differently from run to run), so the same frame gives the same plane and the same
    object points; (a, b, c, d) with the unit normal pointing up (+z)."""
    import open3d as o3d

    if points.shape[0] < 3:
        raise ObjectNotFound("fewer than 3 points left for the support plane",
                             n=int(points.shape[0]))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    o3d.utility.random.seed(seed)
    model, inliers = pcd.segment_plane(distance, 3, iterations)
    n = np.asarray(model[:3], dtype=np.float64)
    if np.arccos(min(1.0, abs(n[2]) / np.linalg.norm(n))) > max_tilt:
        raise ObjectNotFound("the dominant plane is not a horizontal support",
                             normal=(n / np.linalg.norm(n)).tolist())
    inside = np.zeros(points.shape[0], dtype=bool)
    inside[np.asarray(inliers)] = True
    plane = _plane_fit(points[inside])
    for _ in range(REFIT_ROUNDS):
        now = np.abs(points @ plane[:3] + plane[3]) <= distance
        if np.array_equal(now, inside) or now.sum() < 3:
            break
        inside, plane = now, _plane_fit(points[now])
    return plane


def choose_cluster(labels: np.ndarray, points: np.ndarray, masked: np.ndarray | None,
                   target_point: Any) -> int:
    """The target cluster label: most masked points, else centroid nearest target_point
    [3] m, else the largest (labels >= 0 are clusters, -1 noise)."""
    k = int(labels.max()) + 1
    ok = labels >= 0
    if masked is not None:
        votes = np.bincount(labels[ok & masked], minlength=k)
        if votes.max() == 0:
            raise ObjectNotFound("no object cluster inside the mask / ROI", clusters=k)
        return int(np.argmax(votes))
    counts = np.bincount(labels[ok], minlength=k)
    if target_point is None:
        return int(np.argmax(counts))
    sums = np.stack([np.bincount(labels[ok], weights=points[ok, i], minlength=k)
                     for i in range(3)], axis=1)
    centroids = sums / np.maximum(counts, 1)[:, None]
    gap = np.linalg.norm(centroids - np.asarray(target_point, float).reshape(3), axis=1)
    return int(np.argmin(np.where(counts > 0, gap, np.inf)))


def support_outline(points: np.ndarray, plane: np.ndarray, distance: float) -> np.ndarray:
    """Convex hull [P, 3] m (base_link, on the plane) of the points [N, 3] within
    `distance` of `plane` (a, b, c, d): the support's footprint; [0, 3] if degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    n, d = plane[:3], plane[3]
    near = points[np.abs(points @ n + d) <= distance]
    if near.shape[0] < 3:
        return np.zeros((0, 3))
    flat = near - np.outer(near @ n + d, n)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    try:
        hull = ConvexHull(np.stack([flat @ u, flat @ v], axis=1))
    except QhullError:
        return np.zeros((0, 3))
    return flat[hull.vertices]


def support_box(plane: np.ndarray, outline: np.ndarray, thickness: float):
    """(half extents [3], rotation [3x3], centre [3]) [m] of the support's box: its top
    face the outline's minimum-area bounding rectangle on the plane (one side along an
    edge of the outline's convex hull: rotating calipers; a rectangle along the outline's
    principal axes can overhang a partly seen table by decimetres), `thickness` [m] deep
    (the table top the planner avoids and execution checks)."""
    from scipy.spatial import ConvexHull, QhullError

    n = plane[:3] / np.linalg.norm(plane[:3])
    on_plane = outline - np.outer(outline @ n + plane[3], n)  # project onto the plane
    centre = on_plane.mean(axis=0)
    flat = on_plane - centre
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    xy = np.stack([flat @ a, flat @ b], axis=1)
    try:
        ring = xy[ConvexHull(xy).vertices]
    except QhullError:  # degenerate (collinear) outline: its extent along the line
        ring = xy
    edges = np.roll(ring, -1, axis=0) - ring
    lengths = np.linalg.norm(edges, axis=1)
    edges, best = edges[lengths > 1e-12] / lengths[lengths > 1e-12, None], None
    for e in edges if len(edges) else np.array([[1.0, 0.0]]):
        f = np.array([-e[1], e[0]])
        cu, cv = ring @ e, ring @ f
        area = np.ptp(cu) * np.ptp(cv)
        if best is None or area < best[0] - 1e-15:
            best = (area, e, f, cu, cv)
    _, e, f, cu, cv = best
    u = e[0] * a + e[1] * b
    v = np.cross(n, u)
    half = np.array([(cu.max() - cu.min()) / 2, (cv.max() - cv.min()) / 2, thickness / 2])
    top = centre + u * (cu.max() + cu.min()) / 2 + v * (cv.max() + cv.min()) / 2
    return half, np.column_stack([u, v, n]), top - n * thickness / 2
