"""Batched forward kinematics and Jacobians in torch, built from a robot's pinocchio model.

The batched IK search (ik/batch.py) moves B configurations at once; pinocchio evaluates one
configuration per call, so this module re-expresses the same kinematic tree as tensor
operations (CPU here, CUDA when present: every tensor follows `device`).

Configuration of one batch (`BatchConfiguration`):
    theta [B, n]       the independent 1-DOF joints (revolute [rad], prismatic [m], continuous
                       joints as an angle) in pinocchio's tangent order; mimic joints follow
                       their leader (value = scaling * leader + offset), locked joints are
                       out of the model already (RobotModel)
    base_R [B, 3, 3]   floating base only: root link rotation in world
    base_t [B, 3]      floating base only: root link origin in world [m]
Tangent coordinates of a step (`nv` columns of every Jacobian): for a floating base first
the base translation in world (3) and a world-frame rotation vector (3): x -> exp(w) x about
the base origin; then one column per independent joint. `retract` applies a step.

Jacobian of a point x fixed to joint i, column of independent joint c:
    sum over the joints k on the path root -> i driven by c (the joint itself and its mimic
    followers, each with its scaling s_k):  s_k a_k x (x - o_k) (revolute), s_k a_k (prismatic)
with a_k, o_k the joint's world axis and origin; base columns: I (translation) and
-[x - t]_x (rotation). Tested against pinocchio (positions, frame Jacobians) to 1e-9.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

from unicontact_perception.errors import RobotModelError

REVOLUTE, PRISMATIC, FREE_FLYER = 0, 1, 2


@dataclass
class BatchConfiguration:
    """B configurations (see module doc). base_R / base_t are None for a fixed base."""

    theta: torch.Tensor
    base_R: torch.Tensor | None = None
    base_t: torch.Tensor | None = None

    @property
    def batch(self) -> int:
        return int(self.theta.shape[0])

    def index(self, rows) -> "BatchConfiguration":
        """The configurations at `rows` (a LongTensor, bool mask or slice)."""
        return BatchConfiguration(self.theta[rows],
                                  None if self.base_R is None else self.base_R[rows],
                                  None if self.base_t is None else self.base_t[rows])

    def clone(self) -> "BatchConfiguration":
        return BatchConfiguration(self.theta.clone(),
                                  None if self.base_R is None else self.base_R.clone(),
                                  None if self.base_t is None else self.base_t.clone())


@dataclass
class BatchPoses:
    """World placements of every joint frame: R [B, J, 3, 3], p [B, J, 3] [m]; axes
    [B, J, 3]: each movable joint's world axis (zero for the free-flyer and the universe)."""

    R: torch.Tensor
    p: torch.Tensor
    axes: torch.Tensor


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotation_exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] of rotation vectors w [..., 3] (Rodrigues)."""
    theta = torch.linalg.norm(w, dim=-1)[..., None, None]                   # [..., 1, 1]
    small = theta < 1e-9
    safe = torch.where(small, torch.ones_like(theta), theta)
    K = _skew_t(w) / safe                                                   # unit-axis skew
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(K.shape)
    R = eye + torch.sin(safe) * K + (1 - torch.cos(safe)) * (K @ K)
    return torch.where(small, eye + _skew_t(w), R)


def _skew_t(v: torch.Tensor) -> torch.Tensor:
    S = torch.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype, device=v.device)
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


class BatchKinematics:
    """The kinematic tree of `robot` (a RobotModel) as batched tensor operations."""

    def __init__(self, robot, dtype: torch.dtype = torch.float64,
                 device: str | torch.device = "cpu") -> None:
        model: pin.Model = robot.model
        self.robot, self.dtype, self.device = robot, dtype, torch.device(device)
        self.floating = bool(robot.floating_base)
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        J = model.njoints
        self.num_joints = J
        self.parents = [int(p) for p in model.parents]
        kinds, axes, columns, scalings, offsets = [], [], [], [], []
        self.base_offset = 6 if self.floating else 0
        placements_R = np.zeros((J, 3, 3))
        placements_p = np.zeros((J, 3))
        placements_R[0] = np.eye(3)
        self.theta_q: list[tuple[int, int]] = []   # (idx_q, nq) per theta column
        for j in range(1, J):
            joint = model.joints[j]
            kind_name = joint.shortname()
            M = model.jointPlacements[j]
            placements_R[j], placements_p[j] = M.rotation, M.translation
            if kind_name == "JointModelFreeFlyer":
                if j != 1 or not self.floating or not M.isIdentity():
                    raise RobotModelError(f"robot {robot.name}: a free-flyer joint is only "
                                          "supported as the floating base at the root",
                                          joint=model.names[j])
                kinds.append(FREE_FLYER)
                axes.append(np.zeros(3))
                columns.append(-1)
                scalings.append(1.0)
                offsets.append(0.0)
                continue
            S = np.asarray(data.joints[j].S).reshape(6, -1)[:, 0]
            if kind_name == "JointModelMimic":
                # a mimic's motion subspace is its leader's scaled by `scaling`: divided
                # out, its sign would otherwise be applied twice (axis and scaling)
                scaling = float(joint.extract().scaling)
                if abs(scaling) < 1e-12:
                    raise RobotModelError(f"robot {robot.name}: mimic joint {model.names[j]} "
                                          "has scaling 0 (a constant joint: lock it)",
                                          joint=model.names[j])
                S = S / scaling
            linear, angular = S[:3], S[3:]
            if np.linalg.norm(angular) > 1e-9:
                kinds.append(REVOLUTE)
                axes.append(angular / np.linalg.norm(angular))
            elif np.linalg.norm(linear) > 1e-9:
                kinds.append(PRISMATIC)
                axes.append(linear / np.linalg.norm(linear))
            else:
                raise RobotModelError(f"robot {robot.name}: joint {model.names[j]} "
                                      f"({kind_name}) has no motion axis", joint=model.names[j])
            column = joint.idx_v - self.base_offset
            columns.append(column)
            if kind_name == "JointModelMimic":
                mimic = joint.extract()
                scalings.append(float(mimic.scaling))
                offsets.append(float(mimic.offset))
            else:
                if joint.nv != 1:
                    raise RobotModelError(f"robot {robot.name}: joint {model.names[j]} "
                                          f"({kind_name}) is not 1-DOF", joint=model.names[j])
                scalings.append(1.0)
                offsets.append(0.0)
                self.theta_q.append((int(joint.idx_q), int(joint.nq)))
        self.num_theta = len(self.theta_q)
        self.nv = self.base_offset + self.num_theta
        if self.nv != model.nv:
            raise RobotModelError(f"robot {robot.name}: batched kinematics counts {self.nv} "
                                  f"velocity coordinates, pinocchio {model.nv}")
        t = lambda a: torch.as_tensor(np.asarray(a, dtype=float), dtype=dtype, device=self.device)  # noqa: E731
        self.kinds = [-1] + kinds   # -1: the universe
        self.joint_axes = t(np.vstack([np.zeros(3)] + axes))                  # [J, 3] local
        # Rodrigues: exp(q [a]x) = I + sin q [a]x + (1 - cos q) [a]x^2, [a]x fixed per joint
        skews = np.stack([_skew(a) for a in np.vstack([np.zeros(3)] + axes)])
        self.axis_skew, self.axis_skew2 = t(skews), t(skews @ skews)
        self.columns = [-1] + columns
        self.scalings = [1.0] + scalings
        self.offsets = [0.0] + offsets
        self.placement_R, self.placement_p = t(placements_R), t(placements_p)
        self._eye = torch.eye(3, dtype=dtype, device=self.device)
        # support[i, k]: joint k lies on the path root -> joint i (k = i included)
        support = np.zeros((J, J), dtype=bool)
        for i in range(1, J):
            k = i
            while k > 0:
                support[i, k] = True
                k = self.parents[k]
        self.support = support
        # column map: joint k drives tangent column c with weight s_k ([J, nv])
        cmap = np.zeros((J, self.nv))
        for k in range(1, J):
            if self.columns[k] >= 0:
                cmap[k, self.base_offset + self.columns[k]] = self.scalings[k]
        self.column_map = t(cmap)
        self.is_revolute = t([1.0 if k == REVOLUTE else 0.0 for k in self.kinds])
        self.is_prismatic = t([1.0 if k == PRISMATIC else 0.0 for k in self.kinds])
        lower, upper = [], []
        for idx_q, nq in self.theta_q:
            if nq == 2:
                lower.append(-np.inf)
                upper.append(np.inf)
            else:
                lower.append(float(robot.lower[idx_q]))
                upper.append(float(robot.upper[idx_q]))
        self.theta_lower, self.theta_upper = t(lower), t(upper)
        # frame f -> (parent joint, placement in that joint)
        self.frame_joint = np.array([int(f.parentJoint) for f in model.frames])
        self.frame_R = np.stack([f.placement.rotation for f in model.frames])
        self.frame_p = np.stack([f.placement.translation for f in model.frames])
        self._build_levels()

    # ----- conversions with pinocchio configurations -------------------------------------
    def tensor(self, array) -> torch.Tensor:
        return torch.as_tensor(np.asarray(array, dtype=float), dtype=self.dtype,
                               device=self.device)

    def from_pinocchio(self, qs) -> BatchConfiguration:
        """Batch from pinocchio configurations [B, nq]."""
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        theta = np.zeros((len(qs), self.num_theta))
        for c, (idx_q, nq) in enumerate(self.theta_q):
            theta[:, c] = (qs[:, idx_q] if nq == 1
                           else np.arctan2(qs[:, idx_q + 1], qs[:, idx_q]))
        if not self.floating:
            return BatchConfiguration(self.tensor(theta))
        quat = qs[:, 3:7] / np.linalg.norm(qs[:, 3:7], axis=1, keepdims=True)
        R = np.stack([pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix() for q in quat])
        return BatchConfiguration(self.tensor(theta), self.tensor(R), self.tensor(qs[:, :3]))

    def to_pinocchio(self, config: BatchConfiguration) -> np.ndarray:
        """Pinocchio configurations [B, nq] (quaternions normalised)."""
        theta = config.theta.detach().cpu().numpy()
        out = np.tile(pin.neutral(self.robot.model), (len(theta), 1))
        for c, (idx_q, nq) in enumerate(self.theta_q):
            if nq == 1:
                out[:, idx_q] = theta[:, c]
            else:
                out[:, idx_q], out[:, idx_q + 1] = np.cos(theta[:, c]), np.sin(theta[:, c])
        if self.floating:
            R = config.base_R.detach().cpu().numpy()
            out[:, :3] = config.base_t.detach().cpu().numpy()
            for b in range(len(out)):
                quat = pin.Quaternion(R[b])
                quat.normalize()
                out[b, 3:7] = quat.coeffs()   # x, y, z, w
        return out

    # ----- kinematics ------------------------------------------------------------------
    def forward(self, config: BatchConfiguration) -> BatchPoses:
        """World placement of every joint frame for the batch (the joints of one tree depth
        at a time: a hand's fingers together)."""
        B, J = config.batch, self.num_joints
        R = torch.empty(B, J, 3, 3, dtype=self.dtype, device=self.device)
        p = torch.empty(B, J, 3, dtype=self.dtype, device=self.device)
        axes = torch.zeros(B, J, 3, dtype=self.dtype, device=self.device)
        R[:, 0], p[:, 0] = self._eye, 0.0
        for level in self._levels:
            idx, parents = level["joints"], level["parents"]
            R_parent = R[:, parents] @ self.placement_R[idx]                     # [B, n, 3, 3]
            p_parent = torch.einsum("bnij,nj->bni", R[:, parents], self.placement_p[idx]) \
                + p[:, parents]
            if level["free_flyer"]:
                R[:, idx] = R_parent @ config.base_R[:, None]
                p[:, idx] = torch.einsum("bnij,bj->bni", R_parent, config.base_t) + p_parent
                continue
            value = config.theta[:, level["columns"]] * level["scalings"] + level["offsets"]
            s_, c_ = torch.sin(value)[..., None, None], torch.cos(value)[..., None, None]
            turn = self._eye + s_ * self.axis_skew[idx] + (1 - c_) * self.axis_skew2[idx]
            revolute = level["revolute"][:, None, None]
            R[:, idx] = R_parent @ torch.where(revolute, turn, self._eye)
            axis = torch.einsum("bnij,nj->bni", R_parent, self.joint_axes[idx])
            slide = torch.where(level["revolute"][:, None], torch.zeros_like(axis),
                                value[..., None] * axis)
            p[:, idx] = p_parent + slide
            axes[:, idx] = axis
        return BatchPoses(R, p, axes)

    def _build_levels(self) -> None:
        """Joints grouped by tree depth (one batched step each in `forward`)."""
        depth = [0] * self.num_joints
        for j in range(1, self.num_joints):
            depth[j] = depth[self.parents[j]] + 1
        self._levels = []
        for level in range(1, max(depth) + 1):
            joints = [j for j in range(1, self.num_joints) if depth[j] == level]
            free = [j for j in joints if self.kinds[j] == FREE_FLYER]
            for group in ([free, [j for j in joints if j not in free]] if free else [joints]):
                if not group:
                    continue
                dev = self.device
                self._levels.append({
                    "joints": torch.as_tensor(group, device=dev),
                    "parents": torch.as_tensor([self.parents[j] for j in group], device=dev),
                    "free_flyer": bool(free) and group == free,
                    "columns": torch.as_tensor([max(self.columns[j], 0) for j in group],
                                               device=dev),
                    "scalings": self.tensor([self.scalings[j] for j in group]),
                    "offsets": self.tensor([self.offsets[j] for j in group]),
                    "revolute": torch.as_tensor([self.kinds[j] == REVOLUTE for j in group],
                                                device=dev)})

    def frame_points(self, frame_ids, local_points) -> tuple[np.ndarray, torch.Tensor]:
        """(parent joint [L], points [L, 3] in that joint's frame) of points fixed to
        pinocchio frames (e.g. LinkSamples), for `points` / `jacobian`."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        local = np.asarray(local_points, dtype=float)
        in_joint = np.einsum("lij,lj->li", self.frame_R[frame_ids], local) + self.frame_p[frame_ids]
        return self.frame_joint[frame_ids], self.tensor(in_joint)

    def frame_directions(self, frame_ids, local_dirs) -> torch.Tensor:
        """Directions fixed to frames [L, 3] expressed in their parent joint frames."""
        frame_ids = np.asarray(frame_ids, dtype=int)
        return self.tensor(np.einsum("lij,lj->li", self.frame_R[frame_ids],
                                     np.asarray(local_dirs, dtype=float)))

    @staticmethod
    def points(poses: BatchPoses, joints, local: torch.Tensor) -> torch.Tensor:
        """World positions [B, L, 3] of points [L, 3] fixed to joints [L] (or, with local
        [B, L, 3] and joints [B, L], one set per configuration)."""
        joints = torch.as_tensor(joints, device=poses.R.device)
        if joints.dim() == 1:
            R, p = poses.R[:, joints], poses.p[:, joints]
            return torch.einsum("blij,lj->bli", R, local) + p
        rows = torch.arange(poses.R.shape[0], device=poses.R.device)[:, None]
        R, p = poses.R[rows, joints], poses.p[rows, joints]
        return torch.einsum("blij,blj->bli", R, local) + p

    @staticmethod
    def points_at(poses: BatchPoses, rows: torch.Tensor, joints: torch.Tensor,
                  local: torch.Tensor) -> torch.Tensor:
        """World positions [A, 3] of A points: point a fixed to joint joints[a] [A] at
        local[a] [A, 3], in configuration rows[a] [A]."""
        R, p = poses.R[rows, joints], poses.p[rows, joints]
        return torch.einsum("aij,aj->ai", R, local) + p

    @staticmethod
    def directions(poses: BatchPoses, joints, local: torch.Tensor) -> torch.Tensor:
        """World directions [B, L, 3] of directions fixed to joints (shapes as `points`)."""
        joints = torch.as_tensor(joints, device=poses.R.device)
        if joints.dim() == 1:
            return torch.einsum("blij,lj->bli", poses.R[:, joints], local)
        rows = torch.arange(poses.R.shape[0], device=poses.R.device)[:, None]
        return torch.einsum("blij,blj->bli", poses.R[rows, joints], local)

    def _support_weights(self, joints: torch.Tensor) -> torch.Tensor:
        """[..., J, nv]: for points on `joints` [...], joint k's weight in column c."""
        support = torch.as_tensor(self.support, device=self.device)[joints]   # [..., J]
        return support[..., None].to(self.dtype) * self.column_map             # [..., J, nv]

    def jacobian(self, poses: BatchPoses, joints, world: torch.Tensor,
                 base_t: torch.Tensor | None = None) -> torch.Tensor:
        """d(world point)/d(tangent) [B, L, 3, nv] of world points [B, L, 3] fixed to
        joints ([L] or [B, L]). base_t [B, 3]: the base origin (floating base)."""
        joints = torch.as_tensor(joints, device=self.device)
        B, L = world.shape[:2]
        lever = world[:, :, None, :] - poses.p[:, None, :, :]                  # [B, L, J, 3]
        axes = poses.axes[:, None, :, :].expand(B, L, -1, -1)
        rot = torch.linalg.cross(axes, lever, dim=-1) * self.is_revolute[:, None]
        lin = axes * self.is_prismatic[:, None]
        weights = self._support_weights(joints)
        if weights.dim() == 3:
            weights = weights.expand(B, -1, -1, -1)
        jac = torch.einsum("bljd,bljc->bldc", rot + lin, weights)
        if self.floating:
            jac[:, :, :, 0:3] = torch.eye(3, dtype=self.dtype, device=self.device)
            jac[:, :, :, 3:6] = -_skew_t(world - base_t[:, None, :])
        return jac

    def direction_jacobian(self, poses: BatchPoses, joints, dirs: torch.Tensor) -> torch.Tensor:
        """d(world direction)/d(tangent) [B, L, 3, nv] of world directions [B, L, 3]."""
        joints = torch.as_tensor(joints, device=self.device)
        B, L = dirs.shape[:2]
        axes = poses.axes[:, None, :, :].expand(B, L, -1, -1)
        rot = torch.linalg.cross(axes, dirs[:, :, None, :].expand_as(axes), dim=-1)
        rot = rot * self.is_revolute[:, None]
        weights = self._support_weights(joints)
        if weights.dim() == 3:
            weights = weights.expand(B, -1, -1, -1)
        jac = torch.einsum("bljd,bljc->bldc", rot, weights)
        if self.floating:
            jac[:, :, :, 3:6] = -_skew_t(dirs)
        return jac

    def retract(self, config: BatchConfiguration, step: torch.Tensor) -> BatchConfiguration:
        """The configurations moved by tangent steps [B, nv] (module doc), joints clipped
        into their limits."""
        theta = config.theta + step[:, self.base_offset:]
        theta = torch.maximum(torch.minimum(theta, self.theta_upper), self.theta_lower)
        if not self.floating:
            return BatchConfiguration(theta)
        turn = rotation_exp(step[:, 3:6])
        return BatchConfiguration(theta, turn @ config.base_R, config.base_t + step[:, 0:3])
