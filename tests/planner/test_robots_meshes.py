"""Issue 20: robots whose collision geometry is meshes (URDF), package paths, convex bodies.

The gripper (helpers/mesh_gripper.py) is made here from trimesh boxes and cylinders
exported as STL: a non-convex U-shaped palm (one closed mesh), two box fingers on
prismatic joints, cylinder fingertips. Independent references: the exact convex pieces the
meshes were made of (trimesh, the palm as the three boxes tiling its U) as coal shapes
built here, coal's signed distance between them, a sphere's exact SDF, the independent
checker (bench/checks.py), sampled point containment.
"""

from __future__ import annotations

import json
import os

import coal
import numpy as np
import pytest
import trimesh
from helpers.mesh_gripper import gripper_parts, palm_mesh, write_mesh_gripper

from unicontact_perception.errors import InvalidInput, RobotModelError
from unicontact_planner.batch import BatchRunner
from unicontact_planner.scenarios.checks import check_result
from unicontact_planner.robots import load_robot
from unicontact_planner.robots.convex import ConvexConfig, convex_pieces, hull_concavity
from unicontact_planner.robots.model import SELF_COLLISION_TOLERANCE

SPHERE_RADIUS = 0.025   # [m] the object of the synthesis test


@pytest.fixture(scope="module")
def convex_cache(tmp_path_factory):
    """A fresh decomposition cache for this module (the CoACD path runs, then is cached)."""
    folder = tmp_path_factory.mktemp("convex_cache")
    old = os.environ.get("UNICONTACT_CONVEX_CACHE")
    os.environ["UNICONTACT_CONVEX_CACHE"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("UNICONTACT_CONVEX_CACHE", None)
    else:
        os.environ["UNICONTACT_CONVEX_CACHE"] = old


@pytest.fixture(scope="module")
def gripper(tmp_path_factory, convex_cache):
    path = write_mesh_gripper(tmp_path_factory.mktemp("ws") / "mesh_gripper")
    return load_robot(str(path))


def _plane_depth(piece, points) -> np.ndarray:
    """max over the convex piece's face planes of n.p - offset [m]: 0 on its surface,
    negative inside, positive outside."""
    normals = np.asarray(piece.face_normals)
    offsets = np.einsum("ij,ij->i", normals, np.asarray(piece.triangles)[:, 0])
    return (np.asarray(points) @ normals.T - offsets).max(axis=1)


def _coal_hull(mesh):
    vec = coal.StdVec_Vec3s()
    for p in np.asarray(mesh.convex_hull.vertices, float):
        vec.append(p)
    return coal.Convex.convexHull(vec, True, None)


def _exact_shapes():
    """{link: [coal Convex]} built here from the pieces the meshes were made of."""
    return {link: [_coal_hull(piece) for piece in pieces]
            for link, pieces in gripper_parts().items()}


def _signed_distance(shape_a, pose_a, shape_b, pose_b) -> float:
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    return float(coal.distance(shape_a, coal.Transform3s(pose_a.rotation, pose_a.translation),
                               shape_b, coal.Transform3s(pose_b.rotation, pose_b.translation),
                               req, coal.DistanceResult()))


# ----- loading --------------------------------------------------------------------------
def test_mesh_gripper_loads_with_convex_bodies(gripper):
    assert gripper.floating_base and gripper.dof == 2
    assert sorted(gripper.contact_frames) == ["left_tip", "right_tip"]
    shapes = [o.geometry for o in gripper.convex_model.geometryObjects]
    assert shapes and all(isinstance(s, (coal.ConvexBase, coal.ShapeBase)) for s in shapes)
    assert not any(isinstance(s, coal.BVHModelBase) for s in shapes)
    palm = [o for o in gripper.convex_model.geometryObjects
            if gripper.model.frames[o.parentFrame].name == "palm"]
    assert len(palm) > 1, "the U-shaped palm is decomposed, not one hull"


def test_samples_on_the_mesh_surface_with_outward_normals(gripper):
    """Every link sample lies on its link's true surface and its normal points out of it
    (a step along the normal leaves every piece, a step against it enters one)."""
    parts = gripper_parts()
    samples = gripper.link_samples
    for link, pieces in parts.items():
        fid = gripper.frame_id(link)
        pts, nrm = samples.points[samples.frame_ids == fid], samples.normals[samples.frame_ids == fid]
        assert len(pts) >= 20
        dist = np.min([np.abs(_plane_depth(p, pts)) for p in pieces], axis=0)
        assert dist.max() < 1e-6
        out = np.any([_plane_depth(p, pts + 1e-3 * nrm) < 0 for p in pieces], axis=0)
        inside = np.any([_plane_depth(p, pts - 1e-3 * nrm) < 0 for p in pieces], axis=0)
        # on a concave edge of the U a step back can leave the solid: allow a few
        assert not out.any() and inside.mean() > 0.95, link


def test_decomposition_covers_the_palm_and_is_cached(convex_cache, monkeypatch):
    mesh = palm_mesh()
    v, t = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, int)
    config = ConvexConfig()
    assert hull_concavity(v, t, 2000) > config.concavity_limit   # strongly non-convex
    pieces = convex_pieces(v, t, config)
    assert len(pieces) >= 2
    hulls = [_coal_hull(trimesh.Trimesh(p)) for p in pieces]
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    probe = rng.uniform(lo, hi, size=(4000, 3))
    solid = np.any([_plane_depth(b, probe) < 0 for b in gripper_parts()["palm"]], axis=0)
    ball = coal.Sphere(1e-9)
    req = coal.DistanceRequest()
    req.enable_signed_distance = True

    def in_pieces(p):
        return min(coal.distance(h, coal.Transform3s(), ball, coal.Transform3s(np.eye(3), p),
                                 req, coal.DistanceResult()) for h in hulls)

    depth = np.array([in_pieces(p) for p in probe])
    assert (depth[solid] < 1e-6).mean() > 0.97            # the solid is covered
    gap = ~solid & (np.abs(probe[:, 1]) < 0.06) & (probe[:, 2] > -0.015)   # inside the U
    assert gap.sum() > 100 and (depth[gap] > 0).mean() > 0.95   # the U's gap stays free
    # cached: a second call reads the file and never runs CoACD
    assert list(convex_cache.glob("*.npz"))
    import coacd

    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: pytest.fail("CoACD ran again"))
    again = convex_pieces(v, t, config)
    assert len(again) == len(pieces) and all(np.allclose(a, b) for a, b in zip(again, pieces))


# ----- self-collision ---------------------------------------------------------------------
def test_self_collision_agrees_with_independent_coal_distance(gripper):
    """100 random configurations: a link pair is reported colliding iff the exact pieces
    (built here) overlap by more than the tolerance; self_contacts' distances equal them.
    The palm is compared with its exact boxes within the decomposition's accuracy."""
    exact = _exact_shapes()
    links = list(exact)
    rng = np.random.default_rng(0)
    band = {True: ConvexConfig().concavity_limit, False: 1e-6}   # palm involved or not
    decided, colliding_seen = 0, 0
    for _ in range(100):
        q = gripper.random_configuration(rng)
        q = gripper.with_base_pose(q, rng.normal(size=3) * 0.1, rng.normal(size=4))
        reported = set(gripper.self_collisions(q, ignore_adjacent=False))
        poses = {ln: gripper.frame_placement(q, ln) for ln in links}
        for i, a in enumerate(links):
            for b in links[i + 1:]:
                d = min(_signed_distance(sa, poses[a], sb, poses[b])
                        for sa in exact[a] for sb in exact[b])
                margin = d + SELF_COLLISION_TOLERANCE
                if abs(margin) <= band["palm" in (a, b)]:
                    continue
                decided += 1
                colliding_seen += margin < 0
                assert ((a, b) in reported or (b, a) in reported) == (margin < 0), (a, b, d, q)
        # the rows stage two uses: signed distances of the pairs self_contacts reports
        contacts = gripper.self_contacts(q)
        for fa, fb, dist in zip(contacts.frames_a, contacts.frames_b, contacts.distances):
            a, b = gripper.model.frames[int(fa)].name, gripper.model.frames[int(fb)].name
            if "palm" not in (a, b):
                d = min(_signed_distance(sa, poses[a], sb, poses[b])
                        for sa in exact[a] for sb in exact[b])
                assert abs(dist - d) < 1e-6
    assert decided > 800 and colliding_seen >= 20   # the comparison has teeth


# ----- synthesis ----------------------------------------------------------------------------
def _sphere_task(tmp_path, robot_path):
    n = 2048
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    unit = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z], 1)
    cloud = tmp_path / "sphere.npy"
    np.save(cloud, np.hstack([SPHERE_RADIUS * unit, -unit]))
    return {"id": "sphere", "cloud": str(cloud), "wrench": [0, 0, 0.3 * 9.81, 0, 0, 0],
            "robot": str(robot_path), "contacts": 2, "seed": 0}


def test_mesh_gripper_synthesizes_and_passes_the_checker(gripper, tmp_path):
    result = BatchRunner().run_task(_sphere_task(tmp_path, gripper.urdf_path))
    assert result["success"], result["message"]
    report = check_result(result, gripper.urdf_path, True,
                          lambda p: np.linalg.norm(p, axis=1) - SPHERE_RADIUS,
                          num_contacts=2)
    assert report.ok, report.failures
    q = gripper.configuration_from(result["joint_positions"], result["base_pose"]["position"],
                                   result["base_pose"]["orientation_xyzw"])
    assert gripper.self_collisions(q) == []
    assert json.loads(json.dumps(result))["robot"] == gripper.urdf_path


# ----- paths and errors -------------------------------------------------------------------
def test_package_paths_resolve_like_ros(tmp_path, convex_cache, monkeypatch):
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    # 1. the description inside its own package (package.xml up the tree)
    own = write_mesh_gripper(tmp_path / "ws" / "src" / "own_pkg", package="own_pkg")
    assert load_robot(str(own)).contact_frames
    # 2. meshes in a sibling package of the same workspace
    write_mesh_gripper(tmp_path / "ws" / "src" / "meshes_pkg", package="meshes_pkg")
    sibling = tmp_path / "ws" / "src" / "own_pkg" / "urdf" / "sibling.urdf"
    sibling.write_text(own.read_text().replace("package://own_pkg/", "package://meshes_pkg/"))
    assert load_robot(str(sibling)).contact_frames
    # 3. ROS_PACKAGE_PATH (crawled) and 4. AMENT_PREFIX_PATH/share/NAME
    write_mesh_gripper(tmp_path / "elsewhere" / "deep" / "ros_pkg", package="ros_pkg")
    write_mesh_gripper(tmp_path / "install" / "share" / "ament_pkg", package="ament_pkg")
    lone = tmp_path / "lone"
    lone.mkdir()
    for pkg, env, value in (("ros_pkg", "ROS_PACKAGE_PATH", tmp_path / "elsewhere"),
                            ("ament_pkg", "AMENT_PREFIX_PATH", tmp_path / "install")):
        path = lone / f"{pkg}.urdf"
        path.write_text(own.read_text().replace("package://own_pkg/", f"package://{pkg}/"))
        with pytest.raises(RobotModelError, match=pkg):
            load_robot(str(path))
        monkeypatch.setenv(env, str(value))
        assert load_robot(str(path)).contact_frames
    # 5. relative paths are relative to the URDF file
    rel = write_mesh_gripper(tmp_path / "rel", package="rel_pkg", mesh_ref="relative")
    assert load_robot(str(rel)).contact_frames


def test_missing_mesh_file_is_invalid_input_naming_the_file(tmp_path, convex_cache):
    path = write_mesh_gripper(tmp_path / "broken", package="broken_pkg")
    (tmp_path / "broken" / "meshes" / "tip.stl").unlink()
    with pytest.raises(RobotModelError, match="tip.stl") as err:
        load_robot(str(path))
    assert isinstance(err.value, InvalidInput)
    unknown = path.with_name("unknown_pkg.urdf")
    unknown.write_text(path.read_text().replace("package://broken_pkg/meshes/finger.stl",
                                                "package://no_such_pkg/meshes/finger.stl"))
    with pytest.raises(RobotModelError, match="no_such_pkg/meshes/finger.stl"):
        load_robot(str(unknown))
    # through the batch path (what `synthesize` runs): a result, not an exception
    task = _sphere_task(tmp_path, path)
    result = BatchRunner().run_task(task)
    assert result["status"] == "INVALID_INPUT" and "tip.stl" in result["message"]
