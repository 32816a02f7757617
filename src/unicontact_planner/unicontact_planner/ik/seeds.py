"""Seeds and finger-to-contact assignments for the IK (paper §3.4 search around stage one).

A candidate is (assignment, seed configuration). The assignment maps contact i to one of the
robot's contact frames (injective). Few assignments (K! C(F,K) <= max_permutations) are all
enumerated; many are reduced to the Hungarian optimum of a distance-after-seed cost.

Floating hands: first the rigid (weighted Kabsch) fit of the seed's fingertip points and pad
normals onto the contacts and their inward normals, one per assignment; then, as fallbacks,
palm poses facing the contacts: the palm outside the object, behind the contacts along the
approach direction u (the mean inward normal when it is well defined, else the direction to
the object centroid / the normal of the contacts' plane), the fingers pointing along u (the
fit maps the palm origin onto c - h u; c: contact centroid, h: palm-to-fingertip distance);
for K <= 2 rolls about the contact normal / the chord (the fit leaves them free).
Fixed-base arms: the given state, the named poses of movo_facts.md §1.6 (homed, tuck, stow),
the mid configuration and a few random ones.
Candidates are ordered by the Kabsch misfit (+ a pad-orientation term), best first.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from .kinematics import PointKinematics
from ..robots.surfaces import unit_or_none

# movo_facts.md §1.6, right arm order (pan, lift, arm_half, elbow, ws1, ws2, w3) [rad];
# the left arm uses the sign-flipped values.
ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "arm_half_joint", "elbow_joint",
              "wrist_spherical_1_joint", "wrist_spherical_2_joint", "wrist_3_joint")
NAMED_ARM_POSES: dict[str, tuple[float, ...]] = {
    "homed": (-1.5, -0.2, -0.15, -2.0, 2.0, -1.2354, -1.1),
    "tuck": (-1.6, -1.5, 0.4, -2.7, 0.0, 0.5, -1.7),
    "stow": (-2.6, 2.0, 0.0, 2.0, 0.0, 0.0, 1.0),
}
ORIENTATION_COST = 0.05  # [m] of misfit per unit of (1 - cos) pad misalignment
PAD_SCALE = 0.05         # [m]: weight of the pad normals in the rigid fit
APPROACH_PENALTY = 0.02  # [m] added to approach-family seeds so rigid fits rank first
# Floating hands: the best fits by misfit (RERANK_POINTS / samples of them, at least 8)
# are re-scored with the depth of the placed hand inside the object: PENETRATION_WEIGHT m
# of misfit per m of depth (a hand 4 mm deep costs as much as 1 cm of misfit).
PENETRATION_WEIGHT = 2.5
RERANK_POINTS = 12000   # placed-hand samples looked up per IK call (fits x samples)


@dataclass(frozen=True)
class Candidate:
    cost: float
    assignment: tuple[int, ...]   # contact i -> index into robot.contact_frames
    q: np.ndarray


def all_assignments(num_contacts: int, num_frames: int) -> list[tuple[int, ...]]:
    return list(itertools.permutations(range(num_frames), num_contacts))


def assignment_count(num_contacts: int, num_frames: int) -> int:
    return math.perm(num_frames, num_contacts)


def hungarian_assignment(cost: np.ndarray) -> tuple[int, ...]:
    """Min-cost injective map contact i -> frame j for a cost matrix [K,F]."""
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(cost.shape[0], dtype=int)
    out[rows] = cols
    return tuple(int(c) for c in out)


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray,
           src_dirs: np.ndarray | None = None, dst_dirs: np.ndarray | None = None,
           dir_scale: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """R, t minimising sum w ||R src + t - dst||^2 + dir_scale^2 sum ||R a - b||^2 / K.

    Points src/dst [M,3] with weights [M]; optional unit directions src_dirs/dst_dirs [K,3]
    (pad normals onto inward contact normals) weighted by the length dir_scale [m].
    Returns R, t and the rms residual (positions and scaled directions) [m]."""
    w = weights / weights.sum()
    cs, cd = w @ src, w @ dst
    H = (src - cs).T @ ((dst - cd) * w[:, None])
    if src_dirs is not None and dir_scale > 0:
        H = H + dir_scale ** 2 / len(src_dirs) * src_dirs.T @ dst_dirs
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    t = cd - R @ cs
    res2 = float(w @ np.sum((src @ R.T + t - dst) ** 2, axis=1))
    if src_dirs is not None and dir_scale > 0:
        res2 += dir_scale ** 2 * float(np.mean(np.sum((src_dirs @ R.T - dst_dirs) ** 2, 1)))
    return R, t, float(np.sqrt(res2))


def kabsch_batch(src: np.ndarray, dst: np.ndarray, src_dirs: np.ndarray | None = None,
                 dst_dirs: np.ndarray | None = None, dir_scale: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`kabsch` with unit weights for A point sets at once: src [A, K, 3] onto one dst
    [K, 3] (directions src_dirs [A, K, 3] onto dst_dirs [K, 3]). Returns R [A, 3, 3],
    t [A, 3] and the rms residuals [A] [m]."""
    K = src.shape[1]
    cs, cd = src.mean(axis=1), dst.mean(axis=0)
    H = np.einsum("aki,kj->aij", src - cs[:, None], dst - cd) / K
    if src_dirs is not None and dir_scale > 0:
        H = H + dir_scale ** 2 / K * np.einsum("aki,kj->aij", src_dirs, dst_dirs)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    sign = np.sign(np.linalg.det(V @ np.swapaxes(U, 1, 2)))
    sign[sign == 0] = 1.0
    D = np.tile(np.eye(3), (len(src), 1, 1))
    D[:, 2, 2] = sign
    R = V @ D @ np.swapaxes(U, 1, 2)
    t = cd - np.einsum("aij,aj->ai", R, cs)
    moved = np.einsum("aij,akj->aki", R, src) + t[:, None]
    res2 = np.mean(np.sum((moved - dst) ** 2, axis=2), axis=1)
    if src_dirs is not None and dir_scale > 0:
        turned = np.einsum("aij,akj->aki", R, src_dirs)
        res2 = res2 + dir_scale ** 2 * np.mean(np.sum((turned - dst_dirs) ** 2, axis=2), axis=1)
    return R, t, np.sqrt(res2)


def approach_directions(contacts: np.ndarray, normals: np.ndarray,
                        object_centroid: np.ndarray) -> list[np.ndarray]:
    """Directions u (the fingers point along u, the palm sits at -u) worth seeding."""
    c = contacts.mean(axis=0)
    out: list[np.ndarray] = []
    mean_n = normals.mean(axis=0)
    if np.linalg.norm(mean_n) > 0.2:
        out.append(unit_or_none(mean_n))
    to_centre = unit_or_none(object_centroid - c)
    spread = float(np.linalg.norm(contacts - c, axis=1).max()) if len(contacts) > 1 else 0.0
    if to_centre is not None and np.linalg.norm(object_centroid - c) > 0.2 * spread:
        out.append(to_centre)
    if len(contacts) >= 2:
        _, _, Vt = np.linalg.svd(contacts - c)
        # normal of the contacts' plane (K >= 3) or directions across the segment (K = 2)
        axes = [Vt[2]] if len(contacts) >= 3 else [Vt[1], Vt[2]]
        for a in axes:
            ref = mean_n if np.linalg.norm(mean_n) > 1e-6 else (object_centroid - c)
            out.append(a if a @ ref >= 0 else -a)
            if len(contacts) == 2:
                out.append(-out[-1])
    if not out:
        out = [np.array(v, dtype=float) for v in ((0, 0, -1), (1, 0, 0), (0, 1, 0))]
    unique: list[np.ndarray] = []
    for u in out:
        if all(float(u @ v) < 0.97 for v in unique):
            unique.append(u)
    return unique


def _tips(kin: PointKinematics, q: np.ndarray, tip_frames, tip_points, tip_normals):
    kin.update(q)
    return (kin.positions(tip_frames, tip_points),
            np.einsum("lij,lj->li", kin.rotations(tip_frames), tip_normals))


def _assignments(num_contacts: int, num_frames: int, max_permutations: int,
                 cost_matrix: np.ndarray) -> list[tuple[int, ...]]:
    if assignment_count(num_contacts, num_frames) <= max_permutations:
        return all_assignments(num_contacts, num_frames)
    return [hungarian_assignment(cost_matrix)]


def floating_candidates(robot, kin: PointKinematics, joint_seeds: list[np.ndarray],
                        tip_frames, tip_points, tip_normals, contacts: np.ndarray,
                        normals: np.ndarray, object_centroid: np.ndarray,
                        max_permutations: int, roll_angles: int, limit: int,
                        pad_scale: float = PAD_SCALE, field=None,
                        body_samples=None) -> list[Candidate]:
    """Palm poses for the assignments (module docstring), the best `limit` first.

    Two families: (a) the rigid fit of the seed's fingertip points and pad normals onto the
    contacts and their inward normals, for every assignment; (b) the approach fit, palm
    behind the contacts along the approach direction u, for the two best assignments of (a)
    (its cost carries APPROACH_PENALTY, so it ranks as a fallback). With a PotentialField
    `field` and `body_samples` (frame_ids, points: robot samples), the best fits
    also pay PENETRATION_WEIGHT x the depth of the placed hand inside the object.
    """
    K, F = len(contacts), len(tip_frames)
    c = contacts.mean(axis=0)
    fits: list[tuple[float, tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]] = []
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    rank = field is not None and body_samples is not None
    bodies = {}   # id(seed) -> its body samples with the base at identity [L,3]
    for q_joints in joint_seeds:
        q0 = robot.with_base_pose(q_joints, np.zeros(3), identity)
        tips0, pads0 = _tips(kin, q0, tip_frames, tip_points, tip_normals)
        if rank:
            bodies[id(q_joints)] = kin.positions(*body_samples)
        palm0 = np.zeros(3)  # root link origin (base at identity)
        reach = float(np.linalg.norm(tips0.mean(axis=0) - palm0))
        cost = np.linalg.norm(contacts[:, None, :] - tips0[None, :, :], axis=2)
        cost = cost + pad_scale * (1.0 - normals @ pads0.T)
        sigmas = _assignments(K, F, max_permutations, cost)
        sel = np.array(sigmas, dtype=int)                                   # [A, K]
        Rs, ts, residuals = kabsch_batch(tips0[sel], contacts, pads0[sel], normals, pad_scale)
        rigid = [(float(res), sigma, R, t, q_joints)
                 for res, sigma, R, t in zip(residuals, sigmas, Rs, ts)]
        rigid.sort(key=lambda f: f[0])
        fits += rigid
        for _, sigma, _, _, _ in rigid[:2]:
            sel = list(sigma)
            for u in approach_directions(contacts, normals, object_centroid):
                src = np.vstack([tips0[sel], palm0])
                dst = np.vstack([contacts, c - reach * u])
                weights = np.concatenate([np.ones(K), [max(1.0, 0.5 * K)]])
                R, t, res = kabsch(src, dst, weights, pads0[sel], normals, pad_scale)
                fits.append((res + APPROACH_PENALTY, sigma, R, t, q_joints))
    if K <= 2:  # the fit leaves (nearly) free the roll about the normal / the chord
        fits += rolled(fits, contacts, normals, roll_angles)
    fits.sort(key=lambda f: f[0])
    if rank:
        reranked = max(8, RERANK_POINTS // max(len(body_samples[0]), 1))
        head = [(res + PENETRATION_WEIGHT * field.penetration(bodies[id(qj)] @ R.T + t),
                 sigma, R, t, qj) for res, sigma, R, t, qj in fits[:reranked]]
        fits = sorted(head, key=lambda f: f[0]) + fits[reranked:]
    chosen = fits[:limit]
    if not chosen:
        return []
    quats = Rotation.from_matrix(np.stack([f[2] for f in chosen])).as_quat()
    return [Candidate(res, tuple(sigma), robot.with_base_pose(qj, t, quat))
            for (res, sigma, R, t, qj), quat in zip(chosen, quats)]


def roll_axis(contacts: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pivot [3], unit axis [3]) of the roll a K <= 2 rigid fit leaves (nearly) free: the
    contact normal through a single contact, the chord through two."""
    if len(contacts) == 1:
        return contacts[0], normals[0]
    chord = contacts[1] - contacts[0]
    return contacts.mean(axis=0), chord / max(float(np.linalg.norm(chord)), 1e-12)


def rolled(fits: list, contacts: np.ndarray, normals: np.ndarray, roll_angles: int) -> list:
    """Copies of the fits (res, sigma, R, t, q) turned about the roll_axis by the other
    `roll_angles - 1` equally spaced angles (cost + 1e-6 so the unrolled fit ranks first)."""
    pivot, axis = roll_axis(contacts, normals)
    out = []
    for res, sigma, R, t, qj in fits:
        for angle in np.linspace(0, 2 * np.pi, roll_angles, endpoint=False)[1:]:
            turn = Rotation.from_rotvec(angle * axis).as_matrix()
            out.append((res + 1e-6, sigma, turn @ R, turn @ (t - pivot) + pivot, qj))
    return out


def named_poses(robot) -> list[np.ndarray]:
    """The movo_facts.md §1.6 arm poses that apply to this robot's joints (may be empty)."""
    names = set(robot.joint_names)
    out = []
    for values in NAMED_ARM_POSES.values():
        pose: dict[str, float] = {}
        for side, sign in (("right_", 1.0), ("left_", -1.0)):
            for joint, value in zip(ARM_JOINTS, values):
                if side + joint in names:
                    pose[side + joint] = sign * value
        if pose:
            base = robot.joint_positions(robot.mid_configuration())
            base.update(pose)
            out.append(robot.clamp(robot.configuration_from(base)))
    return out


def fixed_candidates(robot, kin: PointKinematics, seeds: list[np.ndarray], tip_frames,
                     tip_points, tip_normals, contacts: np.ndarray, normals: np.ndarray,
                     max_permutations: int) -> list[Candidate]:
    """Candidates in a diagonal order: assignment rank (by shape misfit) + seed rank."""
    K, F = len(contacts), len(tip_frames)
    scored: dict[tuple[int, ...], float] = {}
    per_seed = []
    for q in seeds:
        tips, tip_n = _tips(kin, q, tip_frames, tip_points, tip_normals)
        cost = np.linalg.norm(contacts[:, None, :] - tips[None, :, :], axis=2)
        for sigma in _assignments(K, F, max_permutations, cost):
            if K >= 2:
                _, _, shape = kabsch(tips[list(sigma)], contacts, np.ones(K))
            else:
                shape = 0.0
            misalign = 1.0 - np.einsum("ij,ij->i", tip_n[list(sigma)], normals)
            c = shape + ORIENTATION_COST * float(misalign.mean())
            scored[sigma] = min(scored.get(sigma, np.inf), c)
        per_seed.append(q)
    ranked = sorted(scored, key=scored.get)
    out = [Candidate(float(a_rank + s_rank), sigma, q)
           for a_rank, sigma in enumerate(ranked) for s_rank, q in enumerate(per_seed)]
    out.sort(key=lambda cand: cand.cost)
    return out
