"""The pipeline's stages one call at a time: ContactSynthesizer.synthesize (pipeline.py)
runs its loop over these, and the distributed nodes call them one service at a time.
  bounded_cloud      the seeded subsample of clouds above max_points, smoothed, and its
                     depth noise (penetration_limit: the acceptance margin it needs)
  ProposalStage      decide_region_sets + initializer.propose over the feasible sets, best
                     margin first, one shared seeded rng (so the first P proposals are the
                     ones the in-process loop draws first, whatever P is)
  refine_stage       refine() with the pipeline's RefineConfig (mu, friction margin)
  IKStage            solve_contact_ik with PIPELINE_IK, the hand templates as joint seeds
                     and the dense-surface penetration check (VERIFY_SAMPLING /
                     penetration_limit, after push_out) the pipeline accepts results with
  further_failure    which of two failures got further down the pipeline (the status
                     reported when nothing succeeds)
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import replace

import numpy as np

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud, smoothing
from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
from unicontact_perception.segmentation import Regions

from .hand_templates import best_templates, hand_templates
from .ik import IKConfig, PotentialField, push_out, solve_contact_ik
from .initializers import make_initializer
from .refine import RefineConfig, RefineResult, RegionSurfaces, refine
from .refine_config import DEFAULT_FRICTION_MARGIN, planning_mu
from .robots import LinkSamples, RobotModel, load_robot
from .robots.catalog import bundled_specs
from .robots.samples import SamplingConfig, link_samples

# Acceptance: the IK's own samples are ~6 mm apart (fast); before a result is returned the
# whole robot surface, sampled ~1.5 mm apart, must be outside the cloud by this much [m].
VERIFY_SAMPLING = SamplingConfig(link_density=1.0 / 2.5e-6, min_per_body=60, max_per_body=3000)
VERIFY_PENETRATION = 1.2e-3
# ... less this many times the cloud's depth noise (object_cloud.smoothing): the smoothed
# surface is itself off the object (a 1.20 mm reading was 2.02 mm deep in the true shape on
# a Kinect-like cloud of 0.58 mm noise; the interfaces.md limit is 2 mm). 0.75 refuses that
# case; 1.5 cost 4-5 of 16 single-view bench tasks on the Allegros, 0.75 cost 0-1.
NOISE_MARGIN = 0.75
NOISY_FLOOR = 0.8e-3   # [m] the limit never drops below this (a 3 cm ball's curvature
# inflates its noise estimate; 0.8 mm still refuses the case above)

# A result must pass the physical checks of interfaces.md §2 (penetration <= 2 mm), which
# count the fingertip's own geometry: only the immediate neighbourhood of each contact
# point is excused. A proposal whose IK fails is not worth many restarts: the next
# proposal is usually cheaper than the 5th-best seed of this one.
PIPELINE_IK = IKConfig(contact_exclusion_radius=0.003, penetration_tolerance=1.0e-3,
                       avoidance_weight=1.0, rank_by_penetration=True,
                       self_collision_rows=True,
                       max_attempts=4)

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
        cloud = ObjectCloud(points=cloud.points[keep], normals=cloud.normals[keep],
                            frame=cloud.frame, com=cloud.com,
                            normals_estimated=cloud.normals_estimated)
    if config.smooth_neighbours > 1:
        return smoothing(cloud, config.smooth_neighbours)
    return cloud, 0.0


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
                friction_margin: float = DEFAULT_FRICTION_MARGIN):
        """([(RegionSet, proposal [K] cloud indices)] in trial order, number of feasible
        sets (at mu x (1 - friction_margin)), {region_sets, initialization} [ms]). At most
        max_proposals pairs."""
        if K < 1:
            raise InvalidInput(f"number of contacts K must be >= 1, got {K}", K=K)
        initializer = self.initializer(init, robot)
        t0 = time.perf_counter()
        feasible = feasible_region_sets(cloud, regions, wrench, K, planning_mu(mu, friction_margin),
                                        seed, self.max_region_sets)
        t1 = time.perf_counter()
        out = []
        for pair in iter_proposals(initializer, cloud, regions, feasible, wrench,
                                   self.proposals_per_set, np.random.default_rng(seed)):
            if len(out) >= max_proposals:
                break
            out.append(pair)
        t2 = time.perf_counter()
        return out, len(feasible), {"region_sets": (t1 - t0) * 1e3,
                                    "initialization": (t2 - t1) * 1e3}


def feasible_region_sets(cloud: ObjectCloud, regions: Regions, wrench: np.ndarray, K: int,
                         mu: float, seed: int, max_sets: int,
                         config: RegionSetConfig | None = None) -> list:
    """The feasible RegionSets of K regions (eq. 1) at friction coefficient `mu` (callers
    pass the planning one, mu x (1 - margin)), best margin first, at most max_sets."""
    set_cfg = replace(config or RegionSetConfig(), num_contacts=K, mu=mu, seed=seed)
    decisions = decide_region_sets(cloud, regions, wrench, set_cfg, com=cloud.com)
    return [s for s in decisions.top(max_sets) if s.feasible]


def iter_proposals(initializer, cloud: ObjectCloud, regions: Regions, feasible: list,
                   wrench: np.ndarray, per_set: int, rng: np.random.Generator):
    """(RegionSet, proposal [K] indices) in trial order: each feasible set's proposals,
    drawn lazily from one shared rng (the same sequence whoever consumes it)."""
    for region_set in feasible:
        for proposal in initializer.propose(cloud, regions, region_set.regions, wrench,
                                            per_set, rng):
            yield region_set, np.asarray(proposal, dtype=np.int64)


def refine_stage(cloud: ObjectCloud, labels: np.ndarray, indices: np.ndarray, wrench, mu: float,
                 surfaces: RegionSurfaces | None = None,
                 config: RefineConfig | None = None,
                 friction_margin: float | None = None) -> RefineResult:
    """The pipeline's refinement of one proposal (raises OptimizationFailed like refine):
    true friction coefficient `mu`, forces in the cones of mu x (1 - friction_margin)
    (None: the config's margin)."""
    cfg = replace(config or RefineConfig(), mu=mu)
    if friction_margin is not None:
        cfg = replace(cfg, friction_margin=float(friction_margin))
    return refine(cloud.points, cloud.normals, labels, np.asarray(indices, dtype=np.int64),
                  np.asarray(wrench, dtype=float), cloud.com, cfg, surfaces=surfaces)


class IKStage:
    """Collision-free IK for one robot model, accepted as the pipeline accepts it."""

    def __init__(self, robot: RobotModel, config: IKConfig = PIPELINE_IK) -> None:
        self.robot, self.config = robot, config
        contact_ids = {s.frame_id for s in robot.contact_surfaces.values()}
        self._verify = LinkSamples(*link_samples(robot.model, robot.collision_model,
                                                 contact_ids, VERIFY_SAMPLING))
        self._templates = hand_templates(robot) if robot.floating_base else None

    def solve(self, positions: np.ndarray, normals: np.ndarray, field: PotentialField,
              seed: int, time_left: float | None = None,
              max_penetration: float = VERIFY_PENETRATION):
        """(IKResult, failure message or ''): '' = accepted. seed: the pipeline's
        seed + attempt number; time_left [s]: what remains of the caller's budget (no new
        IK attempt starts after it; the first always runs); max_penetration [m]: the
        acceptance limit (penetration_limit of the cloud's noise). The result's
        max_penetration is the dense surface's depth inside the cloud."""
        seeds = (best_templates(self._templates, positions, normals)
                 if self._templates is not None else [])
        config = self.config
        if time_left is not None:
            config = replace(config, time_budget_s=max(min(config.time_budget_s, time_left),
                                                       1e-3))
        ik = solve_contact_ik(self.robot, positions, normals, config=config,
                              rng=np.random.default_rng(seed), field=field, joint_seeds=seeds)
        if not ik.success:
            return ik, f"IK failed: {ik.failure_reason}: {ik.message}"
        depth = self._penetration(ik.q, field)
        if depth > max_penetration:  # clear the dense surface, contacts held
            pushed = push_out(self.robot, ik, positions, normals, field, self._verify, config)
            pushed_depth = self._penetration(pushed.q, field) if pushed is not None else np.inf
            if pushed_depth < depth:  # a push-out can also end deeper; keep the better one
                ik, depth = pushed, pushed_depth
        ik = replace(ik, max_penetration=depth)
        if depth > max_penetration:
            return ik, (f"robot {depth * 1e3:.1f} mm inside the object (limit "
                        f"{max_penetration * 1e3:.1f} mm)")
        return ik, ""

    def _penetration(self, q: np.ndarray, field: PotentialField) -> float:
        """Deepest point of the densely sampled robot surface inside the cloud [m]."""
        world = self.robot.point_positions(q, self._verify.frame_ids, self._verify.points)
        return field.penetration(world)
