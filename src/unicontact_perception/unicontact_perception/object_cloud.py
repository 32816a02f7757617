"""ObjectCloud (points + inward normals + frame + com), normal estimation, file readers.

Inward normals point into the object (paper §2: the contact frame's z). Orientation rules
of `estimate_inward_normals` (Open3D estimates the unoriented normals):
- "viewpoint": a partial single-view cloud (what the Kinect sees). Open3D orients the
  normals toward the camera (= outward for every visible surface); we negate them, so
  inward = away from the camera. Correct for any visible surface, convex or not.
- "centroid": a complete cloud of a roughly star-shaped object. Each normal is flipped
  to point toward the cloud centroid. Wrong on deep concavities.
- "consistent": Open3D's tangent-plane propagation (Hoppe et al.) makes the signs
  consistent along the surface, then one global sign is chosen so that the majority
  points toward the centroid. For complete non-convex clouds.
`estimate_inward_normals` uses "viewpoint" when a viewpoint is given, else "centroid".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InvalidInput

ORIENTATIONS = ("viewpoint", "centroid", "consistent")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ObjectCloud:
    """Object surface samples: points [N, 3] m, inward unit normals [N, 3], both in `frame`;
    com [3] m is the wrench reference point (centre of mass) in the same frame."""

    points: np.ndarray
    normals: np.ndarray
    frame: str
    com: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float64)
        n = np.asarray(self.normals, dtype=np.float64)
        c = np.asarray(self.com, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
            raise InvalidInput(f"object cloud points must be [N>=1, 3], got {p.shape}",
                               shape=p.shape)
        if n.shape != p.shape:
            raise InvalidInput(f"normals shape {n.shape} != points shape {p.shape}",
                               normals=n.shape, points=p.shape)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InvalidInput(f"com must be a finite [3] vector, got {c}", com=c.tolist())
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise InvalidInput("object cloud has non-finite points or normals",
                               bad=int(np.sum(~np.all(np.isfinite(np.hstack([p, n])), axis=1))))
        norms = np.linalg.norm(n, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise InvalidInput("normals must be unit vectors (use ObjectCloud.create)",
                               worst=float(np.max(np.abs(norms - 1.0))))
        object.__setattr__(self, "points", _readonly(p))
        object.__setattr__(self, "normals", _readonly(n))
        object.__setattr__(self, "com", _readonly(c))

    @classmethod
    def create(cls, points: np.ndarray, normals: np.ndarray, frame: str = "object",
               com: np.ndarray | None = None) -> ObjectCloud:
        """Validate, normalise the normals (zero-norm ones are an error) and default com to
        the point centroid (an approximation: a surface-sample centroid, uniform density)."""
        p = np.asarray(points, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
            raise InvalidInput(f"object cloud points must be [N>=1, 3], got {p.shape}",
                               shape=p.shape)
        if n.shape != p.shape:
            raise InvalidInput(f"normals shape {n.shape} != points shape {p.shape}",
                               normals=n.shape, points=p.shape)
        norms = np.linalg.norm(n, axis=1)
        bad = ~(norms > 1e-9)
        if np.any(bad):
            raise InvalidInput(f"{int(bad.sum())} normals have zero (or non-finite) norm",
                               bad=int(bad.sum()), first=int(np.argmax(bad)))
        c = p.mean(axis=0) if com is None else np.asarray(com, dtype=np.float64).reshape(-1)
        return cls(points=p, normals=n / norms[:, None], frame=frame, com=c)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def radius(self) -> float:
        """Largest distance of a point from com [m] (the characteristic length)."""
        return float(np.max(np.linalg.norm(self.points - self.com, axis=1)))


def finite_rows(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All rows [N, 3] float64 of an [N, 3] / [H, W, 3] array and the mask [N] of the finite
    ones; typed errors if there are none."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise InvalidInput(f"points must be [..., 3], got {p.shape}", shape=p.shape)
    p = p.reshape(-1, 3)
    if p.shape[0] == 0:
        raise InvalidInput("cloud has 0 points", n=0)
    keep = np.all(np.isfinite(p), axis=1)
    if not np.any(keep):
        raise InvalidInput(f"cloud has no finite points (all {p.shape[0]} are NaN/inf)",
                           n=int(p.shape[0]))
    return p, keep


def finite_points(points: np.ndarray) -> np.ndarray:
    """[N, 3] float64 finite rows of an [N, 3] / [H, W, 3] array; typed errors if none."""
    p, keep = finite_rows(points)
    return p[keep]


def estimate_inward_normals(points: np.ndarray, *, viewpoint: np.ndarray | None = None,
                            orientation: str | None = None, knn: int = 30,
                            radius: float | None = None) -> np.ndarray:
    """Inward unit normals [N, 3] for finite points [N, 3] m (see module doc for the rules).

    knn / radius [m] set Open3D's neighbourhood (hybrid search when radius is given).
    viewpoint [3] m: camera position in the points' frame (for "viewpoint").
    """
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise InvalidInput(f"normal estimation needs [N>=3, 3] points, got {p.shape}",
                           shape=p.shape)
    if not np.all(np.isfinite(p)):
        raise InvalidInput("normal estimation needs finite points")
    mode = orientation or ("viewpoint" if viewpoint is not None else "centroid")
    if mode not in ORIENTATIONS:
        raise InvalidInput(f"unknown normal orientation '{mode}' (use {ORIENTATIONS})", mode=mode)
    if mode == "viewpoint" and viewpoint is None:
        raise InvalidInput("orientation 'viewpoint' needs a viewpoint")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    k = int(max(3, min(knn, p.shape[0])))
    param = (o3d.geometry.KDTreeSearchParamKNN(k) if radius is None
             else o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=k))
    pcd.estimate_normals(param)
    centroid = p.mean(axis=0)
    if mode == "viewpoint":
        pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, float).reshape(3))
        n = -np.asarray(pcd.normals)
    elif mode == "centroid":
        n = np.asarray(pcd.normals).copy()
        n[np.einsum("ij,ij->i", n, centroid - p) < 0] *= -1.0
    else:
        pcd.orient_normals_consistent_tangent_plane(min(k, 10))
        n = np.asarray(pcd.normals).copy()
        if np.mean(np.einsum("ij,ij->i", n, centroid - p) > 0) < 0.5:
            n = -n
    norms = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norms > 0, norms, 1.0)


EDGE_COSINE = 0.95     # mean normal agreement with the neighbours below which a point stays
CLEAN_OFFSET = 4e-4    # [m] median plane offset below which the cloud counts as noise-free
EDGE_MIN_SIDE = 6      # an edge point is fitted to at least this many same-side neighbours


def smoothed_surface(cloud: ObjectCloud, neighbours: int = 16) -> ObjectCloud:
    """The cloud with every point moved along its normal onto the plane fitted (least
    squares) to its `neighbours` nearest points: depth noise (Kinect: ~1.5 mm at 1 m) is
    averaged out, so contacts chosen on the cloud lie on the object's surface, not on a
    noise sample off it. A flat patch is unchanged; a curved one moves inward by about
    r^2 / (2 R) (r: neighbourhood radius, R: radius of curvature; ~0.3 mm for 4 mm / 3 cm).
    Normals are kept; a point at an edge (EDGE_COSINE) is fitted to its neighbours on its
    own side only (EDGE_MIN_SIDE); a cloud whose median plane offset, or whose median
    residual of local quadric fits (a clean curved surface), is below CLEAN_OFFSET, or of
    fewer than `neighbours` points, is returned as it is."""
    return smoothing(cloud, neighbours)[0]


def smoothing(cloud: ObjectCloud, neighbours: int = 16) -> tuple[ObjectCloud, float]:
    """(smoothed_surface(cloud), noise): noise [m] is the median distance of the cloud's
    non-edge points from their fitted planes, 0.0 for a cloud left as it is (clean). What
    smoothing leaves of the noise is of that order (Kinect-like bench clouds: 95 % of the
    smoothed points within 1.2-2.3 x noise of the true surface), so acceptance checks
    against the smoothed cloud need a margin of that order."""
    from scipy.spatial import cKDTree

    points, normals = cloud.points, cloud.normals
    k = int(neighbours)
    if len(points) < max(k, 4):
        return cloud, 0.0
    tree = cKDTree(points)
    _, idx = tree.query(points, k=k)
    centred = points[idx] - points[idx].mean(axis=1, keepdims=True)
    # plane normal = the covariance's smallest eigenvector, oriented like the point normal
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    plane_n = vecs[:, :, 0]
    plane_n *= np.sign(np.einsum("ij,ij->i", plane_n, normals))[:, None]
    offset = np.einsum("ij,ij->i", points - points[idx].mean(axis=1), plane_n)
    # Edges and corners are not planes: points whose neighbours' normals disagree are
    # fitted to their own side only (_own_side_offsets).
    smooth = np.einsum("nkj,nj->nk", normals[idx], normals).mean(axis=1) >= EDGE_COSINE
    noise = float(np.median(np.abs(offset[smooth]))) if smooth.any() else 0.0
    # Clean is judged on quadric fits: a plane's offsets on a clean but curved or sparse
    # cloud are its curvature (r^2 / 2R), not noise, and smoothing them away would move
    # the whole cloud inside the object.
    if noise < CLEAN_OFFSET or _quadric_residual(centred[smooth], vecs[smooth]) < CLEAN_OFFSET:
        return cloud, 0.0  # a clean (synthetic, or already filtered) cloud
    along = np.where(smooth, offset / np.maximum(np.einsum("ij,ij->i", normals, plane_n), 0.5),
                     0.0)
    edges = np.flatnonzero(~smooth)
    if edges.size:
        along[edges] = _own_side_offsets(points, normals, tree, edges, 2 * k)
    return ObjectCloud(points=points - along[:, None] * normals, normals=normals,
                       frame=cloud.frame, com=cloud.com), noise


def _quadric_residual(centred: np.ndarray, frames: np.ndarray) -> float:
    """Median over neighbourhoods of the RMS residual [m] of a least-squares quadric height
    h = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2 over their plane-fit frames (centred
    [n, k, 3]: the neighbours about their centroid; frames [n, 3, 3]: covariance
    eigenvectors, column 0 the normal); inf when there are too few neighbours."""
    n, k, _ = centred.shape
    if n == 0 or k <= 6:
        return float("inf")
    local = np.einsum("nki,nij->nkj", centred, frames)   # (h, u, v) per neighbour
    h, u, v = local[..., 0], local[..., 1], local[..., 2]
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=2)
    AtA = np.einsum("nki,nkj->nij", A, A)
    scale = np.einsum("nii->n", AtA)[:, None, None] / 6.0
    coef = np.linalg.solve(AtA + 1e-12 * scale * np.eye(6),
                           np.einsum("nki,nk->ni", A, h)[..., None])[..., 0]
    residual = h - np.einsum("nki,ni->nk", A, coef)
    return float(np.median(np.sqrt(np.sum(residual ** 2, axis=1) / (k - 6))))


def _own_side_offsets(points: np.ndarray, normals: np.ndarray, tree, edges: np.ndarray,
                      k: int) -> np.ndarray:
    """Offsets [E] [m] of the edge points `edges` along their own unit normals from the
    centroid of their own side: those of their k nearest points whose normals agree with
    theirs (EDGE_COSINE; k is twice the plane fit's, as half lie on the far side); 0 where
    fewer than EDGE_MIN_SIDE agree. The own side is a half-disc, thinner in-plane than the
    noise is deep, so its covariance would not give the plane: the point's normal does."""
    _, idx = tree.query(points[edges], k=min(k, len(points)))
    own_side = np.einsum("nkj,nj->nk", normals[idx], normals[edges]) >= EDGE_COSINE
    count = own_side.sum(axis=1)
    centroid = (np.einsum("nk,nki->ni", own_side.astype(float), points[idx])
                / np.maximum(count, 1)[:, None])
    offset = np.einsum("ij,ij->i", points[edges] - centroid, normals[edges])
    return np.where(count >= EDGE_MIN_SIDE, offset, 0.0)


def load_object_cloud(path: str | Path, *, frame: str = "object", com: np.ndarray | None = None,
                      normals: str = "auto", viewpoint: np.ndarray | None = None,
                      knn: int = 30) -> ObjectCloud:
    """Read an object cloud from .npy / .ply / .pcd (positions in metres).

    .npy: [N, 6] = xyz + inward normal (the project's format) or [N, 3] (normals estimated).
    .ply / .pcd (Open3D): file normals are used if present; their sign convention is unknown
    (meshes usually store outward normals), so with normals="auto" one global sign is chosen
    such that most point toward the centroid. normals: "auto" | "inward" (trust the file) |
    "outward" (negate) | "estimate" (ignore file normals). Non-finite rows are dropped.
    com [3] m defaults to the point centroid.
    """
    path = Path(path)
    if normals not in ("auto", "inward", "outward", "estimate"):
        raise InvalidInput(f"unknown normals mode '{normals}'", normals=normals)
    if not path.is_file():
        raise InvalidInput(f"object cloud file not found: {path}", path=str(path))
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise InvalidInput(f"{path.name}: expected [N, 3] or [N, 6], got {arr.shape}",
                               shape=arr.shape)
        arr = np.asarray(arr, dtype=np.float64)
        pts, nrm = arr[:, :3], (arr[:, 3:6] if arr.shape[1] == 6 else None)
        file_sign_known = True
    elif suffix in (".ply", ".pcd"):
        import open3d as o3d

        pcd = o3d.io.read_point_cloud(str(path))
        pts = np.asarray(pcd.points, dtype=np.float64)
        nrm = np.asarray(pcd.normals, dtype=np.float64) if pcd.has_normals() else None
        file_sign_known = False
    else:
        raise InvalidInput(f"unsupported cloud file type '{suffix}' (use .npy, .ply, .pcd)",
                           path=str(path))
    if pts.shape[0] == 0:
        raise InvalidInput(f"{path.name}: cloud has 0 points", n=0)
    keep = np.all(np.isfinite(pts), axis=1)
    if nrm is not None:
        keep &= np.all(np.isfinite(nrm), axis=1)
    if not np.any(keep):
        raise InvalidInput(f"{path.name}: no finite points", n=int(pts.shape[0]))
    pts = pts[keep]
    if nrm is None or normals == "estimate":
        nrm = estimate_inward_normals(pts, viewpoint=viewpoint, knn=knn)
    else:
        nrm = nrm[keep]
        if normals == "outward":
            nrm = -nrm
        elif normals == "auto" and not file_sign_known:
            centroid = pts.mean(axis=0)
            if np.mean(np.einsum("ij,ij->i", nrm, centroid - pts) > 0) < 0.5:
                nrm = -nrm
    return ObjectCloud.create(pts, nrm, frame=frame, com=com)
