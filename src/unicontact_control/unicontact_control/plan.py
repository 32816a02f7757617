"""ContactSet -> phase targets for one MOVO arm (ROS-free; messages are duck-typed).

Phases and their joint targets (model joints: 7 arm joints + finger1, finger2/3 follow):
- approach: every contact point pulled back `approach_distance` [m] out of the object,
  along its inward normal n (target p - d n), by a few damped least-squares steps on the
  stacked contact-point Jacobians from the contact configuration, within the joint limits
  minus margin (see `_offset_targets`: a best fit for opposed contacts).
- contact: the ContactSet's `joint_state` (the synthesized configuration).
- squeeze: the contact configuration pushed past the surface by the compliance the
  planned forces imply. With a joint-space stiffness K [N m/rad] (diagonal; the model's
  finger1 DOF drives all three fingers, so its K is the coupled gripper stiffness), the
  object pushes back with -f_i at each contact, so the static equilibrium of
  tau = K (q_cmd - q) + sum J_i^T (-f_i) = 0 at q = q_contact gives
  q_squeeze = q_contact + K^-1 sum_i J_i^T f_i   (f_i: force the robot applies [N]).
- hold: squeeze target kept for hold_time.
- retreat: contact points `retreat_distance` [m] out along the normals (as approach).
With a scene, the caller passes predicates that say whether an approach / retreat
configuration is clear of it: an offset configuration that is not is computed again at
half the distance, down to `min_offset_distance` (the contact configuration itself, which
the planner kept clear, is the limit of that shortening; below the minimum the nominal
target is kept and the scene check refuses it).
Contact positions/normals/forces are given in the ContactSet header frame and are moved
into `base_link` with `base_pose`; the offsets are applied to the forward-kinematics
position of each contact's `link_point` at the contact configuration, so the IK residual
of the solution does not leak into the approach direction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from unicontact_perception.errors import InvalidInput

from .arms import ArmSpec, BODY_JOINTS, SIDES, arm_spec
from .safety import check_finite


@dataclass(frozen=True)
class PlanParams:
    approach_distance: float = 0.05      # [m]
    retreat_distance: float = 0.08       # [m]
    arm_stiffness: float = 150.0         # [N m/rad] per arm joint
    finger_stiffness: float = 2.0        # [N m/rad] coupled finger1 DOF
    max_squeeze_offset: float = 0.3      # [rad] larger compliance offsets are refused
    ls_steps: int = 15
    ls_damping: float = 1e-3             # [m] damping of the least-squares steps
    ls_max_step: float = 0.1             # [rad] largest joint change per step
    tangent_weight: float = 0.3          # weight of the along-surface error
    arm_margin: float = 0.05             # [rad] kept from every arm joint's URDF limits
    gripper_margin: float = 0.02         # [rad] kept from the finger limits
    min_offset_distance: float = 0.01    # [m] shortest approach / retreat offset tried


@dataclass(frozen=True)
class ContactInput:
    """A ContactSet reduced to what execution needs, in base_link [m], [N]."""

    robot: str
    joint_positions: dict[str, float]
    positions: np.ndarray      # [K,3]
    normals: np.ndarray        # [K,3] inward unit normals
    forces: np.ndarray         # [K,3] applied by the robot
    links: list[str]
    link_points: np.ndarray    # [K,3] in each link's frame


@dataclass(frozen=True)
class PhaseTargets:
    """Model-joint vectors [8] of every phase, plus diagnostics."""

    approach: np.ndarray
    contact: np.ndarray
    squeeze: np.ndarray
    retreat: np.ndarray
    approach_residual: float   # [m] max distance of a contact point from its offset target
    retreat_residual: float
    approach_distance: float = 0.0   # [m] the offsets used (shortened where the scene
    retreat_distance: float = 0.0    # was in the way of the nominal ones)


def _vec(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], float)


def contact_input_from_msg(msg) -> ContactInput:
    """Duck-typed unicontact_msgs/ContactSet -> ContactInput in base_link."""
    names, pos = list(msg.joint_state.name), list(msg.joint_state.position)
    if len(names) != len(pos):
        raise InvalidInput(f"joint_state has {len(names)} names but {len(pos)} positions")
    check_finite("joint_state.position", pos)
    bp = msg.base_pose
    t = check_finite("base_pose.position", [bp.position.x, bp.position.y, bp.position.z])
    quat = check_finite("base_pose.orientation", [bp.orientation.x, bp.orientation.y,
                                                  bp.orientation.z, bp.orientation.w])
    if np.linalg.norm(quat) < 1e-9:
        quat = np.array([0.0, 0.0, 0.0, 1.0])  # an unset Pose means identity
    rot_t = Rotation.from_quat(quat).as_matrix().T
    c = list(msg.contacts)
    p = np.array([_vec(x.position) for x in c]).reshape(-1, 3)
    n = np.array([_vec(x.normal) for x in c]).reshape(-1, 3)
    f = np.array([_vec(x.force) for x in c]).reshape(-1, 3)
    lp = np.array([_vec(x.link_point) for x in c]).reshape(-1, 3)
    for what, arr in (("contact positions", p), ("contact normals", n),
                      ("contact forces", f), ("contact link points", lp)):
        check_finite(what, arr)
    norms = np.linalg.norm(n, axis=1)
    if np.any(norms < 1e-9):
        raise InvalidInput("a contact normal has zero length", normals=n.tolist())
    return ContactInput(str(msg.robot), dict(zip(names, map(float, pos))),
                        (p - t) @ rot_t.T, (n / norms[:, None]) @ rot_t.T, f @ rot_t.T,
                        [str(x.link) for x in c], lp)


def contact_configuration(spec: ArmSpec, robot, joints: dict[str, float]) -> np.ndarray:
    """Model q [8] of `spec`'s side from a full or partial MOVO joint_state."""
    other = arm_spec([s for s in SIDES if s != spec.side][0])
    # Not commanded here: the other arm, and the head, which the planner solves at its
    # measured pan / tilt (camera extrinsics) but which does not move the arm. The torso
    # does move the arm: it must equal the model's (locked) value.
    head = {"pan_joint", "tilt_joint"}
    ignored = set(other.arm.joint_names + other.gripper.joint_names) | head
    own_names = (set(spec.arm.joint_names) | set(spec.gripper.joint_names)
                 | set(BODY_JOINTS)) - head
    own = {n: v for n, v in joints.items() if n in own_names}
    unknown = [n for n in joints if n not in own_names and n not in ignored]
    missing = [n for n in spec.model_joints if n not in own]
    if unknown or missing:
        raise InvalidInput(f"joint_state: unknown joints {unknown}, missing {spec.side} arm "
                           f"joints {missing}", unknown=unknown, missing=missing)
    return robot.configuration_from(own)  # checks mimic fingers and locked torso/head


def _offset_targets(robot, q, fids, link_points, normals, distance, lo, hi, params):
    """Weighted damped least squares toward FK(q) - distance * n, joint limits as an
    active set (a joint at a bound that the step pushes further out is frozen). The
    normal component of each error is weighted 1, the tangential `tangent_weight`: the
    clearance from the surface matters more than where along it the point ends up.
    Opposed contacts (a grasp) cannot all back off by a rigid hand motion, only by the
    fingers opening, so the result is a best fit; the residual is returned [m]."""
    target = robot.point_positions(q, fids, link_points) - distance * normals
    w = params.tangent_weight
    weights = np.array([w * np.eye(3) + (1 - w) * np.outer(n, n) for n in normals])
    q = q.copy()
    for _ in range(params.ls_steps):
        r = np.einsum("kij,kj->ki", weights, target - robot.point_positions(q, fids,
                                                                            link_points))
        jac = np.einsum("kij,kjn->kin", weights, robot.point_jacobians(q, fids, link_points))
        jac, r = jac.reshape(r.size, -1), r.ravel()
        free = np.ones(len(q), bool)
        for _ in range(3):
            jf = jac * free
            dq = jf.T @ np.linalg.solve(jf @ jf.T + params.ls_damping ** 2 * np.eye(len(r)), r)
            blocked = free & (((q <= lo + 1e-9) & (dq < 0)) | ((q >= hi - 1e-9) & (dq > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        biggest = np.abs(dq).max(initial=0.0)
        if biggest > params.ls_max_step:  # stay where the linearisation holds
            dq *= params.ls_max_step / biggest
        q = np.clip(q + dq, lo, hi)
    residual = np.linalg.norm(target - robot.point_positions(q, fids, link_points), axis=1)
    return q, float(residual.max(initial=0.0))


def margins(spec: ArmSpec, params: PlanParams) -> np.ndarray:
    """[8] per model joint [rad]."""
    return np.array([params.arm_margin] * len(spec.arm.joint_names) + [params.gripper_margin])


def stiffness(spec: ArmSpec, params: PlanParams) -> np.ndarray:
    return np.array([params.arm_stiffness] * len(spec.arm.joint_names) +
                    [params.finger_stiffness])


def squeeze_offset(robot, q, fids, link_points, forces, k) -> np.ndarray:
    """dq = K^-1 sum_i J_i^T f_i [rad] (see module docstring)."""
    if len(fids) == 0:
        return np.zeros(robot.model.nv)
    jac = robot.point_jacobians(q, fids, link_points)         # [K,3,nv]
    return np.einsum("kin,ki->n", jac, forces) / k


def phase_targets(side: str, contacts: ContactInput, params: PlanParams,
                  approach_clear: Callable[[np.ndarray], bool] | None = None,
                  retreat_clear: Callable[[np.ndarray], bool] | None = None) -> PhaseTargets:
    """Joint targets of the five phases; raises InvalidInput on an unusable ContactSet.
    `approach_clear` / `retreat_clear` (model q [8] -> bool; None: no scene) shorten an
    offset whose configuration is not clear (module docstring)."""
    spec = arm_spec(side)
    if contacts.robot not in ("", "movo", spec.robot_name):
        raise InvalidInput(f"ContactSet robot '{contacts.robot}' cannot run on the {side} "
                           f"arm (expected '{spec.robot_name}' or 'movo')",
                           robot=contacts.robot, arm=side)
    from unicontact_planner.robots import load_robot

    robot = load_robot(spec.robot_name)
    q_c = contact_configuration(spec, robot, contacts.joint_positions)
    frames = set(robot.contact_frames) | {f.name for f in robot.model.frames}
    bad = [name for name in contacts.links if name not in frames]
    if bad:
        raise InvalidInput(f"contacts on links the {side} arm does not have: {bad}", links=bad)
    fids = np.array([robot.frame_id(name) for name in contacts.links], int)
    margin = margins(spec, params)
    lo, hi = spec.model_lower + margin, spec.model_upper - margin

    def offset(distance: float, is_clear) -> tuple[np.ndarray, float, float]:
        """(q, residual [m], distance [m]) of the longest clear offset (module doc)."""
        if not len(fids):
            return q_c.copy(), 0.0, 0.0
        nominal = None
        while distance >= params.min_offset_distance or nominal is None:
            q, res = _offset_targets(robot, q_c, fids, contacts.link_points, contacts.normals,
                                     distance, lo, hi, params)
            if nominal is None:
                nominal = (q, res, distance)
            if is_clear is None or is_clear(q):
                return q, res, distance
            distance *= 0.5
        return nominal

    q_a, res_a, d_a = offset(params.approach_distance, approach_clear)
    q_r, res_r, d_r = offset(params.retreat_distance, retreat_clear)
    dq = squeeze_offset(robot, q_c, fids, contacts.link_points, contacts.forces,
                        stiffness(spec, params))
    if np.max(np.abs(dq), initial=0.0) > params.max_squeeze_offset:
        raise InvalidInput(f"planned forces imply a squeeze offset of {np.abs(dq).max():.3f} "
                           f"rad (> {params.max_squeeze_offset} rad) at the given stiffness",
                           offset=dq.tolist())
    return PhaseTargets(q_a, q_c, q_c + dq, q_r, res_a, res_r, d_a, d_r)
