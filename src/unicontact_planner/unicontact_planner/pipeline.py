"""The contact synthesis pipeline: one ROS-free object used by the CLI, benches and nodes.

    synth = ContactSynthesizer("allegro", SynthesisConfig(num_contacts=3))
    result = synth.synthesize(cloud, wrench)        # SynthesisResult; result.to_json()

Stages (architecture.md): segmentation (§3.1) -> feasible region sets, best first ->
initializer proposals (one point per region) -> refinement (§3.3, eqs. 2-3) -> two-stage
IK (§3.4) -> accept, or take the next proposal / region set, within a time budget.
The loop is synthesis_loop.run_synthesis (the one synthesis_node's distributed mode runs
over ROS services); InProcessBackend runs its stages here, over stages.py.
Expected failures (infeasible wrench, no IK, time out) come back as a result with a
status; only malformed input raises (InvalidInput and friends).
Deadline (issue #23): `synthesize(..., deadline=)` takes a perception.deadline.Deadline
(default: time_budget_s from the call); every stage checks it, and the Timeout the first
stage past it raises becomes a TIMED_OUT result whose failed_stage names that stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Iterator

import numpy as np

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import (InvalidInput, OptimizationFailed, Timeout,
                                          UniContactError, status_of)
from unicontact_perception.limits import check_contacts
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.region_sets import RegionSetConfig
from unicontact_perception.segmentation import Regions, SegmentationConfig
from unicontact_perception.wrench import cone_margin_deg

from .ik.solver import IKConfig, PotentialField
from .proposals.initializers import make_initializer
from .refine.trust_region import RefineConfig, RefineResult, RegionSurfaces
from .refine.config import DEFAULT_FRICTION_MARGIN, check_friction_margin
from .robots import RobotModel, load_robot
from .ik.object_sdf import Obstacles
from .stages import (ADAPT_REFINE, PIPELINE_IK, VERIFY_PENETRATION, VERIFY_SAMPLING, IKStage,
                     adapted_contacts, bounded_cloud, contact_cloud, feasible_region_sets,
                     iter_proposals, penetration_limit, planning_mu, points_on_surface,
                     refine_stage)
from .synthesis_loop import MIN_REGIONS, IKAttempt, LoopSettings, Refinement, run_synthesis
STAGES = ("segmentation", "region_sets", "initialization", "optimization", "ik")
__all__ = ["ContactSynthesizer", "SynthesisConfig", "SynthesisResult", "ContactResult",
           "InProcessBackend", "MIN_REGIONS", "failure_result", "PIPELINE_IK",
           "VERIFY_PENETRATION", "VERIFY_SAMPLING", "STAGES"]


# The work budget (max_attempts, the IK's seeds x iterations) decides the outcome; the
# wall-clock cap only bounds a caller's wait, so by default it is far above what the work
# budget needs on a slow machine.
DEFAULT_TIME_CAP_S = 60.0


@dataclass(frozen=True)
class SynthesisConfig:
    """Pipeline settings; the stage configs below keep their own defaults when None."""

    num_contacts: int = 3            # K
    mu: float = 0.5                  # friction coefficient every returned force obeys
    friction_margin: float = DEFAULT_FRICTION_MARGIN  # forces planned in mu x (1 - margin)
    num_regions: int = 16            # S
    init: str = "heuristic"          # initializer name (proposals/initializers.py)
    seed: int = 0
    max_region_sets: int = 64        # feasible sets tried, best margin first
    proposals_per_set: int = 3       # initializer proposals per region set
    max_attempts: int = 24           # refine + IK attempts per call: the work budget
    adapt_rounds: int = 2            # per attempt: contacts moved to where the robot reaches
    time_budget_s: float = DEFAULT_TIME_CAP_S  # the caller's cap, from the call's start [s]
    max_points: int = 8192           # larger clouds are subsampled (seeded) to this many
    reject_points: int = 5_000_000   # larger clouds are refused as bad input
    smooth_neighbours: int = 16      # depth noise averaged over this many points (0: off)
    # with a scene: contacts only where a fingertip approaches along the normal from this
    # far out clear of it [m] (unicontact_control's approach_distance)
    approach_distance: float = 0.05
    segmentation: SegmentationConfig | None = None
    region_sets: RegionSetConfig | None = None
    refine: RefineConfig | None = None
    ik: IKConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.num_contacts, (int, np.integer)) or self.num_contacts < 1:
            raise InvalidInput(f"number of contacts K must be an integer >= 1, got {self.num_contacts}")
        if not (np.isfinite(self.mu) and self.mu > 0):
            raise InvalidInput(f"friction coefficient mu must be > 0, got {self.mu}")
        check_friction_margin(self.friction_margin)
        if not self.time_budget_s > 0:
            raise InvalidInput("time_budget_s must be > 0")
        if self.max_attempts < 1 or self.adapt_rounds < 0:
            raise InvalidInput("max_attempts must be >= 1 and adapt_rounds >= 0",
                               max_attempts=self.max_attempts, adapt_rounds=self.adapt_rounds)


@dataclass(frozen=True)
class ContactResult:
    position: np.ndarray    # [3] m, object frame
    normal: np.ndarray      # [3] inward unit
    force: np.ndarray       # [3] N, applied by the robot
    link: str
    link_point: np.ndarray  # [3] m, in the link frame
    region: int


@dataclass(frozen=True)
class SynthesisResult:
    success: bool
    status: str
    message: str
    robot: str
    failed_stage: str = ""
    base_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    base_orientation_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0, 0, 1]))
    joint_positions: dict[str, float] = field(default_factory=dict)
    contacts: tuple[ContactResult, ...] = ()
    wrench_target: np.ndarray = field(default_factory=lambda: np.zeros(6))
    wrench_achieved: np.ndarray = field(default_factory=lambda: np.zeros(6))
    optimization_distance: float = 0.0   # OD [m]
    timing_ms: dict[str, float] = field(default_factory=dict)
    attempts: int = 0
    mu: float = 0.5
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def wrench_error(self) -> tuple[float, float]:
        diff = np.asarray(self.wrench_achieved) - np.asarray(self.wrench_target)
        return float(np.linalg.norm(diff[:3])), float(np.linalg.norm(diff[3:]))

    def friction_margins_deg(self) -> np.ndarray:
        """[K] deg: how far each contact's force lies inside the cone of the true mu about
        its normal (wrench.cone_margin_deg; >= 0 on success, interfaces.md §6)."""
        if not self.contacts:
            return np.zeros(0)
        return cone_margin_deg(np.array([c.force for c in self.contacts]),
                               np.array([c.normal for c in self.contacts]), self.mu)

    def to_json(self) -> dict:
        """The result object of interfaces.md §2 (with §6's friction_margin_deg)."""
        force_err, torque_err = self.wrench_error
        return {
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "robot": self.robot,
            "base_pose": {"position": [float(v) for v in self.base_position],
                          "orientation_xyzw": [float(v) for v in self.base_orientation_xyzw]},
            "joint_positions": {k: float(v) for k, v in self.joint_positions.items()},
            "contacts": [{"position": c.position.tolist(), "normal": c.normal.tolist(),
                          "force": c.force.tolist(), "link": c.link,
                          "link_point": c.link_point.tolist(), "region": int(c.region),
                          "friction_margin_deg": float(margin_deg)}
                         for c, margin_deg in zip(self.contacts, self.friction_margins_deg())],
            "wrench_target": [float(v) for v in self.wrench_target],
            "wrench_achieved": [float(v) for v in self.wrench_achieved],
            "wrench_error": {"force": force_err, "torque": torque_err},
            "optimization_distance": float(self.optimization_distance),
            "timing_ms": {k: float(self.timing_ms.get(k, 0.0)) for k in (*STAGES, "total")},
            "failed_stage": self.failed_stage,
            "attempts": self.attempts,
            "mu": self.mu,
            "com": [float(v) for v in self.com],
        }


class _Timer:
    def __init__(self) -> None:
        self.ms = {name: 0.0 for name in STAGES}
        self.start = time.perf_counter()

    def add(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.ms[stage] += (now - since) * 1e3
        return now

    def totals(self) -> dict[str, float]:
        return {**self.ms, "total": (time.perf_counter() - self.start) * 1e3}


class InProcessBackend:
    """The synthesis loop's stages in this process (synthesis_loop.SynthesisBackend over
    stages.py): one request of a ContactSynthesizer. cloud: the contact cloud (what may be
    touched); whole: what the robot avoids; wrench [6] [N; N m] about cloud.com; limit [m]:
    the accepted depth (stages.penetration_limit); times: stage times [ms], charged here."""

    def __init__(self, synth: ContactSynthesizer, cloud: ObjectCloud, whole: ObjectCloud,
                 wrench: np.ndarray, K: int, mu: float, seed: int, init: str,
                 deadline: Deadline, times: dict[str, float], *, limit: float,
                 obstacles: Obstacles | None, seed_q: np.ndarray | None,
                 max_normal_force: float | None, friction_margin: float,
                 exact_points: bool = False) -> None:
        self.synth, self.cloud, self.whole, self.wrench = synth, cloud, whole, wrench
        self.K, self.mu, self.seed, self.init, self.deadline = K, mu, seed, init, deadline
        self.times, self.limit, self.obstacles, self.seed_q = times, limit, obstacles, seed_q
        self.max_normal_force, self.friction_margin = max_normal_force, friction_margin
        self.exact_points = exact_points    # the cloud has no depth noise (bounded_cloud)
        self.mu_plan = planning_mu(mu, friction_margin, synth.config.refine)  # region sets' cones
        self.initializer = synth.initializer(init)  # an unknown name fails before any work
        self.labels: np.ndarray | None = None       # of the segmentation proposed on
        self.surfaces: RegionSurfaces | None = None
        self.potential: PotentialField | None = None

    def _charge(self, stage: str, since: float) -> None:
        self.times[stage] += (time.perf_counter() - since) * 1e3

    def propose(self, regions: Regions) -> _LazyProposals | None:
        c = self.synth.config
        start = time.perf_counter()
        feasible = feasible_region_sets(self.cloud, regions, self.wrench, self.K, self.mu_plan,
                                        self.seed, c.max_region_sets, c.region_sets,
                                        self.deadline)
        self._charge("region_sets", start)
        if not feasible:
            return None
        rng = np.random.default_rng(self.seed)
        self.labels = regions.labels
        self.surfaces = RegionSurfaces.of_cloud(self.cloud, regions.labels,
                                                exact_points=self.exact_points)
        self.potential = PotentialField(self.whole.points, self.whole.normals)
        pairs = iter_proposals(self.initializer, self.cloud, regions, feasible, self.wrench,
                               c.proposals_per_set, rng, self.deadline)
        return _LazyProposals(pairs, len(feasible), self.init, self)

    def refine(self, indices: np.ndarray, adapted: bool) -> Refinement:
        start = time.perf_counter()
        try:
            refined = refine_stage(self.cloud, self.labels, indices, self.wrench, self.mu,
                                   self.surfaces,
                                   ADAPT_REFINE if adapted else self.synth.config.refine,
                                   self.deadline, self.max_normal_force, self.friction_margin)
        except OptimizationFailed as exc:  # a QP the solver could not finish
            return Refinement(exc.status, str(exc), None)
        finally:
            self._charge("optimization", start)
        message = "" if refined.success else f"refinement stopped: {refined.stop_reason}"
        return Refinement(refined.status, message, refined)

    def solve_ik(self, contacts: RefineResult, seed: int, warm_q: np.ndarray | None
                 ) -> IKAttempt:
        start = time.perf_counter()
        try:
            ik, failure = self.synth._ik.solve(
                contacts.positions, contacts.normals, self.potential, seed,
                self.deadline.remaining(), self.limit, obstacles=self.obstacles,
                seed_q=self.seed_q, warm=() if warm_q is None else (warm_q,))
            if not failure:
                return IKAttempt("", ik)
            adapted = adapted_contacts(self.synth.robot, ik, contacts.contact_indices,
                                       self.surfaces, self.labels)
            return IKAttempt(failure, ik, adapted, ik.clear_q)
        finally:
            self._charge("ik", start)


class _LazyProposals:
    """The proposals of one (region set, proposal) iterator (stages.iter_proposals), read
    in order and kept; the time drawing them is charged to initialization."""

    def __init__(self, pairs: Iterator, feasible_sets: int, init: str,
                 backend: InProcessBackend) -> None:
        self._pairs, self._drawn, self._backend = pairs, [], backend
        self.feasible_sets, self.init = feasible_sets, init

    def get(self, index: int) -> np.ndarray | None:
        start = time.perf_counter()
        try:
            while len(self._drawn) <= index:
                pair = next(self._pairs, None)
                if pair is None:
                    return None
                self._drawn.append(pair[1])
            return self._drawn[index]
        finally:
            self._backend._charge("initialization", start)


class ContactSynthesizer:
    """Configured once (robot model, stage configs), reused across calls; not thread-safe."""

    def __init__(self, robot: str | RobotModel, config: SynthesisConfig = SynthesisConfig(),
                 contact_frames: list[str] | None = None) -> None:
        self.config = config
        self.robot = robot if isinstance(robot, RobotModel) else load_robot(robot, contact_frames)
        self._robot_label = robot if isinstance(robot, str) else self.robot.name
        self._ik = IKStage(self.robot, config.ik or PIPELINE_IK)
        self._initializers: dict[str, object] = {}

    def initializer(self, name: str):
        """The initializer called `name`, built once per synthesizer (a network loads once)."""
        if name not in self._initializers:
            self._initializers[name] = make_initializer(name, self.robot)
        return self._initializers[name]

    def synthesize(self, cloud: ObjectCloud, wrench, num_contacts: int | None = None,
                   seed: int | None = None, init: str | None = None, mu: float | None = None,
                   obstacles: Obstacles | None = None, seed_q: np.ndarray | None = None,
                   deadline: Deadline | None = None,
                   max_normal_force: float | None = None,
                   friction_margin: float | None = None) -> SynthesisResult:
        """Contacts, forces and a robot configuration producing `wrench` [6] ([N; N m],
        object frame, torque about cloud.com) on `cloud`. obstacles: scene geometry (support
        plane, scene points; object frame) the robot must stay clear of; seed_q: the
        measured configuration [nq] of a fixed-base arm (a seed of its IK); deadline: when
        to stop (default: config.time_budget_s from now); past it the result is TIMED_OUT
        with failed_stage = the stage that noticed; max_normal_force [N]: the most any
        contact may press (a gripper's squeeze limit; default: the refinement's f_max);
        friction_margin: forces are planned in the cones of mu x (1 - friction_margin),
        0-0.9 (default: the config's, 0.2), so they stay inside the true cone under normal
        or friction errors of that order. Raises InvalidInput on bad input.

        Work: at most config.max_attempts refinements of proposals (best region sets
        first), each followed by the IK and up to config.adapt_rounds rounds of adaptation
        (the contacts moved to where the robot's best collision-free rows reach, the forces
        re-solved there, the IK warm-started): the same input and seed give the same result
        on any machine unless the deadline comes first (TIMED_OUT)."""
        timer = _Timer()
        deadline = deadline or Deadline.after(self.config.time_budget_s)
        try:
            return self._synthesize(timer, deadline, cloud, wrench, num_contacts, seed, init, mu,
                                    obstacles, seed_q, max_normal_force, friction_margin)
        except Timeout as exc:
            w = np.asarray(wrench, dtype=np.float64).reshape(-1)
            return SynthesisResult(False, "TIMED_OUT", str(exc), robot=self._robot_label,
                                   failed_stage=str(exc.details.get("stage", "")),
                                   timing_ms=timer.totals(), wrench_target=w,
                                   mu=self.config.mu if mu is None else float(mu))

    def _synthesize(self, timer, deadline, cloud, wrench, num_contacts, seed, init, mu,
                    obstacles, seed_q, max_normal_force, friction_margin) -> SynthesisResult:
        K = self.config.num_contacts if num_contacts is None else int(num_contacts)
        seed = self.config.seed if seed is None else int(seed)
        mu = self.config.mu if mu is None else float(mu)
        margin = check_friction_margin(self.config.friction_margin if friction_margin is None
                                       else friction_margin)
        w = np.asarray(wrench, dtype=np.float64).reshape(-1)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise InvalidInput(f"target wrench must be 6 finite numbers, got {np.asarray(wrench).tolist()}")
        if K < 1:
            raise InvalidInput(f"number of contacts K must be >= 1, got {K}", K=K)
        check_contacts(K, len(self.robot.contact_frames))  # issue #23 bounds (limits.py)
        t = time.perf_counter()
        cloud, noise = bounded_cloud(cloud, self.config, seed)
        whole = cloud   # what the robot avoids; contacts only where they can be approached
        cloud = contact_cloud(whole, obstacles, self.config.approach_distance)
        timer.add("segmentation", t)
        c = self.config
        init = init or c.init
        seg_cfg = replace(c.segmentation or SegmentationConfig(), num_regions=c.num_regions,
                          seed=seed)
        base = dict(robot=self._robot_label, wrench_target=w, mu=mu, com=np.asarray(cloud.com))
        backend = InProcessBackend(self, cloud, whole, w, K, mu, seed, init, deadline, timer.ms,
                                   limit=penetration_limit(noise), obstacles=obstacles,
                                   seed_q=seed_q, max_normal_force=max_normal_force,
                                   friction_margin=margin,
                                   exact_points=points_on_surface(c, noise))
        settings = LoopSettings(num_contacts=K, mu=mu, seed=seed, segmentation=seg_cfg,
                                max_attempts=c.max_attempts, adapt_rounds=c.adapt_rounds,
                                planning_mu=backend.mu_plan)
        outcome = run_synthesis(backend, cloud, settings, deadline, timer.ms)
        if outcome.success:
            return self._success(outcome.refinement.contacts, outcome.ik.solution,
                                 backend.labels, outcome.attempts, timer, base)
        return SynthesisResult(False, outcome.status, outcome.message,
                               failed_stage=outcome.failed_stage, attempts=outcome.attempts,
                               timing_ms=timer.totals(), **base)

    def _success(self, refined, ik, labels, attempts, timer, base) -> SynthesisResult:
        contacts = tuple(
            ContactResult(position=refined.positions[i], normal=refined.normals[i],
                          force=refined.forces[i], link=ik.assignment[i],
                          link_point=ik.link_points[i], region=int(labels[refined.contact_indices[i]]))
            for i in range(len(refined.contact_indices)))
        return SynthesisResult(
            True, "SUCCESS", "", base_position=ik.base_position,
            base_orientation_xyzw=ik.base_orientation_xyzw, joint_positions=dict(ik.joint_positions),
            contacts=contacts, wrench_achieved=refined.wrench_achieved,
            optimization_distance=refined.optimization_distance, timing_ms=timer.totals(),
            attempts=attempts, **base)


def failure_result(exc: BaseException, robot: str, wrench=None) -> SynthesisResult:
    """A result object for an exception (bad input, unknown robot) — for batch lines and nodes."""
    w = np.zeros(6)
    try:
        w = np.asarray(wrench, dtype=float).reshape(6) if wrench is not None else w
    except (ValueError, TypeError):
        pass
    message = str(exc) if isinstance(exc, UniContactError) else f"{type(exc).__name__}: {exc}"
    return SynthesisResult(False, status_of(exc), message, robot=str(robot), wrench_target=w,
                           failed_stage="input")
