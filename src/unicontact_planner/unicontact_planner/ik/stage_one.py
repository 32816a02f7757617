"""IK stage one (paper §3.4): fingertip contact points to the target contact points.

Each iteration solves the bounded damped least-squares step
    min_dq ||J dq - e||^2 + w^2 ||J_o dq - e_o||^2 + lambda ||dq||^2
    s.t.   max(lower - q, -step) <= dq <= min(upper - q, step)
with J [3K,nv] the translational Jacobians of the K fingertip contact points, e the
(capped) position errors, and (J_o, e_o) the optional pad-orientation term that turns the
contact point's outward link normal towards the object's inward normal (weight w held for
`orientation_iterations`, then decaying to 0, so the reach converges exactly). The object is ignored here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import IKConfig
from .kinematics import BoxedLeastSquares, PointKinematics, TangentBounds


@dataclass(frozen=True)
class ContactTask:
    """K fingertip points to place. Link quantities in the link frame, targets in world.

    frame_ids [K] pinocchio frames of the assigned links; link_points [K,3] [m];
    link_normals [K,3] outward unit normals at those points; targets [K,3] [m];
    target_normals [K,3] inward object normals at the targets.
    """

    frame_ids: np.ndarray
    link_points: np.ndarray
    link_normals: np.ndarray
    targets: np.ndarray
    target_normals: np.ndarray


@dataclass(frozen=True)
class StageOneResult:
    q: np.ndarray
    reach_error: np.ndarray  # [K] [m]
    iterations: int
    reached: bool


def contact_errors(kin: PointKinematics, task: ContactTask) -> np.ndarray:
    """[K,3] target - current fingertip point, after kin.update(q)."""
    return task.targets - kin.positions(task.frame_ids, task.link_points)


def _capped(e: np.ndarray, cap: float) -> np.ndarray:
    norms = np.linalg.norm(e, axis=1, keepdims=True)
    return e * np.minimum(1.0, cap / np.maximum(norms, 1e-12))


def stage_one(robot, kin: PointKinematics, solver: BoxedLeastSquares, bounds: TangentBounds,
              task: ContactTask, q0: np.ndarray, config: IKConfig,
              respect_limits: bool = True, orientation: bool = True,
              max_iterations: int | None = None, avoid=None) -> StageOneResult:
    """Run stage one from q0; `respect_limits=False` drops the joint limits (diagnosis).
    avoid: (PotentialField, SampleSet) to keep the other link samples out of the object
    while reaching (soft rows, weight config.avoidance_weight, decaying like the pad term)."""
    q = q0.copy()
    weight = config.orientation_weight if orientation else 0.0
    avoid_weight = config.avoidance_weight if avoid is not None else 0.0
    touching = avoid_weight > 0   # some link sample inside at the last check
    iterations = max_iterations or config.stage_one_max_iterations
    best_q, best_err = q.copy(), np.inf
    stall = 0
    err = np.full(len(task.targets), np.inf)
    it = 0
    aligned = weight == 0.0
    for it in range(1, iterations + 1):
        kin.update(q)
        e = contact_errors(kin, task)
        err = np.linalg.norm(e, axis=1)
        worst = float(err.max())
        if worst < best_err - 1e-6:
            best_q, best_err, stall = q.copy(), worst, 0
        else:
            stall += 1
        avoiding = touching and avoid_weight >= 1e-3
        if (worst < config.stage_one_tolerance and (weight < 1e-5 or it > 1 and aligned)
                and not avoiding):
            break
        if stall >= 12 and weight < 1e-5 and not avoiding:
            break
        J = kin.jacobians(task.frame_ids, task.link_points).reshape(-1, kin.model.nv)
        rhs = _capped(e, config.max_reach_step).ravel()
        if weight > 1e-5:
            d, Jd = kin.direction_jacobians(task.frame_ids, task.link_normals)
            aligned = bool(np.min(np.einsum("ij,ij->i", d, task.target_normals)) > 0.99)
            J = np.vstack([J, weight * Jd.reshape(-1, kin.model.nv)])
            rhs = np.concatenate([rhs, weight * (task.target_normals - d).ravel()])
            if it >= config.orientation_iterations or aligned:
                weight *= config.orientation_decay
        if avoid_weight >= 1e-3:
            rows, values = _avoidance_rows(kin, avoid[0], avoid[1], config)
            touching = len(values) > 0
            if touching:
                J = np.vstack([J, avoid_weight * rows])
                rhs = np.concatenate([rhs, avoid_weight * values])
            if it >= config.avoidance_iterations:
                avoid_weight *= config.orientation_decay
        lb, ub = bounds.box(q, respect_limits)
        dq = solver.solve(J, rhs, config.damping, lb, ub)
        q = robot.integrate(q, dq)
        if respect_limits:
            q = robot.clamp(q)
    else:
        kin.update(q)
        err = np.linalg.norm(contact_errors(kin, task), axis=1)
        if float(err.max()) < best_err:
            best_q, best_err = q.copy(), float(err.max())
    kin.update(best_q)
    err = np.linalg.norm(contact_errors(kin, task), axis=1)
    return StageOneResult(q=best_q, reach_error=err, iterations=it,
                          reached=bool(err.max() < config.reach_tolerance))


def _avoidance_rows(kin: PointKinematics, field, samples, config: IKConfig):
    """Rows n_l^T J_l [A,nv] and targets -(P_l + clearance + overshoot) [A] [m] of the
    link samples inside the object or closer than the clearance."""
    values = field.evaluate(kin.positions(samples.frame_ids, samples.points))
    excess = values.potential + samples.clearance
    active = np.flatnonzero(excess > 0.0)
    if len(active) == 0:
        return np.zeros((0, kin.model.nv)), np.zeros(0)
    J_l = kin.jacobians(samples.frame_ids[active], samples.points[active])
    rows = np.einsum("li,lij->lj", values.normals[active], J_l)
    return rows, -(excess[active] + config.overshoot)


def realign_contact_points(kin: PointKinematics, task: ContactTask, q: np.ndarray,
                           surfaces: list, min_gain: float = 0.003,
                           flat_tolerance: float = 1.0 - np.cos(np.radians(3.0)),
                           min_support_gain: float = 5e-4) -> ContactTask | None:
    """Task with each contact point moved to the point of its link that touches the object
    first at q: among the link's surface samples whose outward normal matches the inward
    contact normal best (within `flat_tolerance` in cosine: the samples of a flat pad tie),
    the one furthest along that normal (a pad tilted against the surface touches with its
    edge, not its centre). None when no point gains more than `min_gain` in cosine or
    `min_support_gain` [m] in depth along the normal."""
    kin.update(q)
    rotations = kin.rotations(task.frame_ids)
    points, normals = task.link_points.copy(), task.link_normals.copy()
    changed = False
    for i, surface in enumerate(surfaces):
        n_target = task.target_normals[i]
        score = (surface.normals @ rotations[i].T) @ n_target          # [M]
        support = (surface.points @ rotations[i].T) @ n_target          # [M] [m]
        current_score = float((rotations[i] @ task.link_normals[i]) @ n_target)
        current_support = float((rotations[i] @ task.link_points[i]) @ n_target)
        flat = np.flatnonzero(score >= score.max() - flat_tolerance)
        best = int(flat[np.argmax(support[flat])])
        if (score[best] > current_score + min_gain
                or (score[best] >= current_score - flat_tolerance
                    and support[best] > current_support + min_support_gain)):
            points[i], normals[i] = surface.points[best], surface.normals[best]
            changed = True
    if not changed:
        return None
    return ContactTask(frame_ids=task.frame_ids, link_points=points, link_normals=normals,
                       targets=task.targets, target_normals=task.target_normals)


def blocked_by_limits(robot, kin: PointKinematics, solver: BoxedLeastSquares,
                      bounds: TangentBounds, task: ContactTask, q: np.ndarray,
                      config: IKConfig) -> bool:
    """True when the targets become reachable from q once the joint limits are dropped."""
    if len(bounds.limited_v) == 0:
        return False
    free = stage_one(robot, kin, solver, bounds, task, q, config, respect_limits=False,
                     orientation=False)
    return free.reached
