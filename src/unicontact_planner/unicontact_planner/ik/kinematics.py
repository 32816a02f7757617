"""Fast kinematics for the IK loops: one pinocchio pass per iteration, numpy for the points.

`update(q)` runs pin.computeJointJacobians (which includes forward kinematics) and
pin.updateFramePlacements once; positions and translational Jacobians of any number of
points fixed to robot frames are then assembled with numpy:
    x = R_f r + o_f,        J_x = J_v,f - [R_f r]_x J_w,f     (LOCAL_WORLD_ALIGNED)
All positions are in the model's world frame (the object frame for a floating hand, the
root link frame for a fixed-base arm) [m]; Jacobians are [3, nv] in the model tangent space
(the free-flyer's velocity part is in its local frame, consistent with pin.integrate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..qp import proxsuite


@dataclass(frozen=True)
class TangentBounds:
    """Per-iteration step box in the tangent space [nv].

    limited_v/limited_q: tangent and configuration indices of the 1-DOF joints (revolute,
    prismatic) with position limits; step: [nv] largest |dq| per iteration (rad, m).
    """

    limited_v: np.ndarray
    limited_q: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    step: np.ndarray

    def box(self, q: np.ndarray, respect_limits: bool = True,
            with_step: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (lb, ub) on dq such that q + dq stays in the limits (and, with_step, the
        per-iteration step box)."""
        big = self.step if with_step else np.full(len(self.step), np.inf)
        lb = -big.copy()
        ub = big.copy()
        if respect_limits and len(self.limited_v):
            lb[self.limited_v] = np.maximum(lb[self.limited_v],
                                            np.minimum(self.lower - q[self.limited_q], 0.0))
            ub[self.limited_v] = np.minimum(ub[self.limited_v],
                                            np.maximum(self.upper - q[self.limited_q], 0.0))
        return lb, ub

    def at_limit(self, q: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """[nv] bool: joint sitting on a position limit (lower or upper)."""
        out = np.zeros(len(self.step), dtype=bool)
        qi = q[self.limited_q]
        out[self.limited_v] = (qi <= self.lower + tol) | (qi >= self.upper - tol)
        return out


def tangent_bounds(model: pin.Model, lower: np.ndarray, upper: np.ndarray,
                   joint_step: float, base_translation_step: float,
                   base_rotation_step: float) -> TangentBounds:
    """Step box of a model; free-flyer gets translation/rotation steps, 1-DOF joints limits."""
    step = np.full(model.nv, joint_step)
    lv, lq = [], []
    for joint in model.joints[1:]:
        kind = joint.shortname()
        if "Mimic" in kind or joint.nv == 0:
            continue
        if kind == "JointModelFreeFlyer":
            step[joint.idx_v:joint.idx_v + 3] = base_translation_step
            step[joint.idx_v + 3:joint.idx_v + 6] = base_rotation_step
        elif joint.nq == 1 and joint.nv == 1:
            lo, up = lower[joint.idx_q], upper[joint.idx_q]
            if np.isfinite(lo) and np.isfinite(up) and up - lo < 1e6:
                lv.append(joint.idx_v)
                lq.append(joint.idx_q)
    lv_arr = np.array(lv, dtype=int)
    lq_arr = np.array(lq, dtype=int)
    return TangentBounds(limited_v=lv_arr, limited_q=lq_arr, lower=np.asarray(lower)[lq_arr],
                         upper=np.asarray(upper)[lq_arr], step=step)


class BoxedLeastSquares:
    """min ||A x - b||^2 + damping ||x||^2  s.t.  lb <= x <= ub.

    The unconstrained minimiser is taken when it lies in the box (then it is the QP optimum);
    otherwise the box-constrained QP is solved with proxsuite (dense, warm QP object).
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._qp: proxsuite.proxqp.dense.QP | None = None

    def solve(self, A: np.ndarray, b: np.ndarray, damping: float,
              lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        H = A.T @ A
        H[np.diag_indices_from(H)] += damping
        rhs = A.T @ b
        x = np.linalg.solve(H, rhs)
        if np.all(x >= lb - 1e-12) and np.all(x <= ub + 1e-12):
            return x
        if self._qp is None:
            self._qp = proxsuite.proxqp.dense.QP(self.n, 0, 0, True)
            self._qp.settings.eps_abs = 1e-10
            self._qp.settings.verbose = False
            self._qp.init(H, -rhs, None, None, None, None, None, lb, ub)
        else:
            self._qp.update(H=H, g=-rhs, l_box=lb, u_box=ub)
        self._qp.solve()
        return np.clip(self._qp.results.x, lb, ub)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [L,3,3] of vectors v [L,3]: skew(v) @ u = v x u (a batched
    matmul; np.cross on [L,3,nv] stacks spent 14 % of a KG-3 synthesis in axis shuffling)."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


class PointKinematics:
    """World positions / Jacobians of points fixed to robot frames after one `update(q)`."""

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.data = model.createData()
        self._rot = np.zeros((model.nframes, 3, 3))
        self._pos = np.zeros((model.nframes, 3))
        self._jac = np.zeros((model.nframes, 6, model.nv))
        self._have_pose = np.zeros(model.nframes, dtype=bool)
        self._have_jac = np.zeros(model.nframes, dtype=bool)
        self.pinocchio_passes = 0

    def update(self, q: np.ndarray, jacobians: bool = True) -> None:
        """Kinematics at q; jacobians=False only places the frames (no Jacobians then)."""
        if jacobians:
            pin.computeJointJacobians(self.model, self.data, q)
            pin.updateFramePlacements(self.model, self.data)
        else:
            pin.framesForwardKinematics(self.model, self.data, q)
        self._have_pose[:] = False
        self._have_jac[:] = False
        self.pinocchio_passes += 1

    def _ensure_poses(self, frame_ids: np.ndarray) -> None:
        absent = ~self._have_pose[frame_ids]
        if not absent.any():   # the common case, cheaper than an empty np.unique
            return
        missing = np.unique(frame_ids[absent])
        for f in missing:
            placement = self.data.oMf[int(f)]
            self._rot[f] = placement.rotation
            self._pos[f] = placement.translation
        self._have_pose[missing] = True

    def _ensure_jacobians(self, frame_ids: np.ndarray) -> None:
        absent = ~self._have_jac[frame_ids]
        if not absent.any():
            return
        missing = np.unique(frame_ids[absent])
        for f in missing:
            self._jac[f] = pin.getFrameJacobian(self.model, self.data, int(f),
                                                pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        self._have_jac[missing] = True

    def rotations(self, frame_ids: np.ndarray) -> np.ndarray:
        """[L,3,3] world rotations of the frames."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        self._ensure_poses(frame_ids)
        return self._rot[frame_ids]

    def positions(self, frame_ids: np.ndarray, local: np.ndarray) -> np.ndarray:
        """[L,3] world positions of local points [L,3] fixed to frames [L]."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        self._ensure_poses(frame_ids)
        return np.einsum("lij,lj->li", self._rot[frame_ids], local) + self._pos[frame_ids]

    def frame_jacobian(self, frame_id: int) -> np.ndarray:
        """[6,nv] LOCAL_WORLD_ALIGNED Jacobian of a frame (linear rows first)."""
        self._ensure_jacobians(np.array([frame_id], dtype=int))
        return self._jac[int(frame_id)]

    def jacobians(self, frame_ids: np.ndarray, local: np.ndarray) -> np.ndarray:
        """[L,3,nv] translational Jacobians of points fixed to frames."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        if len(frame_ids) == 0:
            return np.zeros((0, 3, self.model.nv))
        self._ensure_poses(frame_ids)
        self._ensure_jacobians(frame_ids)
        arm = np.einsum("lij,lj->li", self._rot[frame_ids], local)  # R r, world-aligned
        J6 = self._jac[frame_ids]
        # v = v_o + w x (R r)  ->  J = J_v - [R r]_x J_w
        return J6[:, :3, :] - skew(arm) @ J6[:, 3:, :]

    def direction_jacobians(self, frame_ids: np.ndarray, local_dirs: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
        """World directions d = R v [L,3] and their Jacobians d(d)/dq = -[d]_x Jw [L,3,nv]."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        self._ensure_poses(frame_ids)
        self._ensure_jacobians(frame_ids)
        d = np.einsum("lij,lj->li", self._rot[frame_ids], local_dirs)
        return d, -(skew(d) @ self._jac[frame_ids][:, 3:, :])
