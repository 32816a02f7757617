"""Batched collision-free contact IK: B seeds optimised together (redesign of §3.4's use).

The paper's IK (ik/solver.py: stage one reaches, stage two pushes out in the null space) runs one
seed at a time; a hard case needs many seeds, and each costs a few hundred milliseconds.
Here every seed (assignment of contacts to contact links + starting configuration) is one
row of a batch, and all rows take the same damped Gauss-Newton steps on

    sum_k ||t_k(q) - p_k||^2                        reach: link point of contact k to it
  + w_pad^2 sum_k ||n_k(q) - n*_k||^2               pad normal along the inward normal
                                                    (decays to 0 so the reach converges)
  + w_pen^2 sum_l max(0, c_l - d(x_l(q)))^2         link samples outside the object (and the
                                                    support plane / scene): d = EnvironmentSDF
  + w_self^2 sum_(a,b) max(0, r_a + r_b + m - |c_a(q) - c_b(q)|)^2
                                                    spheres of distinct links apart
over the whole configuration (floating base pose and joints), joints clipped into their
limits (an active set freezes a joint its step would push past a limit). Every few
iterations each contact's link point moves to where the link touches the object first
(the realign of ik_stage_one: among the link's surface points whose normal faces the
contact normal best, the one furthest along it). Successive halving keeps the best rows.
The link samples are coarse (~6 mm apart, every sample_stride-th): a sharp object edge or
corner can reach between them a few millimetres into a large link (a jaw, a palm). So the
search ends with a finish: when the coarse samples call enough rows feasible (or the
iterations run out with some row within reach_cap of its contacts), the best
finish_rows rows take up to finish_iterations more steps scored on the dense samples the
exact check uses, and are feasible only by those.
The work is fixed by the config (seeds x iterations): the same input gives the same result
on any machine. Exact checks (coal self-collision, the dense penetration test) and the
paper's null-space step as polish are the caller's (stages.IKStage).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from unicontact_perception.errors import InvalidInput

from .batch_kinematics import FREE_FLYER, BatchConfiguration, BatchKinematics, BatchPoses

FACING_COS = float(np.cos(np.radians(75.0)))  # realign: surface points facing the object
REALIGN_GAIN = 3e-4   # [m] a contact point moves only to a point this much further along n
TORCH_THREADS = 1   # the batch is small; more threads cost more in overhead here


@dataclass(frozen=True)
class BatchIKConfig:
    """Settings of the batched search. Lengths [m], angles [rad]."""

    seeds: int = 32                       # B rows in the first iterations
    iterations: int = 40                  # Gauss-Newton steps
    halving: tuple[tuple[int, int], ...] = ((8, 12), (20, 4))  # (after iteration, keep)
    damping: float = 0.1                  # LM damping per m of residual norm
    reach_cap: float = 0.02               # per-contact error cap per step
    pose_reach_cap: float = 0.05          # the same in the hand-pose phase
    realign_until: int = 10               # no realign in the last iterations (convergence)
    joint_step: float = 0.3
    base_translation_step: float = 0.02
    base_rotation_step: float = 0.3
    pad_weight: float = 0.03              # [m per unit normal error]
    pad_iterations: int = 15              # held, then halves every iteration
    penetration_weight: float = 1.0
    penetration_weight_final: float = 4.0  # ramped to over the iterations
    clearance: float = 1.5e-3             # samples of other links end this far outside
    contact_link_clearance: float = -0.3e-3  # other samples of the contact links: a flat
    # pad pressed on a flat face lies in it (the exact check allows ~1 mm)
    contact_exclusion_radius: float = 5e-3  # link samples this near a contact point touch
    self_weight: float = 1.0
    self_margin: float = 1e-3             # sphere pairs kept this far apart
    realign_every: int = 4
    realign_from: int = 6
    sample_stride: int = 2                # every n-th link sample (the exact check counts all)
    pose_iterations: int = 12             # rows with a hand pose target go there first
    check_from: int = 6                   # from this iteration on, every check_every ...
    check_every: int = 3
    enough: int = 2                       # ... stop once this many rows are feasible
    reach_tolerance: float = 1e-3         # a row "reaches" below this
    penetration_tolerance: float = 1e-3   # a row is "clear" below this depth
    finish_iterations: int = 16           # then the best finish_rows go on with the dense
    finish_rows: int = 4                  # samples (when given): what the coarse ones miss

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.iterations < 1:
            raise InvalidInput("BatchIKConfig: seeds and iterations must be >= 1")
        for name in ("damping", "reach_cap", "joint_step", "base_translation_step",
                     "base_rotation_step", "reach_tolerance", "penetration_tolerance"):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"BatchIKConfig.{name} must be > 0", field=name)


@dataclass(frozen=True)
class BatchCandidate:
    """One optimised row: pinocchio q [nq], assignment (index into robot.contact_frames
    per contact), link points [K, 3] (link frames) and outward link normals there, reach
    error [K] [m], deepest counted sample by the grid SDF [m] (>= 0), worst sphere overlap
    [m] (>= 0), and the row's merit (lower is better)."""

    q: np.ndarray
    assignment: tuple[int, ...]
    link_points: np.ndarray
    link_normals: np.ndarray
    reach_error: np.ndarray
    penetration: float
    self_overlap: float
    merit: float

    def feasible(self, config: BatchIKConfig) -> bool:
        return (float(self.reach_error.max()) < config.reach_tolerance
                and self.penetration < config.penetration_tolerance and self.self_overlap <= 0)


@dataclass(frozen=True)
class Seeds:
    """Starting rows: pinocchio configurations [S, nq] and an assignment per row.

    Optional first phase (fixed-base arms, batch_seeds.fixed_seeds): for
    BatchIKConfig.pose_iterations the rows first move the points `pose_points` [P, 3], fixed
    to joint `pose_joint` (the hand's root), onto `pose_targets` [S, P, 3] (a hand pose that
    fits the contacts), then turn to the contacts."""

    qs: np.ndarray
    assignments: list[tuple[int, ...]]
    pose_joint: int | None = None
    pose_points: np.ndarray | None = None
    pose_targets: np.ndarray | None = None


def fit_spheres(points: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(centres [m, 3], radii [m]) of `count` spheres inscribed in the surface samples
    `points` [L, 3] of one link: k-means clusters (farthest-point start: deterministic),
    each sphere at its cluster's centroid with the distance to the nearest sample of the
    link as radius (inside a convex part; the exact coal check decides in the end)."""
    count = max(1, min(count, len(points)))
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    centres = points[chosen].astype(float)
    if count == 1:
        centres = points.mean(axis=0, keepdims=True)
    for _ in range(10):
        label = np.argmin(np.linalg.norm(points[:, None] - centres[None], axis=2), axis=1)
        centres = np.stack([points[label == k].mean(axis=0) if np.any(label == k)
                            else centres[k] for k in range(len(centres))])
    radii = np.linalg.norm(points[None] - centres[:, None], axis=2).min(axis=1)
    return centres, radii


@dataclass(frozen=True)
class LinkSampleSet:
    """Link surface samples as the batch scores them: frames [L] and points [L, 3] in
    their link frames, the same in joint frames (joints [L], points [L, 3] tensor), one
    bounding sphere per joint's samples (links whose sphere misses the object and
    obstacles skip their lookups), and which samples are never counted (static: on links
    no joint moves) or lie on a contact link or a link welded to one."""

    frames: np.ndarray
    local: np.ndarray
    joints: np.ndarray
    joints_t: torch.Tensor
    points: torch.Tensor
    frames_t: torch.Tensor
    local_t: torch.Tensor
    group_joints: torch.Tensor
    group_centres: torch.Tensor
    group_radii: torch.Tensor
    group: torch.Tensor
    static: torch.Tensor
    on_contact_link: torch.Tensor

    def __len__(self) -> int:
        return len(self.frames)


class BatchContactIK:
    """The batched search for one robot (built once, reused across calls).

    dense_samples: (frame ids [L], points [L, 3] in link frames) of the finish (module
    doc); None: no finish."""

    def __init__(self, robot, config: BatchIKConfig = BatchIKConfig(),
                 dtype: torch.dtype = torch.float64, device: str = "cpu",
                 dense_samples: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        torch.set_num_threads(TORCH_THREADS)
        self.robot, self.config = robot, config
        self.iterations_run = 0           # of the last solve
        self.kin = BatchKinematics(robot, dtype=dtype, device=device)
        kin = self.kin
        frames = list(robot.contact_frames)
        self.frames = frames
        self.surfaces = [robot.contact_surfaces[f] for f in frames]
        # contact surface candidates, padded to one size: [F, M, 3] in joint frames
        M = max(len(s.points) for s in self.surfaces)
        pts = np.zeros((len(frames), M, 3))
        nrm = np.zeros((len(frames), M, 3))
        valid = np.zeros((len(frames), M), dtype=bool)
        self.surface_joint = np.zeros(len(frames), dtype=int)
        for f, s in enumerate(self.surfaces):
            joints, local = kin.frame_points([s.frame_id] * len(s.points), s.points)
            pts[f, :len(s.points)] = local.cpu().numpy()
            nrm[f, :len(s.points)] = kin.frame_directions([s.frame_id] * len(s.points),
                                                          s.normals).cpu().numpy()
            valid[f, :len(s.points)] = True
            self.surface_joint[f] = joints[0]
        self.surface_points = kin.tensor(pts)
        self.surface_normals = kin.tensor(nrm)
        self.surface_valid = torch.as_tensor(valid, device=kin.device)
        link_pts = np.zeros((len(frames), M, 3))
        for f, s in enumerate(self.surfaces):
            link_pts[f, :len(s.points)] = s.points
        self.surface_link_points = kin.tensor(link_pts)   # [F, M, 3] in the link frames
        self.surface_frame = torch.as_tensor([s.frame_id for s in self.surfaces],
                                             device=kin.device)
        self.surface_tips = np.array([s.tip_index for s in self.surfaces])
        stride = max(1, config.sample_stride)
        self.samples = self._sample_set(np.asarray(robot.link_samples.frame_ids)[::stride],
                                        np.asarray(robot.link_samples.points)[::stride])
        self.dense = None if dense_samples is None else self._sample_set(*dense_samples)
        self._build_spheres()

    def _sample_set(self, frame_ids: np.ndarray, points: np.ndarray) -> LinkSampleSet:
        kin = self.kin
        frame_ids = np.asarray(frame_ids, dtype=int)
        local = np.asarray(points, dtype=float)
        joints, joint_points = kin.frame_points(frame_ids, local)
        groups = np.unique(joints)
        pts = joint_points.cpu().numpy()
        centres = np.stack([pts[joints == j].mean(axis=0) for j in groups])
        radii = np.array([np.linalg.norm(pts[joints == j] - c, axis=1).max()
                          for j, c in zip(groups, centres)])
        # samples on links no joint moves (a fixed arm's base) cannot be steered: not counted;
        # a floating base moves every link (its joint has no column in column_map)
        drives = np.abs(kin.column_map.cpu().numpy()).sum(axis=1) > 0
        drives |= np.array(kin.kinds) == FREE_FLYER
        moving = np.array([bool(np.any(kin.support[j] & drives)) for j in joints])
        contact_ids = [s.frame_id for s in self.surfaces]
        # links welded to a contact link (a pad body on its finger) are one rigid body with
        # it: they may touch as it does (but not the base, which a fixed jaw hangs on)
        welded = sorted({int(j) for j in self.surface_joint if kin.kinds[int(j)] != FREE_FLYER})
        on_contact = np.isin(frame_ids, contact_ids) | np.isin(joints, welded)
        device = kin.device
        return LinkSampleSet(
            frames=frame_ids, local=local, joints=joints,
            joints_t=torch.as_tensor(joints, device=device), points=joint_points,
            frames_t=torch.as_tensor(frame_ids, device=device), local_t=kin.tensor(local),
            group_joints=torch.as_tensor(groups, device=device),
            group_centres=kin.tensor(centres), group_radii=kin.tensor(radii),
            group=torch.as_tensor(np.searchsorted(groups, joints), device=device),
            static=torch.as_tensor(~moving, device=device),
            on_contact_link=torch.as_tensor(on_contact, device=device))

    # ----- self-collision model ---------------------------------------------------------
    def _build_spheres(self) -> None:
        robot, kin = self.robot, self.kin
        samples = robot.link_samples
        frames = np.asarray(samples.frame_ids)
        centres, radii, owner = [], [], []
        for f in np.unique(frames):
            pts = np.asarray(samples.points)[frames == f]
            extent = float(np.ptp(pts, axis=0).max()) if len(pts) > 1 else 0.0
            thickness = 2.0 * float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).min())
            c, r = fit_spheres(pts, int(np.clip(np.ceil(extent / max(thickness, 0.01)), 1, 8)))
            centres.append(c)
            radii.append(r)
            owner += [int(f)] * len(c)
        centres = np.concatenate(centres) if centres else np.zeros((0, 3))
        self.sphere_radii = kin.tensor(np.concatenate(radii) if radii else np.zeros(0))
        self.sphere_frames = np.array(owner, dtype=int)
        self.sphere_joints, self.sphere_points = kin.frame_points(self.sphere_frames, centres)
        self.sphere_joints_t = torch.as_tensor(self.sphere_joints, device=kin.device)
        # pairs of links the exact check tests (robot._collision_pairs: not adjacent, not
        # overlapping at rest nor in most random configurations)
        objs = robot.convex_model.geometryObjects      # the bodies _collision_pairs indexes
        link_pairs = {frozenset((objs[a].parentFrame, objs[b].parentFrame))
                      for a, b in robot._collision_pairs(True)}
        ia, ib = [], []
        for a, b in itertools.combinations(range(len(owner)), 2):
            if frozenset((owner[a], owner[b])) in link_pairs and owner[a] != owner[b]:
                ia.append(a)
                ib.append(b)
        self.pair_a = torch.as_tensor(np.array(ia, dtype=int), device=kin.device)
        self.pair_b = torch.as_tensor(np.array(ib, dtype=int), device=kin.device)

    # ----- residual pieces ----------------------------------------------------------------
    def _rows(self, poses: BatchPoses, config: BatchConfiguration, batch_index: torch.Tensor,
              joints: torch.Tensor, world: torch.Tensor, direction: torch.Tensor) -> torch.Tensor:
        """direction . d(world point)/d(tangent) [A, nv] for A points, each on row
        batch_index[a] fixed to joint joints[a]."""
        kin = self.kin
        lever = world[:, None, :] - poses.p[batch_index]                       # [A, J, 3]
        axes = poses.axes[batch_index]                                          # [A, J, 3]
        rot = torch.einsum("ajd,ajd->aj", torch.linalg.cross(lever, direction[:, None, :]
                                                            .expand_as(lever), dim=-1), axes)
        lin = torch.einsum("ajd,ad->aj", axes, direction)
        per_joint = rot * kin.is_revolute + lin * kin.is_prismatic              # [A, J]
        support = torch.as_tensor(kin.support, device=kin.device)[joints].to(kin.dtype)
        rows = (per_joint * support) @ kin.column_map                           # [A, nv]
        if kin.floating:
            rows[:, 0:3] = direction
            rows[:, 3:6] = torch.linalg.cross(world - config.base_t[batch_index], direction,
                                              dim=-1)
        return rows

    @staticmethod
    def _accumulate(H: torch.Tensor, g: torch.Tensor, batch_index: torch.Tensor,
                    rows: torch.Tensor, residual: torch.Tensor) -> None:
        H.index_add_(0, batch_index, rows[:, :, None] * rows[:, None, :])
        g.index_add_(0, batch_index, rows * residual[:, None])

    # ----- the search -------------------------------------------------------------------
    def solve(self, contacts: np.ndarray, normals: np.ndarray, env, seeds: Seeds,
              deadline: float | None = None) -> list[BatchCandidate]:
        """Optimise every seed row towards contacts [K, 3] with inward normals [K, 3]
        (world/object frame [m]) clear of `env` (object_sdf.EnvironmentSDF); the rows left
        after successive halving, best merit first. deadline (time.perf_counter() [s]): the
        caller's cap; the iterations stop there (the only way time changes the result)."""
        cfg, kin = self.config, self.kin
        K = len(contacts)
        B = len(seeds.qs)
        if B == 0:
            return []
        targets = kin.tensor(contacts)
        target_normals = kin.tensor(normals)
        state = kin.from_pinocchio(seeds.qs)
        assign = torch.as_tensor(np.array(seeds.assignments, dtype=int).reshape(B, K),
                                 device=kin.device)
        tips = torch.as_tensor(self.surface_tips, device=kin.device)
        link_idx = tips[assign]                                                 # [B, K]
        halving = dict(cfg.halving)
        samples = self.samples            # the dense ones once the finish begins
        contact_joint_np = self.surface_joint
        contact_joint = torch.as_tensor(contact_joint_np, device=kin.device)[assign]  # [B, K]
        need = None
        posing = seeds.pose_targets is not None
        if posing:
            pose_targets = kin.tensor(seeds.pose_targets)                       # [B, P, 3]
            pose_local = kin.tensor(seeds.pose_points)
            pose_joints = torch.full((len(seeds.pose_points),), int(seeds.pose_joint),
                                     device=kin.device)
        # per-row step scale: halved when a row's merit rose over its last step, regrown
        # by 1.5 when it fell (damps the oscillation of competing terms near convergence)
        trust = torch.ones(B, dtype=kin.dtype, device=kin.device)
        last_merit = torch.full((B,), np.inf, dtype=kin.dtype, device=kin.device)
        it, pruned, finish_end = 0, set(), None

        def select(keep):
            return (state.index(keep), assign[keep], link_idx[keep], contact_joint[keep],
                    trust[keep], last_merit[keep], pose_targets[keep] if posing else None)

        while True:
            B = state.batch
            poses = kin.forward(state)
            if posing and it < cfg.pose_iterations:
                H, g = self._pose_system(poses, state, pose_joints, pose_local, pose_targets)
                state = kin.retract(state, self._step(H, g, state, trust))
                it += 1
                continue
            if (finish_end is None and cfg.realign_from <= it < cfg.iterations - cfg.realign_until
                    and (it - cfg.realign_from) % cfg.realign_every == 0 and it not in pruned):
                link_idx = self._realign(poses, assign, target_normals, link_idx)
                need = None
            if need is None:
                need = self._sample_clearance(assign, link_idx, B, samples)     # [B, L]
            local_pts = self.surface_points[assign, link_idx]                   # [B, K, 3]
            local_nrm = self.surface_normals[assign, link_idx]
            tip_world = kin.points(poses, contact_joint, local_pts)             # [B, K, 3]
            error = tip_world - targets                                         # [B, K, 3]
            reach = torch.linalg.norm(error, dim=-1)                            # [B, K]
            b_idx, l_idx, world, d = self._near_samples(poses, env, need, cfg, samples)
            need_near = need[b_idx, l_idx]
            violation = need_near - d
            # depth below the contact-link floor counts from that floor (a touching pad: 0)
            depth = torch.zeros(B, dtype=kin.dtype, device=kin.device)
            if len(b_idx):
                depth = depth.scatter_reduce(0, b_idx, (need_near.clamp(max=0.0) - d)
                                             .clamp(min=0.0), reduce="amax")
            centres = gap = dist = None
            overlap = torch.zeros(B, dtype=kin.dtype, device=kin.device)
            if len(self.pair_a):
                centres = kin.points(poses, self.sphere_joints_t, self.sphere_points)
                gap = centres[:, self.pair_a] - centres[:, self.pair_b]         # [B, P, 3]
                dist = torch.linalg.norm(gap, dim=-1)
                pair_overlap = self.sphere_radii[self.pair_a] + self.sphere_radii[self.pair_b] - dist
                overlap = pair_overlap.amax(dim=1).clamp(min=0.0)
            # decisions on the current state: stop, or keep the best rows
            if deadline is not None and it > 0 and time.perf_counter() > deadline:
                break
            checking = finish_end is not None or (
                it >= cfg.check_from and (it - cfg.check_from) % cfg.check_every == 0)
            rank = reach.max(dim=1).values + 2.0 * depth + overlap
            if (it >= (cfg.iterations if finish_end is None else finish_end) or (
                    checking and int(self._feasible(reach, depth, overlap, cfg).sum())
                    >= min(cfg.enough, B))):
                # a row within one capped step of its contacts may still get there
                reaching = bool((reach.max(dim=1).values < cfg.reach_cap).any())
                if (finish_end is not None or self.dense is None or cfg.finish_iterations < 1
                        or not reaching):
                    break
                # the finish: the best rows go on, scored on the dense samples
                finish_end, samples = it + cfg.finish_iterations, self.dense
                keep = torch.argsort(rank, stable=True)[:cfg.finish_rows]
                state, assign, link_idx, contact_joint, trust, last_merit, pose_targets = \
                    select(keep)
                need, last_merit = None, torch.full_like(last_merit, np.inf)  # new terms
                continue                                     # the kept rows, evaluated anew
            if finish_end is None and it in halving and it not in pruned and B > halving[it]:
                pruned.add(it)
                keep = torch.argsort(rank, stable=True)[:halving[it]]
                need = need[keep]
                state, assign, link_idx, contact_joint, trust, last_merit, pose_targets = \
                    select(keep)
                continue                                     # the kept rows, evaluated anew
            H = torch.zeros(B, kin.nv, kin.nv, dtype=kin.dtype, device=kin.device)
            g = torch.zeros(B, kin.nv, dtype=kin.dtype, device=kin.device)
            # reach (3 rows per contact), errors capped per step
            capped = error * torch.clamp(cfg.reach_cap / reach.clamp(min=1e-12), max=1.0)[..., None]
            J_t = kin.jacobian(poses, contact_joint, tip_world, state.base_t)   # [B, K, 3, nv]
            Jr = J_t.reshape(B, 3 * K, kin.nv)
            H += Jr.transpose(1, 2) @ Jr
            g += torch.einsum("brc,br->bc", Jr, capped.reshape(B, 3 * K))
            merit = (error ** 2).sum(dim=(1, 2))      # unit weights: comparable over steps
            # pad orientation, decaying after pad_iterations
            w_pad = cfg.pad_weight * (0.5 ** max(0, it - cfg.pad_iterations))
            if w_pad > 1e-6:
                pad_world = kin.directions(poses, contact_joint, local_nrm)
                J_n = kin.direction_jacobian(poses, contact_joint, pad_world).reshape(B, 3 * K,
                                                                                    kin.nv)
                e_n = (pad_world - target_normals).reshape(B, 3 * K)
                H += w_pad ** 2 * (J_n.transpose(1, 2) @ J_n)
                g += w_pad ** 2 * torch.einsum("brc,br->bc", J_n, e_n)
            # penetration of link samples (object, plane, scene)
            w_pen = cfg.penetration_weight + (cfg.penetration_weight_final
                                              - cfg.penetration_weight) * min(
                                                  1.0, it / max(1, cfg.iterations - 1))
            active = violation > 0
            if active.any():
                rows_b, rows_l, rows_x = b_idx[active], l_idx[active], world[active]
                rows = self._rows(poses, state, rows_b, samples.joints_t[rows_l], rows_x,
                                  env.gradient(rows_x))
                # residual w (need - d): d(residual)/dq = -w grad . J
                self._accumulate(H, g, rows_b, -w_pen * rows, w_pen * violation[active])
                merit = merit.index_add(0, rows_b, violation[active] ** 2)
            # self-collision spheres (kept self_margin apart)
            if centres is not None:
                with_margin = pair_overlap + cfg.self_margin
                hit = with_margin > 0
                if hit.any():
                    hb, hp = torch.nonzero(hit, as_tuple=True)
                    u = gap[hb, hp] / dist[hb, hp].clamp(min=1e-9)[:, None]
                    sa, sb = self.pair_a[hp], self.pair_b[hp]
                    ra = self._rows(poses, state, hb, self.sphere_joints_t[sa], centres[hb, sa], u)
                    rb = self._rows(poses, state, hb, self.sphere_joints_t[sb], centres[hb, sb], u)
                    # residual w (r_a + r_b + m - |c_a - c_b|): gradient -w u.(J_a - J_b)
                    self._accumulate(H, g, hb, -cfg.self_weight * (ra - rb),
                                     cfg.self_weight * with_margin[hb, hp])
            trust = torch.where(merit > last_merit, 0.5 * trust, torch.clamp(1.5 * trust, max=1.0))
            trust = trust.clamp(min=1.0 / 64)
            last_merit = merit
            state = kin.retract(state, self._step(H, g, state, trust, merit))
            it += 1
        self.iterations_run = it
        return self._candidates(state, assign, link_idx, reach, depth, overlap)

    def _pose_system(self, poses, state, joints, local, targets):
        """Normal equations (H [B, nv, nv], g [B, nv]) of the hand-pose phase: the hand's
        root points to their per-row targets (errors capped like the reach)."""
        kin, cfg = self.kin, self.config
        world = kin.points(poses, joints, local)                                # [B, P, 3]
        error = world - targets
        norms = torch.linalg.norm(error, dim=-1, keepdim=True)
        capped = error * torch.clamp(cfg.pose_reach_cap / norms.clamp(min=1e-12), max=1.0)
        J = kin.jacobian(poses, joints, world, state.base_t).reshape(state.batch, -1, kin.nv)
        return J.transpose(1, 2) @ J, torch.einsum("brc,br->bc", J,
                                                    capped.reshape(state.batch, -1))

    @staticmethod
    def _feasible(reach, depth, overlap, cfg: BatchIKConfig) -> torch.Tensor:
        """[B] rows that reach and are clear with half the tolerances to spare (the exact
        checks that follow are stricter than the grid)."""
        return ((reach.max(dim=1).values < 0.5 * cfg.reach_tolerance)
                & (depth < 0.5 * cfg.penetration_tolerance) & (overlap <= 0))

    def _near_samples(self, poses: BatchPoses, env, need: torch.Tensor, cfg: BatchIKConfig,
                      samples: LinkSampleSet):
        """(rows [A], samples [A], world [A, 3], d [A]) of the counted samples on links
        whose bounding sphere reaches the object or an obstacle."""
        kin = self.kin
        centres = kin.points(poses, samples.group_joints, samples.group_centres)  # [B, G, 3]
        near = env.near(centres, samples.group_radii + cfg.clearance)           # [B, G]
        mask = near[:, samples.group] & torch.isfinite(need)                    # [B, L]
        b_idx, l_idx = torch.nonzero(mask, as_tuple=True)
        world = kin.points_at(poses, b_idx, samples.joints_t[l_idx], samples.points[l_idx])
        return b_idx, l_idx, world, env.value(world)

    def _sample_clearance(self, assign, link_idx, B, samples: LinkSampleSet) -> torch.Tensor:
        """[B, L] how far outside each sample must end: contact_link_clearance on every
        contact link (an unassigned fingertip may touch, as a mimic finger beside an
        assigned one must), -inf (not counted) near the assigned contact points,
        clearance elsewhere."""
        cfg, kin = self.config, self.kin
        L = len(samples)
        need = torch.where(samples.on_contact_link[None].expand(B, L),
                           torch.full((B, L), cfg.contact_link_clearance, dtype=kin.dtype,
                                      device=kin.device),
                           torch.full((B, L), cfg.clearance, dtype=kin.dtype,
                                      device=kin.device))
        need = torch.where(samples.static[None].expand(B, L),
                           torch.full_like(need, -np.inf), need)
        frames, local = samples.frames_t, samples.local_t
        for k in range(assign.shape[1]):
            frame_of = self.surface_frame[assign[:, k]]                         # [B]
            on_link = frames[None, :] == frame_of[:, None]                      # [B, L]
            point = self.surface_link_points[assign[:, k], link_idx[:, k]]      # [B, 3]
            near = torch.linalg.norm(local[None] - point[:, None], dim=-1) < \
                cfg.contact_exclusion_radius
            need = torch.where(on_link & near, torch.full_like(need, -np.inf), need)
        return need

    def _realign(self, poses: BatchPoses, assign: torch.Tensor, target_normals: torch.Tensor,
                 current: torch.Tensor | None = None) -> torch.Tensor:
        """[B, K] surface point per contact: where the assigned link touches first when it
        approaches along the contact's inward normal n, i.e. its support point (furthest
        along n) among its surface points that face the object (normal . n > cos 75 deg).
        No other point of that link is then deeper than the contact (a flat pad tilted
        against the surface touches with its edge, a rounded tip with the point facing n)."""
        kin = self.kin
        joints = torch.as_tensor(self.surface_joint, device=kin.device)[assign]  # [B, K]
        R = poses.R[torch.arange(assign.shape[0], device=kin.device)[:, None], joints]
        pts = torch.einsum("bkij,bkmj->bkmi", R, self.surface_points[assign])   # rotated
        nrm = torch.einsum("bkij,bkmj->bkmi", R, self.surface_normals[assign])
        facing = torch.einsum("bkmi,ki->bkm", nrm, target_normals) > FACING_COS
        facing = facing & self.surface_valid[assign]
        support = torch.einsum("bkmi,ki->bkm", pts, target_normals)
        support = torch.where(facing, support, torch.full_like(support, -np.inf))
        best = support.argmax(dim=-1)
        if current is not None:   # move only for a real gain (no flipping between ties)
            now = torch.gather(support, 2, current[..., None])[..., 0]
            gain = torch.gather(support, 2, best[..., None])[..., 0] - now
            best = torch.where(torch.isfinite(now) & (gain < REALIGN_GAIN), current, best)
        # a link facing away entirely keeps its best-facing point
        none = ~facing.any(dim=-1)
        if none.any():
            score = torch.einsum("bkmi,ki->bkm", nrm, target_normals)
            score = torch.where(self.surface_valid[assign], score, torch.full_like(score, -2.0))
            best = torch.where(none, score.argmax(dim=-1), best)
        return best

    def _step(self, H: torch.Tensor, g: torch.Tensor, state: BatchConfiguration,
              trust: torch.Tensor | None = None,
              residual2: torch.Tensor | None = None) -> torch.Tensor:
        """Damped Gauss-Newton step [B, nv], joints at a limit frozen when the step would
        push them past it, scaled into the per-step bounds."""
        kin, cfg = self.kin, self.config
        nv = kin.nv
        eye = torch.eye(nv, dtype=kin.dtype, device=kin.device)
        if residual2 is None:
            residual2 = torch.full((H.shape[0],), 1e-4, dtype=kin.dtype, device=kin.device)
        # Levenberg-Marquardt damping proportional to the row's residual norm (Fan & Yuan
        # 2005): large far from a solution, vanishing near one (quadratic convergence)
        lam = cfg.damping * torch.sqrt(residual2.clamp(min=0.0)) + 1e-9
        A = H + lam[:, None, None] * eye
        step = -torch.linalg.solve(A, g)
        off = kin.base_offset
        theta = state.theta
        at_low = (theta <= kin.theta_lower + 1e-9) & (step[:, off:] < 0)
        at_high = (theta >= kin.theta_upper - 1e-9) & (step[:, off:] > 0)
        frozen = at_low | at_high
        if frozen.any():
            mask = torch.ones(H.shape[0], nv, dtype=kin.dtype, device=kin.device)
            mask[:, off:] = (~frozen).to(kin.dtype)
            A2 = A * mask[:, :, None] * mask[:, None, :] + torch.diag_embed(1 - mask)
            step = -torch.linalg.solve(A2, g * mask) * mask
        limits = torch.full((nv,), cfg.joint_step, dtype=kin.dtype, device=kin.device)
        if kin.floating:
            limits[0:3] = cfg.base_translation_step
            limits[3:6] = cfg.base_rotation_step
        if trust is not None:
            limits = limits * trust[:, None]
        ratio = (step.abs() / limits).amax(dim=1).clamp(min=1.0)
        return step / ratio[:, None]

    def _candidates(self, state, assign, link_idx, reach, depth, overlap
                    ) -> list[BatchCandidate]:
        """The rows as BatchCandidates, best merit first (reach error [B, K], depth [B] and
        sphere overlap [B] of the final state)."""
        merit = reach.max(dim=1).values + 2.0 * depth + overlap
        order = torch.argsort(merit, stable=True).cpu().numpy()
        qs = self.kin.to_pinocchio(state)
        out = []
        assign_np, link_np = assign.cpu().numpy(), link_idx.cpu().numpy()
        for b in order:
            surfaces = [self.surfaces[f] for f in assign_np[b]]
            points = np.array([s.points[m] for s, m in zip(surfaces, link_np[b])])
            normals_l = np.array([s.normals[m] for s, m in zip(surfaces, link_np[b])])
            out.append(BatchCandidate(q=qs[b], assignment=tuple(int(a) for a in assign_np[b]),
                                      link_points=points, link_normals=normals_l,
                                      reach_error=reach[b].cpu().numpy(),
                                      penetration=float(depth[b]),
                                      self_overlap=float(overlap[b]), merit=float(merit[b])))
        return out


def with_seeds(config: BatchIKConfig, seeds: int) -> BatchIKConfig:
    """The config with another first-batch size (halving targets capped to it)."""
    return replace(config, seeds=seeds,
                   halving=tuple((it, min(keep, seeds)) for it, keep in config.halving))
