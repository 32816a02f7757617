"""Region sets are decided in the cones the forces are planned in (stages.planning_mu:
mu x (1 - friction_margin)). A wrench only the full cone can make is then answered
INFEASIBLE_WRENCH before any attempt, with a message naming the planning cone, instead of
refinements that cannot reach it; with no margin the same task is attempted."""

from __future__ import annotations

import pytest

from helpers.friction_cases import COM, tilted_push_on_a_face
from unicontact_perception.segmentation import SegmentationConfig, segment
from unicontact_planner.pipeline import ContactSynthesizer, SynthesisConfig
from unicontact_planner.refine.config import RefineConfig
from unicontact_planner.scenarios.objects import conic_hull_feasible
from unicontact_planner.stages import feasible_region_sets, planning_mu


@pytest.fixture(scope="module")
def case():
    return tilted_push_on_a_face()


def test_the_reference_lp_needs_the_full_cone(case):
    cloud, wrench = case
    assert conic_hull_feasible(cloud.points, cloud.normals, wrench, 0.5, com=COM)
    assert not conic_hull_feasible(cloud.points, cloud.normals, wrench, 0.4, com=COM)


def test_planning_mu_is_the_refinement_cone():
    assert planning_mu(0.5, 0.2) == pytest.approx(RefineConfig(mu=0.5).mu_opt) == pytest.approx(0.4)
    assert planning_mu(0.5, 0.0) == 0.5
    assert planning_mu(0.5, None, RefineConfig(friction_margin=0.5)) == pytest.approx(0.25)
    assert planning_mu(0.5, 0.3, RefineConfig(error_tolerance=False)) == 0.5


def test_region_sets_in_the_planning_cone(case):
    cloud, wrench = case
    regions = segment(cloud, SegmentationConfig(num_regions=4, seed=0))
    assert feasible_region_sets(cloud, regions, wrench, 2, planning_mu(0.5, 0.0), 0, 64)
    assert not feasible_region_sets(cloud, regions, wrench, 2, planning_mu(0.5, 0.2), 0, 64)


def test_the_pipeline_refuses_before_any_attempt(case):
    cloud, wrench = case
    synth = ContactSynthesizer("panda_hand", SynthesisConfig(num_contacts=2, max_attempts=1,
                                                             adapt_rounds=0))
    refused = synth.synthesize(cloud, wrench)
    assert (refused.status, refused.failed_stage, refused.attempts) == (
        "INFEASIBLE_WRENCH", "region_sets", 0)
    assert "mu=0.5" in refused.message and "= 0.4)" in refused.message, refused.message
    attempted = synth.synthesize(cloud, wrench, friction_margin=0.0)
    assert attempted.attempts == 1 and attempted.failed_stage != "region_sets", attempted.message
