"""Clouds, wrenches and batch task lines for `bench meshes --set dev|heldout` (objects from
scenarios/meshes.py), and the bench's own feasibility of each task.

Per object (everything seeded by (seed, object name), so dropping one object changes no
other):
    full    NUM_POINTS area-uniform samples of the solid's boundary with exact inward
            normals (.npy N x 6)
    single  one view of a simulated Kinect v2 (bench/objects.py's sensor model: QHD pinhole
            fx = fy = 524.6 px, Fankhauser axial noise ~1.3 mm along each ray, grazing
            returns > 70 deg dropped, at most NUM_POINTS points) from a seeded direction
            CAMERA_DISTANCE away, ray cast against the mesh (Open3D RaycastingScene; the
            first hit, so self-occlusion is exact); normals estimated from the cloud with
            the camera as viewpoint (.npy N x 6)
Wrenches (object frame, about the centre of mass = origin; mu 0.5):
    lift       0.2-0.5 kg against gravity along the object frame's +z
    push       2-4 N along a random horizontal direction
    twist      0.03-0.06 N m about a random axis
    lift_tilt  lift 0.2-0.5 kg plus 0.02 N m about a random axis
Feasibility (the bench's, independent of any synthesis result): whether a feasible region
set exists on the cloud the pipeline sees, computed with the pipeline's own stages and
default settings (bounded_cloud, segment, feasible_region_sets; fewer regions when none,
as the pipeline does), and the conic-hull LP over all cloud points (a necessary condition).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..scenarios.hands import CONTACTS_PER_HAND

WRENCHES = ("lift", "push", "twist", "lift_tilt")
VIEWS = ("full", "single")
NUM_POINTS = 2048
CAMERA_DISTANCE = (0.5, 0.8)   # [m]
MU = 0.5


def object_rng(seed: int, name: str, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), int(stream)])


def task_wrenches(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One wrench [6] of each kind in WRENCHES (module doc)."""
    from .. import tasks

    com = np.zeros(3)
    phi = rng.uniform(0, 2 * np.pi)
    return {"lift": tasks.lift(rng.uniform(0.2, 0.5)),
            "push": tasks.push((np.cos(phi), np.sin(phi), 0.0), rng.uniform(2.0, 4.0)),
            "twist": tasks.turn(rng.normal(size=3), com, rng.uniform(0.03, 0.06), com),
            "lift_tilt": tasks.lift(rng.uniform(0.2, 0.5))
            + tasks.turn(rng.normal(size=3), com, 0.02, com)}


def full_cloud(obj, n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, 6]: boundary samples and their exact inward normals."""
    points, outward = obj.sample_surface(n, rng)
    return np.hstack([points, -outward])


def render_mesh_view(obj, camera: np.ndarray):
    """First hits of the camera's pixel rays on the mesh: points [H,3], unit normals [H,3]
    facing the camera, ray directions [H,3], optical depths [H] [m] (render_view's
    contract, by ray casting instead of sphere tracing)."""
    import open3d as o3d

    from ..scenarios.objects import KINECT_FX, camera_rays

    radius = 1.05 * float(np.linalg.norm(obj.vertices, axis=1).max())
    dirs, d_cam = camera_rays(np.asarray(camera, float), radius, KINECT_FX)
    rays = np.hstack([np.broadcast_to(camera, dirs.shape), dirs]).astype(np.float32)
    hit = obj._sdf.scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(float)
    ok = np.isfinite(t)
    normals = hit["primitive_normals"].numpy().astype(float)[ok]
    dirs, d_cam, t = dirs[ok], d_cam[ok], t[ok]
    normals *= np.where(np.einsum("ij,ij->i", normals, dirs) > 0, -1.0, 1.0)[:, None]
    return camera + t[:, None] * dirs, normals, dirs, t * d_cam[:, 2]


def single_view_cloud(obj, n: int, rng: np.random.Generator, noise: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
    """([m, 6] single-view cloud with estimated inward normals, camera position [3] m)."""
    from unicontact_perception.object_cloud import estimate_inward_normals

    from ..scenarios.objects import camera_position, kinect_returns

    camera = camera_position(rng, distance_range=CAMERA_DISTANCE)
    points = kinect_returns(*render_mesh_view(obj, camera), rng, n, noise, obj.name)
    normals = estimate_inward_normals(points, viewpoint=camera, knn=30)
    return np.hstack([points, normals]), camera


class Feasibility:
    """Does a feasible region set exist on the cloud the pipeline sees (module doc)?
    Segmentations cached per cloud file."""

    def __init__(self, seed: int) -> None:
        from ..pipeline import SynthesisConfig

        self.seed, self.config = int(seed), SynthesisConfig()
        self._clouds: dict[str, object] = {}
        self._regions: dict[tuple[str, int], object] = {}

    def _cloud(self, path: str):
        from unicontact_perception.object_cloud import load_object_cloud

        from ..stages import bounded_cloud

        if path not in self._clouds:
            cloud = load_object_cloud(path, com=np.zeros(3))
            self._clouds[path] = bounded_cloud(cloud, self.config, self.seed)[0]
        return self._clouds[path]

    def region_set(self, path: str, wrench, K: int, mu: float = MU) -> bool:
        from unicontact_perception.segmentation import SegmentationConfig, segment

        from ..pipeline import MIN_REGIONS
        from ..stages import feasible_region_sets

        c, cloud = self.config, self._cloud(path)
        seg = replace(c.segmentation or SegmentationConfig(), num_regions=c.num_regions,
                      seed=self.seed)
        num = seg.num_regions
        while True:
            key = (path, num)
            if key not in self._regions:
                self._regions[key] = segment(cloud, replace(seg, num_regions=num))
            sets = feasible_region_sets(cloud, self._regions[key], np.asarray(wrench, float),
                                        K, mu, self.seed, c.max_region_sets, c.region_sets)
            if sets or num <= max(K, MIN_REGIONS):
                return bool(sets)
            num = max(num // 2, K, MIN_REGIONS)

    def conic_hull(self, path: str, wrench, mu: float = MU) -> bool:
        from ..scenarios.objects import conic_hull_feasible

        cloud = self._cloud(path)
        return conic_hull_feasible(cloud.points, cloud.normals, np.asarray(wrench, float), mu)


def write_tasks(out: Path, objects, dropped: list[dict], hands: list[str], seed: int,
                set_name: str) -> tuple[list[dict], dict]:
    """Clouds (out/clouds), meshes (out/meshes), out/tasks.jsonl (interfaces.md §2 batch
    lines plus "mesh") and out/bench.json (objects, dropped meshes, per-task metadata with
    the bench's feasibility). Returns (tasks, bench metadata)."""
    out = Path(out)
    (out / "clouds").mkdir(parents=True, exist_ok=True)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    feasibility = Feasibility(seed)
    tasks, meta, described = [], {}, []
    for obj in objects:
        mesh_path = obj.write_obj(out / "meshes" / f"{obj.name}.obj").resolve()
        clouds = {"full": full_cloud(obj, NUM_POINTS, object_rng(seed, obj.name, 1))}
        clouds["single"], camera = single_view_cloud(obj, NUM_POINTS,
                                                     object_rng(seed, obj.name, 2))
        paths = {}
        for view, cloud in clouds.items():
            paths[view] = str((out / "clouds" / f"{obj.name}_{view}.npy").resolve())
            np.save(paths[view], cloud)
        wrenches = task_wrenches(object_rng(seed, obj.name, 3))
        described.append({**obj.describe(), "camera": camera.tolist(),
                          "points": {v: int(len(c)) for v, c in clouds.items()},
                          "mesh": str(mesh_path),
                          "component_faces": [list(r) for r in obj.component_faces]})
        for kind, wrench in wrenches.items():
            for view in VIEWS:
                feasible = {K: feasibility.region_set(paths[view], wrench, K)
                            for K in sorted({CONTACTS_PER_HAND.get(h, 3) for h in hands})}
                hull = feasibility.conic_hull(paths[view], wrench)
                for hand in hands:
                    K = CONTACTS_PER_HAND.get(hand, 3)
                    task_id = f"{obj.name}/{kind}/{hand}/{view}"
                    tasks.append({"id": task_id, "cloud": paths[view],
                                  "wrench": [float(x) for x in wrench], "robot": hand,
                                  "contacts": K, "seed": int(seed), "mu": MU,
                                  "mesh": str(mesh_path)})
                    meta[task_id] = {"object": obj.name, "source": obj.source, "wrench": kind,
                                     "view": view, "hand": hand, "K": K,
                                     "feasible_region_set": bool(feasible[K]),
                                     "conic_hull": bool(hull)}
    bench = {"set": set_name, "seed": int(seed), "hands": hands, "objects": described,
             "dropped": dropped, "tasks": meta}
    with (out / "tasks.jsonl").open("w") as f:
        for task in tasks:
            f.write(json.dumps(task) + "\n")
    (out / "bench.json").write_text(json.dumps(bench, indent=1))
    return tasks, bench


def load_solid(described: dict):
    """The MeshSolid of one object entry of bench.json (its OBJ and components)."""
    from ..scenarios.meshes import MeshSolid

    return MeshSolid(*read_obj(Path(described["mesh"])),
                     [tuple(r) for r in described["component_faces"]], described["solid"])


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [V,3], faces [F,3]) of an OBJ written by ThirdPartyObject.write_obj, in
    file order (the component face ranges index it)."""
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.asarray(verts, float), np.asarray(faces, np.int64)
