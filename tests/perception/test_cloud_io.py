"""PointCloud2 <-> numpy (no ROS), ObjectCloud, normals and file readers."""

from __future__ import annotations

import array
import struct
from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree
import pytest

from helpers.clouds import box_cloud, cylinder_cloud, sphere_cloud, superquadric_cloud
from unicontact_perception.cloud_io import (FLOAT32, FLOAT64, UINT8, UINT32, CloudMessage,
                                            PointField, build_cloud, cloud_frame_id,
                                            cloud_to_xyz, read_fields, xyz_to_cloud)
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import (ObjectCloud, estimate_inward_normals,
                                                finite_points, load_object_cloud,
                                                fitted_normals, smoothing)
from unicontact_planner.robots.surfaces import sample_triangles


def organised_xyz(h=4, w=5, seed=0) -> np.ndarray:
    xyz = np.random.default_rng(seed).normal(size=(h, w, 3)).astype(np.float32)
    xyz[0, 1] = np.nan
    xyz[2, :, :] = np.nan  # a whole row without returns
    xyz[3, 4, 2] = np.nan
    return xyz


def assert_same(a, b):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(np.nan_to_num(a), np.nan_to_num(b))


@pytest.mark.parametrize("big", [False, True])
def test_organised_round_trip_with_nans_padding_order_endianness(big):
    xyz = organised_xyz()
    rgb = np.arange(20, dtype=np.uint32).reshape(4, 5) * 1000
    arrays = {"rgb": rgb, "z": xyz[..., 2], "x": xyz[..., 0], "y": xyz[..., 1]}
    msg = build_cloud(arrays, frame_id="cam", is_bigendian=big, point_step=32,
                      offsets={"rgb": 20, "z": 8, "x": 0, "y": 4}, row_padding=7)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (4, 5, 32, 5 * 32 + 7)
    assert [f.name for f in msg.fields] == ["rgb", "z", "x", "y"] and not msg.is_dense
    assert_same(cloud_to_xyz(msg), xyz.astype(np.float64))
    fields = read_fields(msg)
    np.testing.assert_array_equal(fields["rgb"], rgb)
    assert fields["x"].dtype.isnative and fields["x"].shape == (4, 5)
    flat = cloud_to_xyz(msg, remove_nans=True)
    keep = np.all(np.isfinite(xyz.reshape(-1, 3)), axis=1)
    np.testing.assert_array_equal(flat, xyz.reshape(-1, 3)[keep])
    assert cloud_frame_id(msg) == "cam"


def test_decodes_hand_packed_big_endian_message_like_sensor_msgs():
    """Bytes packed with struct (independent of build_cloud), fields as duck-typed objects,
    header.frame_id, data as array('B'), float64 z and a 3-count uint8 field, 24-byte step."""
    pts = [(1.5, -2.0, 3.25, (1, 2, 3)), (np.nan, 0.5, -1.0, (4, 5, 6))]
    data = b"".join(struct.pack(">f", x) + struct.pack(">f", y) + bytes(c) + b"\0" * 5
                    + struct.pack(">d", z) for x, y, z, c in pts)
    fields = [SimpleNamespace(name="y", offset=4, datatype=FLOAT32, count=1),
              SimpleNamespace(name="x", offset=0, datatype=FLOAT32, count=1),
              SimpleNamespace(name="z", offset=16, datatype=FLOAT64, count=1),
              SimpleNamespace(name="label", offset=8, datatype=UINT8, count=3)]
    msg = SimpleNamespace(header=SimpleNamespace(frame_id="kinect2_rgb_optical_frame"),
                          height=1, width=2, fields=fields, is_bigendian=True, point_step=24,
                          row_step=48, data=array.array("B", data), is_dense=False)
    xyz = cloud_to_xyz(msg, organised=False)
    assert_same(xyz, np.array([[1.5, -2.0, 3.25], [np.nan, 0.5, -1.0]]))
    np.testing.assert_array_equal(read_fields(msg, ["label"])["label"][0], [[1, 2, 3], [4, 5, 6]])
    assert cloud_frame_id(msg) == "kinect2_rgb_optical_frame"


def test_unorganised_round_trip_and_xyz_helper():
    pts = np.random.default_rng(1).normal(size=(50, 3))
    msg = xyz_to_cloud(pts, frame_id="base_link")
    assert (msg.height, msg.width, msg.point_step) == (1, 50, 12) and msg.is_dense
    np.testing.assert_allclose(cloud_to_xyz(msg, organised=False), pts.astype(np.float32))
    organised = xyz_to_cloud(organised_xyz())
    assert (organised.height, organised.width) == (4, 5)


def test_cloud_message_validation_errors():
    good = xyz_to_cloud(organised_xyz())
    def variant(**kw):
        d = dict(good.__dict__)
        d.update(kw)
        return CloudMessage(**d)
    with pytest.raises(InvalidInput, match="bytes"):
        cloud_to_xyz(variant(data=good.data[:-1]))
    with pytest.raises(InvalidInput, match="row_step"):
        cloud_to_xyz(variant(row_step=good.row_step // 2))
    with pytest.raises(InvalidInput, match="point_step"):
        cloud_to_xyz(variant(fields=(PointField("x", 10, FLOAT32),) + good.fields[1:]))
    with pytest.raises(InvalidInput, match="datatype"):
        cloud_to_xyz(variant(fields=(PointField("x", 0, 9),) + good.fields[1:]))
    with pytest.raises(InvalidInput, match="lacks"):
        cloud_to_xyz(variant(fields=good.fields[:2]))
    with pytest.raises(InvalidInput, match="duplicate"):
        cloud_to_xyz(variant(fields=good.fields + (PointField("x", 0, FLOAT32),)))
    with pytest.raises(InvalidInput, match="height"):
        cloud_to_xyz(SimpleNamespace(height=None, width=1, fields=[], point_step=0,
                                     row_step=0, is_bigendian=False, data=b""))
    with pytest.raises(InvalidInput, match="point_step"):
        build_cloud({"x": np.zeros(3, np.float32), "y": np.zeros(3, np.float32)}, point_step=6)
    with pytest.raises(InvalidInput, match="shape"):
        build_cloud({"x": np.zeros(3, np.float32), "y": np.zeros(4, np.float32)})
    assert read_fields(build_cloud({"x": np.zeros(0, np.float32)}))["x"].shape == (1, 0)
    assert UINT32 == 6  # sensor_msgs/PointField constants


@pytest.mark.parametrize("factory, kwargs", [
    (sphere_cloud, {"radius": 0.07}), (box_cloud, {"size": (0.2, 0.1, 0.05)}),
    (cylinder_cloud, {"radius": 0.03, "height": 0.1}),
    (superquadric_cloud, {"axes": (0.05, 0.04, 0.06), "eps1": 0.6, "eps2": 0.8})])
def test_shape_factories_have_exact_inward_normals(factory, kwargs):
    p, n = factory(400, center=(0.1, 0.2, -0.1), rng=5, **kwargs)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    q = p - np.array([0.1, 0.2, -0.1])
    assert np.all(np.einsum("ij,ij->i", n, -q) > 0)  # convex shapes: inward = toward centre
    if factory is superquadric_cloud:  # on the surface, normal ∥ -grad F (finite differences)
        a, e1, e2 = np.array(kwargs["axes"]), kwargs["eps1"], kwargs["eps2"]
        def F(x):
            x = np.abs(x / a)
            return (x[:, 0] ** (2 / e2) + x[:, 1] ** (2 / e2)) ** (e2 / e1) + x[:, 2] ** (2 / e1)
        away = np.all(np.abs(q) > 1e-3, axis=1)  # the implicit gradient is singular on the axes
        np.testing.assert_allclose(F(q[away]), 1.0, atol=1e-9)
        h = 1e-7
        grad = np.stack([(F(q[away] + h * e) - F(q[away] - h * e)) / (2 * h) for e in np.eye(3)], 1)
        grad /= np.linalg.norm(grad, axis=1, keepdims=True)
        np.testing.assert_allclose(n[away], -grad, atol=1e-4)


def test_object_cloud_validation_and_immutability():
    p, n = sphere_cloud(20, rng=0)
    cloud = ObjectCloud.create(p, 3.0 * n, frame="object")
    np.testing.assert_allclose(cloud.normals, n)
    np.testing.assert_allclose(cloud.com, p.mean(axis=0))
    with pytest.raises(ValueError):
        cloud.points[0, 0] = 1.0
    bad = n.copy()
    bad[3] = 0.0
    with pytest.raises(InvalidInput, match="zero"):
        ObjectCloud.create(p, bad)
    with pytest.raises(InvalidInput, match="unit"):
        ObjectCloud(points=p, normals=2 * n, frame="o", com=np.zeros(3))
    with pytest.raises(InvalidInput, match="N>=1"):
        ObjectCloud.create(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(InvalidInput, match="0 points"):
        finite_points(np.zeros((0, 3)))
    with pytest.raises(InvalidInput, match="no finite"):
        finite_points(np.full((4, 4, 3), np.nan))


def test_estimated_normals_centroid_and_viewpoint_rules():
    p, n_true = sphere_cloud(800, radius=0.05, rng=1)
    n = estimate_inward_normals(p)  # complete cloud: toward the centroid
    assert np.mean(np.einsum("ij,ij->i", n, n_true) > 0.95) > 0.98
    # Partial view of a box top seen from above: inward = away from the camera = -z.
    q, _ = box_cloud(3000, size=(0.2, 0.2, 0.1), rng=2)
    top = q[np.isclose(q[:, 2], 0.05)]
    n_top = estimate_inward_normals(top, viewpoint=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(n_top, np.tile([0.0, 0.0, -1.0], (len(top), 1)), atol=1e-6)
    c, n_c = cylinder_cloud(1500, rng=3)  # consistent propagation, then a global sign
    n_cons = estimate_inward_normals(c, orientation="consistent")
    assert np.mean(np.einsum("ij,ij->i", n_cons, n_c) > 0) > 0.97  # signs (rims blur)
    with pytest.raises(InvalidInput, match="viewpoint"):
        estimate_inward_normals(p, orientation="viewpoint")


def _degrees_off(normals, true):
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", normals, true)), -1, 1)))


def _pca_normals(points, k=30):
    """The plain estimate fitted_normals starts from (Open3D's: PCA over k)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    return np.asarray(pcd.normals)


def test_fitted_normals_take_one_face_beside_an_edge():
    """Noise-free samples of a box and of a tetrahedron: a plane fitted across an edge
    blends the two faces (PCA over 30 neighbours: a third or more of the points > 10 deg
    off the true face normal); the shifted estimate gives almost all of them their own
    face's normal (signs aside: orientation is not this step's job)."""
    p, true = box_cloud(2048, size=(0.06, 0.04, 0.08), rng=5)
    plain = _pca_normals(p)
    sharp = fitted_normals(p, plain, knn=30)
    assert np.mean(_degrees_off(plain, true) > 10) > 0.3          # the blur is real
    assert np.mean(_degrees_off(sharp, true) > 10) < 0.02
    np.testing.assert_allclose(np.linalg.norm(sharp, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", sharp, plain) >= 0)      # signs kept
    # a coarsely sampled box (a cereal box's 2048 points): the median fit straddles an
    # edge by more than CLEAN_OFFSET, yet there is no noise to average
    p, true = box_cloud(2048, size=(0.1, 0.07, 0.13), rng=5)
    plain = _pca_normals(p)
    assert np.mean(_degrees_off(plain, true) > 10) > 0.3
    assert np.mean(_degrees_off(fitted_normals(p, plain, knn=30), true) > 10) < 0.02
    # a tetrahedron: faces meeting at 70.5 deg, corners as sharp as 60 deg
    corners = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) * 0.025
    faces = np.array([(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)])
    q, face_n = sample_triangles(corners, faces, 2048, np.random.default_rng(6))
    plain = _pca_normals(q)
    sharp = fitted_normals(q, plain, knn=30)
    assert np.mean(_degrees_off(plain, face_n) > 10) > 0.3
    assert np.mean(_degrees_off(sharp, face_n) > 10) < 0.05


def test_fitted_normals_resolve_the_facets_of_a_clean_low_poly_mesh():
    """Noise-free samples of an 80-facet geodesic sphere (radius 4 cm, facets ~20 deg
    apart): a 30-point plane blurs across the facet edges; on a clean cloud the fits stay
    small (12 points) and most normals are their facet's."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_icosahedron(1.0).subdivide_midpoint(1)
    v = np.asarray(mesh.vertices)
    mesh.vertices = o3d.utility.Vector3dVector(0.04 * v / np.linalg.norm(v, axis=1, keepdims=True))
    assert len(mesh.triangles) == 80
    p, true = sample_triangles(np.asarray(mesh.vertices), np.asarray(mesh.triangles), 2048,
                               np.random.default_rng(3))
    plain = _pca_normals(p)
    fitted = fitted_normals(p, plain, knn=30)
    assert np.mean(_degrees_off(plain, true) > 5) > 0.4
    assert np.mean(_degrees_off(fitted, true) > 5) < 0.5 * np.mean(_degrees_off(plain, true) > 5)


def test_fitted_normals_average_the_noise_on_smooth_patches():
    """On a smooth surface the wide quadric fit (3 x 30 points) replaces the plain
    estimate: on a 1 mm-noisy sphere the median error falls by at least a quarter and the
    share more than 5 deg off by at least a third; on an exact sphere nothing gets worse;
    on a noisy box (creases hidden in the noise) no worse than plain PCA."""
    rng = np.random.default_rng(7)
    p, true = sphere_cloud(2048, radius=0.03, rng=7)
    noisy = p + rng.normal(scale=0.001, size=p.shape)
    plain = _pca_normals(noisy)
    fitted = fitted_normals(noisy, plain, knn=30)
    e_plain, e_fit = _degrees_off(plain, true), _degrees_off(fitted, true)
    assert np.median(e_fit) < 0.75 * np.median(e_plain)
    assert np.mean(e_fit > 5) < (2 / 3) * np.mean(e_plain > 5)
    plain = _pca_normals(p)
    fitted = fitted_normals(p, plain, knn=30)
    for q in (50, 95):
        assert (np.percentile(_degrees_off(fitted, true), q)
                <= np.percentile(_degrees_off(plain, true), q) + 0.5)
    b, true = box_cloud(2048, size=(0.06, 0.04, 0.08), rng=8)
    b = b + rng.normal(scale=0.0013, size=b.shape)
    plain = _pca_normals(b)
    fitted = fitted_normals(b, plain, knn=30)
    worse = np.mean(_degrees_off(fitted, true) > 10) - np.mean(_degrees_off(plain, true) > 10)
    assert worse <= 0.02
    # too few points for a quadric: returned as given
    np.testing.assert_array_equal(fitted_normals(p[:6], true[:6], knn=30), true[:6])


def test_estimated_normals_are_marked_and_the_mark_survives_the_pipeline_copies(tmp_path):
    """load_object_cloud marks the normals it estimated (N x 3), not those it read (N x 6);
    smoothing, subsampling (bounded_cloud) and re-framing keep the mark."""
    from dataclasses import replace

    from unicontact_planner.pipeline import SynthesisConfig
    from unicontact_planner.ros_conversions import transform_cloud
    from unicontact_planner.stages import bounded_cloud

    p, n = box_cloud(3000, size=(0.06, 0.04, 0.08), rng=9)
    p = p + np.random.default_rng(9).normal(scale=0.001, size=p.shape)
    np.save(tmp_path / "xyz.npy", p)
    np.save(tmp_path / "xyzn.npy", np.hstack([p, n]))
    estimated = load_object_cloud(tmp_path / "xyz.npy")
    given = load_object_cloud(tmp_path / "xyzn.npy")
    assert estimated.normals_estimated and not given.normals_estimated
    assert not ObjectCloud.create(p, n).normals_estimated
    smoothed, noise = smoothing(estimated)
    assert noise > 0 and smoothed.normals_estimated               # really smoothed
    config = replace(SynthesisConfig(), max_points=1000)
    bounded, _ = bounded_cloud(estimated, config, seed=0)
    assert bounded.num_points == 1000 and bounded.normals_estimated
    assert transform_cloud(estimated, np.eye(4), "world").normals_estimated
    assert not transform_cloud(given, np.eye(4), "world").normals_estimated


def test_file_readers(tmp_path):
    import open3d as o3d

    p, n = sphere_cloud(300, radius=0.05, rng=4)
    np.save(tmp_path / "obj6.npy", np.hstack([p, n]))
    cloud = load_object_cloud(tmp_path / "obj6.npy", com=np.zeros(3))
    np.testing.assert_allclose(cloud.normals, n)
    np.save(tmp_path / "obj3.npy", p)
    est = load_object_cloud(tmp_path / "obj3.npy")
    assert np.mean(np.einsum("ij,ij->i", est.normals, n) > 0.95) > 0.98
    for suffix in (".ply", ".pcd"):  # files with outward normals (mesh convention)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pcd.normals = o3d.utility.Vector3dVector(-n)
        o3d.io.write_point_cloud(str(tmp_path / f"obj{suffix}"), pcd)
        loaded = load_object_cloud(tmp_path / f"obj{suffix}")
        np.testing.assert_allclose(loaded.points, p, atol=1e-6)
        np.testing.assert_allclose(loaded.normals, n, atol=1e-6)
        trusted = load_object_cloud(tmp_path / f"obj{suffix}", normals="inward")
        np.testing.assert_allclose(trusted.normals, -n, atol=1e-6)
    zero = np.hstack([p, n])
    zero[5, 3:] = 0.0
    np.save(tmp_path / "zero.npy", zero)
    with pytest.raises(InvalidInput, match="zero"):
        load_object_cloud(tmp_path / "zero.npy")
    np.save(tmp_path / "empty.npy", np.zeros((0, 6)))
    with pytest.raises(InvalidInput, match="0 points"):
        load_object_cloud(tmp_path / "empty.npy")
    np.save(tmp_path / "nan.npy", np.full((10, 3), np.nan))
    with pytest.raises(InvalidInput, match="no finite"):
        load_object_cloud(tmp_path / "nan.npy")
    np.save(tmp_path / "bad.npy", np.zeros((10, 4)))
    with pytest.raises(InvalidInput, match="expected"):
        load_object_cloud(tmp_path / "bad.npy")
    (tmp_path / "x.xyz").write_text("0 0 0\n")
    with pytest.raises(InvalidInput, match="unsupported"):
        load_object_cloud(tmp_path / "x.xyz")
    with pytest.raises(InvalidInput, match="not found"):
        load_object_cloud(tmp_path / "missing.npy")


def test_smoothed_surface_removes_depth_noise_and_keeps_clean_clouds_and_edges():
    """Kinect-like noise along the view ray on a sphere: after smoothing the points are
    much closer to the true sphere (independent distance | |p| - r |); a clean cloud is
    returned unchanged, and points move only along their own normals."""
    from helpers.clouds import object_cloud
    from unicontact_perception.object_cloud import ObjectCloud, smoothed_surface, smoothing

    rng = np.random.default_rng(0)
    clean = object_cloud("sphere", 2048, rng=1, radius=0.04)
    assert smoothed_surface(clean) is clean
    noisy_pts = clean.points + rng.normal(scale=1.5e-3, size=len(clean.points))[:, None] * [0, 0, 1.0]
    noisy = ObjectCloud.create(noisy_pts, clean.normals, com=np.zeros(3))
    before = np.abs(np.linalg.norm(noisy.points, axis=1) - 0.04)
    after = np.abs(np.linalg.norm(smoothed_surface(noisy).points, axis=1) - 0.04)
    assert np.percentile(after, 95) < 0.5 * np.percentile(before, 95)
    move = smoothed_surface(noisy).points - noisy.points
    tangential = move - np.einsum("ij,ij->i", move, noisy.normals)[:, None] * noisy.normals
    assert np.abs(tangential).max() < 1e-12
    # the noise estimate: the order of the true radial error before smoothing, 0 if clean
    assert smoothing(clean) == (clean, 0.0)
    _, noise = smoothing(noisy)
    assert 0.5 < noise / np.median(before) < 1.5


def test_a_clean_sparse_curved_cloud_is_not_smoothed_inside_the_object():
    """A clean cloud of a small sphere, sparsely sampled: its points' offsets from their
    neighbours' planes are curvature (r^2 / 2R), above the noise threshold, yet it has no
    noise; smoothing it would move every point inside the sphere. It is returned as it
    is, while the same cloud with 1 mm of depth noise is still found noisy."""
    from helpers.clouds import object_cloud
    from unicontact_perception.object_cloud import CLEAN_OFFSET, ObjectCloud, smoothing

    radius = 0.03
    clean = object_cloud("sphere", 512, rng=4, radius=radius)
    _, idx = cKDTree(clean.points).query(clean.points, k=16)
    centred = clean.points[idx] - clean.points[idx].mean(axis=1, keepdims=True)
    plane_n = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))[1][:, :, 0]
    offsets = np.abs(np.einsum("ij,ij->i", clean.points - clean.points[idx].mean(axis=1),
                               plane_n))
    assert np.median(offsets) > CLEAN_OFFSET          # a plane fit calls it noisy
    assert smoothing(clean) == (clean, 0.0)
    rng = np.random.default_rng(5)
    noisy = ObjectCloud.create(clean.points + rng.normal(scale=1e-3, size=(512, 1))
                               * clean.normals, clean.normals, com=np.zeros(3))
    smoothed, noise = smoothing(noisy)
    assert noise > CLEAN_OFFSET and smoothed is not noisy


def test_edge_points_are_smoothed_onto_their_own_face():
    """Two noisy perpendicular faces meeting at a crease (x = 0 face and z = 0 face of a
    box corner region): the points near the crease, whose neighbours' normals disagree,
    are fitted to their own face's points only, so their noise is averaged out like the
    others' (independent reference: the distance to their own face's plane)."""
    from unicontact_perception.object_cloud import ObjectCloud, smoothing

    rng = np.random.default_rng(2)
    n = 1500
    u, v = rng.uniform(0.0, 0.04, n), rng.uniform(-0.03, 0.03, n)
    face_x = np.stack([np.zeros(n), v, u], axis=1)     # plane x = 0, inward normal +x
    face_z = np.stack([u, v, np.zeros(n)], axis=1)     # plane z = 0, inward normal +z
    points = np.concatenate([face_x, face_z])
    normals = np.concatenate([np.tile([1.0, 0, 0], (n, 1)), np.tile([0, 0, 1.0], (n, 1))])
    noise = rng.normal(scale=1.2e-3, size=2 * n)
    noisy = ObjectCloud.create(points + noise[:, None] * normals, normals, com=np.zeros(3))
    smoothed, _ = smoothing(noisy)
    own_plane = np.where(np.arange(2 * n) < n, 0, 2)   # coordinate that is 0 on its face
    before = np.abs(noisy.points[np.arange(2 * n), own_plane])
    after = np.abs(smoothed.points[np.arange(2 * n), own_plane])
    crease_distance = np.concatenate([u, u])                # along its face [m]
    near_crease = (crease_distance < 0.004) & (np.abs(points[:, 1]) < 0.025)  # not the rim
    assert near_crease.sum() > 100
    assert np.percentile(after[near_crease], 95) < 0.5 * np.percentile(before[near_crease], 95)
