"""Seed rows of the batched contact IK (ik/batch.py): assignments and starting configurations.

Floating hands: the ranked palm fits of ik_seeds.floating_candidates (rigid fits of the best
matching hand templates and of the mid configuration onto the contacts for every
assignment, approach fits, rolls about the free axis of K <= 2 fits, the best re-ranked by
the placed hand's depth in the object), then, to fill the batch, copies of the best fits
turned by seeded random rotations about the contact centroid and with seeded random joint
values blended in: a fit that starts inside the object or against a joint limit has
neighbours that do not.

Fixed-base arms: the given state, the named poses (movo_facts.md §1.6), the mid
configuration and seeded random configurations, each with one assignment: the assignments
ranked by the shape misfit of the seed's fingertips (ik_seeds.fixed_candidates), cycled
over the rows so every plausible one is tried from many starts.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .batch import Seeds
from ..proposals.hand_templates import best_templates
from .kinematics import PointKinematics
from .seeds import floating_candidates, named_poses

TEMPLATE_SEEDS = 3        # best-matching hand templates whose fits seed the batch
PERTURB_ANGLE = 0.35      # [rad] rms of the random turn of filled-in rows
PERTURB_JOINTS = 0.3      # fraction of a random configuration blended into their joints


def _tip_arrays(robot):
    surfaces = [robot.contact_surfaces[f] for f in robot.contact_frames]
    return (np.array([s.frame_id for s in surfaces]),
            np.array([s.points[s.tip_index] for s in surfaces]),
            np.array([s.normals[s.tip_index] for s in surfaces]))


def floating_seeds(robot, templates, contacts: np.ndarray, normals: np.ndarray, field,
                   count: int, rng: np.random.Generator, body_samples=None,
                   extra: list[np.ndarray] = ()) -> Seeds:
    """`count` rows for a floating hand (module doc). extra: configurations [nq] whose
    joint values also seed fits (e.g. the previous round's best)."""
    kin = PointKinematics(robot.model)
    tip_frames, tip_points, tip_normals = _tip_arrays(robot)
    joint_seeds = [robot.clamp(np.asarray(q, dtype=float)) for q in extra]
    if templates is not None:
        joint_seeds += best_templates(templates, contacts, normals, limit=TEMPLATE_SEEDS)
    joint_seeds.append(robot.mid_configuration())
    cands = floating_candidates(robot, kin, joint_seeds, tip_frames, tip_points, tip_normals,
                                contacts, normals, field.points.mean(axis=0), 24, 8,
                                count, field=field if body_samples is not None else None,
                                body_samples=body_samples)
    qs = [c.q for c in cands]
    assignments = [c.assignment for c in cands]
    if not qs:
        return Seeds(np.zeros((0, robot.model.nq)), [])
    centre = contacts.mean(axis=0)
    base = len(qs)
    i = 0
    while len(qs) < count:
        q = qs[i % base].copy()
        turn = Rotation.from_rotvec(rng.normal(scale=PERTURB_ANGLE, size=3))
        R = turn * Rotation.from_quat(q[3:7])
        q[:3] = turn.apply(q[:3] - centre) + centre
        q[3:7] = R.as_quat()
        blend = robot.random_configuration(rng)
        q[7:] = (1 - PERTURB_JOINTS) * q[7:] + PERTURB_JOINTS * blend[7:]
        qs.append(robot.clamp(q))
        assignments.append(assignments[i % base])
        i += 1
    return Seeds(np.stack(qs[:count]), assignments[:count])


def hand_root_joint(robot) -> int:
    """The deepest pinocchio joint on the path to every contact frame (the hand's root)."""
    model = robot.model
    paths = []
    for name in robot.contact_frames:
        joint = int(model.frames[robot.contact_surfaces[name].frame_id].parentJoint)
        path = []
        while joint > 0:
            path.append(joint)
            joint = int(model.parents[joint])
        paths.append(path[::-1])
    common = 0
    for level in zip(*paths):
        if len(set(level)) != 1:
            break
        common = level[0]
    return int(common)


def fixed_seeds(robot, contacts: np.ndarray, normals: np.ndarray, count: int,
                rng: np.random.Generator, seed_q: np.ndarray | None = None,
                extra: list[np.ndarray] = ()) -> Seeds:
    """`count` rows for a fixed-base arm (module doc): arm starts paired with hand poses
    that fit the contacts; the batch moves the hand there first (Seeds.pose_targets)."""
    import pinocchio as pin

    kin = PointKinematics(robot.model)
    tip_frames, tip_points, tip_normals = _tip_arrays(robot)
    starts = [robot.clamp(np.asarray(q, dtype=float)) for q in extra]
    if seed_q is not None:
        starts.append(robot.clamp(np.asarray(seed_q, dtype=float)))
    starts += named_poses(robot) + [robot.mid_configuration()]
    while len(starts) < count:
        starts.append(robot.random_configuration(rng))
    starts = starts[:count]
    hand = hand_root_joint(robot)
    # fingertips and pads in the hand root's frame, fingers as in the mid configuration
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.mid_configuration())
    root = data.oMi[hand]
    kin.update(robot.mid_configuration())
    tips = (kin.positions(tip_frames, tip_points) - root.translation) @ root.rotation
    pads = np.einsum("lij,lj->li", kin.rotations(tip_frames), tip_normals) @ root.rotation
    fits = hand_pose_fits(tips, pads, contacts, normals, robot)
    if not fits:
        return Seeds(np.stack(starts), [tuple(range(len(contacts)))] * len(starts))
    local = np.array([[0.0, 0.0, 0.0], [POSE_ARM, 0.0, 0.0], [0.0, POSE_ARM, 0.0]])
    assignments, targets = [], []
    for i in range(len(starts)):
        _, sigma, R, t = fits[i % len(fits)]
        assignments.append(sigma)
        targets.append(local @ R.T + t)
    return Seeds(np.stack(starts), assignments, pose_joint=hand, pose_points=local,
                 pose_targets=np.stack(targets))


POSE_ARM = 0.05    # [m] the hand-pose points: the root origin and 5 cm along its x and y
MAX_POSE_FITS = 16


def hand_pose_fits(tips: np.ndarray, pads: np.ndarray, contacts: np.ndarray,
                   normals: np.ndarray, robot) -> list[tuple]:
    """[(misfit [m], assignment, R [3, 3], t [3])] of the hand root poses that put the
    fingertip points `tips` [F, 3] (root frame) with pad normals `pads` [F, 3] onto the
    contacts, every assignment, rolled about the free axis when K <= 2; best first."""
    from .seeds import PAD_SCALE, _assignments, kabsch, rolled

    K, F = len(contacts), len(tips)
    cost = np.linalg.norm(contacts[:, None] - tips[None], axis=2)
    fits = []
    for sigma in _assignments(K, F, 24, cost):
        sel = list(sigma)
        R, t, res = kabsch(tips[sel], contacts, np.ones(K), pads[sel], normals, PAD_SCALE)
        fits.append((res, sigma, R, t, None))
    if K <= 2:
        fits += rolled(fits, contacts, normals, 8)
    fits.sort(key=lambda f: f[0])
    return [(res, sigma, R, t) for res, sigma, R, t, _ in fits[:MAX_POSE_FITS]]
