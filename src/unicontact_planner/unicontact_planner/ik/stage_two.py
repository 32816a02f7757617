"""IK stage two (paper §3.4): fingertips locked, the rest pushed out of the object.

Potential of a link sample l: P(l) = n . (l - p) (ik/potential_field.py). The truncated loss is
taken over the samples that are inside or within `clearance + activation_band` of the
surface, L_p = sum P(l). The fingertip points are held like ball joints: the update lives in
the null space of the fingertip Jacobian J_t [3K,nv], N = I - J_t^+ J_t, plus the min-norm
correction J_t^+ e_t of any fingertip drift e_t:
    gradient (paper):  dq = J_t^+ e_t - alpha N grad L_p,   grad L_p = sum_l J_l^T n_l
    gauss_newton:      dq = J_t^+ e_t + N z,  z = argmin ||A N z + r||^2 + mu ||z||^2
with A rows n_l^T J_l and r_l = P(l) + clearance + overshoot over the active samples that
violate (r_l > 0) and those the step would push past -(clearance + overshoot) (a few
active-set passes of the inequality A dq <= -r: samples already clear are not pulled in). A joint that would leave its limits is set onto
the limit and the others re-solved with its motion moved to the right-hand sides. Stops when every counted sample has
P <= -clearance (contact-link samples: <= -contact_link_clearance) and the fingertips are
within the reach tolerance. Each step is backtracked (halved) until the merit
sum max(0, P + clearance)^2 + ||e_t||^2 decreases; no decrease ends the stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import IKConfig
from .kinematics import PointKinematics, TangentBounds
from .stage_one import ContactTask, contact_errors
from .potential_field import PotentialField


@dataclass(frozen=True)
class SampleSet:
    """Link samples counted by stage two: frames [L], local points [L,3], required
    clearance [L] [m] (the sample must end at P <= -clearance)."""

    frame_ids: np.ndarray
    points: np.ndarray
    clearance: np.ndarray


@dataclass(frozen=True)
class StageTwoResult:
    q: np.ndarray
    iterations: int
    clear: bool                 # every counted sample outside by its clearance, or at
    #                             least no deeper than config.penetration_tolerance
    max_penetration: float      # max(0, max P) over counted samples [m]
    max_violation: float        # max(P + clearance) [m] (<= 0 when clear)
    reach_error: np.ndarray     # [K] [m]


def counted_samples(link_samples, task: ContactTask, config: IKConfig) -> SampleSet:
    """Samples counted by stage two and in max_penetration.

    Excluded: samples of an assigned contact link closer than contact_exclusion_radius (in
    the link frame) to that link's contact point. Other samples of assigned contact links
    need contact_link_clearance, all the remaining samples need `clearance`.
    """
    frames = np.asarray(link_samples.frame_ids)
    points = np.asarray(link_samples.points, dtype=float)
    keep = np.ones(len(frames), dtype=bool)
    clearance = np.full(len(frames), config.clearance)
    for frame_id, point in zip(task.frame_ids, task.link_points):
        on_link = frames == frame_id
        near = on_link & (np.linalg.norm(points - point, axis=1) < config.contact_exclusion_radius)
        keep &= ~near
        clearance[on_link] = config.contact_link_clearance
    return SampleSet(frame_ids=frames[keep], points=points[keep], clearance=clearance[keep])


def thinned(samples: SampleSet, stride: int) -> SampleSet:
    """Every `stride`-th sample (a cheaper, coarser set for the reaching stage)."""
    if stride <= 1:
        return samples
    return SampleSet(frame_ids=samples.frame_ids[::stride], points=samples.points[::stride],
                     clearance=samples.clearance[::stride])


def _freeze_limited(dq: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    return (dq < lb - 1e-12) | (dq > ub + 1e-12)


def _null_space_step(J_t: np.ndarray, e_t: np.ndarray, A: np.ndarray, r: np.ndarray,
                     config: IKConfig) -> np.ndarray:
    """One locked-fingertip step on the columns given (see module docstring)."""
    nv = J_t.shape[1]
    J_pinv = np.linalg.pinv(J_t, rcond=config.null_space_rcond)
    N = np.eye(nv) - J_pinv @ J_t
    correction = J_pinv @ e_t
    if len(r) == 0:
        return correction
    if config.stage_two_step == "gradient":
        grad = A.T @ np.ones(len(r))            # grad L_p = sum_l J_l^T n_l
        d = -N @ grad
        rate = A @ d                            # predicted change of each active P
        if rate.min() >= -1e-12:
            return correction
        alpha = config.gradient_rate * float(r.max()) / float(-rate.min())
        return correction + alpha * d
    # One-sided: rows of samples that violate (r > 0) are brought to their target; rows
    # that are fine (r <= 0: P may still rise by -r) join only when the step would push
    # them past it (an active-set pass of the inequality A dq <= -r).
    AN = A @ N
    base = A @ correction
    rows = r + base > 0
    z = np.zeros(nv)
    for _ in range(3):
        if not rows.any():
            break
        An, rn = AN[rows], r[rows] + base[rows]
        H = An.T @ An
        H[np.diag_indices_from(H)] += config.field_damping
        z = np.linalg.solve(H, -An.T @ rn)
        grown = rows | (AN @ z + r + base > 1e-9)
        if np.array_equal(grown, rows):
            break
        rows = grown
    return correction + N @ z


def _merit(kin: PointKinematics, field: PotentialField, task: ContactTask,
           samples: SampleSet, q: np.ndarray, jacobians: bool, robot=None,
           config: IKConfig | None = None):
    """(merit, field values, excess, fingertip errors, self contacts) at q; merit = sum
    max(0, excess)^2 + ||e_t||^2 [m^2] (the truncated squared potential plus the fingertip
    lock), plus the squared excess overlaps of robot bodies when `robot` is given."""
    kin.update(q, jacobians=jacobians)
    values = field.evaluate(kin.positions(samples.frame_ids, samples.points))
    excess = values.potential + samples.clearance
    e_t = contact_errors(kin, task)
    merit = float(np.sum(np.maximum(excess, 0.0) ** 2) + np.sum(e_t ** 2))
    contacts = None
    if robot is not None:
        contacts = robot.self_contacts(q, overlap=config.self_collision_target)
        merit += float(np.sum((contacts.distances + config.self_collision_target) ** 2))
    return merit, values, excess, e_t, contacts


def _self_rows(kin: PointKinematics, contacts, config: IKConfig, nv: int):
    """Rows A [C,nv] and r [C] of A dq <= -r that separate overlapping bodies to
    config.self_collision_target: the distance d = n.(p_b - p_a) moves by n.(J_b - J_a) dq."""
    if contacts is None or len(contacts.distances) == 0:
        return np.zeros((0, nv)), np.zeros(0)
    J_a = kin.jacobians(contacts.frames_a, contacts.points_a)
    J_b = kin.jacobians(contacts.frames_b, contacts.points_b)
    A = -np.einsum("ci,cij->cj", contacts.normals, J_b - J_a)
    return A, -(contacts.distances + config.self_collision_target)


def stage_two(robot, kin: PointKinematics, bounds: TangentBounds, field: PotentialField,
              task: ContactTask, samples: SampleSet, q0: np.ndarray,
              config: IKConfig) -> StageTwoResult:
    """Run stage two from the stage-one configuration q0 (backtracking on the merit)."""
    q = q0.copy()
    nv = kin.model.nv
    separating = robot if config.self_collision_rows and config.check_self_collision else None
    merit, values, excess, e_t, contacts = _merit(kin, field, task, samples, q, True,
                                                  separating, config)
    it = 0
    for it in range(1, config.stage_two_max_iterations + 1):
        violation = float(excess.max()) if len(excess) else -np.inf
        drift = float(np.linalg.norm(e_t, axis=1).max())
        overlapping = contacts is not None and len(contacts.distances) > 0
        if violation <= 0.0 and drift < config.stage_one_tolerance and not overlapping:
            it -= 1
            break
        active = np.flatnonzero(excess > -config.activation_band)
        J_t = kin.jacobians(task.frame_ids, task.link_points).reshape(-1, nv)
        if len(active):
            J_l = kin.jacobians(samples.frame_ids[active], samples.points[active])
            A = np.einsum("li,lij->lj", values.normals[active], J_l)
            r = excess[active] + config.overshoot
        else:
            A, r = np.zeros((0, nv)), np.zeros(0)
        if overlapping:
            A_s, r_s = _self_rows(kin, contacts, config, nv)
            A, r = np.vstack([A, A_s]), np.concatenate([r, r_s])
        lb, ub = bounds.box(q, with_step=False)
        # saturation in the null space: a joint that would cross its limit is set onto
        # the limit, its motion moved to the right-hand sides, the rest solved again
        free = np.ones(nv, dtype=bool)
        fixed = np.zeros(nv)
        dq = np.zeros(nv)
        for _ in range(4):
            dq = fixed.copy()
            dq[free] += _null_space_step(J_t[:, free], e_t.ravel() - J_t @ fixed,
                                         A[:, free], r + A @ fixed, config)
            over = _freeze_limited(dq, lb, ub) & free
            if not over.any():
                break
            fixed[over] = np.clip(dq[over], lb[over], ub[over])
            free &= ~over
        # uniform scaling keeps the direction (and J_t dq = e_t up to the scale)
        scale = min(1.0, float(np.min(bounds.step / np.maximum(np.abs(dq), 1e-12))))
        step = np.clip(scale * dq, lb, ub)
        accepted = False
        for _ in range(config.stage_two_backtracks + 1):
            q_try = robot.clamp(robot.integrate(q, step))
            trial = _merit(kin, field, task, samples, q_try, False, separating, config)
            if trial[0] < merit:
                q, accepted = q_try, True
                merit, values, excess, e_t, contacts = trial
                break
            step = 0.5 * step
        if not accepted:
            break
        kin.update(q)  # Jacobians for the next step
    kin.update(q)
    reach = np.linalg.norm(contact_errors(kin, task), axis=1)
    violation = float(excess.max()) if len(excess) else -np.inf
    pen = max(0.0, float(values.potential.max())) if len(values.potential) else 0.0
    clear = violation <= 0.0 or pen <= config.penetration_tolerance
    return StageTwoResult(q=q, iterations=it, clear=bool(clear), max_penetration=pen,
                          max_violation=violation, reach_error=reach)
