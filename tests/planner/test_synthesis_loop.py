"""The one synthesis loop (synthesis_loop.run_synthesis) over a scripted backend: the
order of its calls (attempts, adaptation rounds and their warm starts), its work budget,
region halving, the failure it reports and a stage failure's attempts count. The two
real backends are compared end to end in tests/ros/test_planner_nodes.py."""

from __future__ import annotations

import numpy as np
import pytest

from unicontact_perception.deadline import Deadline
from unicontact_perception.object_cloud import ObjectCloud
from unicontact_perception.segmentation import SegmentationConfig
from unicontact_planner.synthesis_loop import (IKAttempt, LoopSettings, Refinement,
                                               StageFailure, run_synthesis)


@pytest.fixture(scope="module")
def cloud():
    d = np.random.default_rng(0).normal(size=(256, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return ObjectCloud.create(0.04 * d, -d, frame="object", com=np.zeros(3))


class ScriptedProposals:
    def __init__(self, proposals):
        self.proposals, self.feasible_sets, self.init = proposals, 2, "scripted"

    def get(self, index):
        return self.proposals[index] if index < len(self.proposals) else None


class ScriptedBackend:
    """Proposal i is [i, i, i]; refine fails where `refine_fails` says; the IK succeeds
    only for the indices in `reachable` and adapts index x to x + 100 (warm_q [x])."""

    def __init__(self, num_proposals=5, feasible_from=16, refine_fails=(), reachable=(),
                 adapt=True, fail_stage_at=None):
        self.calls, self.num_proposals, self.feasible_from = [], num_proposals, feasible_from
        self.refine_fails, self.reachable, self.adapt = set(refine_fails), set(reachable), adapt
        self.fail_stage_at = fail_stage_at

    def propose(self, regions):
        self.calls.append(("propose", regions.num_regions))
        if regions.num_regions > self.feasible_from:
            return None
        return ScriptedProposals([np.full(3, i) for i in range(self.num_proposals)])

    def refine(self, indices, adapted):
        x = int(indices[0])
        self.calls.append(("refine", x, adapted))
        if x == self.fail_stage_at:
            raise StageFailure("SERVICE_UNAVAILABLE", "refinement node gone", "optimization")
        if x in self.refine_fails:
            return Refinement("INFEASIBLE_WRENCH", f"refinement stopped at {x}", None)
        return Refinement("SUCCESS", "", x)

    def solve_ik(self, contacts, seed, warm_q):
        self.calls.append(("ik", contacts, seed, None if warm_q is None else float(warm_q[0])))
        if contacts in self.reachable:
            return IKAttempt("", f"solution {contacts}")
        adapted = np.full(3, contacts + 100) if self.adapt else None
        return IKAttempt(f"IK failed at {contacts}", None, adapted, np.array([float(contacts)]))


def _run(backend, cloud, max_attempts=24, adapt_rounds=2, num_regions=16):
    settings = LoopSettings(num_contacts=3, mu=0.5, seed=7,
                            segmentation=SegmentationConfig(num_regions=num_regions, seed=7),
                            max_attempts=max_attempts, adapt_rounds=adapt_rounds)
    times = {"segmentation": 0.0}
    outcome = run_synthesis(backend, cloud, settings, Deadline.after(60.0), times)
    assert times["segmentation"] > 0.0
    return outcome


def test_adaptation_rounds_refine_the_moved_contacts_and_warm_start_the_ik(cloud):
    backend = ScriptedBackend(refine_fails={0}, reachable={201})
    outcome = _run(backend, cloud)
    assert outcome.success and outcome.attempts == 2 and outcome.ik.solution == "solution 201"
    assert backend.calls == [
        ("propose", 16),
        ("refine", 0, False),                      # attempt 1: refinement fails
        ("refine", 1, False), ("ik", 1, 9, None),  # attempt 2 (seed + 2), then adaptation:
        ("refine", 101, True), ("ik", 101, 9, 1.0),
        ("refine", 201, True), ("ik", 201, 9, 101.0)]


def test_the_work_budget_and_the_furthest_failure(cloud):
    backend = ScriptedBackend(num_proposals=10, refine_fails={0, 2}, adapt=False)
    outcome = _run(backend, cloud, max_attempts=3)
    assert (outcome.status, outcome.failed_stage, outcome.attempts) == ("NO_IK_SOLUTION", "ik", 3)
    assert outcome.message == "IK failed at 1"       # the IK got further than refinement 2
    assert [c for c in backend.calls if c[0] == "refine"] == [
        ("refine", 0, False), ("refine", 1, False), ("refine", 2, False)]


def test_adapt_rounds_bound_the_rounds_of_one_attempt(cloud):
    backend = ScriptedBackend(num_proposals=1)
    outcome = _run(backend, cloud, adapt_rounds=1)
    assert (outcome.status, outcome.attempts) == ("NO_IK_SOLUTION", 1)
    assert [c[1] for c in backend.calls if c[0] == "ik"] == [0, 100]


def test_regions_are_halved_until_a_set_is_feasible_else_infeasible(cloud):
    backend = ScriptedBackend(feasible_from=4, reachable={0})
    assert _run(backend, cloud).success
    assert [c for c in backend.calls if c[0] == "propose"] == [("propose", 16), ("propose", 8),
                                                               ("propose", 4)]
    outcome = _run(ScriptedBackend(feasible_from=2), cloud)
    assert (outcome.status, outcome.failed_stage, outcome.attempts) == (
        "INFEASIBLE_WRENCH", "region_sets", 0)


def test_no_proposal_and_a_stage_failure_report_their_stage(cloud):
    outcome = _run(ScriptedBackend(num_proposals=0), cloud)
    assert (outcome.status, outcome.failed_stage, outcome.attempts) == (
        "NO_IK_SOLUTION", "initialization", 0)
    assert "scripted initializer" in outcome.message and "2 feasible" in outcome.message
    outcome = _run(ScriptedBackend(refine_fails={0}, fail_stage_at=1), cloud)
    assert (outcome.status, outcome.failed_stage, outcome.attempts) == (
        "SERVICE_UNAVAILABLE", "optimization", 2)
