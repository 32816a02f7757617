"""The synthesis loop, written once (issue 24), over a small backend protocol.

    outcome = run_synthesis(backend, cloud, LoopSettings(...), deadline, times)

The loop: segment the contact cloud (seeded, S regions; S halved down to
max(K, MIN_REGIONS) while no set of K regions can produce the wrench) -> the backend's
proposals, best region sets first, as a lazily extended sequence -> per proposal (an
attempt; at most max_attempts): refine; on success solve the IK (seed + attempt); on an
IK failure, up to adapt_rounds rounds of adaptation (the contacts move to where the
failed IK's best collision-free row reaches, the forces are re-solved there with the
adaptation's small trust region and the IK starts from that row) -> the first accepted
IK wins, else the failure that got furthest (stages.further_failure).

Two backends implement `SynthesisBackend`: pipeline.InProcessBackend (the stage
functions of stages.py in this process: ContactSynthesizer) and
nodes.distributed.RosBackend (the ProposeContacts / RefineContacts / SolveContactIK
services: synthesis_node's distributed mode). Both are driven by this one loop, so for a
seed they try the same proposals in the same order and give the same answer.

Time: the deadline is checked before every attempt (TIMED_OUT with the furthest failure)
and between adaptation rounds; stages raise errors.Timeout past it (the caller answers
TIMED_OUT naming the stage). A backend's call that fails for a reason other than the
stage's own outcome (a service gone, its timeout) raises StageFailure: the loop answers
its status and stage with the attempts made so far.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from unicontact_perception.deadline import Deadline
from unicontact_perception.errors import UniContactError
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import Regions, SegmentationConfig, segment

from .stages import further_failure, no_proposal_failure, no_region_set_message

MIN_REGIONS = 4    # coarsest segmentation tried when no region set is feasible
# The stage a failure status is reported against (SynthesisResult.failed_stage).
FAILED_STAGE = {"INFEASIBLE_WRENCH": "optimization", "OPTIMIZATION_FAILED": "optimization",
                "NO_IK_SOLUTION": "ik"}


class StageFailure(UniContactError):
    """A stage call failed for a reason other than the stage's own outcome (status: an
    errors status string such as TIMED_OUT or SERVICE_UNAVAILABLE; stage: which)."""

    def __init__(self, status: str, message: str, stage: str) -> None:
        super().__init__(message, stage=stage)
        self.status, self.stage = status, stage


@dataclass(frozen=True)
class Refinement:
    """One refinement's outcome. status: SUCCESS, INFEASIBLE_WRENCH or
    OPTIMIZATION_FAILED; message: why it stopped ('' on success); contacts: the
    backend's refined contacts (what its solve_ik takes and its result reports)."""

    status: str
    message: str
    contacts: Any

    @property
    def success(self) -> bool:
        return self.status == "SUCCESS"


@dataclass(frozen=True)
class IKAttempt:
    """One IK's outcome. failure: '' = accepted, else why not; solution: the backend's
    IK answer (the result's robot fields); adapted: [K] cloud indices (contact cloud)
    where the contacts move for the next round, None when they cannot (no clear row, a
    link point too far off its region, nothing would move); warm_q: [nq] the
    configuration the next round's IK starts from (the failed IK's best clear row)."""

    failure: str
    solution: Any
    adapted: np.ndarray | None = None
    warm_q: np.ndarray | None = None


class Proposals(Protocol):
    """The proposals of the feasible region sets, best set first, drawn from one seeded
    sequence (the same whoever reads it, however far)."""

    feasible_sets: int   # how many region sets are feasible
    init: str            # the initializer that proposes (failure messages name it)

    def get(self, index: int) -> np.ndarray | None:
        """Proposal `index` (read in order from 0): [K] cloud indices, None past the
        last one."""


class SynthesisBackend(Protocol):
    """Where the stages run. Each method charges its own stage times."""

    def propose(self, regions: Regions) -> Proposals | None:
        """The proposals on this segmentation of the contact cloud; None when no set of
        K regions can produce the wrench."""

    def refine(self, indices: np.ndarray, adapted: bool) -> Refinement:
        """Contact positions and forces from a proposal's [K] cloud indices (adapted:
        the adaptation round's refinement, stages.ADAPT_REFINE; else the first's)."""

    def solve_ik(self, contacts: Any, seed: int, warm_q: np.ndarray | None) -> IKAttempt:
        """The robot configuration making `contacts` (a Refinement's), accepted as the
        pipeline accepts it; seed: the pipeline's seed + attempt number; warm_q [nq]: a
        configuration to start from (the previous round's IKAttempt.warm_q)."""


class StageTracker(Protocol):
    """What a request's watchdog reads (request_pool.Ticket): the stage it is in."""

    stage: str


@dataclass(frozen=True)
class LoopSettings:
    """The loop's own settings (a SynthesisConfig's, resolved for one request)."""

    num_contacts: int                  # K
    mu: float                          # friction coefficient (messages)
    seed: int
    segmentation: SegmentationConfig   # S and the seed included
    max_attempts: int                  # the work budget: proposals refined
    adapt_rounds: int                  # adaptation rounds per attempt
    planning_mu: float | None = None   # the cones region sets are decided in (messages)


@dataclass(frozen=True)
class LoopOutcome:
    """The loop's answer: on success the accepted refinement and IK, else the status,
    message and failed stage of the failure reported."""

    status: str
    message: str
    failed_stage: str
    attempts: int
    refinement: Refinement | None = None
    ik: IKAttempt | None = None

    @property
    def success(self) -> bool:
        return self.status == "SUCCESS"


def run_synthesis(backend: SynthesisBackend, cloud: ObjectCloud, settings: LoopSettings,
                  deadline: Deadline, times: dict[str, float],
                  tracker: StageTracker | None = None) -> LoopOutcome:
    """Contacts and a configuration for the backend's task on `cloud` (the contact cloud:
    the points a fingertip may touch). times: stage times [ms], segmentation's added
    here; tracker: its `stage` is set while segmenting (the backend sets its own stages).
    Raises errors.Timeout from a stage past the deadline (module doc)."""
    attempts = 0
    try:
        proposals, regions = _feasible_segmentation(backend, cloud, settings, deadline,
                                                    times, tracker)
        if proposals is None:
            mu_plan = settings.mu if settings.planning_mu is None else settings.planning_mu
            return LoopOutcome("INFEASIBLE_WRENCH",
                               no_region_set_message(settings.num_contacts, regions.num_regions,
                                                     settings.mu, mu_plan),
                               "region_sets", 0)
        furthest, message = "INFEASIBLE_WRENCH", ""
        while attempts < settings.max_attempts:
            indices = proposals.get(attempts)
            if indices is None:
                break
            if deadline.expired():
                return LoopOutcome("TIMED_OUT", f"time budget {deadline.budget_s:g} s spent; "
                                   f"furthest failure: {furthest} {message}",
                                   FAILED_STAGE.get(furthest, ""), attempts)
            attempts += 1
            warm_q = None
            for round_ in range(settings.adapt_rounds + 1):
                refined = backend.refine(indices, adapted=round_ > 0)
                if not refined.success:
                    furthest, message = further_failure(furthest, message, refined.status,
                                                        refined.message)
                    break
                ik = backend.solve_ik(refined.contacts, settings.seed + attempts, warm_q)
                if not ik.failure:
                    return LoopOutcome("SUCCESS", "", "", attempts, refined, ik)
                furthest, message = further_failure(furthest, message, "NO_IK_SOLUTION",
                                                    ik.failure)
                if ik.adapted is None or deadline.expired():
                    break
                indices, warm_q = ik.adapted, ik.warm_q
    except StageFailure as exc:
        return LoopOutcome(exc.status, str(exc), exc.stage, attempts)
    if attempts == 0:
        status, text, stage = no_proposal_failure(proposals.feasible_sets, proposals.init)
        return LoopOutcome(status, text, stage, 0)
    return LoopOutcome(furthest, message or "every proposal failed",
                       FAILED_STAGE.get(furthest, ""), attempts)


def _feasible_segmentation(backend: SynthesisBackend, cloud: ObjectCloud,
                           settings: LoopSettings, deadline: Deadline,
                           times: dict[str, float], tracker: StageTracker | None
                           ) -> tuple[Proposals | None, Regions]:
    """(proposals, regions) of the finest segmentation with a feasible region set; fewer,
    larger regions while there is none (a wrench may need contacts spread over more
    regions than K at this resolution); (None, the coarsest) when none has one."""
    num_regions = settings.segmentation.num_regions
    while True:
        if tracker is not None:
            tracker.stage = "segmentation"
        start = time.perf_counter()
        regions = segment(cloud, replace(settings.segmentation, num_regions=num_regions),
                          deadline)
        times["segmentation"] += (time.perf_counter() - start) * 1e3
        proposals = backend.propose(regions)
        if proposals is not None or num_regions <= max(settings.num_contacts, MIN_REGIONS):
            return proposals, regions
        num_regions = max(num_regions // 2, settings.num_contacts, MIN_REGIONS)
