"""The pipeline's stages one call at a time: the synthesis loop (synthesis_loop.py) runs
over these in process (pipeline.InProcessBackend), and the distributed nodes call them one
service at a time (nodes/distributed.RosBackend).
  bounded_cloud      the seeded subsample of clouds above max_points, smoothed, and its
                     depth noise (penetration_limit: the acceptance margin it needs)
  ProposalStage      decide_region_sets + initializer.propose over the feasible sets, best
                     margin first, one shared seeded rng (so the first P proposals are the
                     ones the in-process loop draws first, whatever P is)
  refine_stage       refine() with the pipeline's RefineConfig (mu)
  planning_mu        the friction coefficient refine_stage plans in (mu x (1 - margin)):
                     region sets are decided in the same cones
  IKStage            the batched search (batch_ik, BATCH_IK / BATCH_IK_ARM work), the
                     exact checks the pipeline accepts results with (dense surface against
                     the cloud, VERIFY_SAMPLING / penetration_limit; coal self-collision;
                     obstacles) and the paper's null-space step (push_out) as polish; a
                     fixed-base arm falls back to the paper's IK (solve_contact_ik)
  adapted_contacts   where the contacts move after a failed IK (its best clear row)
  further_failure    which of two failures got further down the pipeline (the status
                     reported when nothing succeeds)
Deadlines (issue #23): every stage function takes an optional `deadline`
(perception.deadline.Deadline) and raises errors.Timeout, naming its stage, once it passes.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import replace
from typing import Sequence

import numpy as np
import torch

from unicontact_perception.deadline import Deadline, check_deadline
from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud, smoothing
from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
from unicontact_perception.segmentation import Regions

from .proposals.hand_templates import best_templates, hand_templates
from .ik.batch import BatchCandidate, BatchContactIK, BatchIKConfig
from .ik.batch_seeds import fixed_seeds, floating_seeds
from .ik.config import PIPELINE_IK
from .ik.solver import (IKConfig, IKResult, PotentialField, default_collisions, push_out,
                        solve_contact_ik)
from .ik.object_sdf import (EnvironmentSDF, Obstacles, approachable, obstacle_depth, object_sdf,
                            robot_reach)
from .proposals.initializers import make_initializer
from .refine.trust_region import RefineConfig, RefineResult, RegionSurfaces, refine
from .refine.config import check_friction_margin
from .robots import LinkSamples, RobotModel, load_robot
from .robots.catalog import bundled_specs
from .robots.samples import SamplingConfig, link_samples

# Acceptance: the IK's own samples are ~6 mm apart (fast); before a result is returned the
# whole robot surface, sampled ~1.5 mm apart, must be outside the cloud by this much [m].
VERIFY_SAMPLING = SamplingConfig(link_density=1.0 / 2.5e-6, min_per_body=60, max_per_body=3000)
VERIFY_PENETRATION = 1.2e-3
# ... less this many times the cloud's depth noise (object_cloud.smoothing): the smoothed
# surface is itself off the object (docs/tuning.md).
NOISE_MARGIN = 0.75
NOISY_FLOOR = 0.8e-3   # [m] the limit never drops below this (noise estimates inflated by
# a small object's curvature)


# The batched search (ik/batch.py): floating hands optimise 64 rows (the hand's own pose
# is free), fixed-base arms 96 (random arm starts converge less often); VERIFY_CANDIDATES
# of the best rows are checked exactly.
BATCH_IK = BatchIKConfig()
BATCH_IK_ARM = BatchIKConfig(seeds=48, iterations=45, halving=((16, 16), (28, 4)),
                             check_from=16)
VERIFY_CANDIDATES = 3

# Adaptation (synthesis_loop.py): the refinement from contacts moved to where the robot reaches
# keeps them near there (a small trust region), so they stay reachable.
ADAPT_REFINE = RefineConfig(s0=0.003, s_max=0.005)
ADAPT_SNAP = 0.015  # [m] a fingertip farther than this from its region's surface: no move

# Which failure got furthest decides the status when nothing succeeds.
FAILURE_ORDER = ("INFEASIBLE_WRENCH", "OPTIMIZATION_FAILED", "NO_IK_SOLUTION")


def no_proposal_failure(num_sets: int | None, init: str) -> tuple[str, str, str]:
    """(status, message, failed stage) when the initializer proposed nothing for any of
    the (num_sets, None: unknown number of) wrench-feasible region sets: the wrench is
    possible, this hand is not (the heuristic's misfit and depth limits)."""
    sets = "the feasible region sets" if num_sets is None else \
        f"the {num_sets} feasible region set(s)"
    return ("NO_IK_SOLUTION", f"the {init or 'default'} initializer proposed no contacts in "
            f"{sets}: none fits the hand", "initialization")


def further_failure(status: str, message: str, new_status: str, new_message: str
                    ) -> tuple[str, str]:
    """Keep whichever failure (status, message) got further down the pipeline."""
    if FAILURE_ORDER.index(new_status) >= FAILURE_ORDER.index(status):
        return new_status, new_message
    return status, message


@functools.lru_cache(maxsize=64)
def _default_locks(robot: str) -> tuple[tuple[str, float], ...]:
    spec = bundled_specs().get(robot)
    return tuple(sorted((spec.locked_joints if spec else {}).items()))


def locked_joints(robot: str, contact_frames, overrides: dict[str, float] | None) -> dict[str, float]:
    """The joints a bundled robot's YAML locks (not their mimic followers, which follow),
    at `overrides` where given (MOVO: the measured torso / head), else at their defaults:
    one canonical key for cached models. Non-bundled robots: {} (their sidecar applies)."""
    load_robot(robot, list(contact_frames) or None)  # UnknownRobot / RobotModelError early
    lockable = {k: float(v) for k, v in _default_locks(robot)}
    lockable.update({k: float(v) for k, v in (overrides or {}).items() if k in lockable})
    return lockable


def bounded_cloud(cloud: ObjectCloud, config, seed: int) -> tuple[ObjectCloud, float]:
    """(the cloud the pipeline works on, its depth noise [m]) for config (a
    SynthesisConfig): a seeded uniform subsample when it has more than config.max_points
    points, with its depth noise smoothed (object_cloud.smoothing,
    config.smooth_neighbours; 0 = off, noise then 0). InvalidInput above
    config.reject_points."""
    n = cloud.num_points
    if n > config.reject_points:
        raise InvalidInput(f"object cloud has {n} points; more than {config.reject_points} "
                           "is refused (downsample it first)", n=n)
    if n > config.max_points:
        keep = np.sort(np.random.default_rng(seed).choice(n, config.max_points, replace=False))
        cloud = replace(cloud, points=cloud.points[keep], normals=cloud.normals[keep])
    if config.smooth_neighbours > 1:
        return smoothing(cloud, config.smooth_neighbours)
    return cloud, 0.0


def points_on_surface(config, noise: float) -> bool:
    """Whether the cloud bounded_cloud returned with this depth noise [m] lies on the
    surface: smoothing (config.smooth_neighbours > 1) measured its noise and found none.
    Normals estimated from such points are off only by what the sampling cannot resolve
    (RegionSurfaces.normal_uncertainty)."""
    return config.smooth_neighbours > 1 and noise == 0.0


def penetration_limit(noise: float) -> float:
    """Deepest robot point [m] the pipeline accepts inside a cloud of this depth noise [m]
    (VERIFY_PENETRATION less NOISE_MARGIN x noise, never below NOISY_FLOOR)."""
    if noise <= 0.0:
        return VERIFY_PENETRATION
    return max(NOISY_FLOOR, VERIFY_PENETRATION - NOISE_MARGIN * float(noise))


class ProposalStage:
    """Feasible region sets and initializer proposals; initializers built once per
    (name, robot) and kept (a network loads its weights once)."""

    def __init__(self, max_region_sets: int, proposals_per_set: int) -> None:
        self.max_region_sets, self.proposals_per_set = max_region_sets, proposals_per_set
        self._initializers: dict[tuple, object] = {}
        self._lock = threading.Lock()

    def initializer(self, name: str, robot: str):
        key = (name, robot)
        with self._lock:
            if key not in self._initializers:
                model = load_robot(robot) if robot else None
                self._initializers[key] = make_initializer(name, model)
            return self._initializers[key]

    def propose(self, cloud: ObjectCloud, regions: Regions, wrench: np.ndarray, robot: str,
                K: int, mu: float, seed: int, init: str, max_proposals: int,
                deadline: Deadline | None = None):
        """([(RegionSet, proposal [K] cloud indices)] in trial order, number of feasible
        sets, {region_sets, initialization} [ms]). At most max_proposals pairs."""
        if K < 1:
            raise InvalidInput(f"number of contacts K must be >= 1, got {K}", K=K)
        initializer = self.initializer(init, robot)
        t0 = time.perf_counter()
        feasible = feasible_region_sets(cloud, regions, wrench, K, mu, seed,
                                        self.max_region_sets, deadline=deadline)
        t1 = time.perf_counter()
        out = []
        for pair in iter_proposals(initializer, cloud, regions, feasible, wrench,
                                   self.proposals_per_set, np.random.default_rng(seed),
                                   deadline):
            if len(out) >= max_proposals:
                break
            out.append(pair)
        t2 = time.perf_counter()
        return out, len(feasible), {"region_sets": (t1 - t0) * 1e3,
                                    "initialization": (t2 - t1) * 1e3}


def feasible_region_sets(cloud: ObjectCloud, regions: Regions, wrench: np.ndarray, K: int,
                         mu: float, seed: int, max_sets: int,
                         config: RegionSetConfig | None = None,
                         deadline: Deadline | None = None) -> list:
    """The feasible RegionSets of K regions (eq. 1), best margin first, at most max_sets."""
    set_cfg = replace(config or RegionSetConfig(), num_contacts=K, mu=mu, seed=seed)
    decisions = decide_region_sets(cloud, regions, wrench, set_cfg, com=cloud.com,
                                   deadline=deadline)
    return [s for s in decisions.top(max_sets) if s.feasible]


def iter_proposals(initializer, cloud: ObjectCloud, regions: Regions, feasible: list,
                   wrench: np.ndarray, per_set: int, rng: np.random.Generator,
                   deadline: Deadline | None = None):
    """(RegionSet, proposal [K] indices) in trial order: each feasible set's proposals,
    drawn lazily from one shared rng (the same sequence whoever consumes it); Timeout
    (stage initialization) once `deadline` passes."""
    for region_set in feasible:
        check_deadline(deadline, "initialization")
        for proposal in initializer.propose(cloud, regions, region_set.regions, wrench,
                                            per_set, rng):
            yield region_set, np.asarray(proposal, dtype=np.int64)


def adapted_contacts(robot: RobotModel, ik: IKResult, contact_indices: np.ndarray,
                     surfaces: RegionSurfaces, labels: np.ndarray) -> np.ndarray | None:
    """Cloud indices [K] of the points, in each contact's own region, nearest to where the
    failed IK's best collision-free row (IKResult.clear_q) put the links' contact points
    (the paper's interleave: the contacts follow the robot); None without such a row, when
    a link point is more than ADAPT_SNAP off its region's surface, or nothing would move.
    contact_indices [K]: the refined contacts' cloud indices (RefineResult.contact_indices)
    in the cloud `surfaces` and `labels` are of."""
    contact_indices = np.asarray(contact_indices, dtype=np.int64)
    if ik.clear_q is None or len(ik.clear_assignment) != len(contact_indices):
        return None
    frames = [robot.contact_surfaces[name].frame_id for name in ik.clear_assignment]
    tips = robot.point_positions(ik.clear_q, frames, ik.clear_link_points)
    out = []
    for tip, index in zip(tips, contact_indices):
        moved = surfaces.nearest(int(labels[index]), tip)
        if np.linalg.norm(surfaces.points[moved] - tip) > ADAPT_SNAP:
            return None
        out.append(moved)
    out = np.asarray(out, dtype=np.int64)
    return None if np.array_equal(out, contact_indices) else out


def contact_cloud(cloud: ObjectCloud, obstacles: Obstacles | None,
                  approach_distance: float) -> ObjectCloud:
    """The points of `cloud` that may be contacts: those a fingertip can approach along
    their normal clear of the obstacles (object_sdf.approachable); the whole cloud
    without obstacles. The robot still avoids the whole cloud. Fewer than 3 points left:
    InvalidInput naming the scene."""
    keep = approachable(cloud.points, cloud.normals, obstacles, approach_distance)
    if keep.all():
        return cloud
    if keep.sum() < 3:
        raise InvalidInput(f"only {int(keep.sum())} of {cloud.num_points} object points can "
                           f"be approached from {approach_distance} m out clear of the scene "
                           "(support plane, obstacles)", approachable=int(keep.sum()))
    return replace(cloud, points=cloud.points[keep], normals=cloud.normals[keep])


def _stage_refine_config(mu: float, config: RefineConfig | None,
                         max_normal_force: float | None = None,
                         friction_margin: float | None = None) -> RefineConfig:
    """`config` (default RefineConfig()) with mu, and f_max / friction_margin replaced
    where given (the margin's range checked)."""
    cfg = replace(config or RefineConfig(), mu=mu)
    if max_normal_force is not None:
        cfg = replace(cfg, f_max=float(max_normal_force))
    if friction_margin is not None:
        cfg = replace(cfg, friction_margin=check_friction_margin(friction_margin))
    return cfg


def planning_mu(mu: float, friction_margin: float | None = None,
                config: RefineConfig | None = None) -> float:
    """The friction coefficient of the cones refine_stage plans the forces in (mu x (1 -
    friction_margin) in the config's error-tolerance mode; the config's margin when None).
    Region sets are decided in the same cones: a set that only the full cone makes
    feasible cannot be refined to a plan."""
    return _stage_refine_config(mu, config, friction_margin=friction_margin).mu_opt


def no_region_set_message(K: int, num_regions: int, mu: float, mu_plan: float) -> str:
    """The INFEASIBLE_WRENCH message when no set of K regions can produce the wrench in
    the planning cones (the same text in process and from inference_node)."""
    cones = f"mu={mu:g}" if abs(mu_plan - mu) < 1e-12 else \
        f"mu={mu:g}, forces planned in mu x (1 - friction_margin) = {mu_plan:.3g}"
    return f"no set of {K} contact regions can produce the wrench (S={num_regions}, {cones})"


def refine_stage(cloud: ObjectCloud, labels: np.ndarray, indices: np.ndarray, wrench, mu: float,
                 surfaces: RegionSurfaces | None = None,
                 config: RefineConfig | None = None,
                 deadline: Deadline | None = None,
                 max_normal_force: float | None = None,
                 friction_margin: float | None = None) -> RefineResult:
    """The pipeline's refinement of one proposal (raises OptimizationFailed like refine).
    max_normal_force [N]: the most a contact may press (the hand's limit), replacing the
    config's f_max when given; friction_margin: forces planned in the cones of
    mu x (1 - friction_margin), replacing the config's when given."""
    cfg = _stage_refine_config(mu, config, max_normal_force, friction_margin)
    return refine(cloud.points, cloud.normals, labels, np.asarray(indices, dtype=np.int64),
                  np.asarray(wrench, dtype=float), cloud.com, cfg, surfaces=surfaces,
                  deadline=deadline)


class GridPenetration:
    """The potential field's `points` and `penetration(query)` read from the batch's grid
    (object_sdf.EnvironmentSDF): the seed ranking of ik_seeds.floating_candidates at a
    fraction of the exact field's cost."""

    def __init__(self, env: EnvironmentSDF, field: PotentialField) -> None:
        self.env, self.points = env, field.points

    def penetration(self, query: np.ndarray) -> float:
        if len(query) == 0:
            return 0.0
        d = self.env.value(torch.as_tensor(np.asarray(query, dtype=float)))
        return max(0.0, float(-d.min()))


class IKStage:
    """Collision-free IK for one robot model, accepted as the pipeline accepts it.

    Two solvers in turn, each result checked exactly (pinocchio reach, the dense robot
    surface against the cloud's potential field (penetration_limit), coal self-collision,
    obstacles), a result that reaches but is a little inside or overlapping polished by
    the paper's null-space step (ik.push_out: fingertips held, dense samples pushed out,
    bodies separated) and checked again:
      1. the paper's two-stage IK (ik.solve_contact_ik), seeded with the hand templates:
         cheap, and on convex objects it solves most attempts (docs/benchmarks.md);
      2. when it fails, the batched search (batch_ik.BatchContactIK: BATCH_IK's seeds x
         iterations, fixed work, finished on the dense samples of the exact check), whose
         best VERIFY_CANDIDATES rows are checked: it solves the attempts the first cannot
         (concave objects, tight clearances).
    """

    def __init__(self, robot: RobotModel, config: IKConfig = PIPELINE_IK,
                 batch: BatchIKConfig | None = None) -> None:
        self.robot, self.config = robot, config
        contact_ids = {s.frame_id for s in robot.contact_surfaces.values()}
        self._verify = LinkSamples(*link_samples(robot.model, robot.collision_model,
                                                 contact_ids, VERIFY_SAMPLING))
        # the scene check is the motion's (as unicontact_control's): links that never move
        # (a fixed arm's base, torso, head) are where they are, wherever the table is
        self._moving = np.array([robot.model.frames[int(f)].parentJoint > 0
                                 for f in self._verify.frame_ids], dtype=bool)
        self._templates = hand_templates(robot) if robot.floating_base else None
        self.batch_config = batch or (BATCH_IK if robot.floating_base else BATCH_IK_ARM)
        self._batch = BatchContactIK(robot, self.batch_config,
                                     dense_samples=(self._verify.frame_ids, self._verify.points))
        self._ignored = default_collisions(robot)
        stride = max(1, config.avoidance_stride)
        self._rank_samples = (robot.link_samples.frame_ids[::stride],
                              robot.link_samples.points[::stride])
        self._env_key: tuple[PotentialField, Obstacles | None] | None = None
        self._env: EnvironmentSDF | None = None

    def environment(self, field: PotentialField, obstacles: Obstacles | None = None
                    ) -> EnvironmentSDF:
        """The grid signed distance of this cloud (and obstacles), built once per field."""
        # keyed by the objects themselves, held: an id() could be a freed field's
        key = self._env_key
        if key is None or key[0] is not field or key[1] is not obstacles or self._env is None:
            grid = object_sdf(field)
            box = None
            if obstacles is not None and len(obstacles.points):
                reach = robot_reach(self.robot)
                box = (field.points.min(axis=0) - reach, field.points.max(axis=0) + reach)
            self._env = EnvironmentSDF(grid, obstacles, box)
            self._env_key = (field, obstacles)
        return self._env

    def solve(self, positions: np.ndarray, normals: np.ndarray, field: PotentialField,
              seed: int, time_left: float | None = None,
              max_penetration: float = VERIFY_PENETRATION, *,
              obstacles: Obstacles | None = None, seed_q: np.ndarray | None = None,
              warm: Sequence[np.ndarray] = ()):
        """(IKResult, failure message or ''): '' = accepted. seed: the pipeline's
        seed + attempt number (seeds the filled-in batch rows); time_left [s]: the caller's
        cap (the batch stops early past it; the result does not otherwise depend on time);
        max_penetration [m]: the acceptance limit (penetration_limit of the cloud's noise);
        obstacles: the scene to stay clear of; seed_q: the measured state (fixed-base
        arms); warm: configurations [nq] to seed from (an earlier round's best). The
        result's max_penetration is the dense surface's depth inside the cloud."""
        start = time.perf_counter()
        positions = np.asarray(positions, dtype=float)
        normals = np.asarray(normals, dtype=float)
        rng = np.random.default_rng(seed)
        deadline = None if time_left is None else start + max(time_left, 1e-3)
        joint_seeds = (best_templates(self._templates, positions, normals)
                       if self._templates is not None else [])
        best = self._paper_ik(positions, normals, field, rng, seed_q, joint_seeds,
                              max_penetration, obstacles, deadline)
        if not best[2]:
            return replace(best[1], time_ms=(time.perf_counter() - start) * 1e3), ""
        env = self.environment(field, obstacles)   # the batch's grid: built only when needed
        count = self.batch_config.seeds
        if self.robot.floating_base:
            seeds = floating_seeds(self.robot, self._templates, positions, normals,
                                   GridPenetration(env, field), count, rng,
                                   body_samples=self._rank_samples, extra=warm)
        else:
            seeds = fixed_seeds(self.robot, positions, normals, count, rng, seed_q=seed_q,
                                extra=warm)
        rows = self._batch.solve(positions, normals, env, seeds, deadline=deadline)
        for i, row in enumerate(rows[:VERIFY_CANDIDATES]):
            rank, ik, failure = self._accept(row, positions, normals, field, env,
                                             max_penetration, obstacles, polish=i < 2)
            if not failure:
                return replace(ik, time_ms=(time.perf_counter() - start) * 1e3), ""
            if rank > best[0]:
                best = (rank, ik, failure)
        _, ik, failure = best
        clear = [r for r in rows if r.penetration < self.batch_config.penetration_tolerance
                 and r.self_overlap <= 0]
        if clear:
            row = min(clear, key=lambda r: float(r.reach_error.max()))
            ik = replace(ik, clear_q=row.q, clear_link_points=row.link_points,
                         clear_assignment=tuple(self.robot.contact_frames[a]
                                                for a in row.assignment))
        return replace(ik, time_ms=(time.perf_counter() - start) * 1e3), failure

    def _paper_ik(self, positions, normals, field, rng, seed_q, joint_seeds, limit,
                  obstacles, deadline):
        """(rank, IKResult, failure message or '') of the paper's two-stage IK (ik/solver.py),
        seeded with `joint_seeds` (hand templates) and the measured state, checked exactly
        as a batch row is (with the polish)."""
        config = self.config
        if deadline is not None:
            config = replace(config, time_budget_s=max(deadline - time.perf_counter(), 1e-3))
        ik = solve_contact_ik(self.robot, positions, normals, config=config, seed_q=seed_q,
                              rng=rng, field=field, joint_seeds=joint_seeds)
        if not ik.success:
            reach = float(np.max(ik.reach_error)) if len(ik.reach_error) else np.inf
            return (0, -reach), ik, f"IK failed: {ik.failure_reason}: {ik.message}"
        row = BatchCandidate(q=ik.q, assignment=tuple(self.robot.contact_frames.index(name)
                                                      for name in ik.assignment),
                             link_points=ik.link_points, link_normals=np.zeros_like(
                                 ik.link_points), reach_error=ik.reach_error,
                             penetration=np.nan, self_overlap=0.0, merit=0.0)
        return self._accept(row, positions, normals, field, None, limit, obstacles)

    def _accept(self, row: BatchCandidate, positions, normals, field, env, limit, obstacles,
                polish: bool = True):
        """(rank, IKResult, failure message or '') of one batch row after the exact checks
        and, where needed and `polish`, the polish (only the best row gets it: the next
        rows are the alternatives, not more work on the same configuration)."""
        robot, config = self.robot, self.config
        frames = [robot.contact_surfaces[robot.contact_frames[a]].frame_id
                  for a in row.assignment]
        reach = np.linalg.norm(robot.point_positions(row.q, frames, row.link_points)
                               - positions, axis=1)
        names = tuple(robot.contact_frames[a] for a in row.assignment)
        start = time.perf_counter()
        if reach.max() >= config.reach_tolerance:
            ik = self._result(row.q, names, row.link_points, reach, np.nan, "unreachable",
                              f"contacts not reached: worst error {reach.max() * 1e3:.2f} mm",
                              start)
            return (0, -float(reach.max())), ik, f"IK failed: unreachable: {ik.message}"
        q = row.q
        depth, pairs, blocked = self._exact(q, field, obstacles)
        if polish and (depth > limit or pairs or blocked > 0):
            ik = self._result(q, names, row.link_points, reach, depth, None, "ok", start)
            pushed = push_out(robot, ik, positions, normals, field, self._verify, config)
            if pushed is not None:
                d2, p2, b2 = self._exact(pushed.q, field, obstacles)
                if (len(p2), max(d2 - limit, 0) + max(b2, 0)) < (len(pairs), max(
                        depth - limit, 0) + max(blocked, 0)):
                    q, depth, pairs, blocked = pushed.q, d2, p2, b2
                    reach = pushed.reach_error
        if depth > limit or blocked > 0:
            where = (f"{depth * 1e3:.1f} mm inside the object (limit {limit * 1e3:.1f} mm)"
                     if depth > limit else f"{blocked * 1e3:.1f} mm into the scene")
            ik = self._result(q, names, row.link_points, reach, depth, "collision",
                              f"robot {where}", start)
            return (2, -max(depth - limit, blocked)), ik, f"robot {where}"
        if pairs:
            message = f"self-collision between {', '.join('/'.join(p) for p in pairs)}"
            ik = self._result(q, names, row.link_points, reach, depth, "self_collision",
                              message, start, pairs)
            return (3, -len(pairs)), ik, f"IK failed: self_collision: {message}"
        return (4, 0.0), self._result(q, names, row.link_points, reach, depth, None, "ok",
                                      start), ""

    def _exact(self, q, field, obstacles) -> tuple[float, tuple, float]:
        """(dense depth in the cloud [m], self-colliding link pairs, depth into the
        obstacles [m] (<= 0: clear))."""
        world = self.robot.point_positions(q, self._verify.frame_ids, self._verify.points)
        depth = field.penetration(world)
        pairs = tuple(p for p in self.robot.self_collisions(q) if p not in self._ignored)
        blocked = (obstacle_depth(obstacles, world[self._moving])
                   if obstacles is not None and self._moving.any() else 0.0)
        return depth, pairs, blocked

    def _result(self, q, names, link_points, reach, depth, reason, message, start,
                pairs=()) -> IKResult:
        position, orientation = self.robot.base_pose(q)
        return IKResult(
            success=reason is None, q=np.asarray(q, dtype=float),
            base_position=np.asarray(position, dtype=float),
            base_orientation_xyzw=np.asarray(orientation, dtype=float),
            joint_positions=self.robot.joint_positions(q), assignment=tuple(names),
            link_points=np.asarray(link_points, dtype=float).copy(),
            reach_error=np.asarray(reach, dtype=float),
            max_penetration=float(depth) if np.isfinite(depth) else float("nan"),
            iterations=(self._batch.iterations_run, 0),
            time_ms=(time.perf_counter() - start) * 1e3, failure_reason=reason,
            attempts=1, self_collisions=tuple(pairs), stage_one_q=np.asarray(q, dtype=float),
            message=message)
