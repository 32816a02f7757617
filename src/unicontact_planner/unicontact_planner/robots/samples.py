"""Per-link surface samples of a pinocchio GeometryModel, and fingertip contact surfaces.

Every sample is expressed in the frame of the URDF link owning the collision body
(`GeometryObject.parentFrame`), so `RobotModel.point_positions(q, frame_ids, points)`
maps it to world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .surfaces import (distal_surface, farthest_point_indices, inside_shape, is_mesh,
                       mesh_arrays, sample_shape, shape_area)


@dataclass(frozen=True)
class SamplingConfig:
    """Densities of the surface models."""

    link_density: float = 1.0 / 4e-5     # link samples per m^2 of collision surface (~6 mm apart)
    min_per_body: int = 20
    max_per_body: int = 160
    contact_candidates: int = 2000       # raw samples per contact link before thinning
    contact_points: int = 256            # kept fingertip candidates per contact link (~2 mm apart)
    distal_fraction: float = 0.5         # fingertip = distal half of the link surface
    cloud_points: int = 4096             # dense whole-robot pool for robot_cloud
    cloud_fps: int = 1024                # pool prefix put in farthest-point order
    seed: int = 0


def _body_to_link(model: pin.Model, obj: pin.GeometryObject) -> pin.SE3:
    """Placement of the body in its link frame (geometry placement is joint-relative)."""
    return model.frames[obj.parentFrame].placement.inverse() * obj.placement


def _link_bodies(model: pin.Model, gmodel: pin.GeometryModel, frame_id: int):
    return [(o, _body_to_link(model, o)) for o in gmodel.geometryObjects
            if o.parentFrame == frame_id]


def _sample_link(model, gmodel, frame_id: int, n: int, rng: np.random.Generator):
    """~n area-weighted surface samples of all bodies of one link, with points that lie
    inside another body of the same link removed (they are not on the link's surface)."""
    bodies = _link_bodies(model, gmodel, frame_id)
    areas = np.array([shape_area(o.geometry) for o, _ in bodies])
    counts = np.maximum(1, np.round(n * areas / areas.sum()).astype(int))
    pts_all, nrm_all = [], []
    for (obj, pose), k in zip(bodies, counts):
        p, nrm = sample_shape(obj.geometry, int(k), rng)
        pts_all.append(p @ pose.rotation.T + pose.translation)
        nrm_all.append(nrm @ pose.rotation.T)
    pts, nrm = np.concatenate(pts_all), np.concatenate(nrm_all)
    return _drop_interior(pts, nrm, bodies)


def _drop_interior(pts, nrm, bodies):
    if len(bodies) < 2:
        return pts, nrm
    inside = np.zeros(len(pts), bool)
    for obj, pose in bodies:
        local = (pts - pose.translation) @ pose.rotation
        inside |= inside_shape(obj.geometry, local)
    if inside.all():
        return pts, nrm
    return pts[~inside], nrm[~inside]


def link_samples(model: pin.Model, gmodel: pin.GeometryModel, contact_frame_ids: set[int],
                 cfg: SamplingConfig):
    """Surface samples of every collision body (`LinkSamples` fields as a tuple)."""
    rng = np.random.default_rng(cfg.seed)
    fids, pts, nrms, names = [], [], [], []
    for obj in gmodel.geometryObjects:
        pose = _body_to_link(model, obj)
        area = shape_area(obj.geometry)
        k = int(np.clip(round(area * cfg.link_density), cfg.min_per_body, cfg.max_per_body))
        # Farthest-point thinning costs raw x k: dense sets (verification) oversample less.
        p, n = sample_shape(obj.geometry, (20 if k <= 200 else 4) * k, rng)
        p, n = p @ pose.rotation.T + pose.translation, n @ pose.rotation.T
        p, n = _drop_interior(p, n, _link_bodies(model, gmodel, obj.parentFrame))
        idx = farthest_point_indices(p, k)
        fids += [obj.parentFrame] * len(idx)
        pts.append(p[idx])
        nrms.append(n[idx])
        names += [model.frames[obj.parentFrame].name] * len(idx)
    fids_arr = np.array(fids, int)
    return (fids_arr, np.concatenate(pts), np.concatenate(nrms), names,
            np.isin(fids_arr, sorted(contact_frame_ids)))


def distal_direction(model: pin.Model, gmodel: pin.GeometryModel, frame_id: int
                     ) -> np.ndarray:
    """Unit vector in the link frame from its parent joint axis toward its geometry,
    i.e. "out along the finger". Falls back to the joint-to-link offset, then +z."""
    frame = model.frames[frame_id]
    joint_in_link = frame.placement.inverse().translation
    bodies = _link_bodies(model, gmodel, frame_id)
    if bodies:
        areas = np.array([shape_area(o.geometry) for o, _ in bodies])
        centroid = sum(a * pose.act(surface_centroid(o.geometry))
                       for a, (o, pose) in zip(areas, bodies)) / areas.sum()
        d = centroid - joint_in_link
        if np.linalg.norm(d) > 1e-4:
            return d / np.linalg.norm(d)
    d = -joint_in_link
    if np.linalg.norm(d) > 1e-4:
        return d / np.linalg.norm(d)
    return np.array([0.0, 0.0, 1.0])


def surface_centroid(shape) -> np.ndarray:
    """Area centroid [3] of a shape's surface in its own frame [m]: the origin for the
    (symmetric) primitives; a mesh's vertices may sit anywhere around its frame."""
    if not is_mesh(shape):
        return np.zeros(3)
    v, t = mesh_arrays(shape)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return ((a + b + c) / 3.0 * area[:, None]).sum(axis=0) / max(area.sum(), 1e-300)


def distal_centroid(model, gmodel, frame_id: int, cfg: SamplingConfig) -> np.ndarray:
    """Centroid [3] (link frame) of the fingertip surface (the distal part of the link's
    collision surface); the frame origin for a link without geometry."""
    if not _link_bodies(model, gmodel, frame_id):
        return np.zeros(3)
    rng = np.random.default_rng(cfg.seed + 3)
    pts, nrm = _sample_link(model, gmodel, frame_id, cfg.contact_candidates // 4, rng)
    keep = distal_surface(pts, nrm, distal_direction(model, gmodel, frame_id),
                          cfg.distal_fraction)
    return pts[keep].mean(axis=0)


PAD_ALIGNMENT = float(np.cos(np.radians(20.0)))  # a rounded tip has normals this close


def contact_surface_points(model, gmodel, frame_id: int, pad_direction: np.ndarray | None,
                           cfg: SamplingConfig, rng: np.random.Generator,
                           flat_pad_direction: np.ndarray | None = None):
    """(points [M,3], normals [M,3], tip_index) of a fingertip, in the link frame.

    The fingertip is the distal part of the link's collision surface. The default point
    (`tip_index`) is the pad centre: of the candidates whose normal is within ~25 deg of
    the best alignment with `pad_direction` (unit, link frame), the one nearest their
    mean. When no candidate's normal is within PAD_ALIGNMENT of `pad_direction` and a
    `flat_pad_direction` is given (a flat-faced finger, e.g. a parallel jaw's pad), that
    direction is used instead. Without a pad direction it is the most distal point.
    """
    d = distal_direction(model, gmodel, frame_id)
    if not _link_bodies(model, gmodel, frame_id):
        return np.zeros((1, 3)), d[None, :], 0
    pts, nrm = _sample_link(model, gmodel, frame_id, cfg.contact_candidates, rng)
    keep = distal_surface(pts, nrm, d, cfg.distal_fraction)
    pts, nrm = pts[keep], nrm[keep]
    idx = farthest_point_indices(pts, cfg.contact_points, start=int(np.argmax(pts @ d)))
    pts, nrm = pts[idx], nrm[idx]
    if pad_direction is None:
        return pts, nrm, int(np.argmax(pts @ d))
    score = nrm @ pad_direction
    if flat_pad_direction is not None and score.max() < PAD_ALIGNMENT:
        score = nrm @ flat_pad_direction
    pad = np.flatnonzero(score >= score.max() - 0.1)
    centre = pts[pad].mean(axis=0)
    return pts, nrm, int(pad[np.argmin(np.linalg.norm(pts[pad] - centre, axis=1))])


def dense_cloud(model, gmodel, cfg: SamplingConfig):
    """(frame_ids [P], points [P,3]) area-uniform over the whole robot; the first
    `cfg.cloud_fps` are in farthest-point order (an even cover at the neutral pose)."""
    rng = np.random.default_rng(cfg.seed + 1)
    frames = sorted({o.parentFrame for o in gmodel.geometryObjects})
    if not frames:
        return np.zeros(1, int), np.zeros((1, 3))
    area = {f: sum(shape_area(o.geometry) for o, _ in _link_bodies(model, gmodel, f))
            for f in frames}
    total = sum(area.values())
    fids, pts = [], []
    for f in frames:
        n = max(4, int(round(cfg.cloud_points * area[f] / total)))
        p, _ = _sample_link(model, gmodel, f, n, rng)
        fids += [f] * len(p)
        pts.append(p)
    fids_arr, pts_arr = np.array(fids, int), np.concatenate(pts)
    # Order by farthest-point sampling in the neutral-pose world frame.
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    world = np.stack([data.oMf[int(f)].act(p) for f, p in zip(fids_arr, pts_arr)])
    # Farthest-point order for the first `cloud_fps` points, seeded random order after.
    head = farthest_point_indices(world, min(cfg.cloud_fps, len(world)))
    rest = np.setdiff1d(np.arange(len(world)), head)
    order = np.concatenate([head, rng.permutation(rest)])
    return fids_arr[order], pts_arr[order]
