"""ObjectCloud (points + inward normals + frame + com), normal estimation, file readers.

Inward normals point into the object (paper §2: the contact frame's z). Orientation rules
of `estimate_inward_normals` (Open3D estimates the unoriented normals):
- "viewpoint": a partial single-view cloud (what the Kinect sees). Open3D orients the
  normals toward the camera (= outward for every visible surface); we negate them, so
  inward = away from the camera. Correct for any visible surface, convex or not.
- "centroid": a complete cloud of a roughly star-shaped object. Each normal is flipped
  to point toward the cloud centroid. Wrong wherever the surface faces away from the
  centroid: deep concavities, the inner side of a torus or a handle.
- "consistent": Open3D's tangent-plane propagation (Hoppe et al.) makes the signs
  consistent along the surface, then one global sign is chosen so that the majority
  points toward the centroid. For complete clouds, convex or not.
`estimate_inward_normals` uses "viewpoint" when a viewpoint is given, else "consistent".

The plain estimate (Open3D: a plane fitted to each point's nearest neighbours) is then
refined by local quadric fits (`fitted_normals`): a plane fitted across a crease has a
normal between the two faces' (45 deg off at a box edge), and a contact planned on it
pushes outside the true friction cone; on a smooth patch a wider fit averages the depth
noise down.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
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
    com [3] m is the wrench reference point (centre of mass) in the same frame.

    normals_estimated: the normals were estimated from the points here
    (`estimate_inward_normals`), not given with them. The planner then treats them as
    estimates everywhere (refinement's normal uncertainty), also where they look exact:
    on a noise-free faceted cloud neighbours share their estimated normals to the last
    bit, as a mesh's do, while those beside an edge may still be off."""

    points: np.ndarray
    normals: np.ndarray
    frame: str
    com: np.ndarray
    normals_estimated: bool = False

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
               com: np.ndarray | None = None, normals_estimated: bool = False) -> ObjectCloud:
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
        return cls(points=p, normals=n / norms[:, None], frame=frame, com=c,
                   normals_estimated=bool(normals_estimated))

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
    mode = orientation or ("viewpoint" if viewpoint is not None else "consistent")
    if mode not in ORIENTATIONS:
        raise InvalidInput(f"unknown normal orientation '{mode}' (use {ORIENTATIONS})", mode=mode)
    if mode == "viewpoint" and viewpoint is None:
        raise InvalidInput("orientation 'viewpoint' needs a viewpoint")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    k = int(max(3, min(knn, p.shape[0])))
    param = (o3d.geometry.KDTreeSearchParamKNN(k) if radius is None
             else o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius), max_nn=k))
    pcd.estimate_normals(param)
    fitted = fitted_normals(p, np.asarray(pcd.normals), k)
    centroid = p.mean(axis=0)
    if mode == "viewpoint":
        pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, float).reshape(3))
        n = -np.asarray(pcd.normals)
    elif mode == "centroid":
        n = np.asarray(pcd.normals).copy()
        n[np.einsum("ij,ij->i", n, centroid - p) < 0] *= -1.0
    else:
        pcd.orient_normals_consistent_tangent_plane(k)  # a denser graph flips fewer patches
        n = np.asarray(pcd.normals).copy()
        if np.mean(np.einsum("ij,ij->i", n, centroid - p) > 0) < 0.5:
            n = -n
    # The signs are propagated on the plain estimate, whose normals turn gradually around
    # an edge (Hoppe's propagation is ambiguous across a 90 deg crease), and then given to
    # the fitted one: the two differ by less than 90 deg.
    n = _aligned(fitted, n)
    norms = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norms > 0, norms, 1.0)


CLEAN_OFFSET = 4e-4        # [m] fit residual level below which a cloud counts as noise-free
SHARP_FIT_RATIO = 2.0      # a neighbourhood's quadric fits this much better: a crease is near
SHARP_FIT_TOLERANCE = 3.0  # the point lies on that quadric within this x its fit residual
CLEAN_KNN = 12             # neighbours of a clean cloud's fits (and of the noise level's)
WIDE_SCALE = 3             # the wide fit and the candidates: the WIDE_SCALE x k nearest points
WIDE_FIT_RATIO = 1.2       # a wide fit this close to the small ones' residuals is one smooth patch
FIT_CHUNK = 2048           # points per vectorised block (bounds memory on huge clouds)


def fitted_normals(points: np.ndarray, normals: np.ndarray, knn: int = 30) -> np.ndarray:
    """Unit normals [N, 3] (unoriented, signs as `normals`) re-estimated from local
    quadric fits (`_fit_quadrics`).

    First the cloud's noise level: the lower quartile of the residuals of fits over each
    point's CLEAN_KNN nearest (most such small neighbourhoods lie on one facet or smooth
    patch, even on a coarsely sampled box). Below CLEAN_OFFSET the cloud is clean (a
    mesh's samples): nothing to average, so the fits stay small (CLEAN_KNN points: on a
    low-poly mesh wider fits round off facets the small ones resolve) and each point
    starts from its own small fit's plane. A noisy cloud is fitted over `knn` points,
    starting from `normals`.
    - Beside a crease: a fit across an edge blends the two faces (45 deg off at a box
      edge). Among the neighbourhoods of the point's WIDE_SCALE x k nearest, the one
      with the smallest residual that still passes through the point (within
      SHARP_FIT_TOLERANCE x that residual) lies on one side; where it fits better than
      the point's own by more than SHARP_FIT_RATIO (and, on a noisy cloud, the own fit is
      that much worse than the noise level: the best of many noisy fits is low by
      chance), the normal becomes its quadric's at the point (neighbourhood shifting).
    - One smooth patch of a noisy cloud: where the quadric over the WIDE_SCALE x knn
      nearest fits about as well as the point's own and the noise level do
      (WIDE_FIT_RATIO), the normal is the wide quadric's at the point: three times the
      points average the noise down, and a quadric, unlike a plane, follows the curvature.
    points [N, 3] m, normals [N, 3] unit (the plain estimate, e.g. Open3D's PCA).
    Measurements behind the constants: docs/tuning.md."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    given = np.asarray(normals, dtype=np.float64)
    out = given.copy()
    small = int(min(CLEAN_KNN, len(p)))
    if small <= 6:                   # a quadric needs more than its 6 coefficients
        return out
    tree = cKDTree(p)
    k_noisy = int(min(knn, len(p)))
    distance, near = tree.query(p, k=int(min(len(p), WIDE_SCALE * max(k_noisy, small))))
    fits = _neighbourhood_quadrics(p, near[:, :small])
    noisy = k_noisy > 6 and float(np.percentile(fits[3], 25)) >= CLEAN_OFFSET
    if noisy:
        k = k_noisy
        fits = _neighbourhood_quadrics(p, near[:, :k])
    else:
        k = small
        plane = fits[1][:, :, 0]
        out = _aligned(plane, given)
    centroids, frames, coefs, rms = fits
    near = near[:, :int(min(len(p), WIDE_SCALE * k))]
    # below this residual [m] a fit is exact (rounding of a noise-free plane)
    floor = 1e-6 * float(np.median(distance[:, k - 1]))
    rms = np.maximum(rms, floor)
    noise = float(np.percentile(rms, 25))
    # A shift needs a candidate that fits SHARP_FIT_RATIO x better than the point's own
    # (and, noisy, an own fit that much worse than the noise): only those rows are tried.
    can_shift = rms > SHARP_FIT_RATIO * rms[near].min(axis=1)
    if noisy:
        can_shift &= rms > SHARP_FIT_RATIO * noise
    for start in range(0, len(p), FIT_CHUNK):
        rows = np.arange(start, min(start + FIT_CHUNK, len(p)))
        chosen = np.zeros((len(rows), 3))
        shift = np.zeros(len(rows), dtype=bool)
        tried = np.flatnonzero(can_shift[rows])
        if tried.size:
            cand = near[rows[tried]]                    # [n, reach] candidate neighbourhoods
            normal, offset = _quadric_normals(centroids[cand], frames[cand], coefs[cand],
                                              p[rows[tried]][:, None, :])
            score = np.where(offset <= SHARP_FIT_TOLERANCE * rms[cand], rms[cand], np.inf)
            best = np.argmin(score, axis=1)
            here = np.arange(len(tried))
            shift[tried] = rms[rows[tried]] > SHARP_FIT_RATIO * score[here, best]
            chosen[tried] = normal[here, best]
        smooth = np.zeros(len(rows), dtype=bool)
        if noisy:
            wide_c, wide_f, wide_q, wide_rms = _neighbourhood_quadrics(p, near[rows])
            smooth = ((wide_rms <= WIDE_FIT_RATIO * rms[rows])
                      & (wide_rms <= WIDE_FIT_RATIO * noise))
            chosen[smooth] = _quadric_normals(wide_c, wide_f, wide_q, p[rows])[0][smooth]
        chosen = _aligned(chosen, given[rows])
        replace_rows = shift | smooth
        out[rows[replace_rows]] = chosen[replace_rows]
    return out


def _aligned(vectors: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """vectors [N, 3], each negated where it points away from its reference [N, 3]."""
    return np.where(np.einsum("ij,ij->i", vectors, reference)[:, None] < 0, -vectors, vectors)


def _neighbourhood_quadrics(points: np.ndarray, neighbours: np.ndarray):
    """(centroids [n, 3] m, frames [n, 3, 3], quadric coefficients [n, 6], RMS residuals
    [n] m) of the neighbourhoods `neighbours` [n, k] (indices into points [N, 3])."""
    centroids = points[neighbours].mean(axis=1)
    centred = points[neighbours] - centroids[:, None]
    _, frames = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    coefs, rms = _fit_quadrics(centred, frames)
    return centroids, frames, coefs, rms


def _fit_quadrics(centred: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares quadric heights h = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2 of
    neighbourhoods (centred [n, k, 3]: the neighbours about their centroid [m]; frames
    [n, 3, 3]: covariance eigenvectors, column 0 the plane normal, h along it):
    coefficients [n, 6] and the RMS residuals [n] [m] (k - 6 degrees of freedom; needs
    k > 6)."""
    n, k, _ = centred.shape
    local = np.einsum("nki,nij->nkj", centred, frames)   # (h, u, v) per neighbour
    h, u, v = local[..., 0], local[..., 1], local[..., 2]
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=2)
    AtA = np.einsum("nki,nkj->nij", A, A)
    scale = np.einsum("nii->n", AtA)[:, None, None] / 6.0
    coef = np.linalg.solve(AtA + 1e-12 * scale * np.eye(6),
                           np.einsum("nki,nk->ni", A, h)[..., None])[..., 0]
    residual = h - np.einsum("nki,ni->nk", A, coef)
    return coef, np.sqrt(np.sum(residual ** 2, axis=1) / (k - 6))


def _quadric_normals(centroids: np.ndarray, frames: np.ndarray, coefs: np.ndarray,
                     query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals [..., 3] of quadrics (`_fit_quadrics`; centroids [..., 3] m, frames
    [..., 3, 3], coefs [..., 6]) at the query points [..., 3] m (broadcast), and the
    query points' distances [...] [m] from the quadrics along their frames' normals."""
    local = np.einsum("...i,...ij->...j", query - centroids, frames)
    h, u, v = local[..., 0], local[..., 1], local[..., 2]
    c = np.moveaxis(coefs, -1, 0)
    height = c[0] + c[1] * u + c[2] * v + c[3] * u * u + c[4] * u * v + c[5] * v * v
    slope_u = c[1] + 2.0 * c[3] * u + c[4] * v
    slope_v = c[2] + c[4] * u + 2.0 * c[5] * v
    normal = (frames[..., :, 0] - slope_u[..., None] * frames[..., :, 1]
              - slope_v[..., None] * frames[..., :, 2])
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True), np.abs(h - height)


EDGE_COSINE = 0.95     # mean normal agreement with the neighbours below which a point stays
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
    # Edges and corners are not planes: points whose neighbours' normals disagree, and
    # whose own normal is not the plane's either (one face's normal beside a crease; a
    # noisy normal on a smooth surface is), are fitted to their own side only
    # (_own_side_offsets).
    smooth = ((np.einsum("nkj,nj->nk", normals[idx], normals).mean(axis=1) >= EDGE_COSINE)
              | (np.einsum("ij,ij->i", plane_n, normals) >= EDGE_COSINE))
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
    return replace(cloud, points=points - along[:, None] * normals), noise


def _quadric_residual(centred: np.ndarray, frames: np.ndarray) -> float:
    """Median over neighbourhoods of the RMS residual [m] of their quadric fits
    (`_fit_quadrics`; centred [n, k, 3], frames [n, 3, 3]); inf when there are too few
    neighbours."""
    n, k, _ = centred.shape
    if n == 0 or k <= 6:
        return float("inf")
    return float(np.median(_fit_quadrics(centred, frames)[1]))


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
    estimated = nrm is None or normals == "estimate"
    if estimated:
        nrm = estimate_inward_normals(pts, viewpoint=viewpoint, knn=knn)
    else:
        nrm = nrm[keep]
        if normals == "outward":
            nrm = -nrm
        elif normals == "auto" and not file_sign_known:
            centroid = pts.mean(axis=0)
            if np.mean(np.einsum("ij,ij->i", nrm, centroid - pts) > 0) < 0.5:
                nrm = -nrm
    return ObjectCloud.create(pts, nrm, frame=frame, com=com, normals_estimated=estimated)
