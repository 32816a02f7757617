"""Object meshes for held-out benches: third-party meshes nobody here designed, plus a few
of our own for development, repaired into solids a bench can trust.

Sources (fetched through scenarios/third_party.py, never vendored):
    robosuite   robosuite 1.5.2 models/assets/objects/*.xml: each XML's mesh asset (file and
                scale, MuJoCo's binary .msh read here) — bottle, bread, can, cereal, lemon, milk
    pybullet    pybullet 3.2.7 pybullet_data: named objects (PYBULLET_NAMED: the URDF's visual
                mesh and scale, or a bare OBJ) and random_urdfs/NNN (1000 random blobs)
    ours        Open3D primitives (torus, cone, tetrahedron, octahedron, icosahedron) and
                sharp-edged ones built here (cube, triangular prism, an open cup, a low-poly
                hull): DEV only

The split is fixed here, not by any run's seed (docs/benchmarks.md):
    DEV      OURS + random_urdfs 000-019: development and any tuning
    HELDOUT  every robosuite object, every PYBULLET_NAMED object, then random_urdfs drawn
             from 500-999 in the order of a permutation seeded HELDOUT_DRAW_SEED until the
             set holds HELDOUT_TARGET objects; nobody tunes on it.

Repair (prepare): texture / normal seams merged, the mesh split into connected components,
each closed one oriented outward (trimesh fix_normals; volume > 0); tiny components
(< MIN_COMPONENT_FRACTION of the surface) dropped. A solid is either
    "union"   every component closed: the solid is their union (random blobs and convex
              decompositions are overlapping closed pieces): inside = inside any component
              (Open3D ray-parity sign, majority of 3 rays per component); signed
              distance = the least over the components: exact outside; inside, the depth
              within the deepest component, a lower bound of the depth in the union that
              is exact but near the seams where components overlap
    "open"    some component open: inside = generalized winding number > 1/2 (Jacobson et
              al. 2013: robust to holes, where ray parity is not: a 9-ray majority read
              a gripper 84 mm from an open mug as inside it); distance = to the nearest
              triangle (Open3D); task directories written before call it "rays"
and its sign is checked on surface samples 0.5 mm along (outside) and against (inside)
the outward normals: a mesh where more than SIGN_TOLERANCE of either disagree is dropped
with the reason (2 % for "open"; 5 % for closed components, whose sign is exact by
construction: there the check catches a wrong orientation, ~50-100 % wrong, while
features thinner than 0.5 mm cost a few %). The surface the clouds sample is the union's boundary (component samples
inside another component rejected). Placement: scaled (uniformly, after the asset's own
scale) so the largest bounding-box edge is a seeded value in SIZE_RANGE, turned by a seeded
random rotation, centred at the volume centroid (centre of mass of a uniform solid: signed
tetrahedra for one closed component, else MONTE_CARLO_POINTS seeded samples in the turned
bounding box: ~0.3 mm per axis, 1 sigma, on a 9 cm open cup).
Everything about an object depends only on (seed, its name).
"""

from __future__ import annotations

import logging
import struct
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from unicontact_perception.errors import InvalidInput

from .third_party import AssetUnavailable, pybullet_data, robosuite_assets

log = logging.getLogger(__name__)

SIZE_RANGE = (0.07, 0.13)           # [m] largest bounding-box edge
SIGN_OFFSET = 5e-4                  # [m] sign check offset along the normals
SIGN_TOLERANCE = {"open": 0.02, "union": 0.05}   # largest share of disagreeing points
SIGN_SAMPLES = 4000
MIN_COMPONENT_FRACTION = 1e-3       # of the total surface area
MONTE_CARLO_POINTS = 100_000

OURS = ("torus", "cone", "tetrahedron", "octahedron", "icosahedron",
        "cube", "prism", "cup", "lowpoly")
DEV_RANDOM_URDFS = tuple(range(0, 20))
HELDOUT_RANDOM_POOL = tuple(range(500, 1000))
HELDOUT_DRAW_SEED = 21
HELDOUT_TARGET = 48
# name: path in pybullet_data (a URDF: its first visual mesh and scale; else the mesh itself)
PYBULLET_NAMED = {
    "duck": "duck_vhacd.urdf", "teddy": "teddy_vhacd.urdf", "bunny": "bunny.obj",
    "mug": "objects/mug.urdf", "lego": "lego/lego.urdf", "jenga": "jenga/jenga.urdf",
    "soccerball": "soccerball.urdf", "torus": "torus/torus_textured.obj",
    "concave_box": "toys/concave_box.urdf", "toy_cube": "toys/cube.obj",
    "toy_cylinder": "toys/cylinder.obj", "prism": "toys/prism.obj",
    "shape_sorter": "toys/shape_sorter.obj", "domino": "domino/domino.urdf",
    "sphere": "sphere_smooth.obj", "stone": "stone.obj", "tray": "tray/tray.urdf",
    "cube": "cube.urdf"}
SETS = ("dev", "heldout")


class DroppedMesh(InvalidInput):
    """A mesh a bench cannot trust (details: name, reason)."""


@dataclass(frozen=True)
class RawMesh:
    """A mesh as its source gives it (asset scale applied) [m or the asset's units]."""

    name: str
    source: str
    vertices: np.ndarray
    faces: np.ndarray
    origin: str = ""        # the file it came from


@dataclass(frozen=True)
class ThirdPartyObject:
    """A placed solid (object frame: centre of mass at the origin). vertices [V,3] m and
    faces [F,3] of all kept components (outward winding); component_faces: each
    component's face index range; solid: "union" | "open" (module doc)."""

    name: str
    source: str
    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    component_faces: tuple[tuple[int, int], ...] = field(repr=False)
    solid: str
    size: float                        # [m] largest bounding-box edge before the rotation
    rotation: np.ndarray = field(repr=False)
    origin: str = ""
    notes: tuple[str, ...] = ()

    @property
    def com(self) -> np.ndarray:
        return np.zeros(3)

    @cached_property
    def _sdf(self) -> "MeshSolid":
        return MeshSolid(self.vertices, self.faces, self.component_faces, self.solid)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """[L] m, negative inside, for points [L,3] m (object frame)."""
        return self._sdf.signed_distance(points)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return self._sdf.inside(points)

    def sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n area-uniform points [n,3] on the solid's boundary, outward unit normals [n,3]."""
        return self._sdf.sample_boundary(int(n), rng)

    def describe(self) -> dict:
        return {"name": self.name, "source": self.source, "origin": self.origin,
                "solid": self.solid, "size_m": self.size, "faces": int(len(self.faces)),
                "components": len(self.component_faces),
                "rotation": np.asarray(self.rotation).tolist(), "notes": list(self.notes)}

    def write_obj(self, path: Path) -> Path:
        """The placed mesh as Wavefront OBJ (object frame, metres, outward winding)."""
        lines = [f"# {self.name} ({self.source}: {self.origin}); {self.solid} of "
                 f"{len(self.component_faces)} component(s), centre of mass at the origin"]
        lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in self.vertices]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in self.faces]
        path.write_text("\n".join(lines) + "\n")
        return path


def _t_mesh(vertices: np.ndarray, faces: np.ndarray):
    import open3d as o3d

    return o3d.t.geometry.TriangleMesh(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                       o3d.core.Tensor(np.asarray(faces, np.int32)))


class MeshSolid:
    """Signed distance, inside test and boundary samples of a union of closed components
    or of one ray-cast scene (module doc)."""

    def __init__(self, vertices, faces, component_faces, solid: str) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.vertices, self.faces = np.asarray(vertices, float), np.asarray(faces, np.int64)
        self.solid = "open" if solid == "rays" else solid   # "rays": its former name
        self.components = [self.faces[a:b] for a, b in component_faces]
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(_t_mesh(self.vertices, self.faces))
        self.parts = []
        if solid == "union" and len(self.components) > 1:
            for f in self.components:
                used = np.unique(f)
                remap = np.full(len(self.vertices), -1)
                remap[used] = np.arange(len(used))
                s = o3d.t.geometry.RaycastingScene()
                s.add_triangles(_t_mesh(self.vertices[used], remap[f]))
                self.parts.append(s)

    def _tensor(self, points):
        return self._o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))

    def inside(self, points: np.ndarray) -> np.ndarray:
        if self.solid == "open":
            return self.winding_number(points) > 0.5
        q = self._tensor(points)
        if not self.parts:
            return self.scene.compute_occupancy(q, nsamples=3).numpy() > 0.5
        out = np.zeros(len(q), bool)
        for s in self.parts:
            out |= s.compute_occupancy(q, nsamples=3).numpy() > 0.5
        return out

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.solid == "open":
            dist = self.scene.compute_distance(self._tensor(p)).numpy().astype(float)
            return np.where(self.winding_number(p) > 0.5, -dist, dist)
        if not self.parts:
            return self.scene.compute_signed_distance(self._tensor(p), nsamples=5
                                                      ).numpy().astype(float)
        q = self._tensor(p)
        return np.min([s.compute_signed_distance(q, nsamples=3).numpy() for s in self.parts],
                      axis=0).astype(float)

    def winding_number(self, points: np.ndarray, chunk_elements: int = 400_000) -> np.ndarray:
        """Generalized winding number [L] of the whole mesh at points [L,3]: the solid
        angle of every triangle (Van Oosterom-Strackee) over 4 pi; 1 inside, 0 outside a
        closed outward mesh, smooth across holes. Points outside the bounding box get 0
        (they are outside whatever the mesh's holes)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.zeros(len(p))
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        idx = np.flatnonzero(np.all((p >= lo) & (p <= hi), axis=1))
        A, B, C = (self.vertices[self.faces[:, k]] for k in range(3))   # [F,3] each
        chunk = max(1, chunk_elements // len(self.faces))
        for s in range(0, len(idx), chunk):
            q = p[idx[s:s + chunk], None, :]                            # [c,1,3]
            a, b, c = A[None] - q, B[None] - q, C[None] - q               # [c,F,3]
            la, lb, lc = (np.sqrt(np.einsum("cfk,cfk->cf", x, x)) for x in (a, b, c))
            num = np.einsum("cfk,cfk->cf", a, np.cross(b, c))
            den = (la * lb * lc + np.einsum("cfk,cfk->cf", a, b) * lc
                   + np.einsum("cfk,cfk->cf", b, c) * la + np.einsum("cfk,cfk->cf", c, a) * lb)
            out[idx[s:s + chunk]] = np.arctan2(num, den).sum(axis=1) / (2 * np.pi)
        return out

    def _component_of_face(self) -> np.ndarray:
        owner = np.zeros(len(self.faces), np.int64)
        start = 0
        for k, f in enumerate(self.components):
            owner[start:start + len(f)] = k
            start += len(f)
        return owner

    def sample_boundary(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n area-uniform points on the solid's boundary and their outward unit normals."""
        from ..robots.surfaces import sample_triangles

        if not self.parts:
            return sample_triangles(self.vertices, self.faces, n, rng)
        owner = self._component_of_face()
        keep_pts, keep_nrm, have = [], [], 0
        while have < n:
            pts, nrm = sample_triangles(self.vertices, self.faces, 2 * n, rng)
            # which component each sample came from: its nearest triangle's owner
            hit = self.scene.compute_closest_points(self._tensor(pts))
            own = owner[hit["primitive_ids"].numpy().astype(np.int64)]
            covered = np.zeros(len(pts), bool)
            q = self._tensor(pts)
            for k, s in enumerate(self.parts):
                occ = s.compute_occupancy(q, nsamples=3).numpy() > 0.5
                covered |= occ & (own != k)
            keep_pts.append(pts[~covered])
            keep_nrm.append(nrm[~covered])
            have += int((~covered).sum())
        return np.concatenate(keep_pts)[:n], np.concatenate(keep_nrm)[:n]


# ---------------------------------------------------------------- reading the sources


def read_msh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's legacy binary mesh (.msh): int32 nvertex, nnormal, ntexcoord, nface, then
    float32 vertices, normals, texcoords and int32 faces."""
    data = Path(path).read_bytes()
    nv, nn, nt, nf = struct.unpack("<4i", data[:16]) if len(data) >= 16 else (-1,) * 4
    expected = 16 + 4 * (3 * nv + 3 * nn + 2 * nt + 3 * nf)
    if min(nv, nn, nt, nf) < 0 or len(data) != expected:
        raise DroppedMesh(f"{path.name}: not a MuJoCo .msh file ({len(data)} bytes)",
                          name=path.name, reason="bad .msh")
    v = np.frombuffer(data, "<f4", 3 * nv, 16).reshape(-1, 3).astype(float)
    f = np.frombuffer(data, "<i4", 3 * nf, 16 + 4 * (3 * nv + 3 * nn + 2 * nt)).reshape(-1, 3)
    return v, f.astype(np.int64)


def _read_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if path.suffix.lower() == ".msh":
        return read_msh(path)
    mesh = trimesh.load(str(path), force="mesh", process=False)
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def _scale(text: str | None) -> np.ndarray:
    values = [float(x) for x in (text or "1 1 1").split()]
    return np.array(values * 3 if len(values) == 1 else values[:3], float)


def robosuite_meshes() -> list[RawMesh]:
    """Every robosuite object XML (not its -visual twin) with a mesh asset: that mesh at
    the XML's scale. Raises AssetUnavailable."""
    root = robosuite_assets() / "objects"
    out = []
    for xml in sorted(root.glob("*.xml")):
        if xml.stem.endswith("-visual"):
            continue
        asset = ET.parse(xml).getroot().find("asset")
        mesh = None if asset is None else asset.find("mesh")
        if mesh is None or not mesh.get("file"):
            log.info("robosuite %s: no mesh asset (primitive geoms), skipped", xml.stem)
            continue
        v, f = _read_mesh_file(xml.parent / mesh.get("file"))
        out.append(RawMesh(f"robosuite_{xml.stem}", "robosuite", v * _scale(mesh.get("scale")), f,
                           f"objects/{xml.name} -> {mesh.get('file')}"))
    return out


def _urdf_visual_mesh(urdf: Path) -> tuple[Path, np.ndarray]:
    for visual in ET.parse(urdf).getroot().iter("visual"):
        mesh = visual.find("geometry/mesh")
        if mesh is not None and mesh.get("filename"):
            return urdf.parent / mesh.get("filename"), _scale(mesh.get("scale"))
    raise DroppedMesh(f"{urdf.name}: no visual mesh", name=urdf.name, reason="no visual mesh")


def _pybullet_mesh(name: str, relative: str) -> RawMesh:
    path = pybullet_data() / relative
    if not path.is_file():
        raise DroppedMesh(f"pybullet_data/{relative} missing", name=name, reason="missing file")
    mesh_path, scale = (_urdf_visual_mesh(path) if path.suffix == ".urdf"
                        else (path, np.ones(3)))
    v, f = _read_mesh_file(mesh_path)
    origin = relative if mesh_path == path else f"{relative} -> {mesh_path.name}"
    return RawMesh(name, "pybullet", v * scale, f, origin)


def pybullet_named_meshes() -> list[RawMesh]:
    """PYBULLET_NAMED at their URDF scale. Raises AssetUnavailable."""
    return [_pybullet_mesh(f"pybullet_{name}", rel) for name, rel in PYBULLET_NAMED.items()]


def random_urdf_mesh(index: int) -> RawMesh:
    """pybullet_data/random_urdfs/NNN: the mesh its URDF names, at its scale."""
    if not 0 <= int(index) <= 999:
        raise InvalidInput(f"random_urdfs index must be 0-999, got {index}", index=index)
    return _pybullet_mesh(f"random_urdf_{index:03d}",
                          f"random_urdfs/{index:03d}/{index:03d}.urdf")


def _box(size, centre=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    box = trimesh.creation.box(extents=size)
    return np.asarray(box.vertices) + np.asarray(centre, float), np.asarray(box.faces)


def _merge(parts) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, offset = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(np.asarray(f) + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def our_mesh(name: str) -> RawMesh:
    """One of OURS (shape only; prepare() scales, turns and centres it)."""
    import open3d as o3d
    import trimesh

    make = o3d.geometry.TriangleMesh
    primitives = {"torus": lambda: make.create_torus(0.045, 0.015, 40, 20),
                  "cone": lambda: make.create_cone(0.035, 0.10, 40),
                  "tetrahedron": lambda: make.create_tetrahedron(0.06),
                  "octahedron": lambda: make.create_octahedron(0.05),
                  "icosahedron": lambda: make.create_icosahedron(0.025)}
    if name in primitives:
        m = primitives[name]()
        return RawMesh(f"ours_{name}", "open3d", np.asarray(m.vertices),
                       np.asarray(m.triangles), "open3d primitive")
    if name == "cube":
        v, f = _box((0.08, 0.08, 0.08))
    elif name == "prism":   # a triangular prism, 6 vertices, 8 triangles
        tri = np.array([[0.0, 0.0], [0.09, 0.0], [0.03, 0.06]])
        v = np.vstack([np.c_[tri, np.zeros(3)], np.c_[tri, np.full(3, 0.05)]])
        f = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4],
                      [2, 0, 3], [2, 3, 5]])
    elif name == "cup":     # an open box: bottom and four walls, overlapping closed boxes
        w, h, t = 0.08, 0.07, 0.008   # no two boxes share a vertex (that would join them)
        v, f = _merge([_box((w, w, t), (0, 0, t / 2)),
                       _box((t, w, h - t / 2), ((w - t) / 2, 0, (h + t / 2) / 2)),
                       _box((t, w, h - t / 2), (-(w - t) / 2, 0, (h + t / 2) / 2)),
                       _box((w - t, t, h - t / 2), (0, (w - t) / 2, (h + t / 2) / 2)),
                       _box((w - t, t, h - t / 2), (0, -(w - t) / 2, (h + t / 2) / 2))])
    elif name == "lowpoly":  # the hull of 9 fixed points: big flat facets, sharp vertices
        pts = np.random.default_rng(7).normal(size=(9, 3)) * [0.05, 0.035, 0.025]
        hull = trimesh.convex.convex_hull(pts)
        v, f = np.asarray(hull.vertices), np.asarray(hull.faces)
    else:
        raise InvalidInput(f"unknown mesh '{name}' (use {OURS})", name=name)
    return RawMesh(f"ours_{name}", "ours", np.asarray(v, float), np.asarray(f, np.int64),
                   "built here")


# ---------------------------------------------------------------- repair and placement


def _components(raw: RawMesh):
    """(closed components, open components) as trimesh meshes, oriented outward."""
    import trimesh

    mesh = trimesh.Trimesh(raw.vertices, raw.faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) < 4:
        raise DroppedMesh(f"{raw.name}: {len(mesh.faces)} faces", name=raw.name,
                          reason="too few faces")
    parts = mesh.split(only_watertight=False)
    total = sum(p.area for p in parts)
    closed, open_, notes = [], [], []
    for p in parts:
        if p.area < MIN_COMPONENT_FRACTION * total:
            notes.append(f"dropped a component of {p.area / total:.1e} of the area")
            continue
        if not p.is_watertight:
            trimesh.repair.fill_holes(p)
        if p.is_watertight:
            trimesh.repair.fix_normals(p)
            if p.volume < 0:
                p.invert()
            if p.volume <= 0:
                notes.append("dropped a closed component of zero volume")
                continue
            closed.append(p)
        else:
            trimesh.repair.fix_normals(p, multibody=True)
            open_.append(p)
    return closed, open_, notes


def _volume_centroid(v: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray]:
    """(volume [m^3], centroid [3]) of one closed outward mesh (signed tetrahedra)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return float(vol.sum()), ((a + b + c) / 4.0 * vol[:, None]).sum(0) / vol.sum()


def prepare(raw: RawMesh, seed: int) -> ThirdPartyObject:
    """The bench solid of a raw mesh (module doc: repair, sign check, placement).
    Raises DroppedMesh with the reason when the mesh cannot be trusted."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng([int(seed), zlib.crc32(raw.name.encode())])
    v = np.asarray(raw.vertices, float)
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)) or len(v) < 4:
        raise DroppedMesh(f"{raw.name}: bad vertices {v.shape}", name=raw.name,
                          reason="bad vertices")
    closed, open_, notes = _components(raw)
    parts = closed + open_
    if not parts:
        raise DroppedMesh(f"{raw.name}: no usable component", name=raw.name,
                          reason="no usable component")
    solid = "open" if open_ else "union"
    if open_:
        notes.append(f"{len(open_)} open component(s): sign by the winding number")
    verts, faces, ranges, start, offset = [], [], [], 0, 0
    for p in parts:
        verts.append(np.asarray(p.vertices, float))
        faces.append(np.asarray(p.faces, np.int64) + offset)
        ranges.append((start, start + len(p.faces)))
        offset += len(p.vertices)
        start += len(p.faces)
    v, f = np.concatenate(verts), np.concatenate(faces)
    extents = v.max(0) - v.min(0)
    size = float(rng.uniform(*SIZE_RANGE))
    v = (v - 0.5 * (v.max(0) + v.min(0))) * (size / extents.max())
    R = Rotation.random(random_state=rng).as_matrix()
    v = v @ R.T
    solid_model = MeshSolid(v, f, ranges, solid)
    if solid == "union" and len(parts) == 1:
        _, com = _volume_centroid(v, f)
    else:   # Monte-Carlo over the bounding box (fixed seed: the same for every run)
        lo, hi = v.min(0), v.max(0)
        q = np.random.default_rng(zlib.crc32(raw.name.encode())).uniform(
            lo, hi, size=(MONTE_CARLO_POINTS, 3))
        inside = solid_model.inside(q)
        if inside.sum() < 100:
            raise DroppedMesh(f"{raw.name}: no volume inside ({inside.sum()} of "
                              f"{MONTE_CARLO_POINTS} samples)", name=raw.name,
                              reason="no inside")
        com = q[inside].mean(0)
    v = v - com
    obj = ThirdPartyObject(raw.name, raw.source, v, f, tuple(ranges), solid, size, R,
                           raw.origin, tuple(notes))
    _check_sign(obj, rng)
    return obj


def sign_disagreement(obj: ThirdPartyObject, rng: np.random.Generator,
                      n: int = SIGN_SAMPLES) -> tuple[float, float]:
    """(share of surface samples SIGN_OFFSET along the outward normal read inside, share
    of those SIGN_OFFSET against it read outside). A union of several closed components
    is checked component by component (each against its own sign, which the union's
    follows), else the boundary against the solid's sign."""
    solid = obj._sdf
    if not solid.parts:
        pts, nrm = obj.sample_surface(n, rng)
        out = obj.signed_distance(pts + SIGN_OFFSET * nrm)
        inn = obj.signed_distance(pts - SIGN_OFFSET * nrm)
        return float(np.mean(out <= 0)), float(np.mean(inn >= 0))
    from ..robots.surfaces import sample_triangles

    bad_out = bad_in = 0
    for part, faces in zip(solid.parts, solid.components):
        k = max(20, int(n / len(solid.parts)))
        pts, nrm = sample_triangles(solid.vertices, faces, k, rng)
        for sign in (1.0, -1.0):
            q = solid._tensor(pts + sign * SIGN_OFFSET * nrm)
            d = part.compute_signed_distance(q, nsamples=3).numpy()
            wrong = int(np.sum(d <= 0) if sign > 0 else np.sum(d >= 0))
            bad_out, bad_in = (bad_out + wrong, bad_in) if sign > 0 else (bad_out, bad_in + wrong)
    total = max(20, int(n / len(solid.parts))) * len(solid.parts)
    return bad_out / total, bad_in / total


def _check_sign(obj: ThirdPartyObject, rng: np.random.Generator) -> None:
    bad_out, bad_in = sign_disagreement(obj, rng)
    if max(bad_out, bad_in) > SIGN_TOLERANCE[obj.solid]:
        raise DroppedMesh(f"{obj.name}: signed distance untrusted ({bad_out:.1%} of points "
                          f"{SIGN_OFFSET * 1e3:.1f} mm outside read inside, {bad_in:.1%} inside "
                          "read outside)", name=obj.name, reason="sign untrusted",
                          outside_wrong=bad_out, inside_wrong=bad_in)


# ---------------------------------------------------------------- the fixed split


def heldout_random_order() -> list[int]:
    """random_urdfs indices of the held-out pool in their fixed draw order."""
    pool = np.array(HELDOUT_RANDOM_POOL)
    return [int(i) for i in np.random.default_rng(HELDOUT_DRAW_SEED).permutation(pool)]


def _try(make, seed: int, objects: list, dropped: list) -> None:
    try:
        raw = make()
        objects.append(prepare(raw, seed))
    except DroppedMesh as exc:
        log.warning("dropped %s", exc)
        dropped.append({"name": exc.details.get("name", "?"), "reason": str(exc)})


def object_set(name: str, seed: int = 0, limit: int | None = None
               ) -> tuple[list[ThirdPartyObject], list[dict]]:
    """(objects, dropped [{name, reason}]) of the DEV or HELDOUT set (module doc), first
    `limit` objects only when given. Raises AssetUnavailable, InvalidInput."""
    if name not in SETS:
        raise InvalidInput(f"unknown object set '{name}' (use {SETS})", set=name)
    cap = HELDOUT_TARGET if name == "heldout" else len(OURS) + len(DEV_RANDOM_URDFS)
    cap = cap if limit is None else min(cap, int(limit))
    objects: list[ThirdPartyObject] = []
    dropped: list[dict] = []
    if name == "dev":
        makers = [lambda n=n: our_mesh(n) for n in OURS]
        makers += [lambda i=i: random_urdf_mesh(i) for i in DEV_RANDOM_URDFS]
    else:
        named = robosuite_meshes() + pybullet_named_meshes()
        makers = [lambda r=r: r for r in named]
        makers += [lambda i=i: random_urdf_mesh(i) for i in heldout_random_order()]
    for make in makers:
        if len(objects) >= cap:
            break
        _try(make, seed, objects, dropped)
    return objects, dropped


def split_sources() -> dict[str, set[str]]:
    """Every mesh file each set can draw from (pybullet_data / robosuite objects relative
    paths, or "ours_NAME"), known without fetching anything (every robosuite object is
    held-out)."""
    dev = {f"ours_{n}" for n in OURS}
    dev |= {f"random_urdfs/{i:03d}/{i:03d}.urdf" for i in DEV_RANDOM_URDFS}
    held = set(PYBULLET_NAMED.values())
    held |= {f"random_urdfs/{i:03d}/{i:03d}.urdf" for i in HELDOUT_RANDOM_POOL}
    return {"dev": dev, "heldout": held}


__all__ = ["ThirdPartyObject", "RawMesh", "DroppedMesh", "MeshSolid", "AssetUnavailable",
           "object_set", "prepare", "our_mesh", "random_urdf_mesh", "robosuite_meshes",
           "pybullet_named_meshes", "heldout_random_order", "split_sources", "read_msh",
           "sign_disagreement", "OURS", "DEV_RANDOM_URDFS", "HELDOUT_RANDOM_POOL",
           "HELDOUT_TARGET", "PYBULLET_NAMED", "SIZE_RANGE", "SETS"]
