"""Kinect v2 sensor model: intrinsics, Fankhauser axial noise, flying pixels, no-return NaN.

Ground truth is computed here independently: a camera looking at a large table top (a
plane z = h in base_link); the exact depth of each pixel's ray is (h - c_z) / d_z.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from unicontact_perception import kinect_model as km

TABLE_H = 0.72


def looking_down(height: float, pitch: float = 0.0) -> np.ndarray:
    """Optical z straight down (optical x -> -y, y -> -x), then pitched by `pitch` about
    base y; camera at (1, 0, height)."""
    R = np.column_stack([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]).astype(float)
    c, s = np.cos(pitch), np.sin(pitch)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    T = np.eye(4)
    T[:3, :3] = Ry @ R
    T[:3, 3] = (1.0, 0.0, height)
    return T


def plane_truth(T: np.ndarray, intr: km.Intrinsics):
    """Exact depth [m] and incidence [rad] of every pixel centre's ray on z = TABLE_H."""
    v, u = np.mgrid[0:intr.height, 0:intr.width].astype(float)
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    d_base = d @ T[:3, :3].T
    depth = (TABLE_H - T[2, 3]) / d_base[..., 2]
    cos_inc = np.abs(d_base[..., 2]) / np.linalg.norm(d_base, axis=-1)
    return depth, np.arccos(cos_inc)


BIG_TABLE = km.TableScene(items=(), table_height=TABLE_H, table_size=(8.0, 8.0),
                          table_xy=(1.0, 0.0), floor=False)
AXIAL_ONLY = replace(km.NoiseModel.off(), axial=True)


@pytest.mark.parametrize("intr", [km.QHD, km.SD], ids=["qhd", "sd"])
def test_noiseless_cloud_is_the_pinhole_back_projection(intr):
    T = looking_down(TABLE_H + 1.2)
    frame = km.render(BIG_TABLE, intr, T, km.NoiseModel.off())
    assert frame.points.shape == (intr.height, intr.width, 3)
    assert frame.points.dtype == np.float32
    depth, _ = plane_truth(T, intr)
    p = frame.points.astype(float)
    np.testing.assert_allclose(p[..., 2], depth, rtol=2e-6, atol=2e-6)
    # re-project: u = fx x / z + cx lands on the pixel index (§4.2 intrinsics)
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    np.testing.assert_allclose(intr.fx * p[..., 0] / p[..., 2] + intr.cx, u, atol=1e-3)
    np.testing.assert_allclose(intr.fy * p[..., 1] / p[..., 2] + intr.cy, v, atol=1e-3)
    assert np.all(frame.labels == 1)


def test_intrinsics_are_movo_facts_values():
    assert (km.QHD.width, km.QHD.height, km.QHD.fx, km.QHD.cx, km.QHD.cy) == (960, 540, 524.6, 472.2, 264.2)
    assert (km.SD.width, km.SD.height) == (512, 424) and 346 <= km.SD.fx <= 368
    assert km.QHD.frame == "movo_camera_color_optical_frame"
    assert km.SD.frame == "movo_camera_ir_optical_frame"
    # horizontal FOV of the SD (IR) camera ~70 deg (§4.2 derived)
    assert abs(np.degrees(2 * np.arctan(km.SD.width / 2 / km.SD.fx)) - 70.0) < 2.0


@pytest.mark.parametrize("distance", [1.0, 2.0])
def test_axial_noise_matches_fankhauser_at_normal_incidence(distance):
    T = looking_down(TABLE_H + distance)
    frame = km.render(BIG_TABLE, km.SD, T, AXIAL_ONLY, rng=1)
    depth, theta = plane_truth(T, km.SD)
    centre = theta < np.radians(5)
    err = (frame.points[..., 2].astype(float) - depth)[centre]
    # sigma_z [mm] = 1.5 - 0.5 z + 0.3 z^2 at theta = 0 (movo_facts §4.3): 1.3 @ 1 m, 1.7 @ 2 m
    expected = 1e-3 * (1.5 - 0.5 * distance + 0.3 * distance ** 2)
    assert abs(err.mean()) < 3 * expected / np.sqrt(err.size)
    assert abs(err.std() / expected - 1.0) < 0.05


def test_axial_noise_grows_with_incidence_as_modelled():
    T = looking_down(TABLE_H + 1.0, pitch=np.radians(50))
    frame = km.render(BIG_TABLE, km.SD, T, AXIAL_ONLY, rng=2)
    depth, theta = plane_truth(T, km.SD)
    z = depth  # optical depth of the hit
    sigma = 1e-3 * (1.5 - 0.5 * z + 0.3 * z ** 2 + 0.1 * z ** 1.5 * theta ** 2
                    / (np.pi / 2 - theta) ** 2)
    ok = np.isfinite(frame.points[..., 2]) & (theta < np.radians(75))
    normalised = (frame.points[..., 2].astype(float) - depth)[ok] / sigma[ok]
    assert abs(normalised.std() - 1.0) < 0.03
    steep = ok & (theta > np.radians(65))
    flat = ok & (theta < np.radians(45))
    err = frame.points[..., 2].astype(float) - depth
    assert err[steep].std() > 1.5 * err[flat].std()


def test_misses_and_grazing_rays_are_nan():
    scene = km.TableScene(items=(), table_height=TABLE_H, table_size=(0.6, 0.6), floor=False)
    T = looking_down(TABLE_H + 1.0, pitch=np.radians(30))
    frame = km.render(scene, km.QHD, T, replace(km.NoiseModel.off(), max_incidence=np.pi / 2))
    nan = ~np.isfinite(frame.points[..., 2])
    assert np.array_equal(nan, frame.labels == -1)
    # independent: where does each pixel's ray meet z = TABLE_H, inside the 0.6 m square?
    depth, _ = plane_truth(T, km.QHD)
    v, u = np.mgrid[0:km.QHD.height, 0:km.QHD.width].astype(float)
    d = np.stack([(u - km.QHD.cx) / km.QHD.fx, (v - km.QHD.cy) / km.QHD.fy, np.ones_like(u)], -1)
    hit = T[:3, 3] + (d @ T[:3, :3].T) * depth[..., None]
    inside = (np.abs(hit[..., 0] - 1.0) < 0.3) & (np.abs(hit[..., 1]) < 0.3) & (depth > 0)
    assert 0.02 < inside.mean() < 0.98
    assert np.mean(inside == ~nan) > 0.999          # only rim pixels may differ
    # a ray that misses returns nothing at all (x, y, z all NaN), never a zero point
    assert np.all(np.isnan(frame.points[nan]))
    grazing = looking_down(TABLE_H + 1.0, np.radians(80))
    far = km.render(BIG_TABLE, km.SD, grazing, km.NoiseModel())
    _, theta = plane_truth(grazing, km.SD)
    assert np.all(~np.isfinite(far.points[..., 2][theta > np.radians(83)]))
    assert np.any(np.isfinite(far.points[..., 2][theta < np.radians(80)]))


def test_flying_pixels_only_at_depth_edges():
    box = km.SceneItem("box", (0.2, 0.2, 0.3), (1.0, 0.0))
    scene = km.TableScene(items=(box,), table_height=TABLE_H, table_size=(3.0, 3.0), floor=False)
    T = looking_down(TABLE_H + 1.2)
    clean = km.render(scene, km.SD, T, km.NoiseModel.off())
    noisy = km.render(scene, km.SD, T, replace(km.NoiseModel.off(), flying_fraction=0.5), rng=3)
    top, table = 1.2 - 0.3, 1.2
    z = noisy.points[..., 2]
    between = np.isfinite(z) & (z > top + 0.02) & (z < table - 0.02)
    assert between.sum() > 20          # mixed returns exist...
    zc = clean.points[..., 2]
    assert not np.any(np.isfinite(zc) & (zc > top + 0.02) & (zc < table - 0.02))
    # ... and every one sits next to the box silhouette in the clean image
    edge = clean.labels == 2
    grown = edge.copy()
    grown[1:] |= edge[:-1]
    grown[:-1] |= edge[1:]
    grown[:, 1:] |= edge[:, :-1]
    grown[:, :-1] |= edge[:, 1:]
    ring = grown & ~(edge & np.roll(edge, 1, 0) & np.roll(edge, -1, 0)
                     & np.roll(edge, 1, 1) & np.roll(edge, -1, 1))
    assert np.all(ring[between])


def test_lateral_noise_frays_silhouettes_by_about_1_6_px():
    box = km.SceneItem("box", (0.4, 0.4, 0.05), (1.0, 0.0))
    scene = km.TableScene(items=(box,), table_height=TABLE_H, table_size=(3.0, 3.0), floor=False)
    T = looking_down(TABLE_H + 1.0)
    noise = replace(km.NoiseModel.off(), lateral_px=1.6)
    frame = km.render(scene, km.SD, T, noise, rng=4)
    clean = km.render(scene, km.SD, T, km.NoiseModel.off())
    rows = np.flatnonzero(clean.item_mask(0).any(axis=1))[5:-5]
    # per row, the first box column; the clean edge is a straight column
    first = np.array([np.argmax(frame.item_mask(0)[r]) for r in rows], float)
    first_clean = np.array([np.argmax(clean.item_mask(0)[r]) for r in rows], float)
    assert np.ptp(first_clean) <= 1
    # the jittered ray of a pixel at the edge hits the box with P = Phi(dist / sigma):
    # the first hit's column scatters by ~ the jitter sigma (0.6 .. 1.6 px for a max of one side)
    spread = (first - first_clean).std()
    assert 0.4 < spread < 2.0
