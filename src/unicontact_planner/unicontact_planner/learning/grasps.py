"""Hierarchical grasp sampling for the dataset (paper §4).

1. Palm poses facing the object: a direction d from the com; the hand's approach axis
   (palm origin -> fingertip centroid at the mid configuration) is turned onto -d with a
   random roll, the fingertip centroid is put at depth u * support(d) (u in [-0.3, 0.9])
   unless that puts the palm inside (then the palm just outside), with a lateral jitter.
2. Per-finger IK onto the surface: damped least squares over the finger joints (palm held)
   pulls every fingertip pad centre to its nearest cloud point (re-chosen each iteration).
   A finger succeeds when its tip ends within `contact_tol` of the surface, its pad normal
   is within `max_pad_angle` of the surface's inward normal, and no robot surface sample
   away from the contacts is inside the object by more than `max_penetration` (cloud
   potential field of the IK, paper §3.4).
3. Combinations of successful fingers (K of them, the largest K first) are the grasps.
4. Forces: per contact a random non-negative combination of the inscribed friction-cone
   edges (mu, 8 edges), magnitude 0.2-2 N; the wrench is their sum about the com.
Coupled (mimic) fingers move together: the IK is over all joints at once, so a parallel
gripper's fingers succeed or fail together.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from unicontact_perception.wrench import friction_cone_edges, net_wrench, tangent_basis

from ..ik.potential_field import PotentialField


@dataclass(frozen=True)
class GraspConfig:
    mu: float = 0.5
    palm_poses: int = 12
    ik_iterations: int = 20
    damping: float = 1e-4
    normal_weight: float = 0.01       # [m / unit] pad-normal error vs position error
    contact_tol: float = 0.002        # [m] tip to surface
    max_pad_angle: float = 60.0       # [deg] pad normal vs inward surface normal
    max_penetration: float = 0.003    # [m] robot samples inside the cloud
    exclusion_radius: float = 0.012   # [m] samples this close to a contact are not checked
    max_push_rows: int = 40           # deepest penetrating samples pushed out per IK step
    force_range: tuple[float, float] = (0.2, 2.0)  # [N]


@dataclass(frozen=True)
class Grasp:
    """One grasp: q (palm pose + joints), contact cloud indices [K], fingers [K] (indices
    into robot.contact_frames), tips [K,3] (FK pad centres), forces [K,3] world [N],
    wrench [6] about the com [N; N m]."""

    q: np.ndarray
    contact_indices: np.ndarray
    fingers: np.ndarray
    tips: np.ndarray
    forces: np.ndarray
    wrench: np.ndarray


class HandSampler:
    """Per-robot constants for `sample_grasps` (tip points, approach axis)."""

    def __init__(self, robot) -> None:
        self.robot = robot
        surf = [robot.contact_surfaces[f] for f in robot.contact_frames]
        self.tip_frames = np.array([s.frame_id for s in surf])
        self.tip_points = np.stack([s.points[s.tip_index] for s in surf])
        self.tip_normals = np.stack([s.normals[s.tip_index] for s in surf])
        q0 = robot.with_base_pose(robot.mid_configuration(), np.zeros(3), [0, 0, 0, 1])
        self.tip_centroid = robot.point_positions(q0, self.tip_frames, self.tip_points).mean(0)
        self.axis = self.tip_centroid / max(np.linalg.norm(self.tip_centroid), 1e-9)
        self.samples = robot.link_samples
        step = max(1, len(self.samples.points) // 500)
        keep = np.arange(0, len(self.samples.points), step)
        self.coarse = type(self.samples)(self.samples.frame_ids[keep], self.samples.points[keep],
                                         self.samples.normals[keep],
                                         [self.samples.link_names[i] for i in keep],
                                         self.samples.is_contact_link[keep])
        root = 1 if robot.floating_base else 0  # the free-flyer joint carries the palm
        on_palm = np.array([robot.model.frames[int(f)].parentJoint == root
                            for f in self.samples.frame_ids])
        m = robot.model
        sample_joint = np.array([m.frames[int(f)].parentJoint for f in self.samples.frame_ids])
        self.finger_q, self.finger_samples = [], []
        for fid in self.tip_frames:
            chain = [int(j) for j in m.supports[m.frames[int(fid)].parentJoint] if j > root]
            mask = np.zeros(m.nq, bool)
            for j in chain:
                mask[m.joints[j].idx_q:m.joints[j].idx_q + max(m.joints[j].nq, 1)] = True
            self.finger_q.append(mask)
            self.finger_samples.append(np.isin(sample_joint, chain))
        # palm samples in the root frame (they do not move with the joints)
        self.palm_points = robot.point_positions(q0, self.samples.frame_ids[on_palm],
                                                 self.samples.points[on_palm])

    def palm_pose(self, points: np.ndarray, rng: np.random.Generator):
        """(position [3], quaternion xyzw) of a palm facing the object from a random side."""
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        align, _ = Rotation.align_vectors([-d], [self.axis])
        rot = Rotation.from_rotvec(rng.uniform(-np.pi, np.pi) * d) * align
        # Along d: the fingertip centroid at depth u * support (u in [-0.3, 0.9]), but the
        # palm's nearest point at least 0-2 cm beyond the object's support plane.
        support = float(np.max(points @ d))
        lowest = float(np.min(rot.apply(self.palm_points) @ d)) if len(self.palm_points) else 0.0
        s = max(support + rng.uniform(0.0, 0.02) - lowest,
                rng.uniform(-0.3, 0.9) * support + float(np.linalg.norm(self.tip_centroid)))
        lateral = rng.normal(size=3) * 0.15 * support
        return s * d + lateral - (lateral @ d) * d, rot.as_quat()

    def tips(self, q: np.ndarray) -> np.ndarray:
        return self.robot.point_positions(q, self.tip_frames, self.tip_points)

    def pad_normals(self, q: np.ndarray) -> np.ndarray:
        zero = np.zeros_like(self.tip_points)
        return (self.robot.point_positions(q, self.tip_frames, self.tip_normals)
                - self.robot.point_positions(q, self.tip_frames, zero))


def finger_ik(hand: HandSampler, q: np.ndarray, tree: cKDTree, points: np.ndarray,
              normals: np.ndarray, field: PotentialField, config: GraspConfig) -> np.ndarray:
    """Damped least squares on the joints (palm held): each pad centre to its nearest cloud
    point with its pad normal along the inward normal there, and robot samples found inside
    the object (potential > 0, away from the tips) pushed back out along the normal."""
    robot, F = hand.robot, len(hand.tip_frames)
    nb = 6 if robot.floating_base else 0
    frames = np.concatenate([hand.tip_frames, hand.tip_frames])
    local = np.concatenate([hand.tip_points, hand.tip_points + hand.tip_normals])
    w = config.normal_weight
    samples = hand.coarse  # a subset: the final check uses every sample
    for _ in range(config.ik_iterations):
        tips = hand.tips(q)
        _, idx = tree.query(tips)
        pads = hand.pad_normals(q)
        err = [(points[idx] - tips).reshape(-1), w * (normals[idx] - pads).reshape(-1)]
        Jp = robot.point_jacobians(q, frames, local)[:, :, nb:]
        J = [Jp[:F].reshape(3 * F, -1), w * (Jp[F:] - Jp[:F]).reshape(3 * F, -1)]
        world = robot.point_positions(q, samples.frame_ids, samples.points)
        vals = field.evaluate(world)
        far = cKDTree(tips).query(world)[0] > config.exclusion_radius
        inside = np.flatnonzero((vals.potential > 0) & far)
        inside = inside[np.argsort(-vals.potential[inside])][:config.max_push_rows]
        if len(inside):
            Js = robot.point_jacobians(q, samples.frame_ids[inside], samples.points[inside])
            n = vals.normals[inside]
            J.append(-np.einsum("li,lik->lk", n, Js[:, :, nb:]))   # outward motion rate
            err.append(vals.potential[inside] + 0.5 * config.max_penetration)
        elif np.max(np.abs(err[0])) < 0.3 * config.contact_tol:
            break
        J, e = np.concatenate(J), np.concatenate(err)
        dq = J.T @ np.linalg.solve(J @ J.T + config.damping * np.eye(len(e)), e)
        step = np.zeros(robot.model.nv)
        step[nb:] = np.clip(dq, -0.3, 0.3)
        q = robot.clamp(robot.integrate(q, step))
    return q


def sample_forces(normals: np.ndarray, config: GraspConfig, rng: np.random.Generator
                  ) -> np.ndarray:
    """World forces [K,3] inside the inscribed friction cones at inward normals [K,3]."""
    edges = friction_cone_edges(config.mu, 8)
    local = rng.dirichlet(np.ones(len(edges)), size=len(normals)) @ edges
    local *= rng.uniform(*config.force_range, size=(len(normals), 1))
    return np.einsum("kij,kj->ki", tangent_basis(normals), local)


def _finger_depths(hand: HandSampler, q: np.ndarray, field: PotentialField,
                   contacts: np.ndarray | None, config: GraspConfig) -> tuple[np.ndarray, float]:
    """Deepest penetration [m] per finger's samples and of the palm's, excusing samples
    within exclusion_radius of `contacts` [K,3]."""
    s = hand.samples
    world = hand.robot.point_positions(q, s.frame_ids, s.points)
    depth = field.evaluate(world).potential
    if contacts is not None and len(contacts):
        depth[cKDTree(contacts).query(world)[0] < config.exclusion_radius] = -1.0
    per = np.array([depth[m].max(initial=-1.0) for m in hand.finger_samples])
    others = ~np.any(np.stack(hand.finger_samples), axis=0)
    return per, float(depth[others].max(initial=-1.0))


def sample_grasps(hand: HandSampler, points: np.ndarray, normals: np.ndarray,
                  ks: tuple[int, ...], rng: np.random.Generator,
                  config: GraspConfig = GraspConfig(), max_per_pose: int = 3) -> list[Grasp]:
    """Grasps of K in `ks` contacts on the cloud (points, inward normals [N,3]) [m].

    Per palm pose: every finger starts from a random collision-free configuration (up to 8
    draws), the IK pulls all tips to the surface; a finger that then fails (off the
    surface, pad turned away, or inside the object) goes back to its start, so one bad
    finger does not spoil the others; a pose whose palm is inside the object is dropped.
    """
    robot = hand.robot
    tree = cKDTree(points)
    field = PotentialField(points, normals)
    cos_max = np.cos(np.deg2rad(config.max_pad_angle))
    out: list[Grasp] = []
    for _ in range(config.palm_poses):
        pos, quat = hand.palm_pose(points, rng)
        q0 = robot.with_base_pose(robot.random_configuration(rng), pos, quat)
        for _ in range(8):  # re-draw fingers that start inside the object
            depth, palm = _finger_depths(hand, q0, field, None, config)
            bad = depth > config.max_penetration
            if palm > config.max_penetration or not bad.any():
                break
            fresh = robot.random_configuration(rng)
            for f in np.flatnonzero(bad):
                q0[hand.finger_q[f]] = fresh[hand.finger_q[f]]
        if palm > config.max_penetration:
            continue
        q = finger_ik(hand, q0.copy(), tree, points, normals, field, config)
        tips = hand.tips(q)
        dist, idx = tree.query(tips)
        pads = hand.pad_normals(q)
        ok = (dist < config.contact_tol) & (np.einsum("ij,ij->i", pads, normals[idx]) > cos_max)
        depth, palm = _finger_depths(hand, q, field, points[idx[ok]], config)
        ok &= depth <= config.max_penetration
        for f in np.flatnonzero(~ok):      # failed fingers back to their (free) start
            q[hand.finger_q[f]] = q0[hand.finger_q[f]]
        if ok.sum() < min(ks) or len(set(idx[ok].tolist())) < ok.sum():
            continue
        tips = hand.tips(q)
        depth, palm = _finger_depths(hand, q, field, points[idx[ok]], config)
        if max(palm, depth.max()) > config.max_penetration or np.any(
                np.linalg.norm(tips[ok] - points[idx[ok]], axis=1) > config.contact_tol):
            continue  # coupled fingers (mimic) could not be reverted independently
        good = np.flatnonzero(ok)
        combos = [c for k in ks if k <= len(good) for c in itertools.combinations(good, k)]
        # Larger grasps first: poses with K = 3 successful fingers are rare, and pairs
        # would otherwise crowd their triples out of the per-pose quota.
        order = sorted(rng.permutation(len(combos)), key=lambda c: -len(combos[c]))
        for c in order[:max_per_pose]:
            fingers = np.asarray(combos[c])
            cidx = idx[fingers]
            forces = sample_forces(normals[cidx], config, rng)
            out.append(Grasp(q=q, contact_indices=cidx, fingers=fingers, tips=tips[fingers],
                             forces=forces, wrench=net_wrench(points[cidx], forces)))
    return out
