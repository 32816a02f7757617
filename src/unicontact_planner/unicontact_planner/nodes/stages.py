"""The pipeline's stages one call at a time, for the distributed nodes (ROS-free).

Each is the step ContactSynthesizer.synthesize runs inside its loop (pipeline.py), built
from the same public functions and constants; nothing here is a second algorithm:
  bounded_cloud      the seeded subsample of clouds above max_points
  ProposalStage      decide_region_sets + initializer.propose over the feasible sets, best
                     margin first, one shared seeded rng (so the first P proposals are the
                     ones the in-process loop draws first, whatever P is)
  refine_stage       refine() with the pipeline's RefineConfig (mu)
  IKStage            solve_contact_ik with PIPELINE_IK, the hand templates as joint seeds
                     and the dense-surface penetration check (VERIFY_SAMPLING /
                     VERIFY_PENETRATION, after push_out) the pipeline accepts results with
NOTE for the lead: a public per-stage API on ContactSynthesizer (e.g. `stages()` giving
propose / refine / ik callables and the loop taking them) would let pipeline.py and the
distributed orchestrator share one loop; this module is the only place to change then.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import replace

import numpy as np

from unicontact_perception.errors import InvalidInput
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.region_sets import RegionSetConfig, decide_region_sets
from unicontact_perception.segmentation import Regions

from ..hand_templates import best_templates, hand_templates
from ..ik import PotentialField, push_out, solve_contact_ik
from ..initializers import make_initializer
from ..pipeline import PIPELINE_IK, VERIFY_PENETRATION, VERIFY_SAMPLING, SynthesisConfig
from ..refine import RefineConfig, RefineResult, RegionSurfaces, refine
from ..robots import LinkSamples, RobotModel, load_robot
from ..robots.catalog import bundled_specs
from ..robots.samples import link_samples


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


def bounded_cloud(cloud: ObjectCloud, config: SynthesisConfig, seed: int) -> ObjectCloud:
    """The cloud, or the pipeline's seeded uniform subsample of config.max_points points."""
    n = cloud.num_points
    if n > config.reject_points:
        raise InvalidInput(f"object cloud has {n} points; more than {config.reject_points} "
                           "is refused (downsample it first)", n=n)
    if n <= config.max_points:
        return cloud
    keep = np.sort(np.random.default_rng(seed).choice(n, config.max_points, replace=False))
    return ObjectCloud(points=cloud.points[keep], normals=cloud.normals[keep],
                       frame=cloud.frame, com=cloud.com)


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
                K: int, mu: float, seed: int, init: str, max_proposals: int):
        """([(RegionSet, proposal [K] cloud indices)] in trial order, number of feasible
        sets, {region_sets, initialization} [ms]). At most max_proposals pairs."""
        if K < 1:
            raise InvalidInput(f"number of contacts K must be >= 1, got {K}", K=K)
        initializer = self.initializer(init, robot)
        t0 = time.perf_counter()
        set_cfg = replace(RegionSetConfig(), num_contacts=K, mu=mu, seed=seed)
        decisions = decide_region_sets(cloud, regions, wrench, set_cfg, com=cloud.com)
        feasible = [s for s in decisions.top(self.max_region_sets) if s.feasible]
        t1 = time.perf_counter()
        rng = np.random.default_rng(seed)
        out = []
        for region_set in feasible:
            if len(out) >= max_proposals:
                break
            for proposal in initializer.propose(cloud, regions, region_set.regions, wrench,
                                                self.proposals_per_set, rng):
                out.append((region_set, np.asarray(proposal, dtype=np.int64)))
        t2 = time.perf_counter()
        return out[:max_proposals], len(feasible), {"region_sets": (t1 - t0) * 1e3,
                                                    "initialization": (t2 - t1) * 1e3}


def refine_stage(cloud: ObjectCloud, labels: np.ndarray, indices: np.ndarray, wrench, mu: float,
                 surfaces: RegionSurfaces | None = None) -> RefineResult:
    """The pipeline's refinement of one proposal (raises OptimizationFailed like refine)."""
    cfg = replace(RefineConfig(), mu=mu)
    return refine(cloud.points, cloud.normals, labels, np.asarray(indices, dtype=np.int64),
                  np.asarray(wrench, dtype=float), cloud.com, cfg, surfaces=surfaces)


class IKStage:
    """Collision-free IK for one robot model, accepted as the pipeline accepts it."""

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        contact_ids = {s.frame_id for s in robot.contact_surfaces.values()}
        self._verify = LinkSamples(*link_samples(robot.model, robot.collision_model,
                                                 contact_ids, VERIFY_SAMPLING))
        self._templates = hand_templates(robot) if robot.floating_base else None

    def solve(self, positions: np.ndarray, normals: np.ndarray, field: PotentialField,
              seed: int):
        """(IKResult, failure message or ''): '' = accepted. seed: the pipeline's
        seed + attempt number."""
        seeds = (best_templates(self._templates, positions, normals)
                 if self._templates is not None else [])
        ik = solve_contact_ik(self.robot, positions, normals, config=PIPELINE_IK,
                              rng=np.random.default_rng(seed), field=field, joint_seeds=seeds)
        if not ik.success:
            return ik, f"IK failed: {ik.failure_reason}: {ik.message}"
        depth = self._penetration(ik.q, field)
        if depth > VERIFY_PENETRATION:  # clear the dense surface, contacts held
            pushed = push_out(self.robot, ik, positions, normals, field, self._verify, PIPELINE_IK)
            if pushed is not None:
                ik, depth = pushed, self._penetration(pushed.q, field)
        if depth > VERIFY_PENETRATION:
            return ik, f"robot {depth * 1e3:.1f} mm inside the object"
        return ik, ""

    def _penetration(self, q: np.ndarray, field: PotentialField) -> float:
        """Deepest point of the densely sampled robot surface inside the cloud [m]."""
        world = self.robot.point_positions(q, self._verify.frame_ids, self._verify.points)
        return field.penetration(world)
