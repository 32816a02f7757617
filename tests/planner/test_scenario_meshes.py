"""scenarios/meshes.py (held-out bench objects) and bench/mesh_tasks.py (their clouds),
against independent geometry: signed tetrahedra / Monte-Carlo of the analytic shape for
the centre of mass, half-spaces and the generalized winding number (solid angles) for
inside / outside, segment sampling for visibility. Tests that need fetched assets skip
with the AssetUnavailable reason."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from unicontact_planner.bench.mesh_tasks import full_cloud, render_mesh_view, single_view_cloud
from unicontact_planner.scenarios.objects import camera_position, kinect_axial_sigma
from unicontact_planner.scenarios import meshes as M


def _winding_number(vertices, faces, points):
    """Generalized winding number (Van Oosterom-Strackee solid angles / 4 pi): ~1 inside a
    closed outward mesh, ~0 outside."""
    total = np.zeros(len(points))
    for a, b, c in faces:
        A, B, C = vertices[a] - points, vertices[b] - points, vertices[c] - points
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (A, B, C))
        num = np.einsum("ij,ij->i", A, np.cross(B, C))
        den = (la * lb * lc + np.einsum("ij,ij->i", A, B) * lc
               + np.einsum("ij,ij->i", B, C) * la + np.einsum("ij,ij->i", C, A) * lb)
        total += 2 * np.arctan2(num, den)
    return total / (4 * np.pi)


def _inside_independent(obj, points):
    """Inside any closed component, by winding numbers."""
    inside = np.zeros(len(points), bool)
    for a, b in obj.component_faces:
        inside |= _winding_number(obj.vertices, obj.faces[a:b], points) > 0.5
    return inside


def _half_space_depth(obj, points):
    v, f = obj.vertices, obj.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return (points @ n.T - np.einsum("ij,ij->i", n, v[f[:, 0]])).max(axis=1)


def _heldout_or_skip(limit=None):
    try:
        return M.object_set("heldout", 0, limit)
    except M.AssetUnavailable as exc:
        pytest.skip(f"third-party assets unavailable: {exc}")


# ---------------------------------------------------------------- placement


@pytest.mark.parametrize("name", ["lowpoly", "cube", "prism", "tetrahedron", "torus"])
def test_one_closed_component_is_scaled_turned_and_centred(name):
    import trimesh

    obj = M.prepare(M.our_mesh(name), seed=3)
    own = obj.vertices @ obj.rotation          # back in the mesh's own (unturned) frame
    extent = (own.max(0) - own.min(0)).max()
    assert M.SIZE_RANGE[0] <= extent <= M.SIZE_RANGE[1]
    assert extent == pytest.approx(obj.size, abs=1e-12)
    np.testing.assert_allclose(obj.rotation @ obj.rotation.T, np.eye(3), atol=1e-12)
    mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0             # closed and outward
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-9)   # trimesh's integrals
    # the same seed places it the same way, another seed elsewhere
    again = M.prepare(M.our_mesh(name), seed=3)
    np.testing.assert_array_equal(again.vertices, obj.vertices)
    assert not np.allclose(M.prepare(M.our_mesh(name), seed=4).vertices, obj.vertices)


def test_union_of_overlapping_boxes_is_centred_at_its_volume_centroid():
    obj = M.prepare(M.our_mesh("cup"), seed=1)
    assert obj.solid == "union" and len(obj.component_faces) == 5
    # The cup's analytic solid (five boxes in its own frame), by 1M Monte-Carlo samples
    # of its own: its centroid, placed like the object, must be the origin.
    raw = M.our_mesh("cup")
    lo, hi = raw.vertices.min(0), raw.vertices.max(0)
    scale = obj.size / (hi - lo).max()
    q = np.random.default_rng(99).uniform(lo, hi, size=(1_000_000, 3))
    w, t = 0.08, 0.008      # the cup's width and wall thickness (its height is the box's)
    inside = (q[:, 2] <= t) | (q[:, 2] >= 0) & (
        (np.abs(q[:, 0]) >= w / 2 - t) | (np.abs(q[:, 1]) >= w / 2 - t))
    centroid_own = (q[inside].mean(0) - 0.5 * (lo + hi)) * scale   # bbox-centred, scaled
    own = obj.vertices @ obj.rotation     # the placed mesh turned back: centroid at 0,
    # so its bounding box is centred at minus the centroid (the code's Monte-Carlo: ~0.3
    # mm per axis, 1 sigma, on this cup)
    np.testing.assert_allclose(centroid_own + 0.5 * (own.max(0) + own.min(0)), 0.0,
                               atol=1.2e-3)


# ---------------------------------------------------------------- signed distance


@pytest.mark.parametrize("name", ["lowpoly", "prism", "cube", "octahedron"])
def test_signed_distance_of_a_convex_mesh(name):
    obj = M.prepare(M.our_mesh(name), seed=0)
    rng = np.random.default_rng(5)
    assert obj.signed_distance(np.zeros((1, 3)))[0] < -0.01      # the centroid is inside
    pts, nrm = obj.sample_surface(500, rng)
    # 1 cm along the outward normal of a face: 1 cm from a convex solid, outside
    np.testing.assert_allclose(obj.signed_distance(pts + 0.01 * nrm), 0.01, atol=2e-5)
    q = rng.uniform(-0.08, 0.08, size=(20000, 3))
    depth = _half_space_depth(obj, q)
    clear = np.abs(depth) > 2e-4
    assert np.array_equal(obj.signed_distance(q[clear]) < 0, depth[clear] < 0)


def test_union_sign_matches_the_winding_number():
    obj = M.prepare(M.our_mesh("cup"), seed=2)
    q = np.random.default_rng(6).uniform(-0.07, 0.07, size=(4000, 3))
    sdf = obj.signed_distance(q)
    clear = np.abs(sdf) > 2e-4
    assert np.array_equal(sdf[clear] < 0, _inside_independent(obj, q[clear]))
    # boundary samples: on the surface, not inside another box, normals outward
    pts, nrm = obj.sample_surface(2000, np.random.default_rng(7))
    assert np.abs(obj.signed_distance(pts)).max() < 1e-5
    assert np.mean(obj.signed_distance(pts + 5e-4 * nrm) > 0) > 0.99


def test_heldout_meshes_sign_against_winding_number():
    objects, _ = _heldout_or_skip(limit=8)
    rng = np.random.default_rng(8)
    for obj in objects:
        if obj.solid != "union":
            continue
        pts, nrm = obj.sample_surface(300, rng)
        for offset in (1e-3, -2e-4):      # just outside / inside the boundary
            p = pts + offset * nrm
            agree = np.mean((obj.signed_distance(p) < 0) == _inside_independent(obj, p))
            assert agree > 0.99, (obj.name, offset, agree)
        q = rng.uniform(obj.vertices.min(0), obj.vertices.max(0), size=(1500, 3))
        sdf = obj.signed_distance(q)
        clear = np.abs(sdf) > 5e-4
        agree = np.mean((sdf[clear] < 0) == _inside_independent(obj, q[clear]))
        assert agree > 0.995, (obj.name, agree)


def test_an_open_sheet_is_dropped_with_its_reason():
    sheet = M.RawMesh("sheet", "test", np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0],
                                                 [0, 0, 1.0]]),
                      np.array([[0, 1, 2], [1, 3, 2], [0, 2, 4], [0, 4, 1]]))
    with pytest.raises(M.DroppedMesh) as err:
        M.prepare(sheet, seed=0)
    assert err.value.details["name"] == "sheet" and err.value.details["reason"]


def test_read_msh_round_trip(tmp_path):
    v = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    f = np.array([[0, 1, 2], [2, 3, 4]], np.int32)
    path = tmp_path / "x.msh"
    path.write_bytes(struct.pack("<4i", 5, 0, 0, 2) + v.tobytes() + f.tobytes())
    rv, rf = M.read_msh(path)
    np.testing.assert_array_equal(rv, v.astype(float))
    np.testing.assert_array_equal(rf, f)
    path.write_bytes(b"\x00" * 10)
    with pytest.raises(M.DroppedMesh):
        M.read_msh(path)


# ---------------------------------------------------------------- clouds


def test_full_cloud_lies_on_the_surface_with_inward_normals():
    obj = M.prepare(M.our_mesh("cup"), seed=0)
    cloud = full_cloud(obj, 1000, np.random.default_rng(0))
    assert cloud.shape == (1000, 6)
    assert np.abs(obj.signed_distance(cloud[:, :3])).max() < 1e-5
    assert np.mean(obj.signed_distance(cloud[:, :3] + 5e-4 * cloud[:, 3:]) < 0) > 0.99


def test_single_view_points_lie_on_the_mesh_and_are_visible():
    obj = M.prepare(M.our_mesh("cup"), seed=4)
    rng = np.random.default_rng(3)
    camera = camera_position(rng, distance_range=(0.5, 0.8))
    points, normals, dirs, depth = render_mesh_view(obj, camera)
    assert len(points) > 500
    assert np.abs(obj.signed_distance(points)).max() < 2e-5        # noise-free hits on it
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-9)
    assert np.all(np.einsum("ij,ij->i", normals, dirs) <= 1e-9)      # facing the camera
    # visible: the segment from the camera to 1 mm short of each point stays outside
    s = np.linspace(0.0, 1.0, 200)[:, None, None]
    sub = points[::7]
    ends = sub - 1e-3 * (sub - camera) / np.linalg.norm(sub - camera, axis=1, keepdims=True)
    along = camera + s * (ends - camera)
    assert np.all(obj.signed_distance(along.reshape(-1, 3)) > 0)
    # the optical depth is the distance along the camera's axis
    axis = -camera / np.linalg.norm(camera)
    np.testing.assert_allclose(depth, (points - camera) @ axis, atol=1e-5)

    cloud, cam = single_view_cloud(obj, 2048, np.random.default_rng(3))
    np.testing.assert_array_equal(cam, camera)                       # same seeded viewpoint
    dist = np.linalg.norm(cloud[:, :3] - cam, axis=1)
    bound = 5 * kinect_axial_sigma(dist, np.deg2rad(70.0)) + 1e-4
    assert np.all(np.abs(obj.signed_distance(cloud[:, :3])) < bound)
    assert 0.8e-3 < np.median(np.abs(obj.signed_distance(cloud[:, :3]))) * 1.4826 < 2.5e-3
    assert np.mean(np.einsum("ij,ij->i", cloud[:, 3:], cam - cloud[:, :3]) < 0) > 0.95


# ---------------------------------------------------------------- the split


def test_dev_and_heldout_cannot_overlap():
    assert not set(M.DEV_RANDOM_URDFS) & set(M.HELDOUT_RANDOM_POOL)
    sources = M.split_sources()
    assert not sources["dev"] & sources["heldout"]
    order = M.heldout_random_order()
    assert sorted(order) == list(M.HELDOUT_RANDOM_POOL)       # a permutation of the pool
    assert order == M.heldout_random_order()                  # fixed, whatever the run seed


def test_the_sets_drawn_do_not_overlap():
    """The first objects of each set (building all 48 held-out ones takes minutes; the
    split itself is checked whole above): a dropped mesh is replaced by the next one, and
    every object comes from its own side of the split."""
    held, dropped = _heldout_or_skip(limit=8)
    dev, _ = M.object_set("dev", 0, limit=8)
    assert len(held) == 8 and len(dev) == 8
    assert not {o.name for o in held} & {o.name for o in dev}
    assert not {o.origin for o in held} & {o.origin for o in dev}
    sources = M.split_sources()

    def drawn_from(o):          # "random_urdfs/512/512.urdf -> mesh.obj": the URDF's path
        return o.origin.split(" -> ")[0]

    assert all(o.source == "robosuite" or drawn_from(o) in sources["heldout"] for o in held)
    assert all(o.source != "robosuite" and drawn_from(o) not in sources["heldout"]
               for o in dev)
    assert {o.source for o in dev} <= {"open3d", "ours", "pybullet"}
    assert all(o.name.startswith(("ours_", "random_urdf_0")) for o in dev)
    assert all(d["reason"] for d in dropped)


def test_open_mesh_sign_by_winding_number_matches_the_box():
    """A cube with one triangle missing: ray parity through the hole miscounts; the
    winding number keeps the sign of the exact box everywhere 1 cm off its surface."""
    import trimesh

    box = trimesh.creation.box(extents=(0.08, 0.08, 0.08))
    v, f = np.asarray(box.vertices, float), np.asarray(box.faces)[1:]
    solid = M.MeshSolid(v, f, [(0, len(f))], "open")
    q = np.random.default_rng(11).uniform(-0.1, 0.1, size=(20000, 3))
    exact = np.max(np.abs(q) - 0.04, axis=1)          # inside the box: < 0 (exact there)
    clear = np.abs(exact) > 0.01
    assert np.array_equal(solid.signed_distance(q[clear]) < 0, exact[clear] < 0)
    assert solid.signed_distance(np.zeros((1, 3)))[0] == pytest.approx(-0.04, abs=1e-6)
    assert M.MeshSolid(v, f, [(0, len(f))], "rays").solid == "open"   # the former name
