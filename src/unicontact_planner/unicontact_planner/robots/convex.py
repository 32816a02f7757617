"""Collision meshes made usable: outward-wound triangle meshes for surface sampling and
convex bodies (coal `Convex`) for every collision query.

coal answers signed-distance and "overlap deeper than X" queries only between convex
shapes (a BVH mesh has no penetration depth, and refuses a negative security margin), so
each mesh body of a robot becomes its convex hull, or, when the hull lies farther than
`ConvexConfig.concavity_limit` from the mesh surface (a strongly non-convex link), a
convex decomposition by CoACD. Decompositions are slow (seconds) and deterministic
(seeded), so they are computed once per mesh and cached on disk, keyed by a hash of the
mesh's vertices and triangles (after scaling) and of the settings:
$UNICONTACT_CONVEX_CACHE, else ~/.cache/unicontact/convex/. CoACD runs in a child process
with a time limit (its run time on a non-manifold mesh ranges from seconds to minutes);
when it runs out, the hull is kept (and cached).

Surface samples need outward normals, which come from the triangles' winding; CAD
exports often mix windings, so meshes are re-wound consistently (trimesh) and each
connected component is oriented outward: by its signed volume when closed, else by an
area-weighted vote of its normals against the direction away from its centroid.
"""

from __future__ import annotations

import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from unicontact_perception.errors import RobotModelError


@dataclass(frozen=True)
class ConvexConfig:
    """How mesh bodies become convex collision bodies."""

    concavity_limit: float = 3e-3    # [m] hull this far from the mesh surface: decompose
    hull_samples: int = 2000         # hull surface samples that measure that distance
    max_pieces: int = 16             # CoACD's max_convex_hull
    coacd_resolution: int = 500      # CoACD's Hausdorff sampling resolution
    coacd_iterations: int = 60       # CoACD's MCTS iterations
    coacd_timeout_s: float = 30.0    # [s] a slower decomposition is given up (hull kept)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.concavity_limit) and self.concavity_limit > 0):
            raise ValueError("concavity_limit must be > 0 [m]")
        if self.hull_samples < 10 or self.max_pieces < 1:
            raise ValueError("hull_samples must be >= 10 and max_pieces >= 1")


CACHE_VERSION = 2


def cache_dir() -> Path:
    """Where convex decompositions are cached [directory]."""
    env = os.environ.get("UNICONTACT_CONVEX_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "unicontact" / "convex"


# ----- meshes -------------------------------------------------------------------------
def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unnormalised normals [T,3] (twice the area) by each triangle's winding."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    return np.cross(b - a, c - a)


def outward_mesh(vertices: np.ndarray, triangles: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with duplicate vertices merged, degenerate triangles dropped and every
    connected component wound consistently with its normals pointing outward."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(triangles, np.int64),
                           process=True, validate=True)
    if len(mesh.faces) == 0:
        raise RobotModelError("collision mesh has no triangles with positive area")
    trimesh.repair.fix_winding(mesh)
    faces = np.array(mesh.faces)
    verts = np.array(mesh.vertices)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(faces))
    for label in np.unique(labels):
        part = np.flatnonzero(labels == label)
        tri = faces[part]
        a, b, c = (verts[tri[:, i]] for i in range(3))
        volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0
        closed = _is_closed(tri)
        if closed and abs(volume) > 1e-15:
            inward = volume < 0
        else:
            normals = np.cross(b - a, c - a)
            centres = (a + b + c) / 3.0
            centroid = np.average(centres, axis=0, weights=np.linalg.norm(normals, axis=1))
            inward = float(np.einsum("ij,ij->", normals, centres - centroid)) < 0
        if inward:
            faces[part] = tri[:, ::-1]
    return verts, faces


def _is_closed(triangles: np.ndarray) -> bool:
    """Every undirected edge shared by exactly two triangles."""
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def hull_arrays(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull (vertices [V,3], outward triangles [T,3]) of points [N,3] [m]; flat or
    degenerate point sets are joggled by qhull (QJ) instead of failing."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(points, float)
    if len(pts) < 4:
        raise RobotModelError(f"cannot build a convex body from {len(pts)} points")
    try:
        hull = ConvexHull(pts)
    except QhullError:
        try:
            hull = ConvexHull(pts, qhull_options="QJ")
        except QhullError as exc:
            raise RobotModelError(f"cannot build the convex hull of a collision mesh: {exc}"
                                  ) from exc
    used = np.unique(hull.simplices)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    verts, tris = pts[used], remap[hull.simplices]
    centre = verts.mean(axis=0)
    normals = triangle_normals(verts, tris)
    flip = np.einsum("ij,ij->i", normals, verts[tris].mean(axis=1) - centre) < 0
    tris[flip] = tris[flip][:, ::-1]
    return verts, tris


def coal_convex(points: np.ndarray):
    """coal.Convex hull of points [N,3] (qhull, neighbours filled for GJK)."""
    import coal

    verts, _ = hull_arrays(points)
    vec = coal.StdVec_Vec3s()
    for p in verts:
        vec.append(np.asarray(p, float))
    shape = coal.Convex.convexHull(vec, True, None)
    shape.computeLocalAABB()
    return shape   # surfaces.mesh_arrays triangulates it (outward) on first use


def coal_mesh(vertices: np.ndarray, triangles: np.ndarray):
    """coal BVHModelOBBRSS of a triangle mesh."""
    import coal

    shape = coal.BVHModelOBBRSS()
    shape.beginModel(len(triangles), len(vertices))
    shape.addVertices(np.asarray(vertices, float))
    shape.addTriangles(np.asarray(triangles, np.int64))
    shape.endModel()
    shape.computeLocalAABB()
    shape._mesh_arrays = (np.asarray(vertices, float), np.asarray(triangles, int))
    return shape


def hull_concavity(vertices: np.ndarray, triangles: np.ndarray, samples: int,
                   seed: int = 0) -> float:
    """Largest distance [m] from the convex hull's surface (`samples` area-uniform points)
    to the mesh surface: 0 for a convex mesh, the depth of its deepest concavity else."""
    import open3d as o3d

    from .surfaces import sample_triangles

    hv, ht = hull_arrays(vertices)
    pts, _ = sample_triangles(hv, ht, samples, np.random.default_rng(seed))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(triangles, np.uint32)))
    dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    return float(dist.max())


# ----- decomposition (cached) ---------------------------------------------------------
def _mesh_key(vertices: np.ndarray, triangles: np.ndarray, config: ConvexConfig) -> str:
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(vertices, np.float64).tobytes())
    digest.update(np.ascontiguousarray(triangles, np.int64).tobytes())
    digest.update(repr((CACHE_VERSION, config)).encode())
    return digest.hexdigest()[:32]


def _load_cached(path: Path) -> list[np.ndarray] | None:
    try:
        with np.load(path) as data:
            pieces = [data[k] for k in sorted(data.files, key=lambda k: int(k[1:]))]
    except (OSError, ValueError, KeyError, EOFError):
        return None   # missing or corrupt: recompute
    return pieces if pieces and all(p.ndim == 2 and p.shape[1] == 3 for p in pieces) else None


def _store(path: Path, pieces: list[np.ndarray]) -> None:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{f"p{i}": p for i, p in enumerate(pieces)})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(buffer.getvalue())
        tmp.replace(path)   # atomic: concurrent loaders never read half a file
    except OSError:
        pass                # a read-only cache only costs recomputation


def convex_pieces(vertices: np.ndarray, triangles: np.ndarray,
                  config: ConvexConfig = ConvexConfig()) -> list[np.ndarray]:
    """Vertex sets [V_i,3] of the convex bodies covering a mesh (cached on disk): each
    connected part (at most `max_pieces` of them, else the mesh as one part) as its hull
    when that hull is within `concavity_limit` of the part's surface, else as CoACD's
    pieces of that part."""
    vertices = np.asarray(vertices, float)
    triangles = np.asarray(triangles, np.int64)
    key = _mesh_key(vertices, triangles, config)
    path = cache_dir() / f"{key}.npz"
    cached = _load_cached(path)
    if cached is not None:
        return cached
    pieces = []
    for part_vertices, part_triangles in _parts(vertices, triangles, config.max_pieces):
        hull_vertices, _ = hull_arrays(part_vertices)
        if hull_concavity(part_vertices, part_triangles, config.hull_samples, config.seed) \
                > config.concavity_limit:
            pieces += _decompose(part_vertices, part_triangles, config) or [hull_vertices]
        else:
            pieces.append(hull_vertices)
    _store(path, pieces)
    return pieces


def _parts(vertices: np.ndarray, triangles: np.ndarray, max_parts: int):
    """The mesh's connected parts (shared vertices after merging duplicates) with at
    least 4 vertices, or the whole mesh when there are more than `max_parts`."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, triangles, process=True)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(mesh.faces))
    if len(np.unique(labels)) == 1 or len(np.unique(labels)) > max_parts:
        return [(vertices, triangles)]
    out = []
    for label in np.unique(labels):
        faces = np.asarray(mesh.faces)[labels == label]
        used, inverse = np.unique(faces, return_inverse=True)
        if len(used) >= 4:
            out.append((np.asarray(mesh.vertices)[used], inverse.reshape(-1, 3)))
    return out or [(vertices, triangles)]


def _decompose(vertices: np.ndarray, triangles: np.ndarray, config: ConvexConfig
               ) -> list[np.ndarray]:
    """CoACD's pieces' vertices, computed in a child process stopped after
    `config.coacd_timeout_s`; [] when CoACD fails, gives nothing usable or runs out of
    time (the caller then keeps the hull)."""
    import json
    import subprocess
    import sys
    import tempfile

    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    # CoACD's threshold is a concavity relative to the mesh size; below 0.05 its run time
    # explodes (minutes on a 20 cm arm link).
    threshold = float(np.clip(config.concavity_limit / max(diagonal, 1e-9), 0.05, 0.2))
    settings = {"threshold": threshold, "max_convex_hull": config.max_pieces,
                "preprocess_mode": "auto", "resolution": config.coacd_resolution,
                "mcts_iterations": config.coacd_iterations, "mcts_nodes": 10,
                "seed": config.seed}
    with tempfile.TemporaryDirectory(prefix="unicontact-coacd-") as tmp:
        source, target = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(source, vertices=vertices, triangles=triangles,
                 settings=json.dumps(settings))
        try:
            run = subprocess.run([sys.executable, "-m", "unicontact_planner.robots.coacd_worker",
                                  str(source), str(target)], capture_output=True,
                                 timeout=config.coacd_timeout_s)
        except (subprocess.TimeoutExpired, OSError):
            return []
        if run.returncode != 0 or not target.is_file():
            return []
        pieces = _load_cached(target) or []
    return [p for p in pieces if len(p) >= 4]


# ----- geometry models ----------------------------------------------------------------
def with_geometry(obj, geometry, name: str | None = None):
    """A copy of pinocchio GeometryObject `obj` (same joint, frame, placement) holding
    another coal shape."""
    import pinocchio as pin

    out = pin.GeometryObject(name or obj.name, int(obj.parentJoint), int(obj.parentFrame),
                             pin.SE3(obj.placement), geometry)
    out.meshPath, out.meshScale = obj.meshPath, np.array(obj.meshScale)
    return out


def prepared_collision_model(gmodel, mesh_semantics: str):
    """The description's collision bodies ready for sampling: primitives unchanged; a
    mesh re-wound outward (`mesh_semantics` "triangles": URDF, the mesh is the surface)
    or replaced by its convex hull ("hull": MJCF, where MuJoCo collides a mesh geom as
    its convex hull)."""
    import coal
    import pinocchio as pin

    from .surfaces import mesh_arrays

    if mesh_semantics not in ("triangles", "hull"):
        raise ValueError(f"mesh_semantics must be 'triangles' or 'hull', got {mesh_semantics}")
    out = pin.GeometryModel()
    for obj in gmodel.geometryObjects:
        shape = obj.geometry
        if isinstance(shape, coal.BVHModelBase):
            verts, tris = mesh_arrays(shape)
            try:
                shape = (coal_convex(verts) if mesh_semantics == "hull"
                         else coal_mesh(*outward_mesh(verts, tris)))
            except RobotModelError as exc:
                raise RobotModelError(f"collision mesh of '{obj.name}' ({obj.meshPath}) is "
                                      f"unusable: {exc}", geometry=obj.name,
                                      mesh=obj.meshPath) from exc
        out.addGeometryObject(with_geometry(obj, shape))
    return out


def convex_geometry_model(gmodel, config: ConvexConfig = ConvexConfig()):
    """Every body of `gmodel` as convex coal shapes for collision queries: primitives and
    Convex as they are, each mesh as its hull or its cached decomposition (pieces named
    `<name>#<k>`, all on the mesh's frame)."""
    import coal
    import pinocchio as pin

    from .surfaces import mesh_arrays

    out = pin.GeometryModel()
    for obj in gmodel.geometryObjects:
        shape = obj.geometry
        if isinstance(shape, coal.BVHModelBase):
            pieces = convex_pieces(*mesh_arrays(shape), config)
            for k, points in enumerate(pieces):
                name = obj.name if len(pieces) == 1 else f"{obj.name}#{k}"
                out.addGeometryObject(with_geometry(obj, coal_convex(points), name))
        else:
            shape.computeLocalAABB()
            out.addGeometryObject(with_geometry(obj, shape))
    return out
