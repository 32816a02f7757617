"""The measurements behind `unicontact bench field` (bench/field.py): dev-object clouds,
band queries with their exact signed distance, the readings compared and their figures.

Objects: the bench shapes of bench/objects.py (sphere, box, cylinder, superquadric, convex,
union; `--per-kind` seeds each) and the Open3D primitives of bench/meshes.py (torus, cone,
tetrahedron, octahedron, icosahedron). Clouds per object: `closed`, 2048 area-uniform
samples with exact inward normals; `view`, one Kinect-like view (bench/objects.py
partial_cloud; for the meshes the same camera model by Open3D ray casting), normals
estimated, then smoothed as the pipeline does (stages.bounded_cloud ->
object_cloud.smoothing, 16 neighbours).

Queries: points within BAND of the true surface: dense surface samples moved by a
random direction and a distance uniform in [0, BAND], half of them drawn from samples
near a sharp feature (edge, corner, crease: a dense sample whose 24 nearest dense
neighbours include a normal more than 30 deg off its own). A query is `edge` when such a
feature sample lies within |d| + 3 mm of it, else `smooth`. Truth: the exact signed
distance (bench/objects.py shapes; the meshes' Open3D signed distance).

Figures per reading, cloud type and edge/smooth (depth D = -sdf, > 0 inside; reading P):
    false_inside   of the queries with D < -0.5 mm (truly outside), the fraction with
                   P > 1.2 mm (read as deeper than the pipeline accepts: a valid grasp
                   refused)
    false_outside  of the queries with D > 1.2 mm (truly inside), the fraction with P <= 0
                   (read as free: an unsafe grasp accepted)
    abs error      p50 / p95 / max of |P - D| [mm]
On a view the cloud says nothing of the surface the camera did not see: false_inside and
the errors count only queries whose nearest true surface point was observed (a cloud
point within OBSERVED_RADIUS of it whose normal is within 30 deg of the true one) and,
for false_inside, that lie in front of the visible surface along the camera ray
(`seen`); false_outside counts every truly inside
query; `unseen_free` is the fraction of the truly outside queries more than 2 mm behind
the visible surface (`unseen`) read as free (P <= 0; "unseen space is not free space").
Readings (READINGS): nearest (the previous PotentialField), imls, field (the new
PotentialField), field_spatial (without a view's image-plane anchor), winding_field and
winding_imls (the generalized winding number's sign, brute force, closed clouds only).
Timing: each reading evaluates the same queries of each cloud in the same run; `ratio` is
its time over the nearest-point reading's (min of REPEATS alternating runs). At scale:
nearest vs field on `--scale-queries` queries per call (the band queries repeated) for
the box and union clouds, SCALE_REPEATS alternating runs, and the build times.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

BAND = 0.01                 # [m] queries within this of the true surface
OUTSIDE_MARGIN = 0.5e-3     # [m] truly outside by more than this ...
ACCEPT_DEPTH = 1.2e-3       # [m] ... read deeper than the acceptance depth: false inside
UNSEEN_DEPTH = 2e-3         # [m] behind the visible surface along the ray by more than this
OBSERVED_RADIUS = 3e-3      # [m] a true surface point this near a view's cloud was observed
FEATURE_COS = np.cos(np.radians(30.0))
FEATURE_NEIGHBOURS = 24
EDGE_RADIUS = 3e-3          # [m]
DENSE_SAMPLES = 20000
CLOUD_POINTS = 2048
REPEATS = 3
SCALE_REPEATS = 5
MESH_NAMES = ("torus", "cone", "tetrahedron", "octahedron", "icosahedron")


@dataclass
class FieldCase:
    """One cloud of one dev object, with what the truth needs.

    points, normals: the cloud [N,3] [m] and inward unit normals; sdf: exact signed
    distance [L,3] -> [L] m (< 0 inside); surface, surface_normals: dense true surface
    samples [M,3] and outward unit normals; camera [3] (views) and first_hit(origin,
    directions [L,3], limit [L]) -> [L] ray length to the first surface [m] (inf: none
    within limit)."""

    name: str
    kind: str
    cloud: str
    points: np.ndarray
    normals: np.ndarray
    sdf: Callable[[np.ndarray], np.ndarray]
    surface: np.ndarray
    surface_normals: np.ndarray
    camera: np.ndarray | None = None
    first_hit: Callable | None = None


def _sphere_trace(shape, radius: float) -> Callable:
    """first_hit for a bench shape (its `step` never overshoots), inside a sphere of
    `radius` [m] about the origin."""
    def first_hit(origin: np.ndarray, dirs: np.ndarray, limit: np.ndarray) -> np.ndarray:
        along = dirs @ -origin
        miss = np.linalg.norm(-origin[None] - along[:, None] * dirs, axis=1)
        t = along - np.sqrt(np.maximum(radius ** 2 - miss ** 2, 0.0))
        hit = np.full(len(dirs), np.inf)
        active = miss < radius
        for _ in range(400):
            idx = np.flatnonzero(active)
            if not len(idx):
                break
            s = shape.step(origin + t[idx, None] * dirs[idx])
            close = s < 2e-5
            hit[idx[close]] = t[idx[close]]
            active[idx[close]] = False
            t[idx[~close]] += np.maximum(s[~close], 1e-5)
            active[idx[t[idx] > limit[idx]]] = False
        return hit
    return first_hit


def _mesh_first_hit(scene) -> Callable:
    import open3d as o3d

    def first_hit(origin: np.ndarray, dirs: np.ndarray, limit: np.ndarray) -> np.ndarray:
        rays = np.hstack([np.broadcast_to(origin, dirs.shape), dirs]).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
        return np.where(np.isfinite(t) & (t <= limit), t, np.inf)
    return first_hit


def render_mesh_view(mesh, camera: np.ndarray, n: int, rng: np.random.Generator):
    """A Kinect-like view of an Open3D mesh (bench/objects.py's camera and noise model,
    ray cast by Open3D): points [<=n,3] and estimated inward normals."""
    import open3d as o3d

    from unicontact_perception.object_cloud import estimate_inward_normals

    from .objects import KINECT_FX, MAX_INCIDENCE, kinect_axial_sigma

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    dist = float(np.linalg.norm(camera))
    z_axis = -camera / dist
    x_axis = np.cross(z_axis, [0.0, 0.0, 1.0] if abs(z_axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    radius = float(np.linalg.norm(np.asarray(mesh.vertices), axis=1).max()) * 1.05
    half_px = int(np.ceil(KINECT_FX * radius / np.sqrt(dist ** 2 - radius ** 2))) + 1
    u, v = np.meshgrid(np.arange(-half_px, half_px + 1), np.arange(-half_px, half_px + 1))
    d_cam = np.stack([u.ravel() / KINECT_FX, v.ravel() / KINECT_FX, np.ones(u.size)], axis=1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    dirs = d_cam @ np.stack([x_axis, y_axis, z_axis])
    rays = np.hstack([np.broadcast_to(camera, dirs.shape), dirs]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy().astype(float)
    hit = np.isfinite(t)
    normals = ans["primitive_normals"].numpy().astype(float)[hit]
    dirs, t, d_cam = dirs[hit], t[hit], d_cam[hit]
    incidence = np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", -dirs, normals)), -1, 1))
    keep = incidence < MAX_INCIDENCE
    dirs, t, d_cam, incidence = dirs[keep], t[keep], d_cam[keep], incidence[keep]
    sigma = kinect_axial_sigma(t * d_cam[:, 2], incidence)
    points = camera + (t + rng.normal(size=len(t)) * sigma)[:, None] * dirs
    if len(points) > n:
        points = points[np.sort(rng.choice(len(points), size=int(n), replace=False))]
    return points, estimate_inward_normals(points, viewpoint=camera, knn=30), scene


def _view_camera(rng: np.random.Generator) -> np.ndarray:
    from .objects import CAMERA_DISTANCE

    view = rng.normal(size=3)
    return rng.uniform(*CAMERA_DISTANCE) * view / np.linalg.norm(view)


def _pipeline_smoothing(points: np.ndarray, normals: np.ndarray):
    """The cloud the pipeline's field sees (stages.bounded_cloud: object_cloud.smoothing,
    16 neighbours)."""
    from unicontact_perception.object_cloud import ObjectCloud, smoothing

    cloud, _ = smoothing(ObjectCloud.create(points, normals, frame="object",
                                            com=np.zeros(3)), 16)
    return cloud.points, cloud.normals


def make_cases(seed: int = 0, per_kind: int = 2, meshes: bool = True,
               views: bool = True) -> list[FieldCase]:
    """The dev objects' clouds (module doc), deterministic from `seed`."""
    from .objects import KINDS, make_object

    cases: list[FieldCase] = []
    for kind in KINDS:
        for j in range(per_kind):
            obj_seed = 7_000 + 100 * seed + j
            obj = make_object(kind, obj_seed, f"{kind}_{obj_seed}")
            rng = np.random.default_rng([seed, obj_seed])
            surface, out = obj.shape.sample(DENSE_SAMPLES, rng)
            cloud = obj.uniform_cloud(CLOUD_POINTS, seed=obj_seed + 1)
            cases.append(FieldCase(obj.name, kind, "closed", cloud.points, cloud.normals,
                                   obj.signed_distance, surface, out))
            if views:
                camera = _view_camera(rng)
                dist = float(np.linalg.norm(camera))
                view = obj.partial_cloud(CLOUD_POINTS, seed=obj_seed + 2, view=camera / dist,
                                         distance=dist)
                pts, nrm = _pipeline_smoothing(view.points, view.normals)
                cases.append(FieldCase(obj.name, kind, "view", pts, nrm, obj.signed_distance,
                                       surface, out, camera,
                                       _sphere_trace(obj.shape, 0.5 * np.sqrt(3) * obj.size
                                                     * 1.05)))
    if meshes:
        from .meshes import make_mesh, mesh_signed_distance, sample_surface

        rng = np.random.default_rng([seed, 1])
        for name in MESH_NAMES:
            mesh = make_mesh(name, rng)
            sdf = mesh_signed_distance(mesh)
            points, normals = sample_surface(mesh, CLOUD_POINTS, rng)
            surface, inward = sample_surface(mesh, DENSE_SAMPLES, rng)
            cases.append(FieldCase(f"mesh_{name}", "mesh", "closed", points, normals, sdf,
                                   surface, -inward))
            if views:
                camera = _view_camera(rng)
                pts, nrm, scene = render_mesh_view(mesh, camera, CLOUD_POINTS, rng)
                pts, nrm = _pipeline_smoothing(pts, nrm)
                cases.append(FieldCase(f"mesh_{name}", "mesh", "view", pts, nrm, sdf,
                                       surface, -inward, camera, _mesh_first_hit(scene)))
    return cases


@dataclass
class Queries:
    """Band queries of one case: points [L,3], true depth [L] m (> 0 inside), edge [L]
    bool, and for views seen / unseen [L] bool (both False: within UNSEEN_DEPTH behind
    the visible surface) and observed [L] bool (module doc; all True on closed clouds)."""

    points: np.ndarray
    depth: np.ndarray
    edge: np.ndarray
    seen: np.ndarray
    unseen: np.ndarray
    observed: np.ndarray


def feature_samples(surface: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Mask [M] of dense surface samples near a sharp feature (module doc)."""
    from scipy.spatial import cKDTree

    _, idx = cKDTree(surface).query(surface, k=FEATURE_NEIGHBOURS)
    return np.einsum("mkc,mc->mk", normals[idx], normals).min(axis=1) < FEATURE_COS


def band_queries(case: FieldCase, count: int, rng: np.random.Generator) -> Queries:
    """`count` queries within BAND of the true surface (module doc)."""
    from scipy.spatial import cKDTree

    feature = np.flatnonzero(feature_samples(case.surface, case.surface_normals))
    points, depth = [], []
    have = 0
    while have < count:
        m = 2 * count
        base = rng.integers(0, len(case.surface), size=m)
        if len(feature):
            half = rng.random(m) < 0.5
            base[half] = feature[rng.integers(0, len(feature), size=int(half.sum()))]
        u = rng.normal(size=(m, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        x = case.surface[base] + (BAND * rng.random(m))[:, None] * u
        d = -case.sdf(x)
        keep = np.abs(d) <= BAND
        points.append(x[keep])
        depth.append(d[keep])
        have += int(keep.sum())
    x, d = np.concatenate(points)[:count], np.concatenate(depth)[:count]
    if len(feature):
        to_feature = cKDTree(case.surface[feature]).query(x)[0]
        edge = to_feature <= np.abs(d) + EDGE_RADIUS
    else:
        edge = np.zeros(len(x), bool)
    seen = np.ones(len(x), bool)
    unseen = np.zeros(len(x), bool)
    observed = np.ones(len(x), bool)
    if case.camera is not None:
        foot = cKDTree(case.surface).query(x)[1]
        near = cKDTree(case.points).query_ball_point(case.surface[foot], OBSERVED_RADIUS)
        observed = np.array([bool(len(j)) and bool(np.max(
            -case.normals[j] @ case.surface_normals[f]) >= FEATURE_COS)
            for j, f in zip(near, foot)])
        ray = x - case.camera
        length = np.linalg.norm(ray, axis=1)
        hit = case.first_hit(case.camera, ray / length[:, None], length + 0.01)
        seen = hit > length
        unseen = length > hit + UNSEEN_DEPTH
    return Queries(x, d, edge, seen, unseen, observed)


def reading_figures(potential: np.ndarray, q: Queries, view: bool) -> dict:
    """Counts behind the module doc's figures for one reading on one case's queries,
    split by edge / smooth: {split: {counts and |P - D| errors [m]}}."""
    out = {}
    for split, mask in (("edge", q.edge), ("smooth", ~q.edge)):
        known = mask & q.observed & (q.seen | (q.depth > 0))
        outside = mask & q.observed & q.seen & (q.depth < -OUTSIDE_MARGIN)
        inside = mask & (q.depth > ACCEPT_DEPTH)
        unseen_out = mask & q.unseen & (q.depth <= 0) if view else np.zeros_like(mask)
        out[split] = {
            "outside": int(outside.sum()),
            "false_inside": int(np.sum(outside & (potential > ACCEPT_DEPTH))),
            "inside": int(inside.sum()),
            "false_outside": int(np.sum(inside & (potential <= 0.0))),
            "unseen_outside": int(unseen_out.sum()),
            "unseen_free": int(np.sum(unseen_out & (potential <= 0.0))),
            "errors": np.abs(potential[known] - q.depth[known]),
        }
    return out


def summarise(parts: list[dict]) -> dict:
    """Pool reading_figures over cases: rates and error percentiles [mm]."""
    errors = np.concatenate([p["errors"] for p in parts]) if parts else np.zeros(0)
    total = {key: sum(p[key] for p in parts) for key in
             ("outside", "false_inside", "inside", "false_outside", "unseen_outside",
              "unseen_free")}
    rate = lambda a, b: total[a] / total[b] if total[b] else 0.0  # noqa: E731
    pct = lambda p: float(np.percentile(errors, p)) * 1e3 if len(errors) else 0.0  # noqa: E731
    return {**total, "n": int(len(errors)),
            "false_inside_rate": rate("false_inside", "outside"),
            "false_outside_rate": rate("false_outside", "inside"),
            "unseen_free_rate": rate("unseen_free", "unseen_outside"),
            "err_p50_mm": pct(50), "err_p95_mm": pct(95),
            "err_max_mm": float(errors.max()) * 1e3 if len(errors) else 0.0}


# --- readings compared (the chosen one is potential_field.PotentialField) -----------------

class NearestPointField:
    """The reading before the cell field, as it was (kept for comparison): P = n_p . (x - p)
    at the nearest cloud point p; on a closed cloud Hoppe et al.'s validity test (a point
    projecting farther than 1.5 x p's 8th-neighbour distance from p reads as outside at
    |x - p|); points beyond the cloud's bounding box grown by `reach` read -reach."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, closed: bool | None = None,
                 reach: float = 0.02, lateral_factor: float = 1.5) -> None:
        from scipy.spatial import cKDTree

        from ..potential_field import is_closed_cloud

        self.points = np.asarray(points, float)
        self.normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        self.reach = float(reach)
        self.box_lower = self.points.min(axis=0) - reach
        self.box_upper = self.points.max(axis=0) + reach
        self.tree = cKDTree(self.points)
        self.closed = is_closed_cloud(self.normals) if closed is None else bool(closed)
        self._valid_radius_sq = None
        if self.closed and len(points) > 8:
            spacing = self.tree.query(self.points, k=9)[0][:, -1]
            self._valid_radius_sq = (lateral_factor * spacing) ** 2

    def potential(self, query: np.ndarray) -> np.ndarray:
        inside_box = np.all((query >= self.box_lower) & (query <= self.box_upper), axis=1)
        out = np.full(len(query), -self.reach)
        near = query[inside_box]
        _, idx = self.tree.query(near)
        offset = near - self.points[idx]
        along = np.einsum("ij,ij->i", self.normals[idx], offset)
        if self._valid_radius_sq is not None:
            distance_sq = np.einsum("ij,ij->i", offset, offset)
            beyond = distance_sq - along ** 2 > self._valid_radius_sq[idx]
            along[beyond] = -np.sqrt(distance_sq[beyond])
        out[inside_box] = along
        return out


class ImlsField:
    """Implicit moving least squares (Kolluri 2008): the Gaussian-weighted mean of the k
    nearest samples' plane readings, width `width` x the cloud's median neighbour spacing;
    beyond the cloud's bounding box grown by `reach`, -reach (as the other readings)."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, k: int = 8,
                 width: float = 1.0, reach: float = 0.02) -> None:
        from scipy.spatial import cKDTree

        self.points = np.asarray(points, float)
        self.normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        self.tree = cKDTree(self.points)
        self.k = int(min(k, len(points)))
        spacing = float(np.median(self.tree.query(self.points, k=2)[0][:, 1]))
        self.inv_h2 = 1.0 / (width * spacing) ** 2
        self.reach = float(reach)
        self.box_lower = self.points.min(axis=0) - reach
        self.box_upper = self.points.max(axis=0) + reach

    def potential(self, query: np.ndarray) -> np.ndarray:
        inside_box = np.all((query >= self.box_lower) & (query <= self.box_upper), axis=1)
        out = np.full(len(query), -self.reach)
        near = query[inside_box]
        dist, idx = self.tree.query(near, k=self.k)
        dist, idx = dist.reshape(len(near), -1), idx.reshape(len(near), -1)
        planes = np.einsum("lkc,lkc->lk", self.normals[idx], near[:, None] - self.points[idx])
        w = np.exp(-(dist ** 2 - dist[:, :1] ** 2) * self.inv_h2)
        out[inside_box] = np.sum(w * planes, axis=1) / np.sum(w, axis=1)
        return out


class WindingSignField:
    """Sign from the generalized winding number of the oriented cloud (Barill et al.
    2018: w(x) = sum_i a_i n_i.(p_i - x) / (4 pi |p_i - x|^3), outward n_i, area a_i = pi
    r_i^2 / 8 with r_i the 8th-neighbour distance; inside where w > 1/2), magnitude from
    `magnitude`'s reading. Brute force O(N) per query: a bench reference, not a candidate
    for 1e5 queries."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, magnitude) -> None:
        from scipy.spatial import cKDTree

        self.points = np.asarray(points, float)
        self.outward = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
        r8 = cKDTree(self.points).query(self.points, k=9)[0][:, -1]
        self.area = np.pi * r8 ** 2 / 8.0
        self.magnitude = magnitude

    def winding(self, query: np.ndarray, chunk: int = 2000) -> np.ndarray:
        out = np.empty(len(query))
        for s in range(0, len(query), chunk):
            d = self.points[None] - query[s:s + chunk, None]
            r3 = np.maximum(np.linalg.norm(d, axis=2), 1e-6) ** 3
            out[s:s + chunk] = (np.einsum("lnc,nc->ln", d, self.outward) / r3) @ self.area
        return out / (4 * np.pi)

    def potential(self, query: np.ndarray) -> np.ndarray:
        sign = np.where(self.winding(query) > 0.5, 1.0, -1.0)
        return sign * np.abs(self.magnitude.potential(query))


class _Field:
    """The chosen reading (potential_field.PotentialField) behind the comparison API;
    spatial_only: without a view's image-plane anchor (and its box behind the view), to
    show what that anchor does."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, closed: bool,
                 spatial_only: bool = False) -> None:
        from ..potential_field import PotentialField

        self.field = PotentialField(points, normals, closed=closed)
        if spatial_only:
            self.field._image = self.field._view_frame = None

    def potential(self, query: np.ndarray) -> np.ndarray:
        return self.field.evaluate(query).potential


READINGS: dict[str, Callable] = {
    "nearest": lambda p, n, closed: NearestPointField(p, n, closed),
    "imls": lambda p, n, closed: ImlsField(p, n),
    "field": lambda p, n, closed: _Field(p, n, closed),
    "field_spatial": lambda p, n, closed: _Field(p, n, closed, spatial_only=True),
    "winding_field": lambda p, n, closed: (WindingSignField(p, n, _Field(p, n, closed))
                                           if closed else None),
    "winding_imls": lambda p, n, closed: (WindingSignField(p, n, ImlsField(p, n))
                                          if closed else None),
}


def evaluate_readings(cases: list[FieldCase], names: list[str], count: int, seed: int,
                      repeats: int = REPEATS) -> dict:
    """{reading: {cloud type: {split: [per-case reading_figures]}}, "time": {reading:
    {case index: s}}} for the readings `names` (READINGS) on `count` queries per case."""
    results: dict = {name: {} for name in names}
    times: dict = {name: {} for name in names}
    for i, case in enumerate(cases):
        q = band_queries(case, count, np.random.default_rng([seed, i]))
        closed = case.cloud == "closed"
        readings = {name: READINGS[name](case.points, case.normals, closed) for name in names}
        best = {name: np.inf for name in names}
        values = {}
        for _ in range(repeats):   # alternate, so that load on the machine hits all alike
            for name, reading in readings.items():
                if reading is None:
                    continue
                t = time.perf_counter()
                values[name] = reading.potential(q.points)
                best[name] = min(best[name], time.perf_counter() - t)
            if any(name.startswith("winding") for name in names):
                repeats = 1   # brute force: one run is long enough to time
        for name in names:
            if readings[name] is None:
                continue
            times[name][i] = best[name]
            figures = reading_figures(values[name], q, case.cloud == "view")
            for split, fig in figures.items():
                results[name].setdefault(case.cloud, {}).setdefault(split, []).append(
                    {**fig, "case": case.name})
    return {"readings": results, "time": times}


def time_at_scale(cases: list[FieldCase], count: int, seed: int) -> list[dict]:
    """Build and evaluate times [ms] of the nearest-point reading and the field on `count`
    queries per call, for the first box and union clouds of each type (module doc)."""
    from ..potential_field import PotentialField

    rows = []
    for i, case in enumerate(cases):
        if case.kind not in ("box", "union") or any(
                r["kind"] == case.kind and r["cloud"] == case.cloud for r in rows):
            continue
        q = band_queries(case, 6000, np.random.default_rng([seed, i])).points
        query = np.tile(q, (int(np.ceil(count / len(q))), 1))[:count]
        build = {"nearest": np.inf, "field": np.inf}
        evaluate = {"nearest": np.inf, "field": np.inf}
        for _ in range(SCALE_REPEATS):
            t = time.perf_counter()
            old = NearestPointField(case.points, case.normals)
            build["nearest"] = min(build["nearest"], time.perf_counter() - t)
            t = time.perf_counter()
            new = PotentialField(case.points, case.normals)
            build["field"] = min(build["field"], time.perf_counter() - t)
            t = time.perf_counter()
            old.potential(query)
            evaluate["nearest"] = min(evaluate["nearest"], time.perf_counter() - t)
            t = time.perf_counter()
            new.evaluate(query)
            evaluate["field"] = min(evaluate["field"], time.perf_counter() - t)
        rows.append({"case": case.name, "kind": case.kind, "cloud": case.cloud,
                     "points": len(case.points), "queries": count,
                     **{f"build_{k}_ms": 1e3 * v for k, v in build.items()},
                     **{f"evaluate_{k}_ms": 1e3 * v for k, v in evaluate.items()},
                     "ratio": evaluate["field"] / evaluate["nearest"]})
    return rows


